//! The time axis of the transient field: where a sample's light lands in the histogram, the
//! fixed temporal basis of its indirect part, the instrument response, and the histogram losses.
//! Every operator here is linear in its input (the losses aside) and comes with its transpose,
//! which is what the field's backward pass applies; each is tested against a naive dense twin.
//!
//! Conventions (DESIGN.md): time is optical path length (OPL) in scene units; bin k covers
//! `[start_opl + k·bin_width_opl, start_opl + (k+1)·bin_width_opl)`, so its centre is at
//! `start_opl + (k + ½)·bin_width_opl`. A histogram is a slice of `bins` f32 values.
//!
//! - [`TimeAxis::splat`] puts a sample's light into the bins its OPL interval overlaps
//!   ([`TimeAxis::place`]: spread evenly over at most one bin's width and box-binned, as the
//!   renderer bins a path; mass outside the window is dropped, as the renderer drops it); its
//!   transpose is [`TimeAxis::gather`]. One splat a sample keeps the time axis O(samples), not
//!   O(samples × bins).
//! - [`Basis`]: the indirect transient of a sample is Σ_j a_j B_j(τ) over the delay τ after
//!   the sample's direct arrival. B_j is a discrete gamma kernel of shape 2 that starts
//!   `onset_j` whole bins after the direct arrival,
//!   `B_j[n] = (1 − q_j)² (n − onset_j + 1) q_j^(n − onset_j)` for n ≥ onset_j (n bins of
//!   delay), 0 before: causal, non-negative, summing to 1 (so a_j is the energy it carries),
//!   rising from its onset to a peak and decaying: the shape of light that took a detour. The
//!   onsets lie on a geometric grid over the scene's scale, each kernel's mean spread
//!   `2 q_j / (1 − q_j)` about half the gap to the next onset, so the kernels tile the delay
//!   axis with a resolution proportional to the delay, from a fraction of a bin to twice the
//!   box size (`transient::trainer::config_for`). A second bounce off another surface arrives
//!   tens of bins after the direct return with little light before it; kernels that all start
//!   at zero delay can only put that energy late by spreading it over the whole gap, which the
//!   histogram loss punishes at the early bins. Being two cascaded first-order recursive
//!   filters and a shift, each kernel is applied to a ray's impulse histogram in O(bins), after
//!   all samples are splatted: O(samples·J + bins·J) per ray, [`LANES`] kernels at a time
//!   ([`Basis::apply_sum`]).
//!
//!   Measured against the four kernels at zero delay this replaced (means 0.02–1 box side),
//!   in one session on the same data, loaded machine: on the two planes of
//!   `tests/cli/tfield.rs` (300 steps) the indirect part held 0.13 (floor) and 0.08 (wall) of
//!   the truth's indirect energy, peaking 15 and 14 bins past the shortest two-bounce path,
//!   where the old kernels held 0.12 and 0.08 peaking 16 and 15 bins past it: the onsets are
//!   not what keeps the indirect part faint there. On the bunny (100 views at 64×64, 120
//!   training seconds, the 50 odd views against the exact split) indirect PSNR rose from 16.1
//!   to 17.5 dB and its energy from 0.39 to 0.59 of the truth's, direct from 27.0 to 28.0 dB,
//!   partly because the grouped kernels make a step cheaper (2288 steps in the 120 s, 1735
//!   before). A per-sample learned delay would make the splat position a network output
//!   (a nonlinear, kinked gradient); a basis over absolute OPL per ray would not be a field
//!   (nothing to carry to a novel view); fixed onsets keep every operator here linear.
//! - [`Irf`]: the SPAD's timing jitter, a Gaussian of σ bins (render.json's `spad.jitter_opl`),
//!   truncated at 3σ and normalised; applied once per ray after accumulation. Symmetric, so its
//!   transpose is itself.
//! - [`HistogramLoss`]: per-bin losses for data with a huge dynamic range.

use serde::{Deserialize, Serialize};

/// The histogram's bins as OPL.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeAxis {
    pub bins: usize,
    pub start_opl: f64,
    pub bin_width_opl: f64,
}

/// Where one sample's light lands on a [`TimeAxis`] ([`TimeAxis::place`]): bin `i` takes
/// 1 − f of it and bin i + 1 takes f (bins outside the window take nothing). Computed once a
/// sample and used by the splats and their transposes alike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Place {
    i: isize,
    f: f32,
}

impl TimeAxis {
    /// The OPL where the last bin ends.
    pub fn end_opl(&self) -> f64 {
        self.start_opl + self.bins as f64 * self.bin_width_opl
    }

    /// Where a sample's light lands: spread evenly over `width` bins of OPL (at most 1)
    /// centred at `opl`, box-binned as the renderer bins a path. A width of 1 is the linear
    /// splat between the two nearest bin centres; narrower spreads land in one bin unless they
    /// straddle its edge. Either way at most two bins receive light.
    #[inline(always)]
    pub fn place(&self, opl: f32, width: f32) -> Place {
        // Clamped so that any OPL (even ±∞ from a degenerate sample) maps to a bin index that
        // cannot overflow; everything outside [−1, bins] is dropped anyway.
        let clamp = |u: f64| (u as f32).clamp(-2.0, self.bins as f32 + 1.0);
        let u = (opl as f64 - self.start_opl) / self.bin_width_opl;
        debug_assert!(!u.is_nan(), "OPL {opl} is NaN");
        if width >= 1.0 {
            // The linear splat (the spread's lower end is the bin coordinate measured from bin
            // 0's centre), in the arithmetic of the models written before spreads narrowed.
            let lo = clamp(u - 0.5);
            let i = lo.floor();
            return Place { i: i as isize, f: lo - i };
        }
        let width = width.max(1e-6);
        let lo = clamp(u - 0.5 * width as f64);
        let i = lo.floor();
        Place { i: i as isize, f: ((lo - i + width - 1.0) / width).clamp(0.0, 1.0) }
    }

    /// Adds `value` at `at` to `hist`.
    #[inline(always)]
    pub fn splat(&self, at: Place, value: f32, hist: &mut [f32]) {
        let Place { i, f } = at;
        let n = self.bins as isize;
        if (0..n).contains(&i) {
            hist[i as usize] += (1.0 - f) * value;
        }
        if (0..n).contains(&(i + 1)) {
            hist[(i + 1) as usize] += f * value;
        }
    }

    /// The transpose of [`TimeAxis::splat`]: ∂(Σ_b g_b hist_b)/∂value.
    #[inline(always)]
    pub fn gather(&self, at: Place, g: &[f32]) -> f32 {
        let Place { i, f } = at;
        let n = self.bins as isize;
        let mut s = 0.0;
        if (0..n).contains(&i) {
            s += (1.0 - f) * g[i as usize];
        }
        if (0..n).contains(&(i + 1)) {
            s += f * g[(i + 1) as usize];
        }
        s
    }

    /// The share of a splat at `at` that lands inside the window (1 inside, 0 outside, a
    /// fraction across its ends): [`TimeAxis::gather`] of a histogram of ones.
    #[inline(always)]
    pub fn mass(&self, at: Place) -> f32 {
        let Place { i, f } = at;
        let n = self.bins as isize;
        let mut s = 0.0;
        if (0..n).contains(&i) {
            s += 1.0 - f;
        }
        if (0..n).contains(&(i + 1)) {
            s += f;
        }
        s
    }

    /// Adds `scale · values[l]` at `at` to lane l of `hist` (bins × [`LANES`], bin-major; see
    /// [`Basis::apply_sum`]), as [`TimeAxis::splat`] does for each lane.
    #[inline(always)]
    pub fn splat_lanes(&self, at: Place, scale: f32, values: &[f32], hist: &mut [f32]) {
        debug_assert!(values.len() <= LANES && hist.len() == self.bins * LANES);
        let Place { i, f } = at;
        let n = self.bins as isize;
        if (0..n).contains(&i) {
            let h = &mut hist[i as usize * LANES..][..values.len()];
            for (o, &v) in h.iter_mut().zip(values) {
                *o += (1.0 - f) * (scale * v);
            }
        }
        if (0..n).contains(&(i + 1)) {
            let h = &mut hist[(i + 1) as usize * LANES..][..values.len()];
            for (o, &v) in h.iter_mut().zip(values) {
                *o += f * (scale * v);
            }
        }
    }

    /// The transpose of [`TimeAxis::splat_lanes`]: per lane l, ∂(Σ_b g_b,l hist_b,l)/∂value_l
    /// into `out` (as many lanes as it is long).
    #[inline(always)]
    pub fn gather_lanes(&self, at: Place, g: &[f32], out: &mut [f32]) {
        debug_assert!(out.len() <= LANES && g.len() == self.bins * LANES);
        let Place { i, f } = at;
        let n = self.bins as isize;
        out.fill(0.0);
        if (0..n).contains(&i) {
            for (o, &v) in out.iter_mut().zip(&g[i as usize * LANES..]) {
                *o += (1.0 - f) * v;
            }
        }
        if (0..n).contains(&(i + 1)) {
            for (o, &v) in out.iter_mut().zip(&g[(i + 1) as usize * LANES..]) {
                *o += f * v;
            }
        }
    }

    /// The OPL of bin `k`'s centre.
    pub fn centre(&self, k: usize) -> f64 {
        self.start_opl + (k as f64 + 0.5) * self.bin_width_opl
    }
}

/// Kernels a group of [`Basis::apply_sum`]: eight f32 fill one AVX2 register.
pub const LANES: usize = 8;

/// The indirect basis: per kernel a decay factor q_j and an onset in whole bins (see the module
/// documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Basis {
    pub decay: Vec<f32>,
    pub onset_bins: Vec<u32>,
}

impl Basis {
    /// Kernels starting at zero delay with the given mean delays in bins (each at least 0.25
    /// bins).
    pub fn with_means(means_bins: &[f64]) -> Basis {
        let kernels: Vec<(u32, f64)> = means_bins.iter().map(|&m| (0, m)).collect();
        Basis::new(&kernels)
    }

    /// Kernels of (onset in bins, mean delay after the onset in bins, at least 0.25).
    pub fn new(kernels: &[(u32, f64)]) -> Basis {
        Basis {
            decay: kernels.iter().map(|&(_, m)| (m.max(0.25) / (2.0 + m.max(0.25))) as f32).collect(),
            onset_bins: kernels.iter().map(|&(d, _)| d).collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.decay.len()
    }

    pub fn is_empty(&self) -> bool {
        self.decay.is_empty()
    }

    /// Convolves `x` with kernel j in place (causal: output bin n sums inputs at n − onset and
    /// before; what is delayed past the end is dropped, as the renderer drops it).
    pub fn apply(&self, j: usize, x: &mut [f32]) {
        let q = self.decay[j];
        let d = (self.onset_bins[j] as usize).min(x.len());
        let n = x.len() - d;
        // Only the first n inputs can land inside the window.
        for _ in 0..2 {
            let mut y = 0.0f32;
            for v in x[..n].iter_mut() {
                y = (1.0 - q) * *v + q * y;
                *v = y;
            }
        }
        x.copy_within(..n, d);
        x[..d].fill(0.0);
    }

    /// The transpose of [`Basis::apply`] in place (anti-causal).
    pub fn apply_transpose(&self, j: usize, g: &mut [f32]) {
        let q = self.decay[j];
        let d = (self.onset_bins[j] as usize).min(g.len());
        let n = g.len() - d;
        g.copy_within(d.., 0);
        g[n..].fill(0.0);
        for _ in 0..2 {
            let mut y = 0.0f32;
            for v in g[..n].iter_mut().rev() {
                y = (1.0 - q) * *v + q * y;
                *v = y;
            }
        }
    }

    /// Groups of [`LANES`] kernels (the last one padded).
    pub fn groups(&self) -> usize {
        self.len().div_ceil(LANES)
    }

    /// Every kernel applied to its own impulse histogram, summed into `out` (bins, overwritten):
    /// `impulses` holds [`Basis::groups`] × bins × [`LANES`] values, kernel j = g·LANES + l's
    /// impulses at `[g][b][l]` (lanes past the last kernel must be zero); it is left holding the
    /// filtered values. The same arithmetic as [`Basis::apply`] on each kernel and a sum over
    /// kernels in order, so the results are the same to the bit, but one pass of the
    /// recursions serves a group's kernels together (their dependency chains interleaved
    /// instead of one after another).
    pub fn apply_sum(&self, impulses: &mut [f32], out: &mut [f32]) {
        let bins = out.len();
        debug_assert_eq!(impulses.len(), self.groups() * bins * LANES);
        out.fill(0.0);
        for (g, x) in impulses.chunks_exact_mut(bins * LANES).enumerate() {
            let q = self.lane_decays(g);
            for _ in 0..2 {
                let mut y = [0.0f32; LANES];
                for v in x.chunks_exact_mut(LANES) {
                    for l in 0..LANES {
                        y[l] = (1.0 - q[l]) * v[l] + q[l] * y[l];
                        v[l] = y[l];
                    }
                }
            }
            for l in 0..LANES.min(self.len() - g * LANES) {
                let d = (self.onset_bins[g * LANES + l] as usize).min(bins);
                for (o, v) in out[d..].iter_mut().zip(x.chunks_exact(LANES)) {
                    *o += v[l];
                }
            }
        }
    }

    /// The transpose of [`Basis::apply_sum`]: `d_impulses` (its layout, overwritten) from
    /// `d_out` (bins).
    pub fn apply_sum_transpose(&self, d_out: &[f32], d_impulses: &mut [f32]) {
        let bins = d_out.len();
        debug_assert_eq!(d_impulses.len(), self.groups() * bins * LANES);
        for (g, x) in d_impulses.chunks_exact_mut(bins * LANES).enumerate() {
            x.fill(0.0);
            for l in 0..LANES.min(self.len() - g * LANES) {
                let d = (self.onset_bins[g * LANES + l] as usize).min(bins);
                for (v, &o) in x.chunks_exact_mut(LANES).zip(&d_out[d..]) {
                    v[l] = o;
                }
            }
            let q = self.lane_decays(g);
            for _ in 0..2 {
                let mut y = [0.0f32; LANES];
                for v in x.chunks_exact_mut(LANES).rev() {
                    for l in 0..LANES {
                        y[l] = (1.0 - q[l]) * v[l] + q[l] * y[l];
                        v[l] = y[l];
                    }
                }
            }
        }
    }

    /// Group g's decay factors, 0 for padding lanes (which then pass zeros through).
    fn lane_decays(&self, g: usize) -> [f32; LANES] {
        let mut q = [0.0f32; LANES];
        for (l, v) in q.iter_mut().enumerate() {
            *v = self.decay.get(g * LANES + l).copied().unwrap_or(0.0);
        }
        q
    }

    /// Kernel j's value at a delay of `n` bins after the direct arrival (for tests and
    /// documentation).
    pub fn kernel(&self, j: usize, n: usize) -> f64 {
        let q = self.decay[j] as f64;
        let Some(k) = n.checked_sub(self.onset_bins[j] as usize) else { return 0.0 };
        (1.0 - q).powi(2) * (k as f64 + 1.0) * q.powi(k as i32)
    }
}

/// The instrument response: a normalised Gaussian of `sigma_bins`, or none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Irf {
    /// Taps at offsets −r..=r bins; empty for no response (a perfect sensor).
    pub taps: Vec<f32>,
}

impl Irf {
    /// A Gaussian of σ bins truncated at 3σ; none below σ = 0.05 bins (under 1e-3 of a bin's
    /// mass would move).
    pub fn gaussian(sigma_bins: f64) -> Irf {
        // NaN is no response either.
        if sigma_bins.is_nan() || sigma_bins < 0.05 {
            return Irf { taps: Vec::new() };
        }
        let r = (3.0 * sigma_bins).ceil() as isize;
        let raw: Vec<f64> = (-r..=r).map(|k| (-0.5 * (k as f64 / sigma_bins).powi(2)).exp()).collect();
        let total: f64 = raw.iter().sum();
        Irf { taps: raw.iter().map(|v| (v / total) as f32).collect() }
    }

    pub fn is_identity(&self) -> bool {
        self.taps.is_empty()
    }

    /// `out = taps ∗ x` with zeros outside the window. The kernel is symmetric, so this is also
    /// its own transpose.
    pub fn apply(&self, x: &[f32], out: &mut [f32]) {
        convolve_symmetric(&self.taps, x, out);
    }
}

/// `out = taps ∗ x` for taps at offsets −r..=r (odd length; empty: the identity), with zeros
/// outside the window. For a symmetric kernel this is its own transpose.
pub fn convolve_symmetric(taps: &[f32], x: &[f32], out: &mut [f32]) {
    if taps.len() <= 1 {
        let w = taps.first().copied().unwrap_or(1.0);
        out.iter_mut().zip(x).for_each(|(o, &v)| *o = w * v);
        return;
    }
    let r = taps.len() / 2;
    let n = x.len();
    let edge = |b: usize| {
        // The taps whose source bin lies inside the window.
        let lo = r.saturating_sub(b);
        let hi = (n + r - b).min(taps.len());
        (lo..hi.max(lo)).map(|k| taps[k] * x[b + k - r]).sum::<f32>()
    };
    if n <= 2 * r {
        out.iter_mut().enumerate().for_each(|(b, o)| *o = edge(b));
        return;
    }
    for b in (0..r).chain(n - r..n) {
        out[b] = edge(b);
    }
    for (o, window) in out[r..n - r].iter_mut().zip(x.windows(taps.len())) {
        *o = window.iter().zip(taps).map(|(a, b)| a * b).sum();
    }
}

/// The widest footprint spread [`footprint_taps`] takes, in bins a side: a pixel whose
/// footprint spans more is seen so obliquely (or across an edge) that its depths say little.
pub const MAX_FOOTPRINT_BINS: f32 = 32.0;

/// The spread in time of a pixel's return over its footprint, as taps at offsets −r..=r bins
/// (symmetric, summing to 1): a box filter's pixel sees a surface whose distance from the
/// camera varies linearly over it, by `widths[0]` and `widths[1]` bins of OPL from one side of
/// the pixel to the other along its two axes, so the OPLs of its footprint's points are the sum
/// of two uniform variables of those widths about the centre ray's. A histogram bin holds its
/// light anywhere inside it (a third uniform, one bin wide), so tap m is the probability that
/// the sum of the three lies in [m − ½, m + ½): the identity at zero widths, and for a plane
/// exact up to where in its bin the return lies. (Without the third uniform, the content of a
/// bin taken to sit at its centre, the bench's bunny scored 33.36 / 24.63 dB direct /
/// indirect against 33.48 / 25.36 with it; `transient::trainer::FOOTPRINT_SPREAD`.) Widths
/// below 10⁻³ bins count as zero; above [`MAX_FOOTPRINT_BINS`] they are capped.
pub fn footprint_taps(widths: [f32; 2], taps: &mut Vec<f32>) {
    taps.clear();
    let mut w: Vec<f64> = vec![1.0];
    for &a in &widths {
        let a = if a.is_finite() { a.abs().min(MAX_FOOTPRINT_BINS) as f64 } else { 0.0 };
        if a >= 1e-3 {
            w.push(a);
        }
    }
    if w.len() == 1 {
        taps.push(1.0);
        return;
    }
    let half: f64 = w.iter().sum::<f64>() / 2.0;
    let r = (half - 0.5).ceil().max(0.0) as isize;
    // The CDF of Σ U(0, w_i) (a sum of uniforms: inclusion–exclusion over the corners),
    // evaluated at x + half so that the sum is centred at zero.
    let n = w.len() as i32;
    let norm: f64 = (1..=n).map(f64::from).product::<f64>() * w.iter().product::<f64>();
    let cdf = |x: f64| -> f64 {
        let x = x + half;
        if x <= 0.0 {
            return 0.0;
        }
        if x >= 2.0 * half {
            return 1.0;
        }
        let mut s = 0.0;
        for mask in 0u32..1 << w.len() {
            let (mut corner, mut sign) = (0.0, 1.0);
            for (i, &wi) in w.iter().enumerate() {
                if mask >> i & 1 == 1 {
                    corner += wi;
                    sign = -sign;
                }
            }
            let d = x - corner;
            if d > 0.0 {
                s += sign * d.powi(n);
            }
        }
        (s / norm).clamp(0.0, 1.0)
    };
    let mut below = cdf(-r as f64 - 0.5);
    for m in -r..=r {
        let above = cdf(m as f64 + 0.5);
        taps.push((above - below) as f32);
        below = above;
    }
    // Symmetric by construction up to rounding; made exactly so (the backward relies on it).
    let len = taps.len();
    for m in 0..len / 2 {
        let v = 0.5 * (taps[m] + taps[len - 1 - m]);
        taps[m] = v;
        taps[len - 1 - m] = v;
    }
}

/// The per-bin loss on normalised histograms (prediction y, target x, both ≥ 0), summed over
/// bins. ε sets the level below which values count as noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum HistogramLoss {
    /// |log(1 + y/ε) − log(1 + x/ε)|: relative error for bins above ε, absolute below.
    LogL1 { epsilon: f32 },
    /// (y^(1/γ) − x^(1/γ))² on y + ε: compresses peaks less than the logarithm.
    PowerL2 { gamma: f32, epsilon: f32 },
    /// (y − x)² / (y' + ε)² with y' the prediction held constant (RawNeRF's relative MSE).
    RelativeMse { epsilon: f32 },
    /// The Poisson deviance of y + ε against x + ε, y − x − (x + ε)·ln((y + ε)/(x + ε)): zero
    /// at y = x, and its gradient (y − x)/(y + ε) has expectation zero over a noisy target at
    /// y = E[x] exactly, so a sparse, noisy tail (a few paths a bin) is fitted at its mean,
    /// however faint. It weighs a residual by about 1/y, as the power loss does, which fits
    /// (E[x^(1/γ)])^γ instead: below the mean by Jensen's inequality, the more so the sparser
    /// the bin. (The deviance of y against x with ε only inside the logarithm, the form before,
    /// has gradient 1 − x/(y + ε) and is least at E[x] − ε: it fitted every bin whose mean is
    /// below ε at zero, and on the bunny the late tail's mean bin is about ε.)
    Poisson { epsilon: f32 },
}

impl Default for HistogramLoss {
    /// The loss that trained best where measured (the `train --loss` help gives the numbers).
    fn default() -> HistogramLoss {
        HistogramLoss::Poisson { epsilon: 1e-4 }
    }
}

impl HistogramLoss {
    /// The loss of one bin and its derivative with respect to the prediction.
    #[inline(always)]
    pub fn eval(&self, y: f32, x: f32) -> (f32, f32) {
        let y = y.max(0.0);
        let x = x.max(0.0);
        match *self {
            HistogramLoss::LogL1 { epsilon } => {
                let e = (y / epsilon).ln_1p() - (x / epsilon).ln_1p();
                (e.abs(), e.signum() * (e != 0.0) as u8 as f32 / (epsilon + y))
            }
            HistogramLoss::PowerL2 { gamma, epsilon } => {
                // d/dy (y + ε)^p = p (y + ε)^p / (y + ε): one power fewer a bin.
                let p = 1.0 / gamma;
                let yp = (y + epsilon).powf(p);
                let e = yp - (x + epsilon).powf(p);
                (e * e, 2.0 * e * p * yp / (y + epsilon))
            }
            HistogramLoss::RelativeMse { epsilon } => {
                let s = 1.0 / ((y + epsilon) * (y + epsilon));
                ((y - x) * (y - x) * s, 2.0 * (y - x) * s)
            }
            HistogramLoss::Poisson { epsilon } => {
                // (y + ε) − (x + ε) − (x + ε)·ln((y + ε)/(x + ε)) ≥ 0, both logarithm's arguments
                // ≥ ε > 0; ln_1p of the relative difference keeps it accurate near y = x.
                let (ye, xe) = (y + epsilon, x + epsilon);
                let l = (y - x) - xe * ((y - x) / xe).ln_1p();
                (l.max(0.0), (y - x) / ye)
            }
        }
    }

    /// A short name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            HistogramLoss::LogL1 { .. } => "log_l1",
            HistogramLoss::PowerL2 { .. } => "power_l2",
            HistogramLoss::RelativeMse { .. } => "relative_mse",
            HistogramLoss::Poisson { .. } => "poisson",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::rng::Rng;

    #[test]
    fn splat_puts_a_bin_centre_in_its_bin_and_conserves_mass_inside() {
        let axis = TimeAxis { bins: 10, start_opl: 2.0, bin_width_opl: 0.1 };
        let splat = |opl: f32, width: f32| {
            let mut h = vec![0.0; 10];
            axis.splat(axis.place(opl, width), 1.0, &mut h);
            h
        };
        // Bin 3's centre is 2.35: all of the value lands in bin 3, at any width.
        for width in [1.0, 0.5, 0.1] {
            let h = splat(2.35, width);
            assert!((h[3] - 1.0).abs() < 1e-5 && h.iter().sum::<f32>() - 1.0 < 1e-5, "{width}: {h:?}");
        }
        // A quarter of a bin past bin 3's centre: linearly ¾ in bin 3 and ¼ in bin 4; spread
        // over half a bin it spans [2.35, 2.40), all inside bin 3; over 0.8 bins, [2.335, 2.415),
        // of which 0.015 / 0.08 lies in bin 4.
        let h = splat(2.375, 1.0);
        assert!((h[3] - 0.75).abs() < 1e-4 && (h[4] - 0.25).abs() < 1e-4, "{h:?}");
        let h = splat(2.375, 0.5);
        assert!((h[3] - 1.0).abs() < 1e-4 && h[4].abs() < 1e-6, "{h:?}");
        let h = splat(2.375, 0.8);
        assert!((h[3] - 0.8125).abs() < 1e-4 && (h[4] - 0.1875).abs() < 1e-4, "{h:?}");
        // Outside the window nothing lands.
        let mut h = vec![0.0; 10];
        for width in [1.0, 0.3] {
            axis.splat(axis.place(1.0, width), 1.0, &mut h);
            axis.splat(axis.place(9.0, width), 1.0, &mut h);
            axis.splat(axis.place(f32::INFINITY, width), 1.0, &mut h);
            axis.splat(axis.place(f32::NEG_INFINITY, width), 1.0, &mut h);
        }
        assert_eq!(h.iter().sum::<f32>(), 0.0);
    }

    #[test]
    fn a_spread_is_a_box_of_its_width_binned_exactly() {
        // Against the overlap of [opl − w/2, opl + w/2] with each bin, computed in f64.
        let axis = TimeAxis { bins: 12, start_opl: 0.5, bin_width_opl: 0.25 };
        let mut rng = Rng::new(11);
        for _ in 0..500 {
            let (opl, width) = (0.6 + 2.6 * rng.uniform() as f64, 0.02 + 0.98 * rng.uniform() as f64);
            let mut h = vec![0.0; 12];
            axis.splat(axis.place(opl as f32, width as f32), 1.0, &mut h);
            let (lo, hi) = (opl - 0.5 * width * 0.25, opl + 0.5 * width * 0.25);
            for (k, &got) in h.iter().enumerate() {
                let (a, b) = (0.5 + 0.25 * k as f64, 0.75 + 0.25 * k as f64);
                let want = (hi.min(b) - lo.max(a)).max(0.0) / (hi - lo);
                assert!((got as f64 - want).abs() < 2e-4, "opl {opl} width {width} bin {k}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn gather_is_the_transpose_of_splat() {
        let axis = TimeAxis { bins: 16, start_opl: -0.3, bin_width_opl: 0.07 };
        let mut rng = Rng::new(3);
        let g: Vec<f32> = (0..16).map(|_| rng.uniform() - 0.5).collect();
        for _ in 0..50 {
            let at = axis.place(-0.5 + rng.uniform() * 1.6, if rng.uniform() < 0.5 { 1.0 } else { rng.uniform() });
            let mut h = vec![0.0; 16];
            axis.splat(at, 1.0, &mut h);
            let dot: f32 = h.iter().zip(&g).map(|(a, b)| a * b).sum();
            assert!((dot - axis.gather(at, &g)).abs() < 1e-6);
            assert!((h.iter().sum::<f32>() - axis.mass(at)).abs() < 1e-6);
        }
    }

    #[test]
    fn basis_kernels_are_causal_unit_area_and_match_their_closed_form() {
        // (onset bins, mean after the onset): one at zero delay, two delayed.
        let kernels = [(0, 0.5), (4, 3.0), (30, 20.0)];
        let basis = Basis::new(&kernels);
        for (j, &(onset, mean_after)) in kernels.iter().enumerate() {
            let mut x = vec![0.0f32; 400];
            x[5] = 1.0;
            basis.apply(j, &mut x);
            assert!(x[..5 + onset as usize].iter().all(|&v| v == 0.0), "causal, nothing before the onset");
            assert!(x[5 + onset as usize] > 0.0, "kernel {j} starts at its onset");
            for n in 0..80 {
                assert!((x[5 + n] as f64 - basis.kernel(j, n)).abs() < 1e-6, "kernel {j} at {n}");
            }
            // Unit area, and the mean delay asked for: onset + Σ n B[n] = onset + 2q/(1−q).
            let area: f64 = x.iter().map(|&v| v as f64).sum();
            let mean: f64 = x.iter().enumerate().map(|(i, &v)| (i as f64 - 5.0) * v as f64).sum::<f64>() / area;
            let want = onset as f64 + mean_after;
            assert!((area - 1.0).abs() < 1e-4, "area {area}");
            assert!((mean - want).abs() < 1e-2 * want + 1e-3, "mean {mean}, want {want}");
        }
    }

    #[test]
    fn the_grouped_kernels_are_the_single_kernels_summed_and_their_transpose() {
        // Ten kernels: a full group of eight and a padded one; onsets from 0 to past the end.
        let kernels: Vec<(u32, f64)> = (0..10).map(|j| ([0, 1, 2, 4, 7, 11, 0, 3, 30, 5][j], 0.5 + j as f64)).collect();
        let basis = Basis::new(&kernels);
        let bins = 24;
        let mut rng = Rng::new(9);
        let x: Vec<Vec<f32>> = (0..10).map(|_| (0..bins).map(|_| rng.uniform()).collect()).collect();
        let mut grouped = vec![0.0f32; basis.groups() * bins * LANES];
        for (j, xj) in x.iter().enumerate() {
            for b in 0..bins {
                grouped[(j / LANES) * bins * LANES + b * LANES + j % LANES] = xj[b];
            }
        }
        let mut out = vec![0.0f32; bins];
        basis.apply_sum(&mut grouped, &mut out);
        let mut want = vec![0.0f32; bins];
        for (j, xj) in x.iter().enumerate() {
            let mut e = xj.clone();
            basis.apply(j, &mut e);
            for (w, v) in want.iter_mut().zip(&e) {
                *w += v;
            }
        }
        assert_eq!(out, want, "the same arithmetic in the same order");
        // ⟨A x, g⟩ = ⟨x, Aᵀ g⟩ over all kernels.
        let g: Vec<f32> = (0..bins).map(|_| rng.uniform() - 0.5).collect();
        let mut dg = vec![1.0f32; basis.groups() * bins * LANES];
        basis.apply_sum_transpose(&g, &mut dg);
        let lhs: f64 = out.iter().zip(&g).map(|(a, b)| (a * b) as f64).sum();
        let mut rhs = 0.0f64;
        for (j, xj) in x.iter().enumerate() {
            for b in 0..bins {
                rhs += (xj[b] * dg[(j / LANES) * bins * LANES + b * LANES + j % LANES]) as f64;
            }
        }
        assert!((lhs - rhs).abs() < 1e-4, "{lhs} vs {rhs}");
        // Padding lanes get no gradient.
        assert!((2..LANES).all(|l| (0..bins).all(|b| dg[bins * LANES + b * LANES + l] == 0.0)));
    }

    #[test]
    fn a_delayed_kernel_drops_what_lands_past_the_window() {
        // An impulse 3 bins before the end of a 12-bin window and a kernel of onset 5: all of
        // it would land past the end, so nothing is left; an onset as long as the window too.
        let basis = Basis::new(&[(5, 1.0), (12, 1.0)]);
        for j in 0..2 {
            let mut x = vec![0.0f32; 12];
            x[9] = 1.0;
            basis.apply(j, &mut x);
            assert!(x.iter().all(|&v| v == 0.0), "kernel {j}: {x:?}");
        }
    }

    #[test]
    fn transposes_match_dense_matrices() {
        // Onsets of none, some and more than all of the window's bins.
        let basis = Basis::new(&[(0, 2.0), (3, 2.0), (13, 1.0)]);
        let irf = Irf::gaussian(1.3);
        let n = 12;
        let mut rng = Rng::new(5);
        let x: Vec<f32> = (0..n).map(|_| rng.uniform()).collect();
        let g: Vec<f32> = (0..n).map(|_| rng.uniform() - 0.5).collect();
        // ⟨A x, g⟩ = ⟨x, Aᵀ g⟩ for both operators.
        for j in 0..basis.len() {
            let mut ax = x.clone();
            basis.apply(j, &mut ax);
            let mut atg = g.clone();
            basis.apply_transpose(j, &mut atg);
            let lhs: f32 = ax.iter().zip(&g).map(|(a, b)| a * b).sum();
            let rhs: f32 = x.iter().zip(&atg).map(|(a, b)| a * b).sum();
            assert!((lhs - rhs).abs() < 1e-5, "kernel {j}: {lhs} vs {rhs}");
            // And the fast operator is the dense matrix of its closed form: (A x)_b =
            // Σ_{i ≤ b} B_j[b − i] x_i.
            for b in 0..n {
                let dense: f64 = (0..=b).map(|i| basis.kernel(j, b - i) * x[i] as f64).sum();
                assert!((ax[b] as f64 - dense).abs() < 1e-5, "kernel {j}, bin {b}");
            }
        }
        let (mut ix, mut ig) = (vec![0.0; n], vec![0.0; n]);
        irf.apply(&x, &mut ix);
        irf.apply(&g, &mut ig);
        let lhs: f32 = ix.iter().zip(&g).map(|(a, b)| a * b).sum();
        let rhs: f32 = x.iter().zip(&ig).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-5);
        // The taps sum to one and are symmetric.
        assert!((irf.taps.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(irf.taps.iter().zip(irf.taps.iter().rev()).all(|(a, b)| a == b));
        assert!(Irf::gaussian(0.0).is_identity());
    }

    #[test]
    fn footprint_taps_are_the_binned_sum_of_uniforms() {
        let mut taps = Vec::new();
        // No spread, NaN and ∞ alike: the identity.
        for w in [[0.0, 0.0], [f32::NAN, 0.0], [f32::INFINITY, f32::NEG_INFINITY], [1e-4, 0.0]] {
            footprint_taps(w, &mut taps);
            assert_eq!(taps, vec![1.0], "{w:?}");
        }
        // Against a dense quadrature of the three uniforms' sum, for widths along one axis,
        // both, below a bin and over many, and past the cap (which must equal the cap).
        let mut rng = Rng::new(17);
        for w in [[0.3, 0.0], [0.0, 2.5], [2.5, 0.7], [7.25, 7.25], [0.02, 11.0], [100.0, 1.0]] {
            footprint_taps(w, &mut taps);
            let len = taps.len();
            assert!(len % 2 == 1, "{w:?}: {len} taps");
            assert!((taps.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{w:?}: {taps:?}");
            assert!(taps.iter().zip(taps.iter().rev()).all(|(a, b)| a == b), "{w:?}");
            assert!(taps.iter().all(|&v| v >= 0.0), "{w:?}");
            let r = (len / 2) as f64;
            let (a, b) = (w[0].min(MAX_FOOTPRINT_BINS) as f64, w[1].min(MAX_FOOTPRINT_BINS) as f64);
            let n = 1_000_000;
            let mut hist = vec![0.0f64; len];
            for _ in 0..n {
                let x =
                    rng.uniform() as f64 - 0.5 + a * (rng.uniform() as f64 - 0.5) + b * (rng.uniform() as f64 - 0.5);
                let m = (x + 0.5).floor() + r;
                assert!((0.0..len as f64).contains(&m), "{w:?}: {x} outside {len} taps");
                hist[m as usize] += 1.0 / n as f64;
            }
            for (m, (&t, &h)) in taps.iter().zip(&hist).enumerate() {
                // 4.5σ of a binomial share of a million draws (about 60 taps are checked).
                let tol = 4.5 * (h.max(1e-4) * (1.0 - h) / n as f64).sqrt() + 1e-5;
                assert!((t as f64 - h).abs() < tol, "{w:?}: tap {m}: {t} vs sampled {h}");
            }
        }
        // The convolution is its own transpose (symmetric taps, zeros outside the window).
        footprint_taps([3.2, 1.1], &mut taps);
        let x: Vec<f32> = (0..9).map(|_| rng.uniform()).collect();
        let g: Vec<f32> = (0..9).map(|_| rng.uniform() - 0.5).collect();
        let (mut kx, mut kg) = (vec![0.0; 9], vec![0.0; 9]);
        convolve_symmetric(&taps, &x, &mut kx);
        convolve_symmetric(&taps, &g, &mut kg);
        let lhs: f32 = kx.iter().zip(&g).map(|(a, b)| a * b).sum();
        let rhs: f32 = x.iter().zip(&kg).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-5, "{lhs} vs {rhs}");
        // Inside the window the mass is kept.
        let mut spike = vec![0.0; 9];
        spike[4] = 1.0;
        convolve_symmetric(&taps, &spike, &mut kx);
        let r = taps.len() / 2;
        assert!((2..=3).contains(&r), "{taps:?}");
        assert!((kx.iter().sum::<f32>() - 1.0).abs() < 1e-6 && kx[4 - r..=4 + r] == taps[..] && kx[0] == 0.0, "{kx:?}");
    }

    /// A bin a few paths reach: 0 in 9 of 10 renders, 1 in the tenth (mean 0.1). The value each
    /// loss fits there (its expectation's minimum, by golden-section search): the Poisson
    /// deviance the mean, the power loss a twelfth of it.
    #[test]
    fn the_poisson_loss_fits_a_sparse_bin_at_its_mean_and_the_power_loss_below() {
        // The minimum of a unimodal `f` on [0, hi], by golden-section search.
        let argmin = |f: &dyn Fn(f32) -> f64, hi: f32| {
            let (mut a, mut b) = (0.0f32, hi);
            for _ in 0..80 {
                let (c, d) = (b - 0.618 * (b - a), a + 0.618 * (b - a));
                if f(c) < f(d) {
                    b = d;
                } else {
                    a = c;
                }
            }
            0.5 * (a + b)
        };
        let fitted =
            |loss: HistogramLoss| argmin(&|y| (0.9 * loss.eval(y, 0.0).0 + 0.1 * loss.eval(y, 1.0).0) as f64, 1.0);
        let poisson = fitted(HistogramLoss::Poisson { epsilon: 1e-4 });
        assert!((poisson - 0.1).abs() < 1e-3, "{poisson}");
        // Below ε too: a bin that holds 1e-3 in one render of twenty (mean 5e-5, half of ε) is
        // fitted at its mean, where the deviance with ε only in the logarithm fitted it at 0.
        let loss = HistogramLoss::Poisson { epsilon: 1e-4 };
        let faint = argmin(&|y| 0.95 * loss.eval(y, 0.0).0 as f64 + 0.05 * loss.eval(y, 1e-3).0 as f64, 1e-3);
        assert!((faint - 5e-5).abs() < 2e-6, "{faint}");
        // The gradient's expectation vanishes at the mean.
        let g = 0.95 * loss.eval(5e-5, 0.0).1 + 0.05 * loss.eval(5e-5, 1e-3).1;
        assert!(g.abs() < 1e-5, "{g}");
        // E[((y + ε)^p − (x + ε)^p)²] is least at (y + ε)^p = E[(x + ε)^p]: with p = 1/2.2 and
        // ε = 1e-4, y = (0.9 ε^p + 0.1 (1 + ε)^p)^2.2 − ε = 0.0083, a twelfth of the mean.
        let (p, e) = (1.0 / 2.2f32, 1e-4f32);
        let want = (0.9 * e.powf(p) + 0.1 * (1.0 + e).powf(p)).powf(2.2) - e;
        let power = fitted(HistogramLoss::PowerL2 { gamma: 2.2, epsilon: e });
        assert!((power - want).abs() < 1e-4 && power < 0.1 / 10.0, "{power} vs {want}");
    }

    #[test]
    fn loss_derivatives_match_finite_differences() {
        for loss in [
            HistogramLoss::LogL1 { epsilon: 1e-2 },
            HistogramLoss::PowerL2 { gamma: 2.2, epsilon: 1e-3 },
            HistogramLoss::RelativeMse { epsilon: 1e-2 },
            HistogramLoss::Poisson { epsilon: 1e-4 },
        ] {
            for (y, x) in [(0.3f32, 0.1f32), (0.02, 0.5), (1.5, 1.2)] {
                let h = 1e-3 * y;
                let (_, d) = loss.eval(y, x);
                let fd = if let HistogramLoss::RelativeMse { epsilon } = loss {
                    // The denominator is held constant: differentiate only the numerator.
                    let s = 1.0 / ((y + epsilon) * (y + epsilon));
                    ((y + h - x).powi(2) - (y - h - x).powi(2)) * s / (2.0 * h)
                } else {
                    (loss.eval(y + h, x).0 - loss.eval(y - h, x).0) / (2.0 * h)
                };
                // f32 differences of values ~1 with h ~1e-3·y: relative error ≲ 1e-3.
                assert!((d - fd).abs() < 2e-3 * d.abs().max(1.0), "{loss:?} at {y}, {x}: {d} vs {fd}");
            }
        }
    }
}

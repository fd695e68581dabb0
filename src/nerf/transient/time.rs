//! The time axis of the transient field: where a sample's light lands in the histogram, the
//! fixed temporal basis of its indirect part, the instrument response, and the histogram losses.
//! Every operator here is linear in its input (the losses aside) and comes with its transpose,
//! which is what the field's backward pass applies; each is tested against a naive dense twin.
//!
//! Conventions (DESIGN.md): time is optical path length (OPL) in scene units; bin k covers
//! `[start_opl + k·bin_width_opl, start_opl + (k+1)·bin_width_opl)`, so its centre is at
//! `start_opl + (k + ½)·bin_width_opl`. A histogram is a slice of `bins` f32 values.
//!
//! - [`TimeAxis::splat`] puts a value at an OPL linearly into the two bins whose centres
//!   bracket it (mass outside the window is dropped, as the renderer drops it); its transpose is
//!   [`TimeAxis::gather`]. One splat a sample keeps the time axis O(samples), not
//!   O(samples × bins).
//! - [`Basis`]: the indirect transient of a sample is Σ_j a_j B_j(τ) over the delay τ after
//!   the sample's direct arrival. B_j is a discrete gamma kernel of shape 2,
//!   `B_j[n] = (1 − q_j)² (n + 1) q_j^n` (n bins of delay), which is causal, non-negative,
//!   sums to 1 (so a_j is the energy it carries), rises from zero delay to a peak and decays:
//!   the shape of light that took a detour. Its means `2 q_j / (1 − q_j)` are spaced
//!   geometrically over the scene's scale, from a fraction of a bin to the box size. Being two
//!   cascaded first-order recursive filters, it is applied to a ray's impulse histogram in
//!   O(bins) per kernel, after all samples are splatted: O(samples·J + bins·J) per ray.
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

impl TimeAxis {
    /// The fractional bin coordinate of `opl`, 0 at the centre of bin 0.
    #[inline(always)]
    fn coordinate(&self, opl: f32) -> (isize, f32) {
        // Clamped so that any OPL (even ±∞ from a degenerate sample) maps to a bin index that
        // cannot overflow; everything outside [−1, bins] is dropped anyway.
        let u = (((opl as f64 - self.start_opl) / self.bin_width_opl - 0.5) as f32).clamp(-2.0, self.bins as f32 + 1.0);
        debug_assert!(!u.is_nan(), "OPL {opl} is NaN");
        let i = u.floor();
        (i as isize, u - i)
    }

    /// Adds `value` at `opl` to `hist`, linearly between the two nearest bin centres.
    #[inline(always)]
    pub fn splat(&self, opl: f32, value: f32, hist: &mut [f32]) {
        let (i, f) = self.coordinate(opl);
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
    pub fn gather(&self, opl: f32, g: &[f32]) -> f32 {
        let (i, f) = self.coordinate(opl);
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

    /// The OPL of bin `k`'s centre.
    pub fn centre(&self, k: usize) -> f64 {
        self.start_opl + (k as f64 + 0.5) * self.bin_width_opl
    }
}

/// The indirect basis: one decay factor q_j a kernel (see the module documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Basis {
    pub decay: Vec<f32>,
}

impl Basis {
    /// Kernels with the given mean delays in bins (each at least 0.25 bins).
    pub fn with_means(means_bins: &[f64]) -> Basis {
        Basis { decay: means_bins.iter().map(|&m| (m.max(0.25) / (2.0 + m.max(0.25))) as f32).collect() }
    }

    pub fn len(&self) -> usize {
        self.decay.len()
    }

    pub fn is_empty(&self) -> bool {
        self.decay.is_empty()
    }

    /// Convolves `x` with kernel j in place (causal: output bin n sums inputs at n and before).
    pub fn apply(&self, j: usize, x: &mut [f32]) {
        let q = self.decay[j];
        for _ in 0..2 {
            let mut y = 0.0f32;
            for v in x.iter_mut() {
                y = (1.0 - q) * *v + q * y;
                *v = y;
            }
        }
    }

    /// The transpose of [`Basis::apply`] in place (anti-causal).
    pub fn apply_transpose(&self, j: usize, g: &mut [f32]) {
        let q = self.decay[j];
        for _ in 0..2 {
            let mut y = 0.0f32;
            for v in g.iter_mut().rev() {
                y = (1.0 - q) * *v + q * y;
                *v = y;
            }
        }
    }

    /// Kernel j's value at a delay of `n` bins (for tests and documentation).
    pub fn kernel(&self, j: usize, n: usize) -> f64 {
        let q = self.decay[j] as f64;
        (1.0 - q).powi(2) * (n as f64 + 1.0) * q.powi(n as i32)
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
        if self.taps.is_empty() {
            out.copy_from_slice(x);
            return;
        }
        let r = (self.taps.len() / 2) as isize;
        let n = x.len() as isize;
        for (b, o) in out.iter_mut().enumerate() {
            let mut s = 0.0;
            for (k, &w) in self.taps.iter().enumerate() {
                let src = b as isize + k as isize - r;
                if (0..n).contains(&src) {
                    s += w * x[src as usize];
                }
            }
            *o = s;
        }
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
}

impl Default for HistogramLoss {
    /// The loss that trained best where measured (the `train --loss` help gives the numbers).
    fn default() -> HistogramLoss {
        HistogramLoss::PowerL2 { gamma: 2.2, epsilon: 1e-4 }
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
                let p = 1.0 / gamma;
                let e = (y + epsilon).powf(p) - (x + epsilon).powf(p);
                (e * e, 2.0 * e * p * (y + epsilon).powf(p - 1.0))
            }
            HistogramLoss::RelativeMse { epsilon } => {
                let s = 1.0 / ((y + epsilon) * (y + epsilon));
                ((y - x) * (y - x) * s, 2.0 * (y - x) * s)
            }
        }
    }

    /// A short name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            HistogramLoss::LogL1 { .. } => "log_l1",
            HistogramLoss::PowerL2 { .. } => "power_l2",
            HistogramLoss::RelativeMse { .. } => "relative_mse",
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
        let mut h = vec![0.0; 10];
        // Bin 3's centre is 2.35: all of the value lands in bin 3.
        axis.splat(2.35, 1.0, &mut h);
        assert!((h[3] - 1.0).abs() < 1e-5 && h.iter().sum::<f32>() - 1.0 < 1e-5);
        // A quarter of a bin past bin 3's centre: ¾ in bin 3, ¼ in bin 4.
        let mut h = vec![0.0; 10];
        axis.splat(2.375, 1.0, &mut h);
        assert!((h[3] - 0.75).abs() < 1e-4 && (h[4] - 0.25).abs() < 1e-4, "{h:?}");
        // Outside the window nothing lands.
        let mut h = vec![0.0; 10];
        axis.splat(1.0, 1.0, &mut h);
        axis.splat(9.0, 1.0, &mut h);
        assert_eq!(h.iter().sum::<f32>(), 0.0);
    }

    #[test]
    fn gather_is_the_transpose_of_splat() {
        let axis = TimeAxis { bins: 16, start_opl: -0.3, bin_width_opl: 0.07 };
        let mut rng = Rng::new(3);
        let g: Vec<f32> = (0..16).map(|_| rng.uniform() - 0.5).collect();
        for _ in 0..50 {
            let opl = -0.5 + rng.uniform() * 1.6;
            let mut h = vec![0.0; 16];
            axis.splat(opl, 1.0, &mut h);
            let dot: f32 = h.iter().zip(&g).map(|(a, b)| a * b).sum();
            assert!((dot - axis.gather(opl, &g)).abs() < 1e-6);
        }
    }

    #[test]
    fn basis_kernels_are_causal_unit_area_and_match_their_closed_form() {
        let basis = Basis::with_means(&[0.5, 3.0, 20.0]);
        for j in 0..basis.len() {
            let mut x = vec![0.0f32; 400];
            x[5] = 1.0;
            basis.apply(j, &mut x);
            assert!(x[..5].iter().all(|&v| v == 0.0), "causal");
            for n in 0..50 {
                assert!((x[5 + n] as f64 - basis.kernel(j, n)).abs() < 1e-6, "kernel {j} at {n}");
            }
            // Unit area, and the mean delay asked for: Σ n B[n] = 2q/(1−q).
            let area: f64 = x.iter().map(|&v| v as f64).sum();
            let mean: f64 = x.iter().enumerate().map(|(i, &v)| (i as f64 - 5.0) * v as f64).sum::<f64>() / area;
            assert!((area - 1.0).abs() < 1e-4, "area {area}");
            assert!((mean - [0.5, 3.0, 20.0][j]).abs() < 1e-2 * [0.5, 3.0, 20.0][j] + 1e-3, "mean {mean}");
        }
    }

    #[test]
    fn transposes_match_dense_matrices() {
        let basis = Basis::with_means(&[2.0]);
        let irf = Irf::gaussian(1.3);
        let n = 12;
        let mut rng = Rng::new(5);
        let x: Vec<f32> = (0..n).map(|_| rng.uniform()).collect();
        let g: Vec<f32> = (0..n).map(|_| rng.uniform() - 0.5).collect();
        // ⟨A x, g⟩ = ⟨x, Aᵀ g⟩ for both operators.
        let mut ax = x.clone();
        basis.apply(0, &mut ax);
        let mut atg = g.clone();
        basis.apply_transpose(0, &mut atg);
        let lhs: f32 = ax.iter().zip(&g).map(|(a, b)| a * b).sum();
        let rhs: f32 = x.iter().zip(&atg).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-5);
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
    fn loss_derivatives_match_finite_differences() {
        for loss in [
            HistogramLoss::LogL1 { epsilon: 1e-2 },
            HistogramLoss::PowerL2 { gamma: 2.2, epsilon: 1e-3 },
            HistogramLoss::RelativeMse { epsilon: 1e-2 },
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

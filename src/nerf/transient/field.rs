//! The time-resolved field: the steady field's hash grid and density MLP (shared density, the
//! same truncated exponential), and a head MLP `[SH₄(d), density features] → hidden → 1 + J`
//! giving per sample a direct response r and J indirect coefficients a_j (softplus, ≥ 0),
//! composited into a ray's histogram by [`TimeModel`]. Forward and backward by hand over blocks
//! of whole rays, as `nerf::field` does (the same kernels, scratch reuse and determinism).
//!
//! Per ray with samples k at distance t_k (scene units), weights w_k = T_k (1 − e^{−σ_k δ_k})
//! (`nerf::composite`, early stop below `stop_transmittance`) and source falloff
//! g_k = (t_ref / t_k)²:
//! - direct(b) = Σ_k w_k g_k r_k S_b(2 t_k), S the linear splat of `time` (the coaxial and the
//!   confocal source both sit at the camera centre, so one bounce at distance t has OPL 2t);
//! - indirect(b) = Σ_j (B_j ∗ e_j)(b), e_j(b) = Σ_k w_k g_k a_kj S_b(2 t_k): each sample's
//!   indirect light is placed after its direct arrival on the delay basis B_j, kernels that
//!   start at onsets from zero delay to twice the box size (`time::Basis`);
//! - measured = IRF ∗ (direct + indirect).
//!
//! Radiometry: the renderer's one-bounce radiance is f·cos θ·I/t² (`render::integrator`: the
//! BRDF f, the cosine between the normal and the direction to the camera, which for a coaxial
//! source is the viewing direction too, and the inverse square of the distance). r learns
//! f·cos θ (a function of position and viewing direction only, scaled by I / (W t_ref²) for
//! the dataset's white level W) and g_k applies the falloff, so the field holds at any camera
//! distance. The indirect light reaching a point from a source at distance t falls about as
//! 1/t² too (the surfaces around the point are at about that distance from the source), so
//! the same g_k scales a_kj: exact for direct light, a first-order model for indirect light.
//!
//! A pixel is the mean of its `rays_per_pixel` rays (the block holds whole pixels), each ray
//! optionally spread in time by the depths its footprint spans, measured from the distance
//! changes to its neighbours in a 2 × 2 quad of rays ([`quad_footprints`], one symmetric
//! convolution a ray, held constant in the backward); its loss (`ray_loss`) is on that mean.
//! Other terms act on a ray itself or on the pixel's split: the distortion loss on the ray's
//! weights ([`distortion`]), space carving ([`space_carving`]), the opacity prior on the ray's
//! weight inside its pixel's direct window ([`opacity_prior`]) and the split prior on the
//! pixel's direct total ([`split_prior`]).
//!
//! Backward: with G(k) the gathered histogram gradients at 2t_k, ∂L/∂r_k = w_k g_k G_d(k),
//! ∂L/∂a_kj = w_k g_k G_j(k), and with q_k = ∂L/∂w_k = g_k (r_k G_d(k) + Σ_j a_kj G_j(k)),
//! ∂L/∂σ_k = δ_k (T_{k+1} q_k − Σ_{i>k} w_i q_i) (the weights' derivative, `composite`).

use serde::{Deserialize, Serialize};

use super::time::{convolve_symmetric, footprint_taps, Basis, HistogramLoss, Irf, Place, TimeAxis, LANES};
use crate::nerf::field::{
    backward_block, fit, forward_block, forward_training_block, reset, sigma_at, Activations, BackwardScratch,
    BlockSamples, Field,
};
use crate::nerf::mlp::{Gemm, CHUNK};
use crate::nerf::sh::SH_DIM;

/// Pre-activation shifts of the head's outputs: softplus(x − 1) ≈ 0.31 for the direct response
/// and softplus(x − 3.7) ≈ 0.024 for each indirect coefficient at initialisation (x ≈ 0), so
/// that the first steps start from a dim direct image and a fainter indirect one (0.2 in all
/// over the eight kernels `transient::trainer` uses) rather than from an indirect part several
/// times brighter than the direct.
const DIRECT_SHIFT: f32 = 1.0;
const INDIRECT_SHIFT: f32 = 3.7;

#[inline(always)]
fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[inline(always)]
fn shift(c: usize) -> f32 {
    if c == 0 {
        DIRECT_SHIFT
    } else {
        INDIRECT_SHIFT
    }
}

/// Everything that turns per-sample outputs into a ray's histogram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimeModel {
    pub axis: TimeAxis,
    pub basis: Basis,
    pub irf: Irf,
    /// t_ref of the falloff g = (t_ref / t)²: the median camera distance to the scene centre,
    /// so that r is about the normalised pixel value on the training ring.
    pub reference_distance: f32,
    /// How many spherical-harmonic bands of the viewing direction the head sees (1–4; the
    /// higher bands' coefficients are zeroed). See [`view_encoding`].
    pub view_bands: u32,
    /// How a sample's light is spread in time ([`SampleSpread`]); model files written before
    /// it have the linear splat.
    #[serde(default)]
    pub spread: SampleSpread,
}

/// How a sample's light is placed on the time axis ([`TimeModel::place`]).
///
/// A sample stands for its march interval [t − δ/2, t + δ/2], OPL [2t − δ, 2t + δ], and the
/// surface that returns its light lies somewhere inside it. The renderer bins each path's OPL
/// into the one bin holding it, so a flat footprint's return fills one bin. The linear splat
/// between the two nearest bin centres is the box of one bin's width: on a march step of half a
/// bin (one bin of OPL) it is the interval itself, but it can never be sharper, and a return
/// that the render holds in one bin the field can only fit as two, by how the sample grid falls.
/// `Interval` spreads the light over the sample's own OPL interval (at most one bin, the width
/// [`TimeAxis::place`] handles), so a finer march step makes a sharper return.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SampleSpread {
    /// Linearly between the two nearest bin centres, whatever the step.
    #[default]
    Linear,
    /// Evenly over the sample's OPL interval 2δ (capped at one bin), box-binned.
    Interval,
}

/// The head's view encoding: SH₄(d) with the bands above `bands` zeroed. Under coaxial light
/// the source direction is the viewing direction, so a Lambertian surface's direct response
/// f·cos θ = (ρ/π)·(n·d) is linear in d: bands 0 and 1 hold it exactly. The higher bands let
/// the head fit each training view's direction separately, which a ring of a few dozen views
/// does not constrain between them.
pub fn view_encoding(sh: &[f32; SH_DIM], bands: u32) -> [f32; SH_DIM] {
    let mut v = *sh;
    v[((bands.clamp(1, 4) as usize).pow(2)).min(SH_DIM)..].fill(0.0);
    v
}

impl TimeModel {
    /// Outputs of the head MLP: the direct response and one coefficient a basis kernel.
    pub fn outputs(&self) -> usize {
        1 + self.basis.len()
    }

    /// Where the light of a sample at distance `t` with march interval `delta` lands.
    #[inline(always)]
    pub fn place(&self, t: f32, delta: f32) -> Place {
        let width = match self.spread {
            SampleSpread::Linear => 1.0,
            SampleSpread::Interval => 2.0 * delta / self.axis.bin_width_opl as f32,
        };
        self.axis.place(2.0 * t, width)
    }

    #[inline(always)]
    fn falloff(&self, t: f32) -> f32 {
        let r = self.reference_distance / t.max(1e-6 * self.reference_distance);
        r * r
    }
}

/// One ray's buffers and results, reused between rays.
#[derive(Default)]
pub struct RayScratch {
    /// The direct histogram (bins).
    pub direct: Vec<f32>,
    /// The indirect histogram (bins), before the instrument response.
    pub indirect: Vec<f32>,
    /// IRF ∗ (direct + indirect): what the sensor records.
    pub measured: Vec<f32>,
    impulses: Vec<f32>,
    total: Vec<f32>,
    weights: Vec<f32>,
    trans_after: Vec<f32>,
    d_total: Vec<f32>,
    d_impulses: Vec<f32>,
    /// ∂L/∂w_k of the terms on the weights themselves ([`distortion`]), added in the backward
    /// when it holds one value a used sample.
    d_weights: Vec<f32>,
}

/// What compositing a ray gives besides its histograms.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RayTotals {
    /// Σ_b direct, Σ_b indirect (inside the window).
    pub direct: f32,
    pub indirect: f32,
    /// Σ w_k: the ray's opacity.
    pub opacity: f32,
    /// Σ w_k t_k / Σ w_k: the ray's mean distance (0 for a ray that meets nothing).
    pub distance: f32,
    /// Samples before the early stop.
    pub used: usize,
}

/// Composites one ray: `heads` holds the activated outputs, `tm.outputs()` a sample.
pub fn ray_forward(
    tm: &TimeModel,
    sigma: &[f32],
    heads: &[f32],
    t: &[f32],
    delta: &[f32],
    stop_transmittance: f32,
    s: &mut RayScratch,
) -> RayTotals {
    let bins = tm.axis.bins;
    let m = tm.outputs();
    let groups = tm.basis.groups();
    let group_len = bins * LANES;
    reset(&mut s.direct, bins, 0.0);
    reset(&mut s.impulses, groups * group_len, 0.0);
    s.weights.clear();
    s.trans_after.clear();
    s.d_weights.clear();
    let mut trans = 1.0f32;
    let mut wt = 0.0f32;
    for k in 0..sigma.len() {
        if trans < stop_transmittance {
            break;
        }
        let next = trans * (-sigma[k] * delta[k]).exp();
        let w = trans - next;
        wt += w * t[k];
        s.weights.push(w);
        s.trans_after.push(next);
        let wg = w * tm.falloff(t[k]);
        let at = tm.place(t[k], delta[k]);
        let h = &heads[k * m..(k + 1) * m];
        tm.axis.splat(at, wg * h[0], &mut s.direct);
        for (g, imp) in s.impulses.chunks_exact_mut(group_len).enumerate() {
            let coefficients = &h[1 + g * LANES..(1 + (g + 1) * LANES).min(m)];
            tm.axis.splat_lanes(at, wg, coefficients, imp);
        }
        trans = next;
    }
    fit(&mut s.indirect, bins);
    tm.basis.apply_sum(&mut s.impulses, &mut s.indirect);
    fit(&mut s.total, bins);
    for b in 0..bins {
        s.total[b] = s.direct[b] + s.indirect[b];
    }
    fit(&mut s.measured, bins);
    tm.irf.apply(&s.total, &mut s.measured);
    RayTotals {
        direct: s.direct.iter().sum(),
        indirect: s.indirect.iter().sum(),
        opacity: 1.0 - trans,
        distance: if trans < 1.0 { wt / (1.0 - trans) } else { 0.0 },
        used: s.weights.len(),
    }
}

/// The backward of [`ray_forward`] (called right after it on the same scratch): from
/// `d_measured` (bins) and `d_direct` (∂L/∂ of the direct histogram's sum, `RayTotals::direct`)
/// to ∂L/∂σ (`d_sigma`) and ∂L/∂(activated head outputs) (`d_heads`), for the used samples;
/// later samples get zeros.
#[allow(clippy::too_many_arguments)]
pub fn ray_backward(
    tm: &TimeModel,
    heads: &[f32],
    t: &[f32],
    delta: &[f32],
    d_measured: &[f32],
    d_direct: f32,
    s: &mut RayScratch,
    d_sigma: &mut [f32],
    d_heads: &mut [f32],
) {
    let bins = tm.axis.bins;
    let m = tm.outputs();
    let group_len = bins * LANES;
    fit(&mut s.d_total, bins);
    // The response is symmetric: its transpose is itself.
    tm.irf.apply(d_measured, &mut s.d_total);
    fit(&mut s.d_impulses, tm.basis.groups() * group_len);
    tm.basis.apply_sum_transpose(&s.d_total, &mut s.d_impulses);
    let used = s.weights.len();
    d_sigma.fill(0.0);
    d_heads.fill(0.0);
    // q_k = ∂L/∂w_k, summed from the back for the transmittance terms.
    let mut suffix = 0.0f32;
    for k in (0..used).rev() {
        let g = tm.falloff(t[k]);
        let at = tm.place(t[k], delta[k]);
        let w = s.weights[k];
        let h = &heads[k * m..(k + 1) * m];
        let dh = &mut d_heads[k * m..(k + 1) * m];
        // ∂L/∂(the ray's direct total) reaches every bin of the direct histogram alike: the
        // splat's mass inside the window.
        let gd = tm.axis.gather(at, &s.d_total) + if d_direct != 0.0 { d_direct * tm.axis.mass(at) } else { 0.0 };
        dh[0] = w * g * gd;
        let mut q = h[0] * gd;
        for (gi, d_imp) in s.d_impulses.chunks_exact(group_len).enumerate() {
            let lanes = (1 + gi * LANES..(1 + (gi + 1) * LANES).min(m)).len();
            let mut gj = [0.0f32; LANES];
            tm.axis.gather_lanes(at, d_imp, &mut gj[..lanes]);
            for (l, &gj) in gj[..lanes].iter().enumerate() {
                let c = 1 + gi * LANES + l;
                dh[c] = w * g * gj;
                q += h[c] * gj;
            }
        }
        q *= g;
        if let Some(dw) = s.d_weights.get(k) {
            q += dw;
        }
        d_sigma[k] = delta[k] * (s.trans_after[k] * q - suffix);
        suffix += w * q;
    }
}

/// The distortion loss of Mip-NeRF 360 (Barron et al. 2022, eq. 15) on the weights of the ray
/// [`ray_forward`] just composited, with distances in units of `unit`:
/// L = Σ_i Σ_j w_i w_j |m_i − m_j| + ⅓ Σ_i w_i² δ_i (m the samples' distances, δ their
/// intervals), times `weight`. It is least when the weight sits in one short interval: an opaque
/// surface. Without it the field can place light that arrives after a surface's return as
/// direct light from density behind the surface (a fuzzy surface) instead of as indirect light
/// from the surface itself. Sets the gradient ∂L/∂w_k that [`ray_backward`] adds to the
/// histogram terms', 2 (m_k W_<k − S_<k + S_>k − m_k W_>k) + ⅔ w_k δ_k with W and S the sums of
/// w and w·m before and after k (samples are in order along the ray), so it costs O(samples).
/// Returns L.
pub fn distortion(t: &[f32], delta: &[f32], unit: f32, weight: f32, s: &mut RayScratch) -> f64 {
    let used = s.weights.len();
    s.d_weights.clear();
    if weight == 0.0 || used == 0 {
        return 0.0;
    }
    let inv = 1.0 / unit as f64;
    let (mut total_w, mut total_s) = (0.0f64, 0.0f64);
    for k in 0..used {
        let w = s.weights[k] as f64;
        total_w += w;
        total_s += w * t[k] as f64 * inv;
    }
    let (mut before_w, mut before_s, mut loss) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..used {
        let (w, m, d) = (s.weights[k] as f64, t[k] as f64 * inv, delta[k] as f64 * inv);
        let after_w = total_w - before_w - w;
        let after_s = total_s - before_s - w * m;
        let spread = m * before_w - before_s + after_s - m * after_w;
        loss += w * spread + w * w * d / 3.0;
        s.d_weights.push((weight as f64 * (2.0 * spread + 2.0 / 3.0 * w * d)) as f32);
        before_w += w;
        before_s += w * m;
    }
    weight as f64 * loss
}

/// Transient NeRF's space carving (Malik et al. 2023, its `space_carving` term) on the ray
/// [`ray_forward`] just composited: L = `weight` · Σ_k w_k e_k, e_k the share of sample k's
/// direct splat that lands in bins where its pixel's target histogram is empty (`empty`: 1 for
/// such a bin, 0 otherwise). A sample there would return light the camera did not see, so the
/// only density the data allows there is dark: the term removes the fog a field starts as
/// (before the first return, around a silhouette, past the last one) without waiting for the
/// histogram loss, which charges such density only through the light it emits, and so without
/// the occupancy grid filling with fog that no cell rises above (its threshold is the cells'
/// mean while nothing is dense). Adds ∂L/∂w_k = `weight` · e_k to the gradient
/// [`distortion`] set (call it after); O(samples). Returns L.
pub fn space_carving(tm: &TimeModel, t: &[f32], delta: &[f32], empty: &[f32], weight: f32, s: &mut RayScratch) -> f64 {
    let used = s.weights.len();
    if weight == 0.0 || used == 0 {
        return 0.0;
    }
    if s.d_weights.len() < used {
        s.d_weights.resize(used, 0.0);
    }
    let mut loss = 0.0f64;
    for k in 0..used {
        let e = tm.axis.gather(tm.place(t[k], delta[k]), empty);
        if e != 0.0 {
            loss += (s.weights[k] * e) as f64;
            s.d_weights[k] += weight * e;
        }
    }
    weight as f64 * loss
}

/// The opacity prior on a ray whose pixel returned direct light ([`ray_forward`] just
/// composited): the pixel's direct light comes from surfaces whose returns span the OPL range
/// `window` (`[lo, hi]`, what the split prior's separator finds, a bin wider each side), so the
/// ray ends there: L = `weight` · (1 − W)², W = Σ w_k over the samples whose OPL 2t_k lies in
/// the window. Without it nothing charges a field for returning a pixel's light from a
/// translucent fog with a bright response (opacity 0.02 and a response fifty times the
/// surface's on the bunny, README session 14): the histograms fix only their product. (Asking
/// for opacity anywhere along the ray instead pushes every sample's density alike, the ones
/// before the surface too, and the field fills with dark fog: session 15.) Adds
/// ∂L/∂w_k = −2 `weight` (1 − W) for the window's samples to the gradient [`distortion`] set
/// (call it after); O(samples). Returns L.
pub fn opacity_prior(weight: f32, t: &[f32], window: [f32; 2], s: &mut RayScratch) -> f64 {
    let used = s.weights.len();
    if weight == 0.0 || used == 0 || !(window[0] < window[1]) {
        return 0.0;
    }
    if s.d_weights.len() < used {
        s.d_weights.resize(used, 0.0);
    }
    let inside = |k: usize| (window[0]..=window[1]).contains(&(2.0 * t[k]));
    let held: f64 = (0..used).filter(|&k| inside(k)).map(|k| s.weights[k] as f64).sum();
    let e = (1.0 - held).max(0.0);
    let d = (-2.0 * weight as f64 * e) as f32;
    for k in (0..used).filter(|&k| inside(k)) {
        s.d_weights[k] += d;
    }
    weight as f64 * e * e
}

/// The least prior direct light (on the white level's scale) of a pixel whose rays
/// [`opacity_prior`] takes: a return brighter than a thousandth of white is a surface.
pub const OPAQUE_DIRECT_LEVEL: f32 = 1e-3;

/// Per bin of `target` 1 where it is empty (no light, ≤ 0) and 0 where it holds light: what
/// [`space_carving`] carves against.
pub fn empty_bins(target: &[f32], out: &mut Vec<f32>) {
    out.clear();
    out.extend(target.iter().map(|&x| if x > 0.0 { 0.0 } else { 1.0 }));
}

/// The split prior's term on a pixel's direct light `direct` (the mean of its rays'
/// [`RayTotals::direct`]) against the prior's `want` (none: no term): weight · (D − D_prior)²
/// and its derivative in D.
pub fn split_prior(direct: f32, want: Option<f32>, weight: f32) -> (f32, f32) {
    match want {
        Some(want) if weight > 0.0 => {
            let e = direct - want;
            (weight * e * e, 2.0 * weight * e)
        }
        _ => (0.0, 0.0),
    }
}

/// The steepest surface whose distance change across a pixel counts as the pixel's footprint
/// (tan of the angle between the surface's normal and the ray: 10, 84°). A steeper step
/// between neighbouring pixels is an edge between two surfaces, where a pixel mixes two returns
/// rather than spanning one surface's depths.
pub const MAX_FOOTPRINT_SLOPE: f32 = 10.0;

/// The least opacity of a ray whose mean distance a footprint takes. (At 0.5 the field learnt
/// to keep the bunny's far floor below it, at 0.1–0.4, where a footprint's spread was in doubt:
/// the spread's on and off are a jump in the loss that no gradient sees.)
pub const MIN_FOOTPRINT_OPACITY: f32 = 1e-3;

/// The distance change from pixel a to its neighbour b (their rays' totals), when both rays
/// end on one surface: both at least half opaque and the change at most
/// [`MAX_FOOTPRINT_SLOPE`] × `pixel_angle` (radians between the two rays) × their distance.
pub fn neighbour_slope(a: &RayTotals, b: &RayTotals, pixel_angle: f32) -> Option<f32> {
    let step = b.distance - a.distance;
    let limit = MAX_FOOTPRINT_SLOPE * pixel_angle * 0.5 * (a.distance + b.distance);
    (a.opacity >= MIN_FOOTPRINT_OPACITY
        && b.opacity >= MIN_FOOTPRINT_OPACITY
        && step.is_finite()
        && step.abs() <= limit)
        .then_some(step)
}

/// The OPL width in bins that a distance change of `step` across a pixel spans (`None`: none).
pub fn footprint_width(step: Option<f32>, bin_width_opl: f64) -> f32 {
    step.map_or(0.0, |d| (2.0 * d.abs() as f64 / bin_width_opl) as f32)
}

/// Per pixel of a 2 × 2 quad (rays at (column, row) (0, 0), (1, 0), (0, 1), (1, 1), in that
/// order) the OPL widths in bins its footprint spans along its two axes
/// ([`time::footprint_taps`](super::time::footprint_taps)), from the distance change to its
/// neighbour in the quad along each axis: a pixel shares its row's and its column's.
pub fn quad_footprints(totals: &[RayTotals], pixel_angle: f32, bin_width_opl: f64) -> [[f32; 2]; 4] {
    let w = |a: usize, b: usize| footprint_width(neighbour_slope(&totals[a], &totals[b], pixel_angle), bin_width_opl);
    let (top, bottom, left, right) = (w(0, 1), w(2, 3), w(0, 2), w(1, 3));
    [[top, left], [top, right], [bottom, left], [bottom, right]]
}

/// The weights of a ray's loss terms besides the per-bin histogram loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TermWeights {
    /// The time-integrated image's squared error (Σ y − Σ x)².
    pub image: f32,
    /// The arrival term: the mean over bins of (C_y(b) − C_x(b))², C the cumulative histogram
    /// (Σ_{i ≤ b}), i.e. the squared Cramér distance of the two histograms per bin.
    pub arrival: f32,
    /// The distortion loss on the ray's weights ([`distortion`]), distances in units of the
    /// time model's reference distance.
    pub distortion: f32,
    /// The split prior: (D − D_prior)² on the pixel's direct light D.
    pub split_prior: f32,
    /// Space carving ([`space_carving`]): the weight a ray puts where its pixel's histogram is
    /// empty.
    pub space_carving: f32,
    /// The opacity prior ([`opacity_prior`]) on rays whose pixel's prior direct light exceeds
    /// [`OPAQUE_DIRECT_LEVEL`] (none without a prior).
    pub opacity: f32,
}

/// The loss of one ray's measured histogram against its target, and its gradient into
/// `d_measured`: (Σ_b loss(y_b, x_b) + w_image · (Σ y − Σ x)² + w_arrival · (1/B) Σ_b
/// (C_y(b) − C_x(b))²) · `scale`. The per-bin losses compress the range (the direct peak against
/// the faint tail), and a compressive loss pays less for leaving a mislocated faint signal out
/// than for putting it a few bins off: the arrival term charges for energy by when it
/// arrives, so light that comes tens of bins late is fitted as late light rather than dropped.
/// Its gradient is ∂/∂y_i = (2 w_arrival / B) Σ_{b ≥ i} (C_y(b) − C_x(b)): two passes, O(bins).
/// Returns (the loss, the image's squared error).
pub fn ray_loss(
    loss: &HistogramLoss,
    measured: &[f32],
    target: &[f32],
    weights: TermWeights,
    scale: f32,
    d_measured: &mut [f32],
) -> (f64, f64) {
    let bins = measured.len();
    let mut hist = 0.0f64;
    let (mut sum_y, mut sum_x) = (0.0f32, 0.0f32);
    // C_y − C_x at each bin, summed and squared.
    let (mut c, mut sum_c, mut sum_c2) = (0.0f64, 0.0f64, 0.0f64);
    for b in 0..bins {
        let (l, d) = loss.eval(measured[b], target[b]);
        hist += l as f64;
        d_measured[b] = d * scale;
        sum_y += measured[b];
        sum_x += target[b];
        c += (measured[b] - target[b]) as f64;
        sum_c += c;
        sum_c2 += c * c;
    }
    let e = sum_y - sum_x;
    let g = 2.0 * weights.image * e * scale;
    let arrival = weights.arrival as f64 / bins.max(1) as f64;
    let ga = 2.0 * arrival * scale as f64;
    // Σ_{b ≥ i} (C_y − C_x)(b) = Σ_b − Σ_{b < i}.
    let (mut c, mut prefix) = (0.0f64, 0.0f64);
    for b in 0..bins {
        d_measured[b] += g + (ga * (sum_c - prefix)) as f32;
        c += (measured[b] - target[b]) as f64;
        prefix += c;
    }
    let total = hist + (weights.image * e * e) as f64 + arrival * sum_c2;
    (total * scale as f64, (e * e) as f64)
}

/// One block of a training batch (as `field::BlockInput`, with histograms as targets).
pub struct BlockInput<'a> {
    pub samples: BlockSamples<'a>,
    /// Per ray its target histogram, `bins` values, normalised by the white level.
    pub target: &'a [f32],
    pub time: &'a TimeModel,
    pub loss: HistogramLoss,
    pub weights: TermWeights,
    pub stop_transmittance: f32,
    /// 1 / pixels in the whole batch: the loss is a mean over pixels.
    pub loss_scale: f32,
    /// Consecutive rays a pixel (the block's rays are whole pixels): the pixel's histogram is
    /// their mean.
    pub rays_per_pixel: usize,
    /// Per pixel the prior's direct light (`data::RenderData::prior_direct`); empty without a
    /// prior.
    pub prior: &'a [f32],
    /// Per pixel the OPL range of the prior's direct light ([`opacity_prior`]); empty without
    /// a prior.
    pub window: &'a [[f32; 2]],
    /// Footprint spreads: the block's rays come in 2 × 2 quads ([`quad_footprints`]), four
    /// one-ray pixels side by side or one pixel's 2 × 2 rays, and this holds per quad the angle
    /// between neighbouring rays; each ray's histogram is spread by the depths of its footprint
    /// ([`time::footprint_taps`](super::time::footprint_taps)) before its pixel's mean, the
    /// taps held constant in the backward. None: no spread.
    pub quads: Option<&'a [f32]>,
}

/// What a block's pass gives besides gradients.
#[derive(Clone, Debug, Default)]
pub struct BlockStats {
    /// Σ over rays of the loss (already scaled).
    pub loss: f64,
    /// Σ over rays of the time-integrated image's squared error.
    pub image_squared_error: f64,
    pub used_samples: usize,
    /// Per pixel of the block: its histogram and image loss, unscaled (`loss_scale` divided
    /// out), for the trainer's error map (`nerf::error_map`).
    pub pixel_loss: Vec<f32>,
}

/// A worker thread's buffers, kept between blocks (see `field::BlockScratch`).
#[derive(Default)]
pub struct BlockScratch {
    acts: Activations,
    ray_of: Vec<u32>,
    heads: Vec<f32>,
    d_heads: Vec<f32>,
    d_sigma: Vec<f32>,
    d_measured: Vec<f32>,
    /// One a ray of the pixel (or quad) being composited.
    rays: Vec<RayScratch>,
    pixel: Vec<f32>,
    /// Per ray of a quad its footprint's taps, and the histogram gradient before them.
    taps: [Vec<f32>; 4],
    d_spread: Vec<f32>,
    back: BackwardScratch,
    /// The block's rays' view encodings (`view_encoding`).
    sh: Vec<[f32; SH_DIM]>,
    /// The current pixel's empty bins (`empty_bins`).
    empty: Vec<f32>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<BlockScratch> = std::cell::RefCell::new(BlockScratch::default());
}

/// Runs `f` on this thread's scratch buffers.
pub fn with_scratch<R>(f: impl FnOnce(&mut BlockScratch) -> R) -> R {
    SCRATCH.with_borrow_mut(f)
}

/// The activated head outputs of block sample i into `out` (m values).
#[inline(always)]
fn heads_at(acts: &Activations, m: usize, i: usize, out: &mut [f32]) {
    let (c, j) = (i / CHUNK, i % CHUNK);
    let raw = acts.colour.last().unwrap();
    for (r, o) in out.iter_mut().enumerate() {
        *o = softplus(raw[c * m * CHUNK + r * CHUNK + j] - shift(r));
    }
}

#[inline(always)]
fn train_block_generic<G: Gemm>(
    field: &Field,
    params: &[f32],
    mlp_t: &[f32],
    input: &BlockInput,
    d_enc: &mut [f32],
    d_mlp: &mut [f32],
    s: &mut BlockScratch,
) -> BlockStats {
    let n = input.samples.positions.len();
    let tm = input.time;
    let m = tm.outputs();
    let bins = tm.axis.bins;
    debug_assert_eq!(field.colour_mlp.dims.last(), Some(&m));
    let BlockScratch {
        acts,
        ray_of,
        heads,
        d_heads,
        d_sigma,
        d_measured,
        rays,
        pixel,
        taps,
        d_spread,
        back,
        sh,
        empty,
    } = s;
    sh.clear();
    sh.extend(input.samples.sh.iter().map(|v| view_encoding(v, tm.view_bands)));
    let samples = BlockSamples { sh, ..input.samples };
    forward_training_block::<G>(field, params, &samples, ray_of, acts);

    reset(heads, n * m, 0.0);
    for i in 0..n {
        heads_at(acts, m, i, &mut heads[i * m..(i + 1) * m]);
    }
    reset(d_heads, n * m, 0.0);
    reset(d_sigma, n, 0.0);
    fit(d_measured, bins);
    let mut stats = BlockStats::default();
    let k = input.rays_per_pixel.max(1);
    let spread = input.quads.is_some();
    debug_assert!(!spread || k == 1 || k == 4);
    // Rays composited together: a pixel's k rays, or a quad's four one-ray pixels.
    let group = if spread { 4 } else { k };
    let pixels_per_group = group / k;
    debug_assert!(input.samples.rays.len().is_multiple_of(group));
    if rays.len() < group {
        rays.resize_with(group, RayScratch::default);
    }
    let inv_k = 1.0 / k as f32;
    let mut sig = Vec::new();
    let mut totals = [RayTotals::default(); 16];
    for (g, group_rays) in input.samples.rays.chunks_exact(group).enumerate() {
        // Each ray composited into its own scratch.
        for (j, &(s0, len)) in group_rays.iter().enumerate() {
            let range = s0 as usize..(s0 + len) as usize;
            sig.clear();
            sig.extend(range.clone().map(|i| sigma_at(acts, i)));
            totals[j] = ray_forward(
                tm,
                &sig,
                &heads[range.start * m..range.end * m],
                &input.samples.t[range.clone()],
                &input.samples.delta[range.clone()],
                input.stop_transmittance,
                &mut rays[j],
            );
            stats.used_samples += totals[j].used;
            stats.loss += distortion(
                &input.samples.t[range.clone()],
                &input.samples.delta[range.clone()],
                tm.reference_distance,
                input.weights.distortion * input.loss_scale * inv_k,
                &mut rays[j],
            );
            if input.weights.space_carving != 0.0 {
                if j % k == 0 {
                    let p = g * pixels_per_group + j / k;
                    empty_bins(&input.target[p * bins..(p + 1) * bins], empty);
                }
                stats.loss += space_carving(
                    tm,
                    &input.samples.t[range.clone()],
                    &input.samples.delta[range.clone()],
                    empty,
                    input.weights.space_carving * input.loss_scale * inv_k,
                    &mut rays[j],
                );
            }
            if input.weights.opacity != 0.0 {
                let p = g * pixels_per_group + j / k;
                if input.prior.get(p).is_some_and(|&d| d > OPAQUE_DIRECT_LEVEL) {
                    stats.loss += opacity_prior(
                        input.weights.opacity * input.loss_scale * inv_k,
                        &input.samples.t[range.clone()],
                        input.window[p],
                        &mut rays[j],
                    );
                }
            }
        }
        if let Some(angles) = input.quads {
            let widths = quad_footprints(&totals[..4], angles[g], tm.axis.bin_width_opl);
            for (j, w) in widths.iter().enumerate() {
                footprint_taps(*w, &mut taps[j]);
            }
        }
        for q in 0..pixels_per_group {
            let p = g * pixels_per_group + q;
            let own = q * k..(q + 1) * k;
            // The pixel: the mean of its rays, each spread by its footprint with footprints.
            reset(pixel, bins, 0.0);
            for j in own.clone() {
                let measured: &[f32] = if spread {
                    fit(d_spread, bins);
                    convolve_symmetric(&taps[j], &rays[j].measured, d_spread);
                    d_spread
                } else {
                    &rays[j].measured
                };
                for (a, b) in pixel.iter_mut().zip(measured) {
                    *a += b * inv_k;
                }
            }
            let direct: f32 = totals[own.clone()].iter().map(|t| t.direct).sum::<f32>() * inv_k;
            let (l, se) = ray_loss(
                &input.loss,
                pixel,
                &input.target[p * bins..(p + 1) * bins],
                input.weights,
                input.loss_scale,
                d_measured,
            );
            stats.loss += l;
            stats.image_squared_error += se;
            stats.pixel_loss.push((l / input.loss_scale.max(f32::MIN_POSITIVE) as f64) as f32);
            if k > 1 {
                d_measured.iter_mut().for_each(|d| *d *= inv_k);
            }
            let (prior_loss, d_direct) = split_prior(direct, input.prior.get(p).copied(), input.weights.split_prior);
            stats.loss += (prior_loss * input.loss_scale) as f64;
            let d_direct = d_direct * input.loss_scale * inv_k;
            for j in own {
                let (s0, len) = group_rays[j];
                let range = s0 as usize..(s0 + len) as usize;
                let hr = range.start * m..range.end * m;
                let d_ray: &[f32] = if spread {
                    // The taps are symmetric: their transpose is themselves.
                    fit(d_spread, bins);
                    convolve_symmetric(&taps[j], d_measured, d_spread);
                    d_spread
                } else {
                    d_measured
                };
                ray_backward(
                    tm,
                    &heads[hr.clone()],
                    &input.samples.t[range.clone()],
                    &input.samples.delta[range.clone()],
                    d_ray,
                    d_direct,
                    &mut rays[j],
                    &mut d_sigma[range.clone()],
                    &mut d_heads[hr],
                );
                for i in range {
                    // dσ/dx = σ (the truncated exponential's straight-through gradient, as `field`).
                    d_sigma[i] *= sigma_at(acts, i);
                }
            }
        }
    }

    let raw = acts.colour.last().unwrap();
    let d_heads = &*d_heads;
    let head_gradient = |c: usize, d_out: &mut [f32]| {
        for j in 0..CHUNK {
            let i = c * CHUNK + j;
            for r in 0..m {
                // softplus' = sigmoid.
                d_out[r * CHUNK + j] = d_heads[i * m + r] * sigmoid(raw[c * m * CHUNK + r * CHUNK + j] - shift(r));
            }
        }
    };
    let head_live = |i: usize| d_heads[i * m..(i + 1) * m].iter().any(|&v| v != 0.0);
    backward_block::<G>(field, mlp_t, acts, input.samples.enc, d_sigma, head_live, head_gradient, d_enc, d_mlp, back);
    stats
}

per_isa! {
    /// Forward and backward of one training block: writes the encoding gradient of the block's
    /// samples to `d_enc` and adds the MLP gradient to `d_mlp` (as `field::train_block`).
    pub fn train_block(
        field: &Field, params: &[f32], mlp_t: &[f32], input: &BlockInput, d_enc: &mut [f32], d_mlp: &mut [f32],
        scratch: &mut BlockScratch,
    ) -> BlockStats = train_block_generic
}

#[inline(always)]
fn query_block_generic<G: Gemm>(
    field: &Field,
    params: &[f32],
    positions: &[[f32; 3]],
    sh: &[[f32; SH_DIM]],
    sigma: &mut [f32],
    heads: &mut [f32],
    scratch: &mut BlockScratch,
) {
    let m = *field.colour_mlp.dims.last().unwrap();
    let sh_of = |i: usize| sh.get(i).copied();
    let acts = &mut scratch.acts;
    forward_block::<G>(field, params, positions, None, &sh_of, true, acts);
    for i in 0..positions.len() {
        sigma[i] = sigma_at(acts, i);
        heads_at(acts, m, i, &mut heads[i * m..(i + 1) * m]);
    }
}

per_isa! {
    /// [`query_block`] on the given scratch buffers.
    fn query_block_isa(
        field: &Field, params: &[f32], positions: &[[f32; 3]], sh: &[[f32; SH_DIM]], sigma: &mut [f32],
        heads: &mut [f32], scratch: &mut BlockScratch,
    ) -> () = query_block_generic
}

/// Evaluates the field at `positions` (a multiple of CHUNK long, one SH encoding a sample):
/// density into `sigma`, the activated head outputs (outputs a sample) into `heads`.
pub fn query_block(
    field: &Field,
    params: &[f32],
    positions: &[[f32; 3]],
    sh: &[[f32; SH_DIM]],
    sigma: &mut [f32],
    heads: &mut [f32],
) {
    with_scratch(|s| query_block_isa(field, params, positions, sh, sigma, heads, s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::field::FieldConfig;
    use crate::nerf::hash_grid::HashGridConfig;
    use crate::nerf::sh::sh4;

    fn tiny(tm: &TimeModel) -> (Field, Vec<f32>) {
        let config = FieldConfig {
            grid: HashGridConfig {
                levels: 4,
                features_per_level: 2,
                log2_table_size: 10,
                base_resolution: 4.0,
                finest_resolution: 32.0,
            },
            hidden_width: 32,
            density_hidden_layers: 1,
            colour_hidden_layers: 1,
        };
        let field = Field::with_outputs(&config, tm.outputs());
        let mut params = field.init_params(1);
        // Larger hash values than the 1e-4 initialisation so that the field varies in space.
        for p in &mut params[..field.density_offset] {
            *p *= 5000.0;
        }
        (field, params)
    }

    fn time_model() -> TimeModel {
        // 32 bins of 0.05 from OPL 0.4: the rays' samples at t ∈ [0.2, 1.0] land at OPL
        // 0.4–2.0, inside the window, the basis spreads them further (some past its end).
        TimeModel {
            axis: TimeAxis { bins: 32, start_opl: 0.4, bin_width_opl: 0.05 },
            // One kernel at zero delay and one starting 5 bins after the direct arrival.
            basis: Basis::new(&[(0, 1.0), (5, 3.0)]),
            irf: Irf::gaussian(1.2),
            reference_distance: 0.6,
            view_bands: 4,
            spread: SampleSpread::Linear,
        }
    }

    /// The block's rays composited from `query_block` and `ray_forward`: their totals and
    /// measured histograms.
    fn composite(field: &Field, params: &[f32], input: &BlockInput) -> Vec<(RayTotals, Vec<f32>, f64)> {
        let n = input.samples.positions.len();
        let tm = input.time;
        let m = tm.outputs();
        let mut sh = vec![[0.0; SH_DIM]; n];
        for (r, &(s, len)) in input.samples.rays.iter().enumerate() {
            sh[s as usize..(s + len) as usize].fill(input.samples.sh[r]);
        }
        let mut sigma = vec![0.0; n];
        let mut heads = vec![0.0; n * m];
        query_block(field, params, input.samples.positions, &sh, &mut sigma, &mut heads);
        let mut ray = RayScratch::default();
        let k = input.rays_per_pixel as f32;
        let bins = tm.axis.bins;
        let mut empty = Vec::new();
        input
            .samples
            .rays
            .iter()
            .enumerate()
            .map(|(r, &(s, len))| {
                let range = s as usize..(s + len) as usize;
                let totals = ray_forward(
                    tm,
                    &sigma[range.clone()],
                    &heads[range.start * m..range.end * m],
                    &input.samples.t[range.clone()],
                    &input.samples.delta[range.clone()],
                    input.stop_transmittance,
                    &mut ray,
                );
                let d = distortion(
                    &input.samples.t[range.clone()],
                    &input.samples.delta[range.clone()],
                    tm.reference_distance,
                    input.weights.distortion * input.loss_scale / k,
                    &mut ray,
                );
                // The ray's pixel: rays come in pixels of k.
                let p = r / input.rays_per_pixel;
                empty_bins(&input.target[p * bins..(p + 1) * bins], &mut empty);
                let c = space_carving(
                    tm,
                    &input.samples.t[range.clone()],
                    &input.samples.delta[range.clone()],
                    &empty,
                    input.weights.space_carving * input.loss_scale / k,
                    &mut ray,
                );
                let o = if input.prior.get(p).is_some_and(|&d| d > OPAQUE_DIRECT_LEVEL) {
                    opacity_prior(
                        input.weights.opacity * input.loss_scale / k,
                        &input.samples.t[range],
                        input.window[p],
                        &mut ray,
                    )
                } else {
                    0.0
                };
                (totals, ray.measured.clone(), d + c + o)
            })
            .collect()
    }

    /// Per pixel of a quad block its footprint's taps, from `composite` at `params`: what
    /// `train_block` computes and holds constant.
    fn quad_taps(field: &Field, params: &[f32], input: &BlockInput) -> Vec<Vec<f32>> {
        let rays = composite(field, params, input);
        let totals: Vec<RayTotals> = rays.iter().map(|r| r.0).collect();
        let mut out = Vec::new();
        for (q, quad) in totals.chunks_exact(4).enumerate() {
            for w in quad_footprints(quad, input.quads.unwrap()[q], input.time.axis.bin_width_opl) {
                let mut taps = Vec::new();
                footprint_taps(w, &mut taps);
                out.push(taps);
            }
        }
        out
    }

    /// The loss recomputed from `composite` (no gradients): each ray spread by its taps (none
    /// given: not spread), a pixel the mean of its `rays_per_pixel` rays.
    fn loss(field: &Field, params: &[f32], input: &BlockInput, taps: &[Vec<f32>]) -> f64 {
        let bins = input.time.axis.bins;
        let k = input.rays_per_pixel;
        let mut d = vec![0.0; bins];
        let mut total = 0.0;
        let rays = composite(field, params, input);
        for (p, pixel_rays) in rays.chunks_exact(k).enumerate() {
            let mut pixel = vec![0.0f32; bins];
            let mut spread = vec![0.0f32; bins];
            let mut direct = 0.0;
            for (j, (totals, measured, dist)) in pixel_rays.iter().enumerate() {
                convolve_symmetric(taps.get(p * k + j).map_or(&[], |t| t), measured, &mut spread);
                pixel.iter_mut().zip(&spread).for_each(|(a, b)| *a += b / k as f32);
                direct += totals.direct / k as f32;
                total += dist;
            }
            let target = &input.target[p * bins..(p + 1) * bins];
            total += ray_loss(&input.loss, &pixel, target, input.weights, input.loss_scale, &mut d).0;
            let prior = split_prior(direct, input.prior.get(p).copied(), input.weights.split_prior).0;
            total += (prior * input.loss_scale) as f64;
        }
        total
    }

    fn check_gradients(loss_kind: HistogramLoss, rays_per_pixel: usize, spread: SampleSpread) {
        check_gradients_of(loss_kind, rays_per_pixel, spread, false)
    }

    /// With `quads`, four one-ray pixels as a 2 × 2 quad of neighbour footprints, the taps
    /// held at the unperturbed parameters' (as the backward holds them).
    fn check_gradients_of(loss_kind: HistogramLoss, rays_per_pixel: usize, spread: SampleSpread, quads: bool) {
        let tm = TimeModel { spread, ..time_model() };
        let (field, params) = tiny(&tm);
        // Rays of 40 and 50 samples along x, padded to a multiple of CHUNK; distances 0.2 … 1.0.
        // A quad: four rays of 40–50 samples at neighbouring heights.
        let lens: &[usize] = if quads { &[40, 44, 46, 50] } else { &[40, 50] };
        let mut positions = Vec::new();
        let mut t = Vec::new();
        let mut rays = Vec::new();
        for (r, &len) in lens.iter().enumerate() {
            rays.push((positions.len() as u32, len as u32));
            let y = if quads { 0.3 + 0.05 * r as f32 } else { 0.3 + 0.3 * r as f32 };
            for k in 0..len {
                positions.push([0.1 + 0.8 * k as f32 / len as f32, y, 0.5]);
                t.push(0.2 + 0.8 * k as f32 / len as f32);
            }
        }
        let padded = positions.len().div_ceil(CHUNK) * CHUNK;
        positions.resize(padded, [0.5; 3]);
        t.resize(padded, 0.0);
        let delta = vec![if quads { 0.05 } else { 0.02 }; padded];
        let sh: Vec<_> = [sh4([0.6, 0.0, 0.8]), sh4([0.0, 1.0, 0.0]), sh4([0.0, 0.6, 0.8]), sh4([1.0, 0.0, 0.0])]
            [..lens.len()]
            .to_vec();
        // Targets: a peak and a tail for one ray, a broad bump for the other (and the quad's
        // other two pixels).
        let bins = tm.axis.bins;
        let mut target = vec![0.0f32; lens.len() * bins];
        target[6] = 0.8;
        target[7] = 0.3;
        target[8..20].fill(0.02);
        target[bins + 10..bins + 18].fill(0.1);
        if quads {
            target[2 * bins + 12] = 0.5;
            target[3 * bins + 4..3 * bins + 9].fill(0.2);
        }
        let mut enc = vec![0.0; padded / CHUNK * field.enc_rows * CHUNK];
        field.grid.encode(&params[..field.density_offset], &positions, &mut enc, field.enc_rows);
        let samples = BlockSamples { positions: &positions, enc: &enc, t: &t, delta: &delta, rays: &rays, sh: &sh };
        // A wide pixel angle: every distance change between the quad's rays is a footprint.
        let angles = [0.5f32];
        let input = BlockInput {
            samples,
            target: &target,
            time: &tm,
            loss: loss_kind,
            weights: TermWeights {
                image: 0.5,
                arrival: 2.0,
                distortion: 0.5,
                split_prior: 3.0,
                space_carving: 4.0,
                opacity: 2.0,
            },
            stop_transmittance: 0.0,
            loss_scale: 0.5,
            rays_per_pixel,
            prior: &[0.2, 0.05, 0.1, 0.3],
            // OPL ranges inside the rays' 0.4 … 2.0, and one pixel without a window.
            window: &[[0.6, 1.2], [0.8, 1.8], [0.4, 1.0], [0.0, 0.0]],
            quads: quads.then_some(&angles[..]),
        };
        let taps = if quads { quad_taps(&field, &params, &input) } else { Vec::new() };
        if quads {
            let spread = taps.iter().filter(|t| t.len() >= 3).count();
            assert!(spread >= 3, "only {spread} of the quad's pixels are spread: {taps:?}");
        }
        let mlp_t = field.transposed_mlp(&params);
        let mut d_enc = vec![0.0; enc.len()];
        let mut d_mlp = vec![0.0; field.n_mlp_params()];
        let stats = with_scratch(|s| train_block(&field, &params, &mlp_t, &input, &mut d_enc, &mut d_mlp, s));
        let base = loss(&field, &params, &input, &taps);
        assert!((stats.loss - base).abs() < 1e-5 * base.max(1e-3), "{} vs {base}", stats.loss);
        let mut grads = vec![0.0; field.n_params];
        field.grid.backward(&positions, &d_enc, field.enc_rows, &mut grads[..field.density_offset]);
        grads[field.density_offset..].copy_from_slice(&d_mlp);

        // Central differences of the f32 forward accumulated in f64, as the steady field's
        // check (`nerf::field`): h = 1e-2 · scale, tolerance 5 % plus an absolute floor (wider
        // than the steady check's: the histogram losses sum 32 bins of f32 rounding).
        let mut checked = 0;
        let mut probe = |j: usize| {
            let h = 1e-2 * params[j].abs().max(0.05);
            let mut p = params.clone();
            p[j] += h;
            let up = loss(&field, &p, &input, &taps);
            p[j] -= 2.0 * h;
            let down = loss(&field, &p, &input, &taps);
            let fd = (up - down) / (2.0 * h as f64);
            let g = grads[j] as f64;
            assert!(
                (g - fd).abs() < 0.05 * fd.abs().max(g.abs()) + 5e-4,
                "{loss_kind:?}: param {j}: backward {g} vs fd {fd}"
            );
            checked += (g.abs() > 1e-3) as usize;
        };
        let hash_touched: Vec<usize> = (0..field.density_offset).filter(|&j| grads[j].abs() > 1e-3).collect();
        for &j in hash_touched.iter().step_by(hash_touched.len() / 15 + 1) {
            probe(j);
        }
        for j in (field.density_offset..field.n_params).step_by(89) {
            probe(j);
        }
        assert!(checked > 15, "only {checked} parameters had a gradient");
    }

    #[test]
    fn whole_field_gradient_matches_finite_differences() {
        // A smooth loss: the L1 losses have kinks that central differences straddle, and the
        // relative MSE holds its denominator constant, so finite differences of their values
        // are not their gradients; `time`'s loss test checks each per-bin derivative, and the
        // chain behind them is the same.
        check_gradients(HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 }, 1, SampleSpread::Linear);
    }

    #[test]
    fn whole_field_gradient_matches_finite_differences_with_interval_spreads() {
        // Samples 0.02 apart spread over 0.8 of a 0.05 bin: most land in one bin, some in two.
        check_gradients(HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 }, 2, SampleSpread::Interval);
    }

    #[test]
    fn whole_field_gradient_matches_finite_differences_with_footprint_spreads() {
        // Four one-ray pixels as a quad, each spread by its footprint's taps.
        check_gradients_of(HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 }, 1, SampleSpread::Interval, true);
    }

    #[test]
    fn whole_field_gradient_matches_finite_differences_with_spread_sub_rays() {
        // The quad's four rays as one pixel, each spread by its sub-footprint's taps.
        check_gradients_of(HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 }, 4, SampleSpread::Interval, true);
    }

    #[test]
    fn whole_field_gradient_matches_finite_differences_with_two_rays_a_pixel() {
        // The two rays as one pixel, its histogram their mean against the first target.
        check_gradients(HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 }, 2, SampleSpread::Linear);
    }

    #[test]
    fn ray_gradient_matches_f64_finite_differences_of_sigma_and_heads() {
        // The compositing into histograms alone, on hand-made σ and heads, against central
        // differences in f64 of the same f32 forward: isolates `ray_backward` from the MLPs.
        // Linearly, and spread over samples' intervals of 0.3 bins.
        for (spread, step) in [(SampleSpread::Linear, 0.035), (SampleSpread::Interval, 0.0075)] {
            check_ray_gradient(TimeModel { spread, ..time_model() }, step);
        }
    }

    fn check_ray_gradient(tm: TimeModel, step: f32) {
        let m = tm.outputs();
        let n = 20;
        let mut rng = crate::nerf::rng::Rng::new(11);
        // Opacities σδ up to 0.14 a sample at either step.
        let sigma: Vec<f32> = (0..n).map(|_| rng.uniform() * 0.14 / step).collect();
        let heads: Vec<f32> = (0..n * m).map(|_| rng.uniform()).collect();
        let t: Vec<f32> = (0..n).map(|k| 0.25 + step * k as f32).collect();
        let delta = vec![step; n];
        let g: Vec<f32> = (0..tm.axis.bins).map(|_| rng.uniform() - 0.5).collect();
        let f = |sigma: &[f32], heads: &[f32]| {
            let mut s = RayScratch::default();
            let totals = ray_forward(&tm, sigma, heads, &t, &delta, 0.0, &mut s);
            // The split prior's path too: 0.7 × the direct total.
            s.measured.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum::<f64>() + 0.7 * totals.direct as f64
        };
        let mut s = RayScratch::default();
        ray_forward(&tm, &sigma, &heads, &t, &delta, 0.0, &mut s);
        let (mut ds, mut dh) = (vec![0.0; n], vec![0.0; n * m]);
        ray_backward(&tm, &heads, &t, &delta, &g, 0.7, &mut s, &mut ds, &mut dh);
        let h = 1e-3f32;
        for k in 0..n {
            let (mut up, mut down) = (sigma.clone(), sigma.clone());
            up[k] += h;
            down[k] -= h;
            let fd = (f(&up, &heads) - f(&down, &heads)) / (2.0 * h as f64);
            // f32 sums of ~30 terms of size ≤ 1: absolute error ~1e-6, over 2h = 2e-3: ~1e-3.
            assert!((ds[k] as f64 - fd).abs() < 2e-3 + 1e-2 * fd.abs(), "d_sigma[{k}] {} vs {fd}", ds[k]);
            for c in 0..m {
                let (mut up, mut down) = (heads.clone(), heads.clone());
                up[k * m + c] += h;
                down[k * m + c] -= h;
                let fd = (f(&sigma, &up) - f(&sigma, &down)) / (2.0 * h as f64);
                assert!((dh[k * m + c] as f64 - fd).abs() < 2e-3 + 1e-2 * fd.abs(), "d_heads[{k}][{c}]");
            }
        }
    }

    #[test]
    fn distortion_gradient_matches_f64_finite_differences_of_sigma() {
        // The distortion loss alone (a zero histogram gradient) through the weights to σ.
        let tm = time_model();
        let n = 24;
        let mut rng = crate::nerf::rng::Rng::new(5);
        let sigma: Vec<f32> = (0..n).map(|_| rng.uniform() * 6.0).collect();
        let heads = vec![0.5; n * tm.outputs()];
        let t: Vec<f32> = (0..n).map(|k| 0.3 + 0.03 * k as f32 + 0.01 * rng.uniform()).collect();
        let delta: Vec<f32> = (0..n).map(|_| 0.02 + 0.02 * rng.uniform()).collect();
        let (unit, weight) = (0.7, 1.5);
        let ray = WeightTerm { tm: &tm, heads: &heads, t: &t, delta: &delta };
        let term = |s: &mut RayScratch| distortion(&t, &delta, unit, weight, s);
        let (ds, dh) = ray.backward(&sigma, term);
        assert!(dh.iter().all(|&v| v == 0.0), "the distortion loss does not depend on the heads");
        // The loss is a few tenths, summed in f64 from f32 weights (~1e-7 relative): the
        // difference quotient's rounding is ~1e-7 / 2e-3, far under the tolerance.
        for (k, fd) in ray.central_differences(&sigma, 1e-3, term).into_iter().enumerate() {
            assert!((ds[k] as f64 - fd).abs() < 1e-3 + 1e-2 * fd.abs(), "d_sigma[{k}] {} vs {fd}", ds[k]);
        }
    }

    /// A term on one ray's weights alone (`distortion`, `opacity_prior`), evaluated after
    /// `ray_forward` on fixed heads and samples, as a function of the samples' σ.
    struct WeightTerm<'a> {
        tm: &'a TimeModel,
        heads: &'a [f32],
        t: &'a [f32],
        delta: &'a [f32],
    }

    impl WeightTerm<'_> {
        fn eval(&self, sigma: &[f32], term: impl Fn(&mut RayScratch) -> f64) -> f64 {
            let mut s = RayScratch::default();
            ray_forward(self.tm, sigma, self.heads, self.t, self.delta, 0.0, &mut s);
            term(&mut s)
        }

        /// ∂term/∂σ and ∂term/∂heads through `ray_backward` (a zero histogram gradient).
        fn backward(&self, sigma: &[f32], term: impl Fn(&mut RayScratch) -> f64) -> (Vec<f32>, Vec<f32>) {
            let mut s = RayScratch::default();
            ray_forward(self.tm, sigma, self.heads, self.t, self.delta, 0.0, &mut s);
            term(&mut s);
            let zero = vec![0.0; self.tm.axis.bins];
            let (mut ds, mut dh) = (vec![0.0; sigma.len()], vec![0.0; self.heads.len()]);
            ray_backward(self.tm, self.heads, self.t, self.delta, &zero, 0.0, &mut s, &mut ds, &mut dh);
            (ds, dh)
        }

        /// The term's central differences in each σ_k at step h, in f64.
        fn central_differences(&self, sigma: &[f32], h: f32, term: impl Fn(&mut RayScratch) -> f64 + Copy) -> Vec<f64> {
            (0..sigma.len())
                .map(|k| {
                    let (mut up, mut down) = (sigma.to_vec(), sigma.to_vec());
                    up[k] += h;
                    down[k] -= h;
                    (self.eval(&up, term) - self.eval(&down, term)) / (2.0 * h as f64)
                })
                .collect()
        }
    }

    #[test]
    fn the_opacity_prior_charges_a_fog_and_density_before_the_window_but_not_a_surface_in_it() {
        // 20 samples at t = 0.30 … 0.49 (OPL 0.60 … 0.98), δ 0.01; the window holds OPL
        // 0.78 … 0.84, samples 9–12.
        let tm = time_model();
        let n = 20;
        let heads = vec![0.5; n * tm.outputs()];
        let t: Vec<f32> = (0..n).map(|k| 0.30 + 0.01 * k as f32).collect();
        let delta = vec![0.01; n];
        let window = [0.775, 0.845];
        let ray = WeightTerm { tm: &tm, heads: &heads, t: &t, delta: &delta };
        let term = |s: &mut RayScratch| opacity_prior(2.0, &t, window, s);
        let prior = |sigma: &[f32]| ray.eval(sigma, term);
        // An opaque surface at sample 10: nothing to pay.
        let mut surface = vec![0.0; n];
        surface[10] = 2000.0;
        assert!(prior(&surface) < 1e-12, "{}", prior(&surface));
        // A fog of opacity 0.02 at the same sample: 2 · 0.98².
        let mut fog = vec![0.0; n];
        fog[10] = -(0.98f32.ln()) / 0.01;
        assert!((prior(&fog) - 2.0 * 0.98f64.powi(2)).abs() < 1e-4, "{}", prior(&fog));
        // The same opaque surface two samples before the window: as though it held nothing.
        let mut early = vec![0.0; n];
        early[6] = 2000.0;
        assert!((prior(&early) - 2.0).abs() < 1e-6, "{}", prior(&early));
        // An empty window asks nothing.
        assert_eq!(ray.eval(&fog, |s| opacity_prior(2.0, &t, [0.0, 0.0], s)), 0.0);

        // Its gradient in σ (through `ray_backward`, a zero histogram gradient) against central
        // differences, at a translucent density everywhere.
        let mut rng = crate::nerf::rng::Rng::new(11);
        let sigma: Vec<f32> = (0..n).map(|_| 2.0 + 8.0 * rng.uniform()).collect();
        let (ds, _) = ray.backward(&sigma, term);
        for (k, fd) in ray.central_differences(&sigma, 1e-2, term).into_iter().enumerate() {
            assert!((ds[k] as f64 - fd).abs() < 1e-4 + 1e-2 * fd.abs(), "d_sigma[{k}] {} vs {fd}", ds[k]);
        }
        // Density before the window lowers what reaches it (a positive gradient), density in it
        // raises what it holds (negative), density behind it does nothing.
        assert!(ds[..9].iter().all(|&g| g > 0.0) && ds[9..13].iter().all(|&g| g < 0.0), "{ds:?}");
        assert!(ds[13..].iter().all(|&g| g == 0.0), "{ds:?}");
    }

    #[test]
    fn distortion_prefers_one_opaque_interval_to_the_same_opacity_spread_out() {
        // The same total weight 0.99, once in one interval of 0.02 and once over five at
        // 0.02 apart: L = ⅓ w² δ = 0.00653 for the first; the spread one pays for the
        // distances between its samples (Σ_ij w_i w_j |m_i − m_j| = 0.0314 here) on top.
        let tm = time_model();
        let heads = vec![0.5; 5 * tm.outputs()];
        let t = [0.50, 0.52, 0.54, 0.56, 0.58];
        let delta = [0.02; 5];
        let mut s = RayScratch::default();
        ray_forward(&tm, &[230.0, 0.0, 0.0, 0.0, 0.0], &heads, &t, &delta, 0.0, &mut s);
        let sharp = distortion(&t, &delta, 1.0, 1.0, &mut s);
        assert!((sharp - 0.99f64.powi(2) * 0.02 / 3.0).abs() < 1e-5, "{sharp}");
        // Five equal weights of 0.198: σ_k δ = −ln(1 − 0.198 / T_k).
        let mut sigma = [0.0f32; 5];
        let mut trans = 1.0f64;
        for v in &mut sigma {
            *v = (-(1.0 - 0.198 / trans).ln() / 0.02) as f32;
            trans -= 0.198;
        }
        ray_forward(&tm, &sigma, &heads, &t, &delta, 0.0, &mut s);
        let spread = distortion(&t, &delta, 1.0, 1.0, &mut s);
        let pairs: f64 =
            (0..5).flat_map(|i| (0..5).map(move |j| 0.198f64 * 0.198 * 0.02 * (i as f64 - j as f64).abs())).sum();
        let want = pairs + 5.0 * 0.198f64.powi(2) * 0.02 / 3.0;
        assert!((spread - want).abs() < 1e-4 && spread > 4.0 * sharp, "{spread} vs {want}, sharp {sharp}");
    }

    #[test]
    fn the_arrival_term_charges_a_bin_early_return_by_its_mass() {
        // y: 1 in bin 3; x: 1 in bin 2. C_y − C_x is −1 at bin 2 and 0 elsewhere: the arrival
        // term is w/B · 1 = 2/8; the image term 0 (same totals). Its gradient at bin i is
        // (2w/B) Σ_{b ≥ i} (C_y − C_x)(b): −4/8 for i ≤ 2, 0 after; with the per-bin loss's on top.
        let (mut y, mut x) = (vec![0.0f32; 8], vec![0.0f32; 8]);
        y[3] = 1.0;
        x[2] = 1.0;
        let loss = HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 };
        let mut d_plain = vec![0.0; 8];
        let (plain, _) = ray_loss(
            &loss,
            &y,
            &x,
            TermWeights {
                image: 1.0,
                arrival: 0.0,
                distortion: 0.0,
                split_prior: 0.0,
                space_carving: 0.0,
                opacity: 0.0,
            },
            1.0,
            &mut d_plain,
        );
        let mut d = vec![0.0; 8];
        let (with, se) = ray_loss(
            &loss,
            &y,
            &x,
            TermWeights {
                image: 1.0,
                arrival: 2.0,
                distortion: 0.0,
                split_prior: 0.0,
                space_carving: 0.0,
                opacity: 0.0,
            },
            1.0,
            &mut d,
        );
        assert!(se == 0.0 && (with - plain - 0.25).abs() < 1e-9, "{with} vs {plain}");
        for i in 0..8 {
            let want = if i <= 2 { -0.5 } else { 0.0 };
            assert!((d[i] - d_plain[i] - want).abs() < 1e-6, "bin {i}: {} vs {}", d[i] - d_plain[i], want);
        }
    }

    #[test]
    fn footprints_take_a_surface_s_slope_and_not_an_edge_or_an_empty_ray() {
        let ray = |distance: f32, opacity: f32| RayTotals { distance, opacity, ..RayTotals::default() };
        // A quad on a plane tilted along x: the distance grows 0.03 a pixel along the row and
        // 0.01 along the column, so a pixel spans 2 × 0.03 of OPL one way and 2 × 0.01 the other.
        let plane = [ray(2.0, 1.0), ray(2.03, 1.0), ray(2.01, 1.0), ray(2.04, 1.0)];
        let angle = 0.01;
        for w in quad_footprints(&plane, angle, 0.02) {
            assert!((w[0] - 3.0).abs() < 1e-3 && (w[1] - 1.0).abs() < 1e-3, "{w:?}");
        }
        // A step of 0.5 between neighbours at distance 2 is past 10 pixel angles of slope: an
        // edge, no spread along that axis (and the quad's other axis keeps its own).
        let edge = [ray(2.0, 1.0), ray(2.5, 1.0), ray(2.01, 1.0), ray(2.51, 1.0)];
        for w in quad_footprints(&edge, angle, 0.02) {
            assert!(w[0] == 0.0 && (w[1] - 1.0).abs() < 1e-3, "{w:?}");
        }
        // A ray that meets nothing, or a NaN distance, spreads nothing.
        let empty = [ray(2.0, 1.0), ray(0.0, 0.0), ray(2.01, 1.0), ray(f32::NAN, 1.0)];
        let w = quad_footprints(&empty, angle, 0.02);
        assert_eq!(w[0][0], 0.0);
        assert_eq!(w[3], [0.0, 0.0]);
        assert!((w[0][1] - 1.0).abs() < 1e-3);
        // A faint ray still has a distance: the spread's on and off must not hinge on opacity.
        assert!(neighbour_slope(&ray(2.0, 0.05), &ray(2.01, 0.05), angle).is_some());
    }

    #[test]
    fn an_opaque_sample_lands_at_twice_its_distance_with_the_falloff() {
        // One opaque sample at t = 0.6 = t_ref: all its weight (1) × g (1) × r lands at OPL 1.2,
        // the centre of bin (1.2 − 0.4)/0.05 − 0.5 = 15.5, so half in bin 15, half in 16
        // (before the IRF; measured keeps the sum).
        let mut tm = time_model();
        tm.irf = Irf::gaussian(0.0);
        let heads = [0.5, 0.0, 0.0];
        let mut s = RayScratch::default();
        let out = ray_forward(&tm, &[1e4], &heads, &[0.6], &[1.0], 1e-4, &mut s);
        assert!((s.direct[15] - 0.25).abs() < 1e-4 && (s.direct[16] - 0.25).abs() < 1e-4, "{:?}", s.direct);
        assert!((out.direct - 0.5).abs() < 1e-4 && out.indirect == 0.0 && out.used == 1);
        // At 1.5 times the distance (OPL 1.8, still inside the window) the falloff is 1/2.25.
        let out = ray_forward(&tm, &[1e4], &heads, &[0.9], &[1.0], 1e-4, &mut s);
        assert!((out.direct - 0.5 / 2.25).abs() < 1e-4, "{}", out.direct);
        // Spread over its interval instead: a sample of δ = 0.01 at t = 0.61 covers OPL
        // [1.21, 1.23], inside bin 16 = [1.20, 1.25): all of it lands there. Linearly it would
        // put a fifth in bin 17.
        tm.spread = SampleSpread::Interval;
        ray_forward(&tm, &[1e4], &heads, &[0.61], &[0.01], 1e-4, &mut s);
        let want = 0.5 * (0.6f32 / 0.61).powi(2);
        assert!((s.direct[16] - want).abs() < 1e-4 && s.direct[15] == 0.0 && s.direct[17] == 0.0, "{:?}", s.direct);
    }
}

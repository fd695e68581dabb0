//! Volume-rendering compositing along one ray (Max 1995; the NeRF quadrature), forward and
//! backward, as nerfacc's `render_weight_from_density` + `accumulate_along_rays`.
//!
//! For samples k = 0..n along a ray with density σ_k (1/scene unit), interval length δ_k
//! (scene units) and colour c_k: α_k = 1 − exp(−σ_k δ_k), transmittance T_0 = 1,
//! T_{k+1} = T_k · (1 − α_k), weight w_k = T_k α_k, and the pixel
//! C = Σ_k w_k c_k + T_n · background. Compositing stops early once T drops below
//! `stop_transmittance` (the rest would add less than that to the pixel); the ray then ends
//! there, T_n being the transmittance at the stop, and the backward pass differentiates exactly
//! that truncated sum.
//!
//! Backward (with g = ∂L/∂C): ∂L/∂c_k = w_k g and, since ∂T_i/∂σ_k = −δ_k T_i for i > k,
//! ∂L/∂σ_k = δ_k · (T_{k+1} g·c_k − g·(C − Σ_{i≤k} w_i c_i)).

/// What compositing one ray gives.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Composited {
    pub colour: [f32; 3],
    /// Σ w_k = 1 − T_n: the ray's opacity.
    pub opacity: f32,
    /// Σ w_k t_k / Σ w_k: the expected depth of the opaque part (0 when fully transparent).
    pub depth: f32,
    /// Samples before the early stop (the rest have zero weight and zero gradient).
    pub used: usize,
}

/// Composites one ray. `t` are the sample distances (used for depth only).
pub fn forward(
    sigma: &[f32],
    rgb: &[[f32; 3]],
    delta: &[f32],
    t: &[f32],
    background: [f32; 3],
    stop_transmittance: f32,
) -> Composited {
    let mut trans = 1.0f32;
    let mut colour = [0f32; 3];
    let mut depth = 0.0;
    let mut used = 0;
    for k in 0..sigma.len() {
        if trans < stop_transmittance {
            break;
        }
        let next = trans * (-sigma[k] * delta[k]).exp();
        let w = trans - next;
        for c in 0..3 {
            colour[c] += w * rgb[k][c];
        }
        depth += w * t[k];
        trans = next;
        used = k + 1;
    }
    let opacity = 1.0 - trans;
    for c in 0..3 {
        colour[c] += trans * background[c];
    }
    Composited { colour, opacity, depth: if opacity > 0.0 { depth / opacity } else { 0.0 }, used }
}

/// The gradients of a loss with gradient `d_colour` at the pixel with respect to each sample's
/// density and colour. `out` is the forward result for the same inputs; samples from `out.used`
/// on get zero.
pub fn backward(
    sigma: &[f32],
    rgb: &[[f32; 3]],
    delta: &[f32],
    out: &Composited,
    d_colour: [f32; 3],
    d_sigma: &mut [f32],
    d_rgb: &mut [[f32; 3]],
) {
    let dot = |a: [f32; 3]| a[0] * d_colour[0] + a[1] * d_colour[1] + a[2] * d_colour[2];
    let total = dot(out.colour);
    let mut trans = 1.0f32;
    let mut prefix = 0.0f32;
    for k in 0..sigma.len() {
        if k >= out.used {
            d_sigma[k] = 0.0;
            d_rgb[k] = [0.0; 3];
            continue;
        }
        let next = trans * (-sigma[k] * delta[k]).exp();
        let w = trans - next;
        let gc = dot(rgb[k]);
        prefix += w * gc;
        d_sigma[k] = delta[k] * (next * gc - (total - prefix));
        d_rgb[k] = [w * d_colour[0], w * d_colour[1], w * d_colour[2]];
        trans = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::rng::Rng;

    /// The f64 reference: the same quadrature in double precision, no early stop.
    fn forward_reference(sigma: &[f64], rgb: &[[f64; 3]], delta: &[f64], bg: [f64; 3]) -> [f64; 3] {
        let mut trans = 1.0;
        let mut c = [0.0; 3];
        for k in 0..sigma.len() {
            let next = trans * (-sigma[k] * delta[k]).exp();
            for i in 0..3 {
                c[i] += (trans - next) * rgb[k][i];
            }
            trans = next;
        }
        [c[0] + trans * bg[0], c[1] + trans * bg[1], c[2] + trans * bg[2]]
    }

    #[test]
    fn hand_computed_two_samples() {
        // σδ = ln 2 for both: α = ½, T = 1, ½, ¼; w = ½, ¼. Colours red then green on a blue
        // background: C = (½, ¼, ¼), opacity ¾, depth (½·1 + ¼·2)/¾ = 4/3.
        let l2 = std::f32::consts::LN_2;
        let out =
            forward(&[l2, l2], &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], &[1.0, 1.0], &[1.0, 2.0], [0.0, 0.0, 1.0], 0.0);
        for (a, b) in out.colour.iter().zip([0.5, 0.25, 0.25]) {
            assert!((a - b).abs() < 1e-6);
        }
        assert!((out.opacity - 0.75).abs() < 1e-6 && (out.depth - 4.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn gradient_matches_f64_finite_differences() {
        let mut rng = Rng::new(9);
        let n = 24;
        let sigma: Vec<f32> = (0..n).map(|_| rng.uniform() * 3.0).collect();
        let delta: Vec<f32> = (0..n).map(|_| 0.05 + rng.uniform() * 0.1).collect();
        let t: Vec<f32> = (0..n).map(|k| k as f32).collect();
        let rgb: Vec<[f32; 3]> = (0..n).map(|_| [rng.uniform(), rng.uniform(), rng.uniform()]).collect();
        let bg = [0.2, 0.5, 0.9];
        let g = [0.3, -0.7, 1.1];
        let out = forward(&sigma, &rgb, &delta, &t, bg, 0.0);
        assert_eq!(out.used, n);
        let (mut ds, mut dc) = (vec![0.0; n], vec![[0.0; 3]; n]);
        backward(&sigma, &rgb, &delta, &out, g, &mut ds, &mut dc);

        let s64: Vec<f64> = sigma.iter().map(|&v| v as f64).collect();
        let d64: Vec<f64> = delta.iter().map(|&v| v as f64).collect();
        let c64: Vec<[f64; 3]> = rgb.iter().map(|c| c.map(|v| v as f64)).collect();
        let bg64 = bg.map(|v| v as f64);
        let loss = |s: &[f64], c: &[[f64; 3]]| {
            let col = forward_reference(s, c, &d64, bg64);
            (0..3).map(|i| col[i] * g[i] as f64).sum::<f64>()
        };
        let h = 1e-6;
        for k in 0..n {
            let (mut up, mut down) = (s64.clone(), s64.clone());
            up[k] += h;
            down[k] -= h;
            let fd = (loss(&up, &c64) - loss(&down, &c64)) / (2.0 * h);
            // f32 running sums over 24 samples of values ≤ ~2: absolute error ≲ 1e-6; FD error
            // (h² · third derivative) ≲ 1e-11.
            assert!((ds[k] as f64 - fd).abs() < 2e-6, "d_sigma[{k}] {} vs {fd}", ds[k]);
            for i in 0..3 {
                let (mut up, mut down) = (c64.clone(), c64.clone());
                up[k][i] += h;
                down[k][i] -= h;
                let fd = (loss(&s64, &up) - loss(&s64, &down)) / (2.0 * h);
                assert!((dc[k][i] as f64 - fd).abs() < 2e-6, "d_rgb[{k}][{i}]");
            }
        }
    }

    #[test]
    fn early_stop_truncates_consistently() {
        // An opaque first sample (σδ = 20, T after it 2e-9) stops the ray: the second sample
        // gets no weight and no gradient, and no NaN appears for an infinite density either.
        for s0 in [20.0, f32::INFINITY, 1e30] {
            let sigma = [s0, 5.0];
            let rgb = [[0.5; 3], [1.0; 3]];
            let out = forward(&sigma, &rgb, &[1.0, 1.0], &[0.0, 1.0], [0.0; 3], 1e-4);
            assert_eq!(out.used, 1);
            let (mut ds, mut dc) = ([9.0; 2], [[9.0; 3]; 2]);
            backward(&sigma, &rgb, &[1.0, 1.0], &out, [1.0; 3], &mut ds, &mut dc);
            assert!(ds.iter().all(|v| v.is_finite()) && out.colour.iter().all(|v| v.is_finite()));
            assert_eq!((ds[1], dc[1]), (0.0, [0.0; 3]));
        }
    }

    #[test]
    fn empty_ray_shows_the_background() {
        let out = forward(&[], &[], &[], &[], [0.1, 0.2, 0.3], 1e-4);
        assert_eq!(out.colour, [0.1, 0.2, 0.3]);
        assert_eq!((out.opacity, out.used), (0.0, 0));
    }
}

//! Adam (Kingma & Ba 2015) with bias correction, as PyTorch's `torch.optim.Adam` computes it,
//! and the learning-rate schedule of nerfacc's Instant-NGP example.
//!
//! NGP settings (Müller et al. 2022, §4): β1 = 0.9, β2 = 0.99, ε = 1e-15, learning rate 1e-2;
//! L2 weight decay 1e-6 on the MLP weights only (the hash tables are sparse: decaying entries no
//! ray touched would only add noise). The update is elementwise, so it runs in parallel chunks
//! and stays deterministic; the gradient is zeroed in the same pass.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> AdamConfig {
        AdamConfig { lr: 1e-2, beta1: 0.9, beta2: 0.99, eps: 1e-15, weight_decay: 1e-6 }
    }
}

/// Adam's moments and step count.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
}

impl Adam {
    pub fn new(n: usize) -> Adam {
        Adam { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// One step at learning rate `lr`: updates `params` from `grads` and zeroes `grads`. Weight
    /// decay (`config.weight_decay · p` added to the gradient) applies from index `decay_from` on.
    pub fn step(&mut self, config: &AdamConfig, lr: f32, params: &mut [f32], grads: &mut [f32], decay_from: usize) {
        self.t += 1;
        let (b1, b2) = (config.beta1, config.beta2);
        let c1 = 1.0 - (b1 as f64).powi(self.t as i32) as f32;
        let c2 = 1.0 - (b2 as f64).powi(self.t as i32) as f32;
        // p −= lr · (m/c1) / (√(v/c2) + ε) = (lr/c1) · m / (√v/√c2 + ε)
        let step = lr / c1;
        let inv_sqrt_c2 = 1.0 / c2.sqrt();
        const BLOCK: usize = 1 << 14;
        params
            .par_chunks_mut(BLOCK)
            .zip(grads.par_chunks_mut(BLOCK))
            .zip(self.m.par_chunks_mut(BLOCK).zip(self.v.par_chunks_mut(BLOCK)))
            .enumerate()
            .for_each(|(b, ((p, g), (m, v)))| {
                // Two branch-free runs (without and with weight decay) so that each vectorises.
                let split = decay_from.saturating_sub(b * BLOCK).min(p.len());
                let update = |p: &mut [f32], g: &mut [f32], m: &mut [f32], v: &mut [f32], decay: f32| {
                    let n = p.len();
                    let (g, m, v) = (&mut g[..n], &mut m[..n], &mut v[..n]);
                    for i in 0..n {
                        let gi = g[i] + decay * p[i];
                        m[i] = b1 * m[i] + (1.0 - b1) * gi;
                        v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                        p[i] -= step * m[i] / (v[i].sqrt() * inv_sqrt_c2 + config.eps);
                        g[i] = 0.0;
                    }
                };
                let (p0, p1) = p.split_at_mut(split);
                let (g0, g1) = g.split_at_mut(split);
                let (m0, m1) = m.split_at_mut(split);
                let (v0, v1) = v.split_at_mut(split);
                update(p0, g0, m0, v0, 0.0);
                update(p1, g1, m1, v1, config.weight_decay);
            });
    }
}

/// The learning-rate multiplier at training progress `step` of `total`: a linear warm-up from
/// 0.01 over the first 100 steps, then ×0.33 at 50 %, 75 % and 90 % of the run (nerfacc's
/// `LinearLR` + `MultiStepLR`). `progress` ∈ [0, 1] replaces step/total when a time budget
/// rather than a step count ends the run.
pub fn lr_factor(step: u64, progress: f64) -> f32 {
    let warm = if step < 100 { 0.01 + 0.99 * step as f32 / 100.0 } else { 1.0 };
    let decays = [0.5, 0.75, 0.9].iter().filter(|&&m| progress >= m).count();
    warm * 0.33f32.powi(decays as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_hand_computed_step() {
        // p = 1, lr = 0.1, β = (0.9, 0.99), ε = 1e-8, no decay.
        // Step 1, g = 0.5: m = 0.05, v = 0.0025, m̂ = 0.5, v̂ = 0.25, p = 1 − 0.1·0.5/(0.5+1e-8)
        //   = 0.9000000020.
        // Step 2, g = −0.25: m = 0.045 − 0.025 = 0.02 (still positive: momentum keeps p going
        //   down), v = 0.002475 + 0.000625 = 0.0031, m̂ = 0.02/0.19 = 0.10526316,
        //   v̂ = 0.0031/0.0199 = 0.15577889, √v̂ = 0.39468834,
        //   p = 0.9 − 0.1 · 0.10526316/0.39468834 = 0.87333006.
        let config = AdamConfig { lr: 0.1, beta1: 0.9, beta2: 0.99, eps: 1e-8, weight_decay: 0.0 };
        let mut adam = Adam::new(1);
        let mut p = [1.0f32];
        let mut g = [0.5f32];
        adam.step(&config, 0.1, &mut p, &mut g, usize::MAX);
        assert_eq!(g[0], 0.0);
        // f32 rounding of the few operations: ≲ 1e-7 relative.
        assert!((p[0] - 0.9).abs() < 2e-7, "{}", p[0]);
        g[0] = -0.25;
        adam.step(&config, 0.1, &mut p, &mut g, usize::MAX);
        assert!((p[0] - 0.873_330_06).abs() < 5e-7, "{}", p[0]);
    }

    #[test]
    fn weight_decay_applies_only_past_the_offset() {
        // With a zero gradient, only the decayed parameter moves (towards 0, by ≈ lr).
        let config = AdamConfig { weight_decay: 0.1, ..AdamConfig::default() };
        let mut adam = Adam::new(2);
        let mut p = [1.0f32, 1.0];
        adam.step(&config, 0.01, &mut p, &mut [0.0, 0.0], 1);
        assert_eq!(p[0], 1.0);
        assert!((p[1] - 0.99).abs() < 1e-6, "{}", p[1]);
    }

    #[test]
    fn schedule() {
        assert!((lr_factor(0, 0.0) - 0.01).abs() < 1e-7);
        assert_eq!(lr_factor(100, 0.1), 1.0);
        assert!((lr_factor(5000, 0.8) - 0.33 * 0.33).abs() < 1e-6);
    }
}

//! A small deterministic random number generator (SplitMix64) for the NeRF: ray selection,
//! stratified jitter, occupancy-grid probes and initialisation. Every stream is derived from
//! (seed, purpose, index) with [`Rng::stream`], so results do not depend on thread count or on
//! which thread handled which ray.

use crate::converters::hash::{mix64 as mix, splitmix64, GOLDEN_GAMMA};

/// SplitMix64 (Steele, Lea, Flood 2014): 64 bits of state, passes BigCrush, trivially seedable.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng { state: seed }
    }

    /// An independent stream for (`seed`, `purpose`, `index`): the three are mixed through the
    /// SplitMix finaliser so that nearby indices give unrelated sequences.
    pub fn stream(seed: u64, purpose: u64, index: u64) -> Rng {
        let mut r = Rng::new(seed ^ mix(purpose.wrapping_mul(GOLDEN_GAMMA)));
        r.state ^= mix(index.wrapping_add(0xD1B5_4A32_D192_ED03));
        Rng { state: mix(r.state) }
    }

    pub fn next_u64(&mut self) -> u64 {
        splitmix64(&mut self.state)
    }

    /// Uniform in [0, 1) with 24 bits of precision.
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform integer in [0, n) (n > 0), by 128-bit multiply (Lemire), bias below 2^-32.
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(7, 1, 3).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::stream(7, 1, 3).next_u64(), Rng::stream(7, 1, 4).next_u64());
        assert_ne!(Rng::stream(7, 1, 3).next_u64(), Rng::stream(7, 2, 3).next_u64());
    }

    #[test]
    fn uniform_mean_is_one_half() {
        // 10^5 draws of U[0,1): the mean's standard error is 0.29/sqrt(1e5) ≈ 9e-4; 5e-3 is > 5σ.
        let mut r = Rng::new(1);
        let mean: f64 = (0..100_000).map(|_| r.uniform() as f64).sum::<f64>() / 1e5;
        assert!((mean - 0.5).abs() < 5e-3, "{mean}");
        assert!((0..1000).all(|_| r.below(10) < 10));
    }
}

//! Random streams and the exact samplers the SPAD model draws from.
//!
//! Each pixel of each view gets its own stream seeded from (seed, view index, pixel index), as
//! pbrt seeds its samplers, so noisy renders depend on the seed only — not on the thread count,
//! the order pixels are visited, or which views were already done by an earlier run. The
//! generator is SplitMix64 (Steele, Lea & Flood 2014), which passes BigCrush and whose state is a
//! single counter; we own it and the samplers so that a seed means the same noise in every build
//! (a sampler crate is free to change its algorithms between versions).
//!
//! Samplers: Poisson by inversion below mean 10 and by Hörmann's PTRS ("The transformed rejection
//! method for generating Poisson random variables", 1993) above; binomial by geometric skipping,
//! exact and O(min(np, n(1−p))) per draw, which is what a pile-up histogram costs anyway.

/// A SplitMix64 stream.
#[derive(Clone, Debug)]
pub struct Stream {
    state: u64,
}

use crate::converters::hash::{mix64 as mix, splitmix64, GOLDEN_GAMMA};

impl Stream {
    /// The stream of (seed, view, pixel): the three are hashed in turn, so neighbouring pixels
    /// and seeds start far apart.
    pub fn new(seed: u64, view: u64, pixel: u64) -> Stream {
        let a = mix(seed.wrapping_add(GOLDEN_GAMMA));
        let b = mix(a ^ view.wrapping_mul(0xd1b5_4a32_d192_ed03));
        Stream { state: mix(b ^ pixel.wrapping_mul(0x8cb9_2ba7_2f3d_8dd7)) }
    }

    pub fn next_u64(&mut self) -> u64 {
        splitmix64(&mut self.state)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in (0, 1]: safe to take the logarithm of.
    pub fn uniform_open0(&mut self) -> f64 {
        1.0 - self.uniform()
    }

    /// A Poisson count of mean `mean` (≥ 0; 0 gives 0).
    pub fn poisson(&mut self, mean: f64) -> u64 {
        debug_assert!(mean >= 0.0 && mean.is_finite(), "poisson mean {mean}");
        if mean <= 0.0 {
            0
        } else if mean < 10.0 {
            self.poisson_inversion(mean)
        } else {
            self.poisson_ptrs(mean)
        }
    }

    fn poisson_inversion(&mut self, mean: f64) -> u64 {
        let u = self.uniform();
        let mut k = 0u64;
        let mut p = (-mean).exp();
        let mut cdf = p;
        // The tail beyond k = 1000 has probability far below 2^-53 for mean < 10.
        while u > cdf && k < 1000 {
            k += 1;
            p *= mean / k as f64;
            cdf += p;
        }
        k
    }

    fn poisson_ptrs(&mut self, mean: f64) -> u64 {
        let slam = mean.sqrt();
        let loglam = mean.ln();
        let b = 0.931 + 2.53 * slam;
        let a = -0.059 + 0.02483 * b;
        let inv_alpha = 1.1239 + 1.1328 / (b - 3.4);
        let vr = 0.9277 - 3.6224 / (b - 2.0);
        loop {
            let u = self.uniform() - 0.5;
            let v = self.uniform();
            let us = 0.5 - u.abs();
            let k = ((2.0 * a / us + b) * u + mean + 0.43).floor();
            if us >= 0.07 && v <= vr {
                return k as u64;
            }
            if k < 0.0 || (us < 0.013 && v > us) {
                continue;
            }
            if v.ln() + inv_alpha.ln() - (a / (us * us) + b).ln() <= -mean + k * loglam - ln_factorial(k as u64) {
                return k as u64;
            }
        }
    }

    /// A binomial count of `n` trials of success probability `p` (clamped to [0, 1]).
    pub fn binomial(&mut self, n: u64, p: f64) -> u64 {
        if n == 0 || p <= 0.0 {
            return 0;
        }
        if p >= 1.0 {
            return n;
        }
        if p > 0.5 {
            return n - self.binomial(n, 1.0 - p);
        }
        // Failures before each success are geometric: floor(ln U / ln(1 − p)).
        let log_q = (-p).ln_1p();
        let mut successes = 0u64;
        let mut position = 0u64;
        loop {
            let skip = (self.uniform_open0().ln() / log_q).floor();
            if skip >= (n - position) as f64 {
                return successes;
            }
            position += skip as u64 + 1;
            successes += 1;
            if position >= n {
                return successes;
            }
        }
    }
}

/// ln(k!): exact sums below 20, Stirling's series (error below 1e-12) above.
pub fn ln_factorial(k: u64) -> f64 {
    if k < 20 {
        return (2..=k).map(|i| (i as f64).ln()).sum();
    }
    let x = k as f64 + 1.0;
    (x - 0.5) * x.ln() - x + 0.5 * (2.0 * std::f64::consts::PI).ln() + 1.0 / (12.0 * x) - 1.0 / (360.0 * x.powi(3))
        + 1.0 / (1260.0 * x.powi(5))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sample mean and variance of `n` draws.
    fn moments(n: usize, mut draw: impl FnMut() -> f64) -> (f64, f64) {
        let xs: Vec<f64> = (0..n).map(|_| draw()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        (mean, var)
    }

    #[test]
    fn streams_depend_on_every_seed_part() {
        let first = |s: u64, v: u64, p: u64| Stream::new(s, v, p).next_u64();
        let base = first(1, 2, 3);
        assert_ne!(base, first(2, 2, 3));
        assert_ne!(base, first(1, 3, 3));
        assert_ne!(base, first(1, 2, 4));
        assert_eq!(base, first(1, 2, 3));
    }

    #[test]
    fn ln_factorial_is_continuous_across_the_switch() {
        // 20! = 2432902008176640000 exactly; Stirling must agree to 1e-12 relative.
        let exact = (1..=20u64).map(|i| (i as f64).ln()).sum::<f64>();
        assert!((ln_factorial(20) - exact).abs() < 1e-10, "{}", ln_factorial(20) - exact);
        assert!((ln_factorial(19) - (exact - 20f64.ln())).abs() < 1e-12);
    }

    #[test]
    fn poisson_has_its_mean_and_variance_on_both_sides_of_the_switch() {
        // With n = 40 000 draws the sample mean has standard error sqrt(λ/n) and the sample
        // variance sqrt(2λ²/n) (Gaussian approximation, λ ≥ 3 here): 5 standard errors make a
        // false failure a one-in-a-million event while a wrong algorithm misses by far more.
        let n = 40_000;
        for (i, &lambda) in [3.0, 9.99, 10.0, 37.5, 1e4].iter().enumerate() {
            let mut s = Stream::new(7, i as u64, 0);
            let (mean, var) = moments(n, || s.poisson(lambda) as f64);
            let se_mean = (lambda / n as f64).sqrt();
            let se_var = (2.0 * lambda * lambda / n as f64).sqrt();
            assert!((mean - lambda).abs() < 5.0 * se_mean, "λ={lambda}: mean {mean}");
            assert!((var - lambda).abs() < 5.0 * se_var, "λ={lambda}: variance {var}");
        }
        let mut s = Stream::new(1, 1, 1);
        assert_eq!(s.poisson(0.0), 0);
    }

    #[test]
    fn binomial_has_its_mean_and_variance() {
        let n_draws = 20_000;
        for (i, &(n, p)) in [(10u64, 0.3), (1000, 0.001), (5000, 0.02), (200, 0.9)].iter().enumerate() {
            let mut s = Stream::new(11, i as u64, 5);
            let (mean, var) = moments(n_draws, || s.binomial(n, p) as f64);
            let (m, v) = (n as f64 * p, n as f64 * p * (1.0 - p));
            // Same 5-standard-error argument as for Poisson; the variance's standard error is
            // about sqrt(2/N)·v for these near-Gaussian counts.
            assert!((mean - m).abs() < 5.0 * (v / n_draws as f64).sqrt(), "({n},{p}): mean {mean}");
            assert!((var - v).abs() < 5.0 * (2.0 / n_draws as f64).sqrt() * v, "({n},{p}): var {var}");
        }
        let mut s = Stream::new(0, 0, 0);
        assert_eq!(s.binomial(17, 1.0), 17);
        assert_eq!(s.binomial(17, 0.0), 0);
        assert_eq!(s.binomial(0, 0.5), 0);
    }
}

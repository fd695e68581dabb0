//! Random numbers and sample patterns for the path tracer: a PCG32 stream per pixel, seeded
//! from (pixel, view, seed) so that images never depend on the thread count or the tile order;
//! correlated multi-jittered (stratified) 2D samples for the pixel position and the first
//! bounce; and the direction samplers (cosine hemisphere, GGX normals) the BSDFs use.
//!
//! References: M. O'Neill, "PCG: A Family of Simple Fast Space-Efficient Statistically Good
//! Algorithms for Random Number Generation" (2014); A. Kensler, "Correlated Multi-Jittered
//! Sampling", Pixar Technical Memo 13-01 (2013); B. Walter et al., "Microfacet Models for
//! Refraction through Rough Surfaces", EGSR 2007 (GGX).
//!
//! All samples are in [0, 1); directions are unit vectors in the frame they are built in.

use glam::Vec3;

/// The first output of a SplitMix64 stream started at `z`: a bijective 64-bit mix used to
/// derive independent seeds (`converters::hash`).
pub fn mix64(z: u64) -> u64 {
    let mut state = z;
    crate::converters::hash::splitmix64(&mut state)
}

/// The 64-bit key of one pixel of one view of one render seed. Every random decision made for
/// that pixel derives from it, so results are identical for any tiling or thread count.
pub fn pixel_key(pixel: u64, view: u64, seed: u64) -> u64 {
    mix64(mix64(mix64(seed) ^ view) ^ pixel)
}

/// PCG32 (XSH-RR output, 64-bit LCG state).
#[derive(Clone, Debug)]
pub struct Pcg32 {
    state: u64,
    inc: u64,
}

impl Pcg32 {
    /// A stream seeded from `key`; `stream` selects one of 2^63 independent sequences.
    pub fn new(key: u64, stream: u64) -> Pcg32 {
        let mut rng = Pcg32 { state: 0, inc: (stream << 1) | 1 };
        rng.next_u32();
        rng.state = rng.state.wrapping_add(key);
        rng.next_u32();
        rng
    }

    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        let rot = (old >> 59) as u32;
        xorshifted.rotate_right(rot)
    }

    /// A uniform float in [0, 1) with 24 random bits (never rounds up to 1).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    pub fn next_2d(&mut self) -> [f32; 2] {
        [self.next_f32(), self.next_f32()]
    }
}

/// Kensler's hashed permutation of `i` in [0, len) under pattern `p`.
fn permute(mut i: u32, len: u32, p: u32) -> u32 {
    debug_assert!(len > 0 && i < len);
    if len == 1 {
        return 0;
    }
    let mut w = len - 1;
    w |= w >> 1;
    w |= w >> 2;
    w |= w >> 4;
    w |= w >> 8;
    w |= w >> 16;
    // Cycle-walking: the hash is a bijection on [0, w], repeated until it lands inside [0, len).
    loop {
        i ^= p;
        i = i.wrapping_mul(0xe170_893d);
        i ^= p >> 16;
        i ^= (i & w) >> 4;
        i ^= p >> 8;
        i = i.wrapping_mul(0x0929_eb3f);
        i ^= p >> 23;
        i ^= (i & w) >> 1;
        i = i.wrapping_mul(1 | p >> 27);
        i = i.wrapping_mul(0x6935_fa69);
        i ^= (i & w) >> 11;
        i = i.wrapping_mul(0x74dc_b303);
        i ^= (i & w) >> 2;
        i = i.wrapping_mul(0x9e50_1cc3);
        i ^= (i & w) >> 2;
        i = i.wrapping_mul(0xc860_a3df);
        i &= w;
        i ^= i >> 5;
        if i < len {
            break;
        }
    }
    (i.wrapping_add(p)) % len
}

/// Kensler's hashed float in [0, 1) of `i` under pattern `p`.
fn hashed_f32(mut i: u32, p: u32) -> f32 {
    i ^= p;
    i ^= i >> 17;
    i ^= i >> 10;
    i = i.wrapping_mul(0xb365_34e5);
    i ^= i >> 12;
    i ^= i >> 21;
    i = i.wrapping_mul(0x93fc_4795);
    i ^= 0xdf6e_307f;
    i ^= i >> 17;
    i = i.wrapping_mul(1 | p >> 18);
    (i >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Sample `s` of `n` of a correlated multi-jittered 2D pattern `p` (Kensler 2013): the `n`
/// points are stratified in x, in y and on an m×⌈n/m⌉ grid (m = ⌊√n⌋), for any `n`.
pub fn cmj_2d(s: u32, n: u32, p: u32) -> [f32; 2] {
    debug_assert!(n > 0 && s < n);
    let m = ((n as f32).sqrt() as u32).max(1);
    let rows = n.div_ceil(m);
    let s = permute(s, n, p.wrapping_mul(0x5163_3e2d));
    let sx = permute(s % m, m, p.wrapping_mul(0x68bc_21eb));
    let sy = permute(s / m, rows, p.wrapping_mul(0x02e5_be93));
    let jx = hashed_f32(s, p.wrapping_mul(0x967a_889b));
    let jy = hashed_f32(s, p.wrapping_mul(0x368c_c8b7));
    // In f64, then rounded to an f32 that stays inside its stratum: at 4096 samples f32 has
    // only 12 bits left for the jitter, and rounding up would move a sample to the next stratum.
    let x = (sx as f64 + (sy as f64 + jx as f64) / rows as f64) / m as f64;
    let y = (s as f64 + jy as f64) / n as f64;
    [inside(x, (sx + 1) as f64 / m as f64), inside(y, (s + 1) as f64 / n as f64)]
}

/// `v` as f32, stepped down while it rounds to `upper` or above (and below 1).
fn inside(v: f64, upper: f64) -> f32 {
    let mut f = (v as f32).min(ONE_MINUS_EPSILON);
    while f as f64 >= upper && f > 0.0 {
        f = f32::from_bits(f.to_bits() - 1);
    }
    f
}

/// The largest f32 below 1.
pub const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

/// An orthonormal frame around unit `n` (Duff et al., "Building an Orthonormal Basis,
/// Revisited", JCGT 2017): returns (t, b) with t × b = n.
pub fn frame(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x), Vec3::new(b, sign + n.y * n.y * a, -n.y))
}

/// A cosine-weighted direction about unit `n` (pdf = cos θ / π), via Malley's method.
pub fn cosine_hemisphere(n: Vec3, u: [f32; 2]) -> Vec3 {
    let r = u[0].sqrt();
    let phi = std::f32::consts::TAU * u[1];
    let (sin_phi, cos_phi) = phi.sin_cos();
    let z = (1.0 - u[0]).max(0.0).sqrt();
    let (t, b) = frame(n);
    (t * (r * cos_phi) + b * (r * sin_phi) + n * z).normalize()
}

/// A GGX-distributed half vector about unit `n` for roughness `alpha` (pdf = D(h)·cos θ_h).
pub fn ggx_half_vector(n: Vec3, alpha: f32, u: [f32; 2]) -> Vec3 {
    let tan2 = alpha * alpha * u[0] / (1.0 - u[0]).max(1e-12);
    let cos_theta = 1.0 / (1.0 + tan2).sqrt();
    let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
    let phi = std::f32::consts::TAU * u[1];
    let (sin_phi, cos_phi) = phi.sin_cos();
    let (t, b) = frame(n);
    (t * (sin_theta * cos_phi) + b * (sin_theta * sin_phi) + n * cos_theta).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cmj_is_stratified_in_each_axis_for_any_count() {
        for n in [1u32, 2, 3, 7, 16, 100, 4096] {
            for p in [0u32, 1, 0xdead_beef] {
                let mut xs = vec![false; n as usize];
                let mut ys = vec![false; n as usize];
                for s in 0..n {
                    let [x, y] = cmj_2d(s, n, p);
                    assert!((0.0..1.0).contains(&x) && (0.0..1.0).contains(&y), "{x} {y}");
                    // Each of the n horizontal strata [k/n, (k+1)/n) holds exactly one y.
                    let ky = ((y as f64 * n as f64) as usize).min(n as usize - 1);
                    assert!(!ys[ky], "n={n} p={p}: two samples in y stratum {ky}");
                    ys[ky] = true;
                    let m = ((n as f32).sqrt() as u32).max(1);
                    let kx = ((x as f64 * m as f64) as usize).min(m as usize - 1);
                    xs[kx] = true;
                }
                let m = ((n as f32).sqrt() as usize).max(1);
                assert!(xs[..m].iter().all(|&b| b), "n={n}: an x column of {m} is empty");
            }
        }
    }

    #[test]
    fn pcg_streams_differ_and_are_uniform() {
        let mut a = Pcg32::new(pixel_key(0, 0, 1), 0);
        let mut b = Pcg32::new(pixel_key(1, 0, 1), 0);
        let va: Vec<u32> = (0..8).map(|_| a.next_u32()).collect();
        let vb: Vec<u32> = (0..8).map(|_| b.next_u32()).collect();
        assert_ne!(va, vb);
        // The mean of 100k uniforms is 0.5 within 5 standard errors (σ = 1/√12/√n ≈ 9.1e-4).
        let mut rng = Pcg32::new(7, 3);
        let mean: f64 = (0..100_000).map(|_| rng.next_f32() as f64).sum::<f64>() / 1e5;
        assert!((mean - 0.5).abs() < 5.0 * 9.2e-4, "{mean}");
    }

    #[test]
    fn frames_are_orthonormal_and_cosine_samples_have_mean_cos_two_thirds() {
        for n in [Vec3::Z, -Vec3::Z, Vec3::X, Vec3::new(0.3, -0.5, 0.81).normalize()] {
            let (t, b) = frame(n);
            assert!(t.dot(n).abs() < 1e-6 && b.dot(n).abs() < 1e-6 && t.dot(b).abs() < 1e-6);
            assert!((t.cross(b) - n).length() < 1e-5);
            // E[cos θ] under the cosine pdf is ∫cos²θ/π dω = 2/3.
            let mut rng = Pcg32::new(11, 0);
            let mean: f64 =
                (0..20_000).map(|_| cosine_hemisphere(n, rng.next_2d()).dot(n) as f64).sum::<f64>() / 20_000.0;
            // σ of cos θ is √(1/2 − 4/9) ≈ 0.236; 5σ/√n ≈ 0.0083.
            assert!((mean - 2.0 / 3.0).abs() < 0.0085, "{mean}");
        }
    }
}

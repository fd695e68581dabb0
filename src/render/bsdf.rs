//! Monochrome BSDFs for the path tracer: the scene's [`Material`]s reduced to luminance and to
//! one closed set of lobes (Lambertian, a Lambertian base under a Fresnel-weighted coat, a
//! Fresnel-weighted metal), with evaluation for next-event estimation and importance sampling
//! for path continuation.
//!
//! Conventions: `wi` points from the surface toward where the path came from (the camera side),
//! `wo` toward where light comes from (the light side); both are unit vectors in world space.
//! `eval` returns f(wi, wo) without the cosine; `sample` returns the throughput weight
//! f·|cos θ_o| / pdf. Values are luminance, Y = 0.2126 R + 0.7152 G + 0.0722 B (Mitsuba's mono
//! variants reduce `rgb` values the same way).
//!
//! Sidedness, as Mitsuba: a one-sided BSDF is black unless both wi and wo are on the front of the
//! shading normal (the side its winding faces); `twosided` mirrors the front BSDF onto the back.
//!
//! Documented approximations (Mitsuba evaluates these materials exactly with spectral Fresnel):
//! - Fresnel is Schlick's, F(c) = F0 + (1 − F0)(1 − c)^5, with F0 the luminance of the scene's
//!   normal-incidence reflectance.
//! - Rough lobes are GGX (Walter et al. 2007) with the separable Smith shadowing term, sampled
//!   by the distribution of normals; no multiple scattering between microfacets.
//! - Plastic is f = (1 − F(cos θ_i))·ρ/π + the coat lobe: the base's light is attenuated by the
//!   coat once, not by Mitsuba's internal-reflection series (1 − F_in)(1 − F_out)/(1 − ρ·F_int).
//!   With F0 = 0.04 (ior 1.5) this is within a few percent of Mitsuba away from grazing angles.

use std::f32::consts::{FRAC_1_PI, PI};
use std::sync::Arc;

use glam::{Vec2, Vec3};

use super::sampling::{cosine_hemisphere, ggx_half_vector};
use crate::scene::{Material, Texture};

/// Luminance of linear RGB (Rec. 709 primaries).
pub fn luminance(rgb: [f32; 3]) -> f32 {
    0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]
}

/// A monochrome reflectance: constant, or a luminance bitmap looked up bilinearly by (u, v)
/// with wrap-around (Mitsuba's bitmap defaults), v = 1 at the top row.
#[derive(Clone, Debug)]
pub enum MonoTexture {
    Constant(f32),
    Bitmap { width: usize, height: usize, texels: Arc<Vec<f32>> },
}

impl MonoTexture {
    fn from_texture(texture: &Texture) -> MonoTexture {
        match texture {
            Texture::Constant(rgb) => MonoTexture::Constant(luminance(*rgb)),
            Texture::Bitmap(image) => {
                let texels = image
                    .data
                    .chunks_exact(image.channels.max(1))
                    .map(|p| match p.len() {
                        1 | 2 => p[0],
                        _ => luminance([p[0], p[1], p[2]]),
                    })
                    .map(|y| if y.is_finite() { y.max(0.0) } else { 0.0 })
                    .collect();
                MonoTexture::Bitmap { width: image.width, height: image.height, texels: Arc::new(texels) }
            }
        }
    }

    #[inline]
    pub fn value(&self, uv: Vec2) -> f32 {
        match self {
            MonoTexture::Constant(v) => *v,
            MonoTexture::Bitmap { width, height, texels } => {
                if *width == 0 || *height == 0 {
                    return 0.0;
                }
                // Texel centres sit at ((i + ½)/W, 1 − (j + ½)/H); row 0 is the top.
                let x = uv.x * *width as f32 - 0.5;
                let y = (1.0 - uv.y) * *height as f32 - 0.5;
                if !(x.is_finite() && y.is_finite()) {
                    return 0.0;
                }
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let wrap = |i: f32, n: usize| (i as i64).rem_euclid(n as i64) as usize;
                let at = |i: f32, j: f32| texels[wrap(j, *height) * width + wrap(i, *width)];
                (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x0 + 1.0, y0))
                    + fy * ((1.0 - fx) * at(x0, y0 + 1.0) + fx * at(x0 + 1.0, y0 + 1.0))
            }
        }
    }

    /// The largest value (for the time-window and Russian-roulette bounds).
    pub fn max_value(&self) -> f32 {
        match self {
            MonoTexture::Constant(v) => *v,
            MonoTexture::Bitmap { texels, .. } => texels.iter().copied().fold(0.0, f32::max),
        }
    }
}

/// A scene material reduced to monochrome lobes.
#[derive(Clone, Debug)]
pub enum MonoMaterial {
    Diffuse { albedo: MonoTexture, twosided: bool },
    Plastic { albedo: MonoTexture, f0: f32, alpha: f32, twosided: bool },
    Conductor { f0: f32, alpha: f32, twosided: bool },
}

/// Roughness below this is treated as a perfect (delta) specular lobe.
const SMOOTH_ALPHA: f32 = 1e-3;

impl MonoMaterial {
    pub fn from_material(material: &Material) -> MonoMaterial {
        let clamp = |v: f32| if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.0 };
        match material {
            Material::Diffuse { reflectance, twosided } => {
                MonoMaterial::Diffuse { albedo: MonoTexture::from_texture(reflectance), twosided: *twosided }
            }
            Material::Plastic { diffuse, specular, alpha, twosided } => MonoMaterial::Plastic {
                albedo: MonoTexture::from_texture(diffuse),
                f0: clamp(*specular),
                alpha: clamp(*alpha),
                twosided: *twosided,
            },
            Material::Conductor { reflectance, alpha, twosided } => MonoMaterial::Conductor {
                f0: clamp(luminance(*reflectance)),
                alpha: clamp(*alpha),
                twosided: *twosided,
            },
        }
    }

    pub fn twosided(&self) -> bool {
        match self {
            MonoMaterial::Diffuse { twosided, .. }
            | MonoMaterial::Plastic { twosided, .. }
            | MonoMaterial::Conductor { twosided, .. } => *twosided,
        }
    }

    /// An upper bound of the material's directional albedo (for window derivation).
    pub fn max_albedo(&self) -> f32 {
        match self {
            MonoMaterial::Diffuse { albedo, .. } => albedo.max_value(),
            // The coat reflects up to everything at grazing incidence: F(0) = 1.
            MonoMaterial::Plastic { .. } | MonoMaterial::Conductor { .. } => 1.0,
        }
    }

    /// The BSDF at a surface point with texture coordinates `uv`.
    #[inline]
    pub fn at(&self, uv: Vec2) -> Bsdf {
        match self {
            MonoMaterial::Diffuse { albedo, .. } => Bsdf::Diffuse { albedo: albedo.value(uv) },
            MonoMaterial::Plastic { albedo, f0, alpha, .. } => {
                Bsdf::Plastic { albedo: albedo.value(uv), f0: *f0, alpha: *alpha }
            }
            MonoMaterial::Conductor { f0, alpha, .. } => Bsdf::Conductor { f0: *f0, alpha: *alpha },
        }
    }
}

/// The BSDF at one surface point, in a frame whose normal `n` is already on the side of wi.
#[derive(Clone, Copy, Debug)]
pub enum Bsdf {
    Diffuse { albedo: f32 },
    Plastic { albedo: f32, f0: f32, alpha: f32 },
    Conductor { f0: f32, alpha: f32 },
}

/// A sampled continuation: the new direction and the throughput weight f·cos/pdf.
#[derive(Clone, Copy, Debug)]
pub struct BsdfSample {
    pub wo: Vec3,
    pub weight: f32,
}

#[inline]
fn schlick(f0: f32, cos: f32) -> f32 {
    let m = (1.0 - cos).clamp(0.0, 1.0);
    let m2 = m * m;
    f0 + (1.0 - f0) * m2 * m2 * m
}

#[inline]
fn ggx_d(alpha: f32, cos_h: f32) -> f32 {
    let a2 = alpha * alpha;
    let c2 = cos_h * cos_h;
    let d = c2 * (a2 - 1.0) + 1.0;
    a2 / (PI * d * d)
}

#[inline]
fn smith_g1(alpha: f32, cos: f32) -> f32 {
    let a2 = alpha * alpha;
    2.0 * cos / (cos + (a2 + (1.0 - a2) * cos * cos).sqrt())
}

/// GGX reflection f·(no cosine) with Fresnel f0, for unit n, wi, wo on the front.
#[inline]
fn ggx_eval(n: Vec3, wi: Vec3, wo: Vec3, alpha: f32, f0: f32) -> f32 {
    let (ci, co) = (n.dot(wi), n.dot(wo));
    if ci <= 0.0 || co <= 0.0 {
        return 0.0;
    }
    let h = (wi + wo).normalize_or_zero();
    if h == Vec3::ZERO {
        return 0.0;
    }
    let ch = n.dot(h).max(0.0);
    schlick(f0, wi.dot(h).max(0.0)) * ggx_d(alpha, ch) * smith_g1(alpha, ci) * smith_g1(alpha, co) / (4.0 * ci * co)
}

/// The solid-angle pdf of sampling wo by a GGX half vector about n from wi.
#[inline]
fn ggx_pdf(n: Vec3, wi: Vec3, wo: Vec3, alpha: f32) -> f32 {
    let h = (wi + wo).normalize_or_zero();
    let wh = wi.dot(h);
    if h == Vec3::ZERO || wh <= 0.0 {
        return 0.0;
    }
    ggx_d(alpha, n.dot(h).max(0.0)) * n.dot(h).max(0.0) / (4.0 * wh)
}

#[inline]
fn reflect(wi: Vec3, h: Vec3) -> Vec3 {
    h * (2.0 * wi.dot(h)) - wi
}

impl Bsdf {
    /// f(wi, wo) (without the cosine) for unit `n` on the side of `wi`; 0 when wo is behind.
    /// Delta lobes contribute nothing here: a point light cannot be hit by a mirror direction.
    #[inline]
    pub fn eval(&self, n: Vec3, wi: Vec3, wo: Vec3) -> f32 {
        let co = n.dot(wo);
        if co <= 0.0 {
            return 0.0;
        }
        match *self {
            Bsdf::Diffuse { albedo } => albedo * FRAC_1_PI,
            Bsdf::Plastic { albedo, f0, alpha } => {
                let ci = n.dot(wi).max(0.0);
                let base = (1.0 - schlick(f0, ci)) * albedo * FRAC_1_PI;
                if alpha < SMOOTH_ALPHA {
                    base
                } else {
                    base + ggx_eval(n, wi, wo, alpha, f0)
                }
            }
            Bsdf::Conductor { f0, alpha } => {
                if alpha < SMOOTH_ALPHA {
                    0.0
                } else {
                    ggx_eval(n, wi, wo, alpha, f0)
                }
            }
        }
    }

    /// Samples wo from `u` (2D) and `u_lobe` (lobe choice); None when the path ends.
    #[inline]
    pub fn sample(&self, n: Vec3, wi: Vec3, u: [f32; 2], u_lobe: f32) -> Option<BsdfSample> {
        let ci = n.dot(wi);
        if ci <= 0.0 {
            return None;
        }
        let sample = match *self {
            Bsdf::Diffuse { albedo } => {
                if albedo <= 0.0 {
                    return None;
                }
                // Cosine sampling: f·cos/pdf = (ρ/π)·cos / (cos/π) = ρ.
                BsdfSample { wo: cosine_hemisphere(n, u), weight: albedo }
            }
            Bsdf::Conductor { f0, alpha } => {
                if alpha < SMOOTH_ALPHA {
                    let wo = reflect(wi, n);
                    BsdfSample { wo, weight: schlick(f0, ci) }
                } else {
                    let h = ggx_half_vector(n, alpha, u);
                    let wo = reflect(wi, h);
                    let co = n.dot(wo);
                    let wh = wi.dot(h);
                    if co <= 0.0 || wh <= 0.0 {
                        return None;
                    }
                    // f·cos/pdf with pdf = D·cos_h/(4 wi·h): F·G·(wi·h)/(cos_i·cos_h).
                    let g = smith_g1(alpha, ci) * smith_g1(alpha, co);
                    BsdfSample { wo, weight: schlick(f0, wh) * g * wh / (ci * n.dot(h).max(1e-8)) }
                }
            }
            Bsdf::Plastic { albedo, f0, alpha } => {
                let fi = schlick(f0, ci);
                let diffuse_weight = (1.0 - fi) * albedo;
                let total = fi + diffuse_weight;
                if total <= 0.0 {
                    return None;
                }
                // Choose the coat with probability proportional to its share of the albedo.
                let p_spec = (fi / total).clamp(0.05, 0.95);
                if alpha < SMOOTH_ALPHA {
                    if u_lobe < p_spec {
                        BsdfSample { wo: reflect(wi, n), weight: fi / p_spec }
                    } else {
                        BsdfSample { wo: cosine_hemisphere(n, u), weight: diffuse_weight / (1.0 - p_spec) }
                    }
                } else {
                    let wo = if u_lobe < p_spec {
                        reflect(wi, ggx_half_vector(n, alpha, u))
                    } else {
                        cosine_hemisphere(n, u)
                    };
                    let co = n.dot(wo);
                    if co <= 0.0 {
                        return None;
                    }
                    let pdf = p_spec * ggx_pdf(n, wi, wo, alpha) + (1.0 - p_spec) * co * FRAC_1_PI;
                    if pdf <= 0.0 {
                        return None;
                    }
                    BsdfSample { wo, weight: self.eval(n, wi, wo) * co / pdf }
                }
            }
        };
        (sample.weight > 0.0 && sample.weight.is_finite()).then_some(sample)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::sampling::Pcg32;

    /// The directional albedo ∫ f cos dω estimated by sampling must match the estimate by
    /// uniform hemisphere integration of `eval` (for non-delta lobes), and never exceed 1.
    #[test]
    fn sampling_weights_match_eval_and_conserve_energy() {
        let n = Vec3::Z;
        for bsdf in [
            Bsdf::Diffuse { albedo: 0.8 },
            Bsdf::Plastic { albedo: 0.7, f0: 0.04, alpha: 0.3 },
            Bsdf::Conductor { f0: 0.9, alpha: 0.4 },
        ] {
            for theta in [0.1f32, 0.8, 1.3] {
                let wi = Vec3::new(theta.sin(), 0.0, theta.cos());
                let mut rng = Pcg32::new(21, 1);
                let count = 200_000;
                let mut by_sampling = 0.0f64;
                let mut by_uniform = 0.0f64;
                for _ in 0..count {
                    if let Some(s) = bsdf.sample(n, wi, rng.next_2d(), rng.next_f32()) {
                        by_sampling += s.weight as f64;
                    }
                    // Uniform hemisphere: pdf 1/(2π).
                    let [a, b] = rng.next_2d();
                    let z = a;
                    let r = (1.0 - z * z).max(0.0).sqrt();
                    let phi = std::f32::consts::TAU * b;
                    let wo = Vec3::new(r * phi.cos(), r * phi.sin(), z);
                    by_uniform += (bsdf.eval(n, wi, wo) * z) as f64 * std::f64::consts::TAU;
                }
                let (s, u) = (by_sampling / count as f64, by_uniform / count as f64);
                assert!(s <= 1.0 + 1e-3, "{bsdf:?} θ={theta}: albedo {s} > 1");
                // Both are unbiased estimates of the same integral; 3 % covers the uniform
                // estimator's noise on the peaked GGX lobes at 200k samples.
                assert!((s - u).abs() <= 0.03 * u.max(0.05), "{bsdf:?} θ={theta}: sampled {s} vs integrated {u}");
            }
        }
    }

    #[test]
    fn diffuse_is_black_from_behind_and_mirror_is_delta() {
        let n = Vec3::Z;
        let d = Bsdf::Diffuse { albedo: 0.5 };
        assert_eq!(d.eval(n, Vec3::Z, -Vec3::Z), 0.0);
        assert!(d.sample(n, -Vec3::Z, [0.3, 0.3], 0.5).is_none());
        let m = Bsdf::Conductor { f0: 1.0, alpha: 0.0 };
        assert_eq!(m.eval(n, Vec3::Z, Vec3::Z), 0.0);
        let wi = Vec3::new(0.6, 0.0, 0.8);
        let s = m.sample(n, wi, [0.1, 0.2], 0.0).unwrap();
        assert!((s.wo - Vec3::new(-0.6, 0.0, 0.8)).length() < 1e-6 && (s.weight - 1.0).abs() < 1e-6);
    }

    #[test]
    fn bitmap_lookup_is_bilinear_with_v_up_and_wraps() {
        let tex = MonoTexture::Bitmap { width: 2, height: 2, texels: Arc::new(vec![1.0, 2.0, 3.0, 4.0]) };
        // Top-left texel centre is (u, v) = (0.25, 0.75); bottom-right is (0.75, 0.25).
        assert!((tex.value(Vec2::new(0.25, 0.75)) - 1.0).abs() < 1e-6);
        assert!((tex.value(Vec2::new(0.75, 0.25)) - 4.0).abs() < 1e-6);
        assert!((tex.value(Vec2::new(0.5, 0.5)) - 2.5).abs() < 1e-6);
        assert!((tex.value(Vec2::new(1.25, 0.75)) - 1.0).abs() < 1e-6);
    }
}

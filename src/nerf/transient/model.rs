//! A trained (or training) transient field with everything needed to render it: the steady
//! model's configuration (field, march, occupancy grid, scene box), the time model, the
//! illumination it was trained under and the white level; and rendering of rays and whole views
//! into histograms and their direct and indirect parts.
//!
//! Rendered values are on the normalised scale (cube ÷ white level); multiply by `white_level`
//! for the render's own units. `direct` and `indirect` are the field's clean histograms (what a
//! render would record); `measured` adds the instrument response (what the training sensor
//! recorded, equal to their sum for clean renders).

use serde::{Deserialize, Serialize};

use super::field::{query_block, ray_forward, view_encoding, RayScratch, TimeModel};
use super::time::HistogramLoss;
use crate::converters::Camera;
use crate::nerf::dataset::pixel_ray_at;
use crate::nerf::field::Field;
use crate::nerf::model::{march_and_query, render_in_groups, ModelConfig};
use crate::nerf::occupancy::OccupancyGrid;
use crate::render::Illumination;

/// Hyperparameters of a transient model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransientConfig {
    /// The steady model's settings: field (its colour MLP becomes the head), march, occupancy
    /// grid, scene box, early stop.
    pub base: ModelConfig,
    pub time: TimeModel,
    pub illumination: Illumination,
    pub loss: HistogramLoss,
    /// Weight of the time-integrated image's squared error against the histogram loss.
    pub image_weight: f32,
    /// Weight of the arrival term (the cumulative histograms' squared difference,
    /// `field::TermWeights`).
    pub arrival_weight: f32,
    /// Weight of the distortion loss on each ray's weights (`field::distortion`); 0 in model
    /// files written before it, which trained without it.
    #[serde(default)]
    pub distortion_weight: f32,
    /// Rays a pixel, s × s of them on a stratified grid over the pixel (1: the pixel's centre;
    /// 1 in model files written before it). A pixel of a render is the mean over its area, and
    /// its direct pulse spans the depths its footprint sees, which one ray through the centre of
    /// an opaque surface cannot produce; see [`sub_pixel`].
    #[serde(default = "one")]
    pub rays_per_pixel: u32,
    /// Weight of the squared difference between a training pixel's direct light (the field's
    /// own split) and the direct light `separate`'s default method finds in its cube
    /// (`data::RenderData::prior_direct`); 0 (and in model files written before it): the
    /// field splits by its structure alone.
    #[serde(default)]
    pub split_prior_weight: f32,
}

fn one() -> u32 {
    1
}

/// The side s of the s × s grid of `rays_per_pixel` rays (a square number, [`valid_rays_per_pixel`]).
pub fn grid_side(rays_per_pixel: u32) -> u32 {
    (rays_per_pixel.max(1) as f64).sqrt().round() as u32
}

/// Whether `rays_per_pixel` is one the field takes: 1, 4, 9 or 16 (checked on load and from the
/// command line).
pub fn valid_rays_per_pixel(rays_per_pixel: u32) -> bool {
    (1..=16).contains(&rays_per_pixel) && grid_side(rays_per_pixel).pow(2) == rays_per_pixel
}

/// The point of ray i of a pixel's `rays_per_pixel` in the pixel, (fx, fy) ∈ [0, 1]²: stratum
/// i of the s × s grid, at `jitter` ∈ [0, 1)² inside it (training draws it; rendering takes the
/// strata's centres, (0.5, 0.5)).
pub fn sub_pixel(rays_per_pixel: u32, i: u32, jitter: (f64, f64)) -> (f64, f64) {
    let s = grid_side(rays_per_pixel);
    let (cx, cy) = ((i % s) as f64, (i / s % s) as f64);
    ((cx + jitter.0) / s as f64, (cy + jitter.1) / s as f64)
}

#[derive(Clone, Debug)]
pub struct TransientModel {
    pub config: TransientConfig,
    pub field: Field,
    pub params: Vec<f32>,
    pub occupancy: OccupancyGrid,
    /// The training cubes' white level: rendered value × white_level = the render's units.
    pub white_level: f32,
}

/// A rendered view: H×W×T histograms (pixel-major, as a cube) and per-pixel images.
pub struct RenderedView {
    pub width: usize,
    pub height: usize,
    pub bins: usize,
    pub direct: Vec<f32>,
    pub indirect: Vec<f32>,
    pub measured: Vec<f32>,
    pub direct_image: Vec<f32>,
    pub indirect_image: Vec<f32>,
    pub opacity: Vec<f32>,
    pub samples: usize,
}

/// One rendered ray.
#[derive(Clone, Debug, Default)]
pub struct RenderedRay {
    pub direct: Vec<f32>,
    pub indirect: Vec<f32>,
    pub measured: Vec<f32>,
    pub direct_total: f32,
    pub indirect_total: f32,
    pub opacity: f32,
}

impl TransientModel {
    pub fn new(config: TransientConfig, seed: u64, white_level: f32) -> TransientModel {
        let field = Field::with_outputs(&config.base.field, config.time.outputs());
        let params = field.init_params(seed);
        let occupancy = OccupancyGrid::new(config.base.occupancy.resolution);
        TransientModel { config, field, params, occupancy, white_level }
    }

    /// Renders rays (world origin, unit direction); returns them and the samples evaluated.
    /// Parallel over groups of rays; deterministic.
    pub fn render_rays(&self, rays: &[([f32; 3], [f32; 3])]) -> (Vec<RenderedRay>, usize) {
        render_in_groups(rays, 128, |group| self.render_group(group))
    }

    fn render_group(&self, rays: &[([f32; 3], [f32; 3])]) -> (Vec<RenderedRay>, usize) {
        let base = &self.config.base;
        let tm = &self.config.time;
        let m = tm.outputs();
        let q = march_and_query(base, &self.occupancy, rays, m, |pos, sh, sigma, heads: &mut [f32]| {
            let sh: Vec<_> = sh.iter().map(|v| view_encoding(v, tm.view_bands)).collect();
            query_block(&self.field, &self.params, pos, &sh, sigma, heads)
        });
        let mut scratch = RayScratch::default();
        let out = q
            .spans
            .iter()
            .map(|&(s, len)| {
                let r = s..s + len;
                let totals = ray_forward(
                    tm,
                    &q.sigma[r.clone()],
                    &q.outputs[s * m..(s + len) * m],
                    &q.samples.t[r.clone()],
                    &q.samples.delta[r],
                    base.render.stop_transmittance,
                    &mut scratch,
                );
                RenderedRay {
                    direct: scratch.direct.clone(),
                    indirect: scratch.indirect.clone(),
                    measured: scratch.measured.clone(),
                    direct_total: totals.direct,
                    indirect_total: totals.indirect,
                    opacity: totals.opacity,
                }
            })
            .collect();
        (out, q.samples.len())
    }

    /// The rays of pixel (row, col) of `camera`: `rays_per_pixel` of them at the strata's
    /// centres ([`sub_pixel`]).
    pub fn pixel_rays(&self, camera: &Camera, row: u32, col: u32) -> Vec<([f32; 3], [f32; 3])> {
        let k = self.config.rays_per_pixel.max(1);
        (0..k)
            .map(|i| {
                let (fx, fy) = sub_pixel(k, i, (0.5, 0.5));
                pixel_ray_at(camera, row, col, fx, fy)
            })
            .collect()
    }

    /// Renders pixels given as their rays, `rays_per_pixel` consecutive rays a pixel
    /// ([`TransientModel::pixel_rays`]): each pixel the mean of its rays. Returns the pixels and
    /// the samples evaluated.
    pub fn render_pixels(&self, rays: &[([f32; 3], [f32; 3])]) -> (Vec<RenderedRay>, usize) {
        let k = self.config.rays_per_pixel.max(1) as usize;
        let (out, samples) = self.render_rays(rays);
        if k == 1 {
            return (out, samples);
        }
        let inv = 1.0 / k as f32;
        let mean = |v: &[RenderedRay], f: fn(&RenderedRay) -> &Vec<f32>| {
            let mut m = f(&v[0]).clone();
            for r in &v[1..] {
                m.iter_mut().zip(f(r)).for_each(|(a, b)| *a += b);
            }
            m.iter_mut().for_each(|a| *a *= inv);
            m
        };
        let pixels = out
            .chunks_exact(k)
            .map(|v| RenderedRay {
                direct: mean(v, |r| &r.direct),
                indirect: mean(v, |r| &r.indirect),
                measured: mean(v, |r| &r.measured),
                direct_total: v.iter().map(|r| r.direct_total).sum::<f32>() * inv,
                indirect_total: v.iter().map(|r| r.indirect_total).sum::<f32>() * inv,
                opacity: v.iter().map(|r| r.opacity).sum::<f32>() * inv,
            })
            .collect();
        (pixels, samples)
    }

    /// Renders the view of `camera` at its intrinsics' resolution, each pixel the mean of its
    /// `rays_per_pixel` rays.
    pub fn render_view(&self, camera: &Camera) -> RenderedView {
        let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
        let bins = self.config.time.axis.bins;
        let rays: Vec<_> = (0..h * w).flat_map(|i| self.pixel_rays(camera, (i / w) as u32, (i % w) as u32)).collect();
        let (out, samples) = self.render_pixels(&rays);
        let mut v = RenderedView {
            width: w,
            height: h,
            bins,
            direct: Vec::with_capacity(w * h * bins),
            indirect: Vec::with_capacity(w * h * bins),
            measured: Vec::with_capacity(w * h * bins),
            direct_image: Vec::with_capacity(w * h),
            indirect_image: Vec::with_capacity(w * h),
            opacity: Vec::with_capacity(w * h),
            samples,
        };
        for r in out {
            v.direct.extend_from_slice(&r.direct);
            v.indirect.extend_from_slice(&r.indirect);
            v.measured.extend_from_slice(&r.measured);
            v.direct_image.push(r.direct_total);
            v.indirect_image.push(r.indirect_total);
            v.opacity.push(r.opacity);
        }
        v
    }
}

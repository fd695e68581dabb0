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

use super::field::{
    footprint_width, neighbour_slope, quad_footprints, query_block, ray_forward, view_encoding, RayScratch, RayTotals,
    TimeModel,
};
use super::time::HistogramLoss;
use super::time::{convolve_symmetric, footprint_taps};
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
    /// Each ray's histogram spread in time by the depths its footprint spans, measured from the
    /// distance changes to its neighbours in a 2 × 2 quad (`field::quad_footprints`): with one
    /// ray a pixel, quads of neighbouring pixels (training draws pixels in 2 × 2 blocks;
    /// `render_view` and `render_pixels` take the pixels beside each), so that a pixel's return
    /// spans its footprint's depths at a quarter of the rays; with 2 × 2 rays a pixel, the
    /// pixel's own rays, half a pixel apart (training jitters them together), each spread over
    /// its quarter of the footprint. False in model files written before it.
    #[serde(default)]
    pub footprint_spread: bool,
    /// Weight of space carving (`field::space_carving`): the ray weight that lands where the
    /// pixel's target histogram is empty; 0 in model files written before it, which trained
    /// without it.
    #[serde(default)]
    pub space_carving_weight: f32,
    /// Whether the occupancy grid starts with the free space the training cubes show marked
    /// empty (`carve`); false in model files written before it.
    #[serde(default)]
    pub carve_free_space: bool,
    /// Weight of the opacity prior (`field::opacity_prior`) on the rays of pixels that
    /// returned direct light, at the start of training; 0 in model files written before it.
    #[serde(default)]
    pub opacity_weight: f32,
    /// The fraction of the run over which the opacity prior's weight falls linearly to 0
    /// ([`TransientConfig::opacity_weight_at`]); none (and in model files written before it):
    /// the whole run at full weight.
    #[serde(default)]
    pub opacity_fade: Option<f32>,
}

impl TransientConfig {
    /// The opacity prior's weight at `progress` (the run's fraction done, 0 … 1).
    pub fn opacity_weight_at(&self, progress: f64) -> f32 {
        match self.opacity_fade {
            Some(f) if f > 0.0 => self.opacity_weight * (1.0 - progress as f32 / f).clamp(0.0, 1.0),
            Some(_) => 0.0,
            None => self.opacity_weight,
        }
    }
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

/// The angle between neighbouring pixels' rays at the centre of `camera`'s image (radians).
pub fn pixel_angle(camera: &Camera) -> f32 {
    let i = &camera.intrinsics;
    (2.0 / (i.fl_x + i.fl_y).max(1e-12)) as f32
}

/// The angle between two unit directions (radians).
fn angle_between(a: [f32; 3], b: [f32; 3]) -> f32 {
    let cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    (cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]).sqrt().atan2(dot)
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
    /// The ray's mean distance (`field::RayTotals::distance`).
    pub distance: f32,
}

impl RenderedRay {
    /// What the footprint's distance changes need of it.
    fn totals(&self) -> RayTotals {
        RayTotals { opacity: self.opacity, distance: self.distance, ..RayTotals::default() }
    }

    /// The ray with its histograms spread by the footprint `taps` (its totals as they were).
    fn spread(&self, taps: &[f32]) -> RenderedRay {
        let conv = |x: &[f32]| {
            let mut out = vec![0.0; x.len()];
            convolve_symmetric(taps, x, &mut out);
            out
        };
        RenderedRay {
            direct: conv(&self.direct),
            indirect: conv(&self.indirect),
            measured: conv(&self.measured),
            ..*self
        }
    }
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
                    distance: totals.distance,
                }
            })
            .collect();
        (out, q.samples.len())
    }

    /// The rays of pixel (row, col) of `camera`: `rays_per_pixel` of them at the strata's
    /// centres ([`sub_pixel`]); with one ray a pixel and footprint spreads three: the pixel's
    /// centre and the centres of its neighbours along the row and the column (the next pixel,
    /// or the previous one at the image's edge).
    pub fn pixel_rays(&self, camera: &Camera, row: u32, col: u32) -> Vec<([f32; 3], [f32; 3])> {
        if self.neighbour_pixels() {
            let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
            let next = |x: u32, side: u32| if x + 1 < side { x + 1 } else { x.saturating_sub(1) };
            return vec![
                pixel_ray_at(camera, row, col, 0.5, 0.5),
                pixel_ray_at(camera, row, next(col, w), 0.5, 0.5),
                pixel_ray_at(camera, next(row, h), col, 0.5, 0.5),
            ];
        }
        let k = self.config.rays_per_pixel.max(1);
        (0..k)
            .map(|i| {
                let (fx, fy) = sub_pixel(k, i, (0.5, 0.5));
                pixel_ray_at(camera, row, col, fx, fy)
            })
            .collect()
    }

    /// Whether each pixel is one ray spread by its neighbours' distances
    /// ([`TransientConfig::footprint_spread`] with one ray a pixel).
    pub fn neighbour_pixels(&self) -> bool {
        self.config.footprint_spread && self.config.rays_per_pixel <= 1
    }

    /// Renders pixels given as their rays ([`TransientModel::pixel_rays`], consecutive):
    /// each pixel the mean of its rays (with footprint spreads, each spread over its quarter of
    /// the footprint), or with one ray a pixel and spreads its centre ray spread by the distance
    /// changes to the two neighbours (the angle between rays says which changes are edges).
    /// Returns the pixels and the samples evaluated.
    pub fn render_pixels(&self, rays: &[([f32; 3], [f32; 3])]) -> (Vec<RenderedRay>, usize) {
        let (out, samples) = self.render_rays(rays);
        if self.neighbour_pixels() {
            let bw = self.config.time.axis.bin_width_opl;
            let mut taps = Vec::new();
            let pixels = out
                .chunks_exact(3)
                .zip(rays.chunks_exact(3))
                .map(|(v, r)| {
                    let widths = [1, 2].map(|n| {
                        let angle = angle_between(r[0].1, r[n].1);
                        footprint_width(neighbour_slope(&v[0].totals(), &v[n].totals(), angle), bw)
                    });
                    footprint_taps(widths, &mut taps);
                    v[0].spread(&taps)
                })
                .collect();
            return (pixels, samples);
        }
        let k = self.config.rays_per_pixel.max(1) as usize;
        if k == 1 {
            return (out, samples);
        }
        let inv = 1.0 / k as f32;
        let out = if self.config.footprint_spread && k == 4 {
            // Each of a pixel's 2 × 2 rays spread by its sub-footprint, as in training.
            let bw = self.config.time.axis.bin_width_opl;
            let mut taps = Vec::new();
            let mut spread = Vec::with_capacity(out.len());
            for (v, r) in out.chunks_exact(4).zip(rays.chunks_exact(4)) {
                let totals: Vec<RayTotals> = v.iter().map(RenderedRay::totals).collect();
                let angle = 0.5 * (angle_between(r[0].1, r[1].1) + angle_between(r[0].1, r[2].1));
                for (ray, w) in v.iter().zip(quad_footprints(&totals, angle, bw)) {
                    footprint_taps(w, &mut taps);
                    spread.push(ray.spread(&taps));
                }
            }
            spread
        } else {
            out
        };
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
                distance: v.iter().map(|r| r.distance).sum::<f32>() * inv,
            })
            .collect();
        (pixels, samples)
    }

    /// Renders the view of `camera` at its intrinsics' resolution, each pixel as
    /// [`TransientModel::render_pixels`] renders it; with one ray a pixel and footprint spreads,
    /// each pixel's ray spread by the distance changes to the pixels beside it (the mean of the two sides' along an axis where
    /// both are one surface with it, else the one that is, else none).
    pub fn render_view(&self, camera: &Camera) -> RenderedView {
        let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
        let bins = self.config.time.axis.bins;
        let (out, samples) = if self.neighbour_pixels() {
            let rays: Vec<_> =
                (0..h * w).map(|i| pixel_ray_at(camera, (i / w) as u32, (i % w) as u32, 0.5, 0.5)).collect();
            let (out, samples) = self.render_rays(&rays);
            let angle = pixel_angle(camera);
            let bw = self.config.time.axis.bin_width_opl;
            let totals: Vec<RayTotals> = out.iter().map(RenderedRay::totals).collect();
            let step = |p: usize, q: Option<usize>| q.and_then(|q| neighbour_slope(&totals[p], &totals[q], angle));
            let mut taps = Vec::new();
            let spread = (0..h * w)
                .map(|p| {
                    let (row, col) = (p / w, p % w);
                    let mean = |a: Option<f32>, b: Option<f32>| match (a, b) {
                        (Some(a), Some(b)) => Some(0.5 * (a + b)),
                        (a, b) => a.or(b),
                    };
                    let x = mean(step(p, (col + 1 < w).then(|| p + 1)), step(p, col.checked_sub(1).map(|_| p - 1)));
                    let y = mean(step(p, (row + 1 < h).then(|| p + w)), step(p, row.checked_sub(1).map(|_| p - w)));
                    footprint_taps([footprint_width(x, bw), footprint_width(y, bw)], &mut taps);
                    out[p].spread(&taps)
                })
                .collect();
            (spread, samples)
        } else {
            let rays: Vec<_> =
                (0..h * w).flat_map(|i| self.pixel_rays(camera, (i / w) as u32, (i % w) as u32)).collect();
            self.render_pixels(&rays)
        };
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

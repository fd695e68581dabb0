//! A trained (or training) radiance field with everything needed to render it: the field and its
//! parameters, the scene box, the occupancy grid, the render settings and the dataset's white
//! level; and rendering of rays and whole views from it.
//!
//! Rendered colours are on the dataset's normalised scale (divide-by-white, see `dataset`);
//! multiply by `white_level` for the dataset's own units.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::composite::{self, Composited};
use super::dataset::{self, Dataset};
use super::field::{query_block, Field, FieldConfig};
use super::hash_grid::HashGridConfig;
use super::march::{march, MarchConfig, Samples, SceneBox};
use super::mlp::CHUNK;
use super::occupancy::{OccupancyConfig, OccupancyGrid};
use super::sh::{sh4, SH_DIM};
use crate::converters::Camera;
use crate::io::Image;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderConfig {
    pub march: MarchConfig,
    /// Colour behind the scene box, normalised scale (the renders here have black backgrounds).
    pub background: [f32; 3],
    /// Compositing stops below this transmittance (nerfacc's `early_stop_eps`).
    pub stop_transmittance: f32,
}

/// Model hyperparameters chosen from a dataset (all can be overridden before training).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub field: FieldConfig,
    pub render: RenderConfig,
    pub occupancy: OccupancyConfig,
    pub scene: SceneBox,
}

impl ModelConfig {
    /// The smallest model worth a file: 2 hash levels of 16 entries, one 32-wide layer an MLP,
    /// 4³ occupancy cells, the box [−1, 1]³. For tests and fuzz seeds that need a real model
    /// file quickly, not for training.
    pub fn tiny() -> ModelConfig {
        ModelConfig {
            field: FieldConfig {
                grid: HashGridConfig {
                    levels: 2,
                    features_per_level: 2,
                    log2_table_size: 4,
                    base_resolution: 4.0,
                    finest_resolution: 8.0,
                },
                hidden_width: 32,
                density_hidden_layers: 1,
                colour_hidden_layers: 1,
            },
            render: RenderConfig {
                march: MarchConfig { step: 0.05, max_samples: 64, near: 0.0 },
                background: [0.0; 3],
                stop_transmittance: 1e-4,
            },
            occupancy: OccupancyConfig { resolution: 4, ..OccupancyConfig::default() },
            scene: SceneBox { min: [-1.0; 3], size: 2.0 },
        }
    }

    /// Defaults from the images' resolution and the scene's extent. With p the pixel footprint
    /// at the box centre and n = box side / p the pixels across the box:
    /// - finest hash resolution 2.5 n (Instant-NGP's 2048 for 800 px NeRF-synthetic is ≈ 2.5 n),
    ///   clamped to [64, 4096]; base 16; 16 levels × 2 features;
    /// - table size 2^k with k = round(log2(finest² / 2)) clamped to [14, 19]: surfaces fill
    ///   ∝ resolution² cells, so a 100 px dataset (finest ≈ 330) gets 2^16, not 2^19 at 2048³
    ///   (on suzanne 2^16 reaches the PSNR of 2^18 at equal steps for 20 % less CPU time: the
    ///   512 KB tables stay in cache);
    /// - march step p (one sample a pixel footprint, with per-ray jitter in training; NGP's
    ///   √3·3/1024 on NeRF-synthetic is 1.4 footprints), but no finer than √3·side/1024
    ///   (Instant-NGP's 1024 steps across the cube's diagonal);
    /// - occupancy grid 64³ up to 256 pixels across the box, 128³ beyond, probed every
    ///   16 · (resolution / 64)² steps ([`occupancy_update_every`]).
    pub fn for_dataset(data: &Dataset, background: [f32; 3]) -> ModelConfig {
        let scene = data.scene_box();
        let footprint = data.pixel_footprint().max(1e-9);
        let across = scene.size as f64 / footprint;
        let finest = (2.5 * across).clamp(64.0, 4096.0).round() as f32;
        let log2_table = (0.5 * (finest as f64).powi(2)).log2().round().clamp(14.0, 19.0) as u32;
        let field = FieldConfig {
            grid: HashGridConfig {
                levels: 16,
                features_per_level: 2,
                log2_table_size: log2_table,
                base_resolution: 16.0,
                finest_resolution: finest.max(16.0),
            },
            ..FieldConfig::default()
        };
        let step = footprint.max(3f64.sqrt() * scene.size as f64 / 1024.0) as f32;
        let max_samples = ((3f32.sqrt() * scene.size / step).ceil() as usize + 1).min(4096);
        let resolution = if across > 256.0 { 128 } else { 64 };
        let occupancy = OccupancyConfig {
            resolution,
            update_every: occupancy_update_every(resolution),
            ..OccupancyConfig::default()
        };
        ModelConfig {
            field,
            render: RenderConfig {
                march: MarchConfig { step, max_samples, near: 0.0 },
                background,
                stop_transmittance: 1e-4,
            },
            occupancy,
            scene,
        }
    }
}

/// How often a grid of `resolution³` cells is probed in training: every 16 steps (nerfacc's
/// cadence) at 64³, every 16 · (resolution / 64)² steps above, so that the probes stay a small
/// part of a step's work. A full probe of 128³ cells is 2.1 M density queries, 8× the samples of
/// a training step (`trainer::TrainConfig`: 2^14, where nerfacc's 2^18 made the same probe half
/// a step): probed every 16 steps it halved the training steps a second on the bundled bunny
/// (its indirect field made 753 steps in 42 s of training; probed every 64 steps, 1233, and
/// scored 28.92 dB against the exact split of its test views where the other had 27.27 dB).
/// A 64³ grid's full probe is one step's samples, and keeps nerfacc's cadence.
pub fn occupancy_update_every(resolution: usize) -> u64 {
    let ratio = (resolution / 64).max(1) as u64;
    OccupancyConfig::default().update_every * ratio * ratio
}

#[derive(Clone, Debug)]
pub struct Model {
    pub config: ModelConfig,
    pub field: Field,
    pub params: Vec<f32>,
    pub occupancy: OccupancyGrid,
    /// The dataset's white level: rendered value × white_level = dataset units.
    pub white_level: f32,
    pub hdr: bool,
}

/// What rendering a view gives: colour (normalised scale), opacity and depth images.
pub struct Rendered {
    pub colour: Image,
    pub opacity: Image,
    pub depth: Image,
    pub samples: usize,
}

impl Model {
    pub fn new(config: ModelConfig, seed: u64, white_level: f32, hdr: bool) -> Model {
        let field = Field::new(&config.field);
        let params = field.init_params(seed);
        let occupancy = OccupancyGrid::new(config.occupancy.resolution);
        Model { config, field, params, occupancy, white_level, hdr }
    }

    /// Renders rays (world origin, unit direction); returns per ray the composited result and
    /// the number of samples evaluated. Parallel over groups of rays; deterministic.
    pub fn render_rays(&self, rays: &[([f32; 3], [f32; 3])]) -> (Vec<Composited>, usize) {
        render_in_groups(rays, 256, |group| self.render_group(group))
    }

    fn render_group(&self, rays: &[([f32; 3], [f32; 3])]) -> (Vec<Composited>, usize) {
        let rc = &self.config.render;
        let q = march_and_query(&self.config, &self.occupancy, rays, 1, |pos, sh, sigma, rgb: &mut [[f32; 3]]| {
            query_block(&self.field, &self.params, pos, sh, sigma, rgb)
        });
        let out = q
            .spans
            .iter()
            .map(|&(s, len)| {
                let r = s..s + len;
                composite::forward(
                    &q.sigma[r.clone()],
                    &q.outputs[r.clone()],
                    &q.samples.delta[r.clone()],
                    &q.samples.t[r],
                    rc.background,
                    rc.stop_transmittance,
                )
            })
            .collect();
        (out, q.samples.len())
    }

    /// Renders the view of `camera` at its intrinsics' resolution.
    pub fn render_view(&self, camera: &Camera) -> Rendered {
        let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
        let (out, samples) = self.render_rays(&view_rays(camera));
        let mut colour = Image::new(w, h, 3);
        let mut opacity = Image::new(w, h, 1);
        let mut depth = Image::new(w, h, 1);
        for (i, o) in out.iter().enumerate() {
            colour.data[3 * i..3 * i + 3].copy_from_slice(&o.colour);
            opacity.data[i] = o.opacity;
            depth.data[i] = o.depth;
        }
        Rendered { colour, opacity, depth, samples }
    }
}

/// The pixel-centre rays of `camera`'s view, row by row (`dataset::pixel_ray`).
pub fn view_rays(camera: &Camera) -> Vec<([f32; 3], [f32; 3])> {
    let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
    (0..h * w).map(|i| dataset::pixel_ray(camera, (i / w) as u32, (i % w) as u32)).collect()
}

/// Renders `rays` in parallel groups of `group` rays with `render` (which returns a group's
/// results and its sample count); the results in ray order and the total sample count.
pub(crate) fn render_in_groups<T: Send>(
    rays: &[([f32; 3], [f32; 3])],
    group: usize,
    render: impl Fn(&[([f32; 3], [f32; 3])]) -> (Vec<T>, usize) + Sync,
) -> (Vec<T>, usize) {
    let results: Vec<(Vec<T>, usize)> = rays.par_chunks(group).map(&render).collect();
    let total = results.iter().map(|r| r.1).sum();
    (results.into_iter().flat_map(|r| r.0).collect(), total)
}

/// A group of rays marched without jitter, and the field's outputs at their samples.
pub(crate) struct QueriedGroup<T> {
    pub samples: Samples,
    /// Per ray: (first sample, count).
    pub spans: Vec<(usize, usize)>,
    pub sigma: Vec<f32>,
    /// `per_sample` outputs a sample, in sample order.
    pub outputs: Vec<T>,
}

/// Marches `rays` through `config`'s box and `occupancy` and evaluates the field at their
/// samples with `query` (positions, one direction encoding a sample, σ out, outputs out; a
/// multiple of CHUNK samples, padding samples at the cube's centre) in pieces of at most 2048
/// samples, so that the activations stay in cache.
pub(crate) fn march_and_query<T: Copy + Default>(
    config: &ModelConfig,
    occupancy: &OccupancyGrid,
    rays: &[([f32; 3], [f32; 3])],
    per_sample: usize,
    query: impl Fn(&[[f32; 3]], &[[f32; SH_DIM]], &mut [f32], &mut [T]),
) -> QueriedGroup<T> {
    let mut samples = Samples::default();
    let mut spans = Vec::with_capacity(rays.len());
    let mut sh: Vec<[f32; SH_DIM]> = Vec::new();
    for &(o, d) in rays {
        let start = samples.len();
        let n = march(o, d, &config.scene, occupancy, &config.render.march, 0.0, &mut samples);
        spans.push((start, n));
        sh.extend(std::iter::repeat_n(sh4(d), n));
    }
    let n = samples.len();
    let m = per_sample;
    let mut sigma = vec![0.0f32; n];
    let mut outputs = vec![T::default(); n * m];
    const PIECE: usize = 32 * CHUNK;
    for start in (0..n).step_by(PIECE) {
        let end = (start + PIECE).min(n);
        let padded = (end - start).div_ceil(CHUNK) * CHUNK;
        let mut pos = samples.positions[start..end].to_vec();
        pos.resize(padded, [0.5; 3]);
        let mut s = sh[start..end].to_vec();
        s.resize(padded, [0.0; SH_DIM]);
        let (mut sg, mut out) = (vec![0.0; padded], vec![T::default(); padded * m]);
        query(&pos, &s, &mut sg, &mut out);
        sigma[start..end].copy_from_slice(&sg[..end - start]);
        outputs[start * m..end * m].copy_from_slice(&out[..(end - start) * m]);
    }
    QueriedGroup { samples, spans, sigma, outputs }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occupancy_probes_stay_a_step_or_two_of_samples() {
        // nerfacc's cadence at 64³; the probes a step grow with resolution² beyond, not resolution³.
        assert_eq!(occupancy_update_every(32), 16);
        assert_eq!(occupancy_update_every(64), 16);
        assert_eq!(occupancy_update_every(128), 64);
        for r in [64, 128] {
            let probes_a_step = r * r * r / occupancy_update_every(r) as usize;
            assert!(probes_a_step <= 2 << 14, "{r}³: {probes_a_step} probes a step");
        }
    }
}

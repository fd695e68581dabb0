//! Training the transient field (the steady loop, `nerf::train_loop`, with histograms as
//! targets): random pixels of the training cubes (uniformly by default; through the steady
//! trainer's error map, `nerf::error_map`, when asked), rays marched through the occupancy grid,
//! blocks forward and backward in parallel, Adam, the grid updated every few steps, the ray
//! count adapted to `target_samples`. This module supplies the pixels and their histograms,
//! the block pass of `transient::field` and what the log measures.
//!
//! Outputs next to the model: the model file (`transient::checkpoint`), rewritten atomically
//! every `checkpoint_every_s` seconds and at the end, and `MODEL.log.csv` with
//! `step, seconds, loss, heldout_relative_l1, heldout_image_psnr, rays, occupied`: seconds of
//! training (logging and checkpoints excluded), the mean loss since the last row, then on a
//! fixed subset of held-out pixels (of the test views; of training views when the split holds
//! none out) the histograms' relative L1 (Σ|y − x| / Σ x) and the time-integrated image's PSNR
//! (normalised, clipped to [0, 1]). A run that finds its model file resumes from it bit for
//! bit (the batches depend only on seed and step); one that meets a NaN stops with an error
//! before writing, so the last good checkpoint survives.

use std::path::Path;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::carve::{free_cells, window_starts_before_every_return, CarveView};
use super::checkpoint;
use super::data::{read_cube, RenderData, SplitPrior};
use super::field::{train_block, with_scratch, BlockInput, BlockStats, SampleSpread, TermWeights, TimeModel};
use super::model::{self, pixel_angle, sub_pixel, TransientConfig, TransientModel};
use super::time::{Basis, HistogramLoss, Irf, TimeAxis};
use crate::nerf::adam::Adam;
use crate::nerf::dataset::{pixel_ray, pixel_ray_at};
use crate::nerf::error_map::{ErrorMap, ErrorMapConfig};
use crate::nerf::model::ModelConfig;
use crate::nerf::rng::Rng;
use crate::nerf::train_loop::{self, LogCsv, ModelMut, RayBlocks, StepResult, Trainee};
pub use crate::nerf::train_loop::{log_path, StepScratch};
use crate::nerf::trainer::TrainConfig;
use crate::transient::cube::Cube;

/// Onset delays of the indirect basis kernels (`time::Basis`) as fractions of the scene box's
/// side (OPL): a geometric grid from light that took a short detour near a surface to light
/// that crossed the scene twice. Each kernel's mean spread after its onset is half the gap to
/// the next onset (the last one's, half its own onset), so together they tile the delay axis.
pub const BASIS_ONSETS_OF_BOX: [f64; 8] = [0.0, 0.03, 0.06, 0.125, 0.25, 0.5, 1.0, 2.0];

/// The view encoding's bands (`field::view_encoding`): all four. Measured on the plane of
/// `cargo bench --bench tfield`'s `offring` section (one run each, 300 steps): the direct PSNR
/// on the training arc and at 0.75× its radius was 22.99 / 20.68 dB with 4 bands, 22.30 /
/// 19.74 with 2 and 20.86 / 16.17 with 1: fewer bands lose on both arcs.
pub const VIEW_BANDS: u32 = 4;

/// The weight of the arrival term (`field::TermWeights::arrival`). Measured on the two planes
/// of `tests/cli/tfield.rs` (300 steps): at 1 the indirect part held 0.145 / 0.10 of the
/// truth's indirect energy (floor / wall) against 0.13 / 0.08 without the term; at 10 it put
/// 90 % of the indirect peaks before the shortest two-bounce path. On the bunny (README) it
/// moved the direct PSNR from 28.0 to 28.3 dB and the indirect from 17.5 to 17.6.
pub const ARRIVAL_WEIGHT: f32 = 1.0;

/// The weight of the distortion loss (`field::distortion`, distances in units of the median
/// camera distance). Measured on the bunny of `cargo bench --bench tfield` (100 views at 64²,
/// 64 spp; 10 of the odd views against the exact split, direct / indirect dB; one run each,
/// idle machine; README, "A time-resolved field"): with one ray a pixel, 60 s of training,
/// 27.66 / 19.03 without it, 30.43 / 19.48 at 0.01, 30.28 / 19.18 at 0.1 and 26.96 / 17.20 at
/// 1 (at 1 the far floor, whose footprints span many bins, turned blotchy); with 4 rays a pixel
/// and 120 s, 31.42 / 21.06 at 0.01 and 30.46 / 20.68 at 0.1.
pub const DISTORTION_WEIGHT: f32 = 0.01;

/// Rays a training pixel (`TransientConfig::rays_per_pixel`). Same measurement as
/// [`DISTORTION_WEIGHT`], 120 s: one ray 28.58 / 18.78 dB without the distortion loss and
/// 30.16 / 18.82 with it at 0.01; 4 rays 31.42 / 21.06 with it.
pub const RAYS_PER_PIXEL: u32 = 4;

/// Whether pixels are spread by their footprints' depths (`TransientConfig::footprint_spread`,
/// `train --footprint`). Measured on the 200-view bunny of `cargo bench --bench tfield` (120 s,
/// the 100 odd views against the exact split, direct / indirect dB, one run each, otherwise
/// idle): 4 jittered rays a pixel (the default) 33.97 and 33.85 / 24.77 and 24.47 in two runs;
/// one ray a pixel in 2 × 2 quads of pixels, spread (`neighbours`) 33.96 / 24.04; 2 × 2 rays
/// sharing one jitter, each spread (`spread-rays`) 33.48 / 25.36, at the strata's centres
/// without jitter 32.91 / 25.33. The spread fixes the far floor, which the default fits as
/// faint density and zero-delay indirect light (a bright band along the top of its indirect
/// images), but costs direct light, and on the plane of `tests/cli/tfield.rs` 4 of its lit
/// pixels peaked outside their footprint's OPL range: off by default.
pub const FOOTPRINT_SPREAD: bool = false;

/// The weight of the split prior (`TransientConfig::split_prior_weight`). Same measurement
/// (4 rays a pixel, distortion 0.01, 120 s). With the linear spread and the Poisson deviance
/// that fitted faint bins at their mean − ε (session 7): 31.42 / 21.06 dB without it,
/// 32.83 / 22.49 at 1, 34.61 / 23.93 at 3, 36.32 / 24.39 at 10, 32.96 / 19.63 at 100, and at
/// 10 falling to 0 over the first half of the run 31.71 / 22.45. With samples spread over
/// their intervals: 34.25 / 22.87 at 1, 34.00 / 24.51 at 3, 36.30 / 25.25 at 10; with the
/// deviance fixed too (the defaults): 33.95 / 23.80 at 1 and 35.09 / 25.05 at 3, where
/// separate-then-train scores 24.56 / 24.56 on the same views. At 10 the corner of
/// `tests/cli/tfield.rs` fails: the prior pulls the floor's direct light below its return, and
/// the indirect part holds 1.2 % of the light within 3 bins of it (the truth's indirect light
/// 0.43 %; at 3, 0.20 %), its peak at the direct return on 584 of 1487 floor pixels.
pub const SPLIT_PRIOR_WEIGHT: f32 = 3.0;

/// The weight of space carving (`field::space_carving`, `train --space-carving-weight`).
/// Measured on the 200-view bunny of `cargo bench --bench tfield` (120 s, direct / indirect dB
/// against the exact split; README, session 13): at 0.1 seed 2 still failed (22.43 / 19.00,
/// without it 22.85 / 17.91); at 1 with the grid carved ([`CARVE_FREE_SPACE`], its free cells
/// counted in the mean) seed 0 scored 28.03 / 22.33, where without the term that setup held
/// 29.5 dB on the held-out check pixels at 106 s against 30.1 with it: no gain. Off.
pub const SPACE_CARVING_WEIGHT: f32 = 0.0;

/// The opacity prior's weight (`field::opacity_prior`, `train --opacity-weight`) at the start
/// of training, on the rays of pixels whose return spans at most [`OPACITY_MAX_SPAN_BINS`].
/// Measured on the 200-view bunny of `cargo bench --bench tfield` (120 s, the 100 odd views
/// against the exact split, direct / indirect dB; README, session 15): without it seed 2's field
/// stays a fog of opacity 0.02 (22.09 / 17.29, seed 0 33.90 / 24.77, seed 1 32.97 / 25.44);
/// at 0.03 it still does (21.74 / 17.61); at 0.1 on every lit pixel seed 2 scores 31.27 /
/// 24.44 but seed 0 loses 1.3 dB (32.58 / 24.85: thick surfaces, 5 % of the grid occupied
/// where 1.4 % was, half the rays a step); at 0.1 on the narrow returns only (the default),
/// seeds 0–3 33.68 / 25.52, 32.92 / 25.66, 32.94 / 23.44 and 28.89 / 20.39, where without it
/// seeds 2 and 3 stay a fog (22.09 / 17.29, 21.49 / 17.77). At 0.3 seed 3 leaves the fog sooner
/// (32.41 / 25.47), but seed 0 loses 1.6 dB (32.32 / 24.82) and on the corner of
/// `tests/cli/tfield.rs` the indirect part takes 1 % of the light within 3 bins of the direct
/// return (the truth's 0.43 %).
pub const OPACITY_WEIGHT: f32 = 0.1;

/// The fraction of the run over which the opacity prior falls to 0 (`train --opacity-fade`;
/// none: the whole run at full weight). At 1 falling to 0 over the first 30 % (every lit pixel):
/// seed 2 30.98 / 24.80, seed 0 31.93 / 24.21: what the prior built stays, so fading gains
/// nothing.
pub const OPACITY_FADE: Option<f32> = None;

/// The longest return (bins from the first arrival to the end of the footprint's depths,
/// `data::SplitPrior::span`) on whose pixel the opacity prior acts. A short return is a surface
/// seen nearly head-on within one footprint, whose depth the cube pins down; over a long one
/// (a grazing floor, an edge between two surfaces) the pixel's rays may end anywhere in it, and
/// asking each to end inside it builds a thick surface there (the 1.3 dB the prior cost seed 0
/// on every lit pixel).
pub const OPACITY_MAX_SPAN_BINS: u32 = 4;

/// Whether the occupancy grid starts with the cells the cubes leave nothing in marked free
/// (`carve`, `train --carve`). Same bench (README, session 13): seed 0 36.89 / 25.48 dB in
/// 6,801 steps (without: 35.61 / 25.55 in 5,961; separate-then-train 36.00 / 25.51), but seed 2
/// fails either way (22.28 / 9.38 with, 22.85 / 17.91 without), and seed 1 was on the same
/// plateau at 54 s of 120 (held-out relative L1 0.455 where seed 0 reaches 0.22; its final
/// score was lost with the machine). Off until it holds on every seed.
pub const CARVE_FREE_SPACE: bool = false;

/// Samples a step aims at for the time-resolved field (`TrainConfig::target_samples`;
/// `train --batch-samples` sets it): [`SMALL_SET_SAMPLES`] when the training views hold fewer
/// than [`LARGE_SET_PIXELS`] pixels, else [`LARGE_SET_SAMPLES`]. Measured on the bunny, held-out
/// views against the exact split, direct / indirect dB, one run a line, otherwise idle:
/// - 200 views at 64² (100 train, 409,600 pixels; `cargo bench --bench tfield`, 120 s): in
///   session 8 2^15 31.96 / 23.91 (1628 steps), 2^14 33.97 / 24.77 (2931), 2^13 34.81 / 25.52
///   (4031), 2^12 33.33 / 24.71 (5537); in session 12 (occupancy probes once a cell, no serial
///   gradient scan) 2^14 34.74 / 24.97 (3713 steps), 2^13 35.91 / 25.86 (6842).
/// - 40 views at 64², 64 spp (20 train, 81,920 pixels; 60 s, two seeds): 2^14 29.79 / 22.80 and
///   28.65 / 21.68, 2^13 29.16 / 22.15 and 30.43 / 22.90: even within the spread between seeds.
/// - The quick preset's 40 views at 48², 256 spp (20 train, 46,080 pixels; 60 s, `eval`'s
///   scores at the model's white level, two seeds): 2^14 31.90 / 38.64 and 26.86 / 36.56,
///   2^13 27.16 / 34.99 and 25.45 / 35.49 (session 8, one run of `run --field both`: 29.11 /
///   23.38 against 24.66 / 19.21). Why the small set loses at 2^13 was not measured; the rule
///   follows these figures only.
pub fn target_samples(train_pixels: usize) -> usize {
    if train_pixels >= LARGE_SET_PIXELS {
        LARGE_SET_SAMPLES
    } else {
        SMALL_SET_SAMPLES
    }
}

/// [`target_samples`] of a training set smaller than [`LARGE_SET_PIXELS`]: the steady field's 2^14.
pub const SMALL_SET_SAMPLES: usize = 1 << 14;

/// [`target_samples`] of a training set of [`LARGE_SET_PIXELS`] or more.
pub const LARGE_SET_SAMPLES: usize = 1 << 13;

/// The training pixels from which [`LARGE_SET_SAMPLES`] are taken: 2^17, between the largest
/// set where 2^14 was measured better (46,080) and the 409,600 where 2^13 was, nearer the
/// small end (81,920 pixels already came out even). The default preset's 100 training views of
/// 100² hold 10^6, the quick preset's 20 of 48² 46,080.
pub const LARGE_SET_PIXELS: usize = 1 << 17;

/// `base` (the command line's or the pipeline's training settings) with the time-resolved
/// field's own defaults for `data`'s training views: [`target_samples`] and [`ERROR_MAP`].
pub fn with_defaults(base: TrainConfig, data: &RenderData) -> TrainConfig {
    TrainConfig { target_samples: target_samples(data.train_pixels()), error_map: ERROR_MAP, ..base }
}

/// The time-resolved field's error map (`TrainConfig::error_map`; `train --error-map-share`
/// sets its share): off, every training pixel drawn uniformly. Measured on the 200-view bunny
/// of `cargo bench --bench tfield` (120 s, the 100 odd views against the exact split, one run
/// each, otherwise idle, 2^14 samples a step): uniform 33.97 / 24.77 dB direct / indirect, half the pixels by the
/// map (8-pixel tiles scored by each pixel's loss, the steady field's default) 35.22 / 23.85.
/// The map follows the loss, which the bright direct returns dominate, and the dim pixels that
/// hold most indirect light are drawn less; the indirect part is the one short of the issue's
/// aim, so the default stays uniform.
pub const ERROR_MAP: ErrorMapConfig = ErrorMapConfig::OFF;

/// The march step of t as a fraction of a bin of OPL (`config_for`), each sample's light spread
/// over its own OPL interval of half a bin (`field::SampleSpread::Interval`). Measured on the
/// bunny of `cargo bench --bench tfield` (100 views at 64², 64 spp, 120 s, 10 of the odd views
/// against the exact split, direct / indirect dB, one run each, load 5–8 from this and another
/// training): a step of half a bin spread linearly (one bin of OPL, the models before) 32.83 /
/// 22.49, a quarter of a bin spread over its interval 34.25 / 22.87, with the held-out cube's
/// relative L1 halved (0.45 → 0.22): the render's returns that fill one bin (a quarter of the
/// bunny's pixels hold over 78 % of their return's light in one bin) the field can now make,
/// where spread linearly it held at most 58 %. An eighth of a bin lost the occupancy grid (half
/// the box marked occupied after 300 steps, 21.89 / 17.64).
pub const MARCH_STEP_OF_BIN: f64 = 0.25;

/// The indirect basis for a scene box of `box_side` and bins of `bin_width_opl`: the kernels of
/// [`BASIS_ONSETS_OF_BOX`], onsets rounded to whole bins.
pub fn basis_for(box_side: f64, bin_width_opl: f64) -> Basis {
    let bins = |f: f64| f * box_side / bin_width_opl;
    let kernels: Vec<(u32, f64)> = BASIS_ONSETS_OF_BOX
        .iter()
        .enumerate()
        .map(|(j, &f)| {
            let next = BASIS_ONSETS_OF_BOX.get(j + 1).copied().unwrap_or(2.0 * f);
            (bins(f).round().min(u32::MAX as f64) as u32, 0.5 * bins(next - f))
        })
        .collect();
    Basis::new(&kernels)
}

/// The model's settings for a render folder: the steady defaults for its cameras
/// (`ModelConfig::for_dataset`) with a march step fine enough for its bins, its time window,
/// illumination and sensor response.
pub fn config_for(data: &RenderData, loss: HistogramLoss, image_weight: f32) -> TransientConfig {
    let cams = data.camera_dataset();
    let mut base = ModelConfig::for_dataset(&cams, [0.0; 3]);
    let box_side = base.scene.size as f64;
    // At most MARCH_STEP_OF_BIN of a bin of OPL a step of t (a step of t is two of OPL): a
    // surface's return then lands where its depth says to within a bin, not where a coarser
    // sample grid happens to fall (at the steady field's one sample a pixel footprint a step
    // spans several bins, and the per-ray jitter would move a sharp peak by as many between
    // steps); with each sample's light spread over its own interval, the step is how sharp a
    // return can be.
    let step = base.render.march.step.min((MARCH_STEP_OF_BIN * data.axis.bin_width_opl) as f32);
    base.render.march.step = step;
    base.render.march.max_samples = ((3f32.sqrt() * base.scene.size / step).ceil() as usize + 1).min(8192);
    let c = base.scene.min.map(|v| v as f64 + 0.5 * box_side);
    let mut dist: Vec<f64> =
        cams.views.iter().map(|v| (v.camera.origin() - glam::DVec3::new(c[0], c[1], c[2])).length()).collect();
    dist.sort_by(f64::total_cmp);
    let time = TimeModel {
        axis: data.axis,
        basis: basis_for(box_side, data.axis.bin_width_opl),
        irf: Irf::gaussian(data.irf_sigma_bins),
        reference_distance: dist[dist.len() / 2].max(1e-6) as f32,
        view_bands: VIEW_BANDS,
        spread: SampleSpread::Interval,
    };
    TransientConfig {
        base,
        time,
        illumination: data.illumination,
        loss,
        image_weight,
        arrival_weight: ARRIVAL_WEIGHT,
        distortion_weight: DISTORTION_WEIGHT,
        rays_per_pixel: RAYS_PER_PIXEL,
        split_prior_weight: SPLIT_PRIOR_WEIGHT,
        footprint_spread: FOOTPRINT_SPREAD,
        space_carving_weight: SPACE_CARVING_WEIGHT,
        carve_free_space: CARVE_FREE_SPACE,
        opacity_weight: OPACITY_WEIGHT,
        opacity_fade: OPACITY_FADE,
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    pub step: u64,
    pub seconds: f64,
    pub loss: f64,
    pub heldout_relative_l1: f64,
    pub heldout_image_psnr: f64,
    pub rays: usize,
    pub occupied: f64,
}

impl LogCsv for LogRow {
    const HEADER: &'static str = "step,seconds,loss,heldout_relative_l1,heldout_image_psnr,rays,occupied";

    fn csv(&self) -> String {
        let r = self;
        format!(
            "{},{:.3},{:.6e},{:.5},{:.4},{},{:.4}",
            r.step, r.seconds, r.loss, r.heldout_relative_l1, r.heldout_image_psnr, r.rays, r.occupied
        )
    }

    fn from_fields(f: &[f64]) -> LogRow {
        LogRow {
            step: f[0] as u64,
            seconds: f[1],
            loss: f[2],
            heldout_relative_l1: f[3],
            heldout_image_psnr: f[4],
            rays: f[5] as usize,
            occupied: f[6],
        }
    }

    fn describe(&self) -> String {
        format!(" (step {})", self.step)
    }
}

/// What a checkpoint remembers of training (the steady field's state with this log); its
/// `dataset` names the render folder and split, which a resumed run must share.
pub type TrainState = crate::nerf::trainer::TrainState<LogRow>;

/// How a run ended.
#[derive(Clone, Debug)]
pub struct Summary {
    pub state: TrainState,
    pub resumed_from: Option<u64>,
    pub already_done: bool,
    pub white_level: f32,
}

/// Trains (or resumes) a transient model on `data`'s training views, writing `model_path`.
/// `model_config` is used for a fresh model only.
pub fn train(
    data: &RenderData,
    model_path: &Path,
    model_config: TransientConfig,
    config: TrainConfig,
    show_progress: bool,
) -> Result<Summary> {
    ensure!(config.steps.is_some() || config.time_budget_s.is_some(), "give a step count or a time budget");
    model_config.base.field.validate()?;
    let (cubes, white) = data.training_cubes()?;
    let root = data.render.root.canonicalize().unwrap_or_else(|_| data.render.root.clone());
    let id = format!("{} (train views {:?})", root.display(), data.train);
    let ((mut model, errors), mut adam, mut state, resumed_from) =
        train_loop::resume_or_start(model_path, &config, id, checkpoint::load_with_error_map, || {
            let model = TransientModel::new(model_config, config.seed, white);
            let n = model.field.n_params;
            ((model, None), n)
        })?;
    let white = model.white_level;
    if model.config.carve_free_space {
        // Recomputed on a resume: the same cubes give the same cells, which the saved grid
        // already holds at 0.
        model.occupancy.mark_free(free_space(data, &model.config, &cubes));
    }
    if state.finished() {
        write_log(model_path, &state.log)?;
        return Ok(Summary { state, resumed_from, already_done: true, white_level: white });
    }
    let cfg = state.config.clone();
    let check = check_subset(&model, data, &cubes, white, cfg.psnr_pixels, cfg.seed)?;
    let (view_start, total_pixels) = train_loop::view_starts(cubes.iter().map(Cube::pixels));
    let train_cameras: Vec<_> = data.train.iter().map(|&i| data.cameras[i].clone()).collect();
    let bar = train_loop::progress_bar("train --transient", &cfg, show_progress, state.step, state.seconds);
    // The opacity prior takes its windows from the same split.
    let prior = if model.config.split_prior_weight > 0.0 || model.config.opacity_weight > 0.0 {
        data.prior_direct(&cubes, white)
    } else {
        Vec::new()
    };
    let mut error_map = ErrorMap::new(cubes.iter().map(|c| (c.width, c.height)), cfg.error_map.tile);
    debug_assert_eq!(error_map.n_pixels(), total_pixels, "every cube's pixels fill its width × height");
    // The errors travel with the model until the map takes them.
    error_map.restore(errors).with_context(|| model_path.display().to_string())?;
    let sources =
        Sources { cameras: &train_cameras, cubes: &cubes, view_start: &view_start, total_pixels, prior: &prior };
    let mut trainee = Transient {
        model: &mut model,
        sources,
        check,
        scratch: StepScratch::default(),
        error_map,
        error_config: cfg.error_map.clone(),
    };
    train_loop::run(&mut trainee, model_path, &mut state, &mut adam, &bar, &mut |_, _| {})?;
    Ok(Summary { state, resumed_from, already_done: false, white_level: white })
}

/// The transient field as the shared loop trains it.
struct Transient<'a> {
    model: &'a mut TransientModel,
    sources: Sources<'a>,
    check: CheckSet,
    scratch: StepScratch,
    error_map: ErrorMap,
    error_config: ErrorMapConfig,
}

impl Trainee for Transient<'_> {
    type Row = LogRow;

    fn model_mut(&mut self) -> ModelMut<'_> {
        let m = &mut *self.model;
        ModelMut { field: &m.field, params: &mut m.params, occupancy: &mut m.occupancy, config: &m.config.base }
    }

    fn gradient(&mut self, step: u64, progress: f64, rays: usize, seed: u64, grads: &mut [f32]) -> StepResult {
        let model = &*self.model;
        let sampling = (self.error_config.share > 0.0).then_some((&self.error_map, &self.error_config));
        let batch = make_batch(model, &self.sources, rays, step, seed, sampling);
        let (stats, n_samples) = forward_backward(model, &batch, progress, grads, &mut self.scratch);
        if sampling.is_some() {
            debug_assert_eq!(batch.tile.len(), stats.pixel_loss.len());
            for (&tile, &e) in batch.tile.iter().zip(&stats.pixel_loss) {
                self.error_map.update(tile as usize, e, self.error_config.rate);
            }
            self.error_map.refresh();
        }
        // As the steady trainer does, the MLP gradient is scanned, not the hash tables' (about
        // 6 M floats on the bench's bunny, a serial pass longer than Adam's parallel one): a
        // non-finite encoding gradient comes from a non-finite first-layer gradient.
        let finite = stats.loss.is_finite() && grads.iter().skip(model.field.density_offset).all(|g| g.is_finite());
        StepResult { loss: stats.loss, finite, n_samples, n_rays: batch.n_rays() }
    }

    fn log_row(&mut self, step: u64, seconds: f64, loss: f64, rays: usize) -> LogRow {
        let (rel_l1, psnr) = self.check.measure(self.model);
        LogRow {
            step,
            seconds,
            loss,
            heldout_relative_l1: rel_l1,
            heldout_image_psnr: psnr,
            rays,
            occupied: self.model.occupancy.occupied_fraction(),
        }
    }

    fn progress_message(&self, row: &LogRow, loss: f64, _next_rays: usize) -> String {
        format!(
            "loss {loss:.3e}  held-out rel. L1 {:.3}  image {:.2} dB",
            row.heldout_relative_l1, row.heldout_image_psnr
        )
    }

    fn save(&self, path: &Path, state: &TrainState, adam: &Adam) -> Result<()> {
        let errors: &[f32] = if self.error_config.share > 0.0 { &self.error_map.error } else { &[] };
        checkpoint::save_with_error_map(path, self.model, Some((state, adam)), errors)
    }
}

/// Writes `MODEL.log.csv` atomically.
pub fn write_log(model_path: &Path, log: &[LogRow]) -> Result<()> {
    train_loop::write_log(model_path, log)
}

/// Reads the CSV log back (for tests and benchmarks).
pub fn read_log(model_path: &Path) -> Result<Vec<LogRow>> {
    train_loop::read_log(model_path)
}

/// The training pixels a batch draws from.
pub struct Sources<'a> {
    pub cameras: &'a [crate::converters::Camera],
    /// Normalised training cubes, one a camera.
    pub cubes: &'a [Cube],
    pub view_start: &'a [usize],
    pub total_pixels: usize,
    /// Per training view the prior's direct image and windows (`RenderData::prior_direct`);
    /// empty without a prior.
    pub prior: &'a [SplitPrior],
}

/// A training batch: the marched samples in blocks (as the steady batch), `rays_per_pixel`
/// consecutive rays a pixel, and per pixel its target histogram.
pub struct Batch {
    rays: RayBlocks,
    target: Vec<f32>,
    rays_per_pixel: usize,
    /// Per pixel the prior's direct light (empty without a prior).
    prior: Vec<f32>,
    /// Per pixel the OPL range of the prior's direct light, a bin wider on each side
    /// (`field::BlockInput::window`; empty without a prior).
    window: Vec<[f32; 2]>,
    /// Per pixel its error-map tile (empty without an error map).
    tile: Vec<u32>,
    /// With footprint spreads, per 2 × 2 quad of rays (four pixels, or one pixel's rays) the
    /// angle between neighbouring rays (`field::BlockInput::quads`); else empty.
    quads: Vec<f32>,
}

impl Batch {
    pub fn n_rays(&self) -> usize {
        self.rays.n_rays()
    }

    pub fn n_pixels(&self) -> usize {
        self.rays.n_rays() / self.rays_per_pixel
    }

    pub fn n_samples(&self) -> usize {
        self.rays.n_samples()
    }
}

/// Draws random training pixels for `step`, as many as `n_rays` rays hold (at least one), and
/// marches their rays: with one ray a pixel the pixel's centre, else `rays_per_pixel` rays a
/// pixel, each at a random point of its stratum (`model::sub_pixel`), so that the mean of a
/// pixel's rays estimates the mean over its area that the render recorded.
#[allow(clippy::too_many_arguments)]
pub fn make_batch(
    model: &TransientModel,
    src: &Sources,
    n_rays: usize,
    step: u64,
    seed: u64,
    sampling: Option<(&ErrorMap, &ErrorMapConfig)>,
) -> Batch {
    let k = model.config.rays_per_pixel.max(1) as usize;
    let spread = model.config.footprint_spread;
    if spread && k == 1 {
        return make_quad_batch(model, src, n_rays, step, seed, sampling);
    }
    let n_rays = (n_rays / k).max(1) * k;
    let stream = step.wrapping_add(0x7A3B << 32);
    let (rays, pixels) =
        train_loop::march_batch(&model.config.base, &model.occupancy, n_rays, k, seed, stream, |r, rng| {
            if k == 1 {
                let (view, local, tile) = draw_pixel(src, sampling, rng);
                let camera = &src.cameras[view];
                let w = camera.intrinsics.width as usize;
                let (o, d) = pixel_ray(camera, (local / w) as u32, (local % w) as u32);
                return (o, d, (view, local, tile));
            }
            // The pixel from the pixel's own stream, shared by its rays. Spread rays share one
            // jitter too (drawn from that stream after the pixel), so they stay half a pixel
            // apart and the distance changes between them measure the footprint.
            let mut shared = Rng::stream(seed, stream ^ PIXEL_STREAM, (r / k) as u64);
            let (view, local, tile) = draw_pixel(src, sampling, &mut shared);
            let jitter = if spread { &mut shared } else { rng };
            let jitter = (jitter.uniform() as f64, jitter.uniform() as f64);
            let camera = &src.cameras[view];
            let w = camera.intrinsics.width as usize;
            let (fx, fy) = sub_pixel(k as u32, (r % k) as u32, jitter);
            let (o, d) = pixel_ray_at(camera, (local / w) as u32, (local % w) as u32, fx, fy);
            (o, d, (view, local, tile))
        });
    let (target, prior, window, tile) =
        pixel_targets(src, pixels.iter().step_by(k), sampling.is_some(), &model.config.time.axis);
    // With spreads, a pixel's 2 × 2 rays are a quad whose rays are half a pixel apart.
    let s = model::grid_side(k as u32) as f32;
    let quads = if spread {
        pixels.iter().step_by(k).map(|&(view, _, _)| pixel_angle(&src.cameras[view]) / s).collect()
    } else {
        Vec::new()
    };
    Batch { rays, target, rays_per_pixel: k, prior, window, tile, quads }
}

/// [`make_batch`] for neighbour footprints: pixels in 2 × 2 quads, one ray through each
/// pixel's centre, in the order `field::quad_footprints` takes. A quad is the one of the view's
/// tiling by 2 × 2 blocks holding a drawn pixel (uniformly or by the error map), the last block
/// of a row or column moved inward when the side is odd (a view one pixel wide repeats its
/// column: no spread along it).
fn make_quad_batch(
    model: &TransientModel,
    src: &Sources,
    n_rays: usize,
    step: u64,
    seed: u64,
    sampling: Option<(&ErrorMap, &ErrorMapConfig)>,
) -> Batch {
    let n_rays = (n_rays / 4).max(1) * 4;
    let stream = step.wrapping_add(0x7A3B << 32);
    let first = |x: u32, side: u32| (x & !1).min(side.saturating_sub(2));
    let (rays, pixels) =
        train_loop::march_batch(&model.config.base, &model.occupancy, n_rays, 4, seed, stream, |r, _| {
            let mut rng = Rng::stream(seed, stream ^ PIXEL_STREAM, (r / 4) as u64);
            let (view, local, _) = draw_pixel(src, sampling, &mut rng);
            let camera = &src.cameras[view];
            let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
            let local = local as u32;
            let corner = (r % 4) as u32;
            let col = (first(local % w, w) + corner % 2).min(w - 1);
            let row = (first(local / w, h) + corner / 2).min(h - 1);
            let local = (row * w + col) as usize;
            let tile = sampling.map_or(0, |(map, _)| map.tile_of(src.view_start[view] + local) as u32);
            let (o, d) = pixel_ray(camera, row, col);
            (o, d, (view, local, tile))
        });
    let (target, prior, window, tile) = pixel_targets(src, pixels.iter(), sampling.is_some(), &model.config.time.axis);
    let quads = pixels.iter().step_by(4).map(|&(view, _, _)| pixel_angle(&src.cameras[view])).collect();
    Batch { rays, target, rays_per_pixel: 1, prior, window, tile, quads }
}

/// A training pixel drawn uniformly or through the error map: (view, pixel in the view, tile).
fn draw_pixel(src: &Sources, sampling: Option<(&ErrorMap, &ErrorMapConfig)>, rng: &mut Rng) -> (usize, usize, u32) {
    let (pixel, tile) = match sampling {
        Some((map, config)) => {
            let (pixel, tile, _) = map.draw(rng, config.share);
            (pixel, tile as u32)
        }
        None => (rng.below(src.total_pixels as u64) as usize, 0),
    };
    let view = src.view_start.partition_point(|&s| s <= pixel) - 1;
    (view, pixel - src.view_start[view], tile)
}

/// Per drawn pixel (view, pixel in the view, tile) its target histogram, its prior's direct
/// light and the OPL range of it a bin wider on each side (none without a prior; empty where
/// the return spans more than [`OPACITY_MAX_SPAN_BINS`]), and its tile (none without an error
/// map).
fn pixel_targets<'a>(
    src: &Sources,
    pixels: impl Iterator<Item = &'a (usize, usize, u32)>,
    tiles: bool,
    axis: &TimeAxis,
) -> (Vec<f32>, Vec<f32>, Vec<[f32; 2]>, Vec<u32>) {
    let mut target = Vec::with_capacity(pixels.size_hint().0 * axis.bins);
    let (mut prior, mut window, mut tile) = (Vec::new(), Vec::new(), Vec::new());
    let opl = |bin: f64| (axis.start_opl + bin * axis.bin_width_opl) as f32;
    for &(view, local, t) in pixels {
        target.extend_from_slice(src.cubes[view].histogram(local));
        if let Some(p) = src.prior.get(view) {
            prior.push(p.direct[local]);
            let [a, b] = p.window[local];
            let narrow = a < b && p.span[local] <= OPACITY_MAX_SPAN_BINS;
            window.push(if narrow { [opl(a as f64 - 1.0), opl(b as f64 + 1.0)] } else { [0.0, 0.0] });
        }
        if tiles {
            tile.push(t);
        }
    }
    (target, prior, window, tile)
}

/// The tag of the pixels' random streams when a pixel has several rays.
const PIXEL_STREAM: u64 = 0x51B0 << 48;

/// Forward and backward of a whole batch at `progress` (the run's fraction done, which the
/// opacity prior's weight follows), added into `grads` (which Adam's step leaves zeroed);
/// returns the summed statistics and the number of (unpadded) samples.
pub fn forward_backward(
    model: &TransientModel,
    batch: &Batch,
    progress: f64,
    grads: &mut [f32],
    scratch: &mut StepScratch,
) -> (BlockStats, usize) {
    let field = &model.field;
    let cfg = &model.config;
    let bins = cfg.time.axis.bins;
    let k = batch.rays_per_pixel;
    let loss_scale = 1.0 / batch.n_pixels().max(1) as f32;
    let per_block = train_loop::blocks_forward_backward(
        field,
        &model.params,
        &batch.rays,
        grads,
        scratch,
        |samples, rays, mlp_t, d_enc, d_mlp| {
            let input = BlockInput {
                samples,
                target: &batch.target[rays.start / k * bins..rays.end / k * bins],
                rays_per_pixel: k,
                prior: batch.prior.get(rays.start / k..rays.end / k).unwrap_or(&[]),
                window: batch.window.get(rays.start / k..rays.end / k).unwrap_or(&[]),
                quads: (!batch.quads.is_empty()).then(|| &batch.quads[rays.start / 4..rays.end / 4]),
                time: &cfg.time,
                loss: cfg.loss,
                weights: TermWeights {
                    image: cfg.image_weight,
                    arrival: cfg.arrival_weight,
                    distortion: cfg.distortion_weight,
                    split_prior: cfg.split_prior_weight,
                    space_carving: cfg.space_carving_weight,
                    opacity: cfg.opacity_weight_at(progress),
                },
                stop_transmittance: cfg.base.render.stop_transmittance,
                loss_scale,
            };
            with_scratch(|s| train_block(field, &model.params, mlp_t, &input, d_enc, d_mlp, s))
        },
    );
    let mut stats = BlockStats::default();
    for s in &per_block {
        stats.loss += s.loss;
        stats.image_squared_error += s.image_squared_error;
        stats.used_samples += s.used_samples;
        stats.pixel_loss.extend_from_slice(&s.pixel_loss);
    }
    (stats, batch.n_samples())
}

/// The occupancy cells the training cubes show empty (`carve::free_cells`).
pub fn free_space(data: &RenderData, config: &TransientConfig, cubes: &[Cube]) -> Vec<bool> {
    let derived = data.render.json["window_source"]["start_opl"].as_str() == Some("derived");
    let views: Vec<CarveView> = data
        .train
        .iter()
        .zip(cubes)
        .map(|(&i, cube)| {
            let camera = &data.cameras[i];
            let trusted = window_starts_before_every_return(derived, data.axis.start_opl, camera, data.scene_bounds);
            CarveView { camera, cube, trusted }
        })
        .collect();
    free_cells(&config.base.scene, config.base.occupancy.resolution, &data.axis, &views)
}

/// The fixed subset of pixels the log measures the model on.
pub struct CheckSet {
    /// The pixels' rays (`TransientModel::pixel_rays`).
    rays: Vec<([f32; 3], [f32; 3])>,
    /// Per ray the normalised target histogram.
    target: Vec<Vec<f32>>,
}

fn check_subset(
    model: &TransientModel,
    data: &RenderData,
    train_cubes: &[Cube],
    white: f32,
    n: usize,
    seed: u64,
) -> Result<CheckSet> {
    let mut rng = Rng::stream(seed, 0x7C4E, 0);
    let held: Vec<(usize, Cube)> = if data.test.is_empty() {
        data.train.iter().copied().zip(train_cubes.iter().cloned()).collect()
    } else {
        let mut out = Vec::new();
        for &i in &data.test {
            let mut cube = read_cube(&data.render, &data.render.views[i])?;
            cube.data.iter_mut().for_each(|v| *v /= white);
            out.push((i, cube));
        }
        out
    };
    let mut rays = Vec::with_capacity(n);
    let mut target = Vec::with_capacity(n);
    for _ in 0..n.max(1) {
        let (i, cube) = &held[rng.below(held.len() as u64) as usize];
        let p = rng.below(cube.pixels() as u64) as usize;
        rays.extend(model.pixel_rays(&data.cameras[*i], (p / cube.width) as u32, (p % cube.width) as u32));
        target.push(cube.histogram(p).to_vec());
    }
    Ok(CheckSet { rays, target })
}

impl CheckSet {
    /// (relative L1 of the histograms, PSNR of the time-integrated image) on the subset.
    pub fn measure(&self, model: &TransientModel) -> (f64, f64) {
        let (out, _) = model.render_pixels(&self.rays);
        let (mut err, mut mass) = (0.0f64, 0.0f64);
        let (mut pred, mut want) = (Vec::with_capacity(out.len()), Vec::with_capacity(out.len()));
        for (r, x) in out.iter().zip(&self.target) {
            for (a, b) in r.measured.iter().zip(x) {
                err += (a - b).abs() as f64;
                mass += b.abs() as f64;
            }
            pred.push(r.measured.iter().sum::<f32>());
            want.push(x.iter().sum::<f32>());
        }
        let psnr = crate::metrics::psnr_from_mse(crate::metrics::mse_clipped(&pred, &want));
        (err / mass.max(1e-30), psnr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_training_sets_take_the_smaller_step() {
        assert_eq!(target_samples(0), SMALL_SET_SAMPLES);
        assert_eq!(target_samples(LARGE_SET_PIXELS - 1), SMALL_SET_SAMPLES);
        assert_eq!(target_samples(LARGE_SET_PIXELS), LARGE_SET_SAMPLES);
        // The presets' training sets (even views train): the default's 100 views of 100², the
        // quick preset's 20 of 48², the bench's 100 of 64².
        assert_eq!(target_samples(100 * 100 * 100), 1 << 13);
        assert_eq!(target_samples(20 * 48 * 48), 1 << 14);
        assert_eq!(target_samples(100 * 64 * 64), 1 << 13);
    }
}

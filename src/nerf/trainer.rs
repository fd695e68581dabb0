//! Training the steady field (nerfacc's `train_ngp_nerf_occ.py`, on the CPU): draw training
//! pixels of all views (half uniformly, half where an error map of the training pixels says the
//! field is worst, `error_map`; the map takes each step's per-ray errors), march their rays
//! through the occupancy grid, forward and
//! backward the field block by block in parallel, Adam, update the grid every few steps, adapt
//! the ray count so that a step has about `target_samples` samples. The loop, the batch layout
//! and the log file are `train_loop`'s, shared with the transient field; this module supplies
//! the pixels, the colour loss and the PSNR the log measures.
//!
//! Outputs next to the model: the model file itself (a checkpoint, `checkpoint`), rewritten atomically every
//! `checkpoint_every_s` seconds and at the end, and `MODEL.log.csv` with `step, seconds, loss, psnr, rays, occupied`:
//! seconds of training (CPU seconds per worker thread, `crate::clock`, excluding logging and checkpoints), the mean
//! squared error of the batches since the last row (over the rays drawn, so with the error map above the uniform
//! mean), the PSNR on a fixed subset of training pixels rendered as at test
//! time, the rays of the last step and the occupied fraction of the grid. A run that finds its model file resumes from
//! it; one that finds a NaN stops with an error before writing anything, so the last good checkpoint survives.

use std::path::Path;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::checkpoint;
use super::dataset::{pixel_ray, Dataset};
use super::error_map::{ErrorMap, ErrorMapConfig};
use super::field::{train_block, with_scratch, BlockInput, BlockStats};
use super::model::{Model, ModelConfig};
use super::rng::Rng;
use super::train_loop::{self, LogCsv, ModelMut, StepResult, Trainee};
pub use super::train_loop::{log_path, StepScratch};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Stop after this many steps (None: only the time budget stops the run).
    pub steps: Option<u64>,
    /// Stop after this many seconds of training (`crate::clock`: CPU seconds per worker thread),
    /// counted across resumed runs.
    pub time_budget_s: Option<f64>,
    pub seed: u64,
    /// Samples a step aims at (the ray count adapts to it).
    pub target_samples: usize,
    /// Rays of the first step.
    pub initial_rays: usize,
    pub adam: AdamConfig,
    pub checkpoint_every_s: f64,
    /// A log row every this many steps.
    pub log_every: u64,
    /// Training pixels of the fixed PSNR subset.
    pub psnr_pixels: usize,
    /// Where a step's pixels are drawn (`error_map`; the steady field scores a pixel by its
    /// squared colour error, the time-resolved one by its histogram and image loss). Absent in
    /// files written before it existed: every pixel uniform, as they were trained.
    #[serde(default = "error_map_off")]
    pub error_map: ErrorMapConfig,
}

fn error_map_off() -> ErrorMapConfig {
    ErrorMapConfig::OFF
}

impl Default for TrainConfig {
    /// nerfacc's settings except the batch: 2^14 samples a step rather than 2^18, since on two
    /// CPU cores more, smaller steps reach a given PSNR sooner. Measured on fixtures/nerf/suzanne
    /// (`cargo bench --bench nerf -- convergence`, one run each, load 25–30): held-out PSNR at 10
    /// and 20 s of training 20.9 and 23.3 dB with 2^16 samples a step, 22.7 at 10 s with 2^15,
    /// 23.3 and 28.2 dB with 2^14.
    fn default() -> TrainConfig {
        TrainConfig {
            steps: Some(3000),
            time_budget_s: None,
            seed: 0,
            target_samples: 1 << 14,
            initial_rays: 1024,
            adam: AdamConfig::default(),
            checkpoint_every_s: 30.0,
            log_every: 100,
            psnr_pixels: 4096,
            error_map: ErrorMapConfig::DEFAULT,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    pub step: u64,
    pub seconds: f64,
    pub loss: f64,
    pub psnr: f64,
    /// Rays of the last step (the ray count that fills `target_samples`).
    pub rays: usize,
    /// Fraction of occupied grid cells.
    pub occupied: f64,
}

impl LogCsv for LogRow {
    const HEADER: &'static str = "step,seconds,loss,psnr,rays,occupied";

    fn csv(&self) -> String {
        let r = self;
        format!("{},{:.3},{:.6e},{:.4},{},{:.4}", r.step, r.seconds, r.loss, r.psnr, r.rays, r.occupied)
    }

    fn from_fields(f: &[f64]) -> LogRow {
        LogRow { step: f[0] as u64, seconds: f[1], loss: f[2], psnr: f[3], rays: f[4] as usize, occupied: f[5] }
    }

    fn describe(&self) -> String {
        format!(" (step {}, PSNR {:.2} dB)", self.step, self.psnr)
    }
}

/// What a checkpoint remembers of training; `R` is the field's log row (the transient field
/// logs other measures, `transient::trainer::LogRow`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState<R = LogRow> {
    /// Steps done.
    pub step: u64,
    pub seconds: f64,
    pub rays: usize,
    pub config: TrainConfig,
    /// The dataset it trains on (path, views, pixels) — a resumed run must use the same.
    pub dataset: String,
    pub log: Vec<R>,
    /// The losses summed since the last log row and their count: a resumed run's first row
    /// then averages the same steps as an uninterrupted run's. (Absent in files written before
    /// it was kept: an empty window.)
    #[serde(default)]
    pub loss_window: (f64, u64),
}

impl<R> TrainState<R> {
    /// Whether the step count or the time budget is reached.
    pub fn finished(&self) -> bool {
        self.config.steps.is_some_and(|s| self.step >= s)
            || self.config.time_budget_s.is_some_and(|b| self.seconds >= b)
    }

    /// Training progress in [0, 1] for the learning-rate schedule: the larger of the step and
    /// the time fractions.
    pub fn progress(&self) -> f64 {
        let by_steps = self.config.steps.map_or(0.0, |s| self.step as f64 / s.max(1) as f64);
        let by_time = self.config.time_budget_s.map_or(0.0, |b| self.seconds / b.max(1e-9));
        by_steps.max(by_time)
    }
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct Summary {
    pub state: TrainState,
    pub resumed_from: Option<u64>,
    pub already_done: bool,
}

fn dataset_id(data: &Dataset) -> String {
    let path = data.json_path.canonicalize().unwrap_or_else(|_| data.json_path.clone());
    format!("{} ({} views, {} pixels)", path.display(), data.views.len(), data.n_pixels())
}

/// Trains (or resumes training) a model on `data`, writing it to `model_path`. `model_config`
/// is used for a fresh model only. `show_progress` draws a progress bar on stderr.
pub fn train(
    data: &Dataset,
    model_path: &Path,
    model_config: ModelConfig,
    config: TrainConfig,
    show_progress: bool,
) -> Result<Summary> {
    train_observed(data, model_path, model_config, config, show_progress, &mut |_, _| {})
}

/// [`train`], calling `observe` with the model and the training state after every log row
/// (benchmarks evaluate held-out views there; its time is not counted as training time).
pub fn train_observed(
    data: &Dataset,
    model_path: &Path,
    model_config: ModelConfig,
    config: TrainConfig,
    show_progress: bool,
    observe: &mut dyn FnMut(&Model, &TrainState),
) -> Result<Summary> {
    ensure!(config.steps.is_some() || config.time_budget_s.is_some(), "give a step count or a time budget");
    model_config.field.validate()?;
    let id = dataset_id(data);
    let ((mut model, errors), mut adam, mut state, resumed_from) =
        train_loop::resume_or_start(model_path, &config, id, checkpoint::load_with_error_map, || {
            let model = Model::new(model_config, config.seed, data.white_level, data.hdr);
            let n = model.field.n_params;
            ((model, None), n)
        })?;
    if state.finished() {
        write_log(model_path, &state.log)?;
        return Ok(Summary { state, resumed_from, already_done: true });
    }
    let cfg = state.config.clone();
    let psnr_set = psnr_subset(data, cfg.psnr_pixels, cfg.seed);
    let (view_start, total_pixels) = train_loop::view_starts(data.views.iter().map(|v| v.pixels.len()));
    let bar = train_loop::progress_bar("train", &cfg, show_progress, state.step, state.seconds);
    let mut error_map = ErrorMap::new(
        data.views.iter().map(|v| (v.camera.intrinsics.width as usize, v.camera.intrinsics.height as usize)),
        cfg.error_map.tile,
    );
    debug_assert_eq!(error_map.n_pixels(), total_pixels, "every view's pixels fill its width × height");
    // The errors travel with the model until the map takes them.
    error_map.restore(errors).with_context(|| model_path.display().to_string())?;
    let mut trainee = Steady {
        model: &mut model,
        data,
        view_start,
        total_pixels,
        psnr_set,
        scratch: StepScratch::default(),
        error_map,
        error_config: cfg.error_map.clone(),
    };
    train_loop::run(&mut trainee, model_path, &mut state, &mut adam, &bar, &mut |t, s| observe(&*t.model, s))?;
    Ok(Summary { state, resumed_from, already_done: false })
}

/// The steady field as the shared loop trains it.
struct Steady<'a> {
    model: &'a mut Model,
    data: &'a Dataset,
    view_start: Vec<usize>,
    total_pixels: usize,
    psnr_set: PsnrSet,
    scratch: StepScratch,
    error_map: ErrorMap,
    error_config: ErrorMapConfig,
}

impl Trainee for Steady<'_> {
    type Row = LogRow;

    fn model_mut(&mut self) -> ModelMut<'_> {
        let m = &mut *self.model;
        ModelMut { field: &m.field, params: &mut m.params, occupancy: &mut m.occupancy, config: &m.config }
    }

    fn gradient(&mut self, step: u64, _progress: f64, rays: usize, seed: u64, grads: &mut [f32]) -> StepResult {
        let model = &*self.model;
        let sampling = (self.error_config.share > 0.0).then_some((&self.error_map, &self.error_config));
        let batch = make_batch(model, self.data, &self.view_start, self.total_pixels, rays, step, seed, sampling);
        let (stats, n_samples) = forward_backward(model, &batch, grads, &mut self.scratch);
        if sampling.is_some() {
            for (&tile, &e) in batch.tile.iter().zip(&stats.ray_squared_error) {
                self.error_map.update(tile as usize, e, self.error_config.rate);
            }
            self.error_map.refresh();
        }
        let loss = stats.squared_error / (3.0 * batch.n_rays() as f64);
        // The MLP gradient is scanned, not the much larger hash tables' one: a non-finite
        // encoding gradient comes from a non-finite first-layer gradient of the same block.
        let finite = loss.is_finite() && grads.iter().skip(model.field.density_offset).all(|g| g.is_finite());
        StepResult { loss, finite, n_samples, n_rays: batch.n_rays() }
    }

    fn log_row(&mut self, step: u64, seconds: f64, loss: f64, rays: usize) -> LogRow {
        let psnr = subset_psnr(self.model, &self.psnr_set);
        LogRow { step, seconds, loss, psnr, rays, occupied: self.model.occupancy.occupied_fraction() }
    }

    fn progress_message(&self, row: &LogRow, loss: f64, next_rays: usize) -> String {
        format!("loss {:.2e}  PSNR {:.2} dB  {} rays", loss, row.psnr, next_rays)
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

/// The step Δt of the occupancy probes on `model`'s box (`train_loop::occupancy_probe_dt`).
pub fn occupancy_dt(model: &Model) -> f32 {
    train_loop::occupancy_probe_dt(&model.config)
}

/// A training batch: the marched samples of all rays in blocks, and per ray its target colour.
pub struct Batch {
    rays: train_loop::RayBlocks,
    target: Vec<[f32; 3]>,
    /// Per ray: its error-map tile (empty without an error map).
    tile: Vec<u32>,
    /// Per ray: its loss weight (empty: 1 every ray).
    weight: Vec<f32>,
}

impl Batch {
    /// Rays of the batch.
    pub fn n_rays(&self) -> usize {
        self.rays.n_rays()
    }

    /// Samples of the batch (without chunk padding).
    pub fn n_samples(&self) -> usize {
        self.rays.n_samples()
    }
}

/// Draws `n_rays` training pixels for `step` and marches their rays: uniformly, or through
/// `sampling`'s error map (its share of the rays in proportion to the map's errors, with the
/// importance weights as loss weights when it reweights).
#[allow(clippy::too_many_arguments)]
pub fn make_batch(
    model: &Model,
    data: &Dataset,
    view_start: &[usize],
    total_pixels: usize,
    n_rays: usize,
    step: u64,
    seed: u64,
    sampling: Option<(&ErrorMap, &ErrorMapConfig)>,
) -> Batch {
    let stream = step.wrapping_add(0x5A3B << 32);
    let (rays, picked) = train_loop::march_batch(&model.config, &model.occupancy, n_rays, 1, seed, stream, |_, rng| {
        let (pixel, tile, weight) = match sampling {
            Some((map, config)) => map.draw(rng, config.share),
            None => (rng.below(total_pixels as u64) as usize, 0, 1.0),
        };
        let view = view_start.partition_point(|&s| s <= pixel) - 1;
        let local = pixel - view_start[view];
        let v = &data.views[view];
        let w = v.camera.intrinsics.width as usize;
        let (o, d) = pixel_ray(&v.camera, (local / w) as u32, (local % w) as u32);
        (o, d, (v.pixels[local].map(|c| c.clamp(0.0, 1.0)), tile as u32, weight))
    });
    let target = picked.iter().map(|p| p.0).collect();
    let (tile, weight) = match sampling {
        Some((_, config)) => {
            let tile = picked.iter().map(|p| p.1).collect();
            (tile, if config.reweight { picked.iter().map(|p| p.2).collect() } else { Vec::new() })
        }
        None => (Vec::new(), Vec::new()),
    };
    Batch { rays, target, tile, weight }
}

/// Forward and backward of a whole batch, added into `grads`; returns the summed statistics
/// and the number of (unpadded) samples.
pub fn forward_backward(
    model: &Model,
    batch: &Batch,
    grads: &mut [f32],
    scratch: &mut StepScratch,
) -> (BlockStats, usize) {
    let field = &model.field;
    let loss_scale = 1.0 / (3.0 * batch.n_rays().max(1) as f32);
    let rc = &model.config.render;
    let per_block = train_loop::blocks_forward_backward(
        field,
        &model.params,
        &batch.rays,
        grads,
        scratch,
        |samples, rays, mlp_t, d_enc, d_mlp| {
            let input = BlockInput {
                samples,
                target: &batch.target[rays.clone()],
                background: rc.background,
                stop_transmittance: rc.stop_transmittance,
                loss_scale,
                weight: batch.weight.get(rays).unwrap_or(&[]),
            };
            with_scratch(|s| train_block(field, &model.params, mlp_t, &input, d_enc, d_mlp, s))
        },
    );
    let mut stats = BlockStats::default();
    for s in &per_block {
        stats.squared_error += s.squared_error;
        stats.used_samples += s.used_samples;
        stats.ray_squared_error.extend_from_slice(&s.ray_squared_error);
    }
    (stats, batch.n_samples())
}

/// The fixed PSNR subset: `n` training pixels drawn with the run's seed (rays and targets).
pub struct PsnrSet {
    rays: Vec<([f32; 3], [f32; 3])>,
    target: Vec<[f32; 3]>,
}

fn psnr_subset(data: &Dataset, n: usize, seed: u64) -> PsnrSet {
    let mut rng = Rng::stream(seed, 0x9519, 0);
    let mut rays = Vec::with_capacity(n);
    let mut target = Vec::with_capacity(n);
    for _ in 0..n {
        let v = &data.views[rng.below(data.views.len() as u64) as usize];
        let i = rng.below(v.pixels.len() as u64) as usize;
        let w = v.camera.intrinsics.width as usize;
        rays.push(pixel_ray(&v.camera, (i / w) as u32, (i % w) as u32));
        target.push(v.pixels[i]);
    }
    PsnrSet { rays, target }
}

/// PSNR (dB) of the model on the subset, both sides clipped to [0, 1].
pub fn subset_psnr(model: &Model, set: &PsnrSet) -> f64 {
    let (out, _) = model.render_rays(&set.rays);
    let pred: Vec<f32> = out.iter().flat_map(|o| o.colour).collect();
    let want: Vec<f32> = set.target.iter().flatten().copied().collect();
    crate::metrics::psnr_from_mse(crate::metrics::mse_clipped(&pred, &want))
}

/// Reads the CSV log back (for reports and tests).
pub fn read_log(model_path: &Path) -> Result<Vec<LogRow>> {
    train_loop::read_log(model_path)
}

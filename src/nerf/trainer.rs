//! The training loop (nerfacc's `train_ngp_nerf_occ.py`, on the CPU): sample random pixels of
//! all training views, march their rays through the occupancy grid, forward and backward the
//! field block by block in parallel, Adam, update the grid every few steps, adapt the ray count
//! so that a step has about `target_samples` samples.
//!
//! Outputs next to the model: the model file itself (a checkpoint, `checkpoint`), rewritten
//! atomically every `checkpoint_every_s` seconds and at the end, and `MODEL.log.csv` with
//! `step, seconds, loss, psnr, rays, occupied`: seconds of training (excluding logging and
//! checkpoints), the mean squared error of the batches since the last row, the PSNR on a fixed
//! subset of training pixels rendered as at test time, the rays of the last step and the
//! occupied fraction of the grid. A run that finds its model file resumes from it; one that finds a NaN stops
//! with an error before writing anything, so the last good checkpoint survives.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::adam::{lr_factor, Adam, AdamConfig};
use super::checkpoint;
use super::dataset::{pixel_ray, Dataset};
use super::field::{query_density, train_block, with_scratch, BlockInput, BlockStats};
use super::march::{march, Samples};
use super::mlp::CHUNK;
use super::model::{Model, ModelConfig};
use super::rng::Rng;
use super::sh::{sh4, SH_DIM};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Stop after this many steps (None: only the time budget stops the run).
    pub steps: Option<u64>,
    /// Stop after this many seconds of training, counted across resumed runs.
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
}

impl Default for TrainConfig {
    /// nerfacc's settings except the batch: 2^16 samples a step rather than 2^18, since on two
    /// CPU cores four times more, smaller steps reach a given PSNR sooner.
    fn default() -> TrainConfig {
        TrainConfig {
            steps: Some(3000),
            time_budget_s: None,
            seed: 0,
            target_samples: 1 << 16,
            initial_rays: 1024,
            adam: AdamConfig::default(),
            checkpoint_every_s: 30.0,
            log_every: 100,
            psnr_pixels: 4096,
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

/// What a checkpoint remembers of training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Steps done.
    pub step: u64,
    pub seconds: f64,
    pub rays: usize,
    pub config: TrainConfig,
    /// The dataset it trains on (path, views, pixels) — a resumed run must use the same.
    pub dataset: String,
    pub log: Vec<LogRow>,
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct Summary {
    pub state: TrainState,
    pub resumed_from: Option<u64>,
    pub already_done: bool,
}

pub fn log_path(model: &Path) -> PathBuf {
    PathBuf::from(format!("{}.log.csv", model.display()))
}

fn dataset_id(data: &Dataset) -> String {
    let path = data.json_path.canonicalize().unwrap_or_else(|_| data.json_path.clone());
    format!("{} ({} views, {} pixels)", path.display(), data.views.len(), data.n_pixels())
}

fn finished(state: &TrainState) -> bool {
    state.config.steps.is_some_and(|s| state.step >= s)
        || state.config.time_budget_s.is_some_and(|b| state.seconds >= b)
}

fn progress_of(state: &TrainState) -> f64 {
    let by_steps = state.config.steps.map_or(0.0, |s| state.step as f64 / s.max(1) as f64);
    let by_time = state.config.time_budget_s.map_or(0.0, |b| state.seconds / b.max(1e-9));
    by_steps.max(by_time)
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
    let (mut model, mut adam, mut state, resumed_from) = if model_path.exists() {
        let (model, train) = checkpoint::load(model_path)?;
        let Some((mut state, adam)) = train else {
            bail!("{} is a finished model without training state; remove it to train again", model_path.display());
        };
        ensure!(
            state.dataset == id,
            "{} was trained on {}, not {}; remove it or choose another output",
            model_path.display(),
            state.dataset,
            id
        );
        // A resumed run may extend the step count or the time budget; the rest stays.
        state.config.steps = config.steps;
        state.config.time_budget_s = config.time_budget_s;
        let from = state.step;
        (model, adam, state, Some(from))
    } else {
        let model = Model::new(model_config, config.seed, data.white_level, data.hdr);
        let adam = Adam::new(model.field.n_params);
        let state = TrainState {
            step: 0,
            seconds: 0.0,
            rays: config.initial_rays,
            config: config.clone(),
            dataset: id,
            log: Vec::new(),
        };
        (model, adam, state, None)
    };
    if finished(&state) {
        write_log(model_path, &state.log)?;
        return Ok(Summary { state, resumed_from, already_done: true });
    }
    let cfg = state.config.clone();
    let psnr_set = psnr_subset(data, cfg.psnr_pixels, cfg.seed);
    let pixel_count: Vec<usize> = data.views.iter().map(|v| v.pixels.len()).collect();
    let total_pixels: usize = pixel_count.iter().sum();
    let mut view_start = Vec::with_capacity(data.views.len());
    let mut acc = 0;
    for &n in &pixel_count {
        view_start.push(acc);
        acc += n;
    }

    let bar = make_bar(&cfg, show_progress, &state);
    let mut grads = vec![0.0f32; model.field.n_params];
    let mut scratch = StepScratch::default();
    let mut last_checkpoint = Instant::now();
    let mut window = (0.0f64, 0u64);
    while !finished(&state) {
        let tick = Instant::now();
        let step = state.step;
        if step % model.config.occupancy.update_every == 0 {
            update_occupancy(&mut model, step, cfg.seed);
        }
        let batch = make_batch(&model, data, &view_start, total_pixels, state.rays, step, cfg.seed);
        let (stats, n_samples) = forward_backward(&model, &batch, &mut grads, &mut scratch);
        let loss = stats.squared_error / (3.0 * batch.rays.len() as f64);
        if !loss.is_finite() || grads.iter().skip(model.field.density_offset).any(|g| !g.is_finite()) {
            bar.abandon();
            bail!(
                "training diverged at step {step}: the loss is {loss} (NaN or infinite); {} keeps the last good \
                    checkpoint{}",
                model_path.display(),
                state.log.last().map(|r| format!(" (step {}, PSNR {:.2} dB)", r.step, r.psnr)).unwrap_or_default()
            );
        }
        let lr = cfg.adam.lr * lr_factor(step, progress_of(&state));
        adam.step(&cfg.adam, lr, &mut model.params, &mut grads, model.field.density_offset);
        // Adapt the ray count so that the next step has about target_samples samples.
        if n_samples > 0 {
            let want = (state.rays as f64 * cfg.target_samples as f64 / n_samples as f64) as usize;
            state.rays = want.clamp(64, cfg.target_samples);
        } else {
            state.rays = (state.rays * 2).min(cfg.target_samples);
        }
        state.step += 1;
        state.seconds += tick.elapsed().as_secs_f64();
        window.0 += loss;
        window.1 += 1;
        let last = finished(&state);
        if state.step % cfg.log_every == 0 || last {
            let psnr = subset_psnr(&model, &psnr_set);
            state.log.push(LogRow {
                step: state.step,
                seconds: state.seconds,
                loss: window.0 / window.1 as f64,
                psnr,
                rays: batch.rays.len(),
                occupied: model.occupancy.occupied_fraction(),
            });
            window = (0.0, 0);
            bar.set_message(format!("loss {:.2e}  PSNR {psnr:.2} dB  {} rays", loss, state.rays));
            observe(&model, &state);
        }
        if last || last_checkpoint.elapsed().as_secs_f64() >= cfg.checkpoint_every_s {
            checkpoint::save(model_path, &model, Some((&state, &adam)))?;
            write_log(model_path, &state.log)?;
            last_checkpoint = Instant::now();
        }
        update_bar(&bar, &cfg, &state);
    }
    bar.finish();
    Ok(Summary { state, resumed_from, already_done: false })
}

fn make_bar(cfg: &TrainConfig, show: bool, state: &TrainState) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let (len, unit) = match cfg.steps {
        Some(s) => (s, "steps"),
        None => (cfg.time_budget_s.unwrap_or(0.0).ceil() as u64, "s"),
    };
    let bar = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(&format!(
        "train [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit}  {{msg}}"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    update_bar(&bar, cfg, state);
    bar
}

fn update_bar(bar: &indicatif::ProgressBar, cfg: &TrainConfig, state: &TrainState) {
    bar.set_position(if cfg.steps.is_some() { state.step } else { state.seconds as u64 });
}

/// Writes `MODEL.log.csv` atomically.
pub fn write_log(model_path: &Path, log: &[LogRow]) -> Result<()> {
    let mut text = String::from("step,seconds,loss,psnr,rays,occupied\n");
    for r in log {
        text.push_str(&format!(
            "{},{:.3},{:.6e},{:.4},{},{:.4}\n",
            r.step, r.seconds, r.loss, r.psnr, r.rays, r.occupied
        ));
    }
    crate::io::write_bytes_atomic(&log_path(model_path), text.as_bytes())
}

/// Probes the occupancy grid (see `occupancy`): opacity = σ · Δt at a random point a cell, with
/// Δt = √3 · side / 1024, Instant-NGP's step (and nerfacc's 5e-3 on NeRF-synthetic's box of
/// 3) rather than this model's coarser march step: the threshold 0.01 then means σ ≈ 1.6 per
/// scene unit on a box of side 3.6, above the initial fog (σ ≈ e^-1), so that empty space is
/// culled within the first updates instead of lingering at the initial density.
pub fn occupancy_dt(model: &Model) -> f32 {
    3f32.sqrt() * model.config.scene.size / 1024.0
}

fn update_occupancy(model: &mut Model, step: u64, seed: u64) {
    let (cells, points) = model.occupancy.probes(&model.config.occupancy, step, seed);
    let sigma = query_density(&model.field, &model.params, &points);
    let dt = occupancy_dt(model);
    let opacity: Vec<f32> = sigma.iter().map(|s| s * dt).collect();
    model.occupancy.apply(&model.config.occupancy, &cells, &opacity);
}

/// A training batch: samples of all rays, blocks of whole rays padded to whole chunks.
pub struct Batch {
    positions: Vec<[f32; 3]>,
    t: Vec<f32>,
    delta: Vec<f32>,
    /// Per ray: (first sample relative to its block, count).
    rays: Vec<(u32, u32)>,
    sh: Vec<[f32; SH_DIM]>,
    target: Vec<[f32; 3]>,
    /// Per block: (first ray, ray count, first sample, padded sample count).
    blocks: Vec<(usize, usize, usize, usize)>,
}

impl Batch {
    /// Rays of the batch.
    pub fn n_rays(&self) -> usize {
        self.rays.len()
    }

    /// Samples of the batch (without chunk padding).
    pub fn n_samples(&self) -> usize {
        self.rays.iter().map(|r| r.1 as usize).sum()
    }
}

/// Samples a block aims at: activations of ~1000 samples (~1 MB) stay in a core's L2 cache.
const BLOCK_SAMPLES: usize = 1024;

/// Draws `n_rays` random training pixels for `step` and marches their rays.
pub fn make_batch(
    model: &Model,
    data: &Dataset,
    view_start: &[usize],
    total_pixels: usize,
    n_rays: usize,
    step: u64,
    seed: u64,
) -> Batch {
    const GROUP: usize = 128;
    let rc = &model.config.render;
    // Marched in parallel groups; every ray's pixel and jitter come from its own stream.
    // Per ray: its pixel index, view encoding and target colour; then the group's samples.
    type RayTarget = (u32, [f32; SH_DIM], [f32; 3]);
    let groups: Vec<(Vec<RayTarget>, Samples)> = (0..n_rays.div_ceil(GROUP))
        .into_par_iter()
        .map(|g| {
            let mut samples = Samples::default();
            let mut rays = Vec::with_capacity(GROUP);
            for r in g * GROUP..((g + 1) * GROUP).min(n_rays) {
                let mut rng = Rng::stream(seed, step.wrapping_add(0x5A3B << 32), r as u64);
                let pixel = rng.below(total_pixels as u64) as usize;
                let view = view_start.partition_point(|&s| s <= pixel) - 1;
                let local = pixel - view_start[view];
                let v = &data.views[view];
                let w = v.camera.intrinsics.width as usize;
                let (o, d) = pixel_ray(&v.camera, (local / w) as u32, (local % w) as u32);
                let n = march(o, d, &model.config.scene, &model.occupancy, &rc.march, rng.uniform(), &mut samples);
                let target = v.pixels[local].map(|c| c.clamp(0.0, 1.0));
                rays.push((n as u32, sh4(d), target));
            }
            (rays, samples)
        })
        .collect();
    let mut b = Batch {
        positions: Vec::new(),
        t: Vec::new(),
        delta: Vec::new(),
        rays: Vec::new(),
        sh: Vec::new(),
        target: Vec::new(),
        blocks: Vec::new(),
    };
    let (mut block_ray, mut block_sample, mut in_block) = (0usize, 0usize, 0usize);
    let close = |b: &mut Batch, block_ray: usize, block_sample: usize| {
        let n = b.positions.len() - block_sample;
        let padded = n.div_ceil(CHUNK).max(1) * CHUNK;
        b.positions.resize(block_sample + padded, [0.5; 3]);
        b.t.resize(block_sample + padded, 0.0);
        b.delta.resize(block_sample + padded, 0.0);
        b.blocks.push((block_ray, b.rays.len() - block_ray, block_sample, padded));
    };
    for (rays, samples) in groups {
        let mut at = 0;
        for (n, sh, target) in rays {
            let n = n as usize;
            b.rays.push((in_block as u32, n as u32));
            b.sh.push(sh);
            b.target.push(target);
            b.positions.extend_from_slice(&samples.positions[at..at + n]);
            b.t.extend_from_slice(&samples.t[at..at + n]);
            b.delta.extend_from_slice(&samples.delta[at..at + n]);
            at += n;
            in_block += n;
            if in_block >= BLOCK_SAMPLES {
                close(&mut b, block_ray, block_sample);
                block_ray = b.rays.len();
                block_sample = b.positions.len();
                in_block = 0;
            }
        }
    }
    if b.rays.len() > block_ray {
        close(&mut b, block_ray, block_sample);
    }
    b
}

/// Buffers of a training step kept between steps (the encoding gradient of a 2^18-sample step
/// is 33 MB: allocating it afresh every step costs page faults, see `field::BlockScratch`).
#[derive(Default)]
pub struct StepScratch {
    enc: Vec<f32>,
    d_enc: Vec<f32>,
}

/// Forward and backward of a whole batch into `grads`; returns the summed statistics and the
/// number of (unpadded) samples.
pub fn forward_backward(
    model: &Model,
    batch: &Batch,
    grads: &mut [f32],
    scratch: &mut StepScratch,
) -> (BlockStats, usize) {
    let field = &model.field;
    let mlp_t = field.transposed_mlp(&model.params);
    let er = field.enc_rows;
    let need = batch.positions.len() * er;
    if scratch.d_enc.len() < need {
        // Every block writes all of its slice (dead chunks as zeros): no clearing needed.
        scratch.d_enc = vec![0.0; need + need / 4];
    }
    if scratch.enc.len() < need {
        scratch.enc = vec![0.0; need + need / 4];
    }
    let enc = &mut scratch.enc[..need];
    field.grid.encode_batch(&model.params[..field.density_offset], &batch.positions, enc, er);
    let enc = &*enc;
    let d_enc = &mut scratch.d_enc[..need];
    // Split d_enc into the blocks' disjoint slices.
    let mut slices = Vec::with_capacity(batch.blocks.len());
    let mut rest: &mut [f32] = d_enc;
    for &(_, _, _, padded) in &batch.blocks {
        let (head, tail) = rest.split_at_mut(padded * er);
        slices.push(head);
        rest = tail;
    }
    let loss_scale = 1.0 / (3.0 * batch.rays.len().max(1) as f32);
    let rc = &model.config.render;
    let results: Vec<(BlockStats, Vec<f32>)> = batch
        .blocks
        .par_iter()
        .zip(slices)
        .map(|(&(r0, nr, s0, padded), d_enc)| {
            let input = BlockInput {
                positions: &batch.positions[s0..s0 + padded],
                enc: &enc[s0 * er..(s0 + padded) * er],
                t: &batch.t[s0..s0 + padded],
                delta: &batch.delta[s0..s0 + padded],
                rays: &batch.rays[r0..r0 + nr],
                sh: &batch.sh[r0..r0 + nr],
                target: &batch.target[r0..r0 + nr],
                background: rc.background,
                stop_transmittance: rc.stop_transmittance,
                loss_scale,
            };
            let mut d_mlp = vec![0.0f32; field.n_mlp_params()];
            let stats = with_scratch(|s| train_block(field, &model.params, &mlp_t, &input, d_enc, &mut d_mlp, s));
            (stats, d_mlp)
        })
        .collect();
    let mut stats = BlockStats::default();
    let d_mlp_total = &mut grads[field.density_offset..];
    for (s, d) in &results {
        stats.squared_error += s.squared_error;
        stats.used_samples += s.used_samples;
        for (g, v) in d_mlp_total.iter_mut().zip(d) {
            *g += v;
        }
    }
    field.grid.backward(&batch.positions, d_enc, er, &mut grads[..field.density_offset]);
    let n_samples = batch.rays.iter().map(|r| r.1 as usize).sum();
    (stats, n_samples)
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
    let path = log_path(model_path);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .skip(1)
        .map(|(i, line)| {
            let f: Vec<&str> = line.split(',').collect();
            ensure!(f.len() == 6, "{}: line {}: expected 6 fields", path.display(), i + 1);
            let num = |s: &str| {
                s.parse::<f64>().with_context(|| format!("{}: line {}: bad number {s:?}", path.display(), i + 1))
            };
            Ok(LogRow {
                step: num(f[0])? as u64,
                seconds: num(f[1])?,
                loss: num(f[2])?,
                psnr: num(f[3])?,
                rays: num(f[4])? as usize,
                occupied: num(f[5])?,
            })
        })
        .collect()
}

//! What the steady trainer (`trainer`) and the time-resolved one (`transient::trainer`) share:
//! resuming from a model file or starting afresh, the step loop (occupancy updates, Adam on
//! nerfacc's schedule, the ray count adapted to `target_samples`, log rows, checkpoints every
//! `checkpoint_every_s` seconds and at the end), the batch layout (rays marched in parallel
//! groups and packed into blocks of whole rays padded to whole chunks), the parallel pass over
//! the blocks with its gradient reduction, and the log CSV. What differs between the two fields
//! (the targets, the block pass, what a log row measures, the model file) comes in through
//! [`Trainee`], [`LogCsv`] and closures.
//!
//! Training time (the log's `seconds`, what a time budget counts) is CPU seconds of the process
//! per worker thread during the steps (`crate::clock`), so a budget buys the same training on a
//! busy machine as on an idle one; logging and checkpoints are not counted.
//!
//! Stage before: a dataset (`dataset`, `transient::data`); after: the model file and its log.
//! Determinism: a batch depends only on (seed, step) and block gradients are summed in block
//! order, so a run is the same for any thread count and a resumed run continues bit for bit.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use rayon::prelude::*;

use super::adam::{lr_factor, Adam};
use super::field::{query_density, BlockSamples, Field};
use super::march::{march, Samples};
use super::mlp::CHUNK;
use super::model::ModelConfig;
use super::occupancy::OccupancyGrid;
use super::rng::Rng;
use super::sh::{sh4, SH_DIM};
use super::trainer::{TrainConfig, TrainState};
use crate::clock::TrainClock;

/// A row of a training log, as its CSV file writes and reads it.
pub trait LogCsv: Sized {
    /// The CSV header: the field names, comma-separated.
    const HEADER: &'static str;
    /// The row's fields, comma-separated, in the header's order.
    fn csv(&self) -> String;
    /// The row from its parsed fields (as many as the header names).
    fn from_fields(fields: &[f64]) -> Self;
    /// How an error names the checkpoint this row was logged with: " (step N, …)".
    fn describe(&self) -> String;
}

/// `MODEL.log.csv` beside the model file.
pub fn log_path(model: &Path) -> PathBuf {
    PathBuf::from(format!("{}.log.csv", model.display()))
}

/// Writes the log CSV of `model_path` atomically.
pub fn write_log<R: LogCsv>(model_path: &Path, log: &[R]) -> Result<()> {
    let mut text = format!("{}\n", R::HEADER);
    for r in log {
        text.push_str(&r.csv());
        text.push('\n');
    }
    crate::io::write_bytes_atomic(&log_path(model_path), text.as_bytes())
}

/// Reads the log CSV of `model_path` back, every line checked for its field count and numbers.
pub fn read_log<R: LogCsv>(model_path: &Path) -> Result<Vec<R>> {
    let path = log_path(model_path);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let n = R::HEADER.split(',').count();
    text.lines()
        .enumerate()
        .skip(1)
        .map(|(i, line)| {
            let f: Vec<&str> = line.split(',').collect();
            ensure!(f.len() == n, "{}: line {}: expected {n} fields", path.display(), i + 1);
            let fields = f
                .iter()
                .map(|s| {
                    s.parse::<f64>().with_context(|| format!("{}: line {}: bad number {s:?}", path.display(), i + 1))
                })
                .collect::<Result<Vec<f64>>>()?;
            Ok(R::from_fields(&fields))
        })
        .collect()
}

/// The index of each view's first pixel among all training pixels (views in order), and the
/// pixel count: a batch draws a pixel index and finds its view by bisection.
pub fn view_starts(pixels_per_view: impl Iterator<Item = usize>) -> (Vec<usize>, usize) {
    let mut starts = Vec::new();
    let mut total = 0;
    for n in pixels_per_view {
        starts.push(total);
        total += n;
    }
    (starts, total)
}

/// A model, its Adam moments and its training state, and the step it was resumed from.
pub type Started<M, R> = (M, Adam, TrainState<R>, Option<u64>);

/// Resumes from `model_path` when it exists (`load` reads it; the file must hold training state
/// for the same `dataset`; the step count and time budget of `config` replace its own), or
/// starts afresh from `fresh` (a new model and its parameter count).
pub fn resume_or_start<M, R>(
    model_path: &Path,
    config: &TrainConfig,
    dataset: String,
    load: impl FnOnce(&Path) -> Result<(M, Option<(TrainState<R>, Adam)>)>,
    fresh: impl FnOnce() -> (M, usize),
) -> Result<Started<M, R>> {
    if model_path.exists() {
        let (model, train) = load(model_path)?;
        let Some((mut state, adam)) = train else {
            bail!("{} is a finished model without training state; remove it to train again", model_path.display());
        };
        ensure!(
            state.dataset == dataset,
            "{} was trained on {}, not {}; remove it or choose another output",
            model_path.display(),
            state.dataset,
            dataset
        );
        // A resumed run may extend the step count or the time budget; the rest stays.
        state.config.steps = config.steps;
        state.config.time_budget_s = config.time_budget_s;
        let from = state.step;
        return Ok((model, adam, state, Some(from)));
    }
    let (model, n_params) = fresh();
    let state = TrainState {
        step: 0,
        seconds: 0.0,
        rays: config.initial_rays,
        config: config.clone(),
        dataset,
        log: Vec::new(),
        loss_window: (0.0, 0),
    };
    Ok((model, Adam::new(n_params), state, None))
}

/// What one step's batch gave.
pub struct StepResult {
    /// The batch's loss (what the log averages).
    pub loss: f64,
    /// Whether the loss and the gradients the trainee checks are finite.
    pub finite: bool,
    /// Samples of the batch (without padding) and its rays.
    pub n_samples: usize,
    pub n_rays: usize,
}

/// The parts of a model [`run`] updates: parameters (Adam) and occupancy grid.
pub struct ModelMut<'a> {
    pub field: &'a Field,
    pub params: &'a mut [f32],
    pub occupancy: &'a mut OccupancyGrid,
    pub config: &'a ModelConfig,
}

/// One field as [`run`] trains it.
pub trait Trainee {
    type Row: LogCsv;
    /// The parts of the model the loop updates itself.
    fn model_mut(&mut self) -> ModelMut<'_>;
    /// Draws step `step`'s batch of `rays` rays and writes its gradient to `grads`; `progress`
    /// is the run's fraction done (`TrainState::progress`), for terms with a schedule.
    fn gradient(&mut self, step: u64, progress: f64, rays: usize, seed: u64, grads: &mut [f32]) -> StepResult;
    /// The log row after `step` steps: `loss` is the mean loss since the last row, `rays` the
    /// last step's ray count.
    fn log_row(&mut self, step: u64, seconds: f64, loss: f64, rays: usize) -> Self::Row;
    /// The progress bar's message after a log row (`next_rays`: the next step's ray count).
    fn progress_message(&self, row: &Self::Row, loss: f64, next_rays: usize) -> String;
    /// Writes the model file with its training state.
    fn save(&self, path: &Path, state: &TrainState<Self::Row>, adam: &Adam) -> Result<()>;
}

/// Trains until `state` is finished: a step samples a batch, differentiates it, takes an Adam
/// step at nerfacc's learning-rate schedule and adapts the ray count so that the next step has
/// about `target_samples` samples. Every `log_every` steps (and at the end) a log row, then
/// `observe`; every `checkpoint_every_s` seconds (and at the end) the model file and the log.
/// Seconds count training only, not logging or checkpoints. A loss or gradient that is not
/// finite stops the run with an error before anything is written, so the last good checkpoint
/// survives.
pub fn run<T: Trainee>(
    trainee: &mut T,
    model_path: &Path,
    state: &mut TrainState<T::Row>,
    adam: &mut Adam,
    bar: &indicatif::ProgressBar,
    observe: &mut dyn FnMut(&T, &TrainState<T::Row>),
) -> Result<()> {
    let cfg = state.config.clone();
    let mut grads = vec![0.0f32; trainee.model_mut().params.len()];
    let mut last_checkpoint = Instant::now();
    let clock = TrainClock::new();
    while !state.finished() {
        let tick = clock.now();
        let step = state.step;
        let m = trainee.model_mut();
        if step % m.config.occupancy.update_every == 0 {
            update_occupancy(m.field, m.params, m.occupancy, m.config, step, cfg.seed);
        }
        let out = trainee.gradient(step, state.progress(), state.rays, cfg.seed, &mut grads);
        let loss = out.loss;
        if !out.finite {
            bar.abandon();
            bail!(
                "training diverged at step {step}: the loss is {loss} or a gradient is NaN or infinite; {} keeps the \
                 last good checkpoint{}",
                model_path.display(),
                state.log.last().map(LogCsv::describe).unwrap_or_default()
            );
        }
        let lr = cfg.adam.lr * lr_factor(step, state.progress());
        // Weight decay applies to the MLP weights only (`adam`).
        let m = trainee.model_mut();
        adam.step(&cfg.adam, lr, m.params, &mut grads, m.field.density_offset);
        // Adapt the ray count so that the next step has about target_samples samples.
        if out.n_samples > 0 {
            let want = (state.rays as f64 * cfg.target_samples as f64 / out.n_samples as f64) as usize;
            state.rays = want.clamp(64, cfg.target_samples);
        } else {
            state.rays = (state.rays * 2).min(cfg.target_samples);
        }
        state.step += 1;
        state.seconds += clock.now() - tick;
        state.loss_window.0 += loss;
        state.loss_window.1 += 1;
        let last = state.finished();
        if state.step % cfg.log_every == 0 || last {
            let (sum, n) = state.loss_window;
            let row = trainee.log_row(state.step, state.seconds, sum / n as f64, out.n_rays);
            bar.set_message(trainee.progress_message(&row, loss, state.rays));
            state.log.push(row);
            state.loss_window = (0.0, 0);
            observe(trainee, state);
        }
        if last || last_checkpoint.elapsed().as_secs_f64() >= cfg.checkpoint_every_s {
            trainee.save(model_path, state, adam)?;
            write_log(model_path, &state.log)?;
            last_checkpoint = Instant::now();
        }
        set_bar_position(bar, &cfg, state.step, state.seconds);
    }
    bar.finish();
    Ok(())
}

/// A progress bar on stderr labelled `label`, in steps or (with only a time budget) seconds;
/// hidden unless `show`.
pub fn progress_bar(label: &str, cfg: &TrainConfig, show: bool, step: u64, seconds: f64) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let (len, unit) = match cfg.steps {
        Some(s) => (s, "steps"),
        None => (cfg.time_budget_s.unwrap_or(0.0).ceil() as u64, "s"),
    };
    let bar = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(&format!(
        "{label} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit}  {{msg}}"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    set_bar_position(&bar, cfg, step, seconds);
    bar
}

fn set_bar_position(bar: &indicatif::ProgressBar, cfg: &TrainConfig, step: u64, seconds: f64) {
    bar.set_position(if cfg.steps.is_some() { step } else { seconds as u64 });
}

/// The step Δt of the occupancy probes: √3 · side / 1024, Instant-NGP's step (and nerfacc's
/// 5e-3 on NeRF-synthetic's box of 3) rather than a model's coarser march step: the threshold
/// 0.01 then means σ ≈ 1.6 per scene unit on a box of side 3.6, above the initial fog
/// (σ ≈ e^-1), so that empty space is culled within the first updates instead of lingering at
/// the initial density.
pub fn occupancy_probe_dt(config: &ModelConfig) -> f32 {
    3f32.sqrt() * config.scene.size / 1024.0
}

/// Probes the occupancy grid (see `occupancy`): opacity = σ · Δt at a random point a cell, with
/// Δt = [`occupancy_probe_dt`].
pub fn update_occupancy(
    field: &Field,
    params: &[f32],
    occupancy: &mut OccupancyGrid,
    config: &ModelConfig,
    step: u64,
    seed: u64,
) {
    let (cells, points) = occupancy.probes(&config.occupancy, step, seed);
    let sigma = query_density(field, params, &points);
    let dt = occupancy_probe_dt(config);
    let opacity: Vec<f32> = sigma.iter().map(|s| s * dt).collect();
    occupancy.apply(&config.occupancy, &cells, &opacity);
}

/// A training batch's marched samples, in blocks of whole rays padded to whole chunks.
pub struct RayBlocks {
    pub positions: Vec<[f32; 3]>,
    pub t: Vec<f32>,
    pub delta: Vec<f32>,
    /// Per ray: (first sample relative to its block, count).
    pub rays: Vec<(u32, u32)>,
    /// Per ray: the SH encoding of its direction.
    pub sh: Vec<[f32; SH_DIM]>,
    /// Per block: (first ray, ray count, first sample, padded sample count).
    pub blocks: Vec<(usize, usize, usize, usize)>,
}

impl RayBlocks {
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

/// Marches `n_rays` rays through `config`'s box and `occupancy`. Ray r draws from its own
/// stream (`seed`, `stream`, r): `pick` (given r) chooses its ray (world origin, unit
/// direction) and a payload (its target, say), then the march draws its jitter. A block ends
/// only after a multiple of `ray_group` rays, so rays that a loss takes together (the rays of
/// one pixel) share a block. Returns the blocks and the payloads in ray order.
pub fn march_batch<P: Send>(
    config: &ModelConfig,
    occupancy: &OccupancyGrid,
    n_rays: usize,
    ray_group: usize,
    seed: u64,
    stream: u64,
    pick: impl Fn(usize, &mut Rng) -> ([f32; 3], [f32; 3], P) + Sync,
) -> (RayBlocks, Vec<P>) {
    let ray_group = ray_group.max(1);
    const GROUP: usize = 128;
    // Marched in parallel groups; every ray's pixel and jitter come from its own stream.
    type Marched<P> = (Vec<(u32, [f32; SH_DIM], P)>, Samples);
    let groups: Vec<Marched<P>> = (0..n_rays.div_ceil(GROUP))
        .into_par_iter()
        .map(|g| {
            let mut samples = Samples::default();
            let mut rays = Vec::with_capacity(GROUP);
            for r in g * GROUP..((g + 1) * GROUP).min(n_rays) {
                let mut rng = Rng::stream(seed, stream, r as u64);
                let (o, d, payload) = pick(r, &mut rng);
                let n = march(o, d, &config.scene, occupancy, &config.render.march, rng.uniform(), &mut samples);
                rays.push((n as u32, sh4(d), payload));
            }
            (rays, samples)
        })
        .collect();
    let mut b = RayBlocks {
        positions: Vec::new(),
        t: Vec::new(),
        delta: Vec::new(),
        rays: Vec::new(),
        sh: Vec::new(),
        blocks: Vec::new(),
    };
    let mut payloads = Vec::with_capacity(n_rays);
    let (mut block_ray, mut block_sample, mut in_block) = (0usize, 0usize, 0usize);
    let close = |b: &mut RayBlocks, block_ray: usize, block_sample: usize| {
        let n = b.positions.len() - block_sample;
        let padded = n.div_ceil(CHUNK).max(1) * CHUNK;
        b.positions.resize(block_sample + padded, [0.5; 3]);
        b.t.resize(block_sample + padded, 0.0);
        b.delta.resize(block_sample + padded, 0.0);
        b.blocks.push((block_ray, b.rays.len() - block_ray, block_sample, padded));
    };
    for (rays, samples) in groups {
        let mut at = 0;
        for (n, sh, payload) in rays {
            let n = n as usize;
            b.rays.push((in_block as u32, n as u32));
            b.sh.push(sh);
            payloads.push(payload);
            b.positions.extend_from_slice(&samples.positions[at..at + n]);
            b.t.extend_from_slice(&samples.t[at..at + n]);
            b.delta.extend_from_slice(&samples.delta[at..at + n]);
            at += n;
            in_block += n;
            if in_block >= BLOCK_SAMPLES && b.rays.len().is_multiple_of(ray_group) {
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
    (b, payloads)
}

/// Buffers of a training step kept between steps (the encoding gradient of a 2^18-sample step
/// is 33 MB: allocating it afresh every step costs page faults, see `field::BlockScratch`).
#[derive(Default)]
pub struct StepScratch {
    enc: Vec<f32>,
    d_enc: Vec<f32>,
}

/// Forward and backward of a whole batch: encodes every sample once, runs `pass` on the blocks
/// in parallel (given a block's samples, the range of its rays in the batch and the transposed
/// MLP weights, it writes the block's encoding gradient and adds its MLP gradient), adds the
/// MLP gradients to `grads[density_offset..]` in block order and the encoding gradient to the
/// hash tables. Returns each block's statistics.
pub fn blocks_forward_backward<S: Send>(
    field: &Field,
    params: &[f32],
    batch: &RayBlocks,
    grads: &mut [f32],
    scratch: &mut StepScratch,
    pass: impl Fn(BlockSamples, std::ops::Range<usize>, &[f32], &mut [f32], &mut [f32]) -> S + Sync,
) -> Vec<S> {
    let mlp_t = field.transposed_mlp(params);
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
    field.grid.encode_batch(&params[..field.density_offset], &batch.positions, enc, er);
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
    let results: Vec<(S, Vec<f32>)> = batch
        .blocks
        .par_iter()
        .zip(slices)
        .map(|(&(r0, nr, s0, padded), d_enc)| {
            let samples = BlockSamples {
                positions: &batch.positions[s0..s0 + padded],
                enc: &enc[s0 * er..(s0 + padded) * er],
                t: &batch.t[s0..s0 + padded],
                delta: &batch.delta[s0..s0 + padded],
                rays: &batch.rays[r0..r0 + nr],
                sh: &batch.sh[r0..r0 + nr],
            };
            let mut d_mlp = vec![0.0f32; field.n_mlp_params()];
            let stats = pass(samples, r0..r0 + nr, &mlp_t, d_enc, &mut d_mlp);
            (stats, d_mlp)
        })
        .collect();
    let d_mlp_total = &mut grads[field.density_offset..];
    let mut stats = Vec::with_capacity(results.len());
    for (s, d) in results {
        for (g, v) in d_mlp_total.iter_mut().zip(&d) {
            *g += v;
        }
        stats.push(s);
    }
    field.grid.backward(&batch.positions, d_enc, er, &mut grads[..field.density_offset]);
    stats
}

//! Training the transient field (the steady loop of `nerf::trainer` with histograms as
//! targets): random pixels of the training cubes, rays marched through the occupancy grid,
//! blocks forward and backward in parallel, Adam, the grid updated every few steps, the ray
//! count adapted to `target_samples`.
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

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::checkpoint;
use super::data::{read_cube, RenderData};
use super::field::{train_block, with_scratch, BlockInput, BlockStats, TimeModel};
use super::model::{TransientConfig, TransientModel};
use super::time::{Basis, HistogramLoss, Irf};
use crate::nerf::adam::{lr_factor, Adam};
use crate::nerf::dataset::pixel_ray;
use crate::nerf::field::query_density;
use crate::nerf::march::{march, Samples};
use crate::nerf::mlp::CHUNK;
use crate::nerf::model::ModelConfig;
use crate::nerf::rng::Rng;
use crate::nerf::sh::{sh4, SH_DIM};
use crate::nerf::trainer::TrainConfig;
use crate::transient::cube::Cube;

/// Mean delays of the indirect basis kernels as fractions of the scene box's side (OPL): from
/// light that took a short detour near a surface to light that crossed the scene twice.
pub const BASIS_MEANS_OF_BOX: [f64; 4] = [0.02, 0.08, 0.3, 1.0];

/// The model's settings for a render folder: the steady defaults for its cameras
/// (`ModelConfig::for_dataset`) with a march step fine enough for its bins, its time window,
/// illumination and sensor response.
pub fn config_for(data: &RenderData, loss: HistogramLoss, image_weight: f32) -> TransientConfig {
    let cams = data.camera_dataset();
    let mut base = ModelConfig::for_dataset(&cams, [0.0; 3]);
    let box_side = base.scene.size as f64;
    // One sample per bin of OPL at most (a step of t is two of OPL): a surface's return then
    // lands where its depth says to within a bin, not where a coarser sample grid happens to
    // fall (at the steady field's one sample a pixel footprint a step spans several bins, and
    // the per-ray jitter would move a sharp peak by as many between steps).
    let step = base.render.march.step.min((0.5 * data.axis.bin_width_opl) as f32);
    base.render.march.step = step;
    base.render.march.max_samples = ((3f32.sqrt() * base.scene.size / step).ceil() as usize + 1).min(8192);
    let means: Vec<f64> = BASIS_MEANS_OF_BOX.iter().map(|f| f * box_side / data.axis.bin_width_opl).collect();
    let c = base.scene.min.map(|v| v as f64 + 0.5 * box_side);
    let mut dist: Vec<f64> =
        cams.views.iter().map(|v| (v.camera.origin() - glam::DVec3::new(c[0], c[1], c[2])).length()).collect();
    dist.sort_by(f64::total_cmp);
    let time = TimeModel {
        axis: data.axis,
        basis: Basis::with_means(&means),
        irf: Irf::gaussian(data.irf_sigma_bins),
        reference_distance: dist[dist.len() / 2].max(1e-6) as f32,
    };
    TransientConfig { base, time, illumination: data.illumination, loss, image_weight }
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

/// What a checkpoint remembers of training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub step: u64,
    pub seconds: f64,
    pub rays: usize,
    pub config: TrainConfig,
    /// The render folder and split it trains on: a resumed run must use the same.
    pub dataset: String,
    pub log: Vec<LogRow>,
}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct Summary {
    pub state: TrainState,
    pub resumed_from: Option<u64>,
    pub already_done: bool,
    pub white_level: f32,
}

pub fn log_path(model: &Path) -> PathBuf {
    PathBuf::from(format!("{}.log.csv", model.display()))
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
        state.config.steps = config.steps;
        state.config.time_budget_s = config.time_budget_s;
        let from = state.step;
        (model, adam, state, Some(from))
    } else {
        let model = TransientModel::new(model_config, config.seed, white);
        let adam = Adam::new(model.field.n_params);
        let state = TrainState {
            step: 0,
            seconds: 0.0,
            rays: config.initial_rays,
            config: config.clone(),
            dataset: id,
            log: vec![],
        };
        (model, adam, state, None)
    };
    let white = model.white_level;
    if finished(&state) {
        write_log(model_path, &state.log)?;
        return Ok(Summary { state, resumed_from, already_done: true, white_level: white });
    }
    let cfg = state.config.clone();
    let check = check_subset(data, &cubes, white, cfg.psnr_pixels, cfg.seed)?;
    let pixels: Vec<usize> = cubes.iter().map(Cube::pixels).collect();
    let mut view_start = Vec::with_capacity(pixels.len());
    let mut total_pixels = 0;
    for &n in &pixels {
        view_start.push(total_pixels);
        total_pixels += n;
    }
    let train_cameras: Vec<_> = data.train.iter().map(|&i| data.cameras[i].clone()).collect();

    let bar = make_bar(&cfg, show_progress);
    let mut grads = vec![0.0f32; model.field.n_params];
    let mut scratch = StepScratch::default();
    let mut last_checkpoint = Instant::now();
    let mut window = (0.0f64, 0u64);
    while !finished(&state) {
        let tick = Instant::now();
        let step = state.step;
        if step % model.config.base.occupancy.update_every == 0 {
            update_occupancy(&mut model, step, cfg.seed);
        }
        let sources = Sources { cameras: &train_cameras, cubes: &cubes, view_start: &view_start, total_pixels };
        let batch = make_batch(&model, &sources, state.rays, step, cfg.seed);
        let (stats, n_samples) = forward_backward(&model, &batch, &mut grads, &mut scratch);
        let loss = stats.loss;
        if !loss.is_finite() || grads.iter().any(|g| !g.is_finite()) {
            bar.abandon();
            bail!(
                "training diverged at step {step}: the loss is {loss} or a gradient is NaN/infinite; \
                 {} keeps the last good checkpoint{}",
                model_path.display(),
                state.log.last().map(|r| format!(" (step {})", r.step)).unwrap_or_default()
            );
        }
        let lr = cfg.adam.lr * lr_factor(step, progress_of(&state));
        adam.step(&cfg.adam, lr, &mut model.params, &mut grads, model.field.density_offset);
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
            let (rel_l1, psnr) = check.measure(&model);
            state.log.push(LogRow {
                step: state.step,
                seconds: state.seconds,
                loss: window.0 / window.1 as f64,
                heldout_relative_l1: rel_l1,
                heldout_image_psnr: psnr,
                rays: batch.n_rays(),
                occupied: model.occupancy.occupied_fraction(),
            });
            window = (0.0, 0);
            bar.set_message(format!("loss {loss:.3e}  held-out rel. L1 {rel_l1:.3}  image {psnr:.2} dB"));
        }
        if last || last_checkpoint.elapsed().as_secs_f64() >= cfg.checkpoint_every_s {
            checkpoint::save(model_path, &model, Some((&state, &adam)))?;
            write_log(model_path, &state.log)?;
            last_checkpoint = Instant::now();
        }
        bar.set_position(if cfg.steps.is_some() { state.step } else { state.seconds as u64 });
    }
    bar.finish();
    Ok(Summary { state, resumed_from, already_done: false, white_level: white })
}

fn make_bar(cfg: &TrainConfig, show: bool) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let (len, unit) = match cfg.steps {
        Some(s) => (s, "steps"),
        None => (cfg.time_budget_s.unwrap_or(0.0).ceil() as u64, "s"),
    };
    let bar = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(&format!(
        "train --transient [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit}  {{msg}}"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// Writes `MODEL.log.csv` atomically.
pub fn write_log(model_path: &Path, log: &[LogRow]) -> Result<()> {
    let mut text = String::from("step,seconds,loss,heldout_relative_l1,heldout_image_psnr,rays,occupied\n");
    for r in log {
        text.push_str(&format!(
            "{},{:.3},{:.6e},{:.5},{:.4},{},{:.4}\n",
            r.step, r.seconds, r.loss, r.heldout_relative_l1, r.heldout_image_psnr, r.rays, r.occupied
        ));
    }
    crate::io::write_bytes_atomic(&log_path(model_path), text.as_bytes())
}

/// Reads the CSV log back (for tests and benchmarks).
pub fn read_log(model_path: &Path) -> Result<Vec<LogRow>> {
    let path = log_path(model_path);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .skip(1)
        .map(|(i, line)| {
            let f: Vec<&str> = line.split(',').collect();
            ensure!(f.len() == 7, "{}: line {}: expected 7 fields", path.display(), i + 1);
            let num = |s: &str| {
                s.parse::<f64>().with_context(|| format!("{}: line {}: bad number {s:?}", path.display(), i + 1))
            };
            Ok(LogRow {
                step: num(f[0])? as u64,
                seconds: num(f[1])?,
                loss: num(f[2])?,
                heldout_relative_l1: num(f[3])?,
                heldout_image_psnr: num(f[4])?,
                rays: num(f[5])? as usize,
                occupied: num(f[6])?,
            })
        })
        .collect()
}

fn update_occupancy(model: &mut TransientModel, step: u64, seed: u64) {
    let (cells, points) = model.occupancy.probes(&model.config.base.occupancy, step, seed);
    let sigma = query_density(&model.field, &model.params, &points);
    // The steady model's probe step on the same box and its reasoning (`nerf::trainer::occupancy_dt`).
    let dt = 3f32.sqrt() * model.config.base.scene.size / 1024.0;
    let opacity: Vec<f32> = sigma.iter().map(|s| s * dt).collect();
    model.occupancy.apply(&model.config.base.occupancy, &cells, &opacity);
}

/// The training pixels a batch draws from.
pub struct Sources<'a> {
    pub cameras: &'a [crate::converters::Camera],
    /// Normalised training cubes, one a camera.
    pub cubes: &'a [Cube],
    pub view_start: &'a [usize],
    pub total_pixels: usize,
}

/// A training batch: blocks of whole rays padded to whole chunks (as the steady batch).
pub struct Batch {
    positions: Vec<[f32; 3]>,
    t: Vec<f32>,
    delta: Vec<f32>,
    rays: Vec<(u32, u32)>,
    sh: Vec<[f32; SH_DIM]>,
    /// Per ray its target histogram.
    target: Vec<f32>,
    /// Per block: (first ray, ray count, first sample, padded sample count).
    blocks: Vec<(usize, usize, usize, usize)>,
}

impl Batch {
    pub fn n_rays(&self) -> usize {
        self.rays.len()
    }

    pub fn n_samples(&self) -> usize {
        self.rays.iter().map(|r| r.1 as usize).sum()
    }
}

/// Samples a block aims at (as the steady trainer's).
const BLOCK_SAMPLES: usize = 1024;

/// Draws `n_rays` random training pixels for `step` and marches their rays.
pub fn make_batch(model: &TransientModel, src: &Sources, n_rays: usize, step: u64, seed: u64) -> Batch {
    const GROUP: usize = 128;
    let base = &model.config.base;
    let bins = model.config.time.axis.bins;
    type Marched = (Vec<(u32, [f32; SH_DIM], usize, usize)>, Samples);
    let groups: Vec<Marched> = (0..n_rays.div_ceil(GROUP))
        .into_par_iter()
        .map(|g| {
            let mut samples = Samples::default();
            let mut rays = Vec::with_capacity(GROUP);
            for r in g * GROUP..((g + 1) * GROUP).min(n_rays) {
                let mut rng = Rng::stream(seed, step.wrapping_add(0x7A3B << 32), r as u64);
                let pixel = rng.below(src.total_pixels as u64) as usize;
                let view = src.view_start.partition_point(|&s| s <= pixel) - 1;
                let local = pixel - src.view_start[view];
                let camera = &src.cameras[view];
                let w = camera.intrinsics.width as usize;
                let (o, d) = pixel_ray(camera, (local / w) as u32, (local % w) as u32);
                let n = march(o, d, &base.scene, &model.occupancy, &base.render.march, rng.uniform(), &mut samples);
                rays.push((n as u32, sh4(d), view, local));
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
        target: Vec::with_capacity(n_rays * bins),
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
        for (n, sh, view, local) in rays {
            let n = n as usize;
            b.rays.push((in_block as u32, n as u32));
            b.sh.push(sh);
            b.target.extend_from_slice(src.cubes[view].histogram(local));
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

/// Buffers of a step kept between steps (see `nerf::trainer::StepScratch`).
#[derive(Default)]
pub struct StepScratch {
    enc: Vec<f32>,
    d_enc: Vec<f32>,
}

/// Forward and backward of a whole batch into `grads` (overwritten); returns the summed
/// statistics and the number of (unpadded) samples.
pub fn forward_backward(
    model: &TransientModel,
    batch: &Batch,
    grads: &mut [f32],
    scratch: &mut StepScratch,
) -> (BlockStats, usize) {
    let field = &model.field;
    let mlp_t = field.transposed_mlp(&model.params);
    let er = field.enc_rows;
    let need = batch.positions.len() * er;
    if scratch.d_enc.len() < need {
        scratch.d_enc = vec![0.0; need + need / 4];
    }
    if scratch.enc.len() < need {
        scratch.enc = vec![0.0; need + need / 4];
    }
    let enc = &mut scratch.enc[..need];
    field.grid.encode_batch(&model.params[..field.density_offset], &batch.positions, enc, er);
    let enc = &*enc;
    let d_enc = &mut scratch.d_enc[..need];
    let mut slices = Vec::with_capacity(batch.blocks.len());
    let mut rest: &mut [f32] = d_enc;
    for &(_, _, _, padded) in &batch.blocks {
        let (head, tail) = rest.split_at_mut(padded * er);
        slices.push(head);
        rest = tail;
    }
    let cfg = &model.config;
    let bins = cfg.time.axis.bins;
    let loss_scale = 1.0 / batch.rays.len().max(1) as f32;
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
                target: &batch.target[r0 * bins..(r0 + nr) * bins],
                time: &cfg.time,
                loss: cfg.loss,
                image_weight: cfg.image_weight,
                stop_transmittance: cfg.base.render.stop_transmittance,
                loss_scale,
            };
            let mut d_mlp = vec![0.0f32; field.n_mlp_params()];
            let stats = with_scratch(|s| train_block(field, &model.params, &mlp_t, &input, d_enc, &mut d_mlp, s));
            (stats, d_mlp)
        })
        .collect();
    let mut stats = BlockStats::default();
    grads.fill(0.0);
    let d_mlp_total = &mut grads[field.density_offset..];
    for (s, d) in &results {
        stats.loss += s.loss;
        stats.image_squared_error += s.image_squared_error;
        stats.used_samples += s.used_samples;
        for (g, v) in d_mlp_total.iter_mut().zip(d) {
            *g += v;
        }
    }
    field.grid.backward(&batch.positions, d_enc, er, &mut grads[..field.density_offset]);
    (stats, batch.n_samples())
}

/// The fixed subset of pixels the log measures the model on.
pub struct CheckSet {
    rays: Vec<([f32; 3], [f32; 3])>,
    /// Per ray the normalised target histogram.
    target: Vec<Vec<f32>>,
}

fn check_subset(data: &RenderData, train_cubes: &[Cube], white: f32, n: usize, seed: u64) -> Result<CheckSet> {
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
        rays.push(pixel_ray(&data.cameras[*i], (p / cube.width) as u32, (p % cube.width) as u32));
        target.push(cube.histogram(p).to_vec());
    }
    Ok(CheckSet { rays, target })
}

impl CheckSet {
    /// (relative L1 of the histograms, PSNR of the time-integrated image) on the subset.
    pub fn measure(&self, model: &TransientModel) -> (f64, f64) {
        let (out, _) = model.render_rays(&self.rays);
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

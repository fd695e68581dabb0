//! `scene2nerf train TRANSFORMS_JSON -o MODEL`: trains a radiance field on a NeRF-synthetic
//! style dataset (see `nerf::dataset` for the format and HDR normalisation, `nerf::trainer` for
//! the loop, checkpoints and `MODEL.log.csv`). `scene2nerf train RENDER_DIR --transient -o MODEL`
//! trains the time-resolved field on a render folder's cubes instead (`nerf::transient`; even
//! views train unless `--holdout-every` says otherwise). Re-running the same command resumes an
//! interrupted run; a finished one is left alone.

use std::path::PathBuf;

use anyhow::{bail, ensure, Context, Result};

use scene2nerf::nerf::transient::{self, data::Split, time::HistogramLoss};
use scene2nerf::nerf::{dataset, model::ModelConfig, trainer};

#[derive(clap::Args)]
pub struct Args {
    /// The training transforms json (e.g. transforms_train.json); with --transient, a render
    /// folder (what `render` or `spad` wrote; `run` writes one in DIR/render).
    pub transforms: PathBuf,
    /// Train one time-resolved field on the render folder's transient cubes.
    #[arg(long)]
    pub transient: bool,
    /// With --transient: view i is held out when i % N == 1 (2: odd views; 1: none).
    #[arg(long, default_value_t = 2, requires = "transient")]
    pub holdout_every: usize,
    /// With --transient: the histogram loss. poisson is the default: on the bunny (100 views at
    /// 64×64, 64 spp, 120 s of training, the 50 odd views against the exact split, the
    /// session-6 field) it scored 29.75 / 18.97 dB direct / indirect and held 0.72 of the
    /// truth's indirect energy, where power-l2 scored 29.13 / 17.05 holding 0.47 (it fits a sparse
    /// bin below its mean) and relative-mse 25.76 / 20.56 holding 0.94. On a 12-view plane
    /// (24×24, 100 bins, 300 steps) log-l1 collapsed to an empty field (its 1/ε gradient on empty
    /// bins wins). See README "A time-resolved field" for the current field's figures.
    #[arg(long, value_enum, default_value_t = LossArg::Poisson, requires = "transient")]
    pub loss: LossArg,
    /// With --transient: weight of the time-integrated image's squared error.
    #[arg(long, default_value_t = 1.0, requires = "transient")]
    pub image_weight: f32,
    /// With --transient: weight of the distortion loss on each ray's weights (Mip-NeRF 360's,
    /// distances in units of the median camera distance), which draws a ray's density into one
    /// opaque surface (default: the trainer's `DISTORTION_WEIGHT`).
    #[arg(long, requires = "transient")]
    pub distortion_weight: Option<f32>,
    /// With --transient: weight of space carving (Transient NeRF's): the weight each ray puts
    /// where its pixel's histogram is empty, where no surface can be that returns light
    /// (default: the trainer's `SPACE_CARVING_WEIGHT`).
    #[arg(long, requires = "transient")]
    pub space_carving_weight: Option<f32>,
    /// With --transient: start the occupancy grid with the cells the training cubes leave
    /// nothing in marked free (before each pixel's first return, and what no view sees), so
    /// they are never marched; off by default (the trainer's `CARVE_FREE_SPACE`: faster steps,
    /// but more seeds stall, README "A time-resolved field", session 13).
    #[arg(long, requires = "transient")]
    pub carve: bool,
    /// With --transient: rays a pixel, a square number (1, 4, 9, 16), on a stratified grid
    /// over the pixel; the pixel's histogram is their mean, as a render's pixel is the mean over
    /// its area (default: the trainer's `RAYS_PER_PIXEL`).
    #[arg(long, requires = "transient")]
    pub rays_per_pixel: Option<u32>,
    /// With --transient: how a pixel's return spans the depths of its footprint: `rays`, the
    /// mean of --rays-per-pixel jittered rays over it; `neighbours`, one ray through its centre
    /// spread in time by the distance changes to the pixels beside it (training draws pixels in
    /// 2 × 2 blocks, four times the pixels a step; rendering takes a quarter of the rays);
    /// `spread-rays`, 2 × 2 rays sharing one jitter, each spread by the distance changes to the
    /// others. On the bench's 200-view bunny (120 s) direct / indirect dB: rays 33.97 / 24.77,
    /// neighbours 33.96 / 24.04, spread-rays 33.48 / 25.36 (default: rays, see the trainer's
    /// `FOOTPRINT_SPREAD`).
    #[arg(long, value_enum, requires = "transient")]
    pub footprint: Option<FootprintArg>,
    /// With --transient: weight of the split prior, the squared difference between a training
    /// pixel's direct light as the field splits it and as `separate`'s default method splits its
    /// cube (0: the field's structure alone; default: the trainer's `SPLIT_PRIOR_WEIGHT`).
    #[arg(long, requires = "transient")]
    pub split_prior_weight: Option<f32>,
    /// With --transient: weight of the opacity prior, (1 − W)² on every ray of a pixel whose
    /// return is short (at most the trainer's `OPACITY_MAX_SPAN_BINS` bins, a surface seen nearly
    /// head-on), W the ray's weight inside the OPL range of that return as the split prior's
    /// separator finds it: a surface there, not a fog (0: off; default: the trainer's
    /// `OPACITY_WEIGHT`).
    #[arg(long, requires = "transient")]
    pub opacity_weight: Option<f32>,
    /// With --transient: the fraction of the run over which the opacity prior's weight falls
    /// linearly to 0, 0–1 (1: it reaches 0 at the end; default: the trainer's `OPACITY_FADE`).
    #[arg(long, requires = "transient")]
    pub opacity_fade: Option<f32>,
    /// The model file to write (also the checkpoint an interrupted run resumes from).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Training steps (default 3000 when no time budget is given).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Stop after this many seconds of training: CPU seconds per thread, one wall-clock second
    /// each on idle cores, so a busy machine trains as much, only later (counted across resumed
    /// runs).
    #[arg(long)]
    pub time_budget: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Background colour behind the scene, as R,G,B on the normalised scale (RGBA images are
    /// composited onto it).
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
    pub background: [f32; 3],
    /// Peak learning rate of Adam.
    #[arg(long)]
    pub lr: Option<f32>,
    /// Samples a step aims at (default 2^14; with --transient, 2^13 when the training views hold
    /// 2^17 pixels or more: see the trainer's `target_samples`).
    #[arg(long)]
    pub batch_samples: Option<usize>,
    /// Share of each step's pixels drawn where the error map of the training pixels is largest,
    /// 0–1 (`nerf::error_map`; default 0.5, with --transient 0: see the trainers' constants); 0
    /// draws every pixel uniformly.
    #[arg(long)]
    pub error_map_share: Option<f32>,
    /// log2 of the hash table size (default: chosen from the dataset).
    #[arg(long)]
    pub log2_table: Option<u32>,
    /// Finest hash-grid resolution (default: chosen from the dataset).
    #[arg(long)]
    pub finest_resolution: Option<f32>,
    /// Hash levels.
    #[arg(long)]
    pub levels: Option<usize>,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 30.0)]
    pub checkpoint_every: f64,
    /// A log row (and training-subset PSNR) every this many steps.
    #[arg(long, default_value_t = 100)]
    pub log_every: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// How a transient pixel's return spans its footprint (`--footprint`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FootprintArg {
    /// The mean of several rays over the pixel.
    Rays,
    /// One ray, spread by the distance changes to its neighbours.
    Neighbours,
    /// 2 × 2 rays half a pixel apart, each spread by the distance changes to the others.
    SpreadRays,
}

/// The histogram losses of `nerf::transient::time`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LossArg {
    /// |log(1 + y/ε) − log(1 + x/ε)|, ε = 1e-3.
    LogL1,
    /// (y^(1/2.2) − x^(1/2.2))².
    PowerL2,
    /// (y − x)² / (y + ε)², ε = 1e-2, the denominator held constant.
    RelativeMse,
    /// (y − x) − (x + ε)·ln((y + ε)/(x + ε)), ε = 1e-4: the Poisson deviance of y + ε against
    /// x + ε, least at y = E[x] however faint the bin.
    Poisson,
}

impl LossArg {
    pub fn loss(self) -> HistogramLoss {
        match self {
            LossArg::LogL1 => HistogramLoss::LogL1 { epsilon: 1e-3 },
            LossArg::PowerL2 => HistogramLoss::PowerL2 { gamma: 2.2, epsilon: 1e-4 },
            LossArg::RelativeMse => HistogramLoss::RelativeMse { epsilon: 1e-2 },
            LossArg::Poisson => HistogramLoss::Poisson { epsilon: 1e-4 },
        }
    }
}

pub fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let v: Vec<f32> =
        s.split(',').map(|x| x.trim().parse::<f32>().map_err(|e| format!("{x:?}: {e}"))).collect::<Result<_, _>>()?;
    match v.as_slice() {
        [r, g, b] if v.iter().all(|x| x.is_finite()) => Ok([*r, *g, *b]),
        [g] if g.is_finite() => Ok([*g; 3]),
        _ => Err(format!("expected R,G,B (or one grey value), got {s:?}")),
    }
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.steps.is_none_or(|s| s > 0), "--steps must be positive");
    ensure!(
        args.time_budget.is_none_or(|t| t > 0.0 && t.is_finite()),
        "--time-budget must be a positive number of seconds"
    );
    let mut config = trainer::TrainConfig {
        steps: args.steps,
        time_budget_s: args.time_budget,
        seed: args.seed,
        checkpoint_every_s: args.checkpoint_every,
        log_every: args.log_every.max(1),
        ..trainer::TrainConfig::default()
    };
    if args.steps.is_none() && args.time_budget.is_none() {
        config.steps = trainer::TrainConfig::default().steps;
    }
    if let Some(lr) = args.lr {
        ensure!(lr > 0.0, "--lr must be positive");
        config.adam.lr = lr;
    }
    if let Some(b) = args.batch_samples {
        ensure!(b >= 256, "--batch-samples must be at least 256");
    }
    if let Some(share) = args.error_map_share {
        ensure!((0.0..=1.0).contains(&share), "--error-map-share must be in [0, 1]");
    }
    if args.transient {
        return run_transient(args, config);
    }
    let config = with_overrides(&args, config);
    let data = dataset::load(&args.transforms, args.background, None)
        .with_context(|| format!("loading the dataset {}", args.transforms.display()))?;
    let mut model = ModelConfig::for_dataset(&data, args.background);
    if let Some(t) = args.log2_table {
        model.field.grid.log2_table_size = t;
    }
    if let Some(r) = args.finest_resolution {
        model.field.grid.finest_resolution = r;
    }
    if let Some(l) = args.levels {
        model.field.grid.levels = l;
    }
    model.field.validate()?;
    if !args.quiet {
        eprintln!(
            "{} views of {}×{}, white level {} ({}), box side {:.3}, hash 16×2 up to {} at 2^{}, step {:.4}",
            data.views.len(),
            data.views[0].camera.intrinsics.width,
            data.views[0].camera.intrinsics.height,
            data.white_level,
            data.white_level_source,
            model.scene.size,
            model.field.grid.finest_resolution,
            model.field.grid.log2_table_size,
            model.render.march.step
        );
    }
    let summary = trainer::train(&data, &args.output, model, config, !args.quiet)?;
    let last = summary.state.log.last();
    if summary.already_done {
        println!("{} is already trained ({} steps); nothing to do", args.output.display(), summary.state.step);
    } else {
        println!(
            "trained {} steps in {:.1} s{}: training-subset PSNR {:.2} dB; model {}, log {}",
            summary.state.step,
            summary.state.seconds,
            summary.resumed_from.map(|s| format!(" (resumed from step {s})")).unwrap_or_default(),
            last.map_or(f64::NAN, |r| r.psnr),
            args.output.display(),
            trainer::log_path(&args.output).display()
        );
    }
    Ok(())
}

/// `config` with `--batch-samples` and `--error-map-share` over the field's defaults (checked
/// by the caller).
fn with_overrides(args: &Args, mut config: trainer::TrainConfig) -> trainer::TrainConfig {
    if let Some(b) = args.batch_samples {
        config.target_samples = b;
    }
    if let Some(share) = args.error_map_share {
        config.error_map.share = share;
    }
    config
}

fn run_transient(args: Args, config: trainer::TrainConfig) -> Result<()> {
    ensure!(args.holdout_every >= 1, "--holdout-every must be at least 1");
    ensure!(args.image_weight.is_finite() && args.image_weight >= 0.0, "--image-weight must be ≥ 0");
    if let Some(w) = args.distortion_weight {
        ensure!(w.is_finite() && w >= 0.0, "--distortion-weight must be ≥ 0");
    }
    if let Some(w) = args.space_carving_weight {
        ensure!(w.is_finite() && w >= 0.0, "--space-carving-weight must be ≥ 0");
    }
    if let Some(k) = args.rays_per_pixel {
        ensure!(
            transient::model::valid_rays_per_pixel(k),
            "--rays-per-pixel must be 1, 4, 9 or 16 (an s × s grid over the pixel), not {k}"
        );
    }
    if let Some(w) = args.split_prior_weight {
        ensure!(w.is_finite() && w >= 0.0, "--split-prior-weight must be ≥ 0");
    }
    if let Some(w) = args.opacity_weight {
        ensure!(w.is_finite() && w >= 0.0, "--opacity-weight must be ≥ 0, not {w}");
    }
    if let Some(f) = args.opacity_fade {
        ensure!(f.is_finite() && f > 0.0 && f <= 1.0, "--opacity-fade must be in (0, 1], not {f}");
    }
    match (args.footprint, args.rays_per_pixel) {
        (Some(FootprintArg::Neighbours), Some(k)) if k != 1 => {
            bail!("--footprint neighbours takes one ray a pixel, not --rays-per-pixel {k}")
        }
        (Some(FootprintArg::SpreadRays), Some(k)) if k != 4 => {
            bail!("--footprint spread-rays takes 2 × 2 rays a pixel, not --rays-per-pixel {k}")
        }
        _ => {}
    }
    let split = Split { holdout_every: args.holdout_every };
    let data = transient::data::RenderData::open(&args.transforms, split)
        .with_context(|| format!("loading the render folder {}", args.transforms.display()))?;
    let config = with_overrides(&args, transient::trainer::with_defaults(config, &data));
    let mut model = transient::trainer::config_for(&data, args.loss.loss(), args.image_weight);
    if let Some(w) = args.distortion_weight {
        model.distortion_weight = w;
    }
    if let Some(w) = args.space_carving_weight {
        model.space_carving_weight = w;
    }
    if let Some(w) = args.opacity_weight {
        model.opacity_weight = w;
    }
    if let Some(f) = args.opacity_fade {
        model.opacity_fade = Some(f);
    }
    if args.carve {
        model.carve_free_space = true;
    }
    if let Some(f) = args.footprint {
        model.footprint_spread = f != FootprintArg::Rays;
        model.rays_per_pixel = if f == FootprintArg::Neighbours { 1 } else { transient::trainer::RAYS_PER_PIXEL };
    }
    if let Some(k) = args.rays_per_pixel {
        model.rays_per_pixel = k;
    }
    ensure!(
        !model.footprint_spread || matches!(model.rays_per_pixel, 1 | 4),
        "footprint spreads take one or 2 × 2 rays a pixel, not --rays-per-pixel {}",
        model.rays_per_pixel
    );
    if let Some(w) = args.split_prior_weight {
        model.split_prior_weight = w;
    }
    if let Some(t) = args.log2_table {
        model.base.field.grid.log2_table_size = t;
    }
    if let Some(r) = args.finest_resolution {
        model.base.field.grid.finest_resolution = r;
    }
    if let Some(l) = args.levels {
        model.base.field.grid.levels = l;
    }
    model.base.field.validate()?;
    if !args.quiet {
        eprintln!(
            "{} training and {} held-out views of {}×{}×{} bins, {:?} light, box side {:.3}, hash up to {} at 2^{}, \
             step {:.4}, {} delay kernels, response σ {:.2} bins",
            data.train.len(),
            data.test.len(),
            data.render.width,
            data.render.height,
            data.axis.bins,
            data.illumination,
            model.base.scene.size,
            model.base.field.grid.finest_resolution,
            model.base.field.grid.log2_table_size,
            model.base.render.march.step,
            model.time.basis.len(),
            data.irf_sigma_bins
        );
    }
    let summary = transient::trainer::train(&data, &args.output, model, config, !args.quiet)?;
    let last = summary.state.log.last();
    if summary.already_done {
        println!("{} is already trained ({} steps); nothing to do", args.output.display(), summary.state.step);
    } else {
        println!(
            "trained {} steps in {:.1} s{}: held-out relative L1 {:.4}, image PSNR {:.2} dB; model {}, log {}",
            summary.state.step,
            summary.state.seconds,
            summary.resumed_from.map(|s| format!(" (resumed from step {s})")).unwrap_or_default(),
            last.map_or(f64::NAN, |r| r.heldout_relative_l1),
            last.map_or(f64::NAN, |r| r.heldout_image_psnr),
            args.output.display(),
            transient::trainer::log_path(&args.output).display()
        );
    }
    Ok(())
}

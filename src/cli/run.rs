//! `scene2nerf run [SCENE] -o DIR [--quick] [--field components|transient|both]`: the whole
//! pipeline (src/pipeline/run.rs).
//!
//! `--max-depth` and `--bounces` are `render`'s (Mitsuba's counting, and the bounce count);
//! `-D NAME=VALUE` sets a Mitsuba scene's `$NAME` as `mitsuba -D` does.

use std::path::PathBuf;

use anyhow::Result;
use scene2nerf::pipeline::run::{self, Fields, Preset, RunOptions, Training};
use scene2nerf::transient::footprint::Footprint;
use scene2nerf::transient::gmm::Mixture;
use scene2nerf::transient::separation::{Detector, Method};

#[derive(clap::Args)]
pub struct Args {
    /// A Mitsuba XML, OBJ, PLY or glTF/GLB scene, a folder exported by the Blender add-on, or
    /// the name of a bundled scene (toy_loader, suzanne_floor, bunny, teapot). Default: toy_loader.
    pub scene: Option<String>,
    /// The run folder: every stage's outputs, the report and metrics.json.
    #[arg(short, long)]
    pub output: PathBuf,
    /// The small preset (what CI runs, about a minute) instead of the full experiment.
    #[arg(long)]
    pub quick: bool,
    /// Separation method (see `scene2nerf separate --help`); `peak-window` is the paper's.
    #[arg(long, default_value = Method::DEFAULT.name())]
    pub method: String,
    /// Also train and evaluate fields on the paper's peak-window separation, for the report's
    /// side-by-side (doubles the training time).
    #[arg(long)]
    pub paper_fields: bool,
    /// Which fields to train: `components`, a direct and an indirect field on the separated
    /// images; `transient`, one time-resolved field on the cubes (`train --transient`), with the
    /// whole training budget; `both`, each approach with the whole budget (twice the training
    /// time), side by side in the report.
    #[arg(long, value_enum, default_value_t = FieldArg::Components)]
    pub field: FieldArg,
    /// Shapes to fit the cameras to, comma-separated (default: the scene's object, or all).
    #[arg(long)]
    pub object: Option<String>,
    /// Number of views on the 360° ring (even ones train, odd ones test).
    #[arg(long)]
    pub views: Option<usize>,
    /// Image width and height in pixels.
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    /// Samples per pixel of the transient renders.
    #[arg(long)]
    pub spp: Option<u32>,
    /// Training steps of each radiance field (deterministic; replaces the preset's time budget).
    #[arg(long, conflicts_with = "train_seconds")]
    pub steps: Option<u64>,
    /// Training time of the direct and indirect fields together, seconds: CPU seconds per thread,
    /// one wall-clock second each on idle cores (shared between them as the preset does; replaces
    /// the preset's step count). The time-resolved field trains this long on its own.
    #[arg(long)]
    pub train_seconds: Option<f64>,
    /// Camera elevation above the object's centre, degrees.
    #[arg(long)]
    pub elevation: Option<f64>,
    /// Horizontal field of view, degrees.
    #[arg(long)]
    pub fov: Option<f64>,
    /// Room the object leaves in the frame (1 = its bounding sphere touches the frame).
    #[arg(long)]
    pub margin: Option<f64>,
    /// Mitsuba's max_depth of the transient renders: 2 = direct light only, 3 = up to two
    /// bounces, −1 = unbounded (default: the preset's, 4 for --quick and 5 otherwise).
    #[arg(long, allow_hyphen_values = true, value_name = "DEPTH")]
    pub max_depth: Option<i64>,
    /// The same limit as a bounce count: 1 = direct light only, −1 = unbounded (max_depth − 1).
    #[arg(long, allow_hyphen_values = true, value_name = "N", conflicts_with = "max_depth")]
    pub bounces: Option<i64>,
    /// Set the Mitsuba scene's `$NAME` to VALUE, over its `<default>` (repeatable), with
    /// `mitsuba -D`'s rules: a name the scene never references is an error.
    #[arg(short = 'D', value_name = "NAME=VALUE")]
    pub define: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// `--field`'s values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FieldArg {
    Components,
    Transient,
    Both,
}

pub fn run(args: Args) -> Result<()> {
    let mut preset = if args.quick { Preset::quick() } else { Preset::default_preset() };
    let depth = super::render::depth_from_flags(args.max_depth, args.bounces)?;
    let custom =
        [args.views.is_some(), args.width.is_some(), args.height.is_some(), args.spp.is_some(), depth.is_some()];
    let training = args.steps.is_some() || args.train_seconds.is_some();
    if custom.iter().any(|c| *c) || training || args.elevation.is_some() || args.fov.is_some() || args.margin.is_some()
    {
        preset.name = format!("{} (customised)", preset.name);
    }
    preset.views = args.views.unwrap_or(preset.views);
    preset.width = args.width.unwrap_or(preset.width);
    preset.height = args.height.unwrap_or(preset.height);
    preset.spp = args.spp.unwrap_or(preset.spp);
    if let Some(steps) = args.steps {
        anyhow::ensure!(steps >= 1, "--steps must be at least 1");
        preset.training = Training::Steps(steps);
    }
    if let Some(seconds) = args.train_seconds {
        anyhow::ensure!(seconds > 0.0 && seconds.is_finite(), "--train-seconds must be a positive number of seconds");
        preset.training = Training::seconds(seconds);
    }
    preset.elevation_deg = args.elevation.unwrap_or(preset.elevation_deg);
    preset.fov_deg = args.fov.unwrap_or(preset.fov_deg);
    preset.margin = args.margin.unwrap_or(preset.margin);
    preset.depth = depth.unwrap_or(preset.depth);
    anyhow::ensure!(preset.views >= 2, "--views must be at least 2 (one train and one test view)");
    anyhow::ensure!(preset.width >= 1 && preset.height >= 1, "--width and --height must be at least 1");
    anyhow::ensure!(preset.spp >= 1, "--spp must be at least 1");
    anyhow::ensure!(preset.fov_deg > 0.0 && preset.fov_deg < 180.0, "--fov must be between 0 and 180 degrees");
    anyhow::ensure!(preset.margin > 0.0 && preset.margin.is_finite(), "--margin must be positive");
    // Each method with its defaults; `scene2nerf separate` exposes their options.
    let method = match args.method.as_str() {
        name if name == Method::DEFAULT.name() => Method::DEFAULT,
        "peak-window" => Method::PAPER,
        "first-return" => Method::FirstReturn(Detector::default()),
        "spatial-window" => Method::SpatialWindow { detector: Detector::default(), radius: Method::SPATIAL_RADIUS },
        "footprint" => Method::Footprint(Footprint::default()),
        "gaussian-mixture" => Method::GaussianMixture(Mixture::default()),
        other => anyhow::bail!("unknown --method {other:?}: expected one of {}", Method::NAMES.join(", ")),
    };
    let report = run::run(&RunOptions {
        scene: args.scene,
        out: args.output.clone(),
        preset,
        method,
        object: args.object,
        seed: args.seed,
        progress: !args.quiet,
        defines: scene2nerf::converters::mitsuba::parse_defines(&args.define)?,
        paper_fields: args.paper_fields,
        fields: match args.field {
            FieldArg::Components => Fields::Components,
            FieldArg::Transient => Fields::Transient,
            FieldArg::Both => Fields::Both,
        },
    })?;
    println!("{}", report.summary_table());
    println!("report: {}", args.output.join("report.html").display());
    Ok(())
}

//! `scene2nerf render SCENE [--poses POSES] -o DIR …`: transient renders of a scene.
//!
//! Stage: a scene (Mitsuba XML, OBJ, PLY, glTF/GLB) and cameras (the scene's own sensors, or a
//! pose file in any format `convert` reads) in; the render layout of `scene2nerf::render` out
//! (`DIR/render.json`, `DIR/view_NNNN/{transient.cube (or .npy), steady.exr, direct_gt.exr,
//! indirect_gt.exr, *.png, view.json}`). Arguments are validated here into
//! `render::RenderOptions`; the work is in the library.
//!
//! Precedence: flags, then the scene (its film's window and resolution, its integrator's
//! `max_depth`/`rr_depth`, its point emitter's intensity), then defaults. Without `--poses` the
//! scene's sensors are rendered; a scene without sensors (OBJ, glTF, PLY) needs `--poses`.
//!
//! `--max-depth` is Mitsuba's `max_depth`, counted exactly as the scene's integrator, `mitsuba`
//! and mitransient's `transient_path` count it: 1 = emitters seen directly, 2 = direct light
//! only, −1 = unbounded. `--bounces` is the same limit as a bounce count (surface vertices:
//! 1 = direct only), so `--max-depth 3` and `--bounces 2` render the same paths; `render.json`
//! records both (`max_depth`, `bounces`).
//!
//! `DIR/error_vs_time.csv` (the convergence study of `render::convergence`) is written by
//! default, for the first view of the slice against a 4× spp render or `--reference`;
//! `--no-error-vs-time` skips it (it costs about five renders of one view).
//!
//! On a cluster, render slices as array jobs (see `scene2nerf::render` for a Slurm example):
//! `--views $A..$((A + 10))`; re-running skips the complete views.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use scene2nerf::converters::formats::{self, Format, ReadOptions};
use scene2nerf::converters::{mitsuba, Camera};
use scene2nerf::cubes::{CubeFormat, Precision};
use scene2nerf::render::{self, Depth, Illumination, Reference, RenderOptions, WindowSpec};

const SLURM_EXAMPLE: &str = "\
Clusters: views are independent; render slices as array jobs and re-run a job to finish it
(complete views are skipped). Slurm, 200 views in 20 jobs of 10, the convergence study
(error_vs_time.csv, about five views' time) left to a separate run:

  #!/bin/bash
  #SBATCH --array=0-19 --cpus-per-task=16 --time=02:00:00
  A=$((SLURM_ARRAY_TASK_ID * 10))
  scene2nerf render scene.xml --poses poses.json -o renders --spp 4096 --views $A..$((A + 10)) --no-error-vs-time";

/// `--cube-precision`, named as NumPy's dtypes and Mitsuba's film `component_format`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CubePrecisionArg {
    Float32,
    Float16,
}

/// `--cube-format`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CubeFormatArg {
    Compact,
    Npy,
}

#[derive(clap::Args)]
#[command(after_long_help = SLURM_EXAMPLE)]
pub struct Args {
    /// The scene: Mitsuba XML (0.6 or 3.x), OBJ, PLY, glTF or GLB.
    pub scene: PathBuf,
    /// Cameras to render instead of the scene's sensors: any pose file `convert` reads
    /// (blender JSON, Mitsuba XML, 15-number vectors, transforms.json).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// The pose file's format (default: detected from its extension and content).
    #[arg(long, value_parser = parse_format)]
    pub poses_format: Option<Format>,
    /// The output folder.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Image width in pixels (intrinsics are scaled; the height follows the aspect ratio
    /// unless --height is given).
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height in pixels (see --width).
    #[arg(long)]
    pub height: Option<u32>,
    /// Samples (camera paths) per pixel, stratified.
    #[arg(long, default_value_t = 256)]
    pub spp: u32,
    /// The random seed; results are identical for any thread count.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of time bins (default: the scene film's, else derived; see render::window).
    #[arg(long)]
    pub bins: Option<u32>,
    /// Bin width as optical path length in scene units (default: the film's, else derived).
    #[arg(long, value_name = "OPL")]
    pub bin_width: Option<f64>,
    /// Start of bin 0 as optical path length (default: the film's, else derived).
    #[arg(long, value_name = "OPL", allow_hyphen_values = true)]
    pub start: Option<f64>,
    /// Mitsuba's max_depth: 1 = emitters seen directly, 2 = direct light only, 3 = up to two
    /// bounces, −1 = unbounded (default: the scene integrator's, else unbounded).
    #[arg(long, allow_hyphen_values = true, value_name = "DEPTH")]
    pub max_depth: Option<i64>,
    /// The same limit as a bounce count: 1 = direct light only, −1 = unbounded (max_depth − 1).
    #[arg(long, allow_hyphen_values = true, value_name = "N", conflicts_with = "max_depth")]
    pub bounces: Option<i64>,
    /// Russian roulette starts after this many bounces (default: the scene's rr_depth, else 5).
    #[arg(long)]
    pub rr_depth: Option<u32>,
    /// coaxial: a pulsed point source at the camera centre; confocal: a laser spot lighting
    /// exactly what each pixel sees.
    #[arg(long, value_enum, default_value_t = IlluminationArg::Coaxial)]
    pub illumination: IlluminationArg,
    /// Source radiant intensity in W/sr (default: the scene's point emitter's, else 1).
    #[arg(long)]
    pub intensity: Option<f32>,
    /// Render a slice of the views: A..B (half-open), A..=B, A.., ..B or a single index.
    #[arg(long, value_name = "A..B")]
    pub views: Option<String>,
    /// Set the scene's `$NAME` to VALUE, over its `<default>` (repeatable), with `mitsuba -D`'s
    /// rules: a name the scene (or a Mitsuba-XML --poses file) never references is an error.
    #[arg(short = 'D', value_name = "NAME=VALUE")]
    pub define: Vec<String>,
    /// Tile edge in pixels (the unit of parallel work and of memory).
    #[arg(long, default_value_t = 16)]
    pub tile_size: u32,
    /// How each view's cube is stored: `compact` (transient.cube: per-pixel spans in zstd
    /// tiles, lossless) or `npy` (transient.npy: dense float32 H×W×T, what np.load reads).
    #[arg(long, value_enum, default_value_t = CubeFormatArg::Compact)]
    pub cube_format: CubeFormatArg,
    /// The compact cube's values: `float32` (lossless) or `float16` (lossy, 57–61 % of the bytes
    /// measured: a relative error of at most 2^-11 a bin; README, "Transient renders").
    /// `separate`, `spad` and the field read either as float32.
    #[arg(long, value_enum, default_value_t = CubePrecisionArg::Float32)]
    pub cube_precision: CubePrecisionArg,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// The convergence study's old opt-in flag: accepted for scripts, changes nothing (the
    /// study is the default; see --no-error-vs-time).
    #[arg(long, hide = true, conflicts_with = "no_error_vs_time")]
    pub error_vs_time: bool,
    /// Skip DIR/error_vs_time.csv. By default the first view of the slice is also rendered at
    /// spp/64, spp/16, spp/4 and spp and compared with a 4× spp render (about five times one
    /// view's render time; `--error-vs-time`, the old opt-in, is still accepted).
    #[arg(long, conflicts_with = "reference")]
    pub no_error_vs_time: bool,
    /// Write DIR/error_vs_time.csv against this reference instead of a 4× spp render: a render
    /// folder or a .npy cube of the same shape (Mitsuba's (H, W, T, 1) is accepted).
    #[arg(long, value_name = "REF")]
    pub reference: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub no_progress: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum IlluminationArg {
    Coaxial,
    Confocal,
}

fn parse_format(name: &str) -> Result<Format, String> {
    Format::parse(name).ok_or_else(|| format!("unknown pose format {name:?} (one of {})", formats::names()))
}

/// `-D` values as `(name, value)` pairs.
type Defines = Vec<(String, String)>;

/// Which `-D` values go to the scene and which to a Mitsuba-XML pose file: each file gets the
/// ones it references, and a value neither references is an error, as Mitsuba rejects a
/// parameter its file never uses (converters::mitsuba::xml). Files other than XML take none.
fn route_defines(scene: &Path, xml_poses: Option<&Path>, params: &[(String, String)]) -> Result<(Defines, Defines)> {
    if params.is_empty() {
        return Ok((Vec::new(), Vec::new()));
    }
    let used_by = |path: &Path| -> Result<Defines> {
        if scene2nerf::io::extension(path) != "xml" && Some(path) != xml_poses {
            return Ok(Vec::new());
        }
        let doc = mitsuba::parse_file_allowing_unused(path, params)?;
        Ok(params.iter().filter(|(n, _)| !doc.unused_overrides.contains(n)).cloned().collect())
    };
    let for_scene = used_by(scene).with_context(|| format!("loading scene {}", scene.display()))?;
    let for_poses = match xml_poses {
        Some(p) => used_by(p).with_context(|| format!("reading poses {}", p.display()))?,
        None => Vec::new(),
    };
    let unused: Vec<String> = params
        .iter()
        .filter(|p| !for_scene.contains(p) && !for_poses.contains(p))
        .map(|(n, v)| format!("-D {n}={v}"))
        .collect();
    if !unused.is_empty() {
        let files = match xml_poses {
            Some(p) => format!("neither {} nor {} references it", scene.display(), p.display()),
            None => format!("{} never references it", scene.display()),
        };
        bail!("unused parameter {}: {files} (Mitsuba rejects unused parameters)", unused.join(", "));
    }
    Ok((for_scene, for_poses))
}

/// The depth from `--max-depth` (Mitsuba's counting) or `--bounces` (at most one is given).
pub fn depth_from_flags(max_depth: Option<i64>, bounces: Option<i64>) -> Result<Option<Depth>> {
    match (max_depth, bounces) {
        (Some(d), _) => Depth::from_mitsuba(d).map(Some).context("--max-depth"),
        (None, Some(b)) => Depth::from_bounces(b).map(Some).context("--bounces"),
        (None, None) => Ok(None),
    }
}

/// `camera` with its image resized to `width`×`height` (intrinsics scaled per axis).
fn resized(mut camera: Camera, width: Option<u32>, height: Option<u32>) -> Camera {
    let k = camera.intrinsics;
    let (w, h) = match (width, height) {
        (Some(w), Some(h)) => (w, h),
        (Some(w), None) => (w, ((k.height as f64 * w as f64 / k.width as f64).round() as u32).max(1)),
        (None, Some(h)) => (((k.width as f64 * h as f64 / k.height as f64).round() as u32).max(1), h),
        (None, None) => return camera,
    };
    let (sx, sy) = (w as f64 / k.width as f64, h as f64 / k.height as f64);
    camera.intrinsics.width = w;
    camera.intrinsics.height = h;
    camera.intrinsics.fl_x *= sx;
    camera.intrinsics.cx *= sx;
    camera.intrinsics.fl_y *= sy;
    camera.intrinsics.cy *= sy;
    camera
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.spp >= 1, "--spp must be at least 1");
    ensure!(args.tile_size >= 1, "--tile-size must be at least 1");
    ensure!(args.width != Some(0) && args.height != Some(0), "--width and --height must be at least 1");
    ensure!(
        !(args.cube_format == CubeFormatArg::Npy && args.cube_precision == CubePrecisionArg::Float16),
        "--cube-precision float16 needs --cube-format compact: the dense .npy cube is float32"
    );
    let depth = depth_from_flags(args.max_depth, args.bounces)?;
    let params = mitsuba::parse_defines(&args.define)?;
    let poses_format = match &args.poses {
        Some(poses) => Some(match args.poses_format {
            Some(f) => f,
            None => formats::detect(poses).with_context(|| format!("reading poses {}", poses.display()))?,
        }),
        None => None,
    };
    let xml_poses = args.poses.as_deref().filter(|_| poses_format == Some(Format::MitsubaXml));
    let (scene_params, poses_params) = route_defines(&args.scene, xml_poses, &params)?;
    let scene = scene2nerf::scene::load(&args.scene, &scene_params)
        .with_context(|| format!("loading scene {}", args.scene.display()))?;

    let cameras: Vec<Camera> = match &args.poses {
        Some(poses) => {
            let format = poses_format.expect("detected above");
            let opts = ReadOptions {
                image_size: args.width.zip(args.height),
                overrides: poses_params,
                ..ReadOptions::default()
            };
            let cameras =
                formats::read(poses, format, &opts).with_context(|| format!("reading poses {}", poses.display()))?;
            ensure!(!cameras.is_empty(), "{}: the pose file has no cameras", poses.display());
            cameras
        }
        None => {
            ensure!(
                !scene.sensors.is_empty(),
                "{}: the scene has no sensors; pass --poses with the cameras to render",
                args.scene.display()
            );
            scene.sensors.iter().map(|s| s.camera.clone()).collect()
        }
    };
    let cameras: Vec<Camera> = cameras.into_iter().map(|c| resized(c, args.width, args.height)).collect();
    let views: Option<Range<usize>> =
        args.views.as_deref().map(|v| render::parse_view_range(v, cameras.len())).transpose()?;
    // The convergence study is on by default, against a 4× spp render (render::convergence);
    // `--error-vs-time` is the old opt-in spelling and changes nothing.
    let convergence = match (&args.reference, args.no_error_vs_time) {
        (Some(path), _) => {
            ensure!(path.exists(), "--reference {}: no such file or folder", path.display());
            Some(Reference::Path(path.clone()))
        }
        (None, false) => Some(Reference::FourTimesSpp),
        (None, true) => None,
    };
    let options = RenderOptions {
        spp: args.spp,
        seed: args.seed,
        depth,
        rr_depth: args.rr_depth,
        illumination: match args.illumination {
            IlluminationArg::Coaxial => Illumination::Coaxial,
            IlluminationArg::Confocal => Illumination::Confocal,
        },
        intensity: args.intensity,
        window: WindowSpec { temporal_bins: args.bins, start_opl: args.start, bin_width_opl: args.bin_width },
        views,
        tile_size: args.tile_size,
        progress: !args.no_progress,
        convergence,
        defines: params,
        cube_format: match args.cube_format {
            CubeFormatArg::Compact => CubeFormat::Compact,
            CubeFormatArg::Npy => CubeFormat::Npy,
        },
        cube_precision: match args.cube_precision {
            CubePrecisionArg::Float32 => Precision::Float32,
            CubePrecisionArg::Float16 => Precision::Float16,
        },
    };
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        ensure!(n >= 1, "--threads must be at least 1");
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("starting the worker threads")?;
    let summary = pool.install(|| render::render(&scene, &cameras, &options, &args.output))?;
    println!(
        "{}: {} views rendered, {} already complete; {} bins of {} from OPL {}",
        args.output.display(),
        summary.views_rendered,
        summary.views_skipped,
        summary.window.temporal_bins,
        summary.window.bin_width_opl,
        summary.window.start_opl
    );
    Ok(())
}

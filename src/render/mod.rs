//! The transient path tracer: BVH ray casting, next-event estimation toward the pulsed source,
//! per-bounce time-resolved histograms. Consumes `scene`, writes the render layout below, which
//! `transient` (separation, SPAD) and `pipeline` read.
//!
//! # The render layout (a contract: users, scripts and later stages rely on it)
//!
//! ```text
//! DIR/render.json                  every parameter, the time window, timings, paths/s, the
//!                                  scene's geometry box (`scene_bounds`: [[min], [max]], world
//!                                  units; null for an empty scene), and the
//!                                  views: {index, name, dir, transform_matrix (4×4 camera-to-world,
//!                                  NeRF convention), fl_x, fl_y, cx, cy, w, h, seconds, ...}
//! DIR/view_NNNN/transient.cube     the H×W×T cube (row 0 = top of the image): radiance arriving
//!                                  in time bin k, all bounces; compact (`crate::cubes`), or
//! DIR/view_NNNN/transient.npy      dense float32 with `--cube-format npy` (C order)
//! DIR/view_NNNN/steady.exr         Σ_k transient (the image without time)
//! DIR/view_NNNN/direct_gt.exr      the exact one-bounce image (same window)
//! DIR/view_NNNN/indirect_gt.exr    the exact two-or-more-bounce image; direct + indirect = steady
//! DIR/view_NNNN/*.png              previews (tone mapping described in io::write_png_preview)
//! DIR/view_NNNN/view.json          written last, atomically: the view is complete
//! ```
//!
//! Bin k covers optical path length [start_opl + k·bin_width_opl, start_opl + (k+1)·bin_width_opl)
//! in scene units (time = OPL / c). Images are monochrome; EXRs store R = G = B.
//!
//! Also written: `DIR/error_vs_time.csv` when a convergence study is asked for (see
//! [`convergence`]). `render.json` lists every view of the camera list (not only the slice
//! rendered) with `complete` and its timings; `view.json` holds the settings that produced the
//! view, and a re-run skips a view only when they are identical (a changed spp, window, pose or
//! scene re-renders it). `NNNN` is the view index, zero-padded to 4 digits (more when needed).
//!
//! # Modules, in data-flow order
//! [`accel`] (BVH) → [`bsdf`] → [`integrator`] (paths, bins) with [`sampling`] and [`window`]
//! → [`output`] (files) → this module (the views loop, `render.json`) → [`convergence`].
//!
//! # Against Mitsuba 3 + mitransient (fixtures/mitsuba; tests in `render/tests.rs`)
//! Same: radiance with a box pixel filter; bin edges [start + k·w, start + (k+1)·w); OPL
//! includes camera → first hit and last vertex → light; contributions outside the window are
//! dropped; one-sided diffuse is black from behind; `max_depth` 2 = direct only; Russian
//! roulette after `rr_depth` with min(throughput, 0.95); luminance for `rgb` values.
//! Different, on purpose:
//! - OPL starts at the camera centre. mitransient measures the camera segment from the near
//!   plane, so its OPL is shorter by near_clip/cos θ (the fixtures use near_clip = 1e-4, 0.05 %
//!   of a bin). Near/far clips still bound what the camera sees, as planar depths.
//! - The source of `coaxial` and `confocal` is at the camera centre for every view; a scene's
//!   `point` emitter contributes its intensity only (a warning says so when it is elsewhere).
//!   The first vertex needs no shadow ray (it is the camera ray reversed), so geometry inside
//!   the near clip cannot shadow it, where Mitsuba would trace the shadow ray.
//! - Sampling: stratified (correlated multi-jittered) pixel positions and first bounces, where
//!   Mitsuba's `independent` sampler draws them independently: at equal spp our error is
//!   lower, the expected values are the same.
//! - `plastic`/`conductor` use Schlick's Fresnel and GGX (see [`bsdf`]); Mitsuba is exact.
//!
//! Measured at 4096 spp against the 262,144-spp references (all depths): plane steady L1
//! 0.00002, total-transient correlation 0.99997; corner steady L1 0.003, correlation 0.999996,
//! median per-pixel correlation 0.9998.
//!
//! # Clusters
//! Views are independent, so a cluster renders slices as array jobs of its scheduler; each job
//! writes only its own view folders (and refreshes `render.json`), and re-running a job skips
//! its complete views. With Slurm, 200 views in 20 jobs of 10:
//!
//! ```text
//! #!/bin/bash
//! #SBATCH --array=0-19 --cpus-per-task=16 --time=02:00:00
//! A=$((SLURM_ARRAY_TASK_ID * 10))
//! scene2nerf render scene.xml --poses poses.json -o renders --spp 4096 --views $A..$((A + 10))
//! ```
//!
//! Give the same `--bins/--bin-width/--start` to every job (or let the scene's film fix them):
//! the derived window depends only on the scene and the whole pose list, so it is the same for
//! every slice too.

pub mod accel;
pub mod bsdf;
pub mod convergence;
pub mod integrator;
pub mod output;
pub mod preflight;
pub mod sampling;
pub mod window;

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use glam::DVec3;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::{json, Value};

pub use accel::Accel;
pub use integrator::{Illumination, Integrator, TraceStats, TransportSettings, ViewCamera};
pub use window::{TimeWindow, WindowSpec};

use crate::converters::Camera;
use crate::cubes::{CubeFormat, Precision};
use crate::scene::{Emitter, Scene};

/// How deep paths go.
///
/// Two countings meet here. Mitsuba's `max_depth` (the scene's `<integer name="max_depth">`,
/// `render --max-depth`, mitransient's `transient_path` alike) counts path vertices including
/// the camera's: 1 = emitters seen directly, 2 = direct illumination only, −1 = unbounded, and
/// 0 = nothing at all. The bounce count (`--bounces`, [`Depth::Bounces`]) counts surface
/// vertices: 1 = direct only. So bounces = max_depth − 1. The coaxial/confocal source is a point
/// no camera ray can hit, so Mitsuba's 0 and 1 render the same black image, `Bounces(0)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Depth {
    /// At most this many surface vertices: 1 = direct light only (Mitsuba's `max_depth` 2).
    Bounces(u32),
    /// No limit; Russian roulette ends paths.
    Unbounded,
}

impl Depth {
    /// From Mitsuba's `max_depth` counting (see [`Depth`]), with Mitsuba's own rule for the
    /// values it accepts: −1 or at least 0.
    pub fn from_mitsuba(max_depth: i64) -> Result<Depth> {
        match max_depth {
            -1 => Ok(Depth::Unbounded),
            0 => Ok(Depth::Bounces(0)),
            d if d >= 1 && d - 1 <= u32::MAX as i64 => Ok(Depth::Bounces((d - 1) as u32)),
            d => bail!(
                "max_depth {d}: Mitsuba's max_depth must be −1 (unbounded) or a value ≥ 0 \
                 (1 = emitters seen directly, 2 = direct light only)"
            ),
        }
    }

    /// From a bounce count: −1 = unbounded, else at most that many surface vertices (≥ 0).
    pub fn from_bounces(bounces: i64) -> Result<Depth> {
        match bounces {
            -1 => Ok(Depth::Unbounded),
            b if (0..=u32::MAX as i64 - 1).contains(&b) => Ok(Depth::Bounces(b as u32)),
            b => bail!("bounces {b}: expected −1 (unbounded) or a count ≥ 0 (1 = direct light only)"),
        }
    }

    /// Mitsuba's `max_depth` for this depth (−1 = unbounded; `Bounces(0)` gives 1, which renders
    /// the same image as Mitsuba's 0).
    pub fn to_mitsuba(self) -> i64 {
        match self {
            Depth::Bounces(b) => b as i64 + 1,
            Depth::Unbounded => -1,
        }
    }

    /// The bounce count of `--bounces`: −1 = unbounded.
    pub fn to_bounces(self) -> i64 {
        match self {
            Depth::Bounces(b) => b as i64,
            Depth::Unbounded => -1,
        }
    }

    fn bounces(self) -> Option<u32> {
        match self {
            Depth::Bounces(b) => Some(b),
            Depth::Unbounded => None,
        }
    }
}

/// What to compare the convergence study against.
#[derive(Clone, Debug, PartialEq)]
pub enum Reference {
    /// A render of the same view at four times the spp, another seed.
    FourTimesSpp,
    /// A render folder (its `view_NNNN/transient.npy`) or a `.npy` cube of the same shape
    /// (Mitsuba's (H, W, T, 1) accepted).
    Path(PathBuf),
}

/// Options of a render. Fields left `None` come from the scene (its integrator, emitter and
/// film), else from the defaults documented on each field.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Samples (camera paths) per pixel.
    pub spp: u32,
    pub seed: u64,
    /// None: the scene integrator's `max_depth`, else unbounded.
    pub depth: Option<Depth>,
    /// Bounces before Russian roulette starts. None: the scene's `rr_depth`, else 5 (Mitsuba's).
    pub rr_depth: Option<u32>,
    pub illumination: Illumination,
    /// Source radiant intensity, W/sr. None: the scene's point emitter's, else 1.
    pub intensity: Option<f32>,
    /// Fixed window fields; each missing one comes from the scene's film, else is derived.
    pub window: WindowSpec,
    /// Render only these views (indices into the camera list); None: all.
    pub views: Option<Range<usize>>,
    /// Tile edge in pixels (the unit of parallel work and of memory).
    pub tile_size: u32,
    pub progress: bool,
    /// Write `error_vs_time.csv` for the first view of the slice against this reference.
    pub convergence: Option<Reference>,
    /// The `-D name=value` parameters the scene was loaded with, recorded in `render.json`
    /// (`defines`). What they change in the scene is already in the scene fingerprint.
    pub defines: Vec<(String, String)>,
    /// How each view's cube is stored (`crate::cubes`): compact by default.
    pub cube_format: CubeFormat,
    /// The compact cube's values: float32 (lossless, the default) or float16 (lossy).
    pub cube_precision: Precision,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            spp: 256,
            seed: 0,
            depth: None,
            rr_depth: None,
            illumination: Illumination::Coaxial,
            intensity: None,
            window: WindowSpec::default(),
            views: None,
            tile_size: 16,
            progress: true,
            convergence: None,
            defines: Vec::new(),
            cube_format: CubeFormat::Compact,
            cube_precision: Precision::Float32,
        }
    }
}

/// How `render.json` explains its `max_depth` and `bounces`.
pub const DEPTH_CONVENTION: &str = "max_depth counts as Mitsuba's (the scene's integrator, --max-depth): \
1 = emitters seen directly, 2 = direct light only, -1 = unbounded; bounces (--bounces) = max_depth - 1 surface \
vertices, -1 = unbounded";

/// What a render did.
#[derive(Clone, Debug)]
pub struct RenderSummary {
    pub window: TimeWindow,
    pub views_rendered: usize,
    pub views_skipped: usize,
    pub stats: TraceStats,
    pub seconds: f64,
}

/// A scene prepared for rendering: the BVH, the resolved transport settings and window.
pub struct Prepared {
    pub accel: Accel,
    pub settings: TransportSettings,
    pub depth: Depth,
    pub window: TimeWindow,
    /// Where each window field came from: "flag", "film" or "derived".
    pub window_source: [&'static str; 3],
    materials: Vec<bsdf::MonoMaterial>,
    pub scene_fingerprint: String,
}

impl Prepared {
    /// Builds the BVH and resolves depth, intensity and the time window for `cameras`.
    pub fn new(scene: &Scene, cameras: &[Camera], options: &RenderOptions) -> Result<Prepared> {
        let accel = Accel::build(scene)?;
        let depth = match (options.depth, scene.integrator) {
            (Some(d), _) => d,
            (None, Some(integrator)) => Depth::from_mitsuba(integrator.max_depth as i64)
                .with_context(|| format!("{}: the integrator's max_depth", scene.source.display()))?,
            (None, None) => Depth::Unbounded,
        };
        let rr_depth = match (options.rr_depth, scene.integrator.and_then(|i| i.rr_depth)) {
            (Some(r), _) => r,
            (None, Some(r)) => r.max(0) as u32,
            (None, None) => 5,
        };
        let intensity = match options.intensity {
            Some(i) => i,
            None => scene.emitters.iter().map(|Emitter::Point { intensity, .. }| *intensity).next().unwrap_or(1.0),
        };
        ensure!(
            intensity.is_finite() && intensity >= 0.0,
            "the source intensity must be finite and ≥ 0 (got {intensity})"
        );
        let materials: Vec<_> = scene.materials.iter().map(bsdf::MonoMaterial::from_material).collect();
        let settings =
            TransportSettings { max_bounces: depth.bounces(), rr_depth, illumination: options.illumination, intensity };

        let film = scene.sensors.first().map(|s| WindowSpec {
            temporal_bins: s.film.temporal_bins,
            start_opl: s.film.start_opl,
            bin_width_opl: s.film.bin_width_opl,
        });
        let film = film.unwrap_or_default();
        let source = |flag: bool, film: bool| {
            if flag {
                "flag"
            } else if film {
                "film"
            } else {
                "derived"
            }
        };
        let window_source = [
            source(options.window.temporal_bins.is_some(), film.temporal_bins.is_some()),
            source(options.window.start_opl.is_some(), film.start_opl.is_some()),
            source(options.window.bin_width_opl.is_some(), film.bin_width_opl.is_some()),
        ];
        let max_albedo = materials.iter().map(|m| m.max_albedo()).fold(0.0, f32::max);
        let bounces = window::window_bounces(depth.bounces(), max_albedo);
        let origins: Vec<DVec3> = cameras.iter().map(Camera::origin).collect();
        let loop_back = options.illumination == Illumination::Confocal;
        let window = options
            .window
            .or(film)
            .resolve(|| window::derive_opl_range(&accel, &origins, bounces, loop_back))
            .context("choosing the time window")?;
        Ok(Prepared {
            accel,
            settings,
            depth,
            window,
            window_source,
            materials,
            scene_fingerprint: scene_fingerprint(scene),
        })
    }

    pub fn integrator(&self) -> Integrator<'_> {
        Integrator::new(&self.accel, self.materials.clone(), self.settings.clone(), self.window)
    }
}

/// Checks that a camera can be rendered; errors name the camera.
pub fn validate_camera(camera: &Camera, index: usize) -> Result<()> {
    let k = &camera.intrinsics;
    let name = &camera.name;
    ensure!(k.width >= 1 && k.height >= 1, "camera {index} ({name:?}): the image is {}×{} pixels", k.width, k.height);
    crate::limits::IMAGE_SIDE.check(k.width.max(k.height) as u64, format!("camera {index} ({name:?})"))?;
    ensure!(
        [k.fl_x, k.fl_y].iter().all(|f| f.is_finite() && *f > 0.0) && k.cx.is_finite() && k.cy.is_finite(),
        "camera {index} ({name:?}): focal lengths must be positive and finite (fl_x {}, fl_y {}, cx {}, cy {})",
        k.fl_x,
        k.fl_y,
        k.cx,
        k.cy
    );
    let m = camera.world_from_camera;
    ensure!(m.is_finite(), "camera {index} ({name:?}): the pose has non-finite entries");
    ensure!(
        m.x_axis.truncate().length() > 0.0 && m.y_axis.truncate().length() > 0.0 && m.z_axis.truncate().length() > 0.0,
        "camera {index} ({name:?}): the pose's rotation is singular"
    );
    ensure!(
        !(camera.near_clip.is_nan() || camera.far_clip.is_nan())
            && (camera.far_clip <= 0.0 || camera.far_clip > camera.near_clip),
        "camera {index} ({name:?}): far clip {} must exceed near clip {}",
        camera.far_clip,
        camera.near_clip
    );
    Ok(())
}

/// The folder name of view `index` among `count` views: `view_NNNN`, at least four digits.
pub fn view_dir_name(index: usize, count: usize) -> String {
    let digits = count.saturating_sub(1).to_string().len().max(4);
    format!("view_{index:0digits$}")
}

/// Parses a `--views` slice: `A..B` (half-open), `A..=B`, `A..`, `..B`, or a single index `A`.
pub fn parse_view_range(text: &str, count: usize) -> Result<Range<usize>> {
    let num = |s: &str, what: &str| -> Result<usize> {
        s.trim().parse::<usize>().with_context(|| format!("--views {text:?}: {what} {s:?} is not a view index"))
    };
    // An inclusive end or a single index of usize::MAX has no exclusive end; it is past the
    // last view anyway, so it saturates into the range check below.
    let range = if let Some((a, b)) = text.split_once("..=") {
        let a = if a.trim().is_empty() { 0 } else { num(a, "start")? };
        a..num(b, "end")?.saturating_add(1)
    } else if let Some((a, b)) = text.split_once("..") {
        let a = if a.trim().is_empty() { 0 } else { num(a, "start")? };
        let b = if b.trim().is_empty() { count } else { num(b, "end")? };
        a..b
    } else {
        let a = num(text, "index")?;
        a..a.saturating_add(1)
    };
    ensure!(range.start < range.end, "--views {text:?} selects no view");
    ensure!(
        range.end <= count,
        "--views {text:?} goes up to view {} but there are {count} views (0..{count})",
        range.end.saturating_sub(1)
    );
    Ok(range)
}

/// The memory a render takes, checked before anything is allocated ([`crate::limits`]): the
/// histograms of the tiles rendered at once (tile² × bins on each thread), one view's images
/// (steady, direct, indirect and the preview buffers, f32). The cube itself goes to disk a tile
/// at a time, so a film larger than memory still renders.
fn preflight(cameras: &[Camera], options: &RenderOptions, window: &window::TimeWindow) -> Result<()> {
    let bins = window.temporal_bins as u64;
    let tile = options.tile_size as u64;
    let threads = rayon::current_num_threads() as u64;
    crate::limits::check_memory(
        format!("the histograms of {threads} tiles of {tile}×{tile} pixels rendered at once"),
        &[tile, tile, bins, threads],
        4,
    )?;
    if let Some((i, c)) =
        cameras.iter().enumerate().max_by_key(|(_, c)| c.intrinsics.width as u64 * c.intrinsics.height as u64)
    {
        let (w, h) = (c.intrinsics.width as u64, c.intrinsics.height as u64);
        crate::limits::check_memory(format!("the images of view {i} ({w}×{h})"), &[w, h, 8], 4)?;
    }
    Ok(())
}

/// Renders `cameras` of `scene` into `out_dir` (the layout above). Complete views are skipped.
pub fn render(scene: &Scene, cameras: &[Camera], options: &RenderOptions, out_dir: &Path) -> Result<RenderSummary> {
    let started = Instant::now();
    ensure!(!cameras.is_empty(), "{}: there are no cameras to render", scene.source.display());
    ensure!(options.spp >= 1, "--spp must be at least 1");
    crate::limits::SPP.check(options.spp as u64, "--spp")?;
    crate::limits::CAMERAS.check(cameras.len() as u64, "the render")?;
    for (i, camera) in cameras.iter().enumerate() {
        validate_camera(camera, i)?;
    }
    let slice = options.views.clone().unwrap_or(0..cameras.len());
    ensure!(
        slice.start < slice.end && slice.end <= cameras.len(),
        "views {}..{} are outside the {} cameras",
        slice.start,
        slice.end,
        cameras.len()
    );

    let prepared = Prepared::new(scene, cameras, options)?;
    preflight(cameras, options, &prepared.window)?;
    let log = |line: String| eprintln!("render: {line}");
    log(format!(
        "{} triangles in the BVH ({} degenerate skipped), built in {:.3} s",
        prepared.accel.stats.triangles, prepared.accel.stats.degenerate_skipped, prepared.accel.stats.build_seconds
    ));
    if prepared.accel.stats.triangles == 0 {
        log("the scene has no triangles: every image is zero".into());
    }
    warn_about_emitters(scene, cameras, &log);
    let w = prepared.window;
    log(format!(
        "time window: {} bins of {:.6} from OPL {:.6} to {:.6} (bins {}, start {}, width {})",
        w.temporal_bins,
        w.bin_width_opl,
        w.start_opl,
        w.end_opl(),
        prepared.window_source[0],
        prepared.window_source[1],
        prepared.window_source[2]
    ));

    let integrator = prepared.integrator();
    let settings: Vec<Value> =
        cameras.iter().enumerate().map(|(i, c)| view_settings(&prepared, options, c, i)).collect();
    let pending: Vec<usize> = slice
        .clone()
        .filter(|&i| {
            let dir = out_dir.join(view_dir_name(i, cameras.len()));
            output::complete_view(&dir, &settings[i], (options.cube_format, options.cube_precision)).is_none()
        })
        .collect();
    let skipped = slice.len() - pending.len();
    if skipped > 0 {
        log(format!("{skipped} of {} views are already complete and are skipped", slice.len()));
    }
    // Before anything is written: the cubes must fit on the output's disk.
    if let Some(&first) = pending.first() {
        let probe = ViewCamera::new(&cameras[first], first as u64);
        let need = preflight::estimate(&integrator, &probe, options, cameras, &pending)?;
        let free = preflight::free_bytes(out_dir)?;
        log(need.describe(free, options.cube_format, out_dir));
        need.check(free, options.cube_format, out_dir)?;
    }
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating folder {}", out_dir.display()))?;
    write_render_json(scene, cameras, options, &prepared, &settings, out_dir, 0.0)?;
    let total_paths: u64 = pending
        .iter()
        .map(|&i| cameras[i].intrinsics.width as u64 * cameras[i].intrinsics.height as u64 * options.spp as u64)
        .sum();
    let bar = progress_bar(options.progress, total_paths);
    let mut stats = TraceStats::default();
    for (n, &i) in pending.iter().enumerate() {
        bar.set_message(format!("view {}/{} ({})", n + 1, pending.len(), view_dir_name(i, cameras.len())));
        let camera = ViewCamera::new(&cameras[i], i as u64);
        let mut body = serde_json::Map::new();
        body.insert("index".into(), json!(i));
        body.insert("name".into(), json!(cameras[i].name));
        body.insert("settings_fingerprint".into(), json!(output::settings_fingerprint(&settings[i])));
        body.insert("settings".into(), settings[i].clone());
        let dir = out_dir.join(view_dir_name(i, cameras.len()));
        let report = output::render_view_to_dir(
            &integrator,
            &camera,
            options.spp,
            options.seed,
            options.tile_size,
            &dir,
            (options.cube_format, options.cube_precision),
            body,
            Some(&bar),
        )
        .with_context(|| format!("rendering view {i} ({:?}) into {}", cameras[i].name, dir.display()))?;
        if report.stats.non_finite_dropped > 0 {
            bar.println(format!(
                "render: warning: view {i}: {} non-finite contributions were dropped",
                report.stats.non_finite_dropped
            ));
        }
        stats.add(&report.stats);
    }
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    if !pending.is_empty() {
        log(format!(
            "rendered {} views in {seconds:.2} s: {:.3} M paths/s, {:.3} M rays/s",
            pending.len(),
            stats.paths as f64 / seconds / 1e6,
            stats.rays as f64 / seconds / 1e6
        ));
    }

    let csv = out_dir.join("error_vs_time.csv");
    let study_done = pending.is_empty() && csv.exists();
    if study_done && options.convergence.is_some() {
        log("error_vs_time.csv is kept from the run that rendered these views".to_string());
    }
    if let Some(reference) = options.convergence.as_ref().filter(|_| !study_done) {
        let i = slice.start;
        let camera = ViewCamera::new(&cameras[i], i as u64);
        let rows = convergence::error_vs_time(
            &integrator,
            &camera,
            &view_dir_name(i, cameras.len()),
            options,
            reference,
            out_dir,
            &csv,
        )
        .with_context(|| format!("measuring error against time on view {i}"))?;
        if let Some(last) = rows.last() {
            log(format!(
                "error_vs_time.csv: {} rows; at {} spp RMSE {:.3e}, relative L1 {:.4} ({:.2} s)",
                rows.len(),
                last.spp,
                last.rmse,
                last.relative_l1,
                last.seconds
            ));
        }
    }
    write_render_json(scene, cameras, options, &prepared, &settings, out_dir, seconds)?;
    Ok(RenderSummary { window: prepared.window, views_rendered: pending.len(), views_skipped: skipped, stats, seconds })
}

fn progress_bar(enabled: bool, total: u64) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    let style = ProgressStyle::with_template("{msg} [{bar:30}] {human_pos}/{human_len} paths, {per_sec}, eta {eta}")
        .expect("a valid template")
        .progress_chars("=> ");
    bar.set_style(style);
    bar
}

/// The coaxial source sits at each camera centre; say so when the scene put its light elsewhere.
fn warn_about_emitters(scene: &Scene, cameras: &[Camera], log: &impl Fn(String)) {
    if scene.emitters.len() > 1 {
        log(format!(
            "warning: the scene has {} point emitters; the first one's intensity is used",
            scene.emitters.len()
        ));
    }
    if let (Some(Emitter::Point { position, .. }), Some(sensor)) = (scene.emitters.first(), scene.sensors.first()) {
        let origin = sensor.camera.origin();
        if (*position - origin).length() > 1e-6 * (1.0 + origin.length()) {
            log(format!(
                "warning: the scene's point emitter at {position} is not at its camera ({origin}); \
                 the renderer places the pulsed source at each camera centre (coaxial/confocal) with its intensity"
            ));
        }
    }
    let _ = cameras;
}

/// The settings that identify a view's render: a re-run skips the view only if they match.
fn view_settings(prepared: &Prepared, options: &RenderOptions, camera: &Camera, index: usize) -> Value {
    json!({
        "scene_fingerprint": prepared.scene_fingerprint,
        "view": index,
        "spp": options.spp,
        "seed": options.seed,
        "depth": prepared.depth,
        "rr_depth": prepared.settings.rr_depth,
        "illumination": prepared.settings.illumination,
        "intensity": prepared.settings.intensity,
        "window": prepared.window,
        "camera": camera_json(camera, index, ""),
    })
}

/// A camera as NeRF's transforms.json describes it (row-major `transform_matrix`).
fn camera_json(camera: &Camera, index: usize, dir: &str) -> Value {
    let m = camera.world_from_camera;
    let rows: Vec<Vec<f64>> = (0..4).map(|r| (0..4).map(|c| m.col(c)[r]).collect()).collect();
    let k = camera.intrinsics;
    json!({
        "index": index,
        "name": camera.name,
        "dir": dir,
        "transform_matrix": rows,
        "fl_x": k.fl_x,
        "fl_y": k.fl_y,
        "cx": k.cx,
        "cy": k.cy,
        "w": k.width,
        "h": k.height,
        "camera_angle_x": k.fov_x_rad(),
        "near_clip": camera.near_clip,
        "far_clip": if camera.far_clip.is_finite() { json!(camera.far_clip) } else { Value::Null },
    })
}

#[allow(clippy::too_many_arguments)]
fn write_render_json(
    scene: &Scene,
    cameras: &[Camera],
    options: &RenderOptions,
    prepared: &Prepared,
    settings: &[Value],
    out_dir: &Path,
    run_seconds: f64,
) -> Result<()> {
    let mut views = Vec::new();
    let mut total = TraceStats::default();
    let mut view_seconds = 0.0;
    let mut complete = 0;
    for (i, camera) in cameras.iter().enumerate() {
        let dir = view_dir_name(i, cameras.len());
        let mut v = camera_json(camera, i, &dir);
        let report =
            output::complete_view(&out_dir.join(&dir), &settings[i], (options.cube_format, options.cube_precision));
        v["complete"] = json!(report.is_some());
        if let Some(r) = report {
            v["seconds"] = json!(r.seconds);
            v["paths_per_second"] = json!(r.paths_per_second);
            v["cube_file"] = json!(r.cube_file);
            v["cube_bytes"] = json!(r.cube_bytes);
            total.add(&r.stats);
            view_seconds += r.seconds;
            complete += 1;
        }
        views.push(v);
    }
    let first = cameras[0].intrinsics;
    let w = prepared.window;
    let energy = total.energy_in_window + total.energy_outside_window;
    let body = json!({
        "scene": scene.source,
        "width": first.width,
        "height": first.height,
        "temporal_bins": w.temporal_bins,
        "start_opl": w.start_opl,
        "bin_width_opl": w.bin_width_opl,
        "end_opl": w.end_opl(),
        "window_source": {
            "temporal_bins": prepared.window_source[0],
            "start_opl": prepared.window_source[1],
            "bin_width_opl": prepared.window_source[2],
        },
        "time_unit": "optical path length in scene units; time = OPL / 299792458 m/s for metres",
        "spp": options.spp,
        "seed": options.seed,
        "max_depth": prepared.depth.to_mitsuba(),
        "bounces": prepared.depth.to_bounces(),
        "depth_convention": DEPTH_CONVENTION,
        "defines": options.defines.iter().map(|(n, v)| format!("{n}={v}")).collect::<Vec<_>>(),
        "rr_depth": prepared.settings.rr_depth,
        "illumination": prepared.settings.illumination,
        "intensity": prepared.settings.intensity,
        "tile_size": options.tile_size,
        "cube_format": options.cube_format,
        "cube_precision": options.cube_precision,
        "threads": rayon::current_num_threads(),
        "triangles": prepared.accel.stats.triangles,
        "scene_bounds": scene_bounds_json(scene),
        "degenerate_triangles_skipped": prepared.accel.stats.degenerate_skipped,
        "unsupported_scene_elements": scene.unsupported,
        "scene_fingerprint": prepared.scene_fingerprint,
        "timings": {
            "bvh_build_seconds": prepared.accel.stats.build_seconds,
            "this_run_seconds": run_seconds,
            "views_seconds": view_seconds,
        },
        "paths": total.paths,
        "rays": total.rays,
        "paths_per_second": if view_seconds > 0.0 { total.paths as f64 / view_seconds } else { 0.0 },
        "rays_per_second": if view_seconds > 0.0 { total.rays as f64 / view_seconds } else { 0.0 },
        "energy_outside_window": if energy > 0.0 { total.energy_outside_window / energy } else { 0.0 },
        "non_finite_dropped": total.non_finite_dropped,
        "views_total": cameras.len(),
        "views_complete": complete,
        "views": views,
    });
    crate::io::write_json_atomic(&out_dir.join("render.json"), &body)
}

/// The scene's geometry box `[[min x, y, z], [max x, y, z]]` in world units, which the
/// time-resolved field takes as the region to reconstruct; null for a scene without vertices.
fn scene_bounds_json(scene: &Scene) -> Value {
    if scene.is_empty() {
        return Value::Null;
    }
    let (lo, hi) = scene.bounds();
    json!([lo.to_array(), hi.to_array()])
}

/// A stable FNV-1a fingerprint of everything in the scene that changes the images: geometry,
/// attributes, materials and emitters (hex).
pub fn scene_fingerprint(scene: &Scene) -> String {
    use crate::converters::hash::{fnv1a, FNV_OFFSET};
    let mut h: u64 = FNV_OFFSET;
    let mut eat = |bytes: &[u8]| h = fnv1a(bytes, h);
    for mesh in &scene.meshes {
        eat(&(mesh.material as u64).to_le_bytes());
        for p in &mesh.positions {
            for c in p.to_array() {
                eat(&c.to_le_bytes());
            }
        }
        for t in &mesh.triangles {
            for i in t {
                eat(&i.to_le_bytes());
            }
        }
        for n in mesh.normals.iter().flatten() {
            for c in n.to_array() {
                eat(&c.to_le_bytes());
            }
        }
        for uv in mesh.uvs.iter().flatten() {
            for c in uv.to_array() {
                eat(&c.to_le_bytes());
            }
        }
    }
    for m in &scene.materials {
        let texture = |t: &crate::scene::Texture, eat: &mut dyn FnMut(&[u8])| match t {
            crate::scene::Texture::Constant(rgb) => rgb.iter().for_each(|c| eat(&c.to_le_bytes())),
            crate::scene::Texture::Bitmap(image) => {
                eat(&(image.width as u64).to_le_bytes());
                eat(&(image.height as u64).to_le_bytes());
                image.data.iter().for_each(|c| eat(&c.to_le_bytes()));
            }
        };
        match m {
            crate::scene::Material::Diffuse { reflectance, twosided } => {
                eat(&[0, *twosided as u8]);
                texture(reflectance, &mut eat);
            }
            crate::scene::Material::Plastic { diffuse, specular, alpha, twosided } => {
                eat(&[1, *twosided as u8]);
                texture(diffuse, &mut eat);
                eat(&specular.to_le_bytes());
                eat(&alpha.to_le_bytes());
            }
            crate::scene::Material::Conductor { reflectance, alpha, twosided } => {
                eat(&[2, *twosided as u8]);
                reflectance.iter().for_each(|c| eat(&c.to_le_bytes()));
                eat(&alpha.to_le_bytes());
            }
        }
    }
    for Emitter::Point { position, intensity } in &scene.emitters {
        position.to_array().iter().for_each(|c| eat(&c.to_le_bytes()));
        eat(&intensity.to_le_bytes());
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests;

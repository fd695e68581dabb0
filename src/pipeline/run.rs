//! `scene2nerf run`: the whole pipeline on one scene, each stage resumable and skipped when
//! its inputs and parameters are unchanged (see `stage`).
//!
//! ```text
//! DIR/scene/…                    the bundled scene, written out (when no SCENE is given)
//! DIR/cameras.json               the views (instant-ngp transforms: per-frame intrinsics kept)
//! DIR/render/                    transient renders (render layout, src/render/mod.rs), with the
//!                                exact split direct_gt.exr / indirect_gt.exr of every view
//! DIR/separate/                  direct.exr / indirect.exr per view + separation.json
//! DIR/datasets/{direct,indirect} transforms_train.json (even views), transforms_test.json (odd
//!                                views), train/ and test/ EXR images, the component's white level
//! DIR/models/{direct,indirect}   the trained fields (+ .log.csv: PSNR against time)
//! DIR/eval/{direct,indirect}     test-view renders, metrics.json (against the separated images)
//!                                and exact.json (against the renderer's exact split)
//! DIR/models/transient.tmodel    with `--field transient|both`: the time-resolved field trained on
//!                                the render's even views' cubes (+ .log.csv)
//! DIR/eval/transient/            its histogram metrics on the odd views (metrics.json), and its
//!                                direct/ and indirect/ test-view images with exact.json
//! DIR/paper/…                    the paper's peak-window separation of the same renders (when the
//!                                run's method is another), with separate/, and with --paper-fields
//!                                also datasets/, models/ and eval/ as above
//! DIR/mesh_direct.ply            marching cubes on the direct field's density (and
//! DIR/mesh_transient.ply         on the time-resolved field's), each scored against the scene
//! DIR/report.md, report.html, metrics.json, figures/
//! DIR/stages/<stage>.json        what each finished stage was keyed on and reported
//! ```
//!
//! Training: a preset gives either a step count per field or a time budget for the run's two
//! fields, shared between them by [`Training::Seconds`]'s `indirect_share` (each field's
//! learning-rate schedule spans its own share, `nerf::trainer`). The time-resolved field
//! (`--field transient`) gets the whole budget: as long as the two per-component fields
//! together, the comparison the report makes. `--field both` trains both approaches, each with
//! the whole budget, so the run trains twice as long and each approach's rows are the ones a run
//! of that approach alone gives (the stages are the same, and a run of one is reused by `both`).
//! The default preset trains by time, so a busy machine gets fewer steps in the same minutes
//! rather than a longer run.
//!
//! Scoring both approaches side by side: the same test views, the same exact split, and each
//! component's images divided by the same white level, its dataset's (so the datasets stage runs
//! for the time-resolved field too, though it does not train on them).
//!
//! Reproducibility: renders are seeded per pixel and view, so every stage up to the datasets is
//! deterministic for the run's seed; training is too when it runs a step count (`--steps`, the
//! quick preset), so a killed run that is started again finishes with the same numbers as one
//! that was never interrupted. A run trained by time resumes with the budget it has left.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{ensure, Context, Result};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::figures;
use super::input::{self, Input};
use super::report::{
    ComponentRow, DiskUse, MeshRow, Report, SeparationRow, StageTiming, TransientRow, FIELD_COMPONENTS,
    FIELD_TRANSIENT, NO_SEPARATION,
};
use super::stage::{fingerprint_files, Stages};
use crate::converters::nerf::{self as nerf_format, Flavor};
use crate::converters::sweep::{self, Pattern};
use crate::converters::Camera;
use crate::io::{self, Image};
use crate::metrics;
use crate::nerf;
use crate::nerf::mesh_score::{self, ScoreOptions};
use crate::nerf::transient as tfield;
use crate::render::{self, Depth, RenderOptions};
use crate::scene;
use crate::transient::batch::{separate_render, SeparateOptions};
use crate::transient::separation::Method;

/// The sizes of a run. `quick` is what CI runs; `default` is the full experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Preset {
    pub name: String,
    /// Cameras on one full 360° ring; even indices train, odd test.
    pub views: usize,
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    /// How deep paths go (`Depth::Bounces(1)` = direct only, Mitsuba's `max_depth` 2).
    pub depth: Depth,
    /// Histogram bin width as a fraction of the object's bounding-box half-diagonal: the time
    /// resolution scales with the scene, so a scene in millimetres gets the same histograms as
    /// one in metres. The renderer derives the start and the bin count so every path fits.
    pub bin_width_rel: f64,
    /// Horizontal field of view of the cameras, degrees.
    pub fov_deg: f64,
    pub elevation_deg: f64,
    /// How much room the fitted object leaves in the frame (1 = its bounding sphere touches it).
    pub margin: f64,
    /// How long each radiance field trains.
    pub training: Training,
    /// Marching-cubes grid of the mesh.
    pub mesh_resolution: u32,
}

impl Preset {
    /// A minute on two cores: fewer, smaller views and short training.
    pub fn quick() -> Preset {
        Preset {
            name: "quick".into(),
            views: 40,
            width: 48,
            height: 48,
            spp: 256,
            depth: Depth::Bounces(3),
            bin_width_rel: 0.08,
            fov_deg: 40.0,
            elevation_deg: 30.0,
            margin: 1.1,
            training: Training::Steps(1200),
            mesh_resolution: 96,
        }
    }

    /// The paper's experiment: 200 views (100 train, 100 test), trained by time so that the run
    /// takes about six minutes on two idle cores ([`DEFAULT_TRAIN_SECONDS`]).
    pub fn default_preset() -> Preset {
        Preset {
            name: "default".into(),
            views: 200,
            width: 100,
            height: 100,
            spp: 128,
            depth: Depth::Bounces(4),
            bin_width_rel: 0.04,
            fov_deg: 40.0,
            elevation_deg: 30.0,
            margin: 1.1,
            training: Training::Seconds { total: DEFAULT_TRAIN_SECONDS, indirect_share: INDIRECT_SHARE },
            mesh_resolution: 192,
        }
    }
}

/// The default preset's training time for both fields together, in training seconds: CPU
/// seconds per worker thread (`crate::clock`), one wall-clock second each on idle cores, so a
/// busy machine trains as much as an idle one, only later (a wall-clock budget at load 25 gave
/// the direct field 45 steps). Chosen for a run of at most six minutes on two idle cores: the
/// other stages cost about 155 CPU s before training (the 128-spp render most of it) and 60–90
/// CPU s for each component's evaluation of the 100 test views, about three minutes on two
/// cores; the fields get the rest. That is a third of the old fixed 2 × 2500 steps (about 450
/// training seconds), and enough: with 2^14 samples a step (`nerf::trainer::TrainConfig`) the toy
/// loader's direct field scores 25.8, 28.5 and 31.1 dB on held-out views (every fifth test view,
/// against the separated images) after 10, 20 and 40 s of a 40-s run, where the 2500-step field
/// scored 22.3 dB on the 100 test views (against the separated images and the exact split alike),
/// having fitted its training views at 38 dB.
pub const DEFAULT_TRAIN_SECONDS: f64 = 120.0;

/// The share of a run's training time the indirect field gets. Measured on the toy loader's
/// 200-view datasets (PSNR on the training subset, `MODEL.log.csv`, at 2^16 samples a step): at
/// step 300 the direct field gains 0.7 dB a hundred steps and the indirect field, whose targets
/// are noisier, 0.09, so a second buys the direct field more; on held-out views after 10 s of
/// training both are within about a dB (direct 25.8, indirect 24.8 dB against the separated
/// images, `cargo bench --bench nerf -- convergence` on the run's datasets).
pub const INDIRECT_SHARE: f64 = 0.35;

/// How long the fields of a run train.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Training {
    /// This many steps for each field: deterministic for the seed, whatever the machine's load.
    Steps(u64),
    /// This many seconds of training for the direct and the indirect field together, the
    /// indirect field getting `indirect_share` of them.
    Seconds { total: f64, indirect_share: f64 },
}

impl Training {
    /// A time budget for both fields, shared as measured ([`INDIRECT_SHARE`]).
    pub fn seconds(total: f64) -> Training {
        Training::Seconds { total, indirect_share: INDIRECT_SHARE }
    }

    /// The trainer's stopping rule for one component's field: (steps, seconds).
    fn limits(&self, component: &str) -> (Option<u64>, Option<f64>) {
        match *self {
            Training::Steps(steps) => (Some(steps), None),
            Training::Seconds { total, indirect_share } => {
                let share = if component == "indirect" { indirect_share } else { 1.0 - indirect_share };
                (None, Some(total * share))
            }
        }
    }

    /// The time-resolved field's stopping rule: the step count of each field, or the whole
    /// time budget (the two per-component fields' together).
    fn transient_limits(&self) -> (Option<u64>, Option<f64>) {
        match *self {
            Training::Steps(steps) => (Some(steps), None),
            Training::Seconds { total, .. } => (None, Some(total)),
        }
    }
}

/// Which radiance fields a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fields {
    /// A direct and an indirect field on the separated images (the paper's pipeline).
    Components,
    /// One time-resolved field on the cubes (`train --transient`).
    Transient,
    /// Both approaches, each with the whole training budget.
    Both,
}

impl Fields {
    pub fn components(self) -> bool {
        self != Fields::Transient
    }

    pub fn transient(self) -> bool {
        self != Fields::Components
    }
}

/// Everything `run` needs.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// A path, a bundled scene name, or None for the default bundled scene.
    pub scene: Option<String>,
    pub out: PathBuf,
    pub preset: Preset,
    pub method: Method,
    /// Shapes to fit the cameras to (comma-separated); None: the scene's object.
    pub object: Option<String>,
    pub seed: u64,
    pub progress: bool,
    /// `-D name=value` parameters of a Mitsuba XML scene (Mitsuba's rules, see
    /// converters::mitsuba::xml); part of the stage keys, so a changed value re-runs the stages.
    pub defines: Vec<(String, String)>,
    /// Also train and evaluate fields on the paper's peak-window separation (when the run's
    /// method is another), for the Fig. 5 table's side-by-side; its separation is always scored.
    pub paper_fields: bool,
    /// Which approach's fields to train.
    pub fields: Fields,
}

/// The two components a run reconstructs.
pub const COMPONENTS: [&str; 2] = ["direct", "indirect"];

/// Runs the pipeline and writes the report; returns it.
pub fn run(options: &RunOptions) -> Result<Report> {
    let started = Instant::now();
    let cpu_at_start = crate::clock::process_cpu_seconds();
    let load_at_start = load_average();
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let stages = Stages::new(out);
    let mut timings = Vec::new();
    let mut commands = Vec::new();
    let preset = &options.preset;

    let input = input::resolve(options.scene.as_deref(), out, options.object.as_deref())?;
    let mut scene = scene::load(&input.scene_path, &options.defines)
        .with_context(|| format!("loading {}", input.scene_path.display()))?;
    ensure!(!scene.meshes.is_empty(), "{}: the scene has no shapes to render", input.scene_path.display());
    // The views of the run replace the scene's own sensor, and with it the film's fixed time
    // window, which was chosen for that sensor: the renderer derives one that fits every view.
    scene.sensors.clear();
    let scene_key = render::scene_fingerprint(&scene);
    let (object_lo, object_hi) = object_bounds(&input, &scene)?;
    let half_diagonal = 0.5 * (object_hi - object_lo).as_dvec3().length();
    ensure!(
        half_diagonal.is_finite() && half_diagonal > 0.0,
        "{}: the object to fit has an empty bounding box",
        input.scene_path.display()
    );
    let bin_width_opl = preset.bin_width_rel * half_diagonal;
    log(format!("scene {} ({} triangles) from {}", input.label, scene.triangle_count(), input.scene_path.display()));

    // 1. Cameras.
    let cameras_path = out.join("cameras.json");
    let mut key = json!({
        "scene": scene_key,
        "object": input.object,
        "preset": [preset.views, preset.width, preset.height, preset.fov_deg, preset.elevation_deg, preset.margin],
        "given": input.cameras.len(),
        "seed": options.seed,
    });
    // The key only grows a `defines` entry when there are some, so runs without -D keep the
    // keys (and the finished stages) they had.
    let defines: Vec<String> = options.defines.iter().map(|(n, v)| format!("{n}={v}")).collect();
    if !defines.is_empty() {
        key["defines"] = json!(defines);
    }
    let outcome = stages.run("cameras", key, || {
        let cameras = place_cameras(&input, (object_lo, object_hi), preset, options.seed)?;
        let json = nerf_format::to_json(Flavor::InstantNgp, &cameras, "views")?;
        io::write_json_atomic(&cameras_path, &json)?;
        Ok(json!({"views": cameras.len()}))
    })?;
    timings.push(timing(&outcome));
    let cameras =
        nerf_format::read(&cameras_path, None).with_context(|| format!("reading {}", cameras_path.display()))?;
    commands.push(format!(
        "scene2nerf sweep --fit {} --count {} --pattern ring --elevation {} --fov {} --width {} --height {} --margin \
            {} --to instant-ngp -o {}",
        input.scene_path.display(),
        preset.views,
        preset.elevation_deg,
        preset.fov_deg,
        preset.width,
        preset.height,
        preset.margin,
        cameras_path.display()
    ));

    // 2. Transient renders.
    let render_dir = out.join("render");
    let mut key = json!({
        "cameras": outcome.record.fingerprint,
        "scene": scene_key,
        "spp": preset.spp,
        "bounces": preset.depth.to_bounces(),
        "bin_width_opl": bin_width_opl,
        "seed": options.seed,
    });
    if !defines.is_empty() {
        key["defines"] = json!(defines);
    }
    let outcome = stages.run("render", key, || {
        let render_options = RenderOptions {
            spp: preset.spp,
            seed: options.seed,
            depth: Some(preset.depth),
            defines: options.defines.clone(),
            window: render::WindowSpec { bin_width_opl: Some(bin_width_opl), ..Default::default() },
            progress: options.progress,
            convergence: Some(render::Reference::FourTimesSpp),
            ..RenderOptions::default()
        };
        let summary = render::render(&scene, &cameras, &render_options, &render_dir)?;
        Ok(json!({
            "views_rendered": summary.views_rendered,
            "seconds": summary.seconds,
            "paths": summary.stats.paths,
            "temporal_bins": summary.window.temporal_bins,
            "start_opl": summary.window.start_opl,
            "bin_width_opl": summary.window.bin_width_opl,
        }))
    })?;
    timings.push(timing(&outcome));
    let render_summary = outcome.record.summary.clone();
    commands.push(render_command(
        &input.scene_path,
        &cameras_path,
        &render_dir,
        preset,
        options,
        (&render_summary, bin_width_opl),
    ));

    // 3–6. The run's separation, datasets, fields and their evaluation; then the paper's
    // separation of the same renders beside it (fields too with `paper_fields`).
    // The run's own datasets are written whichever fields train: their white levels normalise
    // both approaches' scores.
    let components = options.fields.components();
    let mut arms =
        vec![Arm { method: options.method, dir: out.clone(), suffix: "", datasets: true, fields: components }];
    if options.method != Method::PAPER {
        let paper = options.paper_fields && components;
        arms.push(Arm {
            method: Method::PAPER,
            dir: out.join("paper"),
            suffix: "-paper",
            datasets: paper,
            fields: paper,
        });
    }
    let mut separation = Vec::new();
    let mut component_rows = Vec::new();
    let mut logs = Vec::new();
    let context =
        ArmContext { stages: &stages, options, scene: &scene, bounds: (object_lo, object_hi), cameras: &cameras };
    for arm in &arms {
        let row = context.run_arm(arm, &render_dir, &outcome.record.fingerprint, &mut timings, &mut commands)?;
        separation.extend(row.separation);
        component_rows.extend(row.components);
        logs.extend(row.logs);
    }
    let mut notes = Vec::new();
    let scene_triangles = mesh_score::scene_triangles(&scene);
    let object_diagonal = (object_hi - object_lo).as_dvec3().length();
    let region = scoring_region((object_lo, object_hi));
    let scoring = MeshScoring {
        reference: &scene_triangles,
        scene_path: &input.scene_path,
        scene_key: &scene_key,
        object: &input.object,
        defines: &options.defines,
        region,
        object_diagonal,
        seed: options.seed,
    };
    let white_levels = {
        let datasets = out.join("datasets");
        [
            read_white_level(&datasets.join("direct").join("transforms_test.json"))?,
            read_white_level(&datasets.join("indirect").join("transforms_test.json"))?,
        ]
    };
    let transient = if options.fields.transient() {
        let context = TransientContext {
            stages: &stages,
            options,
            cameras: &cameras,
            render_dir: &render_dir,
            out,
            white_levels,
        };
        Some(context.run(&outcome.record.fingerprint, &mut timings, &mut commands)?)
    } else {
        None
    };
    if let Some(t) = &transient {
        component_rows.extend(t.components.iter().cloned());
        let budget = match preset.training {
            Training::Steps(n) => format!("{n} steps, as many as each per-component field"),
            Training::Seconds { total, .. } => {
                format!("{total:.0} training seconds, as long as the two per-component fields together")
            }
        };
        notes.push(format!(
            "The time-resolved field trains on the even views' cubes for {budget}, and renders both components from \
             one field; both approaches are scored on the same test views against the same exact split, each \
             component divided by the same white level (its dataset's: direct {}, indirect {}).",
            figures::significant(white_levels[0] as f64, 3),
            figures::significant(white_levels[1] as f64, 3)
        ));
    }
    if components {
        notes.push(
            "\"Separated images vs exact\" scores the separated test images themselves against the exact split, at \
             the same white level as the field: the separation's own error where the field is measured. A field \
             that reproduced its training images exactly would score that; one that smooths their noise can score \
             higher, and no training makes up for the separation's systematic errors. (The separation table below \
             divides both components by one white level, the total image's, so its indirect numbers are higher.)"
                .to_string(),
        );
    }
    if arms.len() > 1 && !options.paper_fields && components {
        notes.push(format!(
            "The paper's peak-window separation of the same renders is scored below; its fields are trained only \
             with --paper-fields, which doubles the training time: within the run's budget the side-by-side would \
             halve each field's training and lower both methods' numbers, while the separation alone took {:.1} s.",
            timings.iter().find(|t| t.name == "separate-paper").map_or(0.0, |t| t.seconds)
        ));
    }

    // 7. A mesh from the direct field's density (and the time-resolved field's), each scored
    // against the scene's own triangles.
    let mut meshes = Vec::new();
    if components {
        let direct_model = out.join("models").join("direct.model");
        let (row, outcome) =
            scoring.mesh_stage(&stages, "mesh", &direct_model, "direct", out, preset.mesh_resolution, &mut commands)?;
        timings.push(timing(&outcome));
        meshes.push(row);
    }
    if let Some(t) = &transient {
        let (row, outcome) = scoring.mesh_stage(
            &stages,
            "mesh-transient",
            &t.model_path,
            FIELD_TRANSIENT,
            out,
            preset.mesh_resolution,
            &mut commands,
        )?;
        timings.push(timing(&outcome));
        meshes.push(row);
    }

    // 8. The report.
    let report_started = Instant::now();
    let report_cpu = crate::clock::process_cpu_seconds();
    let mut figures = Vec::new();
    let count = cameras.len();
    let window = (render_summary["start_opl"].as_f64(), render_summary["bin_width_opl"].as_f64());
    if let (Some(start), Some(width)) = window {
        // A test view (odd index), as the report is about held-out views. The band is the
        // paper's window, which the figure is there to show.
        let view_dir = render_dir.join(render::view_dir_name(1.min(count - 1), count));
        let Method::PeakWindow { after, before } = Method::PAPER else { unreachable!("the paper's method") };
        figures.push(figures::histogram_figure(&view_dir, start, width, before, after)?);
    }
    let error_csv = render_dir.join("error_vs_time.csv");
    if error_csv.exists() {
        figures.push(figures::render_error_figure(&error_csv)?);
    }
    let labels: Vec<String> =
        logs.iter()
            .map(|(component, method, _)| {
                if arms.len() > 1 && options.paper_fields {
                    format!("{component} ({method})")
                } else {
                    component.clone()
                }
            })
            .collect();
    let log_refs: Vec<(&str, &Path)> =
        labels.iter().zip(&logs).map(|(l, (_, _, p))| (l.as_str(), p.as_path())).collect();
    if !log_refs.is_empty() {
        figures.push(figures::psnr_figure(&log_refs)?);
    }
    if let (Some(t), (Some(start), Some(width))) = (&transient, window) {
        let view = 1.min(count - 1);
        let pixel = figure_pixel(
            &scene,
            &input,
            (object_lo, object_hi),
            &cameras[view],
            &render_dir.join(render::view_dir_name(view, count)),
        )?;
        figures.push(transient_pixel_figure(&t.model_path, &render_dir, view, &cameras[view], pixel, (start, width))?);
    }
    for (component, white) in COMPONENTS.into_iter().zip(white_levels) {
        let dataset = out.join("datasets").join(component);
        for i in figure_views(count) {
            let name = nerf_format::frame_name(&cameras[i].name);
            let exact =
                io::read_exr(&render_dir.join(render::view_dir_name(i, count)).join(format!("{component}_gt.exr")))?;
            let separated = io::read_exr(&dataset.join("test").join(format!("{name}.exr")))?;
            let mut panels =
                vec![("the renderer's exact split".to_string(), exact), ("the separated image".into(), separated)];
            if components {
                let path = out.join("eval").join(component).join(format!("{name}.exr"));
                panels.push((format!("the {component} field's render"), io::read_exr(&path)?));
            }
            if transient.is_some() {
                let path = out.join("eval").join("transient").join(component).join(format!("{name}.exr"));
                panels.push((format!("the time-resolved field's {component} render"), io::read_exr(&path)?));
            }
            let panels: Vec<(&str, &Image)> = panels.iter().map(|(l, i)| (l.as_str(), i)).collect();
            figures.push(figures::comparison_figure(
                component,
                &name,
                &panels,
                white,
                format!("figures/{component}_{name}.png"),
            ));
        }
    }
    timings.push(StageTiming {
        name: "report".into(),
        seconds: report_started.elapsed().as_secs_f64(),
        cpu_seconds: Some(crate::clock::process_cpu_seconds() - report_cpu),
        skipped: false,
    });

    let report = Report {
        scene: input.label.clone(),
        preset: preset.name.clone(),
        views: count,
        // The cameras' own size: a Blender export brings its cameras at the scene's resolution.
        width: cameras[0].intrinsics.width,
        height: cameras[0].intrinsics.height,
        spp: preset.spp,
        method: options.method.name().to_string(),
        components: component_rows,
        separation,
        transient: transient.as_ref().map(|t| t.row.clone()),
        meshes,
        notes,
        stages: timings,
        total_seconds: started.elapsed().as_secs_f64(),
        total_cpu_seconds: Some(crate::clock::process_cpu_seconds() - cpu_at_start),
        load_average: load_at_start.zip(load_average()),
        disk: disk_use(out, &render_dir)?,
        commands,
        figures,
    };
    report.write(out)?;
    Ok(report)
}

/// The `scene2nerf render` command that renders exactly what the render stage rendered: the
/// same cameras, spp, seed, depth (as Mitsuba's `max_depth`, which `--max-depth` takes) and
/// `-D` values, and the stage's whole time window, so that neither the scene's film nor the
/// window derivation can choose another one. A run without a recorded window (an older stage
/// record) gives the bin width alone, as the stage did.
fn render_command(
    scene_path: &Path,
    cameras_path: &Path,
    render_dir: &Path,
    preset: &Preset,
    options: &RunOptions,
    (summary, bin_width_opl): (&Value, f64),
) -> String {
    let mut words: Vec<String> =
        vec!["scene2nerf".into(), "render".into(), shell_word(&scene_path.display().to_string())];
    words.extend(["--poses".into(), shell_word(&cameras_path.display().to_string())]);
    words.extend(["--poses-format".into(), "instant-ngp".into()]);
    words.extend(["-o".into(), shell_word(&render_dir.display().to_string())]);
    words.extend(["--spp".into(), preset.spp.to_string()]);
    words.extend(["--max-depth".into(), preset.depth.to_mitsuba().to_string()]);
    // Rust prints an f64 with the fewest digits that read back to the same value, so the
    // window given on the command line is bit for bit the stage's.
    match (summary["temporal_bins"].as_u64(), summary["start_opl"].as_f64(), summary["bin_width_opl"].as_f64()) {
        (Some(bins), Some(start), Some(width)) => {
            words.extend(["--bins".into(), bins.to_string(), "--start".into(), start.to_string()]);
            words.extend(["--bin-width".into(), width.to_string()]);
        }
        _ => words.extend(["--bin-width".into(), bin_width_opl.to_string()]),
    }
    words.extend(["--seed".into(), options.seed.to_string()]);
    for (name, value) in &options.defines {
        words.extend(["-D".into(), shell_word(&format!("{name}={value}"))]);
    }
    words.join(" ")
}

/// `word` as one POSIX shell word: unchanged when it is plain, else single-quoted.
fn shell_word(word: &str) -> String {
    let plain = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '.' | '_' | '-' | '=' | ':' | ',' | '+'));
    if plain {
        word.to_string()
    } else {
        format!("'{}'", word.replace('\'', "'\\''"))
    }
}

/// The test views (odd indices) the report shows: the first, and those a third and two thirds
/// of the way round the ring.
fn figure_views(count: usize) -> Vec<usize> {
    let test: Vec<usize> = (1..count).step_by(2).collect();
    let mut views: Vec<usize> =
        [0, test.len() / 3, 2 * test.len() / 3].iter().filter_map(|&p| test.get(p).copied()).collect();
    views.dedup();
    views
}

/// One separation method's branch of a run: its separation of the shared renders and, when
/// `fields`, its datasets, fields and their evaluation. Folders are under `dir` and stage names
/// end in `suffix`, so the run's own method keeps the layout a run without a comparison has.
struct Arm {
    method: Method,
    dir: PathBuf,
    suffix: &'static str,
    /// Write the datasets (the per-component fields' training images, whose white levels also
    /// normalise the time-resolved field's scores).
    datasets: bool,
    fields: bool,
}

/// What an arm measured.
struct ArmResult {
    separation: Option<SeparationRow>,
    components: Vec<ComponentRow>,
    /// (component, method, training log) of each trained field.
    logs: Vec<(String, String, PathBuf)>,
}

/// What every arm shares.
struct ArmContext<'a> {
    stages: &'a Stages,
    options: &'a RunOptions,
    scene: &'a scene::Scene,
    bounds: (glam::Vec3, glam::Vec3),
    cameras: &'a [Camera],
}

impl ArmContext<'_> {
    fn run_arm(
        &self,
        arm: &Arm,
        render_dir: &Path,
        render_key: &str,
        timings: &mut Vec<StageTiming>,
        commands: &mut Vec<String>,
    ) -> Result<ArmResult> {
        let (stages, options, cameras) = (self.stages, self.options, self.cameras);
        let stage = |name: &str| format!("{name}{}", arm.suffix);
        let separate_dir = arm.dir.join("separate");
        let separate_options = SeparateOptions { method: arm.method, coates: false };
        let key = json!({"render": render_key, "method": serde_json::to_value(arm.method)?});
        let outcome = stages.run(&stage("separate"), key, || {
            let report = separate_render(render_dir, &separate_dir, &separate_options, false, false)?;
            Ok(serde_json::to_value(&report.mean)?)
        })?;
        timings.push(timing(&outcome));
        let separation = separation_row(&arm.method, &outcome.record.summary);
        commands.push(format!(
            "scene2nerf separate {} -o {} --method {}",
            render_dir.display(),
            separate_dir.display(),
            arm.method.name()
        ));
        let mut result = ArmResult { separation, components: Vec::new(), logs: Vec::new() };
        if !arm.datasets {
            return Ok(result);
        }

        // Datasets: even views train, odd views test (the paper's split).
        let datasets_dir = arm.dir.join("datasets");
        let key = json!({"separate": outcome.record.fingerprint});
        let outcome = stages.run(&stage("datasets"), key, || {
            let mut summary = serde_json::Map::new();
            let aabb = reconstruction_box(self.scene, self.bounds, cameras);
            for component in COMPONENTS {
                let white =
                    write_dataset(cameras, &separate_dir, component, Some(aabb), &datasets_dir.join(component))?;
                summary.insert(component.into(), json!({"white_level": white}));
            }
            Ok(Value::Object(summary))
        })?;
        timings.push(timing(&outcome));
        let datasets_key = outcome.record.fingerprint.clone();
        if !arm.fields {
            return Ok(result);
        }

        // One radiance field per component, trained on the even views and evaluated on the odd
        // ones, against the separated images and against the exact split.
        for component in COMPONENTS {
            let dataset_dir = datasets_dir.join(component);
            let model_path = arm.dir.join("models").join(format!("{component}.model"));
            let (steps, seconds) = options.preset.training.limits(component);
            let key = json!({"datasets": datasets_key, "steps": steps, "seconds": seconds, "seed": options.seed});
            let outcome = stages.run(&stage(&format!("train-{component}")), key, || {
                let data = nerf::dataset::load(&dataset_dir.join("transforms_train.json"), [0.0; 3], None)?;
                let model_config = nerf::model::ModelConfig::for_dataset(&data, [0.0; 3]);
                let config = training_config(steps, seconds, options.seed);
                let summary = nerf::trainer::train(&data, &model_path, model_config, config, options.progress)?;
                Ok(json!({"steps": summary.state.step, "seconds": summary.state.seconds}))
            })?;
            timings.push(timing(&outcome));
            let trained = outcome.record.summary.clone();
            let limit = limit_flag(steps, seconds);
            commands.push(format!(
                "scene2nerf train {} -o {} {limit} --seed {}",
                dataset_dir.join("transforms_train.json").display(),
                model_path.display(),
                options.seed
            ));
            result.logs.push((
                component.to_string(),
                arm.method.name().to_string(),
                nerf::trainer::log_path(&model_path),
            ));

            let eval_dir = arm.dir.join("eval").join(component);
            let key = json!({"model": outcome.record.fingerprint});
            let outcome = stages.run(&stage(&format!("eval-{component}")), key, || {
                let transforms = dataset_dir.join("transforms_test.json");
                let m = nerf::evaluate::evaluate(&model_path, &transforms, &eval_dir, 1, false)?;
                let exact = score_against_exact(&eval_dir, render_dir, cameras, component, m.white_level)?;
                let training = score_images_against_exact(
                    &dataset_dir.join("test"),
                    "the separated image",
                    render_dir,
                    cameras,
                    component,
                    m.white_level,
                )?;
                Ok(json!({
                    "psnr_separated": m.mean_psnr,
                    "ssim_separated": m.mean_ssim,
                    "psnr_exact": exact.mean_psnr,
                    "ssim_exact": exact.mean_ssim,
                    "separated_psnr_exact": training.mean_psnr,
                    "views": m.views.len(),
                }))
            })?;
            timings.push(timing(&outcome));
            commands.push(format!(
                "scene2nerf eval {} {} -o {}",
                model_path.display(),
                dataset_dir.join("transforms_test.json").display(),
                eval_dir.display()
            ));
            let e = &outcome.record.summary;
            let number = |k: &str| e[k].as_f64().unwrap_or(f64::NAN);
            result.components.push(ComponentRow {
                field: FIELD_COMPONENTS.into(),
                component: component.to_string(),
                method: arm.method.name().to_string(),
                psnr_exact: number("psnr_exact"),
                ssim_exact: number("ssim_exact"),
                psnr_separated: Some(number("psnr_separated")),
                ssim_separated: Some(number("ssim_separated")),
                separated_psnr_exact: e["separated_psnr_exact"].as_f64(),
                test_views: e["views"].as_u64().unwrap_or(0) as usize,
                train_seconds: trained["seconds"].as_f64().unwrap_or(f64::NAN),
                train_steps: trained["steps"].as_u64().unwrap_or(0),
            });
        }
        Ok(result)
    }
}

/// A training stage's settings: a fixed step count or a time budget (CPU seconds per thread).
fn training_config(steps: Option<u64>, seconds: Option<f64>, seed: u64) -> nerf::trainer::TrainConfig {
    nerf::trainer::TrainConfig { steps, time_budget_s: seconds, seed, ..nerf::trainer::TrainConfig::default() }
}

/// The `scene2nerf train` flag that reproduces a training stage's limit.
fn limit_flag(steps: Option<u64>, seconds: Option<f64>) -> String {
    match (steps, seconds) {
        (Some(steps), _) => format!("--steps {steps}"),
        (None, Some(seconds)) => format!("--time-budget {seconds}"),
        (None, None) => unreachable!("a training has a step count or a time budget"),
    }
}

/// A field's test-view renders scored against the renderer's exact split of the same views.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExactScores {
    pub component: String,
    pub white_level: f32,
    pub definitions: String,
    pub mean_psnr: f64,
    pub mean_ssim: f64,
    /// (view name, PSNR, SSIM) in test-view order.
    pub views: Vec<(String, f64, f64)>,
}

/// Scores the field renders `eval_dir/<view>.exr` of the test views (odd indices of `cameras`)
/// against `render_dir/view_NNNN/<component>_gt.exr`, both divided by `white_level` (the
/// dataset's, as for the scores against the separated images) and clipped to [0, 1]; writes
/// `eval_dir/exact.json` and returns the scores.
pub fn score_against_exact(
    eval_dir: &Path,
    render_dir: &Path,
    cameras: &[Camera],
    component: &str,
    white_level: f32,
) -> Result<ExactScores> {
    let scores =
        score_images_against_exact(eval_dir, "the field's render", render_dir, cameras, component, white_level)?;
    io::write_json_atomic(&eval_dir.join("exact.json"), &scores)?;
    Ok(scores)
}

/// Scores the images `images_dir/<view>.exr` of the test views against the exact split as
/// [`score_against_exact`] does, without writing anything. On a dataset's `test/` folder this is
/// the separation's own error in the field's normalisation: a field that reproduced its training
/// images exactly would score this (one that smooths the separation's errors can score higher).
pub fn score_images_against_exact(
    images_dir: &Path,
    what: &str,
    render_dir: &Path,
    cameras: &[Camera],
    component: &str,
    white_level: f32,
) -> Result<ExactScores> {
    ensure!(
        white_level > 0.0 && white_level.is_finite(),
        "{}: white level {white_level} is not positive",
        images_dir.display()
    );
    let count = cameras.len();
    let scale = |image: Image| {
        let mut image = image.to_rgb();
        image.data.iter_mut().for_each(|v| *v /= white_level);
        image
    };
    let mut views = Vec::new();
    for i in (1..count).step_by(2) {
        let name = nerf_format::frame_name(&cameras[i].name);
        let exact_path = render_dir.join(render::view_dir_name(i, count)).join(format!("{component}_gt.exr"));
        let exact = scale(io::read_exr(&exact_path).with_context(|| format!("the exact split of test view {name}"))?);
        let field_path = images_dir.join(format!("{name}.exr"));
        let field = scale(io::read_exr(&field_path).with_context(|| format!("{what} of test view {name}"))?);
        ensure!(
            (exact.width, exact.height) == (field.width, field.height),
            "{} is {}×{} but {} is {}×{}",
            exact_path.display(),
            exact.width,
            exact.height,
            field_path.display(),
            field.width,
            field.height
        );
        views.push((name, metrics::psnr(&field, &exact), metrics::ssim(&field, &exact)));
    }
    ensure!(!views.is_empty(), "{}: no test views to score (a run needs two views or more)", render_dir.display());
    let n = views.len() as f64;
    let scores = ExactScores {
        component: component.to_string(),
        white_level,
        definitions: "PSNR and SSIM as in metrics.json, against the renderer's exact per-bounce split of each \
                      test view (direct_gt.exr: one bounce, indirect_gt.exr: two or more)"
            .into(),
        mean_psnr: views.iter().map(|v| v.1).sum::<f64>() / n,
        mean_ssim: views.iter().map(|v| v.2).sum::<f64>() / n,
        views,
    };
    Ok(scores)
}

/// The 1-minute load average (Linux's /proc/loadavg); None elsewhere.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

/// Bytes of every regular file under `path` (0 when it does not exist).
fn tree_bytes(path: &Path) -> Result<u64> {
    let Ok(meta) = std::fs::symlink_metadata(path) else { return Ok(0) };
    if !meta.is_dir() {
        return Ok(if meta.is_file() { meta.len() } else { 0 });
    }
    let mut total = 0;
    for entry in std::fs::read_dir(path).with_context(|| format!("listing {}", path.display()))? {
        total += tree_bytes(&entry.with_context(|| format!("listing {}", path.display()))?.path())?;
    }
    Ok(total)
}

/// Disk use per stage, the render's cubes against their dense size, and the run's total.
fn disk_use(out: &Path, render_dir: &Path) -> Result<Vec<DiskUse>> {
    let render = crate::transient::layout::RenderDir::open(render_dir)?;
    let (mut cubes, mut dense) = (0u64, 0u64);
    for view in &render.views {
        let dir = render.view_dir(view);
        let path = crate::cubes::view_cube(&dir, &view.name)?;
        cubes += std::fs::metadata(&path).with_context(|| format!("reading {}", path.display()))?.len();
        let (h, w, t) = render.dims();
        dense += io::npy_header(&[h, w, t]).len() as u64 + (h * w * t * 4) as u64;
    }
    let stage = |stage: &str, path: &str| -> Result<DiskUse> {
        Ok(DiskUse {
            stage: stage.into(),
            path: path.into(),
            bytes: tree_bytes(&out.join(path))?,
            cube_bytes: None,
            dense_cube_bytes: None,
        })
    };
    let mut rows = vec![
        DiskUse { cube_bytes: Some(cubes), dense_cube_bytes: Some(dense), ..stage("render", "render")? },
        stage("separate", "separate")?,
        stage("paper's method", "paper")?,
        stage("datasets", "datasets")?,
        stage("train", "models")?,
        stage("eval", "eval")?,
        stage("mesh", "mesh_direct.ply")?,
        stage("mesh (time-resolved)", "mesh_transient.ply")?,
        stage("report", "figures")?,
    ];
    // The time-resolved field's mesh is listed only when that field was trained.
    rows.retain(|r| r.path != "mesh_transient.ply" || out.join(&r.path).exists());
    let total = tree_bytes(out)?;
    rows.push(DiskUse {
        stage: "total".into(),
        path: ".".into(),
        bytes: total,
        cube_bytes: None,
        dense_cube_bytes: None,
    });
    for r in &rows {
        log(format!("disk: {} ({}) {:.1} MB", r.stage, r.path, r.bytes as f64 / 1e6));
    }
    Ok(rows)
}

fn read_white_level(transforms: &Path) -> Result<f32> {
    let text = std::fs::read_to_string(transforms).with_context(|| format!("reading {}", transforms.display()))?;
    let json: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", transforms.display()))?;
    json["white_level"].as_f64().map(|w| w as f32).with_context(|| format!("{}: no white_level", transforms.display()))
}

fn log(line: String) {
    eprintln!("run: {line}");
}

fn timing(outcome: &super::stage::StageOutcome) -> StageTiming {
    let r = &outcome.record;
    if outcome.skipped {
        log(format!("{}: unchanged, skipped", r.name));
    } else {
        log(format!("{}: done in {:.1} s ({:.1} CPU s)", r.name, r.seconds, r.cpu_seconds.unwrap_or(f64::NAN)));
    }
    StageTiming { name: r.name.clone(), seconds: r.seconds, cpu_seconds: r.cpu_seconds, skipped: outcome.skipped }
}

/// The views of the run: the input's own cameras if it brought some, else a ring fitted to the
/// object's bounding box (`sweep --fit`).
pub fn place_cameras(
    input: &Input,
    (lo, hi): (glam::Vec3, glam::Vec3),
    preset: &Preset,
    seed: u64,
) -> Result<Vec<Camera>> {
    if input.cameras.len() >= 2 {
        return Ok(input.cameras.clone());
    }
    let (lo, hi) = (lo.as_dvec3(), hi.as_dvec3());
    let center = 0.5 * (lo + hi);
    let half_diagonal = 0.5 * (hi - lo).length();
    let distance = sweep::fit_distance(half_diagonal, preset.fov_deg, preset.width, preset.height, preset.margin);
    let cameras = sweep::sweep(&sweep::Options {
        count: preset.views,
        center,
        radii: DVec3::splat(distance),
        pattern: Pattern::Ring,
        start_deg: 0.0,
        end_deg: 360.0,
        elevation_deg: Some(preset.elevation_deg),
        elevation_end_deg: None,
        up: input.up,
        fov_x_deg: preset.fov_deg,
        width: preset.width,
        height: preset.height,
        seed,
        prefix: "view".into(),
    })?;
    Ok(cameras)
}

pub fn object_bounds(input: &Input, scene: &scene::Scene) -> Result<(glam::Vec3, glam::Vec3)> {
    if input.object.is_empty() {
        return Ok(scene.bounds());
    }
    let mut lo = glam::Vec3::splat(f32::INFINITY);
    let mut hi = glam::Vec3::splat(f32::NEG_INFINITY);
    for name in &input.object {
        let mesh = scene.mesh(name).with_context(|| {
            let names: Vec<&str> = scene.meshes.iter().map(|m| m.name.as_str()).collect();
            format!(
                "{}: no shape named {name:?} to fit the cameras to (shapes: {})",
                input.scene_path.display(),
                names.join(", ")
            )
        })?;
        let (a, b) = mesh.bounds();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    Ok((lo, hi))
}

fn separation_row(method: &Method, mean: &Value) -> Option<SeparationRow> {
    let get = |k: &str| mean.get(k).and_then(Value::as_f64);
    Some(SeparationRow {
        method: method.name().to_string(),
        direct_psnr: get("direct_psnr")?,
        indirect_psnr: get("indirect_psnr")?,
        direct_ssim: get("direct_ssim")?,
        indirect_ssim: get("indirect_ssim")?,
        seconds: get("seconds").unwrap_or(0.0),
    })
}

/// The steady fields' box padding, a fraction of its largest side. Measured on toy_loader's
/// direct dataset of a default run (78 s of training, the 100 test views against the exact
/// split; against the separated images): 35.34 dB (37.23) with 1 %, 34.07 (35.06) with the 5 %
/// the time-resolved field takes
/// (`nerf::transient::data::BOX_PAD`): the floor makes the box 8 units wide, and 5 % of it
/// is a coarser grid everywhere for no surface that needs the room.
const STEADY_BOX_PAD: f64 = 0.01;

/// The region the radiance fields reconstruct (the datasets' `aabb`): the scene's geometry, but
/// no farther from the object's centre than the farthest camera, beyond which nothing is seen
/// up close ([`nerf::dataset::reconstruction_region`]).
fn reconstruction_box(scene: &scene::Scene, (lo, hi): (glam::Vec3, glam::Vec3), cameras: &[Camera]) -> [[f64; 3]; 2] {
    let centre = 0.5 * (lo + hi).as_dvec3();
    let reach = cameras.iter().map(|c| (c.origin() - centre).length()).fold(0.0, f64::max);
    let (scene_lo, scene_hi) = scene.bounds();
    nerf::dataset::reconstruction_region(
        (scene_lo.as_dvec3(), scene_hi.as_dvec3()),
        (centre - DVec3::splat(reach), centre + DVec3::splat(reach)),
        STEADY_BOX_PAD,
    )
}

/// The white level of a component's dataset: the 99.5th percentile of its training images'
/// pixel values, so that a few fireflies do not darken the whole dataset (values above it are
/// clipped in PSNR/SSIM, DESIGN.md). A component that is black everywhere gets 1.
fn white_level(images: &[Image]) -> f32 {
    let values: Vec<f32> = images.iter().flat_map(|i| i.data.iter().copied()).filter(|v| *v > 0.0).collect();
    let q = io::quantile(&values, 0.995);
    if q > 0.0 && q.is_finite() {
        q
    } else {
        1.0
    }
}

/// Writes one component's dataset (`aabb`: the region to reconstruct, when known): EXR images and
/// instant-ngp transforms (which keep per-frame intrinsics) with a top-level `white_level`. Returns
/// the white level.
pub fn write_dataset(
    cameras: &[Camera],
    separate_dir: &Path,
    component: &str,
    aabb: Option<[[f64; 3]; 2]>,
    dir: &Path,
) -> Result<f32> {
    let count = cameras.len();
    let mut images = Vec::with_capacity(count);
    for i in 0..count {
        let path = separate_dir.join(render::view_dir_name(i, count)).join(format!("{component}.exr"));
        images.push(io::read_exr(&path)?.to_rgb());
    }
    let train: Vec<usize> = (0..count).step_by(2).collect();
    let white = white_level(&train.iter().map(|&i| images[i].clone()).collect::<Vec<_>>());
    for (split, parity) in [("train", 0), ("test", 1)] {
        let indices: Vec<usize> = (parity..count).step_by(2).collect();
        let split_cameras: Vec<Camera> = indices.iter().map(|&i| cameras[i].clone()).collect();
        let mut json = nerf_format::to_json(Flavor::InstantNgp, &split_cameras, split)?;
        for (frame, &i) in json["frames"].as_array_mut().expect("frames").iter_mut().zip(&indices) {
            let name = nerf_format::frame_name(&cameras[i].name);
            frame["file_path"] = json!(format!("./{split}/{name}.exr"));
            io::write_exr(&dir.join(split).join(format!("{name}.exr")), &images[i])?;
        }
        json["white_level"] = json!(white);
        if let Some(aabb) = aabb {
            json["aabb"] = json!(aabb);
        }
        json["component"] = json!(component);
        io::write_json_atomic(&dir.join(format!("transforms_{split}.json")), &json)?;
    }
    Ok(white)
}

/// The box meshes are scored in (`mesh_score::object_region`, as `mesh --score` does).
fn scoring_region((lo, hi): (glam::Vec3, glam::Vec3)) -> [[f64; 3]; 2] {
    let (lo, hi) = mesh_score::object_region(lo.as_dvec3(), hi.as_dvec3());
    [lo.to_array(), hi.to_array()]
}

/// What scoring a mesh against the scene needs (the same for every field's mesh).
struct MeshScoring<'a> {
    /// The scene's triangles, world space.
    reference: &'a [mesh_score::Triangle],
    scene_path: &'a Path,
    scene_key: &'a str,
    object: &'a [String],
    defines: &'a [(String, String)],
    /// The region both surfaces are clipped to ([`scoring_region`]).
    region: [[f64; 3]; 2],
    object_diagonal: f64,
    seed: u64,
}

impl MeshScoring<'_> {
    fn options(&self) -> ScoreOptions {
        ScoreOptions {
            points: mesh_score::DEFAULT_POINTS,
            seed: self.seed,
            threshold: mesh_score::DEFAULT_THRESHOLD_OF_DIAGONAL * self.object_diagonal,
        }
    }

    /// The stage `name`: marching cubes on the density of the model at `model_path` (steady or
    /// time-resolved) into `DIR/mesh_<label>.ply`, scored against the scene.
    fn mesh_stage(
        &self,
        stages: &Stages,
        name: &str,
        model_path: &Path,
        field: &str,
        out: &Path,
        resolution: u32,
        commands: &mut Vec<String>,
    ) -> Result<(MeshRow, super::stage::StageOutcome)> {
        let file =
            if field == FIELD_TRANSIENT { "mesh_transient.ply".to_string() } else { format!("mesh_{field}.ply") };
        let mesh_path = out.join(&file);
        let options = self.options();
        let key = json!({
            "model": fingerprint_files(&[model_path.to_path_buf()])?,
            "resolution": resolution,
            "scene": self.scene_key,
            "region": self.region,
            // The lattice spans the region's cube (before, the whole scene box).
            "lattice": "region",
            "score": options,
        });
        let outcome = stages.run(name, key, || {
            let mesh = nerf::mesh::extract_model(model_path, resolution as usize, Some(self.region), None)?;
            nerf::mesh::write(&mesh_path, &mesh.0)?;
            let [lo, hi] = self.region.map(DVec3::from);
            let score =
                mesh_score::score(&mesh_score::mesh_triangles(&mesh.0), self.reference, Some((lo, hi)), &options)
                    .with_context(|| {
                        format!("scoring {} against {}", mesh_path.display(), self.scene_path.display())
                    })?;
            Ok(json!({
                "vertices": mesh.0.vertices.len(),
                "triangles": mesh.0.triangles.len(),
                "threshold": mesh.1,
                "threshold_rule": mesh.2,
                "score": score,
            }))
        })?;
        let score: mesh_score::MeshScore = serde_json::from_value(outcome.record.summary["score"].clone())
            .with_context(|| format!("{name}: the stage record holds no mesh score"))?;
        let mut command = format!(
            "scene2nerf mesh {} -o {} --resolution {resolution} --score {} --region {} --seed {}",
            model_path.display(),
            mesh_path.display(),
            shell_word(&self.scene_path.display().to_string()),
            self.region.iter().flatten().map(|v| v.to_string()).collect::<Vec<_>>().join(","),
            self.seed
        );
        if !self.object.is_empty() {
            command.push_str(&format!(" --object {}", shell_word(&self.object.join(","))));
        }
        for (n, v) in self.defines {
            command.push_str(&format!(" -D {}", shell_word(&format!("{n}={v}"))));
        }
        commands.push(command);
        let row = MeshRow {
            field: field.to_string(),
            file,
            triangles: outcome.record.summary["triangles"].as_u64().unwrap_or(0) as usize,
            chamfer: score.chamfer,
            precision: score.precision,
            recall: score.recall,
            f_score: score.f_score,
            threshold: score.threshold,
            object_diagonal: self.object_diagonal,
            points: score.points,
        };
        log(format!("mesh ({field}): Chamfer {:?}, F-score {:.3}", row.chamfer, row.f_score));
        Ok((row, outcome))
    }
}

/// What the time-resolved field's stages share.
struct TransientContext<'a> {
    stages: &'a Stages,
    options: &'a RunOptions,
    cameras: &'a [Camera],
    render_dir: &'a Path,
    out: &'a Path,
    /// The datasets' white levels (direct, indirect), which its images are scored divided by.
    white_levels: [f32; 2],
}

/// What the time-resolved field's stages measured.
struct TransientResult {
    model_path: PathBuf,
    components: Vec<ComponentRow>,
    row: TransientRow,
}

impl TransientContext<'_> {
    /// Trains the time-resolved field on the render's even views and scores it on the odd ones.
    fn run(
        &self,
        render_key: &str,
        timings: &mut Vec<StageTiming>,
        commands: &mut Vec<String>,
    ) -> Result<TransientResult> {
        let (options, render_dir) = (self.options, self.render_dir);
        let model_path = self.out.join("models").join("transient.tmodel");
        let (steps, seconds) = options.preset.training.transient_limits();
        let split = tfield::data::Split::default();
        let key = json!({
            "render": render_key,
            "steps": steps,
            "seconds": seconds,
            "seed": options.seed,
            "holdout_every": split.holdout_every,
        });
        let outcome = self.stages.run("train-transient", key, || {
            let data = tfield::data::RenderData::open(render_dir, split)?;
            let model_config = tfield::trainer::config_for(&data, Default::default(), TRANSIENT_IMAGE_WEIGHT);
            let config = tfield::trainer::with_defaults(training_config(steps, seconds, options.seed), &data);
            let summary = tfield::trainer::train(&data, &model_path, model_config, config, options.progress)?;
            Ok(json!({"steps": summary.state.step, "seconds": summary.state.seconds, "white_level": summary.white_level}))
        })?;
        timings.push(timing(&outcome));
        let trained = outcome.record.summary.clone();
        let limit = limit_flag(steps, seconds);
        commands.push(format!(
            "scene2nerf train {} --transient -o {} {limit} --holdout-every {} --image-weight {TRANSIENT_IMAGE_WEIGHT} \
             --seed {}",
            render_dir.display(),
            model_path.display(),
            split.holdout_every,
            options.seed
        ));

        // The histogram metrics (`eval` on the model), and the direct and indirect images of the
        // same renders written beside them, scored as the per-component fields' are.
        let eval_dir = self.out.join("eval").join("transient");
        let key = json!({"model": outcome.record.fingerprint, "white_levels": self.white_levels});
        let cameras = self.cameras;
        let outcome = self.stages.run("eval-transient", key, || {
            let m = tfield::evaluate::evaluate_with(&model_path, render_dir, &eval_dir, split, |view, r, white| {
                let camera = cameras.get(view.index).with_context(|| format!("view {}: no such camera", view.name))?;
                let name = nerf_format::frame_name(&camera.name);
                for (component, values) in [("direct", &r.direct_image), ("indirect", &r.indirect_image)] {
                    let data = values.iter().map(|v| v * white).collect();
                    let image = Image { width: r.width, height: r.height, channels: 1, data };
                    io::write_exr(&eval_dir.join(component).join(format!("{name}.exr")), &image)?;
                }
                Ok(())
            })?;
            let mut exact = serde_json::Map::new();
            for (component, white) in COMPONENTS.into_iter().zip(self.white_levels) {
                let scores = score_against_exact(&eval_dir.join(component), render_dir, cameras, component, white)?;
                exact.insert(component.into(), json!({"psnr": scores.mean_psnr, "ssim": scores.mean_ssim}));
            }
            Ok(json!({"histograms": m.mean, "exact": exact, "views": m.views.len()}))
        })?;
        timings.push(timing(&outcome));
        commands.push(format!(
            "scene2nerf eval {} {} -o {}",
            model_path.display(),
            render_dir.display(),
            eval_dir.display()
        ));
        let e = &outcome.record.summary;
        let number = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
        let views = e["views"].as_u64().unwrap_or(0) as usize;
        let (train_seconds, train_steps) = (number(&trained["seconds"]), trained["steps"].as_u64().unwrap_or(0));
        let components = COMPONENTS
            .into_iter()
            .map(|component| ComponentRow {
                field: FIELD_TRANSIENT.into(),
                component: component.into(),
                method: NO_SEPARATION.into(),
                psnr_exact: number(&e["exact"][component]["psnr"]),
                ssim_exact: number(&e["exact"][component]["ssim"]),
                psnr_separated: None,
                separated_psnr_exact: None,
                ssim_separated: None,
                test_views: views,
                train_seconds,
                train_steps,
            })
            .collect();
        let h = &e["histograms"];
        let row = TransientRow {
            median_correlation: number(&h["median_correlation"]),
            relative_l1: number(&h["relative_l1"]),
            log_psnr: number(&h["log_psnr"]),
            arrival_error_bins: number(&h["arrival_error_bins"]),
            test_views: views,
            train_seconds,
            train_steps,
        };
        Ok(TransientResult { model_path, components, row })
    }
}

/// The time-resolved field's weight of the time-integrated image in its loss: `train
/// --transient`'s default, given on the printed command so that it reproduces the stage.
const TRANSIENT_IMAGE_WEIGHT: f32 = 1.0;

/// The pixel of a test view whose transient the report shows: among the pixels whose centre ray
/// first meets the object (a surface with one of the object's materials, inside its box), the
/// one with the median exact direct light, a typical lit pixel of the object rather than its
/// brightest highlight; the view's brightest direct pixel when no ray meets the object.
fn figure_pixel(
    scene: &scene::Scene,
    input: &Input,
    (lo, hi): (glam::Vec3, glam::Vec3),
    camera: &Camera,
    view_dir: &Path,
) -> Result<(usize, usize)> {
    let direct = io::read_exr(&view_dir.join("direct_gt.exr"))?;
    let accel = render::accel::Accel::build(scene)?;
    let materials: Vec<u32> = scene
        .meshes
        .iter()
        .filter(|m| input.object.is_empty() || input.object.contains(&m.name))
        .map(|m| m.material as u32)
        .collect();
    let pad = 1e-4 * (hi - lo).length();
    let mut on_object = Vec::new();
    let mut brightest = ((0, 0), f32::MIN);
    for y in 0..direct.height {
        for x in 0..direct.width {
            let value = direct.pixel(y, x)[0];
            if !value.is_finite() {
                continue;
            }
            if value > brightest.1 {
                brightest = ((y, x), value);
            }
            let (o, d) = nerf::dataset::pixel_ray(camera, y as u32, x as u32);
            let hit = accel.intersect(glam::Vec3::from(o), glam::Vec3::from(d), 0.0, f32::INFINITY);
            let inside = |p: glam::Vec3| p.cmpge(lo - pad).all() && p.cmple(hi + pad).all();
            if hit.is_some_and(|h| materials.contains(&h.material) && inside(h.position)) && value > 0.0 {
                on_object.push(((y, x), value));
            }
        }
    }
    if on_object.is_empty() {
        return Ok(brightest.0);
    }
    on_object.sort_by(|a, b| a.1.total_cmp(&b.1));
    Ok(on_object[on_object.len() / 2].0)
}

/// One held-out pixel's transient: the render's histogram, the time-resolved field's (what the
/// sensor records) and its direct and indirect parts, in the render's units against OPL.
fn transient_pixel_figure(
    model_path: &Path,
    render_dir: &Path,
    view: usize,
    camera: &Camera,
    (row, col): (usize, usize),
    (start_opl, bin_width_opl): (f64, f64),
) -> Result<super::report::Figure> {
    let (model, _) = tfield::checkpoint::load(model_path)?;
    let render = crate::transient::layout::RenderDir::open(render_dir)?;
    let entry = render.views.iter().find(|v| v.index == view).context("the figure's view is not in render.json")?;
    let cube =
        crate::cubes::CubeReader::open(&crate::cubes::view_cube(&render.view_dir(entry), &entry.name)?, &entry.name)?;
    let truth = cube.pixel(row, col)?;
    let (rays, _) = model.render_pixels(&model.pixel_rays(camera, row as u32, col as u32));
    let white = model.white_level;
    let scale = |v: &[f32]| v.iter().map(|x| x * white).collect::<Vec<f32>>();
    let r = &rays[0];
    Ok(figures::transient_pixel_figure(
        &entry.name,
        (row, col),
        [&truth, &scale(&r.measured), &scale(&r.direct), &scale(&r.indirect)],
        (start_opl, bin_width_opl),
    ))
}

//! Every separation method on every reference scene, clean and through the SPAD model: PSNR and
//! SSIM of the direct and indirect images against the renderer's exact split, and the time a
//! view. Run: `cargo bench --bench separate`.
//!
//! Scenes: the Mitsuba references (fixtures/mitsuba/{plane,corner}: transient_all, exact direct
//! = Σ_t transient_direct) and the bundled scenes (toy_loader, suzanne_floor, bunny, teapot),
//! rendered here like `run --quick` renders them (48 × 48, 256 spp, 3 bounces, bin width 0.08 of
//! the object's half-diagonal) on a ring of `SCENE2NERF_BENCH_VIEWS` views (default 4).
//! `SCENE2NERF_BENCH_SCENES` adds scenes (comma-separated paths or bundled names), e.g. ones no
//! method was developed on, or render folders (a folder with a render.json), used as they are:
//! a scene with its own sensor, as `scene2nerf render scene.xml -o DIR` renders it (the scenes in
//! benches/scenes/ are such, README "Separation"). Renders are kept in target/bench-separate/
//! between runs.
//!
//! SPAD inputs go through `spad` exactly as the CLI does (10⁴ and 10³ signal photons a pixel,
//! 50 ps jitter, 1 kHz dark counts, the laser period set to the time window), and `separate`
//! reads them with the sensor's noise model and jitter. Everything goes through
//! `transient::batch`, the code `separate --compare` runs. Timings on a shared machine are
//! pessimistic; the table says the load.

use std::fs;
use std::path::{Path, PathBuf};

use glam::DVec3;
use serde_json::{json, Value};

use scene2nerf::converters::sweep::{self, Pattern};
use scene2nerf::io::{self, Image};
use scene2nerf::pipeline::input;
use scene2nerf::render::{self, Depth, RenderOptions, WindowSpec};
use scene2nerf::scene;
use scene2nerf::transient::batch::{self, CompareRow};
use scene2nerf::transient::footprint::Footprint;
use scene2nerf::transient::gmm::Mixture;
use scene2nerf::transient::layout::RenderDir;
use scene2nerf::transient::separation::{Detector, Method};
use scene2nerf::transient::spad::SpadOptions;
use scene2nerf::transient::SPEED_OF_LIGHT_M_PER_S;

/// A render folder of the Mitsuba reference `scene` (one view, with the exact split).
fn mitsuba_render(root: &Path, scene: &str) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba").join(scene);
    let meta: Value = serde_json::from_str(&fs::read_to_string(src.join("meta.json")).unwrap()).unwrap();
    let all = io::read_npy(&src.join("transient_all.npy")).unwrap();
    let direct = io::read_npy(&src.join("transient_direct.npy")).unwrap();
    let (h, w, t) = (all.shape[0], all.shape[1], all.shape[2]);
    let sums = |a: &[f32]| -> Vec<f32> {
        a.chunks_exact(t).map(|c| c.iter().map(|&v| v as f64).sum::<f64>() as f32).collect()
    };
    let d = sums(&direct.data);
    let i: Vec<f32> = sums(&all.data).iter().zip(&d).map(|(a, d)| a - d).collect();
    let dir = root.join(format!("mitsuba_{scene}"));
    let vd = dir.join("view_0000");
    fs::create_dir_all(&vd).unwrap();
    fs::copy(src.join("transient_all.npy"), vd.join("transient.npy")).unwrap();
    io::write_exr(&vd.join("direct_gt.exr"), &Image { width: w, height: h, channels: 1, data: d }).unwrap();
    io::write_exr(&vd.join("indirect_gt.exr"), &Image { width: w, height: h, channels: 1, data: i }).unwrap();
    fs::write(vd.join("view.json"), json!({"index": 0, "seconds": 1.0}).to_string()).unwrap();
    let film = &meta["film"];
    let render = json!({
        "width": w, "height": h, "temporal_bins": t,
        "start_opl": film["start_opl"], "bin_width_opl": film["bin_width_opl"],
        "views": [{"index": 0, "name": "view_0000", "dir": "view_0000",
                   "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}],
    });
    fs::write(dir.join("render.json"), serde_json::to_string_pretty(&render).unwrap()).unwrap();
    dir
}

/// Renders `name` (a bundled scene or a scene file) as `run --quick` does, on `views` views.
fn scene_render(root: &Path, name: &str, views: usize) -> PathBuf {
    let label = Path::new(name).file_stem().map_or(name.to_string(), |s| s.to_string_lossy().into_owned());
    let work = root.join(format!("scene_{label}_{views}"));
    let dir = work.join("render");
    if RenderDir::open(&dir).is_ok_and(|r| r.check_views().is_ok()) {
        return dir;
    }
    let input = input::resolve(Some(name), &work, None).unwrap();
    let mut scene = scene::load(&input.scene_path, &[]).unwrap();
    scene.sensors.clear();
    let (mut lo, mut hi) = scene.bounds();
    if !input.object.is_empty() {
        (lo, hi) = (glam::Vec3::INFINITY, glam::Vec3::NEG_INFINITY);
        for o in &input.object {
            let (a, b) = scene.mesh(o).unwrap().bounds();
            (lo, hi) = (lo.min(a), hi.max(b));
        }
    }
    let (lo, hi) = (lo.as_dvec3(), hi.as_dvec3());
    let half_diagonal = 0.5 * (hi - lo).length();
    let (width, height, fov) = (48, 48, 40.0);
    let cameras = sweep::sweep(&sweep::Options {
        count: views,
        center: 0.5 * (lo + hi),
        radii: DVec3::splat(sweep::fit_distance(half_diagonal, fov, width, height, 1.1)),
        pattern: Pattern::Ring,
        elevation_deg: Some(30.0),
        up: input.up,
        fov_x_deg: fov,
        width,
        height,
        ..sweep::Options::default()
    })
    .unwrap();
    let options = RenderOptions {
        spp: 256,
        depth: Some(Depth::Bounces(3)),
        window: WindowSpec { bin_width_opl: Some(0.08 * half_diagonal), ..Default::default() },
        progress: false,
        ..RenderOptions::default()
    };
    render::render(&scene, &cameras, &options, &dir).unwrap();
    dir
}

/// The methods with the settings `separate` gives them for this input (the SPAD's jitter and
/// detection smoothing come from render.json, as in `cli/separate.rs`).
fn methods(render: &Path) -> Vec<Method> {
    let r = RenderDir::open(render).unwrap();
    let sigma_bins = r.sensor.map(|s| s.jitter_opl / r.bin_width_opl);
    let detector =
        Detector { smooth_bins: sigma_bins.map_or(0, |s| (s.round() as usize).max(1)), ..Detector::default() };
    let jitter_bins = sigma_bins.unwrap_or(0.0);
    vec![
        Method::PAPER,
        Method::FirstReturn(detector),
        Method::SpatialWindow { detector, radius: Method::SPATIAL_RADIUS },
        Method::Footprint(Footprint { detector, jitter_bins }),
        Method::FootprintNeighbours(Footprint { detector, jitter_bins }),
        Method::GaussianMixture(Mixture { jitter_bins, ..Mixture::default() }),
    ]
}

/// `render` through the SPAD model at `photons` a pixel.
fn spad(render: &Path, out: &Path, photons: f64) -> PathBuf {
    let r = RenderDir::open(render).unwrap();
    let window_s = r.temporal_bins as f64 * r.bin_width_opl / SPEED_OF_LIGHT_M_PER_S;
    let options = SpadOptions {
        photons,
        jitter_ps: 50.0,
        dark_rate_hz: 1e3,
        rep_rate_hz: (0.999 / window_s).min(10e6),
        seed: 1,
        ..SpadOptions::default()
    };
    if !out.join("spad.json").is_file() {
        batch::spad_render(render, out, &options, false).unwrap();
    }
    out.to_path_buf()
}

fn print_rows(scene: &str, input: &str, rows: &[CompareRow], views: usize) {
    let f = |v: Option<f64>, d: usize| v.map_or("inf".to_string(), |x| format!("{x:.d$}"));
    for r in rows {
        println!(
            "{:<14} {:<10} {:<20} {:>8} {:>8} {:>8} {:>8} {:>9.2}",
            scene,
            input,
            r.method,
            f(r.mean.direct_psnr, 2),
            f(r.mean.indirect_psnr, 2),
            f(r.mean.direct_ssim, 4),
            f(r.mean.indirect_ssim, 4),
            1e3 * r.seconds_total / views as f64
        );
    }
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-separate");
    fs::create_dir_all(&root).unwrap();
    let views: usize = std::env::var("SCENE2NERF_BENCH_VIEWS").ok().and_then(|v| v.parse().ok()).unwrap_or(4);
    let load = fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average: {}", load.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    println!(
        "{:<14} {:<10} {:<20} {:>8} {:>8} {:>8} {:>8} {:>9}",
        "scene", "input", "method", "dir dB", "ind dB", "dir SSIM", "ind SSIM", "ms/view"
    );
    let mut scenes: Vec<(String, PathBuf, usize)> =
        ["plane", "corner"].iter().map(|s| (format!("mitsuba/{s}"), mitsuba_render(&root, s), 1)).collect();
    let mut names: Vec<String> = ["toy_loader", "suzanne_floor", "bunny", "teapot"].map(String::from).to_vec();
    if let Ok(extra) = std::env::var("SCENE2NERF_BENCH_SCENES") {
        names.extend(extra.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from));
    }
    for name in names {
        let label = Path::new(&name).file_stem().map_or(name.clone(), |s| s.to_string_lossy().into_owned());
        if Path::new(&name).join("render.json").is_file() {
            let render = RenderDir::open(Path::new(&name)).unwrap();
            scenes.push((label, PathBuf::from(&name), render.views.len()));
        } else {
            scenes.push((label, scene_render(&root, &name, views), views));
        }
    }
    for (label, render, n) in &scenes {
        // A render folder given as it is stays untouched: its SPAD versions go under root.
        let parent = if render.starts_with(&root) { render.parent().unwrap() } else { root.as_path() };
        let base = parent.join(format!("separate_{}", label.replace('/', "_")));
        for (input, dir) in [
            ("clean", render.clone()),
            ("spad 1e4", spad(render, &base.join("spad_1e4"), 1e4)),
            ("spad 1e3", spad(render, &base.join("spad_1e3"), 1e3)),
        ] {
            let out = base.join(format!("compare_{}", input.replace(' ', "_")));
            // A fresh comparison every run: the times are what is measured.
            let _ = fs::remove_dir_all(&out);
            let rows = batch::compare(&dir, &out, &methods(&dir), false, false, false).unwrap();
            print_rows(label, input, &rows, *n);
        }
    }
}

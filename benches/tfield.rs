//! `cargo bench --bench tfield`: the time-resolved field's cost against the steady field's.
//!
//! One training step of each on the same rays: a render folder of the bundled bunny (a ring of
//! 24 views at 64×64, 16 spp, 252 bins of 0.028 OPL from 1.53: the scene's window at the quick
//! preset's bin width for this object, 0.08 × its half-diagonal of 0.35) is rendered with the
//! real renderer; the transient model
//! takes `train --transient`'s settings for it (`transient::trainer::config_for`) and the
//! steady model the same field, march, box and occupancy grid, trained on the cubes' time
//! integrals. Both batches draw from the same random stream (the trainers' stream tags differ
//! by a constant, cancelled here), so they march the same pixels with the same jitter: the
//! bench checks their sample counts are equal. Steps alternate between the two fields, so a
//! change of machine load hits both; it prints the medians of march, forward + backward and
//! Adam and the ratio of whole steps (the contract: at most 2×).
//!
//! Then its numbers on a bundled scene against the separate-then-train pipeline at the same
//! training time: `scene2nerf run --quick` on the bunny with `S2N_TFIELD_VIEWS` views (default
//! 200, what the issue measures on) at 64×64 (64 spp,
//! `S2N_TFIELD_SECONDS` seconds of training for its two fields together, default 120) makes
//! the renders, the separation, the direct and indirect fields and their test-view renders;
//! the transient field trains on the same render folder's even views for the same seconds.
//! On the odd views: the transient field's median per-pixel histogram correlation
//! (`eval`), and each field's direct and indirect images against the renderer's exact split,
//! both sides divided by the pipeline's white level of that component and clipped to [0, 1]
//! (one normalisation for both, so the PSNRs compare).
//!
//! Last, the direct image off the training ring (a plane, see `off_ring`).
//!
//! `S2N_TFIELD_SECTIONS=cost`, `=numbers` or `=offring` runs one section. Wall-clock times on a shared
//! machine are noisy: run it pinned (`taskset -c 0 cargo bench --bench tfield`) and read the
//! ratio, and say the load (`uptime`) beside the numbers.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use scene2nerf::io::{self, Image};
use scene2nerf::metrics;
use scene2nerf::nerf::adam::Adam;
use scene2nerf::nerf::model::Model;
use scene2nerf::nerf::train_loop;
use scene2nerf::nerf::trainer::{self, TrainConfig};
use scene2nerf::nerf::transient::checkpoint;
use scene2nerf::nerf::transient::data::{RenderData, Split};
use scene2nerf::nerf::transient::model::{TransientConfig, TransientModel};
use scene2nerf::nerf::transient::time::HistogramLoss;
use scene2nerf::nerf::transient::trainer as ttrainer;

/// The steady and the transient trainer's random-stream tags (`nerf::trainer::make_batch`,
/// `nerf::transient::trainer::make_batch`): a step's stream is step + tag · 2^32.
const STEADY_TAG: u64 = 0x5A3B << 32;
const TRANSIENT_TAG: u64 = 0x7A3B << 32;

fn scene2nerf(dir: &Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_scene2nerf")).current_dir(dir).args(args).output().expect("spawning");
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn step_cost(dir: &Path) {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/bunny/scene.xml");
    let scene = scene.to_str().expect("a UTF-8 path");
    scene2nerf(
        dir,
        &[
            "sweep",
            "--center",
            "0,0.24,0",
            "--radius",
            "1.6",
            "--count",
            "24",
            "--elevation",
            "30",
            "--up",
            "y",
            "--fov",
            "40",
            "--width",
            "64",
            "--height",
            "64",
            "--to",
            "mitsuba-vec",
            "-o",
            "ring.txt",
        ],
    );
    scene2nerf(
        dir,
        &[
            "render",
            scene,
            "--poses",
            "ring.txt",
            "-o",
            "r",
            "--spp",
            "16",
            "--bins",
            "252",
            "--start",
            "1.53",
            "--bin-width",
            "0.028",
            "--no-error-vs-time",
            "--no-progress",
        ],
    );
    let data = RenderData::open(&dir.join("r"), Split::default()).expect("the render folder");
    // One ray a pixel, so that both fields march the same rays; the default's pixels of several
    // rays are timed after, on their own batches (the same ray count, the samples counted).
    let grouped = ttrainer::config_for(&data, HistogramLoss::default(), 1.0);
    let config = TransientConfig { rays_per_pixel: 1, ..grouped.clone() };
    let (cubes, white) = data.training_cubes().expect("the cubes");
    let mut pixels = TransientModel::new(grouped.clone(), 0, white);
    let transient = TransientModel::new(config.clone(), 0, white);
    pixels.occupancy = transient.occupancy.clone();
    let mut steady = Model::new(config.base.clone(), 0, 1.0, true);
    steady.occupancy = transient.occupancy.clone();
    let mut transient = transient;
    // The steady dataset: the same training views, each pixel its histogram's sum.
    let mut cams = data.camera_dataset();
    for (view, cube) in cams.views.iter_mut().zip(&cubes) {
        view.pixels = (0..cube.pixels()).map(|p| [cube.histogram(p).iter().sum::<f32>(); 3]).collect();
    }
    let (starts, total) = train_loop::view_starts(cams.views.iter().map(|v| v.pixels.len()));
    let train_cameras: Vec<_> = data.train.iter().map(|&i| data.cameras[i].clone()).collect();
    let sources = ttrainer::Sources {
        cameras: &train_cameras,
        cubes: &cubes,
        view_start: &starts,
        total_pixels: total,
        prior: &[],
    };
    let target = TrainConfig::default().target_samples;
    let probe = trainer::make_batch(&steady, &cams, &starts, total, 4096, 0, 0, None);
    let rays = ((4096.0 * target as f64 / probe.n_samples().max(1) as f64) as usize).max(64);
    let adam_cfg = TrainConfig::default().adam;
    let (mut adam_s, mut adam_t) = (Adam::new(steady.field.n_params), Adam::new(transient.field.n_params));
    let (mut grads_s, mut grads_t) = (vec![0.0f32; steady.field.n_params], vec![0.0f32; transient.field.n_params]);
    let (mut scratch_s, mut scratch_t) = (trainer::StepScratch::default(), ttrainer::StepScratch::default());
    let mut times: [[Vec<f64>; 3]; 3] = Default::default();
    let mut samples = 0;
    let mut grouped_samples = 0;
    let (mut adam_g, mut grads_g, mut scratch_g) =
        (Adam::new(pixels.field.n_params), vec![0.0f32; pixels.field.n_params], ttrainer::StepScratch::default());
    for step in 0..12u64 {
        let s_stream = step;
        let t_stream = step.wrapping_add(STEADY_TAG).wrapping_sub(TRANSIENT_TAG);
        let t0 = Instant::now();
        let sb = trainer::make_batch(&steady, &cams, &starts, total, rays, s_stream, 0, None);
        let t1 = Instant::now();
        trainer::forward_backward(&steady, &sb, &mut grads_s, &mut scratch_s);
        let t2 = Instant::now();
        adam_s.step(&adam_cfg, 1e-2, &mut steady.params, &mut grads_s, steady.field.density_offset);
        let t3 = Instant::now();
        let tb = ttrainer::make_batch(&transient, &sources, rays, t_stream, 0, None);
        let t4 = Instant::now();
        ttrainer::forward_backward(&transient, &tb, 0.0, &mut grads_t, &mut scratch_t);
        let t5 = Instant::now();
        adam_t.step(&adam_cfg, 1e-2, &mut transient.params, &mut grads_t, transient.field.density_offset);
        let t6 = Instant::now();
        let gb = ttrainer::make_batch(&pixels, &sources, rays, t_stream, 0, None);
        let t7 = Instant::now();
        ttrainer::forward_backward(&pixels, &gb, 0.0, &mut grads_g, &mut scratch_g);
        let t8 = Instant::now();
        adam_g.step(&adam_cfg, 1e-2, &mut pixels.params, &mut grads_g, pixels.field.density_offset);
        let t9 = Instant::now();
        assert_eq!(sb.n_samples(), tb.n_samples(), "the two batches must march the same rays");
        samples = sb.n_samples();
        grouped_samples += gb.n_samples();
        // The first step of each warms caches and allocates the scratch buffers.
        if step > 1 {
            for (k, d) in [t1 - t0, t2 - t1, t3 - t2].into_iter().enumerate() {
                times[0][k].push(d.as_secs_f64());
            }
            for (k, d) in [t4 - t3, t5 - t4, t6 - t5].into_iter().enumerate() {
                times[1][k].push(d.as_secs_f64());
            }
            // Per sample of its own batch, scaled to the shared batch's samples.
            let scale = samples as f64 / gb.n_samples().max(1) as f64;
            for (k, d) in [t7 - t6, t8 - t7, t9 - t8].into_iter().enumerate() {
                times[2][k].push(d.as_secs_f64() * scale);
            }
        }
    }
    let bins = config.time.axis.bins;
    println!(
        "## one training step, steady vs transient ({} threads): {rays} rays, {samples} samples, {bins} bins, {} \
         indirect kernels",
        rayon::current_num_threads(),
        config.time.basis.len()
    );
    println!("| field | march ms | forward+backward ms | Adam ms | step ms | ns/sample |");
    println!("|---|---|---|---|---|---|");
    let mut step_ms = [0.0; 3];
    let grouped_name = format!("transient, {} rays a pixel (per sample of its own batch)", grouped.rays_per_pixel);
    for (f, name) in ["steady", "transient, one ray a pixel", grouped_name.as_str()].iter().enumerate() {
        let [m, fb, a] = [0, 1, 2].map(|k| median(times[f][k].clone()) * 1e3);
        step_ms[f] = m + fb + a;
        println!(
            "| {name} | {m:.1} | {fb:.1} | {a:.1} | {:.1} | {:.0} |",
            step_ms[f],
            step_ms[f] * 1e6 / samples.max(1) as f64
        );
    }
    println!(
        "transient / steady step: {:.2}× with one ray a pixel, {:.2}× with {} ({} samples a step on average; contract: \
         ≤ 2×)",
        step_ms[1] / step_ms[0],
        step_ms[2] / step_ms[0],
        grouped.rays_per_pixel,
        grouped_samples / 12
    );
}

/// PSNR of `field` against `exact`, both divided by `white` and clipped to [0, 1] (RGB).
fn psnr_at(field: &Image, exact: &Image, white: f32) -> f64 {
    let scale = |image: &Image| {
        let mut image = image.to_rgb();
        image.data.iter_mut().for_each(|v| *v /= white);
        image
    };
    metrics::psnr(&scale(field), &scale(exact))
}

fn numbers(dir: &Path) {
    let seconds: f64 = std::env::var("S2N_TFIELD_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(120.0);
    let secs = format!("{seconds}");
    let views: usize = std::env::var("S2N_TFIELD_VIEWS").ok().and_then(|s| s.parse().ok()).unwrap_or(200);
    let n_views = format!("{views}");
    let tick = Instant::now();
    scene2nerf(
        dir,
        &[
            "run",
            "bunny",
            "--quick",
            "-o",
            "run",
            "--views",
            &n_views,
            "--width",
            "64",
            "--height",
            "64",
            "--spp",
            "64",
            "--train-seconds",
            &secs,
            "--quiet",
        ],
    );
    let run_s = tick.elapsed().as_secs_f64();
    let tick = Instant::now();
    scene2nerf(dir, &["train", "run/render", "--transient", "-o", "t.model", "--time-budget", &secs, "--quiet"]);
    let train_s = tick.elapsed().as_secs_f64();
    scene2nerf(dir, &["eval", "t.model", "run/render", "-o", "t_eval"]);
    let eval: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("t_eval/metrics.json")).expect("metrics"))
            .expect("json");
    let (model, _) = checkpoint::load(&dir.join("t.model")).expect("the transient model");
    let data = RenderData::open(&dir.join("run/render"), Split::default()).expect("the render folder");
    let white_of = |c: &str| -> f32 {
        let path = dir.join(format!("run/eval/{c}/exact.json"));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("exact.json")).unwrap();
        v["white_level"].as_f64().expect("a white level") as f32
    };
    let whites = [white_of("direct"), white_of("indirect")];
    let pipeline_own = |c: &str| -> f64 {
        let path = dir.join(format!("run/eval/{c}/exact.json"));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("exact.json")).unwrap();
        v["mean_psnr"].as_f64().expect("a mean PSNR")
    };
    // Per component: (transient field, pipeline field) PSNR sums over the test views.
    let mut sums = [[0.0f64; 2]; 2];
    for &i in &data.test {
        let view = &data.render.views[i];
        let vd = data.render.view_dir(view);
        let r = model.render_view(&data.cameras[i]);
        let (w, h) = (r.width, r.height);
        let w_model = model.white_level;
        for (c, name) in ["direct", "indirect"].iter().enumerate() {
            let exact = io::read_exr(&vd.join(format!("{name}_gt.exr"))).expect("the exact split");
            let values = if c == 0 { &r.direct_image } else { &r.indirect_image };
            let field = Image { width: w, height: h, channels: 1, data: values.iter().map(|v| v * w_model).collect() };
            let frame = scene2nerf::converters::nerf::frame_name(&data.cameras[i].name);
            let pipeline = io::read_exr(&dir.join(format!("run/eval/{name}/{frame}.exr"))).expect("a pipeline render");
            sums[c][0] += psnr_at(&field, &exact, whites[c]);
            sums[c][1] += psnr_at(&pipeline, &exact, whites[c]);
        }
    }
    let n = data.test.len() as f64;
    // The pipeline scores its own renders against the exact split the same way
    // (`pipeline::run::score_against_exact`): the two must agree, or this bench reads the wrong
    // files or scales them differently.
    for (c, name) in ["direct", "indirect"].iter().enumerate() {
        let own = pipeline_own(name);
        assert!(
            (sums[c][1] / n - own).abs() < 1e-3,
            "{name}: the bench says {:.3} dB, the pipeline {own:.3}",
            sums[c][1] / n
        );
    }
    println!(
        "## the transient field vs separate-then-train, bunny, {views} views at 64×64 ({} held out), {seconds} s of \
         training each (wall: pipeline run {run_s:.0} s, transient training {train_s:.0} s)",
        data.test.len()
    );
    println!("| | transient field | separate-then-train |");
    println!("|---|---|---|");
    println!(
        "| median histogram correlation | {:.4} | — |",
        eval["mean"]["median_correlation"].as_f64().unwrap_or(f64::NAN)
    );
    println!("| direct PSNR vs exact (dB) | {:.2} | {:.2} |", sums[0][0] / n, sums[0][1] / n);
    println!("| indirect PSNR vs exact (dB) | {:.2} | {:.2} |", sums[1][0] / n, sums[1][1] / n);
}

/// The direct image off the training ring: the plane fixture (a diffuse 3 × 3 square) seen
/// from an arc of 12 cameras at radius 2 (even views train, 300 steps), scored on the odd
/// views of that arc and of one at 0.75× its radius, both rendered with `render` in one time
/// window that holds every return of both. PSNR against the exact direct image, divided by
/// the training white level (what `eval` prints) and by the scored views' own 0.999 quantile
/// (the nearer arc is (1/0.75)² = 1.78× brighter: a field whose error is a fixed fraction of the
/// signal loses 20·log10(1.78) = 5 dB at the training white level and nothing at its own).
fn off_ring(dir: &Path) {
    let plane = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba/plane/plane.xml");
    let plane = plane.to_str().expect("a UTF-8 path");
    for (radius, name) in [("2", "near_ring_train"), ("1.5", "near_ring_075")] {
        let cams = format!("{name}.txt");
        scene2nerf(
            dir,
            &[
                "sweep",
                "--center",
                "0,0,0",
                "--radius",
                radius,
                "--count",
                "12",
                "--pattern",
                "arc",
                "--start-angle",
                "-120",
                "--end-angle",
                "-60",
                "--elevation",
                "10",
                "--up",
                "y",
                "--fov",
                "40",
                "--width",
                "24",
                "--height",
                "24",
                "--to",
                "mitsuba-vec",
                "-o",
                &cams,
            ],
        );
        // 140 bins of 0.02 from OPL 2.4: ranges 1.4–2.5 over both arcs, OPL 2.8–5.0.
        scene2nerf(
            dir,
            &[
                "render",
                plane,
                "--poses",
                &cams,
                "-o",
                name,
                "--spp",
                "32",
                "--bins",
                "140",
                "--bin-width",
                "0.02",
                "--start",
                "2.4",
                "--no-error-vs-time",
                "--no-progress",
            ],
        );
    }
    scene2nerf(
        dir,
        &[
            "train",
            "near_ring_train",
            "--transient",
            "-o",
            "plane.model",
            "--steps",
            "300",
            "--batch-samples",
            "8192",
            "--quiet",
        ],
    );
    let (model, _) = checkpoint::load(&dir.join("plane.model")).expect("the plane model");
    println!("## the direct image off the training ring: a plane, 300 steps on an arc of radius 2");
    println!("| scored on | PSNR at the training white level (dB) | PSNR at its own (dB) | field / truth energy |");
    println!("|---|---|---|---|");
    for (name, label) in [("near_ring_train", "the training arc"), ("near_ring_075", "the arc at 0.75×")] {
        let data = RenderData::open(&dir.join(name), Split::default()).expect("the render folder");
        let mut pairs = Vec::new();
        for &i in &data.test {
            let vd = data.render.view_dir(&data.render.views[i]);
            let exact = io::read_exr(&vd.join("direct_gt.exr")).expect("the exact split");
            let r = model.render_view(&data.cameras[i]);
            let field: Vec<f32> = r.direct_image.iter().map(|v| v * model.white_level).collect();
            pairs.push((field, exact.to_rgb().data.chunks_exact(3).map(|p| p[0]).collect::<Vec<f32>>(), r.width));
        }
        let truth: Vec<f32> = pairs.iter().flat_map(|p| p.1.iter().copied()).collect();
        let own = io::quantile(&truth, 0.999);
        let psnr = |white: f32| {
            let mut sum = 0.0;
            for (field, exact, w) in &pairs {
                let img = |v: &[f32]| Image { width: *w, height: v.len() / w, channels: 1, data: v.to_vec() };
                sum += psnr_at(&img(field), &img(exact), white);
            }
            sum / pairs.len() as f64
        };
        let energy: f64 = pairs.iter().flat_map(|p| p.0.iter()).map(|&v| v as f64).sum::<f64>()
            / truth.iter().map(|&v| v as f64).sum::<f64>();
        println!("| {label} | {:.2} | {:.2} | {energy:.3} |", psnr(model.white_level), psnr(own));
    }
}

fn main() {
    // Cargo passes `--bench`; nothing else is read. `S2N_TFIELD_DIR` keeps the work in that
    // folder instead of a temporary one: run again, the pipeline's stages and a finished
    // training are reused (`run` and `train` skip what is done).
    let sections = std::env::var("S2N_TFIELD_SECTIONS").unwrap_or_default();
    let tmp = tempfile::tempdir().expect("a temporary folder");
    let dir = std::env::var_os("S2N_TFIELD_DIR").map_or_else(|| tmp.path().to_path_buf(), std::path::PathBuf::from);
    std::fs::create_dir_all(&dir).expect("the work folder");
    if sections.is_empty() || sections == "cost" {
        step_cost(&dir);
    }
    if sections.is_empty() || sections == "numbers" {
        numbers(&dir);
    }
    if sections.is_empty() || sections == "offring" {
        off_ring(&dir);
    }
}

//! `cargo bench --bench nerf`: the CPU radiance field's speed.
//!
//! 1. One training step of the full-size Instant-NGP model (16 levels × 2 features, 2^19
//!    table, 64-wide MLPs) on ≈ 2^18 samples: marching, forward + backward, Adam, separately
//!    and together (target: < 250 ms on 2 cores), and samples/s.
//! 2. Rendering samples/s (inference) of the same model.
//! 3. Convergence: training on fixtures/nerf/suzanne (100 train views, 100×100; `S2N_BENCH_SET=DIR`
//!    trains on another folder with transforms_train.json and transforms_test.json, such as a
//!    run's `datasets/direct`) with the default settings for `S2N_BENCH_BUDGET` seconds (default
//!    180) in one run, as `scene2nerf train --time-budget` does (the learning-rate schedule spans
//!    the budget; seconds are the trainer's CPU seconds per thread, `scene2nerf::clock`, so a busy
//!    machine gives the same table, only later), with the held-out PSNR/SSIM on every fifth test
//!    view at 10, 20, 30, 45, 60, 90, 120 and 180 s: the time to reach 25 and 30 dB.
//!    (`S2N_LOG2=k` sets the full-size step's table to 2^k, to separate memory from compute;
//!    `S2N_BENCH_SAMPLES=n` trains with n samples a step instead of the default.)
//!
//! `cargo bench --bench nerf -- convergence` runs one section (kernel, step, convergence).
//!
//! The instruction set is detected at run time; `SCENE2NERF_SIMD=avx2` or `portable` runs the
//! same benchmark on the narrower kernels for comparison. Times of sections 1 and 2 are wall clock
//! and depend on what else runs on the machine.

use std::path::Path;
use std::time::Instant;

use glam::{DMat4, DVec3};
use scene2nerf::converters::{Camera, Intrinsics};
use scene2nerf::io::Image;
use scene2nerf::metrics;
use scene2nerf::nerf::adam::Adam;
use scene2nerf::nerf::dataset::{self, Dataset, View};
use scene2nerf::nerf::field::{FieldConfig, Isa};
use scene2nerf::nerf::march::{MarchConfig, SceneBox};
use scene2nerf::nerf::model::{Model, ModelConfig, RenderConfig};
use scene2nerf::nerf::occupancy::OccupancyConfig;
use scene2nerf::nerf::rng::Rng;
use scene2nerf::nerf::trainer::{self, TrainConfig};

fn ring_dataset(views: usize, size: u32) -> Dataset {
    let mut rng = Rng::new(1);
    let views = (0..views)
        .map(|v| {
            let a = v as f64 / views as f64 * std::f64::consts::TAU;
            let o = DVec3::new(3.0 * a.cos(), 3.0 * a.sin(), 1.0);
            let back = o.normalize();
            let right = DVec3::Z.cross(back).normalize();
            let up = back.cross(right);
            let camera = Camera {
                name: format!("v{v}"),
                world_from_camera: DMat4::from_cols(right.extend(0.0), up.extend(0.0), back.extend(0.0), o.extend(1.0)),
                intrinsics: Intrinsics::from_fov_x(size, size, 0.8),
                near_clip: 0.0,
                far_clip: f64::INFINITY,
            };
            let pixels = (0..size * size).map(|_| [rng.uniform(), rng.uniform(), rng.uniform()]).collect();
            View { name: format!("v{v}"), image_path: "synthetic".into(), camera, pixels }
        })
        .collect();
    Dataset {
        json_path: "synthetic.json".into(),
        views,
        white_level: 1.0,
        white_level_source: "png".into(),
        hdr: false,
        aabb: None,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn full_size_step() {
    let data = ring_dataset(8, 128);
    let config = ModelConfig {
        field: {
            let mut f = FieldConfig::default();
            if let Some(k) = std::env::var("S2N_LOG2").ok().and_then(|s| s.parse().ok()) {
                f.grid.log2_table_size = k;
            }
            f
        },
        render: RenderConfig {
            march: MarchConfig { step: 0.02, max_samples: 1024, near: 0.0 },
            background: [0.0; 3],
            stop_transmittance: 1e-4,
        },
        occupancy: OccupancyConfig::default(),
        scene: SceneBox { min: [-1.0; 3], size: 2.0 },
    };
    let mut model = Model::new(config, 0, 1.0, false);
    let adam_cfg = TrainConfig::default().adam;
    let mut adam = Adam::new(model.field.n_params);
    let mut grads = vec![0.0f32; model.field.n_params];
    let mut scratch = trainer::StepScratch::default();
    let starts: Vec<usize> = (0..data.views.len()).map(|v| v * 128 * 128).collect();
    let total = data.n_pixels();
    // Size the ray count for 2^18 samples (the occupancy grid is fully occupied: no skipping).
    let probe = trainer::make_batch(&model, &data, &starts, total, 4096, 0, 0, None);
    let rays = (4096.0 * (1 << 18) as f64 / probe.n_samples() as f64) as usize;
    let (mut t_march, mut t_fb, mut t_adam, mut samples) = (vec![], vec![], vec![], 0);
    for step in 0..5 {
        let t0 = Instant::now();
        let batch = trainer::make_batch(&model, &data, &starts, total, rays, step, 0, None);
        let t1 = Instant::now();
        trainer::forward_backward(&model, &batch, &mut grads, &mut scratch);
        let t2 = Instant::now();
        adam.step(&adam_cfg, 1e-2, &mut model.params, &mut grads, model.field.density_offset);
        let t3 = Instant::now();
        samples = batch.n_samples();
        if step > 0 {
            t_march.push((t1 - t0).as_secs_f64());
            t_fb.push((t2 - t1).as_secs_f64());
            t_adam.push((t3 - t2).as_secs_f64());
        }
    }
    let (m, f, a) = (median(t_march), median(t_fb), median(t_adam));
    let total_s = m + f + a;
    println!(
        "## full-size step ({:?}, {} threads): 16×2 levels, 2^19 table, 64-wide MLPs, {} params",
        Isa::detect(),
        rayon::current_num_threads(),
        model.field.n_params
    );
    println!("| samples | rays | march ms | fwd+bwd ms | adam ms | step ms | samples/s | target |");
    println!("|---|---|---|---|---|---|---|---|");
    println!(
        "| {samples} | {rays} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2e} | < 250 ms |",
        m * 1e3,
        f * 1e3,
        a * 1e3,
        total_s * 1e3,
        samples as f64 / total_s
    );

    // Inference: one 128×128 view.
    let t = Instant::now();
    let r = model.render_view(&data.views[0].camera);
    let s = t.elapsed().as_secs_f64();
    println!("\nrender 128×128: {:.1} ms, {} samples, {:.2e} samples/s\n", s * 1e3, r.samples, r.samples as f64 / s);
}

/// Held-out PSNR marks of the convergence table, training seconds.
const MARKS: [f64; 8] = [10.0, 20.0, 30.0, 45.0, 60.0, 90.0, 120.0, 180.0];

/// Section 3: one training run of `budget` seconds on the dataset folder `root`
/// (transforms_train.json, transforms_test.json), held-out PSNR/SSIM at the [`MARKS`].
fn convergence(root: &Path, budget: f64) {
    let data = dataset::load(&root.join("transforms_train.json"), [0.0; 3], None).expect("loading the train split");
    let test = dataset::load(&root.join("transforms_test.json"), [0.0; 3], Some(data.white_level))
        .expect("loading the test split");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.model");
    let model_config = ModelConfig::for_dataset(&data, [0.0; 3]);
    let views: Vec<&View> = test.views.iter().step_by(5).collect();
    let defaults = TrainConfig::default();
    let target_samples =
        std::env::var("S2N_BENCH_SAMPLES").ok().and_then(|s| s.parse().ok()).unwrap_or(defaults.target_samples);
    println!(
        "## {}: {} train views, default settings ({target_samples} samples a step), one run of {budget} s of training (CPU seconds per thread, \
        scene2nerf::clock; its learning-rate schedule spans the budget), held-out PSNR/SSIM on {} of the {} test views",
        root.display(),
        data.views.len(),
        views.len(),
        test.views.len()
    );
    println!("| seconds | steps | steps/s | rays (last step) | train-subset PSNR | held-out PSNR | held-out SSIM |");
    println!("|---|---|---|---|---|---|---|");
    let (mut t25, mut t30) = (None, None);
    let mut marks = MARKS.iter().copied().filter(|&m| m < budget).peekable();
    let mut observe = |model: &Model, state: &trainer::TrainState| {
        let last = state.seconds >= budget;
        if !last && marks.peek().is_none_or(|&m| state.seconds < m) {
            return;
        }
        while marks.next_if(|&m| state.seconds >= m).is_some() {}
        let (mut p, mut q) = (0.0, 0.0);
        for v in &views {
            let out = model.render_view(&v.camera).colour;
            let truth = Image {
                width: out.width,
                height: out.height,
                channels: 3,
                data: v.pixels.iter().flatten().copied().collect(),
            };
            p += metrics::psnr(&out, &truth) / views.len() as f64;
            q += metrics::ssim(&out, &truth) / views.len() as f64;
        }
        let s = state.seconds;
        if p >= 25.0 && t25.is_none() {
            t25 = Some(s);
        }
        if p >= 30.0 && t30.is_none() {
            t30 = Some(s);
        }
        let row = state.log.last();
        let (sub, rays) = row.map_or((f64::NAN, 0), |r| (r.psnr, r.rays));
        let rate = state.step as f64 / s.max(1e-9);
        println!("| {s:.1} | {} | {rate:.1} | {rays} | {sub:.2} | {p:.2} | {q:.4} |", state.step);
    };
    let config = TrainConfig {
        steps: None,
        time_budget_s: Some(budget),
        checkpoint_every_s: 1e9,
        log_every: 20,
        target_samples,
        ..defaults
    };
    let wall = Instant::now();
    trainer::train_observed(&data, &path, model_config, config, false, &mut observe).expect("training");
    let show = |t: Option<f64>| t.map_or("not reached".to_string(), |t| format!("{t:.1} s"));
    println!(
        "\ntime to 25 dB held-out: {}; to 30 dB: {} (target: 30 dB in 20 s); {:.0} s wall clock in all",
        show(t25),
        show(t30),
        wall.elapsed().as_secs_f64()
    );
}

/// GFLOP/s of the matrix kernel on the layer shapes of a step (one chunk of 64 samples).
fn kernel() {
    use scene2nerf::nerf::mlp::{Avx2, Avx512, Gemm, Portable, CHUNK};
    #[inline(always)]
    fn rate<G: Gemm>(n: usize, k: usize, m: usize) -> f64 {
        let a = vec![0.5f32; n * k];
        let b = vec![0.25f32; k * m];
        let mut c = vec![0.0f32; n * m];
        let reps = (2e8 / (n * k * m) as f64) as usize;
        let t = Instant::now();
        for _ in 0..reps {
            G::gemm(std::hint::black_box(&a), &b, &mut c, n, k, m, true);
        }
        2.0 * (n * k * m * reps) as f64 / t.elapsed().as_secs_f64() / 1e9
    }
    println!("## matrix kernel, one thread, GFLOP/s (C += A·B, n×k times k×m)");
    println!("| n×k×m | portable | AVX2 | AVX-512 |");
    println!("|---|---|---|---|");
    // Each kernel measured inside a function compiled for its instruction set, as the field runs it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rate_avx2(n: usize, k: usize, m: usize) -> f64 {
        rate::<Avx2>(n, k, m)
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    unsafe fn rate_avx512(n: usize, k: usize, m: usize) -> f64 {
        rate::<Avx512>(n, k, m)
    }
    let isa = Isa::detect();
    for (n, k, m) in
        [(64, 32, CHUNK), (64, 64, CHUNK), (16, 64, CHUNK), (3, 64, CHUNK), (64, CHUNK, 64), (64, CHUNK, 32)]
    {
        // SAFETY: each runs only when the CPU has its instruction set.
        let avx2 = if isa != Isa::Portable { format!("{:.1}", unsafe { rate_avx2(n, k, m) }) } else { "-".into() };
        let avx512 = if isa == Isa::Avx512 { format!("{:.1}", unsafe { rate_avx512(n, k, m) }) } else { "-".into() };
        println!("| {n}×{k}×{m} | {:.1} | {avx2} | {avx512} |", rate::<Portable>(n, k, m));
    }
    println!();
}

fn main() {
    // `cargo bench` passes `--bench`; a section's name (kernel, step, convergence) runs that
    // section alone.
    let only: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let run = |name: &str| only.is_empty() || only.iter().any(|o| o == name);
    if run("kernel") {
        kernel();
    }
    if run("step") {
        full_size_step();
    }
    if run("convergence") {
        let budget = std::env::var("S2N_BENCH_BUDGET").ok().and_then(|s| s.parse().ok()).unwrap_or(180.0);
        let root = std::env::var_os("S2N_BENCH_SET").map_or_else(
            || Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/nerf/suzanne"),
            std::path::PathBuf::from,
        );
        convergence(&root, budget);
    }
}

//! `cargo bench --bench render`: the native transient renderer's speed on the Mitsuba fixture
//! scenes (fixtures/mitsuba/{plane,corner}, 32×32, 300 bins, the scenes' own sensors, windows
//! and integrators), single-thread and all threads, and time to equal error against the
//! Mitsuba 3 + mitransient numbers of fixtures/mitsuba/README.md.
//!
//! Paths/s counts camera paths (pixel samples); rays/s counts camera, continuation and shadow
//! rays. Error is the relative RMSE ‖x − r‖₂/‖r‖₂ of the whole cube against the 262,144-spp
//! Mitsuba reference (whose own noise is negligible at these spp). Times are wall-clock, best of
//! the repeats, BVH build excluded (it is done once per render); `cpu s` is the process's CPU
//! time per render (user + system, `CLOCK_PROCESS_CPUTIME_ID`, mean of the repeats), which
//! stays meaningful when the machine is shared: paths per CPU-second × cores is what an idle
//! machine would give.
//!
//! Time to equal error: the fewest spp on a grid of quarter powers of two (1, 2, 3, 4, 5, 6, 8,
//! 10, 11, 13, 16, 19, 23, 27, 32, …; our stratified patterns take any count) whose error,
//! averaged over three seeds, is at most Mitsuba's at the README's spp; its time against
//! Mitsuba's on the same 2-core CPU, as measured here (all threads, wall) and as an idle 2-core
//! estimate (our CPU seconds over 2 cores, i.e. perfect scaling, which the 4 tiles of a 32×32
//! image nearly give). The grid used to be powers of two, which overstated our time by up to 2×.

use std::path::Path;
use std::time::Instant;

use scene2nerf::converters::Camera;
use scene2nerf::io::read_npy;
use scene2nerf::render::output::render_tiles;
use scene2nerf::render::{Prepared, RenderOptions, TraceStats, ViewCamera};

struct Run {
    seconds: f64,
    cpu_seconds: f64,
    stats: TraceStats,
    relative_rmse: f64,
}

/// CPU seconds (user + system, all threads) of this process so far: Linux's
/// `CLOCK_PROCESS_CPUTIME_ID` (nanoseconds; /proc's 10 ms ticks are too coarse for a 10 ms
/// render); 0 elsewhere.
fn cpu_seconds() -> f64 {
    #[cfg(target_os = "linux")]
    {
        #[repr(C)]
        struct Timespec {
            tv_sec: i64,
            tv_nsec: i64,
        }
        extern "C" {
            fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
        }
        const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
        let mut t = Timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: `t` is a valid timespec (64-bit Linux layout) that the call writes.
        if unsafe { clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &mut t) } == 0 {
            return t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

/// Renders `spp` on `camera` at seeds `seed`, `seed + 1`, `seed + 2` (more repeats of the same
/// three when a render is short, so the timer resolves it): the best wall time, the mean CPU
/// time and the mean error of the three seeds.
fn run(prepared: &Prepared, camera: &Camera, spp: u32, seed: u64, reference: &[f32]) -> Run {
    let integrator = prepared.integrator();
    let view = ViewCamera::new(camera, 0);
    let bins = prepared.window.temporal_bins as usize;
    let w = camera.intrinsics.width as usize;
    let mut best_seconds = f64::INFINITY;
    let mut cpu_total = 0.0;
    let mut errors = [0.0f64; 3];
    let mut stats = TraceStats::default();
    let mut repeats = 0;
    let started_all = Instant::now();
    while repeats < 3 || started_all.elapsed().as_secs_f64() < 0.3 {
        let attempt = repeats % 3;
        let sums = std::sync::Mutex::new((0.0f64, 0.0f64));
        let started = Instant::now();
        let cpu_started = cpu_seconds();
        let (_, this_stats) = render_tiles(&integrator, &view, spp, seed + attempt as u64, 16, None, None, |t| {
            let mut s = sums.lock().unwrap();
            let cols = (t.tile.col1 - t.tile.col0) as usize;
            for (r, row) in (t.tile.row0..t.tile.row1).enumerate() {
                let at = (row as usize * w + t.tile.col0 as usize) * bins;
                let ours = &t.transient[r * cols * bins..(r + 1) * cols * bins];
                for (a, b) in ours.iter().zip(&reference[at..at + cols * bins]) {
                    s.0 += ((a - b) as f64).powi(2);
                    s.1 += (*b as f64).powi(2);
                }
            }
            Ok(())
        })
        .unwrap();
        best_seconds = best_seconds.min(started.elapsed().as_secs_f64());
        cpu_total += cpu_seconds() - cpu_started;
        let (sq, rsq) = sums.into_inner().unwrap();
        errors[attempt] = (sq / rsq).sqrt();
        stats = this_stats;
        repeats += 1;
    }
    Run {
        seconds: best_seconds,
        cpu_seconds: cpu_total / repeats as f64,
        stats,
        relative_rmse: errors.iter().sum::<f64>() / 3.0,
    }
}

/// The spp grid of the equal-error search: round(2^(k/4)), without repeats.
fn spp_grid(max: u32) -> Vec<u32> {
    let mut out: Vec<u32> = (0..).map(|k| 2f64.powf(k as f64 / 4.0).round() as u32).take_while(|&s| s <= max).collect();
    out.dedup();
    out
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba");
    let all_threads = rayon::current_num_threads();
    println!(
        "scene2nerf render benchmark ({} threads available; timings on a shared machine are pessimistic)",
        all_threads
    );
    println!();
    println!(
        "{:<8} {:>7} {:>7} {:>9} {:>9} {:>10} {:>10} {:>14} {:>10} {:>9}",
        "scene",
        "threads",
        "spp",
        "seconds",
        "cpu s",
        "M paths/s",
        "M rays/s",
        "M paths/cpu-s",
        "rays/path",
        "rel.RMSE"
    );
    for name in ["plane", "corner"] {
        let scene = scene2nerf::scene::load(&root.join(name).join(format!("{name}.xml")), &[]).expect("fixture scene");
        let cameras: Vec<Camera> = scene.sensors.iter().map(|s| s.camera.clone()).collect();
        let opts = RenderOptions { progress: false, ..RenderOptions::default() };
        let prepared = Prepared::new(&scene, &cameras, &opts).expect("prepared");
        let reference = read_npy(&root.join(name).join("transient_all.npy")).expect("reference").data;
        for threads in [1, all_threads] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for spp in [1024u32, 4096] {
                let r = pool.install(|| run(&prepared, &cameras[0], spp, 1, &reference));
                println!(
                    "{:<8} {:>7} {:>7} {:>9.4} {:>9.3} {:>10.2} {:>10.2} {:>14.2} {:>10.2} {:>9.4}",
                    name,
                    threads,
                    spp,
                    r.seconds,
                    r.cpu_seconds,
                    r.stats.paths as f64 / r.seconds / 1e6,
                    r.stats.rays as f64 / r.seconds / 1e6,
                    r.stats.paths as f64 / r.cpu_seconds.max(1e-9) / 1e6,
                    r.stats.rays as f64 / r.stats.paths as f64,
                    r.relative_rmse
                );
            }
        }
    }

    // Time to equal error on `corner` against Mitsuba's three points (README: 2 cores, all
    // depths). Searching the grid upwards from the previous point's spp keeps the study short.
    println!();
    let name = "corner";
    let scene = scene2nerf::scene::load(&root.join(name).join(format!("{name}.xml")), &[]).expect("fixture scene");
    let cameras: Vec<Camera> = scene.sensors.iter().map(|s| s.camera.clone()).collect();
    let opts = RenderOptions { progress: false, ..RenderOptions::default() };
    let prepared = Prepared::new(&scene, &cameras, &opts).expect("prepared");
    let reference = read_npy(&root.join(name).join("transient_all.npy")).expect("reference").data;
    let mitsuba = [(64u32, 0.28f64, 0.010f64), (1024, 0.069, 0.097), (16384, 0.018, 1.47)];
    const MITSUBA_CORES: f64 = 2.0;
    println!(
        "{:<28} {:>7} {:>8} {:>9} {:>9} {:>9} {:>10} {:>9} {:>24}",
        "time to equal error (corner)",
        "target",
        "our spp",
        "rel.RMSE",
        "our s",
        "cpu s",
        "Mitsuba s",
        "speed-up",
        "idle 2-core estimate"
    );
    let grid = spp_grid(1 << 16);
    let mut from = 0;
    for (mitsuba_spp, target, mitsuba_seconds) in mitsuba {
        let found = loop {
            let spp = grid[from];
            let r = run(&prepared, &cameras[0], spp, 7, &reference);
            if r.relative_rmse <= target || from + 1 == grid.len() {
                break (spp, r);
            }
            from += 1;
        };
        // On an idle 2-core machine the run would take its CPU time spread over both cores.
        let idle = found.1.cpu_seconds / MITSUBA_CORES;
        println!(
            "{:<28} {:>7.3} {:>8} {:>9.4} {:>9.4} {:>9.4} {:>10.3} {:>8.2}x {:>13.4} s ({:.2}x)",
            format!("Mitsuba {mitsuba_spp} spp"),
            target,
            found.0,
            found.1.relative_rmse,
            found.1.seconds,
            found.1.cpu_seconds,
            mitsuba_seconds,
            mitsuba_seconds / found.1.seconds,
            idle,
            mitsuba_seconds / idle.max(1e-9)
        );
    }
}

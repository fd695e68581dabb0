//! `cargo bench --bench render`: the native transient renderer's speed on the Mitsuba fixture
//! scenes (fixtures/mitsuba/{plane,corner}, 32×32, 300 bins, the scenes' own sensors, windows
//! and integrators), single-thread and all threads, and time to equal error against the
//! Mitsuba 3 + mitransient numbers of fixtures/mitsuba/README.md.
//!
//! Paths/s counts camera paths (pixel samples); rays/s counts camera, continuation and shadow
//! rays. Error is the relative RMSE ‖x − r‖₂/‖r‖₂ of the whole cube against the 262,144-spp
//! Mitsuba reference (whose own noise is negligible at these spp). Times are wall-clock, best of
//! three, BVH build excluded (it is done once per render); `cpu s` is the process's CPU time
//! (user + system, /proc/self/stat) over the same run, which stays meaningful when the machine
//! is shared: paths per CPU-second × cores is what an idle machine would give.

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

/// CPU seconds (user + system) of this process so far, from /proc/self/stat (Linux; 0 elsewhere).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return 0.0 };
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { return 0.0 };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i - 3).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // The kernel's USER_HZ is 100 on every mainstream Linux.
    (ticks(14) + ticks(15)) / 100.0
}

fn run(prepared: &Prepared, camera: &Camera, spp: u32, seed: u64, reference: &[f32]) -> Run {
    let integrator = prepared.integrator();
    let view = ViewCamera::new(camera, 0);
    let bins = prepared.window.temporal_bins as usize;
    let w = camera.intrinsics.width as usize;
    let mut best: Option<Run> = None;
    for attempt in 0..3 {
        let sums = std::sync::Mutex::new((0.0f64, 0.0f64));
        let started = Instant::now();
        let cpu_started = cpu_seconds();
        let (_, stats) = render_tiles(&integrator, &view, spp, seed + attempt, 16, None, None, |t| {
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
        let seconds = started.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu_started;
        let (sq, rsq) = sums.into_inner().unwrap();
        let this = Run { seconds, cpu_seconds: cpu, stats, relative_rmse: (sq / rsq).sqrt() };
        if best.as_ref().is_none_or(|b| this.seconds < b.seconds) {
            best = Some(this);
        }
    }
    best.unwrap()
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba");
    let all_threads = rayon::current_num_threads();
    println!("scene2nerf render benchmark ({} threads available; timings on a shared machine are pessimistic)", all_threads);
    println!();
    println!(
        "{:<8} {:>7} {:>7} {:>9} {:>9} {:>10} {:>10} {:>14} {:>10} {:>9}",
        "scene", "threads", "spp", "seconds", "cpu s", "M paths/s", "M rays/s", "M paths/cpu-s", "rays/path", "rel.RMSE"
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

    // Time to equal error on `corner`: Mitsuba reaches relative RMSE 0.069 at 1024 spp in
    // 0.097 s (2 cores, all depths; README). Find the fewest spp (powers of two) at which we do
    // at least as well, and its time on all threads.
    println!();
    let name = "corner";
    let scene = scene2nerf::scene::load(&root.join(name).join(format!("{name}.xml")), &[]).expect("fixture scene");
    let cameras: Vec<Camera> = scene.sensors.iter().map(|s| s.camera.clone()).collect();
    let opts = RenderOptions { progress: false, ..RenderOptions::default() };
    let prepared = Prepared::new(&scene, &cameras, &opts).expect("prepared");
    let reference = read_npy(&root.join(name).join("transient_all.npy")).expect("reference").data;
    let mitsuba = [(64u32, 0.28f64, 0.010f64), (1024, 0.069, 0.097), (16384, 0.018, 1.47)];
    println!(
        "{:<28} {:>8} {:>8} {:>9} {:>9} {:>10} {:>9} {:>22}",
        "time to equal error (corner)", "target", "our spp", "our s", "cpu s", "Mitsuba s", "speed-up", "idle 2-core estimate"
    );
    for (mitsuba_spp, target, mitsuba_seconds) in mitsuba {
        let mut spp = 1u32;
        let found = loop {
            let r = run(&prepared, &cameras[0], spp, 7, &reference);
            if r.relative_rmse <= target || spp >= 1 << 16 {
                break (spp, r);
            }
            spp *= 2;
        };
        // On an idle machine the run would take its CPU time spread over all cores.
        let idle = found.1.cpu_seconds / all_threads as f64;
        println!(
            "{:<28} {:>8.3} {:>8} {:>9.4} {:>9.3} {:>10.3} {:>8.1}x {:>12.4} s ({:.1}x)",
            format!("Mitsuba {mitsuba_spp} spp"),
            target,
            found.0,
            found.1.seconds,
            found.1.cpu_seconds,
            mitsuba_seconds,
            mitsuba_seconds / found.1.seconds,
            idle,
            mitsuba_seconds / idle.max(1e-9)
        );
    }
}

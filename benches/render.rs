//! `cargo bench --bench render`: the native transient renderer's speed on the Mitsuba fixture
//! scenes (fixtures/mitsuba/{plane,corner}, 32×32, 300 bins, the scenes' own sensors, windows
//! and integrators), single-thread and all threads, and time to equal error against the
//! Mitsuba 3 + mitransient numbers of fixtures/mitsuba/README.md.
//!
//! Paths/s counts camera paths (pixel samples); rays/s counts camera, continuation and shadow
//! rays. Error is the relative RMSE ‖x − r‖₂/‖r‖₂ of the whole cube against the 262,144-spp
//! Mitsuba reference (whose own noise is negligible at these spp). Times are wall-clock, best of
//! three, BVH build excluded (it is done once per render).

use std::path::Path;
use std::time::Instant;

use scene2nerf::converters::Camera;
use scene2nerf::io::read_npy;
use scene2nerf::render::output::render_tiles;
use scene2nerf::render::{Prepared, RenderOptions, TraceStats, ViewCamera};

struct Run {
    seconds: f64,
    stats: TraceStats,
    relative_rmse: f64,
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
        let (sq, rsq) = sums.into_inner().unwrap();
        let this = Run { seconds, stats, relative_rmse: (sq / rsq).sqrt() };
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
    println!("{:<8} {:>7} {:>7} {:>9} {:>10} {:>12} {:>12} {:>10}", "scene", "threads", "spp", "seconds", "M paths/s", "M rays/s", "rays/path", "rel.RMSE");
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
                    "{:<8} {:>7} {:>7} {:>9.4} {:>10.2} {:>12.2} {:>12.2} {:>10.4}",
                    name,
                    threads,
                    spp,
                    r.seconds,
                    r.stats.paths as f64 / r.seconds / 1e6,
                    r.stats.rays as f64 / r.seconds / 1e6,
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
    println!("{:<28} {:>8} {:>10} {:>10} {:>10} {:>10}", "time to equal error (corner)", "target", "our spp", "our s", "Mitsuba s", "speed-up");
    for (mitsuba_spp, target, mitsuba_seconds) in mitsuba {
        let mut spp = 1u32;
        let found = loop {
            let r = run(&prepared, &cameras[0], spp, 7, &reference);
            if r.relative_rmse <= target || spp >= 1 << 16 {
                break (spp, r);
            }
            spp *= 2;
        };
        println!(
            "{:<28} {:>8.3} {:>10} {:>10.4} {:>10.3} {:>9.1}x",
            format!("Mitsuba {mitsuba_spp} spp"),
            target,
            found.0,
            found.1.seconds,
            mitsuba_seconds,
            mitsuba_seconds / found.1.seconds
        );
    }
}

//! `cargo bench --bench render`: the native transient renderer against Mitsuba 3 + mitransient,
//! both measured in the same run on the same scene files, per scene size:
//!
//! - `corner`: the Mitsuba fixture (fixtures/mitsuba/corner, 16 triangles, 32×32, 300 bins);
//! - `bunny`: the bundled Stanford bunny on a floor (scenes/bunny, 3,676 triangles, 64×64, 704 bins);
//! - `bunny_92k`, `bunny_940k`: the same scene with every bunny triangle split into a 5×5 or
//!   16×16 grid of triangles (91,850 and 940,544 of them), their vertices moved by a 1 mm bump
//!   field (a smooth function of position, so shared edges stay shared) as a scan's are. They are
//!   written as binary PLY with the bunny's scene XML into `target/bench-render/`.
//!
//! Table 1, speed: camera paths (pixel samples) per second on one thread and on all, wall clock
//! (best of three renders, BVH build excluded) and per CPU-second (`CLOCK_PROCESS_CPUTIME_ID`,
//! user + system of all threads, which stays meaningful when the machine is shared). Mitsuba runs
//! warm (one render first compiles its kernels) in a Python process through `SCENE2NERF_PYTHON`
//! (default `python3`) with `DRJIT_LIBLLVM_PATH` as set in the environment; its CPU-seconds come
//! from Python's `time.process_time`. Both render the scene's own sensor and film at the same spp.
//!
//! Table 2, time to equal error: relative RMSE ‖x − r‖₂/‖r‖₂ of the whole cube against one
//! Mitsuba reference per scene (`corner`: the fixture's 262,144 spp; the bunnies: 32×32, 32,768
//! spp rendered by Mitsuba in this bench and kept in `target/bench-render/`), averaged over three
//! seeds. The reference's own noise adds the same variance to both renderers' errors, so equal
//! measured error is equal true error. For each Mitsuba spp, our fewest spp on a grid of quarter
//! powers of two (1, 2, 3, 4, 5, 6, 8, 10, 11, 13, 16, …) whose error is at most Mitsuba's, and
//! the times of both, wall (all threads) and CPU.
//!
//! Setup for the Mitsuba columns (without them the bench prints why and skips them): Mitsuba
//! 3.9.1 and mitransient 1.3.1 in the Python of `SCENE2NERF_PYTHON`, and LLVM 19 for the
//! `llvm_ad_mono` variant (system LLVM 14/15 crash it):
//!
//! ```text
//! apt-get download libllvm19 && dpkg -x libllvm19*.deb /opt/llvm19
//! export DRJIT_LIBLLVM_PATH=/opt/llvm19/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1
//! $SCENE2NERF_PYTHON -m pip install mitsuba==3.9.1 mitransient==1.3.1
//! ```
//!
//! `cargo bench --bench render -- NAME…` runs only the named scenes; `--speed` skips table 2.
//! `SCENE2NERF_ISA=baseline|avx|avx2|avx512` renders with that instruction set instead of the
//! CPU's widest (`render::accel::Isa`; the same bits with any), to compare them.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use glam::Vec3;
use scene2nerf::converters::Camera;
use scene2nerf::io::read_npy;
use scene2nerf::render::accel::{Isa, ISA_VARIABLE};
use scene2nerf::render::output::render_tiles;
use scene2nerf::render::{Prepared, RenderOptions, TraceStats, ViewCamera};

/// One measured render (or three, for the error).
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
/// time and the mean error of the three seeds against `reference` (0 without one).
fn run(prepared: &Prepared, camera: &Camera, spp: u32, seed: u64, reference: Option<&[f32]>) -> Run {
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
            let Some(reference) = reference else { return Ok(()) };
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
        errors[attempt] = if rsq > 0.0 { (sq / rsq).sqrt() } else { 0.0 };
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

/// Splits every triangle of (positions, triangles) into a k×k grid of triangles with the same
/// winding. Points on an original edge are made once, from the edge's lower vertex index, so
/// both triangles sharing the edge use the same vertices (the mesh stays as closed as it was).
fn tessellate(positions: &[Vec3], triangles: &[[u32; 3]], k: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let mut out_positions = positions.to_vec();
    let mut edge_points: HashMap<(u32, u32, u32), u32> = HashMap::new();
    let mut out_triangles = Vec::with_capacity(triangles.len() * (k * k) as usize);
    let mut grid = vec![0u32; ((k + 1) * (k + 2) / 2) as usize];
    // Grid point (i, j) has barycentric weights ((k − i − j), i, j)/k on the corners (a, b, c).
    let at = |i: u32, j: u32| (i * (2 * k + 3 - i) / 2 + j) as usize;
    for &[a, b, c] in triangles {
        for i in 0..=k {
            for j in 0..=k - i {
                let weights = [(a, k - i - j), (b, i), (c, j)];
                let nonzero: Vec<(u32, u32)> = weights.iter().copied().filter(|w| w.1 > 0).collect();
                let index = match nonzero.as_slice() {
                    [(v, _)] => *v,
                    [(v0, s0), (v1, s1)] => {
                        let (lo, hi, steps) = if v0 < v1 { (*v0, *v1, *s1) } else { (*v1, *v0, *s0) };
                        *edge_points.entry((lo, hi, steps)).or_insert_with(|| {
                            let t = steps as f32 / k as f32;
                            let p = positions[lo as usize] * (1.0 - t) + positions[hi as usize] * t;
                            out_positions.push(p);
                            out_positions.len() as u32 - 1
                        })
                    }
                    _ => {
                        let p = weights.iter().map(|&(v, w)| positions[v as usize] * w as f32).sum::<Vec3>() / k as f32;
                        out_positions.push(p);
                        out_positions.len() as u32 - 1
                    }
                };
                grid[at(i, j)] = index;
            }
        }
        for i in 0..k {
            for j in 0..k - i {
                out_triangles.push([grid[at(i, j)], grid[at(i + 1, j)], grid[at(i, j + 1)]]);
                if i + j + 1 < k {
                    out_triangles.push([grid[at(i + 1, j)], grid[at(i + 1, j + 1)], grid[at(i, j + 1)]]);
                }
            }
        }
    }
    (out_positions, out_triangles)
}

/// Moves every vertex by a smooth bump field of amplitude `amplitude` (scene units) along the
/// direction from `centre`: a function of position only, so shared vertices move together.
fn bump(positions: &mut [Vec3], centre: Vec3, amplitude: f32) {
    for p in positions {
        let q = *p * 90.0;
        let height = (q.x.sin() * q.y.sin() * q.z.sin() + (1.7 * q.x + 0.3 * q.z).sin() * 0.5) * amplitude / 1.5;
        *p += (*p - centre).normalize_or_zero() * height;
    }
}

/// Writes a binary little-endian PLY of the mesh (what Mitsuba's `ply` shape and ours read).
fn write_ply(path: &Path, positions: &[Vec3], triangles: &[[u32; 3]]) {
    let mut bytes = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\n\
         property float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        positions.len(),
        triangles.len()
    )
    .into_bytes();
    for p in positions {
        for v in p.to_array() {
            bytes.extend(v.to_le_bytes());
        }
    }
    for t in triangles {
        bytes.push(3);
        for i in t {
            bytes.extend((*i as i32).to_le_bytes());
        }
    }
    std::fs::write(path, bytes).expect("writing a bench mesh");
}

/// The bunny scene with its bunny tessellated k×k (and bumped), written into `dir`; returns the
/// scene file. Written once: a later run reuses the files.
fn tessellated_bunny(repo: &Path, dir: &Path, k: u32) -> PathBuf {
    let name = format!("bunny_k{k}");
    let xml_path = dir.join(format!("{name}.xml"));
    if xml_path.exists() {
        return xml_path;
    }
    let source = repo.join("scenes/bunny/scene.xml");
    let scene = scene2nerf::scene::load(&source, &[]).expect("the bunny scene");
    let bunny = scene.meshes.iter().find(|m| m.name == "bunny").expect("a mesh named bunny");
    let (mut positions, triangles) = tessellate(&bunny.positions, &bunny.triangles, k);
    let (lo, hi) = positions.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), p| (l.min(*p), h.max(*p)));
    let centre = (lo + hi) * 0.5;
    // 1 mm on a 0.48 m bunny: the size of a scanner's noise, far below the tessellation's
    // triangles of the 5×5 split (about 3 mm) but larger than the 16×16 split's (about 1 mm).
    bump(&mut positions, centre, 0.001);
    write_ply(&dir.join(format!("{name}.ply")), &positions, &triangles);
    let xml = std::fs::read_to_string(&source).expect("the bunny scene XML");
    let start = xml.find("<shape type=\"obj\" id=\"bunny\">").expect("the bunny shape");
    let end = start + xml[start..].find("</shape>").expect("its end") + "</shape>".len();
    // The PLY is in world space already: no transform.
    let shape = format!(
        "<shape type=\"ply\" id=\"bunny\">\n    <string name=\"filename\" value=\"{name}.ply\"/>\n    \
         <boolean name=\"face_normals\" value=\"true\"/>\n    <ref id=\"bunny_bsdf\"/>\n  </shape>"
    );
    let xml = format!("{}{}{}", &xml[..start], shape, &xml[end..]);
    std::fs::write(&xml_path, xml).expect("writing a bench scene");
    xml_path
}

/// The Mitsuba side: a Python process per request, talking JSON on its standard output.
struct Mitsuba {
    python: PathBuf,
    script: PathBuf,
}

/// The Mitsuba driver. Arguments: a JSON request. It renders warm (a first render compiles the
/// kernels), times each render from the call to the transient's arrival in numpy, and computes
/// the error against a reference in numpy, as the Rust side does.
const MITSUBA_SCRIPT: &str = r#"
import json, sys, time
req = json.loads(sys.argv[1])
import drjit as dr
import mitsuba as mi
mi.set_variant("llvm_ad_mono")
import mitransient  # noqa: F401  (registers transient_path and transient_hdr_film)
import numpy as np
dr.set_thread_count(req["threads"])
params = {k: str(v) for k, v in req.get("params", {}).items()}
scene = mi.load_file(req["scene"], **params)
def render(spp, seed):
    steady, transient = mi.render(scene, spp=spp, seed=seed)
    return np.array(transient, dtype=np.float64)
render(req["spp"][0], 0)
if "reference_out" in req:
    total = None
    for p in range(req["passes"]):
        x = render(req["spp"][0], 1000 + p)
        total = x if total is None else total + x
    np.save(req["reference_out"], (total / req["passes"]).astype(np.float32))
    print(json.dumps({"done": True}))
    sys.exit(0)
ref = np.load(req["reference"]).astype(np.float64).reshape(-1) if req.get("reference") else None
for spp in req["spp"]:
    best, cpu, errs = float("inf"), 0.0, []
    for seed in range(1, 4):
        t0, c0 = time.perf_counter(), time.process_time()
        x = render(spp, seed)
        best = min(best, time.perf_counter() - t0)
        cpu += time.process_time() - c0
        if ref is not None:
            errs.append(float(np.sqrt(((x.reshape(-1) - ref) ** 2).sum() / (ref ** 2).sum())))
    print(json.dumps({"spp": spp, "seconds": best, "cpu_seconds": cpu / 3,
                      "relative_rmse": sum(errs) / len(errs) if errs else 0.0}), flush=True)
"#;

/// One Mitsuba measurement.
struct MitsubaRun {
    spp: u32,
    seconds: f64,
    cpu_seconds: f64,
    relative_rmse: f64,
}

impl Mitsuba {
    /// The driver, or why it cannot run.
    fn find(dir: &Path) -> Result<Mitsuba, String> {
        let python = std::env::var_os("SCENE2NERF_PYTHON").map(PathBuf::from).unwrap_or_else(|| "python3".into());
        let probe = Command::new(&python)
            .args(["-c", "import mitsuba as mi; mi.set_variant('llvm_ad_mono'); import mitransient"])
            .output()
            .map_err(|e| format!("{} does not run: {e}", python.display()))?;
        if !probe.status.success() {
            let err = String::from_utf8_lossy(&probe.stderr);
            let last = err.lines().last().unwrap_or("").to_string();
            return Err(format!(
                "{} cannot load mitsuba's llvm_ad_mono variant with mitransient ({last}); see this bench's header",
                python.display()
            ));
        }
        let script = dir.join("mitsuba_driver.py");
        std::fs::write(&script, MITSUBA_SCRIPT).map_err(|e| format!("{}: {e}", script.display()))?;
        Ok(Mitsuba { python, script })
    }

    fn request(&self, request: &serde_json::Value) -> Result<Vec<serde_json::Value>, String> {
        let out = Command::new(&self.python)
            .arg(&self.script)
            .arg(request.to_string())
            .output()
            .map_err(|e| format!("{}: {e}", self.python.display()))?;
        if !out.status.success() {
            return Err(format!("mitsuba failed: {}", String::from_utf8_lossy(&out.stderr)));
        }
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| l.starts_with('{'))
            .map(|l| serde_json::from_str(l).map_err(|e| format!("mitsuba's output {l:?}: {e}")))
            .collect()
    }

    /// Renders `scene` at each spp (three seeds each) on `threads` threads.
    fn runs(
        &self,
        scene: &Path,
        params: &[(&str, &str)],
        spp: &[u32],
        threads: usize,
        reference: Option<&Path>,
    ) -> Result<Vec<MitsubaRun>, String> {
        let params: serde_json::Map<String, serde_json::Value> =
            params.iter().map(|(k, v)| (k.to_string(), serde_json::Value::from(*v))).collect();
        let request = serde_json::json!({
            "scene": scene, "params": params, "spp": spp, "threads": threads,
            "reference": reference.map(|r| r.display().to_string()),
        });
        self.request(&request)?
            .iter()
            .map(|v| {
                let number = |k: &str| v[k].as_f64().ok_or_else(|| format!("mitsuba's output lacks {k}: {v}"));
                Ok(MitsubaRun {
                    spp: number("spp")? as u32,
                    seconds: number("seconds")?,
                    cpu_seconds: number("cpu_seconds")?,
                    relative_rmse: number("relative_rmse")?,
                })
            })
            .collect()
    }

    /// Renders and saves a reference of `passes` × `spp` samples (kept for later runs).
    fn reference(
        &self,
        scene: &Path,
        params: &[(&str, &str)],
        spp: u32,
        passes: u32,
        threads: usize,
        out: &Path,
    ) -> Result<(), String> {
        if out.exists() {
            return Ok(());
        }
        let params: serde_json::Map<String, serde_json::Value> =
            params.iter().map(|(k, v)| (k.to_string(), serde_json::Value::from(*v))).collect();
        let request = serde_json::json!({
            "scene": scene, "params": params, "spp": [spp], "threads": threads, "passes": passes,
            "reference_out": out,
        });
        self.request(&request).map(|_| ())
    }
}

/// A bench scene: its name, its file and the spp of its speed row.
struct BenchScene {
    name: &'static str,
    path: PathBuf,
    speed_spp: u32,
}

fn load(path: &Path, params: &[(&str, &str)]) -> (Prepared, Vec<Camera>) {
    let params: Vec<(String, String)> = params.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let scene = scene2nerf::scene::load(path, &params).expect("bench scene");
    let cameras: Vec<Camera> = scene.sensors.iter().map(|s| s.camera.clone()).collect();
    let opts = RenderOptions { progress: false, ..RenderOptions::default() };
    let prepared = Prepared::new(&scene, &cameras, &opts).expect("prepared");
    (prepared, cameras)
}

fn main() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = repo.join("target/bench-render");
    std::fs::create_dir_all(&dir).expect("target/bench-render");
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let speed_only = args.iter().any(|a| a == "--speed");
    let only: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let all_threads = rayon::current_num_threads();
    let load_average = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let isa = Isa::detect().expect("the instruction set");
    println!(
        "scene2nerf render benchmark: {all_threads} threads, instruction set {} ({} picks another); load average {} \
         (timings on a shared machine are pessimistic; CPU-second rates are not)",
        isa.name(),
        ISA_VARIABLE,
        load_average.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    let mitsuba = Mitsuba::find(&dir);
    if let Err(why) = &mitsuba {
        println!("Mitsuba columns skipped: {why}");
    }

    let wanted = |name: &str| only.is_empty() || only.iter().any(|o| *o == name);
    let mut scenes = vec![
        BenchScene { name: "corner", path: repo.join("fixtures/mitsuba/corner/corner.xml"), speed_spp: 1024 },
        BenchScene { name: "bunny", path: repo.join("scenes/bunny/scene.xml"), speed_spp: 128 },
    ];
    for (name, k) in [("bunny_92k", 5), ("bunny_940k", 16)] {
        if wanted(name) {
            scenes.push(BenchScene { name, path: tessellated_bunny(repo, &dir, k), speed_spp: 128 });
        }
    }
    scenes.retain(|s| wanted(s.name));

    println!();
    println!("Speed (M camera paths/s; the scene's sensor and film; ours / Mitsuba at the same spp)");
    let mut header = String::new();
    write!(
        header,
        "{:<11} {:>9} {:>5} {:>9} {:>8} {:>10} {:>9} {:>12} {:>12} {:>11} {:>9}",
        "scene",
        "triangles",
        "spp",
        "rays/path",
        "ours 1t",
        "ours all t",
        "ours /cpu",
        "Mitsuba 1t",
        "Mitsuba all",
        "Mitsuba/cpu",
        "ratio/cpu"
    )
    .unwrap();
    println!("{header}");
    for s in &scenes {
        let (prepared, cameras) = load(&s.path, &[]);
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let ours_one = one.install(|| run(&prepared, &cameras[0], s.speed_spp, 1, None));
        let ours_all = run(&prepared, &cameras[0], s.speed_spp, 1, None);
        let paths = ours_all.stats.paths as f64;
        let per_cpu = paths / ours_all.cpu_seconds.max(1e-9) / 1e6;
        let mut row = format!(
            "{:<11} {:>9} {:>5} {:>9.2} {:>8.2} {:>10.2} {:>9.2}",
            s.name,
            prepared.accel.stats.triangles,
            s.speed_spp,
            ours_all.stats.rays as f64 / paths,
            ours_one.stats.paths as f64 / ours_one.seconds / 1e6,
            paths / ours_all.seconds / 1e6,
            per_cpu
        );
        if let Ok(mitsuba) = &mitsuba {
            let runs = mitsuba
                .runs(&s.path, &[], &[s.speed_spp], 1, None)
                .and_then(|one| Ok((one, mitsuba.runs(&s.path, &[], &[s.speed_spp], all_threads, None)?)));
            match runs {
                Ok((one, all)) => {
                    let (one, all) = (&one[0], &all[0]);
                    let mitsuba_per_cpu = paths / all.cpu_seconds.max(1e-9) / 1e6;
                    write!(
                        row,
                        " {:>12.2} {:>12.2} {:>11.2} {:>8.2}x",
                        paths / one.seconds / 1e6,
                        paths / all.seconds / 1e6,
                        mitsuba_per_cpu,
                        per_cpu / mitsuba_per_cpu
                    )
                    .unwrap();
                }
                Err(why) => write!(row, "  Mitsuba failed: {why}").unwrap(),
            }
        }
        println!("{row}");
    }
    if speed_only {
        return;
    }

    // Time to equal error. The bunnies are rendered at 32×32 here so that a reference of
    // 32,768 spp (33.5 M paths) stays a minute's work for Mitsuba.
    println!();
    println!("Time to equal error (relative RMSE of the cube against a Mitsuba reference, mean of 3 seeds)");
    println!(
        "{:<11} {:>11} {:>9} {:>10} {:>10} {:>8} {:>9} {:>9} {:>9} {:>10} {:>10}",
        "scene",
        "Mitsuba spp",
        "rel.RMSE",
        "Mitsuba s",
        "M. cpu s",
        "our spp",
        "rel.RMSE",
        "our s",
        "cpu s",
        "speed-up",
        "per cpu-s"
    );
    let Ok(mitsuba) = &mitsuba else {
        println!("(skipped: it needs Mitsuba)");
        return;
    };
    for s in &scenes {
        if s.name == "bunny_940k" {
            // A million triangles change the speed, not the error per path: the 92k row says it.
            continue;
        }
        let (params, reference_path): (Vec<(&str, &str)>, PathBuf) = if s.name == "corner" {
            (vec![], repo.join("fixtures/mitsuba/corner/transient_all.npy"))
        } else {
            let path = dir.join(format!("{}_reference_32x32_32768spp.npy", s.name));
            if let Err(why) = mitsuba.reference(&s.path, &[("res", "32")], 4096, 8, all_threads, &path) {
                println!("{:<11} reference failed: {why}", s.name);
                continue;
            }
            (vec![("res", "32")], path)
        };
        let (prepared, cameras) = load(&s.path, &params);
        let reference = read_npy(&reference_path).expect("reference").data;
        let targets = match mitsuba.runs(&s.path, &params, &[64, 1024], all_threads, Some(&reference_path)) {
            Ok(t) => t,
            Err(why) => {
                println!("{:<11} Mitsuba failed: {why}", s.name);
                continue;
            }
        };
        let grid = spp_grid(1 << 16);
        let mut from = 0;
        for target in targets {
            let found = loop {
                let spp = grid[from];
                let r = run(&prepared, &cameras[0], spp, 7, Some(&reference));
                if r.relative_rmse <= target.relative_rmse || from + 1 == grid.len() {
                    break (spp, r);
                }
                from += 1;
            };
            println!(
                "{:<11} {:>11} {:>9.4} {:>10.4} {:>10.4} {:>8} {:>9.4} {:>9.4} {:>9.4} {:>9.2}x {:>9.2}x",
                s.name,
                target.spp,
                target.relative_rmse,
                target.seconds,
                target.cpu_seconds,
                found.0,
                found.1.relative_rmse,
                found.1.seconds,
                found.1.cpu_seconds,
                target.seconds / found.1.seconds,
                target.cpu_seconds / found.1.cpu_seconds.max(1e-9)
            );
        }
    }
}

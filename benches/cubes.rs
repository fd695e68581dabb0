//! Transient cubes on disk: for every bundled scene (the quick preset's film, time resolution,
//! spp and bounces, a few of its views), the bytes of the dense `.npy` against the compact
//! format's layouts (whole floats or byte planes, zstd levels 1, 3 and 9, tiles of 8, 16 and 32
//! pixels, and the lossy float16 values), and write and read speed in MB of dense data a wall
//! second and a CPU second (all threads; under load the CPU figure is the one to compare). For
//! float16, its error: the largest and the mean relative error over the bins that are not zero,
//! and the default separation's PSNR against the exact split from the float32 and the float16
//! cube. Then the paper-sized case: toy_loader at 256×256 with 1000 bins, a few views rendered
//! and extrapolated to 200.
//!
//! `cargo bench --bench cubes`; the README's Benchmarks section quotes a run with its load.
//! Speeds on a shared machine are pessimistic; the table prints the load average before and
//! after.

use std::path::{Path, PathBuf};
use std::time::Instant;

use scene2nerf::cubes::{CompactWriter, Cube, CubeFormat, CubeReader, Encoding, Layout, Precision};
use scene2nerf::io;
use scene2nerf::pipeline::run::{object_bounds, place_cameras, Preset};
use scene2nerf::pipeline::{bundled, input};
use scene2nerf::render::{self, RenderOptions, WindowSpec};
use scene2nerf::transient::separation::{self, Method, Noise};

/// Writes `cube` compact in `tile`×`tile` tiles with `layout`, tiles in parallel as the renderer
/// writes them; returns the file's size.
fn write_compact(path: &Path, cube: &Cube, layout: Layout, tile: usize) -> u64 {
    use rayon::prelude::*;
    let t = tile;
    let w = CompactWriter::create(path, cube.height, cube.width, cube.bins, (t, t), layout).unwrap();
    let tiles: Vec<(usize, usize)> =
        (0..cube.height).step_by(t).flat_map(|r| (0..cube.width).step_by(t).map(move |c| (r, c))).collect();
    tiles.par_iter().for_each(|&(r0, c0)| {
        let (r1, c1) = ((r0 + t).min(cube.height), (c0 + t).min(cube.width));
        let mut data = Vec::with_capacity((r1 - r0) * (c1 - c0) * cube.bins);
        for r in r0..r1 {
            data.extend_from_slice(&cube.data[(r * cube.width + c0) * cube.bins..(r * cube.width + c1) * cube.bins]);
        }
        w.write_tile(r0..r1, c0..c1, &data).unwrap();
    });
    w.finish().unwrap()
}

/// Renders `views` views of a bundled scene as dense cubes into `dir`; returns their view folders.
fn render_scene(name: &str, dir: &Path, views: usize, size: Option<(u32, u32, usize)>) -> Vec<PathBuf> {
    let preset = Preset::quick();
    let input = input::resolve(Some(name), dir, None).unwrap();
    let mut scene = scene2nerf::scene::load(&input.scene_path, &[]).unwrap();
    scene.sensors.clear();
    let bounds = object_bounds(&input, &scene).unwrap();
    let half_diagonal = 0.5 * (bounds.1 - bounds.0).as_dvec3().length();
    let mut preset_here = preset.clone();
    if let Some((w, h, _)) = size {
        (preset_here.width, preset_here.height) = (w, h);
    }
    let cameras = place_cameras(&input, bounds, &preset_here, 0).unwrap();
    let step = (cameras.len() / views).max(1);
    let picked: Vec<_> = cameras.iter().step_by(step).take(views).cloned().collect();
    let window = match size {
        // 1000 bins over the range the scene's paths cover (start and width derived).
        Some((_, _, bins)) => WindowSpec { temporal_bins: Some(bins as u32), ..Default::default() },
        None => WindowSpec { bin_width_opl: Some(preset.bin_width_rel * half_diagonal), ..Default::default() },
    };
    let options = RenderOptions {
        spp: if size.is_some() { 32 } else { preset.spp },
        depth: Some(preset.depth),
        window,
        progress: false,
        cube_format: CubeFormat::Npy,
        ..RenderOptions::default()
    };
    let out = dir.join("render");
    render::render(&scene, &picked, &options, &out).unwrap();
    (0..picked.len()).map(|i| out.join(render::view_dir_name(i, picked.len()))).collect()
}

/// One compact layout of the table: its encoding, zstd level and tile edge.
struct Variant {
    name: &'static str,
    layout: Layout,
    tile: usize,
}

const fn variant(name: &'static str, encoding: Encoding, level: i32, tile: usize) -> Variant {
    Variant { name, layout: Layout { encoding, level }, tile }
}

const VARIANTS: [Variant; 10] = [
    variant("floats z1 t16", Encoding::Floats, 1, 16),
    variant("floats z3 t16", Encoding::Floats, 3, 16),
    variant("floats z9 t16", Encoding::Floats, 9, 16),
    variant("floats z1 t8", Encoding::Floats, 1, 8),
    variant("floats z1 t32", Encoding::Floats, 1, 32),
    variant("planes z1 t16", Encoding::BytePlanes, 1, 16),
    variant("planes z3 t16", Encoding::BytePlanes, 3, 16),
    variant("planes z9 t16", Encoding::BytePlanes, 9, 16),
    variant("float16 z1 t16", Encoding::Float16, 1, 16),
    variant("float16 z3 t16", Encoding::Float16, 3, 16),
];

/// The float16 error of one scene: over bins whose float32 value is not zero.
#[derive(Default)]
struct HalfError {
    max_rel: f64,
    sum_rel: f64,
    bins: u64,
    /// Σ PSNR of (direct, indirect) from the float32 and the float16 cube, and the views.
    psnr32: [f64; 2],
    psnr16: [f64; 2],
    max_psnr_change: f64,
    views: usize,
}

/// Wall and CPU seconds (all threads) of a timed part.
#[derive(Clone, Copy, Default)]
struct Seconds {
    wall: f64,
    cpu: f64,
}

/// The CPU seconds this process has used on all its threads.
fn cpu_seconds() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `t` is a valid out-pointer for the call.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// Runs `f`, adding its wall and CPU seconds to `into`.
fn timed<T>(into: &mut Seconds, f: impl FnOnce() -> T) -> T {
    let (clock, cpu) = (Instant::now(), cpu_seconds());
    let out = f();
    into.wall += clock.elapsed().as_secs_f64();
    into.cpu += cpu_seconds() - cpu;
    out
}

struct Row {
    dense: u64,
    bytes: Vec<u64>,
    write: Vec<Seconds>,
    read: Vec<Seconds>,
    dense_write: Seconds,
    dense_read: Seconds,
    half: HalfError,
}

/// A view's exact image `name` as one channel (the EXR's R; the render writes R = G = B).
fn grey_exr(view: &Path, name: &str) -> io::Image {
    let rgba = io::read_exr(&view.join(name)).unwrap();
    let data = rgba.data.chunks_exact(rgba.channels).map(|p| p[0]).collect();
    io::Image { width: rgba.width, height: rgba.height, channels: 1, data }
}

/// The exact (direct, indirect) images of every view and the white level over them.
fn exact_images(views: &[PathBuf]) -> (Vec<(io::Image, io::Image)>, f32) {
    let exact: Vec<(io::Image, io::Image)> =
        views.iter().map(|v| (grey_exr(v, "direct_gt.exr"), grey_exr(v, "indirect_gt.exr"))).collect();
    let steady: Vec<f32> =
        exact.iter().flat_map(|(d, i)| d.data.iter().zip(&i.data).map(|(a, b)| a + b).collect::<Vec<_>>()).collect();
    (exact, separation::white_level(&steady))
}

/// PSNR of the default separation of `cube` against the exact split, (direct, indirect).
fn separation_psnr(cube: &Cube, exact: &(io::Image, io::Image), white: f32) -> [f64; 2] {
    let (direct, indirect) = separation::split_cube(&Method::DEFAULT, cube, &Noise::CLEAN);
    let psnr = |a: &io::Image, b: &io::Image| separation::score(a, b, white).psnr.unwrap_or(f64::INFINITY);
    [psnr(&direct, &exact.0), psnr(&indirect, &exact.1)]
}

fn measure(views: &[PathBuf], scratch: &Path) -> Row {
    let mut row = Row {
        dense: 0,
        bytes: vec![0; VARIANTS.len()],
        write: vec![Seconds::default(); VARIANTS.len()],
        read: vec![Seconds::default(); VARIANTS.len()],
        dense_write: Seconds::default(),
        dense_read: Seconds::default(),
        half: HalfError::default(),
    };
    let (exact, white) = exact_images(views);
    for (view, exact) in views.iter().zip(&exact) {
        let path = view.join("transient.npy");
        let cube = timed(&mut row.dense_read, || CubeReader::open(&path, "bench").unwrap().read_all().unwrap());
        row.dense += std::fs::metadata(&path).unwrap().len();
        timed(&mut row.dense_write, || {
            scene2nerf::cubes::write_cube(&scratch.join("d.npy"), CubeFormat::Npy, &cube, 16).unwrap()
        });
        let psnr32 = separation_psnr(&cube, exact, white);
        for (i, v) in VARIANTS.iter().enumerate() {
            let file = scratch.join(format!("c{i}.cube"));
            row.bytes[i] += timed(&mut row.write[i], || write_compact(&file, &cube, v.layout, v.tile));
            let reader = CubeReader::open(&file, "bench").unwrap();
            let back = timed(&mut row.read[i], || reader.read_all().unwrap());
            if reader.precision() == Precision::Float32 {
                assert!(back.data.iter().zip(&cube.data).all(|(a, b)| a.to_bits() == b.to_bits()), "lossless");
                continue;
            }
            if v.layout != Layout::with_precision(Precision::Float16) {
                continue;
            }
            let h = &mut row.half;
            for (&x, &r) in back.data.iter().zip(&cube.data) {
                if r != 0.0 {
                    let rel = ((x as f64 - r as f64) / r as f64).abs();
                    h.max_rel = h.max_rel.max(rel);
                    h.sum_rel += rel;
                    h.bins += 1;
                }
            }
            let psnr16 = separation_psnr(&back, exact, white);
            for k in 0..2 {
                h.psnr32[k] += psnr32[k];
                h.psnr16[k] += psnr16[k];
                h.max_psnr_change = h.max_psnr_change.max((psnr16[k] - psnr32[k]).abs());
            }
            h.views += 1;
        }
    }
    row
}

fn print(name: &str, row: &Row) {
    let mb = row.dense as f64 / 1e6;
    let speed = |s: Seconds| format!("{:>5.0} MB/s {:>5.0} MB/CPU-s", mb / s.wall, mb / s.cpu.max(1e-9));
    println!(
        "{name:<13} dense .npy     {:>9.2} MB              write {}  read {}",
        mb,
        speed(row.dense_write),
        speed(row.dense_read)
    );
    for (i, v) in VARIANTS.iter().enumerate() {
        println!(
            "{:<13} {:<14} {:>9.3} MB ({:>5.2} %)  write {}  read {}",
            "",
            v.name,
            row.bytes[i] as f64 / 1e6,
            100.0 * row.bytes[i] as f64 / row.dense as f64,
            speed(row.write[i]),
            speed(row.read[i])
        );
    }
    let h = &row.half;
    let n = h.views.max(1) as f64;
    println!(
        "{:<12} float16 error: relative max {:.2e} mean {:.2e} over {} non-zero bins; separation PSNR \
         direct {:.4} -> {:.4} dB, indirect {:.4} -> {:.4} dB (float32 -> float16, mean of {} views), \
         largest change {:.2e} dB",
        "",
        h.max_rel,
        h.sum_rel / h.bins.max(1) as f64,
        h.bins,
        h.psnr32[0] / n,
        h.psnr16[0] / n,
        h.psnr32[1] / n,
        h.psnr16[1] / n,
        h.views,
        h.max_psnr_change
    );
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map_or("unknown".into(), |s| s.split(' ').take(3).collect::<Vec<_>>().join(" "))
}

fn main() {
    let scratch = tempfile::tempdir().unwrap();
    println!("load average {}; {} threads", load(), rayon::current_num_threads());
    println!(
        "quick preset (48×48 film, 256 spp, 3 bounces), 4 views a scene; MB of dense data a wall second and a CPU \
         second, all threads"
    );
    println!("layouts: floats/planes/float16 values, zN = zstd level N, tN = N×N-pixel tiles (one zstd frame each)");
    for b in bundled::BUNDLED {
        let dir = scratch.path().join(b.name);
        let views = render_scene(b.name, &dir, 4, None);
        print(b.name, &measure(&views, &dir));
    }
    let views = 2;
    println!("\ntoy_loader at 256×256, 1000 bins, 32 spp: {views} views, extrapolated to 200");
    let dir = scratch.path().join("large");
    let rendered = render_scene("toy_loader", &dir, views, Some((256, 256, 1000)));
    let row = measure(&rendered, &dir);
    print("toy_loader", &row);
    let scale = 200.0 / views as f64;
    let default = VARIANTS.iter().position(|v| v.layout == Layout::DEFAULT && v.tile == 16).unwrap();
    println!(
        "200 views: dense {:.1} GB, compact ({}) {:.2} GB = {:.2} % of dense",
        row.dense as f64 * scale / 1e9,
        VARIANTS[default].name,
        row.bytes[default] as f64 * scale / 1e9,
        100.0 * row.bytes[default] as f64 / row.dense as f64
    );
    let half = VARIANTS.iter().position(|v| v.layout == Layout::with_precision(Precision::Float16)).unwrap();
    println!("200 views in {}: {:.2} GB", VARIANTS[half].name, row.bytes[half] as f64 * scale / 1e9);
    println!("load average {}", load());
}

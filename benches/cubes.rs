//! Transient cubes on disk: for every bundled scene (the quick preset's film, time resolution,
//! spp and bounces, a few of its views), the bytes of the dense `.npy` against the compact
//! format's layouts (spans + zstd, with and without byte planes, at two zstd levels), and write
//! and read speed in MB/s of dense data (all threads). Then the paper-sized case: toy_loader at
//! 256×256 with 1000 bins, a few views rendered and extrapolated to 200.
//!
//! `cargo bench --bench cubes`; the README's Benchmarks section quotes a run with its load.

use std::path::Path;
use std::time::Instant;

use scene2nerf::cubes::{CompactWriter, Cube, CubeFormat, CubeReader, Layout};
use scene2nerf::pipeline::run::{object_bounds, place_cameras, Preset};
use scene2nerf::pipeline::{bundled, input};
use scene2nerf::render::{self, RenderOptions, WindowSpec};

/// Writes `cube` compact in 16×16 tiles (the renderer's default tile) with `layout`.
fn write_compact(path: &Path, cube: &Cube, layout: Layout) -> u64 {
    use rayon::prelude::*;
    let t = 16;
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

/// Renders `views` views of a bundled scene as dense cubes into `dir`; returns their paths.
fn render_scene(name: &str, dir: &Path, views: usize, size: Option<(u32, u32, usize)>) -> Vec<std::path::PathBuf> {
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
        // 1000 bins over the range the quick preset's bins would cover.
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
    (0..picked.len()).map(|i| out.join(render::view_dir_name(i, picked.len())).join("transient.npy")).collect()
}

struct Row {
    dense: u64,
    bytes: Vec<u64>,
    write_s: Vec<f64>,
    read_s: Vec<f64>,
    dense_write_s: f64,
    dense_read_s: f64,
}

const LAYOUTS: [(&str, Layout); 4] = [
    ("spans+zstd1", Layout { byte_planes: false, level: 1 }),
    ("spans+zstd3", Layout { byte_planes: false, level: 3 }),
    ("planes+zstd1", Layout { byte_planes: true, level: 1 }),
    ("planes+zstd3", Layout { byte_planes: true, level: 3 }),
];

fn measure(cubes: &[std::path::PathBuf], scratch: &Path) -> Row {
    let mut row = Row {
        dense: 0,
        bytes: vec![0; LAYOUTS.len()],
        write_s: vec![0.0; LAYOUTS.len()],
        read_s: vec![0.0; LAYOUTS.len()],
        dense_write_s: 0.0,
        dense_read_s: 0.0,
    };
    for path in cubes {
        let clock = Instant::now();
        let cube = CubeReader::open(path, "bench").unwrap().read_all().unwrap();
        row.dense_read_s += clock.elapsed().as_secs_f64();
        row.dense += std::fs::metadata(path).unwrap().len();
        let clock = Instant::now();
        scene2nerf::cubes::write_cube(&scratch.join("d.npy"), CubeFormat::Npy, &cube, 16).unwrap();
        row.dense_write_s += clock.elapsed().as_secs_f64();
        for (i, (_, layout)) in LAYOUTS.iter().enumerate() {
            let file = scratch.join(format!("c{i}.cube"));
            let clock = Instant::now();
            row.bytes[i] += write_compact(&file, &cube, *layout);
            row.write_s[i] += clock.elapsed().as_secs_f64();
            let clock = Instant::now();
            let back = CubeReader::open(&file, "bench").unwrap().read_all().unwrap();
            row.read_s[i] += clock.elapsed().as_secs_f64();
            assert!(back.data.iter().zip(&cube.data).all(|(a, b)| a.to_bits() == b.to_bits()), "lossless");
        }
    }
    row
}

fn print(name: &str, row: &Row) {
    let mb = row.dense as f64 / 1e6;
    println!(
        "{name:<14} dense {:>8.2} MB  write {:>6.0} MB/s  read {:>6.0} MB/s",
        mb,
        mb / row.dense_write_s,
        mb / row.dense_read_s
    );
    for (i, (layout, _)) in LAYOUTS.iter().enumerate() {
        println!(
            "{:<14} {layout:<13} {:>8.3} MB ({:>5.2} % of dense)  write {:>6.0} MB/s  read {:>6.0} MB/s",
            "",
            row.bytes[i] as f64 / 1e6,
            100.0 * row.bytes[i] as f64 / row.dense as f64,
            mb / row.write_s[i],
            mb / row.read_s[i]
        );
    }
}

fn main() {
    let scratch = tempfile::tempdir().unwrap();
    println!("quick preset (48×48 film), 4 views a scene; MB/s of dense data, all threads");
    for b in bundled::BUNDLED {
        let dir = scratch.path().join(b.name);
        let cubes = render_scene(b.name, &dir, 4, None);
        print(b.name, &measure(&cubes, &dir));
    }
    let views = 2;
    println!("\ntoy_loader at 256×256, 1000 bins, 32 spp: {views} views, extrapolated to 200");
    let dir = scratch.path().join("large");
    let cubes = render_scene("toy_loader", &dir, views, Some((256, 256, 1000)));
    let row = measure(&cubes, &dir);
    print("toy_loader", &row);
    let scale = 200.0 / views as f64;
    println!(
        "200 views: dense {:.1} GB, compact (planes+zstd3) {:.2} GB = {:.2} % of dense",
        row.dense as f64 * scale / 1e9,
        row.bytes[3] as f64 * scale / 1e9,
        100.0 * row.bytes[3] as f64 / row.dense as f64
    );
}

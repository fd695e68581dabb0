//! The parsers that read a user's bytes, as fuzz targets: each takes arbitrary bytes and must
//! answer with `Ok` or an error carrying a message, never a panic, an abort, a stack overflow or
//! a hang. Shared by the mutation driver (`examples/fuzz.rs`) and the property and regression
//! tests (`tests/fuzz.rs`), which include this file with `#[path]`.
//!
//! A target that reads files (meshes, images, scenes with includes, model files) gets its bytes
//! written to a scratch folder first, so the real loader, path handling included, is what runs.
//! Seeds are the repository's real fixtures plus a few files made here (an EXR, a model file)
//! for formats the fixtures lack; [`mutate`] derives inputs from them.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use scene2nerf::converters;

/// One parser under test.
pub struct Target {
    pub name: &'static str,
    /// Runs the parser on `bytes` inside `scratch` (an empty folder the target may write to).
    pub run: fn(bytes: &[u8], scratch: &Path) -> Result<(), String>,
    /// Fixture files (relative to the repository) that seed the mutations.
    pub seed_files: &'static [&'static str],
    /// Seeds made in code, for formats without a fixture.
    pub make_seeds: fn(scratch: &Path) -> Vec<Vec<u8>>,
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn no_seeds(_: &Path) -> Vec<Vec<u8>> {
    Vec::new()
}

/// `Err` with the whole context chain, which must say something.
fn message<E: std::fmt::Display>(err: E) -> String {
    let m = err.to_string();
    if m.trim().is_empty() {
        "<an error with an empty message>".to_string()
    } else {
        m
    }
}

fn chain(err: anyhow::Error) -> String {
    message(format!("{err:#}"))
}

fn write(scratch: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = scratch.join(name);
    std::fs::write(&path, bytes).expect("writing a fuzz input to the scratch folder");
    path
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn ply(bytes: &[u8], _: &Path) -> Result<(), String> {
    scene2nerf::scene::ply::parse(bytes).map(drop).map_err(chain)
}

fn obj(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "mesh.obj", bytes);
    scene2nerf::scene::obj::load_scene(&path).map(drop).map_err(chain)
}

fn gltf(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "scene.glb", bytes);
    scene2nerf::scene::gltf::load(&path).map(drop).map_err(chain)
}

/// A whole Mitsuba scene (XML, includes, sensors, shapes, BSDFs) through the scene loader.
fn mitsuba_scene(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "scene.xml", bytes);
    scene2nerf::scene::load(&path, &[]).map(drop).map_err(chain)
}

/// The converters crate's XML tree and sensors alone (what `convert` reads).
fn mitsuba_sensors(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let doc = converters::mitsuba::parse_str(&text(bytes), &scratch.join("sensors.xml"), &[]).map_err(message)?;
    converters::mitsuba::sensor::cameras(&doc).map(drop).map_err(message)
}

fn blender_poses(bytes: &[u8], _: &Path) -> Result<(), String> {
    converters::blender::parse(&text(bytes)).map(drop).map_err(message)
}

fn mitsuba_vectors(bytes: &[u8], _: &Path) -> Result<(), String> {
    converters::vec::parse(&text(bytes)).map(drop).map_err(message)
}

/// transforms.json of every flavour, as `convert` reads it (image size given: no PNG lookup).
fn transforms(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    converters::nerf::parse(&text(bytes), scratch, Some((8, 8))).map(drop).map_err(message)
}

/// transforms.json as the NeRF dataset reads it (cameras with intrinsics, no images).
fn nerf_dataset(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "transforms.json", bytes);
    scene2nerf::nerf::dataset::cameras_with_intrinsics(&path, Some(8), Some(8)).map(drop).map_err(chain)
}

fn exr(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "image.exr", bytes);
    scene2nerf::io::read_exr(&path).map(drop).map_err(chain)
}

fn exr_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    let mut image = scene2nerf::io::Image::new(5, 3, 3);
    for (i, v) in image.data.iter_mut().enumerate() {
        *v = i as f32 * 0.25;
    }
    let path = scratch.join("seed.exr");
    scene2nerf::io::write_exr(&path, &image).expect("writing the EXR seed");
    vec![std::fs::read(&path).expect("reading the EXR seed")]
}

fn png(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "image.png", bytes);
    scene2nerf::io::read_png(&path).map(drop).map_err(chain)
}

/// `.npy` arrays in memory.
fn npy(bytes: &[u8], _: &Path) -> Result<(), String> {
    scene2nerf::io::parse_npy(bytes).map(drop).map_err(chain)
}

/// A view's cube on disk, compact or `.npy`, through the one cube reader: opened and read whole.
fn cube(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "transient.cube", bytes);
    let reader = scene2nerf::cubes::CubeReader::open(&path, "0").map_err(chain)?;
    reader.read_all().map(drop).map_err(chain)
}

fn cube_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    let (height, width, bins) = (5, 7, 12);
    let data: Vec<f32> = (0..height * width * bins)
        .map(|i| if (i % bins) >= (i / bins) % 5 && (i % bins) < 4 + (i / bins) % 7 { i as f32 * 0.25 } else { 0.0 })
        .collect();
    let cube = scene2nerf::cubes::Cube::from_data(height, width, bins, data).expect("a seed cube");
    let path = scratch.join("seed.cube");
    scene2nerf::cubes::write_cube(&path, scene2nerf::cubes::CubeFormat::Compact, &cube, 2).expect("writing the seed");
    vec![std::fs::read(&path).expect("reading the cube seed")]
}

fn checkpoint(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "m.model", bytes);
    scene2nerf::nerf::checkpoint::load(&path).map(drop).map_err(chain)
}

fn checkpoint_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    let path = scratch.join("seed.model");
    let m = scene2nerf::nerf::model::Model::new(scene2nerf::nerf::model::ModelConfig::tiny(), 1, 1.0, false);
    scene2nerf::nerf::checkpoint::save(&path, &m, None).expect("writing the model seed");
    vec![std::fs::read(&path).expect("reading the model seed")]
}

/// A time-resolved model file (`train --transient`), as `render-nerf` and `eval` open it.
fn transient_checkpoint(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let path = write(scratch, "t.model", bytes);
    scene2nerf::nerf::transient::checkpoint::load(&path).map(drop).map_err(chain)
}

fn transient_checkpoint_seeds(scratch: &Path) -> Vec<Vec<u8>> {
    use scene2nerf::nerf::transient::{field::TimeModel, model, time};
    let config = model::TransientConfig {
        base: scene2nerf::nerf::model::ModelConfig::tiny(),
        time: TimeModel {
            axis: time::TimeAxis { bins: 40, start_opl: 1.0, bin_width_opl: 0.05 },
            basis: time::Basis::new(&[(0, 2.0), (4, 6.0)]),
            irf: time::Irf::gaussian(1.5),
            reference_distance: 2.0,
            view_bands: 4,
            spread: scene2nerf::nerf::transient::field::SampleSpread::Interval,
        },
        illumination: scene2nerf::render::Illumination::Coaxial,
        loss: time::HistogramLoss::PowerL2 { gamma: 2.0, epsilon: 1e-3 },
        image_weight: 0.1,
        arrival_weight: 1.0,
        distortion_weight: 0.01,
        rays_per_pixel: 4,
        split_prior_weight: 1.0,
        footprint_spread: false,
        space_carving_weight: 0.1,
        carve_free_space: true,
        opacity_weight: 0.5,
        opacity_fade: Some(0.25),
    };
    let path = scratch.join("seed.tmodel");
    // One ray a pixel with footprint spreads too: its header's flags and their check.
    let spread = model::TransientConfig { rays_per_pixel: 1, footprint_spread: true, ..config.clone() };
    scene2nerf::nerf::transient::checkpoint::save(&path, &model::TransientModel::new(spread, 1, 1.0), None)
        .expect("writing the spread transient model seed");
    let spread = std::fs::read(&path).expect("reading the spread transient model seed");
    let m = model::TransientModel::new(config, 1, 1.0);
    scene2nerf::nerf::transient::checkpoint::save(&path, &m, None).expect("writing the transient model seed");
    let bare = std::fs::read(&path).expect("reading the transient model seed");
    // With training state and an error map: the optional array's header entry and length.
    let state = scene2nerf::nerf::transient::trainer::TrainState {
        step: 2,
        seconds: 0.5,
        rays: 64,
        config: scene2nerf::nerf::trainer::TrainConfig::default(),
        dataset: "seed".into(),
        log: Vec::new(),
        loss_window: (0.0, 0),
    };
    let adam = scene2nerf::nerf::adam::Adam::new(m.field.n_params);
    scene2nerf::nerf::transient::checkpoint::save_with_error_map(&path, &m, Some((&state, &adam)), &[0.5, -1.0, 2.0])
        .expect("writing the transient model seed with an error map");
    vec![bare, std::fs::read(&path).expect("reading the transient model seed"), spread]
}

/// The Blender add-on's export folder: the manifest is the input; the mesh and poses it names
/// by default are real fixtures copied next to it.
fn manifest(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    let dir = scratch.join("export");
    if !dir.join("poses.json").exists() {
        std::fs::create_dir_all(&dir).expect("creating the export folder");
        for (from, to) in
            [("fixtures/bpy/nerf_ring.json", "poses.json"), ("fixtures/mitsuba/corner/wall_quad.obj", "mesh.obj")]
        {
            std::fs::copy(repo().join(from), dir.join(to)).expect("copying a manifest fixture");
        }
    }
    write(&dir, "scene2nerf_export.json", bytes);
    let run = scratch.join("run");
    scene2nerf::pipeline::input::resolve(Some(&dir.to_string_lossy()), &run, None).map(drop).map_err(chain)
}

fn manifest_seeds(_: &Path) -> Vec<Vec<u8>> {
    vec![br#"{"format": "scene2nerf-blender-export", "version": 1, "mesh": "mesh.obj",
"mesh_axes": {"forward": "-Z", "up": "Y"}, "poses": "poses.json", "object": "wall"}"#
        .to_vec()]
}

/// A render folder's render.json, as `separate` and `spad` open it.
fn render_json(bytes: &[u8], scratch: &Path) -> Result<(), String> {
    write(scratch, "render.json", bytes);
    scene2nerf::transient::layout::RenderDir::open(scratch).map(drop).map_err(chain)
}

fn render_json_seeds(_: &Path) -> Vec<Vec<u8>> {
    vec![br#"{"width": 4, "height": 3, "temporal_bins": 40, "start_opl": 0.5, "bin_width_opl": 0.01,
"views": [{"index": 0, "name": "view_0000", "dir": "view_0000"}]}"#
        .to_vec()]
}

/// Every target, in the order the driver runs them.
pub const TARGETS: &[Target] = &[
    Target { name: "ply", run: ply, seed_files: &["fixtures/scenes_extra/teapot_stanford.ply"], make_seeds: no_seeds },
    Target {
        name: "obj",
        run: obj,
        seed_files: &["fixtures/mitsuba/corner/wall_quad.obj", "scenes/toy_loader/grey.obj"],
        make_seeds: no_seeds,
    },
    Target { name: "gltf", run: gltf, seed_files: &["fixtures/bpy/scenes/suzanne_floor.glb"], make_seeds: no_seeds },
    Target {
        name: "mitsuba_scene",
        run: mitsuba_scene,
        seed_files: &["fixtures/mitsuba/plane/plane.xml", "fixtures/mitsuba/corner/corner.xml"],
        make_seeds: no_seeds,
    },
    Target {
        name: "mitsuba_sensors",
        run: mitsuba_sensors,
        seed_files: &["fixtures/mitsuba/plane/plane.xml", "fixtures/mitsuba/corner/corner.xml"],
        make_seeds: no_seeds,
    },
    Target {
        name: "blender_poses",
        run: blender_poses,
        seed_files: &["fixtures/bpy/nerf_ring.json", "fixtures/bpy/extreme_public.json"],
        make_seeds: no_seeds,
    },
    Target {
        name: "mitsuba_vectors",
        run: mitsuba_vectors,
        seed_files: &[],
        make_seeds: |_| {
            vec![b"0 0 5, 0 0 0, 0 1 0, 40, 0.01, 100, 64, 48, 0\n# a comment\n1,2,3,0,0,0,0,0,1,30,0.1,10,8,8,3\n"
                .to_vec()]
        },
    },
    Target {
        name: "transforms",
        run: transforms,
        seed_files: &["fixtures/bpy/nerf_ring_transforms.json", "fixtures/nerf/suzanne/transforms_test.json"],
        make_seeds: no_seeds,
    },
    Target {
        name: "nerf_dataset",
        run: nerf_dataset,
        seed_files: &["fixtures/nerf/suzanne/transforms_test.json", "fixtures/bpy/nerf_original_rig_transforms.json"],
        make_seeds: no_seeds,
    },
    Target { name: "exr", run: exr, seed_files: &[], make_seeds: exr_seeds },
    Target { name: "png", run: png, seed_files: &["fixtures/nerf/suzanne/test/r_1.png"], make_seeds: no_seeds },
    Target { name: "npy", run: npy, seed_files: &["fixtures/mitsuba/plane/steady_all.npy"], make_seeds: no_seeds },
    Target { name: "cube", run: cube, seed_files: &[], make_seeds: cube_seeds },
    Target { name: "checkpoint", run: checkpoint, seed_files: &[], make_seeds: checkpoint_seeds },
    Target {
        name: "transient_checkpoint",
        run: transient_checkpoint,
        seed_files: &[],
        make_seeds: transient_checkpoint_seeds,
    },
    Target { name: "manifest", run: manifest, seed_files: &[], make_seeds: manifest_seeds },
    Target { name: "render_json", run: render_json, seed_files: &[], make_seeds: render_json_seeds },
];

/// Every seed of `target`: its fixture files and the seeds it makes.
pub fn seeds(target: &Target, scratch: &Path) -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = target
        .seed_files
        .iter()
        .map(|f| std::fs::read(repo().join(f)).unwrap_or_else(|e| panic!("seed {f}: {e}")))
        .collect();
    out.extend((target.make_seeds)(scratch));
    out
}

/// SplitMix64: the mutations' random numbers, seeded explicitly so a run can be replayed.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        scene2nerf::converters::hash::mix64(self.0)
    }

    /// Uniform in 0..n (n ≥ 1).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Numbers that break parsers: huge counts, negative and fractional sizes, NaN and infinity
/// spelled as text, values just past integer widths.
pub const NASTY_NUMBERS: &[&str] = &[
    "0",
    "-1",
    "-5",
    "1e20",
    "1e308",
    "1000000000000",
    "4294967296",
    "18446744073709551615",
    "9223372036854775808",
    "4611686018427387904",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "Infinity",
    "0.5",
    "\"text\"",
    "null",
];

/// One mutation of `seed`, or of `seed` spliced with `other`: truncation (at a random length or
/// a power of two), bit flips, interesting bytes, a number replaced by a nasty one, a range
/// deleted, duplicated or repeated many times (deep nesting, huge lists).
pub fn mutate(seed: &[u8], other: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = seed.to_vec();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        let len = b.len();
        match rng.below(9) {
            0 => {
                let cut = if rng.below(2) == 0 { rng.below(len + 1) } else { (1usize << rng.below(20)).min(len) };
                b.truncate(cut);
            }
            1 if len > 0 => {
                let at = rng.below(len);
                b[at] ^= 1 << rng.below(8);
            }
            2 if len > 0 => {
                let at = rng.below(len);
                b[at] = [0x00, 0xff, 0x7f, 0x80, b'<', b'>', b'"', b'\n', b'$', b'{', b'['][rng.below(11)];
            }
            3 => {
                // Replace the digits of a number near a random place with a nasty number.
                let start = rng.below(len + 1);
                if let Some(at) = b[start..].iter().position(|c| c.is_ascii_digit()).map(|p| p + start) {
                    let end = at + b[at..].iter().take_while(|c| c.is_ascii_digit() || **c == b'.').count();
                    let nasty = NASTY_NUMBERS[rng.below(NASTY_NUMBERS.len())].as_bytes();
                    b.splice(at..end, nasty.iter().copied());
                }
            }
            4 if len > 0 => {
                let at = rng.below(len);
                let n = 1 + rng.below((len - at).min(64));
                b.drain(at..at + n);
            }
            5 if len > 0 => {
                // Repeat a short range many times: deep nesting, long lists, huge headers.
                let at = rng.below(len);
                let n = 1 + rng.below((len - at).min(16));
                let piece = b[at..at + n].to_vec();
                let times = 1 << rng.below(17);
                let repeated: Vec<u8> = piece.iter().copied().cycle().take(n * times).collect();
                b.splice(at..at, repeated);
            }
            6 if !other.is_empty() => {
                let at = rng.below(len + 1);
                let from = rng.below(other.len());
                let n = 1 + rng.below((other.len() - from).min(256));
                b.splice(at..at, other[from..from + n].iter().copied());
            }
            7 => {
                let at = rng.below(len + 1);
                let value = [0u32, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000][rng.below(5)];
                let bytes = if rng.below(2) == 0 { value.to_le_bytes() } else { value.to_be_bytes() };
                let end = (at + 4).min(len);
                b.splice(at..end, bytes);
            }
            _ => {
                let at = rng.below(len + 1);
                let n = rng.below(32);
                let noise: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                b.splice(at..at, noise);
            }
        }
    }
    b
}

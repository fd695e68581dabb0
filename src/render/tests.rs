//! Tests of the whole renderer: closed-form scenes, invariants (Σ_t = steady, energy, thread
//! count), the Mitsuba 3 + mitransient references in fixtures/mitsuba, and stiff cases.

use std::path::{Path, PathBuf};

use glam::{DMat4, DVec3, Vec3};

use super::integrator::TraceStats;
use super::output::render_tiles;
use super::*;
use crate::converters::{Camera, Intrinsics};
use crate::io::{read_npy, Image};
use crate::scene::{Material, Mesh, Texture};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(rel)
}

/// A rendered view held in memory (small views only).
struct Cube {
    width: usize,
    height: usize,
    bins: usize,
    data: Vec<f32>,
    steady: Image,
    direct: Image,
    indirect: Image,
    stats: TraceStats,
}

impl Cube {
    fn pixel(&self, row: usize, col: usize) -> &[f32] {
        let at = (row * self.width + col) * self.bins;
        &self.data[at..at + self.bins]
    }
}

fn render_cube(prepared: &Prepared, camera: &Camera, spp: u32, seed: u64, tile: u32) -> Cube {
    let integrator = prepared.integrator();
    let view = ViewCamera::new(camera, 0);
    let (w, h) = (camera.intrinsics.width as usize, camera.intrinsics.height as usize);
    let bins = prepared.window.temporal_bins as usize;
    let data = std::sync::Mutex::new(vec![0.0f32; w * h * bins]);
    let (images, stats) = render_tiles(&integrator, &view, spp, seed, tile, None, None, |t| {
        let mut data = data.lock().unwrap();
        let cols = (t.tile.col1 - t.tile.col0) as usize;
        for (r, row) in (t.tile.row0..t.tile.row1).enumerate() {
            let at = (row as usize * w + t.tile.col0 as usize) * bins;
            data[at..at + cols * bins].copy_from_slice(&t.transient[r * cols * bins..(r + 1) * cols * bins]);
        }
        Ok(())
    })
    .unwrap();
    Cube {
        width: w,
        height: h,
        bins,
        data: data.into_inner().unwrap(),
        steady: images.steady,
        direct: images.direct,
        indirect: images.indirect,
        stats,
    }
}

/// A camera at `origin` looking at `target` (NeRF convention: −Z forward, +Y up).
fn look_at(origin: DVec3, target: DVec3, up: DVec3, width: u32, height: u32, fov_x_deg: f64) -> Camera {
    let forward = (target - origin).normalize();
    let right = forward.cross(up).normalize();
    let true_up = right.cross(forward);
    let world_from_camera =
        DMat4::from_cols(right.extend(0.0), true_up.extend(0.0), (-forward).extend(0.0), origin.extend(1.0));
    Camera {
        name: "test".into(),
        world_from_camera,
        intrinsics: Intrinsics::from_fov_x(width, height, fov_x_deg.to_radians()),
        near_clip: 0.0,
        far_clip: f64::INFINITY,
    }
}

fn quad(name: &str, corners: [Vec3; 4], material: usize) -> Mesh {
    Mesh {
        name: name.into(),
        positions: corners.to_vec(),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        material,
        ..Mesh::default()
    }
}

fn diffuse(albedo: f32, twosided: bool) -> Material {
    Material::Diffuse { reflectance: Texture::Constant([albedo; 3]), twosided }
}

fn options(spp: u32, depth: Option<Depth>, window: WindowSpec) -> RenderOptions {
    RenderOptions { spp, depth, window, progress: false, ..RenderOptions::default() }
}

/// Pearson correlation of two equally long sequences (0 when either is constant).
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa > 0.0 && sbb > 0.0 {
        sab / (saa * sbb).sqrt()
    } else {
        0.0
    }
}

fn relative_l1(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / b.iter().map(|y| y.abs()).sum::<f64>()
}

/// The agreement numbers between our cube and a Mitsuba reference (H, W, T, 1).
struct Agreement {
    steady_l1: f64,
    total_corr: f64,
    total_l1: f64,
    median_pixel_corr: f64,
}

fn agreement(ours: &Cube, reference: &crate::io::Array) -> Agreement {
    assert_eq!(reference.shape, vec![ours.height, ours.width, ours.bins, 1]);
    let bins = ours.bins;
    let ours_steady: Vec<f64> = ours.steady.data.iter().map(|&v| v as f64).collect();
    let ref_steady: Vec<f64> = reference.data.chunks_exact(bins).map(|p| p.iter().map(|&v| v as f64).sum()).collect();
    let mut ours_total = vec![0.0f64; bins];
    let mut ref_total = vec![0.0f64; bins];
    let mut corrs = Vec::new();
    for (p, r) in ours.data.chunks_exact(bins).zip(reference.data.chunks_exact(bins)) {
        for k in 0..bins {
            ours_total[k] += p[k] as f64;
            ref_total[k] += r[k] as f64;
        }
        let rp: Vec<f64> = r.iter().map(|&v| v as f64).collect();
        if rp.iter().any(|&v| v > 0.0) {
            let pp: Vec<f64> = p.iter().map(|&v| v as f64).collect();
            corrs.push(correlation(&pp, &rp));
        }
    }
    corrs.sort_by(f64::total_cmp);
    Agreement {
        steady_l1: relative_l1(&ours_steady, &ref_steady),
        total_corr: correlation(&ours_total, &ref_total),
        total_l1: relative_l1(&ours_total, &ref_total),
        median_pixel_corr: corrs.get(corrs.len() / 2).copied().unwrap_or(0.0),
    }
}

/// Loads a Mitsuba fixture scene with `max_depth` and renders its own sensor at `spp`.
fn render_fixture(name: &str, max_depth: i32, spp: u32) -> (Cube, Prepared) {
    let path = fixture(&format!("mitsuba/{name}/{name}.xml"));
    let scene = crate::scene::load(&path, &[("max_depth".into(), max_depth.to_string())]).unwrap();
    let cameras: Vec<Camera> = scene.sensors.iter().map(|s| s.camera.clone()).collect();
    let opts = options(spp, None, WindowSpec::default());
    let prepared = Prepared::new(&scene, &cameras, &opts).unwrap();
    (render_cube(&prepared, &cameras[0], spp, 1, 16), prepared)
}

#[test]
fn mitsuba_plane_agrees_at_4096_spp() {
    mitsuba_all_depths_agree("plane");
}

#[test]
fn mitsuba_corner_agrees_at_4096_spp() {
    mitsuba_all_depths_agree("corner");
}

/// The numbers against the 262,144-spp reference, all depths. Mitsuba re-rendered at
/// 4096 spp with another seed reaches steady L1 0.4–0.6 %, total correlation 0.99997 and
/// per-pixel median 0.999, so the thresholds leave room for Monte Carlo noise only.
fn mitsuba_all_depths_agree(name: &str) {
    {
        let (ours, prepared) = render_fixture(name, -1, 4096);
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(fixture(&format!("mitsuba/{name}/meta.json"))).unwrap())
                .unwrap();
        // The film's window is honoured exactly.
        assert_eq!(prepared.window.temporal_bins as u64, meta["film"]["temporal_bins"].as_u64().unwrap());
        let reference = read_npy(&fixture(&format!("mitsuba/{name}/transient_all.npy"))).unwrap();
        let a = agreement(&ours, &reference);
        eprintln!(
            "{name}: steady L1 {:.4}, total corr {:.6}, total L1 {:.4}, median pixel corr {:.4}",
            a.steady_l1, a.total_corr, a.total_l1, a.median_pixel_corr
        );
        assert!(a.steady_l1 <= 0.02, "{name}: steady relative L1 {}", a.steady_l1);
        assert!(a.total_corr >= 0.9995, "{name}: total transient correlation {}", a.total_corr);
        assert!(a.total_l1 <= 0.02, "{name}: total transient relative L1 {}", a.total_l1);
        assert!(a.median_pixel_corr >= 0.99, "{name}: median per-pixel correlation {}", a.median_pixel_corr);
        assert_eq!(ours.stats.non_finite_dropped, 0);
    }
}

#[test]
fn mitsuba_direct_only_agrees_in_image_and_mean_arrival_time() {
    for name in ["plane", "corner"] {
        let (ours, prepared) = render_fixture(name, 2, 4096);
        assert_eq!(prepared.depth, Depth::Bounces(1), "Mitsuba's max_depth 2 is one bounce");
        let reference = read_npy(&fixture(&format!("mitsuba/{name}/transient_direct.npy"))).unwrap();
        let a = agreement(&ours, &reference);
        assert!(a.steady_l1 <= 0.02, "{name}: direct image relative L1 {}", a.steady_l1);
        // Mean arrival time per lit pixel, in bins: Σ k·h_k / Σ h_k.
        let bins = ours.bins;
        let mean_bin = |h: &[f32]| {
            let s: f64 = h.iter().map(|&v| v as f64).sum();
            (s > 0.0).then(|| h.iter().enumerate().map(|(k, &v)| k as f64 * v as f64).sum::<f64>() / s)
        };
        let (mut lit, mut within) = (0, 0);
        for (p, r) in ours.data.chunks_exact(bins).zip(reference.data.chunks_exact(bins)) {
            if let Some(mr) = mean_bin(r) {
                lit += 1;
                within += mean_bin(p).is_some_and(|mp| (mp - mr).abs() <= 1.0) as usize;
            }
        }
        let fraction = within as f64 / lit as f64;
        eprintln!(
            "{name} direct: image L1 {:.4}, mean arrival within one bin on {:.2} % of {lit} pixels",
            a.steady_l1,
            100.0 * fraction
        );
        assert!(fraction >= 0.98, "{name}: mean arrival within one bin on only {:.2} %", 100.0 * fraction);
        assert!(ours.indirect.data.iter().all(|&v| v == 0.0), "{name}: direct-only has no indirect light");
    }
}

/// The plane scene of fixtures/mitsuba built by hand: a 3×3 diffuse square at z = 0 facing a
/// camera at height `d`, everything scaled by `scale`.
fn plane_scene(d: f64, albedo: f32, scale: f32) -> (Scene, Camera) {
    let s = 1.5 * scale;
    let mesh =
        quad("plane", [Vec3::new(-s, -s, 0.0), Vec3::new(s, -s, 0.0), Vec3::new(s, s, 0.0), Vec3::new(-s, s, 0.0)], 0);
    let scene = Scene { meshes: vec![mesh], materials: vec![diffuse(albedo, false)], ..Scene::default() };
    let k = scale as f64;
    let camera = look_at(DVec3::new(0.0, 0.0, d * k), DVec3::ZERO, DVec3::Y, 16, 16, 40.0);
    (scene, camera)
}

/// The ray angle θ (from the optical axis) through pixel (row, col)'s centre.
fn pixel_cos(camera: &Camera, row: u32, col: u32) -> f64 {
    camera.pixel_ray(row, col, 0.5, 0.5).dot(camera.forward())
}

#[test]
fn analytic_plane_peak_at_two_d_over_cos_and_radiance_matches_closed_form() {
    let d = 2.0;
    let (scene, camera) = plane_scene(d, 0.8, 1.0);
    let window = WindowSpec { temporal_bins: Some(400), start_opl: Some(3.95), bin_width_opl: Some(0.002) };
    let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &options(1024, None, window)).unwrap();
    let cube = render_cube(&prepared, &camera, 1024, 3, 8);
    let w = prepared.window;
    for row in 0..16 {
        for col in 0..16 {
            let cos = pixel_cos(&camera, row, col);
            let r = d / cos;
            let h = cube.pixel(row as usize, col as usize);
            let peak = (0..h.len()).max_by(|&a, &b| h[a].total_cmp(&h[b])).unwrap();
            let peak_opl = w.start_opl + (peak as f64 + 0.5) * w.bin_width_opl;
            // A pixel spans a range of ranges r: at the image edge 2.5° of pixel is 0.09 of OPL
            // (45 bins). The peak lies within one bin of that range, [2 r_min, 2 r_max], which
            // is 2·d/cos θ within one bin wherever the range is narrower than a bin.
            let range_at = |u: f64, v: f64| d * camera.intrinsics.direction_camera(u, v).length();
            let k = camera.intrinsics;
            let (u0, v0) = (col as f64, row as f64);
            let closest = range_at(k.cx.clamp(u0, u0 + 1.0), k.cy.clamp(v0, v0 + 1.0));
            let farthest = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
                .iter()
                .map(|(a, b)| range_at(u0 + a, v0 + b))
                .fold(0.0, f64::max);
            let tol = 1.5 * w.bin_width_opl;
            assert!(
                peak_opl >= 2.0 * closest - tol && peak_opl <= 2.0 * farthest + tol,
                "pixel ({row},{col}): peak {peak_opl} outside [{}, {}]",
                2.0 * closest,
                2.0 * farthest
            );
            if 2.0 * (farthest - closest) < w.bin_width_opl {
                assert!((peak_opl - 2.0 * r).abs() <= tol, "pixel ({row},{col}): peak {peak_opl} vs {}", 2.0 * r);
            }
            // L = ρ·I·d/(π r³) at the pixel centre; the pixel average differs by the curvature of
            // r⁻³ over the pixel (< 0.1 % here) and 1024 stratified samples add < 0.1 % noise:
            // 0.5 % holds both with margin.
            let expected = 0.8 * d / (std::f64::consts::PI * r * r * r);
            let got = cube.steady.data[(row * 16 + col) as usize] as f64;
            assert!((got / expected - 1.0).abs() < 5e-3, "pixel ({row},{col}): {got} vs closed form {expected}");
        }
    }
    // A single plane has no interreflection.
    assert!(cube.indirect.data.iter().all(|&v| v == 0.0));
}

#[test]
fn histograms_sum_to_steady_and_direct_plus_indirect_is_steady() {
    let (cube, _) = render_fixture("corner", -1, 64);
    for p in 0..cube.width * cube.height {
        let h = &cube.data[p * cube.bins..(p + 1) * cube.bins];
        let sum: f64 = h.iter().map(|&v| v as f64).sum();
        let steady = cube.steady.data[p] as f64;
        // Steady is this very sum, rounded once to f32.
        assert!((sum - steady).abs() <= 1e-7 * steady.max(1e-30), "pixel {p}: Σ_t {sum} vs steady {steady}");
        let split = cube.direct.data[p] as f64 + cube.indirect.data[p] as f64;
        // The split images are accumulated apart in f64: they differ from the f32 bins by
        // rounding only (≤ 300 bins · 2⁻²⁴ relative).
        assert!((split - steady).abs() <= 3e-5 * steady.max(1e-30), "pixel {p}: direct + indirect {split} vs {steady}");
        assert!(h.iter().all(|v| v.is_finite() && *v >= 0.0));
    }
}

#[test]
fn energy_never_grows_with_bounces_for_albedo_below_one() {
    let path = fixture("mitsuba/corner/corner.xml");
    let scene = crate::scene::load(&path, &[]).unwrap();
    let camera = scene.sensors[0].camera.clone();
    let mut totals = Vec::new();
    for bounces in 1..=6 {
        let opts = options(128, Some(Depth::Bounces(bounces)), WindowSpec::default());
        let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &opts).unwrap();
        let cube = render_cube(&prepared, &camera, 128, 5, 16);
        let e = cube.stats.energy_in_window + cube.stats.energy_outside_window;
        totals.push(e);
    }
    let increments: Vec<f64> = std::iter::once(totals[0]).chain(totals.windows(2).map(|w| w[1] - w[0])).collect();
    eprintln!("energy per bounce: {increments:?}");
    // Same seed: each depth adds its bounce's light to the same paths, so increments are exact
    // per-bounce energies; with albedo 0.8 each is well below the previous one.
    for k in 1..increments.len() {
        assert!(increments[k] >= 0.0 && increments[k] < increments[k - 1], "bounce {}: {increments:?}", k + 1);
    }
}

#[test]
fn images_do_not_depend_on_threads_or_tiles() {
    let (scene, camera) = plane_scene(2.0, 0.8, 1.0);
    let corner = crate::scene::load(&fixture("mitsuba/corner/corner.xml"), &[]).unwrap();
    for (scene, camera) in [(scene, camera), (corner.clone(), corner.sensors[0].camera.clone())] {
        let prepared =
            Prepared::new(&scene, std::slice::from_ref(&camera), &options(16, None, WindowSpec::default())).unwrap();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let a = one.install(|| render_cube(&prepared, &camera, 16, 9, 16));
        let b = two.install(|| render_cube(&prepared, &camera, 16, 9, 5));
        assert!(a.data == b.data && a.steady == b.steady, "bitwise identical for 1 and 2 threads, tiles 16 and 5");
        let c = two.install(|| render_cube(&prepared, &camera, 16, 10, 16));
        assert!(a.data != c.data, "another seed gives another image");
    }
}

/// The path loop and the traversal compiled for each instruction set this CPU has (see
/// `accel::Isa`) give the same bits, tile by tile: on the bundled teapot (a real mesh on a floor)
/// with its floor diffuse and the teapot rough plastic, then a rough and a smooth metal, coaxial
/// and confocal, so that every BSDF branch and both shadow-ray kinds run.
#[test]
fn every_instruction_set_renders_the_same_bits() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let defines = [("res".to_string(), "24".to_string())];
    let base = crate::scene::load(&root.join("scenes/teapot/scene.xml"), &defines).unwrap();
    let camera = base.sensors[0].camera.clone();
    let coats = [
        Material::Plastic { diffuse: Texture::Constant([0.6, 0.5, 0.4]), specular: 0.04, alpha: 0.2, twosided: true },
        Material::Conductor { reflectance: [0.9, 0.8, 0.7], alpha: 0.3, twosided: true },
        Material::Conductor { reflectance: [0.9, 0.9, 0.9], alpha: 0.0, twosided: false },
    ];
    let mut checked = 0;
    for coat in coats {
        let mut scene = base.clone();
        scene.materials.push(coat);
        let coated = scene.materials.len() - 1;
        for mesh in scene.meshes.iter_mut().filter(|m| m.name != "floor") {
            mesh.material = coated;
        }
        for illumination in [Illumination::Coaxial, Illumination::Confocal] {
            let opts = RenderOptions { illumination, ..options(8, None, WindowSpec::default()) };
            let mut prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &opts).unwrap();
            let view = ViewCamera::new(&camera, 3);
            let mut reference = None;
            for isa in accel::Isa::available() {
                prepared.accel.set_isa(isa);
                let mut integrator = prepared.integrator();
                integrator.set_isa(isa);
                let tiles: Vec<_> = integrator::tiles(view.width, view.height, 8)
                    .into_iter()
                    .map(|tile| {
                        let t = integrator.render_tile(&view, tile, 8, 5);
                        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        (bits(&t.transient), bits(&t.direct), bits(&t.indirect), t.stats)
                    })
                    .collect();
                assert!(tiles.iter().any(|t| t.3.rays > t.3.paths), "{isa:?}: the paths should bounce");
                match &reference {
                    None => reference = Some(tiles),
                    Some(r) => assert!(*r == tiles, "{isa:?} differs from the baseline ({illumination:?})"),
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 6, "at least the baseline ran for every case");
}

/// Two perpendicular planes: a floor y = 0 and a wall z = 0 meeting at the x axis. The earliest
/// two-bounce path of a pixel seeing floor point x₁ has OPL r₁ + min_y (|x₁ − y| + |y − c|) over
/// wall points y, and no two-bounce light arrives earlier.
#[test]
fn perpendicular_planes_second_bounce_arrival_matches_geometry() {
    let floor = quad(
        "floor",
        [Vec3::new(-1.0, 0.0, 2.0), Vec3::new(1.0, 0.0, 2.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)],
        0,
    );
    let wall = quad(
        "wall",
        [Vec3::new(-1.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 2.0, 0.0), Vec3::new(-1.0, 2.0, 0.0)],
        0,
    );
    let scene = Scene { meshes: vec![floor, wall], materials: vec![diffuse(0.8, false)], ..Scene::default() };
    let c = DVec3::new(0.0, 1.5, 3.0);
    let camera = look_at(c, DVec3::new(0.0, 0.3, 0.8), DVec3::Y, 8, 8, 50.0);
    let window = WindowSpec { temporal_bins: Some(500), start_opl: Some(2.0), bin_width_opl: Some(0.02) };
    let render = |bounces| {
        let prepared =
            Prepared::new(&scene, std::slice::from_ref(&camera), &options(512, Some(Depth::Bounces(bounces)), window))
                .unwrap();
        (render_cube(&prepared, &camera, 512, 4, 8), prepared)
    };
    let (one, prepared) = render(1);
    let (two, _) = render(2);
    let accel = &prepared.accel;
    let w = prepared.window;
    let mut checked = 0;
    for row in 0..8u32 {
        for col in 0..8u32 {
            // The pixel's floor points on a 4×4 sub-grid (all must be on the floor).
            let mut floor_points = Vec::new();
            for a in 0..4 {
                for b in 0..4 {
                    let dir = camera.pixel_ray(row, col, (a as f64 + 0.5) / 4.0, (b as f64 + 0.5) / 4.0);
                    match accel.intersect(c.as_vec3(), dir.as_vec3(), 0.0, f32::INFINITY) {
                        Some(hit) if hit.ng.y > 0.5 => floor_points.push(hit.position.as_dvec3()),
                        _ => {}
                    }
                }
            }
            if floor_points.len() < 16 {
                continue; // the pixel sees the wall or the void too
            }
            // Second-bounce OPL bounds over the pixel and the wall (a 101² grid, 2 cm steps;
            // the bound moves by less than 1e-3 between grid points near its extremes).
            let (mut earliest, mut latest) = (f64::INFINITY, 0.0f64);
            for x1 in &floor_points {
                let r1 = (*x1 - c).length();
                for i in 0..=100 {
                    for j in 0..=100 {
                        let y = DVec3::new(-1.0 + 2.0 * i as f64 / 100.0, 2.0 * j as f64 / 100.0, 0.0);
                        let opl = r1 + (*x1 - y).length() + (y - c).length();
                        earliest = earliest.min(opl);
                        latest = latest.max(opl);
                    }
                }
            }
            let p = (row * 8 + col) as usize;
            let t = w.temporal_bins as usize;
            let indirect: Vec<f64> = (0..t).map(|k| two.data[p * t + k] as f64 - one.data[p * t + k] as f64).collect();
            let first = indirect.iter().position(|&v| v > 1e-12).expect("the wall lights the floor");
            let last = indirect.iter().rposition(|&v| v > 1e-12).unwrap();
            let bin = w.bin_width_opl;
            let first_opl = w.start_opl + first as f64 * bin;
            let last_opl = w.start_opl + (last + 1) as f64 * bin;
            // Nothing before the geometric minimum or after the maximum (one bin of slack for
            // the bin edges and the sub-grid), and the earliest light close to the minimum: the
            // measure of paths within a fraction f of the range above it grows as f², so with
            // 512 spp some land within 15 % of the range.
            assert!(first_opl >= earliest - bin, "pixel ({row},{col}): light at {first_opl} before {earliest}");
            assert!(last_opl <= latest + bin, "pixel ({row},{col}): light until {last_opl} after {latest}");
            assert!(
                first_opl <= earliest + 0.15 * (latest - earliest),
                "pixel ({row},{col}): first light {first_opl}, geometry allows from {earliest} to {latest}"
            );
            assert!(indirect.iter().all(|&v| v >= -1e-9), "pixel ({row},{col}): negative indirect");
            checked += 1;
        }
    }
    assert!(checked >= 10, "only {checked} floor pixels checked");
}

#[test]
fn confocal_direct_equals_coaxial_direct_and_indirect_is_positive() {
    let scene = crate::scene::load(&fixture("mitsuba/corner/corner.xml"), &[]).unwrap();
    let camera = scene.sensors[0].camera.clone();
    let mut coaxial = options(64, None, WindowSpec::default());
    let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &coaxial).unwrap();
    let a = render_cube(&prepared, &camera, 64, 2, 16);
    coaxial.illumination = Illumination::Confocal;
    let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &coaxial).unwrap();
    let b = render_cube(&prepared, &camera, 64, 2, 16);
    for (x, y) in a.direct.data.iter().zip(&b.direct.data) {
        // Same paths, same first vertex: only the light direction's rounding differs.
        assert!((x - y).abs() <= 1e-5 * x.abs().max(1e-12), "{x} vs {y}");
    }
    let indirect: f64 = b.indirect.data.iter().map(|&v| v as f64).sum();
    assert!(indirect > 0.0 && indirect.is_finite(), "confocal indirect {indirect}");
    assert!(b.data.iter().all(|v| v.is_finite() && *v >= 0.0));
}

/// Scaling the scene by s scales OPL by s and radiance by s⁻² (I/r² with r ∝ s): the same
/// render, relative to the scale, at 1e-3 and 1e4.
#[test]
fn scaled_scenes_render_the_same_relative_to_scale() {
    let (scene, camera) = plane_scene(2.0, 0.8, 1.0);
    let base_window = WindowSpec { temporal_bins: Some(100), start_opl: Some(3.9), bin_width_opl: Some(0.02) };
    let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &options(64, None, base_window)).unwrap();
    let base = render_cube(&prepared, &camera, 64, 8, 16);
    for scale in [1e-3f32, 1e4] {
        let (scene, camera) = plane_scene(2.0, 0.8, scale);
        let k = scale as f64;
        let window = WindowSpec { temporal_bins: Some(100), start_opl: Some(3.9 * k), bin_width_opl: Some(0.02 * k) };
        let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &options(64, None, window)).unwrap();
        let scaled = render_cube(&prepared, &camera, 64, 8, 16);
        // Same random numbers, f32 geometry at another exponent: each pixel agrees to 1e-3.
        for (a, b) in base.steady.data.iter().zip(&scaled.steady.data) {
            let b = *b as f64 * k * k;
            assert!((b - *a as f64).abs() <= 1e-3 * (*a as f64), "scale {scale}: pixel {b} vs {a}");
        }
        let sa: f64 = base.steady.data.iter().map(|&v| v as f64).sum();
        let sb: f64 = scaled.steady.data.iter().map(|&v| v as f64).sum::<f64>() * k * k;
        assert!((sa / sb - 1.0).abs() < 1e-3, "scale {scale}: steady {sb} vs {sa}");
        let peak = |c: &Cube| {
            (0..c.bins).max_by(|&x, &y| {
                let sx: f32 = (0..c.width * c.height).map(|p| c.data[p * c.bins + x]).sum();
                let sy: f32 = (0..c.width * c.height).map(|p| c.data[p * c.bins + y]).sum();
                sx.total_cmp(&sy)
            })
        };
        assert_eq!(peak(&base), peak(&scaled), "scale {scale}: the total transient peaks in the same bin");
    }
}

#[test]
fn stiff_windows_one_bin_4096_bins_and_bins_far_below_the_depth_spread() {
    let scene = crate::scene::load(&fixture("mitsuba/corner/corner.xml"), &[]).unwrap();
    let camera = scene.sensors[0].camera.clone();
    let all = WindowSpec { temporal_bins: Some(1), start_opl: Some(0.0), bin_width_opl: Some(1e3) };
    let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &options(16, None, all)).unwrap();
    let one = render_cube(&prepared, &camera, 16, 1, 16);
    // One bin holding every path: the histogram is the steady image.
    assert_eq!(one.data, one.steady.data);
    assert_eq!(one.stats.energy_outside_window, 0.0);
    for window in [
        WindowSpec { temporal_bins: Some(4096), ..WindowSpec::default() },
        // 1e-5 m bins: a pixel's depth spread (centimetres) covers thousands of them.
        WindowSpec { temporal_bins: Some(4096), start_opl: Some(7.0), bin_width_opl: Some(1e-5) },
    ] {
        let prepared = Prepared::new(&scene, std::slice::from_ref(&camera), &options(16, None, window)).unwrap();
        let cube = render_cube(&prepared, &camera, 16, 1, 16);
        assert!(cube.data.iter().all(|v| v.is_finite() && *v >= 0.0));
        for p in 0..cube.width * cube.height {
            let sum: f64 = cube.data[p * cube.bins..(p + 1) * cube.bins].iter().map(|&v| v as f64).sum();
            assert!((sum - cube.steady.data[p] as f64).abs() <= 1e-6 * sum.max(1e-30));
        }
        assert!(cube.steady.data.iter().any(|&v| v > 0.0));
    }
}

#[test]
fn derived_window_holds_every_direct_path_and_starts_at_the_nearest_point() {
    let (scene, camera) = plane_scene(2.0, 0.8, 1.0);
    let prepared = Prepared::new(
        &scene,
        std::slice::from_ref(&camera),
        &options(64, Some(Depth::Bounces(1)), WindowSpec::default()),
    )
    .unwrap();
    let w = prepared.window;
    // Nearest point: the plane's centre at 2 → OPL 4; farthest vertex √(2² + 1.5²·2) → 2·2.5495.
    assert!((w.start_opl - 4.0).abs() < 1e-4, "{w:?}");
    assert!((w.end_opl() - 2.0 * (4.0f64 + 4.5).sqrt()).abs() < 1e-4, "{w:?}");
    let cube = render_cube(&prepared, &camera, 64, 1, 16);
    assert_eq!(cube.stats.energy_outside_window, 0.0, "a derived window drops no direct light");
}

#[test]
fn empty_scene_camera_inside_an_object_and_grazing_views_stay_finite() {
    // Empty: all zeros, a valid window, no NaN.
    let empty = Scene::default();
    let camera = look_at(DVec3::new(0.0, 0.0, 2.0), DVec3::ZERO, DVec3::Y, 8, 8, 40.0);
    let prepared =
        Prepared::new(&empty, std::slice::from_ref(&camera), &options(4, None, WindowSpec::default())).unwrap();
    let cube = render_cube(&prepared, &camera, 4, 1, 16);
    assert!(cube.data.iter().all(|&v| v == 0.0) && cube.steady.data.iter().all(|&v| v == 0.0));

    // Inside a closed cube: one-sided walls face outward, so from inside all is black; two-sided
    // walls are lit by the source at the camera and interreflect.
    let cube_mesh = |material| {
        let p = [-1.0f32, 1.0];
        let positions: Vec<Vec3> = (0..8).map(|i| Vec3::new(p[i & 1], p[(i >> 1) & 1], p[(i >> 2) & 1])).collect();
        // Outward-facing (counter-clockwise seen from outside) faces.
        let faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let triangles = faces.iter().flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]]).collect();
        Mesh { name: "box".into(), positions, triangles, material, ..Mesh::default() }
    };
    let inside = look_at(DVec3::new(0.2, 0.1, 0.3), DVec3::new(0.0, 0.0, -1.0), DVec3::Y, 8, 8, 90.0);
    for (twosided, lit) in [(false, false), (true, true)] {
        let scene = Scene { meshes: vec![cube_mesh(0)], materials: vec![diffuse(0.8, twosided)], ..Scene::default() };
        let prepared =
            Prepared::new(&scene, std::slice::from_ref(&inside), &options(16, None, WindowSpec::default())).unwrap();
        let cube = render_cube(&prepared, &inside, 16, 1, 16);
        assert!(cube.data.iter().all(|v| v.is_finite() && *v >= 0.0));
        assert_eq!(cube.steady.data.iter().any(|&v| v > 0.0), lit, "twosided {twosided}");
        if lit {
            assert!(cube.indirect.data.iter().all(|&v| v > 0.0), "a closed box interreflects everywhere");
        }
    }

    // Grazing: a camera 1 mm above a large floor looking along it.
    let floor = quad(
        "floor",
        [
            Vec3::new(-50.0, 0.0, 50.0),
            Vec3::new(50.0, 0.0, 50.0),
            Vec3::new(50.0, 0.0, -50.0),
            Vec3::new(-50.0, 0.0, -50.0),
        ],
        0,
    );
    let scene = Scene { meshes: vec![floor], materials: vec![diffuse(0.5, false)], ..Scene::default() };
    let grazing = look_at(DVec3::new(0.0, 1e-3, 0.0), DVec3::new(0.0, 1e-3, -10.0), DVec3::Y, 16, 16, 30.0);
    let prepared =
        Prepared::new(&scene, std::slice::from_ref(&grazing), &options(16, None, WindowSpec::default())).unwrap();
    let cube = render_cube(&prepared, &grazing, 16, 1, 16);
    assert!(cube.data.iter().all(|v| v.is_finite() && *v >= 0.0));
    assert_eq!(cube.stats.non_finite_dropped, 0);
    // The lower half of the image sees the floor; the upper half sees nothing.
    assert!(cube.steady.data[15 * 16 + 8] > 0.0 && cube.steady.data[8] == 0.0);
}

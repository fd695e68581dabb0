//! Tests of the whole renderer: closed-form scenes, invariants (Σ_t = steady, energy, thread
//! count), the Mitsuba 3 + mitransient references in fixtures/mitsuba, and stiff cases.

use std::path::{Path, PathBuf};

use glam::{DMat4, DVec3, Vec3};

use super::integrator::{tiles, TraceStats};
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
    let world_from_camera = DMat4::from_cols(
        right.extend(0.0),
        true_up.extend(0.0),
        (-forward).extend(0.0),
        origin.extend(1.0),
    );
    Camera {
        name: "test".into(),
        world_from_camera,
        intrinsics: Intrinsics::from_fov_x(width, height, fov_x_deg.to_radians()),
        near_clip: 0.0,
        far_clip: f64::INFINITY,
    }
}

fn quad(name: &str, corners: [Vec3; 4], material: usize) -> Mesh {
    Mesh { name: name.into(), positions: corners.to_vec(), triangles: vec![[0, 1, 2], [0, 2, 3]], material, ..Mesh::default() }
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
    if saa > 0.0 && sbb > 0.0 { sab / (saa * sbb).sqrt() } else { 0.0 }
}

fn relative_l1(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / b.iter().map(|y| y.abs()).sum::<f64>()
}

/// The agreement numbers of issue 3 between our cube and a Mitsuba reference (H, W, T, 1).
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
fn mitsuba_plane_and_corner_agree_at_4096_spp() {
    for name in ["plane", "corner"] {
        let (ours, prepared) = render_fixture(name, -1, 4096);
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(fixture(&format!("mitsuba/{name}/meta.json"))).unwrap()).unwrap();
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

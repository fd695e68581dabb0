//! Golden test against real Blender: every camera of `fixtures/bpy/*.json` (written by Blender
//! 5.3.1 itself) converts to the pose and intrinsics Blender renders with.
//!
//! Tolerances: the fixture matrices are float32, so a pose entry is good to ~1.2e-7 relative;
//! 1e-6 leaves room for the normalisation. `derived.intrinsics_px` comes from Blender's float32
//! projection matrix: 1e-6 relative. Probe pixels come from Blender's `world_to_camera_view`
//! (float32 maths on points up to ~10 units away): 2e-4 px absolute on 800–1920 px images is
//! ~1e-7 relative, the float32 floor.

use std::path::Path;

use glam::{DMat4, DVec3};
use scene2nerf_converters::blender::{self, Projection};
use serde_json::Value;

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/bpy").join(name)
}

fn mat(v: &Value) -> DMat4 {
    blender::matrix(v).unwrap()
}

#[test]
fn every_fixture_camera_matches_blender() {
    let mut checked = 0;
    let mut probes = 0;
    for file in
        ["nerf_ring.json", "nerf_original_rig.json", "animated_orbit.json", "objects.json", "extreme_public.json"]
    {
        let path = fixture(file);
        let raw: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let parsed = blender::read(&path).unwrap();
        let records = raw["cameras"].as_array().unwrap();
        assert_eq!(records.len(), parsed.cameras.len());
        for (rec, golden) in parsed.cameras.iter().zip(records) {
            let who = format!("{file}: {}", rec.name);
            match rec.params.projection() {
                Projection::Perspective(_) => {
                    let cam = rec.camera().unwrap();
                    let want = mat(&golden["matrix_world_normalized"]);
                    for (a, b) in cam.world_from_camera.to_cols_array().iter().zip(want.to_cols_array()) {
                        assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{who}: pose {a} vs {b}");
                    }
                    let k = &golden["derived"]["intrinsics_px"];
                    let ki = cam.intrinsics;
                    assert_eq!(
                        (ki.width as u64, ki.height as u64),
                        (k["w"].as_u64().unwrap(), k["h"].as_u64().unwrap()),
                        "{who}"
                    );
                    for (got, key) in [(ki.fl_x, "fl_x"), (ki.fl_y, "fl_y"), (ki.cx, "cx"), (ki.cy, "cy")] {
                        let want = k[key].as_f64().unwrap();
                        assert!((got - want).abs() <= 1e-6 * want.abs(), "{who}: {key} {got} vs {want}");
                    }
                    let camera_from_world = cam.world_from_camera.inverse();
                    for p in golden["probes"].as_array().unwrap() {
                        let w = p["world"].as_array().unwrap();
                        let q = camera_from_world.transform_point3(DVec3::new(
                            w[0].as_f64().unwrap(),
                            w[1].as_f64().unwrap(),
                            w[2].as_f64().unwrap(),
                        ));
                        let (u, v) = (ki.cx + ki.fl_x * q.x / -q.z, ki.cy - ki.fl_y * q.y / -q.z);
                        let px = p["pixel_top_left"].as_array().unwrap();
                        let (pu, pv) = (px[0].as_f64().unwrap(), px[1].as_f64().unwrap());
                        assert!(
                            (u - pu).abs() < 2e-4 && (v - pv).abs() < 2e-4,
                            "{who}: probe ({u}, {v}) vs ({pu}, {pv})"
                        );
                        probes += 1;
                    }
                }
                Projection::Orthographic { half_x, half_y, center_x, center_y, width, height } => {
                    let d = &golden["derived"];
                    assert!((half_x - d["ortho_half_extent_x"].as_f64().unwrap()).abs() < 1e-6, "{who}");
                    assert!((half_y - d["ortho_half_extent_y"].as_f64().unwrap()).abs() < 1e-6, "{who}");
                    assert!(rec.camera().is_err(), "{who}: ORTHO has no pinhole camera");
                    let pose = scene2nerf_converters::camera::orthonormal_pose(&rec.matrix_world).unwrap().inverse();
                    for p in golden["probes"].as_array().unwrap() {
                        let w = p["world"].as_array().unwrap();
                        let q = pose.transform_point3(DVec3::new(
                            w[0].as_f64().unwrap(),
                            w[1].as_f64().unwrap(),
                            w[2].as_f64().unwrap(),
                        ));
                        let u = (q.x - center_x + half_x) / (2.0 * half_x) * width as f64;
                        let v = (1.0 - (q.y - center_y + half_y) / (2.0 * half_y)) * height as f64;
                        let px = p["pixel_top_left"].as_array().unwrap();
                        assert!(
                            (u - px[0].as_f64().unwrap()).abs() < 2e-4 && (v - px[1].as_f64().unwrap()).abs() < 2e-4,
                            "{who}: ortho probe"
                        );
                        probes += 1;
                    }
                }
            }
            checked += 1;
        }
    }
    assert!(checked > 500 && probes > 500, "checked {checked} cameras, {probes} probes");
}

#[test]
fn nerf_ring_transforms_equal_blender_matrices() {
    // The NeRF script writes matrix_world as transform_matrix; our nerf-synthetic writer must too.
    let file = blender::read(&fixture("nerf_ring.json")).unwrap();
    let golden: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("nerf_ring_transforms.json")).unwrap()).unwrap();
    let frames = golden["frames"].as_array().unwrap();
    let cams: Vec<_> =
        file.cameras.iter().filter(|c| c.name.starts_with("ring_track")).map(|c| c.camera().unwrap()).collect();
    assert_eq!(cams.len(), frames.len());
    let ours = scene2nerf_converters::nerf::to_json(scene2nerf_converters::nerf::Flavor::NerfSynthetic, &cams, "train")
        .unwrap();
    assert!((ours["camera_angle_x"].as_f64().unwrap() - golden["camera_angle_x"].as_f64().unwrap()).abs() < 1e-7);
    for (a, b) in ours["frames"].as_array().unwrap().iter().zip(frames) {
        let (ma, mb) = (mat(&a["transform_matrix"]), mat(&b["transform_matrix"]));
        for (x, y) in ma.to_cols_array().iter().zip(mb.to_cols_array()) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0));
        }
    }
}

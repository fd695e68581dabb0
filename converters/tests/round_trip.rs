//! Property test: every format → every other format → back, through files, on random poses.
//!
//! Cameras are drawn with what every format can hold (square pixels, centred principal point,
//! one intrinsics for all — NeRF-synthetic's limits): a random rotation, a position at a random
//! scale 10^[−4, 5], 1…4096 px sides and a horizontal fov from 1e-3° to 179°. After A → B → A
//! the position must agree to 1e-9 of the scene scale and the rotation entries to 1e-9; the
//! focal length and principal point to 1e-9 relative. (f64 carries ~1e-16; each conversion's
//! trigonometry and text round trip cost a few ulps, so 1e-9 is a wide but meaningful bound.)

use std::path::Path;

use glam::{DMat4, DQuat, DVec3};
use proptest::prelude::*;
use scene2nerf_converters::formats::{self, Format, ReadOptions};
use scene2nerf_converters::{Camera, Intrinsics};

fn write(format: Format, cams: &[Camera], dir: &Path, tag: &str) -> std::path::PathBuf {
    let path = dir.join(format!("{tag}.{}", format.extension()));
    std::fs::write(&path, formats::write_string(format, cams, "images").unwrap()).unwrap();
    path
}

fn read(format: Format, path: &Path, size: (u32, u32)) -> Vec<Camera> {
    formats::read(path, format, &ReadOptions { image_size: Some(size), ..Default::default() }).unwrap()
}

fn check(a: &Camera, b: &Camera, scale: f64, what: &str) {
    // Names survive every format (ids, file_path stems, trailing comments).
    assert_eq!(a.name, b.name, "{what}");
    let (ma, mb) = (a.world_from_camera, b.world_from_camera);
    for c in 0..3 {
        let d = (ma.col(c) - mb.col(c)).truncate().abs().max_element();
        assert!(d <= 1e-9, "{what}: rotation column {c} differs by {d}");
    }
    let dp = (a.origin() - b.origin()).length();
    assert!(dp <= 1e-9 * scale, "{what}: position differs by {dp} at scale {scale}");
    let (ka, kb) = (a.intrinsics, b.intrinsics);
    assert_eq!((ka.width, ka.height), (kb.width, kb.height), "{what}");
    for (x, y, n) in
        [(ka.fl_x, kb.fl_x, "fl_x"), (ka.fl_y, kb.fl_y, "fl_y"), (ka.cx, kb.cx, "cx"), (ka.cy, kb.cy, "cy")]
    {
        assert!((x - y).abs() <= 1e-9 * y.abs().max(1.0), "{what}: {n} {x} vs {y}");
    }
}

fn cameras(seed: [f64; 7], scale: f64, width: u32, height: u32, fov_deg: f64) -> Vec<Camera> {
    (0..3)
        .map(|i| {
            let q = DQuat::from_xyzw(seed[0] + i as f64, seed[1], seed[2] - i as f64, seed[3]).normalize();
            let t = DVec3::new(seed[4], seed[5] + i as f64 * 0.3, seed[6]) * scale;
            Camera {
                name: format!("cam_{i}"),
                world_from_camera: DMat4::from_rotation_translation(q, t),
                intrinsics: Intrinsics::from_fov_x(width, height, fov_deg.to_radians()),
                near_clip: 1e-3 * scale,
                far_clip: 1e3 * scale,
            }
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20, ..ProptestConfig::default() })]

    #[test]
    fn every_format_to_every_other_and_back(
        seed in prop::array::uniform7(-1.0f64..1.0),
        log_scale in -4.0f64..5.0,
        width in 1u32..4097,
        height in 1u32..4097,
        log_fov in (1e-3f64).log10()..(179.0f64).log10(),
    ) {
        prop_assume!(seed[..4].iter().map(|x| x * x).sum::<f64>() > 1e-3);
        let scale = 10f64.powf(log_scale);
        let fov = 10f64.powf(log_fov);
        let cams = cameras(seed, scale, width, height, fov);
        let dir = tempfile::tempdir().unwrap();
        for a in Format::ALL {
            let pa = write(a, &cams, dir.path(), "a");
            let in_a = read(a, &pa, (width, height));
            for (x, y) in cams.iter().zip(&in_a) {
                check(x, y, scale, &format!("→ {a}"));
            }
            for b in Format::ALL {
                let pb = write(b, &in_a, dir.path(), "b");
                let in_b = read(b, &pb, (width, height));
                let back = read(a, &write(a, &in_b, dir.path(), "c"), (width, height));
                for (x, y) in cams.iter().zip(&back) {
                    check(x, y, scale, &format!("{a} → {b} → {a}"));
                }
            }
        }
    }
}

#[test]
fn stiff_extremes_round_trip() {
    // The corners of the property test's ranges, and gimbal-locked poses (looking straight
    // down and straight up along world z).
    let dir = tempfile::tempdir().unwrap();
    let down = DMat4::from_translation(DVec3::new(0.0, 0.0, 5.0));
    let up = DMat4::from_translation(DVec3::new(0.0, 0.0, -5.0)) * DMat4::from_rotation_x(std::f64::consts::PI);
    for (w, h) in [(1, 1), (4096, 16), (16, 4096)] {
        for fov in [1e-3, 179.0] {
            for pose in [down, up] {
                for scale in [1e-4, 1e5] {
                    let mut m = pose;
                    m.w_axis = (m.w_axis.truncate() * scale).extend(1.0);
                    let cam = Camera {
                        name: "c".into(),
                        world_from_camera: m,
                        intrinsics: Intrinsics::from_fov_x(w, h, f64::to_radians(fov)),
                        near_clip: 0.1,
                        far_clip: 10.0,
                    };
                    for a in Format::ALL {
                        let got = read(a, &write(a, std::slice::from_ref(&cam), dir.path(), "s"), (w, h));
                        check(&cam, &got[0], scale, &format!("{a} {w}×{h} fov {fov} scale {scale}"));
                    }
                }
            }
        }
    }
}

//! `scene2nerf sweep` end to end: rings and ellipses look at their centre, `--fit` keeps the
//! object in every frame, the Y-up fit of Blender's OBJ export is the Z-up fit of the Blender
//! file seen through the exporter's axes, poles are valid, and bad flags fail cleanly.

use std::path::Path;

use glam::DVec3;
use scene2nerf::converters::axes::AxisConversion;
use scene2nerf::converters::{blender, formats, Camera};

use crate::util::{fixture, run_err, run_ok, scene2nerf};

fn cameras(path: &Path) -> Vec<Camera> {
    formats::read(path, formats::detect(path).unwrap(), &Default::default()).unwrap()
}

fn orthonormal(c: &Camera) -> bool {
    let m = c.world_from_camera;
    let (x, y, z) = (m.x_axis.truncate(), m.y_axis.truncate(), m.z_axis.truncate());
    m.is_finite()
        && [x.dot(y), y.dot(z), z.dot(x), x.length() - 1.0, y.length() - 1.0, z.length() - 1.0]
            .iter()
            .all(|e| e.abs() < 1e-12)
}

#[test]
fn elliptical_ring_looks_at_its_centre() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(scene2nerf(dir.path()).args([
        "sweep",
        "--count",
        "36",
        "--to",
        "blender",
        "-o",
        "r.json",
        "--center",
        "0.3,-0.2,0.5",
        "--radius",
        "4,3,2",
        "--elevation",
        "20",
    ]));
    let c = DVec3::new(0.3, -0.2, 0.5);
    let cams = cameras(&dir.path().join("r.json"));
    assert_eq!(cams.len(), 36);
    for cam in &cams {
        assert!(orthonormal(cam));
        // On the ellipsoid with semi-axes (4, 3, 2), looking at the centre.
        let p = cam.origin() - c;
        let e = (p.x / 4.0).powi(2) + (p.y / 3.0).powi(2) + (p.z / 2.0).powi(2);
        assert!((e - 1.0).abs() < 1e-12, "{e}");
        assert!(((c - cam.origin()).normalize() - cam.forward()).length() < 1e-12);
        // 20° elevation: z = 2 sin 20°.
        assert!((p.z - 2.0 * 20f64.to_radians().sin()).abs() < 1e-12);
    }
    assert_eq!(cams[0].name, "view_000");
}

#[test]
fn fit_keeps_every_box_corner_in_every_frame() {
    // For each object of objects.json: a hemisphere of cameras fitted with margin 1.1; every
    // corner of the object's box projects inside the image (the bounding sphere is inside the
    // frustum by construction, and the box inside the sphere).
    let dir = tempfile::tempdir().unwrap();
    let objects = blender::read(&fixture("bpy/objects.json")).unwrap().objects;
    assert!(objects.len() >= 5);
    for o in &objects {
        run_ok(
            scene2nerf(dir.path())
                .arg("sweep")
                .args([
                    "--count",
                    "40",
                    "--to",
                    "nerfstudio",
                    "-o",
                    "f.json",
                    "--pattern",
                    "hemisphere",
                    "--width",
                    "320",
                    "--height",
                    "200",
                    "--fov",
                    "50",
                ])
                .arg("--fit")
                .arg(fixture("bpy/objects.json"))
                .args(["--object", &o.name]),
        );
        let cams = cameras(&dir.path().join("f.json"));
        let center = 0.5 * (o.world_min + o.world_max);
        for c in &cams {
            assert!(((center - c.origin()).normalize() - c.forward()).length() < 1e-9);
            let view = c.world_from_camera.inverse();
            let k = c.intrinsics;
            for i in 0..8 {
                let corner = DVec3::new(
                    if i & 1 == 0 { o.world_min.x } else { o.world_max.x },
                    if i & 2 == 0 { o.world_min.y } else { o.world_max.y },
                    if i & 4 == 0 { o.world_min.z } else { o.world_max.z },
                );
                let q = view.transform_point3(corner);
                let (u, v) = (k.cx + k.fl_x * q.x / -q.z, k.cy - k.fl_y * q.y / -q.z);
                assert!(
                    q.z < 0.0 && (0.0..=k.width as f64).contains(&u) && (0.0..=k.height as f64).contains(&v),
                    "{}: corner at ({u}, {v})",
                    o.name
                );
            }
        }
    }
}

#[test]
fn obj_fit_is_the_blender_fit_through_the_exporter_axes() {
    // Sweep fitted to Suzanne in Blender's JSON (Z up) and in Blender's OBJ export (Y up):
    // the second is the first converted by (x, y, z) ↦ (x, z, −y), up to the OBJ's 6 decimals.
    let dir = tempfile::tempdir().unwrap();
    let common = ["--count", "12", "--to", "blender", "--pattern", "spiral", "--object", "Suzanne"];
    run_ok(
        scene2nerf(dir.path())
            .arg("sweep")
            .args(common)
            .args(["-o", "z.json", "--fit"])
            .arg(fixture("bpy/scenes/suzanne_floor.json")),
    );
    run_ok(
        scene2nerf(dir.path())
            .arg("sweep")
            .args(common)
            .args(["-o", "y.json", "--fit"])
            .arg(fixture("bpy/scenes/suzanne_floor.obj")),
    );
    let conv = AxisConversion::blender_to_y_up();
    let (z, y) = (cameras(&dir.path().join("z.json")), cameras(&dir.path().join("y.json")));
    assert_eq!(z.len(), y.len());
    for (a, b) in z.iter().zip(&y) {
        let a = conv.camera(a);
        for (p, q) in a.world_from_camera.to_cols_array().iter().zip(b.world_from_camera.to_cols_array()) {
            // 6-decimal OBJ vertices move the box by ≤ 5e-7, the centre and distance by ~1e-6.
            assert!((p - q).abs() < 1e-5, "{}: {p} vs {q}", a.name);
        }
    }
}

#[test]
fn gltf_fit_equals_obj_fit() {
    // Blender's glTF and OBJ exports of one scene are both Y up: fitting to the same object
    // gives the same sweep (float32 glTF vs 6-decimal OBJ: 1e-5).
    let dir = tempfile::tempdir().unwrap();
    let common = ["--count", "8", "--to", "nerfstudio", "--pattern", "hemisphere", "--object", "Suzanne"];
    run_ok(
        scene2nerf(dir.path())
            .arg("sweep")
            .args(common)
            .args(["-o", "g.json", "--fit"])
            .arg(fixture("bpy/scenes/suzanne_floor.glb")),
    );
    run_ok(
        scene2nerf(dir.path())
            .arg("sweep")
            .args(common)
            .args(["-o", "o.json", "--fit"])
            .arg(fixture("bpy/scenes/suzanne_floor.obj")),
    );
    for (a, b) in cameras(&dir.path().join("g.json")).iter().zip(cameras(&dir.path().join("o.json"))) {
        assert!((a.origin() - b.origin()).length() < 1e-5 && (a.forward() - b.forward()).length() < 1e-5);
    }
}

#[test]
fn straight_above_and_below_are_valid() {
    let dir = tempfile::tempdir().unwrap();
    for (el, up) in [("90", "z"), ("-90", "z"), ("90", "y"), ("-90", "y")] {
        run_ok(scene2nerf(dir.path()).args([
            "sweep",
            "--count",
            "3",
            "--to",
            "mitsuba-vec",
            "-o",
            "p.txt",
            "--center",
            "0,0,0",
            "--radius",
            "2",
            "--pattern",
            "arc",
            "--start-angle",
            "0",
            "--end-angle",
            "90",
            "--elevation",
            el,
            "--up",
            up,
        ]));
        for c in cameras(&dir.path().join("p.txt")) {
            assert!(orthonormal(&c), "elevation {el} up {up}");
            assert!((c.origin().length() - 2.0).abs() < 1e-12);
        }
    }
}

#[test]
fn mitsuba_scene_fit_writes_template_views() {
    // The corner scene fitted from its own geometry (the scene loader's meshes), one complete
    // scene per view from the same template, split-free.
    let dir = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    run_ok(
        scene2nerf(dir.path())
            .arg("sweep")
            .args(["--count", "6", "--to", "mitsuba-xml", "-o", "views", "--width", "32", "--height", "32", "--fit"])
            .arg(&scene)
            .arg("--template")
            .arg(&scene),
    );
    let files: Vec<_> = std::fs::read_dir(dir.path().join("views")).unwrap().collect();
    assert_eq!(files.len(), 6);
    let c = &cameras(&dir.path().join("views/view_000.xml"))[0];
    // The corner spans [−0.1, 2]³ (side wall thickness included): its centre is the target.
    let target = c.origin() + c.forward() * (DVec3::new(0.95, 1.0, 1.0) - c.origin()).length();
    assert!((target - DVec3::new(0.95, 1.0, 1.0)).length() < 1e-3, "{target:?}");
}

#[test]
fn bad_sweeps_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let err = run_err(
        scene2nerf(d)
            .args(["sweep", "--count", "4", "--to", "blender", "-o", "x.json", "--object", "Nope", "--fit"])
            .arg(fixture("bpy/objects.json")),
    );
    assert!(err.contains("no object named \"Nope\"") && err.contains("Suzanne"), "{err}");
    let err = run_err(
        scene2nerf(d)
            .args(["sweep", "--count", "4", "--to", "blender", "-o", "x.json", "--center", "0,0,0", "--radius", "-1"]),
    );
    assert!(err.contains("radius"), "{err}");
    let err = run_err(
        scene2nerf(d)
            .args(["sweep", "--count", "0", "--to", "blender", "-o", "x.json", "--center", "0,0,0", "--radius", "1"]),
    );
    assert!(err.contains("at least one camera"), "{err}");
    let err = run_err(scene2nerf(d).args(["sweep", "--count", "4", "--to", "blender", "-o", "x.json"]));
    assert!(err.contains("--center") && err.contains("--fit"), "{err}");
    assert!(std::fs::read_dir(d).unwrap().next().is_none(), "no output left behind");
}

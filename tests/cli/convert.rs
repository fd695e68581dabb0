//! `scene2nerf convert` end to end: golden Blender intrinsics through the CLI, real Mitsuba 3
//! loading exported sensors, template scenes, world-axis conversion against Blender's own OBJ
//! and glTF exports, and bad inputs (clear message, exit 1, no output left behind).

use std::path::Path;

use glam::{DMat4, DVec3};
use scene2nerf::converters::axes::AxisConversion;
use scene2nerf::converters::{blender, formats, Camera};
use serde_json::Value;

use crate::util::{fixture, python_with, run_err, run_ok, scene2nerf};

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn read_cameras(path: &Path) -> Vec<Camera> {
    let f = formats::detect(path).unwrap();
    formats::read(path, f, &Default::default()).unwrap()
}

#[test]
fn blender_to_instant_ngp_matches_blenders_projection() {
    // Every PERSP camera of extreme_public.json (sensor fits, portrait/landscape, rotations):
    // fl_x, fl_y, cx, cy equal derived.intrinsics_px to 1e-6 relative (the fixture is float32),
    // transform_matrix equals matrix_world_normalized to 1e-6.
    let dir = tempfile::tempdir().unwrap();
    let input = fixture("bpy/extreme_public.json");
    run_ok(scene2nerf(dir.path()).arg("convert").arg(&input).args([
        "--to",
        "instant-ngp",
        "-o",
        "t.json",
        "--skip-ortho",
    ]));
    let out = json(&dir.path().join("t.json"));
    let golden = json(&input);
    let persp: Vec<&Value> =
        golden["cameras"].as_array().unwrap().iter().filter(|c| c["data"]["type"] == "PERSP").collect();
    let frames = out["frames"].as_array().unwrap();
    assert_eq!(frames.len(), persp.len());
    for (f, g) in frames.iter().zip(persp) {
        let k = &g["derived"]["intrinsics_px"];
        for key in ["fl_x", "fl_y", "cx", "cy", "w", "h"] {
            // Per-frame value where it differs from the top level, else the top level's.
            let got = f.get(key).unwrap_or(&out[key]).as_f64().unwrap();
            let want = k[key].as_f64().unwrap();
            assert!((got - want).abs() <= 1e-6 * want, "{}: {key} {got} vs {want}", g["name"]);
        }
        let (a, b) =
            (blender::matrix(&f["transform_matrix"]).unwrap(), blender::matrix(&g["matrix_world_normalized"]).unwrap());
        for (x, y) in a.to_cols_array().iter().zip(b.to_cols_array()) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0), "{}", g["name"]);
        }
    }
}

#[test]
fn chain_through_every_format_returns_the_poses() {
    // blender → mitsuba-xml → mitsuba-vec → nerfstudio → instant-ngp → nerf-synthetic → blender,
    // on the 200-view ring: poses back to 1e-9 (all f64 maths; the file text is shortest
    // round-trip), intrinsics to 1e-9 relative.
    let dir = tempfile::tempdir().unwrap();
    let steps = [
        ("blender", "a.xml", "mitsuba-xml"),
        ("", "b.txt", "mitsuba-vec"),
        ("", "c.json", "nerfstudio"),
        ("", "d.json", "instant-ngp"),
        ("", "e.json", "nerf-synthetic"),
        ("", "f.json", "blender"),
    ];
    let mut input = fixture("bpy/nerf_ring.json");
    for (_, out, to) in steps {
        let mut cmd = scene2nerf(dir.path());
        cmd.arg("convert").arg(&input).args(["--to", to, "-o", out]);
        if input.ends_with("e.json") {
            cmd.args(["--width", "800", "--height", "800"]);
        }
        run_ok(&mut cmd);
        input = dir.path().join(out);
    }
    let start = read_cameras(&fixture("bpy/nerf_ring.json"));
    let end = read_cameras(&input);
    assert_eq!(start.len(), end.len());
    for (a, b) in start.iter().zip(&end) {
        for (x, y) in a.world_from_camera.to_cols_array().iter().zip(b.world_from_camera.to_cols_array()) {
            assert!((x - y).abs() < 1e-9, "{}", a.name);
        }
        assert!((a.intrinsics.fl_x - b.intrinsics.fl_x).abs() < 1e-9 * a.intrinsics.fl_x);
    }
}

#[test]
fn split_every_two_is_the_papers_split() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(scene2nerf(dir.path()).arg("convert").arg(fixture("bpy/nerf_ring.json")).args([
        "--to",
        "nerf-synthetic",
        "-o",
        "ds",
        "--split-every",
        "2",
    ]));
    let train = json(&dir.path().join("ds/transforms_train.json"));
    let test = json(&dir.path().join("ds/transforms_test.json"));
    let (tr, te) = (train["frames"].as_array().unwrap(), test["frames"].as_array().unwrap());
    assert_eq!((tr.len(), te.len()), (200, 200));
    assert_eq!(tr[0]["file_path"], "./train/ring_track_000");
    assert_eq!(tr[1]["file_path"], "./train/ring_track_002");
    assert_eq!(te[0]["file_path"], "./test/ring_track_001");
}

#[test]
fn template_scenes_keep_the_template_and_take_the_pose() {
    let dir = tempfile::tempdir().unwrap();
    let template = fixture("mitsuba/corner/corner.xml");
    run_ok(
        scene2nerf(dir.path())
            .arg("convert")
            .arg(fixture("bpy/objects.json"))
            .args(["--to", "mitsuba-xml", "-o", "views", "--template"])
            .arg(&template),
    );
    let cams = read_cameras(&fixture("bpy/objects.json"));
    let files: Vec<_> = std::fs::read_dir(dir.path().join("views")).unwrap().collect();
    assert_eq!(files.len(), cams.len());
    let original = std::fs::read_to_string(&template).unwrap();
    for c in &cams {
        let path = dir.path().join("views").join(format!("{}.xml", c.name));
        let text = std::fs::read_to_string(&path).unwrap();
        // Everything but the sensor is the template's text.
        assert!(text.contains(&original[original.find("<bsdf").unwrap()..]));
        let back = &read_cameras(&path)[0];
        assert!((back.origin() - c.origin()).length() < 1e-12);
        assert!((back.intrinsics.fl_x - c.intrinsics.fl_x).abs() < 1e-9 * c.intrinsics.fl_x);
    }
}

#[test]
fn real_mitsuba_sees_what_the_conventions_predict() {
    let Some(python) = python_with("mitsuba") else { return };
    let dir = tempfile::tempdir().unwrap();
    // Landscape and portrait fits and rotated cameras (extreme_public.json), plus shifted
    // principal points and a resolution percentage (written here) for principal_point_offset.
    std::fs::write(
        dir.path().join("shifted.json"),
        concat!(
            r#"{"cameras": [
          {"name": "shift_a", "matrix_world": [[0.8,-0.6,0,1],[0.6,0.8,0,2],[0,0,1,3],[0,0,0,1]],
           "data": {"type": "PERSP", "lens": 35, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "AUTO", "#,
            r#""shift_x": 0.1, "shift_y": -0.05},
           "render": {"resolution_x": 128, "resolution_y": 96, "resolution_percentage": 50}},
          {"name": "shift_b", "matrix_world": [[1,0,0,0],[0,0,-1,-4],[0,1,0,1],[0,0,0,1]],
           "data": {"type": "PERSP", "lens": 80, "sensor_width": 36, "sensor_height": 24, "#,
            r#""sensor_fit": "VERTICAL", "shift_x": -0.2, "shift_y": 0.3},
           "render": {"resolution_x": 40, "resolution_y": 60}}]}"#
        ),
    )
    .unwrap();
    run_ok(scene2nerf(dir.path()).arg("convert").arg(fixture("bpy/extreme_public.json")).args([
        "--to",
        "mitsuba-xml",
        "-o",
        "s.xml",
        "--skip-ortho",
    ]));
    run_ok(scene2nerf(dir.path()).args(["convert", "shifted.json", "--to", "mitsuba-xml", "-o", "t.xml"]));
    for file in ["s.xml", "t.xml"] {
        let cams = read_cameras(&dir.path().join(file));
        // For each sensor: its to_world, x_fov and the rays Mitsuba traces through three pixels.
        let script = r#"
import sys, json, mitsuba as mi
mi.set_variant('scalar_rgb')
scene = mi.load_file(sys.argv[1])
out = []
for s in scene.sensors():
    m = s.world_transform().matrix
    p = mi.traverse(s)
    size = s.film().size()
    rays = []
    for (i, j) in [(0, 0), (size[1] // 3, size[0] // 2), (size[1] - 1, size[0] - 1)]:
        ray, _ = s.sample_ray(0.0, 0.5, mi.Point2f((j + 0.5) / size[0], (i + 0.5) / size[1]), mi.Point2f(0.5, 0.5))
        rays.append([i, j, [ray.d[0], ray.d[1], ray.d[2]]])
    out.append({"to_world": [[m[r][c] for c in range(4)] for r in range(4)],
                "x_fov": float(p['x_fov'][0]) if hasattr(p['x_fov'], '__len__') else float(p['x_fov']),
                "size": [size[0], size[1]], "rays": rays})
print(json.dumps(out))
"#;
        let out = std::process::Command::new(&python).args(["-c", script]).arg(dir.path().join(file)).output().unwrap();
        assert!(out.status.success(), "mitsuba failed: {}", String::from_utf8_lossy(&out.stderr));
        let got: Value = serde_json::from_slice(&out.stdout).unwrap();
        let got = got.as_array().unwrap();
        assert_eq!(got.len(), cams.len());
        // Mitsuba's scalar_rgb variant is float32: 1e-5 on unit vectors and fov degrees is ~100 ulps.
        for (c, g) in cams.iter().zip(got) {
            let predicted = c.world_from_camera * scene2nerf::converters::mitsuba::sensor::MITSUBA_FROM_OPENGL_CAMERA;
            let m = blender::matrix(&g["to_world"]).unwrap();
            for (x, y) in m.to_cols_array().iter().zip(predicted.to_cols_array()) {
                assert!((x - y).abs() < 1e-5 * y.abs().max(1.0), "{}: to_world {x} vs {y}", c.name);
            }
            let fov = c.intrinsics.fov_x_rad().to_degrees();
            assert!((g["x_fov"].as_f64().unwrap() - fov).abs() < 1e-4, "{}: x_fov", c.name);
            assert_eq!(g["size"], serde_json::json!([c.intrinsics.width, c.intrinsics.height]));
            for r in g["rays"].as_array().unwrap() {
                let (i, j) = (r[0].as_u64().unwrap() as u32, r[1].as_u64().unwrap() as u32);
                let d = &r[2];
                let d = DVec3::new(d[0].as_f64().unwrap(), d[1].as_f64().unwrap(), d[2].as_f64().unwrap());
                let ours = c.pixel_ray(i, j, 0.5, 0.5);
                assert!((d - ours).length() < 1e-5, "{}: pixel ({i}, {j}) Mitsuba {d:?} vs ours {ours:?}", c.name);
            }
        }
    }
}

/// Per-object vertex boxes of an OBJ file (`o` groups, `v` lines).
fn obj_boxes(path: &Path) -> Vec<(String, DVec3, DVec3)> {
    let mut out: Vec<(String, DVec3, DVec3)> = Vec::new();
    for line in std::fs::read_to_string(path).unwrap().lines() {
        if let Some(name) = line.strip_prefix("o ") {
            out.push((name.trim().to_string(), DVec3::INFINITY, DVec3::NEG_INFINITY));
        } else if let Some(v) = line.strip_prefix("v ") {
            let n: Vec<f64> = v.split_whitespace().take(3).map(|t| t.parse().unwrap()).collect();
            let p = DVec3::new(n[0], n[1], n[2]);
            let last = out.last_mut().expect("v before o");
            last.1 = last.1.min(p);
            last.2 = last.2.max(p);
        }
    }
    out
}

/// Per-node vertex boxes of a glTF/GLB file: positions × the node's world transform.
fn gltf_boxes(path: &Path) -> Vec<(String, DVec3, DVec3)> {
    let (doc, buffers, _) = gltf::import(path).unwrap();
    let mut out = Vec::new();
    fn walk(node: gltf::Node, parent: DMat4, buffers: &[gltf::buffer::Data], out: &mut Vec<(String, DVec3, DVec3)>) {
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(|x| x as f64)));
        let world = parent * local;
        if let Some(mesh) = node.mesh() {
            let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
            for prim in mesh.primitives() {
                let reader = prim.reader(|b| Some(&buffers[b.index()]));
                for p in reader.read_positions().unwrap() {
                    let q = world.transform_point3(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                    lo = lo.min(q);
                    hi = hi.max(q);
                }
            }
            out.push((node.name().unwrap_or("").to_string(), lo, hi));
        }
        for child in node.children() {
            walk(child, world, buffers, out);
        }
    }
    for scene in doc.scenes() {
        for node in scene.nodes() {
            walk(node, DMat4::IDENTITY, &buffers, &mut out);
        }
    }
    out
}

#[test]
fn blender_boxes_converted_equal_the_exported_meshes() {
    // Blender's OBJ (forward −Z, up Y) and glTF (+Y up) exports of the same scenes: each
    // object's Blender Z-up vertex box, through the blender-to-y-up conversion, is the box of
    // the exported vertices. OBJ writes 6 decimals (5e-7) and glTF float32 (~1e-7 at these
    // sizes): 2e-6.
    let conv = AxisConversion::blender_to_y_up();
    let mut compared = 0;
    for name in ["suzanne_floor", "toy_loader"] {
        let file = blender::read(&fixture(&format!("bpy/scenes/{name}.json"))).unwrap();
        let obj = obj_boxes(&fixture(&format!("bpy/scenes/{name}.obj")));
        let glb = gltf_boxes(&fixture(&format!("bpy/scenes/{name}.glb")));
        assert!(!file.objects.is_empty());
        for o in &file.objects {
            let (lo, hi) = conv.bounds(o.world_min, o.world_max);
            for (kind, boxes) in [("obj", &obj), ("glb", &glb)] {
                let (_, blo, bhi) =
                    boxes.iter().find(|b| b.0 == o.name).unwrap_or_else(|| panic!("{name}.{kind}: no {}", o.name));
                assert!(
                    (lo - *blo).abs().max_element() < 2e-6 && (hi - *bhi).abs().max_element() < 2e-6,
                    "{name}.{kind} {}: {lo:?}…{hi:?} vs {blo:?}…{bhi:?}",
                    o.name
                );
                compared += 1;
            }
        }
    }
    assert!(compared >= 8);
}

#[test]
fn axes_flag_converts_poses_like_the_exporters() {
    // --axes blender-to-y-up equals --forward -Z --up Y, and maps a camera at Blender (1, 2, 3)
    // to (1, 3, −2).
    let dir = tempfile::tempdir().unwrap();
    let input = fixture("bpy/objects.json");
    run_ok(scene2nerf(dir.path()).arg("convert").arg(&input).args([
        "--to",
        "blender",
        "-o",
        "a.json",
        "--axes",
        "blender-to-y-up",
    ]));
    run_ok(scene2nerf(dir.path()).arg("convert").arg(&input).args([
        "--to",
        "blender",
        "-o",
        "b.json",
        "--forward",
        "-Z",
        "--up",
        "Y",
    ]));
    let (a, b, src) =
        (read_cameras(&dir.path().join("a.json")), read_cameras(&dir.path().join("b.json")), read_cameras(&input));
    for ((a, b), s) in a.iter().zip(&b).zip(&src) {
        assert_eq!(a.world_from_camera, b.world_from_camera);
        let o = s.origin();
        assert!((a.origin() - DVec3::new(o.x, o.z, -o.y)).length() < 1e-12);
    }
}

fn assert_no_output(dir: &Path) {
    let left: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(left.iter().all(|n| n.to_string_lossy().starts_with("in")), "output left behind: {left:?}");
}

#[test]
fn bad_inputs_name_file_and_line_and_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: [(&str, &str, &str, &[&str]); 7] = [
        (
            "in_bad.json",
            "{\"cameras\": [\n  {\"name\": \"a\",\n  \
            ]}",
            "mitsuba-vec",
            &["in_bad.json:3", "malformed JSON"],
        ),
        (
            "in_missing.json",
            concat!(
                r#"{"cameras": [{"name": "cam", "matrix_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "#,
                r#""data": {"type": "PERSP"}, "render": {}}]}"#
            ),
            "nerfstudio",
            &["in_missing.json", "camera 0 \"cam\"", "missing field \"data."],
        ),
        (
            "in_bad.xml",
            "<scene version=\"3.0.0\">\n<sensor type=\"perspective\">\n\
            </scene>",
            "blender",
            &["in_bad.xml:3", "malformed XML"],
        ),
        (
            "in_axis.xml",
            "<scene version=\"3.0.0\">\n<sensor type=\"perspective\">\n  <float name=\"fov\" \
            value=\"40\"/>\n  <string name=\"fov_axis\" value=\"sideways\"/>\n</sensor>\n\
            </scene>",
            "blender",
            &["in_axis.xml:4", "unknown fov_axis \"sideways\""],
        ),
        (
            "in_inf.xml",
            "<scene version=\"3.0.0\">\n<sensor type=\"perspective\" id=\"cam\">\n  <float name=\"fov\" \
            value=\"inf\"/>\n</sensor>\n</scene>",
            "nerfstudio",
            &["in_inf.xml:3", "camera 0 \"cam\"", "not finite"],
        ),
        (
            "in_short.txt",
            "0 0 2 0 0 0 0 1 0 40 0.01 100 32 32 0\n0 0 2 0 0 0 0 1 0 40 0.01 100 32 32\n",
            "blender",
            &["in_short.txt:2", "camera 1", "expected 15 numbers", "found 14"],
        ),
        (
            "in_nan.json",
            concat!(
                r#"{"frames": [{"file_path": "a", "#,
                r#""transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,"NaN"],[0,0,0,1]]}], "fl_x": 10, "w": 10, "#,
                r#""h": 10}"#
            ),
            "blender",
            &["in_nan.json", "camera 0 \"a\"", "must be a number"],
        ),
    ];
    for (name, text, to, expect) in cases {
        std::fs::write(d.join(name), text).unwrap();
        let err = run_err(scene2nerf(d).args(["convert", name, "--to", to, "-o", "out_file"]));
        for e in expect {
            assert!(err.contains(e), "{name}: expected {e:?} in:\n{err}");
        }
        assert_no_output(d);
    }
    // A pose the target cannot hold: a shifted principal point into the 15-number vector.
    std::fs::write(
        d.join("in_shift.json"),
        concat!(
            r#"{"cameras": [{"name": "shifted", "matrix_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]],
           "data": {"type": "PERSP", "lens": 50, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "AUTO", "#,
            r#""shift_x": 0.1},
           "render": {"resolution_x": 64, "resolution_y": 48}}]}"#
        ),
    )
    .unwrap();
    let err = run_err(scene2nerf(d).args(["convert", "in_shift.json", "--to", "mitsuba-vec", "-o", "out.txt"]));
    assert!(err.contains("camera 0 \"shifted\"") && err.contains("principal point"), "{err}");
    assert_no_output(d);
}

#[test]
fn blender_rules_match_real_blender_on_random_cameras() {
    // Real Blender (bpy) builds 150 cameras with random lens (including below its 1 mm minimum),
    // sensor sizes and fit, shifts, resolutions, percentages and pixel aspects (some outside
    // the RNA ranges), and reports the *requested* values plus its projection matrix
    // (`calc_matrix_camera` at the rendered size). The converter reads the requested values,
    // clamps them as Blender does, and must give the intrinsics of Blender's matrix. Blender's
    // matrices are float32: 1e-5 relative.
    let Some(python) = python_with("bpy") else { return };
    let dir = tempfile::tempdir().unwrap();
    let script = r#"
import sys, json, random, bpy
random.seed(12345)
scene = bpy.context.scene
cams = []
for i in range(150):
    data = bpy.data.cameras.new(f"c{i}")
    ob = bpy.data.objects.new(f"c{i}", data)
    scene.collection.objects.link(ob)
    req = {
        "type": "PERSP",
        "lens": random.choice([0.5, 1.0, 5000.0, random.uniform(1, 300)]),
        "sensor_width": random.choice([0.5, random.uniform(1, 60)]),
        "sensor_height": random.uniform(1, 60),
        "sensor_fit": random.choice(["AUTO", "HORIZONTAL", "VERTICAL"]),
        "shift_x": random.uniform(-1.5, 1.5),
        "shift_y": random.uniform(-1.5, 1.5),
        "clip_start": 0.1, "clip_end": 100.0,
    }
    ren = {
        "resolution_x": random.choice([2, 4, random.randint(4, 3000)]),
        "resolution_y": random.choice([3, random.randint(4, 3000)]),
        "resolution_percentage": random.choice([1, 25, 50, 100, 150, random.randint(1, 300)]),
        "pixel_aspect_x": random.choice([0.5, 1.0, random.uniform(1, 3)]),
        "pixel_aspect_y": random.choice([1.0, random.uniform(1, 3), 250.0]),
    }
    for k, v in req.items():
        if k != "type":
            setattr(data, k, v)
    for k, v in ren.items():
        setattr(scene.render, k, v)
    r = scene.render
    w = r.resolution_x * r.resolution_percentage // 100
    h = r.resolution_y * r.resolution_percentage // 100
    if w == 0 or h == 0:
        continue  # Blender cannot render under one pixel; the reader rejects it (unit test)
    bpy.context.view_layer.update()
    p = ob.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=w, y=h,
                              scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y)
    cams.append({"name": ob.name, "matrix_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "data": req, "render": ren,
                 "blender": {"w": w, "h": h, "p": [[p[a][b] for b in range(4)] for a in range(4)]}})
json.dump({"cameras": cams}, open(sys.argv[1], "w"))
"#;
    let path = dir.path().join("random.json");
    let out = std::process::Command::new(&python)
        .args(["-c", script])
        .arg(&path)
        .env("HOME", dir.path())
        .env("BLENDER_USER_RESOURCES", dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "bpy failed: {}", String::from_utf8_lossy(&out.stderr));
    let raw = json(&path);
    let ours = blender::read(&path).unwrap();
    assert!(ours.cameras.len() > 100, "{} cameras", ours.cameras.len());
    for (rec, g) in ours.cameras.iter().zip(raw["cameras"].as_array().unwrap()) {
        let b = &g["blender"];
        let (w, h) = (b["w"].as_f64().unwrap(), b["h"].as_f64().unwrap());
        let p = |r: usize, c: usize| b["p"][r][c].as_f64().unwrap();
        // OpenGL projection of Blender's view plane: x_ndc = P00·x/(−z) − P02, u = (x_ndc + 1)·W/2;
        // v (top-left) = (1 − y_ndc)·H/2.
        let want = [p(0, 0) * w / 2.0, p(1, 1) * h / 2.0, (1.0 - p(0, 2)) * w / 2.0, (1.0 + p(1, 2)) * h / 2.0];
        let k = rec.camera().unwrap().intrinsics;
        assert_eq!((k.width as f64, k.height as f64), (w, h), "{}", rec.name);
        // Blender builds the view plane in float32: a principal point far off the image (large
        // shift × large pixel aspect) loses precision in r − l, about 2 ε₃₂ |shift offset| / W
        // relative. The tolerance grows with that offset (ε₃₂ = 6e-8, ×5 for the other terms).
        let off = (k.cx - w / 2.0).abs() / w + (k.cy - h / 2.0).abs() / h;
        let tol = 1e-5 + 6e-7 * off;
        for (got, want, what) in
            [(k.fl_x, want[0], "fl_x"), (k.fl_y, want[1], "fl_y"), (k.cx, want[2], "cx"), (k.cy, want[3], "cy")]
        {
            let scale = want.abs().max(w.max(h));
            assert!((got - want).abs() <= tol * scale, "{} {what}: ours {got}, Blender {want}\n{}", rec.name, g);
        }
    }
}

#[test]
fn width_height_rescale_and_mitsuba_parameters_apply() {
    let dir = tempfile::tempdir().unwrap();
    // --width/--height on a sized input: the same view at another resolution.
    run_ok(scene2nerf(dir.path()).arg("convert").arg(fixture("bpy/nerf_ring.json")).args([
        "--to",
        "instant-ngp",
        "-o",
        "half.json",
        "--width",
        "400",
        "--height",
        "200",
    ]));
    let v = json(&dir.path().join("half.json"));
    // 800 px at fl 1111.11 → 400 px: fl_x halves; 800 → 200 rows: fl_y quarters (non-square).
    assert!((v["fl_x"].as_f64().unwrap() - 1111.111068725586 / 2.0).abs() < 1e-3);
    assert!((v["fl_y"].as_f64().unwrap() - 1111.111068725586 / 4.0).abs() < 1e-3);
    assert_eq!(
        (v["w"].as_u64(), v["h"].as_u64(), v["cx"].as_f64(), v["cy"].as_f64()),
        (Some(400), Some(200), Some(200.0), Some(100.0))
    );
    // A version 0.6.0 scene with camelCase names and a $parameter, overridden with -D.
    std::fs::write(
        dir.path().join("in_old.xml"),
        "<scene version=\"0.6.0\">\n<default name=\"fov\" value=\"30\"/>\n<sensor type=\"perspective\">\n  <float \
            name=\"fov\" value=\"$fov\"/>\n  <string name=\"fovAxis\" value=\"y\"/>\n  <float name=\"nearClip\" \
            value=\"0.5\"/>\n  <transform name=\"toWorld\"><lookAt origin=\"0,0,5\" target=\"0,0,0\" \
            up=\"0,1,0\"/></transform>\n  <film type=\"hdrfilm\"><integer name=\"width\" value=\"20\"/><integer \
            name=\"height\" value=\"10\"/></film>\n</sensor>\n</scene>\n",
    )
    .unwrap();
    run_ok(scene2nerf(dir.path()).args([
        "convert",
        "in_old.xml",
        "--to",
        "nerfstudio",
        "-o",
        "old.json",
        "-D",
        "fov=60",
    ]));
    let v = json(&dir.path().join("old.json"));
    // fov 60° along y on a 10 px high image: fl = 5 / tan 30°.
    assert!((v["fl_y"].as_f64().unwrap() - 5.0 / 30f64.to_radians().tan()).abs() < 1e-9);
    let m = blender::matrix(&v["frames"][0]["transform_matrix"]).unwrap();
    assert_eq!(m.w_axis.truncate(), DVec3::new(0.0, 0.0, 5.0));
    assert!((m.z_axis.truncate() - DVec3::Z).length() < 1e-15, "looking down −z: camera +z axis is world +z");
}

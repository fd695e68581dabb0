//! Scene loading against the real Mitsuba 3: the bundled scenes and the Mitsuba fixtures load in
//! both, with the same world boxes, mesh triangle counts, camera centres and film sizes. (There
//! is no `scene` subcommand; these tests call the library, and Mitsuba through Python.)
//!
//! Plain Mitsuba has no transient plugins, so the script swaps mitransient's
//! `transient_hdr_film` / `transient_path` for `hdrfilm` / `path` (dropping their time-window
//! properties) before loading with the `scalar_rgb` variant; geometry and sensors are untouched.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util;

const MITSUBA_SCRIPT: &str = r#"
import json, os, re, sys
import mitsuba as mi
mi.set_variant('scalar_rgb')
out = {}
for path in sys.argv[1:]:
    text = open(path).read()
    text = text.replace('transient_hdr_film', 'hdrfilm').replace('transient_path', 'path')
    text = re.sub(r'\s*<(integer|float|boolean) name="'
                  r'(temporal_bins|start_opl|bin_width_opl|camera_unwarp)"[^>]*/>', '', text)
    tmp = os.path.join(os.path.dirname(os.path.abspath(path)), '.mitsuba_check_%d.xml' % os.getpid())
    open(tmp, 'w').write(text)
    try:
        scene = mi.load_file(tmp)
    finally:
        os.remove(tmp)
    box = scene.bbox()
    sensor = scene.sensors()[0]
    out[path] = {
        'min': [float(v) for v in box.min], 'max': [float(v) for v in box.max],
        'meshes': {s.id(): int(s.face_count()) for s in scene.shapes() if s.is_mesh()},
        'origin': [float(v) for v in sensor.world_transform().translation()],
        'film': [int(v) for v in sensor.film().size()],
    }
print(json.dumps(out))
"#;

fn scene_files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<PathBuf> = ["toy_loader", "suzanne_floor", "bunny", "teapot"]
        .iter()
        .map(|n| root.join("scenes").join(n).join("scene.xml"))
        .collect();
    files.push(util::fixture("mitsuba/corner/corner.xml"));
    files.push(util::fixture("mitsuba/plane/plane.xml"));
    files
}

#[test]
fn scenes_load_as_in_real_mitsuba() {
    let Some(python) = util::python_with("mitsuba") else { return };
    let files = scene_files();
    let out = Command::new(python).arg("-c").arg(MITSUBA_SCRIPT).args(&files).output().expect("running Python");
    assert!(out.status.success(), "Mitsuba failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or("")).expect("Mitsuba's JSON");
    for file in &files {
        let reference = &json[file.to_str().unwrap()];
        let scene = scene2nerf::scene::load(file, &[]).unwrap();
        let vec3 = |v: &serde_json::Value| {
            glam::Vec3::new(v[0].as_f64().unwrap() as f32, v[1].as_f64().unwrap() as f32, v[2].as_f64().unwrap() as f32)
        };
        let (lo, hi) = scene.bounds();
        // Both store float32 world positions computed from the same XML transforms; Mitsuba
        // composes in float32, we in f64: a few ulps of coordinates up to 4 m, ≤ 2e-6.
        assert!(
            (lo - vec3(&reference["min"])).abs().max_element() < 2e-6,
            "{}: {lo} vs {}",
            file.display(),
            reference["min"]
        );
        assert!(
            (hi - vec3(&reference["max"])).abs().max_element() < 2e-6,
            "{}: {hi} vs {}",
            file.display(),
            reference["max"]
        );
        // (Mitsuba's `cube` does not keep its id: such meshes are left out.)
        for (id, faces) in reference["meshes"].as_object().unwrap().iter().filter(|(id, _)| !id.is_empty()) {
            let mesh = scene.mesh(id).unwrap_or_else(|| panic!("{}: no mesh {id}", file.display()));
            assert_eq!(mesh.triangles.len() as u64, faces.as_u64().unwrap(), "{}: {id}", file.display());
        }
        let sensor = &scene.sensors[0];
        let origin = sensor.camera.origin().as_vec3();
        assert!((origin - vec3(&reference["origin"])).abs().max_element() < 1e-6, "{}", file.display());
        assert_eq!(
            [sensor.film.width as u64, sensor.film.height as u64],
            [reference["film"][0].as_u64().unwrap(), reference["film"][1].as_u64().unwrap()]
        );
    }
}

/// Analytic shapes under rotations, non-uniform and mirroring scales and `flip_normals`, plus a
/// flipped OBJ: rays cast by the real Mitsuba (`scene.ray_intersect`) and by brute force on our
/// tessellation hit the same surfaces at the same distances with the same normal orientation —
/// which is what decides a one-sided BSDF's front.
const SHAPES_XML: &str = concat!(
    r#"<scene version="3.0.0">
  <shape type="rectangle" id="rect">
    <transform name="to_world"><scale x="0.8" y="0.5"/><rotate x="1" angle="-60"/>"#,
    r#"<translate x="-2" y="0" z="0"/></transform>
  </shape>
  <shape type="rectangle" id="rect_flipped">
    <boolean name="flip_normals" value="true"/>
    <transform name="to_world"><scale value="0.6"/><rotate y="1" angle="30"/><translate x="2" y="0" z="0"/>"#,
    r#"</transform>
  </shape>
  <shape type="cube" id="cube">
    <transform name="to_world"><scale x="0.3" y="0.6" z="0.2"/><rotate z="1" angle="25"/>"#,
    r#"<rotate x="1" angle="15"/><translate x="0" y="1.5" z="0"/></transform>
  </shape>
  <shape type="sphere" id="sphere"><point name="center" x="0" y="-1.5" z="0"/><float name="radius" value="0.7"/>"#,
    r#"</shape>
  <shape type="disk" id="disk_mirrored">
    <transform name="to_world"><scale x="-0.5" y="0.5" z="0.5"/><rotate x="1" angle="20"/>"#,
    r#"<translate x="-2" y="-1.8" z="0"/></transform>
  </shape>
  <shape type="obj" id="quad_flipped">
    <string name="filename" value="quad.obj"/>
    <boolean name="flip_normals" value="true"/>
    <transform name="to_world"><translate x="1.2" y="-2.2" z="-0.2"/></transform>
  </shape>
</scene>"#
);

const RAYS_SCRIPT: &str = r#"
import json, sys
import mitsuba as mi
mi.set_variant('scalar_rgb')
scene = mi.load_file(sys.argv[1])
out = []
for o, d in json.load(open(sys.argv[2])):
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*d)))
    out.append([float(si.t), [float(v) for v in si.n]] if si.is_valid() else None)
print(json.dumps(out))
"#;

#[test]
fn analytic_shapes_intersect_as_in_real_mitsuba() {
    let Some(python) = util::python_with("mitsuba") else { return };
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("shapes.xml"), SHAPES_XML).unwrap();
    std::fs::write(dir.path().join("quad.obj"), "v 0 0 0\nv 0.8 0 0\nv 0.8 0.8 0\nv 0 0.8 0\nf 1 2 3 4\n").unwrap();
    let scene = scene2nerf::scene::load(&dir.path().join("shapes.xml"), &[]).unwrap();
    // Rays from a few viewpoints toward a grid over the scene, front and back.
    let mut rays = Vec::new();
    for eye in [glam::DVec3::new(0.3, 0.2, 6.0), glam::DVec3::new(-0.4, 0.3, -6.0), glam::DVec3::new(5.0, 1.0, 2.0)] {
        for i in 0..28 {
            for j in 0..28 {
                let target =
                    glam::DVec3::new(-3.0 + 6.0 * (j as f64 + 0.5) / 28.0, -3.0 + 6.0 * (i as f64 + 0.5) / 28.0, 0.0);
                rays.push((eye, (target - eye).normalize()));
            }
        }
    }
    let json: Vec<[[f64; 3]; 2]> = rays.iter().map(|(o, d)| [o.to_array(), d.to_array()]).collect();
    std::fs::write(dir.path().join("rays.json"), serde_json::to_string(&json).unwrap()).unwrap();
    let out = Command::new(python)
        .arg("-c")
        .arg(RAYS_SCRIPT)
        .arg(dir.path().join("shapes.xml"))
        .arg(dir.path().join("rays.json"))
        .output()
        .expect("running Python");
    assert!(out.status.success(), "Mitsuba failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let reference: Vec<Option<(f64, [f64; 3])>> =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    let (mut both, mut disagree) = (0, 0);
    for ((origin, direction), mitsuba) in rays.iter().zip(&reference) {
        let ours = first_hit(&scene, *origin, *direction);
        match (ours, mitsuba) {
            (None, None) => {}
            (Some((t, n)), Some((t_ref, n_ref))) => {
                both += 1;
                // Distances: the sphere's facets are inside the true sphere by at most 6.0e-4
                // of its radius 0.7 (0.42 mm), which a ray meeting the surface at cos θ sees as
                // 0.42 mm / cos θ; flat shapes agree to float precision (1e-5 at 6 m).
                let n_ref = glam::DVec3::from_array(*n_ref).normalize();
                let cos = n_ref.dot(*direction).abs();
                let tolerance = 1e-5 + 4.3e-4 / cos.max(0.02);
                assert!(
                    (t - t_ref).abs() < tolerance,
                    "ray {origin} {direction}: t {t} vs Mitsuba {t_ref} (cos {cos})"
                );
                // Orientation: the same side (facet vs true sphere normal differ by < 0.05 rad).
                assert!(n.dot(n_ref) > 0.99, "ray {origin} {direction}: normal {n} vs Mitsuba {n_ref}");
            }
            _ => disagree += 1,
        }
    }
    // Hit/miss may differ only for rays grazing the sphere's and disks' polygonal outlines.
    // (522 of 2352 rays hit in both, 0 disagree, at the time of writing.)
    assert!(both > 400, "{both} rays hit in both");
    assert!(disagree * 100 < both, "{disagree} of {both} rays disagree on hit or miss");
}

/// The nearest triangle along a ray and its geometric (winding) normal, by brute force.
fn first_hit(
    scene: &scene2nerf::scene::Scene,
    origin: glam::DVec3,
    direction: glam::DVec3,
) -> Option<(f64, glam::DVec3)> {
    let mut nearest: Option<(f64, glam::DVec3)> = None;
    for mesh in &scene.meshes {
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize].as_dvec3());
            let (e1, e2) = (b - a, c - a);
            let p = direction.cross(e2);
            let det = e1.dot(p);
            if det.abs() < 1e-15 {
                continue;
            }
            let s = origin - a;
            let (u, q) = (s.dot(p) / det, s.cross(e1));
            let v = direction.dot(q) / det;
            let distance = e2.dot(q) / det;
            if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && distance > 1e-9 && nearest.is_none_or(|(n, _)| distance < n) {
                nearest = Some((distance, e1.cross(e2).normalize()));
            }
        }
    }
    nearest
}

/// Loads each `(file, params)` case with real Mitsuba and prints, per case, the integrator's
/// `max_depth` or null when Mitsuba refuses the file (the message is printed to stderr).
const PARAMS_SCRIPT: &str = r#"
import json, re, sys
import mitsuba as mi
mi.set_variant('scalar_rgb')
out = []
for case in json.load(open(sys.argv[1])):
    try:
        scene = mi.load_file(case['file'], **case['params'])
        depth = int(re.search(r'max_depth = (-?\d+)', str(scene.integrator())).group(1))
        out.append(-1 if depth == 0xffffffff else depth)
    except Exception as e:
        print(case['file'], case['params'], e, file=sys.stderr)
        out.append(None)
print(json.dumps(out))
"#;

/// `$name` parameters, `<default>`s and overrides (`-D`) resolve as in the real Mitsuba: the
/// same value where Mitsuba loads the file, an error where it refuses it. Each case puts the
/// parameter into the integrator's `max_depth`, which both loaders expose.
#[test]
fn parameters_resolve_as_in_real_mitsuba() {
    let Some(python) = util::python_with("mitsuba") else { return };
    let dir = tempfile::tempdir().unwrap();
    let scene = |defaults: &str, value: &str, after: &str| {
        format!(
            "<scene version=\"3.0.0\">{defaults}<integrator type=\"path\">\
             <integer name=\"max_depth\" value=\"{value}\"/></integrator>{after}</scene>"
        )
    };
    let d3 = "<default name=\"d\" value=\"3\"/>";
    let cases: Vec<(String, Vec<(&str, &str)>)> = vec![
        (scene(d3, "$d", ""), vec![]),
        (scene(d3, "$d", ""), vec![("d", "5")]),
        (scene("", "4", ""), vec![("foo", "1")]),
        (scene(d3, "4", ""), vec![("d", "5")]),
        (scene("", "$d", ""), vec![]),
        (scene("", "$d", ""), vec![("d", "2")]),
        (scene(d3, "$d", ""), vec![("d", "")]),
        (scene("<default name=\"res\" value=\"1\"/><default name=\"resx\" value=\"7\"/>", "$resx", ""), vec![]),
        (scene("<default name=\"res\" value=\"1\"/><default name=\"resx\" value=\"7\"/>", "$res", ""), vec![]),
        (scene("<default name=\"d\" value=\"3\"/><default name=\"d\" value=\"6\"/>", "$d", ""), vec![]),
        (scene("", "$d", d3), vec![]),
        (scene(d3, "$dd", ""), vec![]),
        (scene("<default name=\"e\" value=\"9\"/><default name=\"d\" value=\"$e\"/>", "$d", ""), vec![]),
        (scene("<default name=\"e\" value=\"9\"/><default name=\"d\" value=\"$e\"/>", "$d", ""), vec![("e", "4")]),
        (scene(d3, "$d", ""), vec![("d", "2.0")]),
        (scene("", "0", ""), vec![]),
        (scene("", "-1", ""), vec![]),
        (scene("", "-2", ""), vec![]),
    ];
    let mut listing = Vec::new();
    let mut ours = Vec::new();
    for (i, (text, params)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("case{i}.xml"));
        std::fs::write(&path, text).unwrap();
        let params: Vec<(String, String)> = params.iter().map(|(n, v)| (n.to_string(), v.to_string())).collect();
        let map: serde_json::Map<String, serde_json::Value> =
            params.iter().map(|(n, v)| (n.clone(), serde_json::Value::from(v.clone()))).collect();
        listing.push(serde_json::json!({"file": path, "params": map}));
        ours.push(scene2nerf::scene::load(&path, &params).map(|s| s.integrator.unwrap().max_depth as i64).ok());
    }
    let list = dir.path().join("cases.json");
    std::fs::write(&list, serde_json::to_string(&listing).unwrap()).unwrap();
    let out = Command::new(python).arg("-c").arg(PARAMS_SCRIPT).arg(&list).output().expect("running Python");
    assert!(out.status.success(), "Python failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let reference: Vec<Option<i64>> =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    for (i, ((text, params), (ours, mitsuba))) in cases.iter().zip(ours.iter().zip(&reference)).enumerate() {
        assert_eq!(ours, mitsuba, "case {i}: {text} with {params:?} (None = refused)");
    }
    // The cases exercise both outcomes.
    assert!(reference.iter().any(Option::is_some) && reference.iter().any(Option::is_none));
}

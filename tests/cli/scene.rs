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
    text = re.sub(r'\s*<(integer|float|boolean) name="(temporal_bins|start_opl|bin_width_opl|camera_unwarp)"[^>]*/>', '', text)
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

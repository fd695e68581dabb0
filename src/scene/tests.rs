//! Loading tests against the fixtures: Blender's OBJ and glTF of one scene, the real meshes'
//! documented boxes, and the error messages of bad inputs.

use super::*;

fn fixture(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(path)
}

/// Blender's Z-up world point as the Y-up (x, z, −y) its OBJ and glTF exporters write.
fn y_up(v: &serde_json::Value) -> Vec3 {
    let c = |i: usize| v[i].as_f64().unwrap() as f32;
    Vec3::new(c(0), c(2), -c(1))
}

fn close(a: Vec3, b: Vec3, tolerance: f32) -> bool {
    (a - b).abs().max_element() <= tolerance
}

/// Per-object boxes from the Blender fixture, converted to Y up ((min, max) of the converted
/// corners, since z = −y swaps which end is the minimum).
fn blender_boxes(scene: &str) -> Vec<(String, Vec3, Vec3, usize)> {
    let text = std::fs::read_to_string(fixture(&format!("bpy/scenes/{scene}.json"))).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            let (a, b) = (y_up(&o["vertices_world_min"]), y_up(&o["vertices_world_max"]));
            let triangles = o["triangles"].as_u64().unwrap() as usize;
            (o["name"].as_str().unwrap().to_owned(), a.min(b), a.max(b), triangles)
        })
        .collect()
}

#[test]
fn blender_obj_and_gltf_give_the_same_world_boxes() {
    for scene in ["toy_loader", "suzanne_floor"] {
        let obj = load(&fixture(&format!("bpy/scenes/{scene}.obj")), &[]).unwrap();
        let glb = load(&fixture(&format!("bpy/scenes/{scene}.glb")), &[]).unwrap();
        assert!(obj.sensors.is_empty() && obj.emitters.is_empty() && obj.integrator.is_none());
        assert!(glb.unsupported.is_empty(), "{:?}", glb.unsupported);
        for (name, min, max, triangles) in blender_boxes(scene) {
            let from_obj = obj.mesh(&name).unwrap_or_else(|| panic!("{scene}: no OBJ mesh {name}"));
            let from_glb = glb.mesh(&name).unwrap_or_else(|| panic!("{scene}: no glTF mesh {name}"));
            assert_eq!(from_obj.triangles.len(), triangles, "{scene}/{name}");
            assert_eq!(from_glb.triangles.len(), triangles, "{scene}/{name}");
            // The OBJ stores world positions with 6 decimals (rounding ≤ 5e-7) of Blender's
            // float32 values; glTF stores float32 local positions and node transforms, so a
            // world coordinate up to 4 m carries ≈ 4 ulp(4) ≈ 2e-6 of arithmetic error.
            for (what, mesh) in [("obj", from_obj), ("glb", from_glb)] {
                let (lo, hi) = mesh.bounds();
                assert!(close(lo, min, 2e-6) && close(hi, max, 2e-6), "{scene}/{name} {what}: {lo} {hi} vs {min} {max}");
            }
        }
        let (a, b) = (obj.bounds(), glb.bounds());
        assert!(close(a.0, b.0, 2e-6) && close(a.1, b.1, 2e-6), "{scene}: {a:?} vs {b:?}");
    }
}

#[test]
fn blender_materials_become_diffuse_albedo() {
    let obj = load(&fixture("bpy/scenes/toy_loader.obj"), &[]).unwrap();
    let glb = load(&fixture("bpy/scenes/toy_loader.glb"), &[]).unwrap();
    // toy_loader.mtl: Body is Yellow (Kd 0.9 0.7 0.1), Ground is Ground (Kd 0.4).
    for scene in [&obj, &glb] {
        let albedo = |name: &str| match &scene.materials[scene.mesh(name).unwrap().material] {
            Material::Diffuse { reflectance: Texture::Constant(rgb), twosided: true } => *rgb,
            other => panic!("{name}: {other:?}"),
        };
        let body = albedo("Body");
        let ground = albedo("Ground");
        // Blender writes the same linear colour to the MTL (6 decimals) and the glTF factor.
        for (got, want) in [(body, [0.9, 0.7, 0.1]), (ground, [0.4, 0.4, 0.4])] {
            for c in 0..3 {
                assert!((got[c] - want[c]).abs() < 1e-6, "{got:?} vs {want:?}");
            }
        }
    }
}

#[test]
fn real_meshes_have_their_documented_boxes() {
    // fixtures/scenes/README.md, to the 2 decimals it gives: ±0.005, plus float slack since it
    // rounds half up (the teapot's y = 7.875 is written 7.88).
    let cases = [
        ("scenes/bunny.obj", 3674, Vec3::new(-4.96, 0.0, -3.73), Vec3::new(4.95, 9.65, 3.81)),
        ("scenes/teapot.obj", 992, Vec3::new(-16.07, -7.88, -10.0), Vec3::new(16.07, 7.88, 10.0)),
    ];
    for (file, triangles, min, max) in cases {
        let scene = load(&fixture(file), &[]).unwrap();
        assert_eq!(scene.triangle_count(), triangles, "{file}");
        let (lo, hi) = scene.bounds();
        assert!(close(lo, min, 0.00501) && close(hi, max, 0.00501), "{file}: {lo} {hi}");
        // No MTL: Mitsuba's default albedo.
        assert!(matches!(scene.materials[scene.meshes[0].material], Material::Diffuse { reflectance: Texture::Constant([0.5, 0.5, 0.5]), .. }));
    }
}

#[test]
fn ply_and_obj_of_the_same_quad_agree() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("quad.ply");
    std::fs::write(
        &ply,
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n2 0 0\n2 2 0\n0 2 0\n4 0 1 2 3\n",
    )
    .unwrap();
    let from_ply = load(&ply, &[]).unwrap();
    let from_obj = load(&fixture("mitsuba/corner/wall_quad.obj"), &[]).unwrap();
    assert_eq!(from_ply.meshes[0].triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(from_ply.bounds(), from_obj.bounds());
    assert_eq!(from_ply.bounds(), (Vec3::ZERO, Vec3::new(2.0, 2.0, 0.0)));
}

#[test]
fn empty_scene_bounds_are_finite() {
    let scene = Scene::default();
    assert!(scene.is_empty());
    assert_eq!(scene.bounds(), (Vec3::ZERO, Vec3::ZERO));
}

#[test]
fn bad_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let message = |path: &Path| format!("{:#}", load(path, &[]).unwrap_err());
    let missing = dir.path().join("missing.obj");
    assert!(message(&missing).contains("missing.obj"));
    let unknown = dir.path().join("scene.fbx");
    std::fs::write(&unknown, "x").unwrap();
    assert!(message(&unknown).contains("unknown scene format"));
    let bad_obj = dir.path().join("bad.obj");
    std::fs::write(&bad_obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n").unwrap();
    let m = message(&bad_obj);
    assert!(m.contains("bad.obj"), "{m}");
    let bad_glb = dir.path().join("bad.glb");
    std::fs::write(&bad_glb, "glTF but not really").unwrap();
    let m = message(&bad_glb);
    assert!(m.contains("bad.glb") && m.contains("invalid glTF"), "{m}");
    let params = [("spp".to_owned(), "4".to_owned())];
    assert!(format!("{:#}", load(&fixture("scenes/bunny.obj"), &params).unwrap_err()).contains("only apply"));
}

#[test]
fn bitmap_lookup_is_bilinear_with_v_up() {
    // A 2×2 image: top row (row 0) red, green; bottom row blue, white.
    let mut image = crate::io::Image::new(2, 2, 3);
    image.data = vec![1., 0., 0., 0., 1., 0., 0., 0., 1., 1., 1., 1.];
    let texture = Texture::Bitmap(Arc::new(image));
    // Texel centres: (u, v) = (0.25, 0.75) is the top-left texel.
    assert_eq!(texture.eval(Vec2::new(0.25, 0.75)), [1., 0., 0.]);
    assert_eq!(texture.eval(Vec2::new(0.75, 0.25)), [1., 1., 1.]);
    // Halfway between the two top texels: the mean of red and green.
    assert_eq!(texture.eval(Vec2::new(0.5, 0.75)), [0.5, 0.5, 0.]);
    // Repeat wrapping: u = 1.25 is u = 0.25.
    assert_eq!(texture.eval(Vec2::new(1.25, 0.75)), [1., 0., 0.]);
}

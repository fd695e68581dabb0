//! Loading tests against the fixtures: Blender's OBJ and glTF of one scene, the real meshes'
//! documented boxes, and the error messages of bad inputs.

use super::*;
use glam::DVec3;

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
                assert!(
                    close(lo, min, 2e-6) && close(hi, max, 2e-6),
                    "{scene}/{name} {what}: {lo} {hi} vs {min} {max}"
                );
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
        assert!(matches!(
            scene.materials[scene.meshes[0].material],
            Material::Diffuse { reflectance: Texture::Constant([0.5, 0.5, 0.5]), .. }
        ));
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
    assert!(m.contains("bad.obj:4") && m.contains("missing vertex"), "{m}");
    std::fs::write(&bad_obj, "v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let m = message(&bad_obj);
    assert!(m.contains("bad.obj:2") && m.contains("\"zero\""), "{m}");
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

fn geometric_normals(mesh: &Mesh) -> Vec<Vec3> {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            (b - a).cross(c - a).normalize()
        })
        .collect()
}

fn all_close(normals: &[Vec3], want: Vec3) -> bool {
    normals.iter().all(|n| n.abs_diff_eq(want, 1e-6))
}

#[test]
fn mitsuba_corner_matches_the_geometry_in_its_comments() {
    let scene = load(&fixture("mitsuba/corner/corner.xml"), &[]).unwrap();
    assert!(scene.unsupported.is_empty(), "{:?}", scene.unsupported);
    assert_eq!(scene.meshes.len(), 3);
    assert_eq!(scene.triangle_count(), 2 + 2 + 12);
    // floor y = 0, x,z in [0,2], facing +Y (rectangle rotated −90° about x, translated).
    let floor = scene.mesh("floor").unwrap();
    let (lo, hi) = floor.bounds();
    // Rotation by −90° in f64 then f32 storage: ≤ 1e-6 off the exact corners.
    assert!(close(lo, Vec3::ZERO, 1e-6) && close(hi, Vec3::new(2.0, 0.0, 2.0), 1e-6), "{lo} {hi}");
    assert!(all_close(&geometric_normals(floor), Vec3::Y));
    // back z = 0, x,y in [0,2], the hand-written quad facing +Z, face normals only.
    let back = scene.mesh("back").unwrap();
    assert_eq!(back.bounds(), (Vec3::ZERO, Vec3::new(2.0, 2.0, 0.0)));
    assert!(back.normals.is_none());
    assert!(all_close(&geometric_normals(back), Vec3::Z));
    // side: the cube scaled to x ∈ [−0.1, 0], y,z ∈ [0, 2]; its inner face x = 0 faces +X.
    let side = scene.mesh("side").unwrap();
    let (lo, hi) = side.bounds();
    assert!(close(lo, Vec3::new(-0.1, 0.0, 0.0), 1e-6) && close(hi, Vec3::new(0.0, 2.0, 2.0), 1e-6), "{lo} {hi}");
    let inner: Vec<Vec3> = side
        .triangles
        .iter()
        .zip(geometric_normals(side))
        .filter(|(t, _)| t.iter().all(|&i| side.positions[i as usize].x.abs() < 1e-6))
        .map(|(_, n)| n)
        .collect();
    assert_eq!(inner.len(), 2);
    assert!(all_close(&inner, Vec3::X));
    // One shared one-sided grey BSDF.
    assert!(scene.meshes.iter().all(|m| m.material == floor.material));
    assert!(matches!(
        scene.materials[floor.material],
        Material::Diffuse { reflectance: Texture::Constant([0.8, 0.8, 0.8]), twosided: false }
    ));
    // Film, integrator, emitter as the XML's defaults say.
    assert_eq!(scene.sensors.len(), 1);
    let sensor = &scene.sensors[0];
    assert_eq!(
        sensor.film,
        Film { width: 32, height: 32, temporal_bins: Some(300), start_opl: Some(6.0), bin_width_opl: Some(0.03) }
    );
    assert_eq!(scene.integrator, Some(IntegratorSettings { max_depth: -1, rr_depth: Some(5) }));
    assert_eq!(scene.emitters, vec![Emitter::Point { position: DVec3::new(3.0, 2.2, 3.4), intensity: 1.0 }]);
    // The camera, through the converters: at the lookat origin, looking at its target, 45° fov.
    let camera = &sensor.camera;
    let origin = DVec3::new(3.0, 2.2, 3.4);
    assert!((camera.origin() - origin).length() < 1e-12);
    let forward = (DVec3::splat(0.7) - origin).normalize();
    assert!((camera.forward() - forward).length() < 1e-12);
    assert!((camera.intrinsics.fov_x_rad() - 45f64.to_radians()).abs() < 1e-12);
    // Up is +Y: the camera's +Y axis has a positive world y.
    assert!(camera.world_from_camera.y_axis.y > 0.0);
}

#[test]
fn mitsuba_plane_is_the_scaled_rectangle_facing_the_camera() {
    let scene = load(&fixture("mitsuba/plane/plane.xml"), &[]).unwrap();
    assert_eq!(scene.triangle_count(), 2);
    let (lo, hi) = scene.bounds();
    assert_eq!((lo, hi), (Vec3::new(-1.5, -1.5, 0.0), Vec3::new(1.5, 1.5, 0.0)));
    assert!(all_close(&geometric_normals(&scene.meshes[0]), Vec3::Z));
    let sensor = &scene.sensors[0];
    assert_eq!(sensor.film.temporal_bins, Some(300));
    assert_eq!(sensor.film.start_opl, Some(3.95));
    assert_eq!(sensor.film.bin_width_opl, Some(0.002));
    assert!((sensor.camera.forward() - DVec3::NEG_Z).length() < 1e-12);
    assert_eq!(scene.emitters, vec![Emitter::Point { position: DVec3::new(0.0, 0.0, 2.0), intensity: 1.0 }]);
}

#[test]
fn mitsuba_params_override_defaults() {
    let params = [("res".to_owned(), "16".to_owned()), ("max_depth".to_owned(), "2".to_owned())];
    let scene = load(&fixture("mitsuba/corner/corner.xml"), &params).unwrap();
    assert_eq!((scene.sensors[0].film.width, scene.sensors[0].film.height), (16, 16));
    assert_eq!(scene.integrator.unwrap().max_depth, 2);
    assert_eq!(scene.sensors[0].camera.intrinsics.width, 16);
}

/// Without a `max_depth`, each integrator takes its own plugin's default: Mitsuba's C++ `path`
/// is unbounded (−1), mitransient's `transient_path` inherits the 6 of Mitsuba's Python
/// `ADIntegrator` (mitsuba/python/ad/integrators/common.py).
#[test]
fn integrator_max_depth_defaults_follow_each_plugin() {
    for (kind, expected) in [("path", -1), ("transient_path", 6)] {
        let xml = format!(r#"<scene version="3.0.0"><integrator type="{kind}"/><shape type="sphere"/></scene>"#);
        let (_dir, scene) = load_written(&[("s.xml", &xml)]);
        assert_eq!(scene.unwrap().integrator.unwrap().max_depth, expected, "{kind}");
    }
}

/// Writes `files` (name, text) into a fresh folder and loads the first one.
fn load_written(files: &[(&str, &str)]) -> (tempfile::TempDir, Result<Scene>) {
    let dir = tempfile::tempdir().unwrap();
    for (name, text) in files {
        std::fs::write(dir.path().join(name), text).unwrap();
    }
    let scene = load(&dir.path().join(files[0].0), &[]);
    (dir, scene)
}

#[test]
fn mitsuba_0_6_camel_case_scene_loads() {
    let xml = r#"<?xml version="1.0"?>
<scene version="0.6.0">
  <integrator type="path"><integer name="maxDepth" value="3"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="30"/><string name="fovAxis" value="y"/>
    <float name="nearClip" value="0.01"/>
    <transform name="toWorld"><lookAt origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="20"/></film>
  </sensor>
  <bsdf type="diffuse" id="red"><rgb name="diffuseReflectance" value="0.6, 0.1, 0.1"/></bsdf>
  <shape type="sphere">
    <point name="center" x="1" y="0" z="0"/><float name="radius" value="0.5"/>
    <ref id="red"/>
  </shape>
  <shape type="disk"><transform name="toWorld"><scale value="2"/></transform></shape>
</scene>"#;
    let (_dir, scene) = load_written(&[("old.xml", xml)]);
    let scene = scene.unwrap();
    assert_eq!(scene.integrator.unwrap().max_depth, 3);
    assert_eq!((scene.sensors[0].film.width, scene.sensors[0].film.height), (40, 20));
    // fov_axis y: 30° vertical.
    assert!((scene.sensors[0].camera.intrinsics.fov_y_rad() - 30f64.to_radians()).abs() < 1e-9);
    let sphere = &scene.meshes[0];
    let (lo, hi) = sphere.bounds();
    // Vertices on the true sphere: the box is centre ± radius up to f32 rounding.
    assert!(close(lo, Vec3::new(0.5, -0.5, -0.5), 1e-6) && close(hi, Vec3::new(1.5, 0.5, 0.5), 1e-6), "{lo} {hi}");
    assert!(matches!(
        scene.materials[sphere.material],
        Material::Diffuse { reflectance: Texture::Constant([0.6, 0.1, 0.1]), .. }
    ));
    let disk = &scene.meshes[1];
    assert!(all_close(&geometric_normals(disk), Vec3::Z));
    let (lo, hi) = disk.bounds();
    assert!(close(lo, Vec3::new(-2.0, -2.0, 0.0), 1e-6) && close(hi, Vec3::new(2.0, 2.0, 0.0), 1e-6));
    // No BSDF: Mitsuba's default one-sided diffuse 0.5.
    assert!(matches!(
        scene.materials[disk.material],
        Material::Diffuse { reflectance: Texture::Constant([0.5, 0.5, 0.5]), twosided: false }
    ));
}

#[test]
fn mitsuba_include_splices_shapes_and_bsdfs() {
    let main = r#"<scene version="3.0.0">
  <default name="albedo" value="0.3"/>
  <include filename="parts.xml"/>
  <shape type="rectangle" id="wall"><ref id="grey"/><boolean name="flip_normals" value="true"/></shape>
</scene>"#;
    let parts = r#"<scene version="3.0.0">
  <bsdf type="twosided" id="grey"><bsdf type="diffuse"><rgb name="reflectance" value="$albedo"/></bsdf></bsdf>
  <shape type="ply" id="quad"><string name="filename" value="quad.ply"/><ref id="grey"/></shape>
</scene>"#;
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let (_dir, scene) = load_written(&[("main.xml", main), ("parts.xml", parts), ("quad.ply", ply)]);
    let scene = scene.unwrap();
    let quad = scene.mesh("quad").unwrap();
    let wall = scene.mesh("wall").unwrap();
    assert_eq!(quad.material, wall.material);
    assert!(matches!(
        scene.materials[quad.material],
        Material::Diffuse { reflectance: Texture::Constant([0.3, 0.3, 0.3]), twosided: true }
    ));
    // The PLY had no normals and face_normals is off: smooth normals, here the face's +Z.
    assert!(all_close(quad.normals.as_ref().unwrap(), Vec3::Z));
    // flip_normals turns the rectangle to face −Z.
    assert!(all_close(&geometric_normals(wall), Vec3::NEG_Z));
}

#[test]
fn mitsuba_only_referenced_textures_are_decoded() {
    let dir = tempfile::tempdir().unwrap();
    let mut image = crate::io::Image::new(2, 2, 3);
    image.data = vec![1.0; 12];
    crate::io::write_png(&dir.path().join("used.png"), &image).unwrap();
    std::fs::write(dir.path().join("corrupt.png"), b"not a png").unwrap();
    let xml = r#"<scene version="3.0.0">
  <bsdf type="diffuse" id="textured">
    <texture type="bitmap" name="reflectance"><string name="filename" value="used.png"/></texture>
  </bsdf>
  <bsdf type="diffuse" id="unused">
    <texture type="bitmap" name="reflectance"><string name="filename" value="corrupt.png"/></texture>
  </bsdf>
  <texture type="bitmap" id="missing"><string name="filename" value="missing.png"/></texture>
  <bsdf type="diffuse" id="shared">
    <texture type="bitmap" name="reflectance"><string name="filename" value="used.png"/></texture>
  </bsdf>
  <shape type="rectangle"><ref id="textured"/></shape>
  <shape type="cube"><ref id="textured"/></shape>
  <shape type="disk"><ref id="shared"/></shape>
</scene>"#;
    std::fs::write(dir.path().join("scene.xml"), xml).unwrap();
    let before = texture::decoded_on_this_thread();
    let scene = load(&dir.path().join("scene.xml"), &[]).unwrap();
    // One decode for used.png (shared by two BSDFs and three shapes); the corrupt and the
    // missing files are never opened.
    assert_eq!(texture::decoded_on_this_thread() - before, 1);
    assert_eq!(scene.materials.len(), 2);
    match &scene.materials[scene.meshes[0].material] {
        Material::Diffuse { reflectance: Texture::Bitmap(image), .. } => assert_eq!(image.data, vec![1.0; 12]),
        other => panic!("{other:?}"),
    }
}

#[test]
fn mitsuba_plastic_and_conductor_approximations() {
    let xml = r#"<scene version="3.0.0">
  <shape type="rectangle" id="plastic"><bsdf type="roughplastic"><float name="alpha" value="0.2"/>
    <rgb name="diffuse_reflectance" value="0.1, 0.2, 0.3"/><float name="int_ior" value="1.5"/></bsdf></shape>
  <shape type="rectangle" id="smooth"><bsdf type="plastic"/></shape>
  <shape type="rectangle" id="gold"><bsdf type="conductor"><string name="material" value="Au"/></bsdf></shape>
  <shape type="rectangle" id="metal"><bsdf type="roughconductor">
    <rgb name="eta" value="2, 2, 2"/><rgb name="k" value="0, 0, 1"/></bsdf></shape>
</scene>"#;
    let (_dir, scene) = load_written(&[("s.xml", xml)]);
    let scene = scene.unwrap();
    let material = |id: &str| scene.materials[scene.mesh(id).unwrap().material].clone();
    match material("plastic") {
        Material::Plastic { diffuse: Texture::Constant(rgb), specular, alpha, twosided: false } => {
            assert_eq!(rgb, [0.1, 0.2, 0.3]);
            // η = 1.5 / 1.000277: F0 = ((η − 1)/(η + 1))² = 0.03989.
            let eta = 1.5 / 1.000_277f64;
            assert!((specular as f64 - ((eta - 1.0) / (eta + 1.0)).powi(2)).abs() < 1e-7);
            assert_eq!(alpha, 0.2);
        }
        other => panic!("{other:?}"),
    }
    // Mitsuba's defaults: polypropylene (1.49) in air, F0 = 0.0386; smooth.
    assert!(
        matches!(material("smooth"), Material::Plastic { specular, alpha: 0.0, .. } if (specular - 0.0386).abs() < 1e-4)
    );
    assert!(matches!(material("gold"), Material::Conductor { reflectance: [1.0, 0.782, 0.344], alpha: 0.0, .. }));
    match material("metal") {
        Material::Conductor { reflectance, alpha, .. } => {
            // k = 0, η = 2: (1/3)² = 1/9; k = 1: (1 + 1)/(9 + 1) = 0.2.
            assert!((reflectance[0] - 1.0 / 9.0).abs() < 1e-6 && (reflectance[2] - 0.2).abs() < 1e-6);
            assert_eq!(alpha, 0.1);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn mitsuba_unsupported_elements_are_reported_once() {
    let xml = r#"<scene version="3.0.0">
  <emitter type="constant"/>
  <emitter type="constant"/>
  <emitter type="envmap"><string name="filename" value="sky.exr"/></emitter>
  <medium type="homogeneous" id="fog"/>
  <bsdf type="dielectric" id="glass"/>
  <shape type="cylinder"/>
  <shape type="rectangle"><emitter type="area"/></shape>
  <integrator type="volpath"/>
</scene>"#;
    let (_dir, scene) = load_written(&[("s.xml", xml)]);
    let scene = scene.unwrap();
    assert_eq!(
        scene.unsupported,
        vec![
            "emitter constant",
            "emitter envmap",
            "medium homogeneous",
            "shape cylinder",
            "emitter area (on a shape)",
            "integrator volpath",
            "bsdf dielectric",
        ]
    );
    // The rectangle itself is kept.
    assert_eq!(scene.triangle_count(), 2);
}

#[test]
fn mitsuba_bad_inputs_name_file_line_and_element() {
    let message = |xml: &str| {
        let (_dir, scene) = load_written(&[("bad.xml", xml), ("quad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")]);
        format!("{:#}", scene.unwrap_err())
    };
    let m = message("<scene version=\"3.0.0\">\n  <shape type=\"rectangle\">\n</scene>");
    assert!(m.contains("bad.xml"), "malformed: {m}");
    let m = message(
        "<scene version=\"3.0.0\">\n\n  <shape type=\"obj\" id=\"wall\"><string name=\"filename\" \
        value=\"nothere.obj\"/></shape>\n</scene>",
    );
    assert!(m.contains("bad.xml:3") && m.contains("id=\"wall\"") && m.contains("nothere.obj"), "missing mesh: {m}");
    let m = message(
        "<scene version=\"3.0.0\">\n  <shape type=\"sphere\">\n    <float name=\"radius\" \
        value=\"abc\"/>\n  </shape>\n</scene>",
    );
    assert!(m.contains("bad.xml:3") && m.contains("abc") && m.contains("<shape type=\"sphere\">"), "bad number: {m}");
    let m = message(
        "<scene version=\"3.0.0\">\n  <shape type=\"obj\"><string name=\"filename\" \
        value=\"quad.obj\"/>\n    <bsdf type=\"dielectric\"/>\n  </shape>\n</scene>",
    );
    assert!(m.contains("bad.xml:3") && m.contains("unknown BSDF type \"dielectric\""), "unknown bsdf: {m}");
    let m = message("<scene version=\"3.0.0\">\n  <shape type=\"cube\"><ref id=\"nope\"/></shape>\n</scene>");
    assert!(m.contains("bad.xml:2") && m.contains("\"nope\""), "unknown ref: {m}");
    let m = message(
        "<scene version=\"3.0.0\">\n  <bsdf type=\"twosided\" id=\"a\"><ref id=\"a\"/></bsdf>\n  <shape \
        type=\"cube\"><ref id=\"a\"/></shape>\n</scene>",
    );
    assert!(m.contains("contains itself"), "cycle: {m}");
    let m = message(
        "<scene version=\"3.0.0\">\n  <shape type=\"rectangle\"><transform name=\"to_world\"><scale \
        x=\"0\"/></transform></shape>\n</scene>",
    );
    assert!(m.contains("bad.xml:2") && m.contains("singular"), "singular: {m}");
    let m = message("<scene>\n</scene>");
    assert!(m.contains("bad.xml") && m.contains("version"), "no version: {m}");
    let m = message(
        "<scene version=\"3.0.0\">\n  <sensor type=\"perspective\">\n    <film \
        type=\"transient_hdr_film\">\n      <float name=\"bin_width_opl\" value=\"-1\"/>\n    </film>\n  </sensor>\n\
        </scene>",
    );
    assert!(m.contains("bad.xml:4") && m.contains("bin_width_opl"), "bad film: {m}");
}

fn bundled(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes").join(name).join("scene.xml")
}

/// Every bundled scene: loads, has one transient sensor with the light at its centre, and no
/// unsupported element; its folder stays small.
#[test]
fn bundled_scenes_are_complete_transient_scenes() {
    for name in ["toy_loader", "suzanne_floor", "bunny", "teapot"] {
        let scene = load(&bundled(name), &[]).unwrap();
        assert!(scene.unsupported.is_empty(), "{name}: {:?}", scene.unsupported);
        assert_eq!(scene.sensors.len(), 1, "{name}");
        let sensor = &scene.sensors[0];
        assert!(
            sensor.film.temporal_bins.is_some()
                && sensor.film.start_opl.is_some()
                && sensor.film.bin_width_opl.is_some()
        );
        assert_eq!(scene.integrator.unwrap().max_depth, -1);
        let [Emitter::Point { position, intensity }] = scene.emitters[..] else {
            panic!("{name}: {:?}", scene.emitters)
        };
        assert_eq!(intensity, 1.0);
        // The XML writes both with the same 6 decimals: the light is exactly at the camera.
        assert!((position - sensor.camera.origin()).length() < 1e-12, "{name}");
        assert!(scene.materials.iter().all(|m| matches!(m, Material::Diffuse { twosided: true, .. })));
        let bytes: u64 = std::fs::read_dir(bundled(name).parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().metadata().unwrap().len())
            .sum();
        assert!(bytes < 300_000, "{name}: {bytes} bytes");
        // Every first hit the camera sees (brute-force ray casting on a 16 × 16 grid of pixel
        // centres) has its coaxial one-bounce OPL 2r inside the time window.
        let (start, bins, width) = (
            sensor.film.start_opl.unwrap(),
            sensor.film.temporal_bins.unwrap() as f64,
            sensor.film.bin_width_opl.unwrap(),
        );
        let camera = &sensor.camera;
        let (mut hits, mut rays) = (0, 0);
        for row in (0..camera.intrinsics.height).step_by((camera.intrinsics.height / 16).max(1) as usize) {
            for col in (0..camera.intrinsics.width).step_by((camera.intrinsics.width / 16).max(1) as usize) {
                rays += 1;
                let direction = camera.pixel_ray(row, col, 0.5, 0.5);
                let Some(r) = first_hit(&scene, camera.origin(), direction) else { continue };
                hits += 1;
                assert!(
                    2.0 * r >= start && 2.0 * r < start + bins * width,
                    "{name}: pixel ({row}, {col}) OPL {}",
                    2.0 * r
                );
            }
        }
        // The object and its floor fill most of the frame (above the horizon is empty).
        assert!(2 * hits > rays, "{name}: {hits} of {rays} rays hit");
    }
}

/// The distance to the nearest triangle along a ray (Möller–Trumbore, f64, no acceleration).
fn first_hit(scene: &Scene, origin: DVec3, direction: DVec3) -> Option<f64> {
    let mut nearest: Option<f64> = None;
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
            let u = s.dot(p) / det;
            let q = s.cross(e1);
            let v = direction.dot(q) / det;
            let distance = e2.dot(q) / det;
            if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && distance > 1e-9 && nearest.is_none_or(|n| distance < n) {
                nearest = Some(distance);
            }
        }
    }
    nearest
}

#[test]
fn bundled_blender_scenes_keep_blenders_world_boxes() {
    for name in ["toy_loader", "suzanne_floor"] {
        let scene = load(&bundled(name), &[]).unwrap();
        let objects = blender_boxes(name);
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for (_, min, max, _) in &objects {
            lo = lo.min(*min);
            hi = hi.max(*max);
        }
        let (got_lo, got_hi) = scene.bounds();
        // Positions pass through Blender's OBJ (6 decimals) once more: ≤ 5e-7 each time.
        assert!(close(got_lo, lo, 2e-6) && close(got_hi, hi, 2e-6), "{name}: {got_lo} {got_hi} vs {lo} {hi}");
        let triangles: usize = objects.iter().map(|o| o.3).sum();
        assert_eq!(scene.triangle_count(), triangles, "{name}");
    }
}

#[test]
fn bundled_real_mesh_scenes_are_scaled_onto_the_floor() {
    // (name, scale, the README's box before scaling, triangles + the floor's 2).
    let cases = [
        ("bunny", 0.05, Vec3::new(-4.96, 0.0, -3.73), Vec3::new(4.95, 9.65, 3.81), 3674 + 2),
        ("teapot", 0.02, Vec3::new(-16.07, -7.88, -10.0), Vec3::new(16.07, 7.88, 10.0), 992 + 2),
    ];
    for (name, scale, min, max, triangles) in cases {
        let scene = load(&bundled(name), &[]).unwrap();
        assert_eq!(scene.triangle_count(), triangles, "{name}");
        let (lo, hi) = scene.mesh(name).unwrap().bounds();
        // Standing on y = 0 (lifted by its lowest vertex; 1e-6 for the 6 written decimals).
        assert!(lo.y.abs() < 1e-6, "{name}: {lo}");
        // Its size is the README's, scaled, to the README's ±0.005 (scaled, plus float slack).
        let tolerance = 0.00501 * scale as f32;
        let size = (max - min) * scale as f32;
        assert!(close(hi - lo, size, 2.0 * tolerance), "{name}: {} vs {size}", hi - lo);
        // The floor is the 4 m square at y = 0.
        let floor = scene.mesh("floor").unwrap().bounds();
        assert!(close(floor.0, Vec3::new(-2.0, 0.0, -2.0), 1e-6) && close(floor.1, Vec3::new(2.0, 0.0, 2.0), 1e-6));
        assert!(all_close(&geometric_normals(scene.mesh("floor").unwrap()), Vec3::Y));
    }
}

/// Each triangle as its three corner positions, sorted, for comparing meshes whose vertex
/// order differs (tobj de-indexes per corner; PLY keeps the file's order).
fn triangle_soup(scene: &Scene) -> Vec<[[u32; 3]; 3]> {
    let mut soup: Vec<[[u32; 3]; 3]> = scene
        .meshes
        .iter()
        .flat_map(|m| m.triangles.iter().map(move |t| t.map(|i| m.positions[i as usize].to_array().map(f32::to_bits))))
        .collect();
    soup.sort();
    soup
}

#[test]
fn stanford_layout_ply_in_ascii_and_binary_equals_the_obj() {
    let ascii_path = fixture("scenes_extra/teapot_stanford.ply");
    let from_ply = load(&ascii_path, &[]).unwrap();
    let from_obj = load(&fixture("scenes/teapot.obj"), &[]).unwrap();
    assert_eq!(from_ply.triangle_count(), 992);
    // The same decimal strings parse to the same floats: exact equality.
    assert_eq!(triangle_soup(&from_ply), triangle_soup(&from_obj));
    // The same mesh re-encoded as binary little and big endian (same header, binary body).
    let mesh = &from_ply.meshes[0];
    let text = std::fs::read_to_string(&ascii_path).unwrap();
    let header = &text[..text.find("end_header\n").unwrap() + "end_header\n".len()];
    let dir = tempfile::tempdir().unwrap();
    for (format, big) in [("binary_little_endian", false), ("binary_big_endian", true)] {
        let mut bytes = header.replace("format ascii 1.0", &format!("format {format} 1.0")).into_bytes();
        let f32s = |bytes: &mut Vec<u8>, v: f32| bytes.extend(if big { v.to_be_bytes() } else { v.to_le_bytes() });
        for p in &mesh.positions {
            for v in [p.x, p.y, p.z, 1.0, 0.5] {
                f32s(&mut bytes, v);
            }
        }
        for t in &mesh.triangles {
            bytes.push(3);
            for &i in t {
                bytes.extend(if big { (i as i32).to_be_bytes() } else { (i as i32).to_le_bytes() });
            }
        }
        let path = dir.path().join(format!("{format}.ply"));
        std::fs::write(&path, bytes).unwrap();
        let binary = load(&path, &[]).unwrap();
        assert_eq!(binary.meshes[0].positions, mesh.positions, "{format}");
        assert_eq!(binary.meshes[0].triangles, mesh.triangles, "{format}");
    }
}

#[test]
fn gltf_textures_decode_lazily_and_node_transforms_apply() {
    let dir = tempfile::tempdir().unwrap();
    let mut white = crate::io::Image::new(1, 1, 3);
    white.data = vec![1.0; 3];
    crate::io::write_png(&dir.path().join("used.png"), &white).unwrap();
    std::fs::write(dir.path().join("corrupt.png"), b"not a png").unwrap();
    // One triangle (0,0,0), (1,0,0), (0,1,0) (CCW, facing +Z) with uvs, indices u16.
    let mut data = Vec::new();
    for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0] {
        data.extend(v.to_le_bytes());
    }
    for i in [0u16, 1, 2, 0] {
        data.extend(i.to_le_bytes());
    }
    std::fs::write(dir.path().join("data.bin"), &data).unwrap();
    let json = r#"{
  "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
  "nodes": [{"name": "parent", "translation": [0, 0, 1], "children": [1]},
            {"name": "quad", "mesh": 0, "scale": [-1, 1, 1]}],
  "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
  "materials": [
    {"name": "used", "pbrMetallicRoughness": {"baseColorFactor": [0.5, 1, 1, 1], "baseColorTexture": {"index": 0}}},
    {"name": "unused", "pbrMetallicRoughness": {"baseColorTexture": {"index": 1}}}],
  "textures": [{"source": 0}, {"source": 1}],
  "images": [{"uri": "used.png"}, {"uri": "corrupt.png"}],
  "buffers": [{"uri": "data.bin", "byteLength": 68}],
  "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36, "byteLength": 24},
                  {"buffer": 0, "byteOffset": 60, "byteLength": 6}],
  "accessors": [
    {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
    {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC2"},
    {"bufferView": 2, "componentType": 5123, "count": 3, "type": "SCALAR"}]
}"#;
    let path = dir.path().join("scene.gltf");
    std::fs::write(&path, json).unwrap();
    let before = texture::decoded_on_this_thread();
    let scene = load(&path, &[]).unwrap();
    assert_eq!(texture::decoded_on_this_thread() - before, 1, "only the used texture is decoded");
    let mesh = scene.mesh("quad").unwrap();
    // Parent translation then child mirror: x negated, z = 1.
    assert_eq!(mesh.positions, vec![Vec3::new(0.0, 0.0, 1.0), Vec3::new(-1.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 1.0)]);
    // glTF reverses the winding under a mirror, so the triangle still faces +Z.
    assert!(all_close(&geometric_normals(mesh), Vec3::Z));
    // glTF's v is down: the first vertex's (0, 0) is our (0, 1).
    assert_eq!(mesh.uvs.as_ref().unwrap()[0], Vec2::new(0.0, 1.0));
    match &scene.materials[mesh.material] {
        Material::Diffuse { reflectance: Texture::Bitmap(image), twosided: false } => {
            assert_eq!(image.data, vec![0.5, 1.0, 1.0], "factor × white texture");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn mitsuba_point_emitters_and_referenced_textures() {
    let dir = tempfile::tempdir().unwrap();
    let mut grey = crate::io::Image::new(1, 1, 1);
    grey.data = vec![188.0 / 255.0];
    crate::io::write_png(&dir.path().join("grey.png"), &grey).unwrap();
    let xml = r#"<scene version="3.0.0">
  <texture type="bitmap" id="tex"><string name="filename" value="grey.png"/></texture>
  <bsdf type="diffuse" id="d"><ref name="reflectance" id="tex"/></bsdf>
  <shape type="rectangle"><ref id="d"/></shape>
  <emitter type="point">
    <transform name="to_world"><translate x="1" y="2" z="3"/></transform>
    <rgb name="intensity" value="1, 2, 3"/>
  </emitter>
  <emitter type="point"><spectrum name="intensity" value="4"/></emitter>
</scene>"#;
    std::fs::write(dir.path().join("s.xml"), xml).unwrap();
    let scene = load(&dir.path().join("s.xml"), &[]).unwrap();
    // Y = 0.2126·1 + 0.7152·2 + 0.0722·3 = 1.8596.
    let expected = [
        Emitter::Point { position: DVec3::new(1.0, 2.0, 3.0), intensity: 0.2126 + 0.7152 * 2.0 + 0.0722 * 3.0 },
        Emitter::Point { position: DVec3::ZERO, intensity: 4.0 },
    ];
    assert_eq!(scene.emitters, expected);
    match &scene.materials[scene.meshes[0].material] {
        // Code value 188 is sRGB: linear ≈ 0.5 (grey replicated to RGB).
        Material::Diffuse { reflectance: Texture::Bitmap(image), .. } => {
            assert!(image.data.iter().all(|v| (v - 0.5).abs() < 0.005), "{:?}", image.data)
        }
        other => panic!("{other:?}"),
    }
    let both = r#"<scene version="3.0.0"><emitter type="point"><point name="position" x="1"/>
  <transform name="to_world"><translate x="1"/></transform></emitter></scene>"#;
    let (_dir, scene) = load_written(&[("both.xml", both)]);
    let m = format!("{:#}", scene.unwrap_err());
    assert!(m.contains("both.xml:1") && m.contains("not both"), "{m}");
}

#[test]
fn obj_scene_textures_decode_only_for_used_materials() {
    let dir = tempfile::tempdir().unwrap();
    let mut white = crate::io::Image::new(1, 1, 3);
    white.data = vec![1.0; 3];
    crate::io::write_png(&dir.path().join("used.png"), &white).unwrap();
    std::fs::write(dir.path().join("corrupt.png"), b"not a png").unwrap();
    std::fs::write(
        dir.path().join("m.mtl"),
        "newmtl used\nKd 1 1 1\nmap_Kd used.png\nnewmtl unused\nKd 1 1 1\nmap_Kd corrupt.png\n",
    )
    .unwrap();
    std::fs::write(
        dir.path().join("s.obj"),
        "mtllib m.mtl\no tri\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl used\nf 1/1 2/2 3/3\n",
    )
    .unwrap();
    let before = texture::decoded_on_this_thread();
    let scene = load(&dir.path().join("s.obj"), &[]).unwrap();
    assert_eq!(texture::decoded_on_this_thread() - before, 1);
    let mesh = scene.mesh("tri").unwrap();
    assert_eq!(mesh.uvs.as_ref().unwrap()[2], Vec2::new(0.0, 1.0));
    assert!(matches!(
        &scene.materials[mesh.material],
        Material::Diffuse { reflectance: Texture::Bitmap(_), twosided: true }
    ));
}

#[test]
fn mitsuba_nested_bsdf_ids_are_global() {
    let xml = r#"<scene version="3.0.0">
  <shape type="rectangle" id="a"><bsdf type="diffuse" id="inner"><rgb name="reflectance" value="0.25"/></bsdf></shape>
  <shape type="disk" id="b"><ref id="inner"/></shape>
</scene>"#;
    let (_dir, scene) = load_written(&[("s.xml", xml)]);
    let scene = scene.unwrap();
    assert_eq!(scene.mesh("a").unwrap().material, scene.mesh("b").unwrap().material);
    assert_eq!(scene.materials.len(), 1);
    let duplicate = r#"<scene version="3.0.0">
  <bsdf type="diffuse" id="x"/>
  <shape type="rectangle"><bsdf type="diffuse" id="x"/></shape>
</scene>"#;
    let (_dir, scene) = load_written(&[("d.xml", duplicate)]);
    let m = format!("{:#}", scene.unwrap_err());
    assert!(m.contains("d.xml:3") && m.contains("already used at line 2"), "{m}");
}

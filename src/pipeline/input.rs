//! What `scene2nerf run SCENE` accepts, resolved into a scene file to load, the cameras it may
//! already bring, and the shapes that form "the object" to fit cameras to.
//!
//! SCENE is one of: nothing (the default bundled scene), a bundled scene's name, a Mitsuba XML,
//! an OBJ, a glTF/GLB, or a folder exported by the Blender add-on. That folder holds
//! `scene2nerf_export.json` (format `scene2nerf-blender-export`, version 1), naming the mesh file
//! Blender's exporter wrote (Y-up by the exporters' defaults, given by `mesh_axes`), `poses.json`
//! (the `blender` pose format, in Blender's Z-up world) and the object to fit. Poses are brought
//! into the mesh file's frame with the same axis change the exporter applied, so that cameras and
//! meshes line up (converters::axes).

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde::Deserialize;

use super::bundled;
use crate::converters::axes::{Axis, AxisConversion};
use crate::converters::sweep::Up;
use crate::converters::{blender, Camera};

/// A resolved run input.
#[derive(Clone, Debug)]
pub struct Input {
    /// What the report calls the scene.
    pub label: String,
    /// The file `scene::load` reads.
    pub scene_path: PathBuf,
    /// Cameras that came with the input (a Blender export with cameras), in the scene's frame.
    pub cameras: Vec<Camera>,
    /// Shapes forming the object to fit cameras to; empty means the whole scene.
    pub object: Vec<String>,
    /// World up of the scene file.
    pub up: Up,
}

const MANIFEST: &str = "scene2nerf_export.json";

#[derive(Deserialize)]
struct Manifest {
    format: String,
    version: u32,
    mesh: String,
    #[serde(default)]
    mesh_axes: Option<MeshAxes>,
    poses: String,
    #[serde(default)]
    object: Option<String>,
}

#[derive(Deserialize)]
struct MeshAxes {
    forward: String,
    up: String,
}

/// Resolves `scene` (None: the default bundled scene) for a run writing into `run_dir`.
/// `object` overrides the shapes to fit (comma-separated names).
pub fn resolve(scene: Option<&str>, run_dir: &Path, object: Option<&str>) -> Result<Input> {
    let override_object =
        object.map(|o| o.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect::<Vec<_>>());
    let mut input = match scene {
        None => from_bundled(&bundled::BUNDLED[0], run_dir)?,
        Some(text) => {
            let path = Path::new(text);
            if is_export_folder(path, text) {
                from_blender_export(path)?
            } else if path.exists() {
                let ext = crate::io::extension(path);
                ensure!(
                    matches!(ext.as_str(), "xml" | "obj" | "ply" | "gltf" | "glb"),
                    "{}: expected a Mitsuba .xml, .obj, .ply, .gltf/.glb scene, or a folder exported by the Blender \
                        add-on",
                    path.display()
                );
                Input {
                    label: path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
                    scene_path: path.to_path_buf(),
                    cameras: Vec::new(),
                    object: Vec::new(),
                    // Mitsuba, OBJ and glTF files are Y-up by convention (DESIGN.md, "Conventions").
                    up: Up::Y,
                }
            } else if let Some(b) = bundled::find(text) {
                from_bundled(b, run_dir)?
            } else {
                bail!("{text}: no such file or folder, and not a bundled scene ({})", bundled::names());
            }
        }
    };
    if let Some(names) = override_object {
        input.object = names;
    }
    Ok(input)
}

/// Whether SCENE (`text`, the path as typed) names a Blender export folder: a folder that holds
/// the manifest, or one whose name is no bundled scene's (then the manifest's absence is the
/// error). `run bunny -o bunny` finds its own output folder named like the scene: that is the
/// bundled scene.
fn is_export_folder(path: &Path, text: &str) -> bool {
    path.is_dir() && (path.join(MANIFEST).exists() || bundled::find(text).is_none())
}

fn from_bundled(b: &bundled::Bundled, run_dir: &Path) -> Result<Input> {
    let scene_path = b.materialize(&run_dir.join("scene"))?;
    Ok(Input {
        label: b.name.to_string(),
        scene_path,
        cameras: Vec::new(),
        object: b.object.iter().map(|s| s.to_string()).collect(),
        up: Up::Y,
    })
}

fn from_blender_export(folder: &Path) -> Result<Input> {
    let manifest_path = folder.join(MANIFEST);
    let text = std::fs::read_to_string(&manifest_path).with_context(|| {
        format!("{}: a folder given as SCENE must be one the Blender add-on exported (no {MANIFEST})", folder.display())
    })?;
    let manifest: Manifest = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a valid export manifest", manifest_path.display()))?;
    ensure!(
        manifest.format == "scene2nerf-blender-export" && manifest.version == 1,
        "{}: format {:?} version {} is not one this build reads (scene2nerf-blender-export, version 1)",
        manifest_path.display(),
        manifest.format,
        manifest.version
    );
    let scene_path = folder.join(&manifest.mesh);
    ensure!(
        scene_path.exists(),
        "{}: the mesh file {} it names does not exist",
        manifest_path.display(),
        scene_path.display()
    );
    let axes = manifest.mesh_axes.unwrap_or(MeshAxes { forward: "-z".into(), up: "y".into() });
    let axis = |s: &str| {
        Axis::parse(s).with_context(|| format!("{}: mesh_axes has an unknown axis {s:?}", manifest_path.display()))
    };
    let conversion = AxisConversion::from_blender(axis(&axes.forward)?, axis(&axes.up)?)
        .with_context(|| format!("{}: mesh_axes", manifest_path.display()))?;
    let poses_path = folder.join(&manifest.poses);
    let poses = blender::read(&poses_path).with_context(|| format!("reading {}", poses_path.display()))?;
    let mut cameras = Vec::new();
    for (i, record) in poses.cameras.iter().enumerate() {
        let camera = record.camera().with_context(|| format!("{}: camera {i}", poses_path.display()))?;
        cameras.push(conversion.camera(&camera));
    }
    let up_vector = conversion.point(glam::DVec3::Z);
    let up = if up_vector.abs_diff_eq(glam::DVec3::Y, 1e-9) {
        Up::Y
    } else if up_vector.abs_diff_eq(glam::DVec3::Z, 1e-9) {
        Up::Z
    } else {
        bail!("{}: the mesh file's up axis must be +Y or +Z for a sweep", manifest_path.display());
    };
    Ok(Input {
        label: folder.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "blender".into()),
        scene_path,
        cameras,
        object: manifest.object.into_iter().collect(),
        up,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_named_like_a_bundled_scene_without_a_manifest_is_that_scene() {
        let tmp = tempfile::tempdir().unwrap();
        let (run, mine, export) = (tmp.path().join("bunny"), tmp.path().join("mine"), tmp.path().join("exp"));
        for d in [&run, &mine, &export] {
            std::fs::create_dir_all(d).unwrap();
        }
        std::fs::write(export.join(MANIFEST), "{}").unwrap();
        // A run's own output folder typed as "bunny": the bundled scene.
        assert!(!is_export_folder(&run, "bunny"));
        // Any other folder is taken as an export (and its missing manifest reported).
        assert!(is_export_folder(&mine, "mine"));
        let err = format!("{:#}", from_blender_export(&mine).err().unwrap());
        assert!(err.contains("mine") && err.contains(MANIFEST), "{err}");
        // A folder with the manifest is an export whatever its name; a file is no folder.
        assert!(is_export_folder(&export, "bunny"));
        assert!(!is_export_folder(&export.join(MANIFEST), "x"));
    }
}

//! The scenes shipped inside the binary, so that `scene2nerf run` works after
//! `cargo install` with no files beside it. Each is a Mitsuba 3 XML over real meshes from
//! `scenes/` (built by `scenes/build.py` from the fixtures); `materialize` writes one out into
//! a run folder, where the loader reads it like any user scene.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use crate::io;

/// A bundled scene: its name, what it is, the files of its folder, and the shapes that make
/// up "the object" that cameras are fitted to (the rest, e.g. the floor, is surroundings).
pub struct Bundled {
    pub name: &'static str,
    pub about: &'static str,
    pub files: &'static [(&'static str, &'static [u8])],
    pub object: &'static [&'static str],
}

macro_rules! scene_file {
    ($scene:literal, $file:literal) => {
        ($file, include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/", $scene, "/", $file)) as &[u8])
    };
}

/// Every bundled scene; the first is the default of `scene2nerf run`.
pub const BUNDLED: &[Bundled] = &[
    Bundled {
        name: "toy_loader",
        about: "a toy wheel loader on the ground, exported by Blender (the role of the paper's Lego)",
        files: &[
            scene_file!("toy_loader", "scene.xml"),
            scene_file!("toy_loader", "black.obj"),
            scene_file!("toy_loader", "grey.obj"),
            scene_file!("toy_loader", "ground.obj"),
            scene_file!("toy_loader", "yellow.obj"),
        ],
        object: &["black", "grey", "yellow"],
    },
    Bundled {
        name: "suzanne_floor",
        about: "Blender's Suzanne on a floor, exported by Blender",
        files: &[
            scene_file!("suzanne_floor", "scene.xml"),
            scene_file!("suzanne_floor", "blue.obj"),
            scene_file!("suzanne_floor", "clay.obj"),
            scene_file!("suzanne_floor", "floor.obj"),
            scene_file!("suzanne_floor", "white.obj"),
        ],
        object: &["blue", "clay", "white"],
    },
    Bundled {
        name: "bunny",
        about: "the Stanford bunny on a floor",
        files: &[scene_file!("bunny", "scene.xml"), scene_file!("bunny", "bunny.obj")],
        object: &["bunny"],
    },
    Bundled {
        name: "teapot",
        about: "the Utah teapot (not watertight) on a floor",
        files: &[scene_file!("teapot", "scene.xml"), scene_file!("teapot", "teapot.obj")],
        object: &["teapot"],
    },
];

/// The bundled scene called `name`.
pub fn find(name: &str) -> Option<&'static Bundled> {
    BUNDLED.iter().find(|b| b.name == name)
}

/// The names of the bundled scenes, for messages.
pub fn names() -> String {
    BUNDLED.iter().map(|b| b.name).collect::<Vec<_>>().join(", ")
}

impl Bundled {
    /// Writes the scene's files into `dir/<name>/` (unchanged files are left alone) and returns
    /// the path of its `scene.xml`.
    pub fn materialize(&self, dir: &Path) -> Result<PathBuf> {
        let folder = dir.join(self.name);
        for (file, bytes) in self.files {
            let path = folder.join(file);
            if std::fs::read(&path).ok().as_deref() != Some(*bytes) {
                io::write_bytes_atomic(&path, bytes)?;
            }
        }
        let xml = folder.join("scene.xml");
        if !xml.exists() {
            bail!("bundled scene {} has no scene.xml", self.name);
        }
        Ok(xml)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bundled_scene_loads_and_names_real_object_shapes() {
        let dir = tempfile::tempdir().unwrap();
        for bundled in BUNDLED {
            let total: usize = bundled.files.iter().map(|(_, b)| b.len()).sum();
            assert!(total < 400_000, "{} is {total} bytes: bundled scenes stay small", bundled.name);
            let xml = bundled.materialize(dir.path()).unwrap();
            let scene = crate::scene::load(&xml, &[]).unwrap();
            for name in bundled.object {
                assert!(scene.mesh(name).is_some(), "{}: no shape {name:?}", bundled.name);
            }
            // Writing again changes nothing (the run's fingerprints stay the same).
            let before = std::fs::metadata(&xml).unwrap().modified().unwrap();
            bundled.materialize(dir.path()).unwrap();
            assert_eq!(std::fs::metadata(&xml).unwrap().modified().unwrap(), before);
        }
    }
}

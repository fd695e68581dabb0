//! Scene loading: Mitsuba XML (0.6 and 3.x), OBJ, PLY and glTF/GLB into a plain triangle scene
//! with materials and the scene's own sensors, film, emitters and integrator settings.
//!
//! The stage before is the file on disk (and the converters crate, which owns Mitsuba's XML
//! element tree, `$param`/`<default>` substitution, transform chains and sensors); the stage
//! after is `render`, which builds its BVH over [`Scene::meshes`].
//!
//! Conventions: everything is in world space and scene units (metres when OPL is converted to
//! time). Meshes are triangle lists; analytic Mitsuba shapes (rectangle, cube, sphere, disk) are
//! tessellated here so that the renderer sees triangles only. Materials keep RGB; the renderer is
//! monochrome (as mitransient's `*_mono` variants) and reduces RGB to luminance
//! Y = 0.2126 R + 0.7152 G + 0.0722 B, which is what Mitsuba's mono variants do with `rgb` values.
//!
//! Front sides: a triangle's winding (p1 − p0) × (p2 − p0) is its geometric normal and, for
//! shapes without shading normals, its front. Shading normals ([`Mesh::normals`]) are the file's,
//! or for Mitsuba's `obj`/`ply` shapes without them Mitsuba's own angle-weighted smooth normals
//! (none with `face_normals`); OBJ and glTF files loaded directly keep what the file has (none:
//! flat). Coordinates are the file's: Blender's OBJ and glTF exports are Y up.
//!
//! Entry point: [`load`] dispatches on the extension. Mitsuba specifics (supported plugins,
//! approximations, errors) are documented in [`mitsuba`]; OBJ in [`obj`], PLY in [`ply`], glTF in
//! [`gltf`], the analytic shapes' tessellation in [`shapes`], textures in [`texture`].

pub mod gltf;
pub mod mitsuba;
pub mod obj;
pub mod ply;
pub mod shapes;
pub mod texture;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Result};
use glam::{DVec3, Vec2, Vec3};

use crate::converters::Camera;
use crate::io::Image;

/// A scene ready to render: world-space triangle meshes with materials, sensors and emitters.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// The file the scene was loaded from (for messages).
    pub source: PathBuf,
    pub meshes: Vec<Mesh>,
    /// Indexed by [`Mesh::material`].
    pub materials: Vec<Material>,
    /// The scene's own cameras with their films, in document order.
    pub sensors: Vec<Sensor>,
    pub emitters: Vec<Emitter>,
    /// The scene's integrator settings, when it names one.
    pub integrator: Option<IntegratorSettings>,
    /// Names of elements the loader met but does not support, once each (also logged).
    pub unsupported: Vec<String>,
}

/// A triangle mesh in world space.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    /// The shape's `id` (or file name / glTF node name).
    pub name: String,
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex shading normals, when the file has them and `face_normals` is off.
    pub normals: Option<Vec<Vec3>>,
    /// Per-vertex texture coordinates (u right, v up, as Mitsuba and OBJ store them).
    pub uvs: Option<Vec<Vec2>>,
    pub material: usize,
}

/// A material. Closed set: every BSDF the loader supports maps to one of these.
#[derive(Clone, Debug)]
pub enum Material {
    /// Lambertian reflection. One-sided (black from behind) unless `twosided`, as in Mitsuba.
    Diffuse { reflectance: Texture, twosided: bool },
    /// A diffuse base under a dielectric coat (`plastic`, `roughplastic`): `specular` is the
    /// coat's reflectance at normal incidence scale, `alpha` its roughness (0 = smooth).
    Plastic { diffuse: Texture, specular: f32, alpha: f32, twosided: bool },
    /// A metal (`conductor`, `roughconductor`): `reflectance` at normal incidence per RGB,
    /// `alpha` its roughness (0 = a mirror).
    Conductor { reflectance: [f32; 3], alpha: f32, twosided: bool },
}

/// A reflectance that is constant or looked up in an image by (u, v).
#[derive(Clone, Debug)]
pub enum Texture {
    Constant([f32; 3]),
    /// A decoded bitmap (linear values), row 0 at the top; v = 1 is the top row.
    Bitmap(Arc<Image>),
}

/// A camera of the scene with its film.
#[derive(Clone, Debug)]
pub struct Sensor {
    pub camera: Camera,
    pub film: Film,
}

/// Film settings: resolution and, for mitransient's `transient_hdr_film`, the time window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Film {
    pub width: u32,
    pub height: u32,
    pub temporal_bins: Option<u32>,
    pub start_opl: Option<f64>,
    pub bin_width_opl: Option<f64>,
}

/// A light source.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Emitter {
    /// An isotropic point light of radiant intensity `intensity` (W/sr, luminance).
    Point { position: DVec3, intensity: f32 },
}

/// The integrator settings a scene file may carry (Mitsuba's `path` / `transient_path`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntegratorSettings {
    /// Mitsuba's counting: 1 = emitters seen directly, 2 = direct illumination only, −1 = unbounded.
    pub max_depth: i32,
    pub rr_depth: Option<i32>,
}

/// Loads a scene file, dispatching on its extension:
///
/// - `.xml`: a Mitsuba scene (0.6 or 3.x); `params` override its `<default>` values, as
///   `mitsuba -D name=value` does (see [`mitsuba`]).
/// - `.obj`, `.gltf`, `.glb`: the file's meshes with their materials' base colour as diffuse
///   albedo; no sensors, emitters or integrator (the renderer places the camera light).
/// - `.ply`: one mesh with Mitsuba's default diffuse material (albedo 0.5, two-sided).
///
/// `params` must be empty for the formats that have no parameters. Errors name the file and,
/// where the format has them, the line and element.
pub fn load(path: &Path, params: &[(String, String)]) -> Result<Scene> {
    let extension = crate::io::extension(path);
    if extension != "xml" && !params.is_empty() {
        bail!("{}: parameters ({}) only apply to Mitsuba XML scenes", path.display(), params[0].0);
    }
    let mut scene = match extension.as_str() {
        // The Mitsuba loader reports its own unsupported elements (with their lines).
        "xml" => return mitsuba::load(path, params),
        "obj" => {
            let (meshes, materials) = obj::load_scene(path)?;
            Scene { meshes, materials, ..Scene::default() }
        }
        "gltf" | "glb" => {
            let loaded = gltf::load(path)?;
            Scene {
                meshes: loaded.meshes,
                materials: loaded.materials,
                unsupported: loaded.unsupported,
                ..Scene::default()
            }
        }
        "ply" => {
            let mut mesh = ply::load(path)?;
            mesh.name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let material = Material::Diffuse { reflectance: Texture::Constant(obj::DEFAULT_ALBEDO), twosided: true };
            Scene { meshes: vec![mesh], materials: vec![material], ..Scene::default() }
        }
        other => bail!(
            "{}: unknown scene format {other:?} (expected .xml (Mitsuba), .obj, .ply, .gltf or .glb)",
            path.display()
        ),
    };
    scene.source = path.to_path_buf();
    for what in &scene.unsupported {
        eprintln!("warning: {}: {what} is not supported and was skipped", path.display());
    }
    Ok(scene)
}

/// Merges meshes into one (indices shifted; normals and uvs kept only when every part has them).
/// The result takes the first mesh's name and material.
pub fn merge(meshes: Vec<Mesh>) -> Mesh {
    let mut iter = meshes.into_iter();
    let Some(mut out) = iter.next() else { return Mesh::default() };
    for mesh in iter {
        let offset = out.positions.len() as u32;
        out.normals = match (out.normals.take(), mesh.normals) {
            (Some(mut a), Some(b)) => {
                a.extend(b);
                Some(a)
            }
            _ => None,
        };
        out.uvs = match (out.uvs.take(), mesh.uvs) {
            (Some(mut a), Some(b)) => {
                a.extend(b);
                Some(a)
            }
            _ => None,
        };
        out.positions.extend(mesh.positions);
        out.triangles.extend(mesh.triangles.iter().map(|t| t.map(|i| i + offset)));
    }
    out
}

impl Mesh {
    /// The axis-aligned box of the vertex positions `(min, max)`; a mesh without vertices has
    /// the single point at the origin, so that quantities derived from it stay finite.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        box_of(self.positions.iter().copied())
    }
}

impl Scene {
    /// The axis-aligned box of every mesh vertex in world space `(min, max)`. An empty scene's box
    /// is the single point at the origin (never infinite or NaN); check [`Scene::is_empty`].
    pub fn bounds(&self) -> (Vec3, Vec3) {
        box_of(self.meshes.iter().flat_map(|m| m.positions.iter().copied()))
    }

    /// True when the scene has no triangles.
    pub fn is_empty(&self) -> bool {
        self.meshes.iter().all(|m| m.triangles.is_empty())
    }

    /// The first mesh called `name` (a Mitsuba shape's `id`, an OBJ object, a glTF node).
    pub fn mesh(&self, name: &str) -> Option<&Mesh> {
        self.meshes.iter().find(|m| m.name == name)
    }

    /// The total number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.meshes.iter().map(|m| m.triangles.len()).sum()
    }
}

fn box_of(points: impl Iterator<Item = Vec3>) -> (Vec3, Vec3) {
    let mut points = points.peekable();
    if points.peek().is_none() {
        return (Vec3::ZERO, Vec3::ZERO);
    }
    points.fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p), hi.max(p)))
}

impl Material {
    /// Whether the back side reflects too (Mitsuba's `twosided`).
    pub fn twosided(&self) -> bool {
        match *self {
            Material::Diffuse { twosided, .. }
            | Material::Plastic { twosided, .. }
            | Material::Conductor { twosided, .. } => twosided,
        }
    }
}

impl Texture {
    /// The linear RGB value at (u, v) (v up: v = 1 is the top edge), filtered bilinearly
    /// between texel centres and wrapping around, as Mitsuba's `bitmap` defaults
    /// (`filter_type = bilinear`, `wrap_mode = repeat`) do.
    pub fn eval(&self, uv: Vec2) -> [f32; 3] {
        match self {
            Texture::Constant(rgb) => *rgb,
            Texture::Bitmap(image) => {
                let (w, h) = (image.width as i64, image.height as i64);
                // Continuous texel coordinates with texel centres at integers; row 0 is the top.
                let x = uv.x as f64 * w as f64 - 0.5;
                let y = (1.0 - uv.y as f64) * h as f64 - 0.5;
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
                let texel = |col: i64, row: i64| {
                    let p = image.pixel(row.rem_euclid(h) as usize, col.rem_euclid(w) as usize);
                    if image.channels < 3 {
                        [p[0]; 3]
                    } else {
                        [p[0], p[1], p[2]]
                    }
                };
                let (x0, y0) = (x0 as i64, y0 as i64);
                let corners = [
                    (texel(x0, y0), (1.0 - fx) * (1.0 - fy)),
                    (texel(x0 + 1, y0), fx * (1.0 - fy)),
                    (texel(x0, y0 + 1), (1.0 - fx) * fy),
                    (texel(x0 + 1, y0 + 1), fx * fy),
                ];
                let mut out = [0.0f32; 3];
                for (rgb, weight) in corners {
                    for c in 0..3 {
                        out[c] += weight * rgb[c];
                    }
                }
                out
            }
        }
    }
}

#[cfg(test)]
mod tests;

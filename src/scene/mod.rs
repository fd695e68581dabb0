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

use std::path::PathBuf;
use std::sync::Arc;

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

//! Wavefront OBJ meshes (through `tobj`), for Mitsuba's `obj` shape and for OBJ files loaded
//! directly as scenes.
//!
//! Polygons become triangle fans (as Mitsuba and Blender's exporter assume: convex faces);
//! vertices are de-indexed per (position, normal, uv) corner. Coordinates are kept as stored:
//! Blender's OBJ exporter (forward −Z, up Y) writes Blender's (x, y, z) as (x, z, −y), so its
//! files are Y up. uv is kept as stored (v up).
//!
//! As a scene, each OBJ object (`o`/`g`, split further where `usemtl` changes) is one
//! [`super::Mesh`] named after it; its MTL `Kd` (and `map_Kd`, decoded only when some face uses
//! that material) is a two-sided diffuse albedo — OBJ has no notion of a back face and Blender
//! renders both sides. Faces without a material get Mitsuba's default diffuse albedo 0.5.
//! The stage before is the file; after is the renderer (scene) or the Mitsuba loader (a shape).

use std::path::Path;
use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use glam::{Vec2, Vec3};

use super::{texture, Material, Mesh, Texture};

/// Mitsuba's default `diffuse` reflectance, used where a file names no colour.
pub const DEFAULT_ALBEDO: [f32; 3] = [0.5, 0.5, 0.5];

fn options() -> tobj::LoadOptions {
    tobj::LoadOptions { single_index: true, triangulate: true, ignore_points: true, ignore_lines: true }
}

/// Converts one tobj model into a mesh, checking indices and values.
fn convert(model: &tobj::Model, path: &Path) -> Result<Mesh> {
    let m = &model.mesh;
    let positions: Vec<Vec3> = m.positions.chunks_exact(3).map(|p| Vec3::new(p[0], p[1], p[2])).collect();
    if let Some(bad) = positions.iter().position(|p| !p.is_finite()) {
        bail!("{}: object {:?} has a non-finite vertex position ({})", path.display(), model.name, positions[bad]);
    }
    let triangles: Vec<[u32; 3]> = m.indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
    if let Some(bad) = m.indices.iter().find(|&&i| i as usize >= positions.len()) {
        bail!("{}: object {:?} refers to missing vertex {}", path.display(), model.name, bad + 1);
    }
    let normals = (m.normals.len() == m.positions.len() && !m.normals.is_empty())
        .then(|| m.normals.chunks_exact(3).map(|n| Vec3::new(n[0], n[1], n[2]).normalize_or_zero()).collect());
    let uvs = (m.texcoords.len() / 2 == positions.len() && !m.texcoords.is_empty())
        .then(|| m.texcoords.chunks_exact(2).map(|t| Vec2::new(t[0], t[1])).collect());
    Ok(Mesh { name: model.name.clone(), positions, triangles, normals, uvs, material: 0 })
}

fn read(path: &Path) -> Result<(Vec<tobj::Model>, std::result::Result<Vec<tobj::Material>, tobj::LoadError>)> {
    if !path.is_file() {
        bail!("{}: no such OBJ file", path.display());
    }
    tobj::load_obj(path, &options()).map_err(|e| anyhow!("{}: invalid OBJ ({e})", path.display()))
}

/// One mesh with every object of the file merged (Mitsuba's `obj` shape); materials are ignored,
/// since the shape's BSDF applies.
pub fn load_merged(path: &Path) -> Result<Mesh> {
    let (models, _materials) = read(path)?;
    let meshes = models.iter().map(|m| convert(m, path)).collect::<Result<Vec<_>>>()?;
    let mut merged = super::merge(meshes);
    merged.name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    Ok(merged)
}

/// An OBJ file as a scene: meshes, one material per MTL material used, plus the default one.
pub fn load_scene(path: &Path) -> Result<(Vec<Mesh>, Vec<Material>)> {
    let (models, materials) = read(path)?;
    let materials = match materials {
        Ok(materials) => materials,
        Err(e) => {
            // A missing or broken MTL leaves the geometry usable: say so, keep going grey.
            eprintln!("warning: {}: materials not loaded ({e}); using albedo 0.5", path.display());
            Vec::new()
        }
    };
    let folder = path.parent().unwrap_or(Path::new("."));
    // Our material slots: index 0 is the default; MTL material k goes to slot k + 1, created
    // only when some mesh uses it, so that unused textures are never decoded.
    let mut ours = vec![Material::Diffuse { reflectance: Texture::Constant(DEFAULT_ALBEDO), twosided: true }];
    let mut slot_of = vec![None; materials.len()];
    let mut meshes = Vec::with_capacity(models.len());
    for model in &models {
        let mut mesh = convert(model, path)?;
        if let Some(id) = model.mesh.material_id.filter(|&id| id < materials.len()) {
            if slot_of[id].is_none() {
                let mtl = &materials[id];
                let reflectance = match &mtl.diffuse_texture {
                    Some(file) => {
                        let image = texture::decode(&folder.join(file), false)
                            .with_context(|| format!("{}: material {:?} map_Kd", path.display(), mtl.name))?;
                        Texture::Bitmap(Arc::new(image))
                    }
                    None => Texture::Constant(mtl.diffuse.unwrap_or(DEFAULT_ALBEDO)),
                };
                ours.push(Material::Diffuse { reflectance, twosided: true });
                slot_of[id] = Some(ours.len() - 1);
            }
            mesh.material = slot_of[id].expect("slot just assigned");
        }
        meshes.push(mesh);
    }
    Ok((meshes, ours))
}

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

/// tobj's models, and its materials or why they could not be read.
type Parsed = (Vec<tobj::Model>, std::result::Result<Vec<tobj::Material>, tobj::LoadError>);

fn read(path: &Path) -> Result<Parsed> {
    if !path.is_file() {
        bail!("{}: no such OBJ file", path.display());
    }
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if let Some(place) = check_face_indices(&String::from_utf8_lossy(&text)) {
        bail!("{}:{place} (invalid OBJ)", path.display());
    }
    tobj::load_obj(path, &options()).map_err(|e| match locate_error(path) {
        Some(place) => anyhow!("{}:{place} (invalid OBJ: {e})", path.display()),
        None => anyhow!("{}: invalid OBJ ({e})", path.display()),
    })
}

/// The first face corner whose position, texture or normal index points outside what was
/// declared before it, as `"LINE: what"`. Checked before tobj reads the file: tobj resolves a
/// relative (negative) index past the start with wrapping arithmetic and then overflows.
fn check_face_indices(text: &str) -> Option<String> {
    let mut declared = [0i64; 3];
    for (index, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => declared[0] += 1,
            Some("vt") => declared[1] += 1,
            Some("vn") => declared[2] += 1,
            Some("f") => {
                for corner in words {
                    for (kind, part) in corner.split('/').enumerate().take(3) {
                        if part.is_empty() && kind > 0 {
                            continue;
                        }
                        let what = ["vertex", "texture coordinate", "normal"][kind];
                        let count = declared[kind];
                        let Ok(i) = part.parse::<i64>() else {
                            return Some(format!("{}: face corner {corner:?} has no {what} index", index + 1));
                        };
                        // OBJ indices are 1-based; negative ones count back from the last declared.
                        let resolved = if i < 0 { count.saturating_add(i).saturating_add(1) } else { i };
                        if resolved < 1 || resolved > count {
                            return Some(format!(
                                "{}: face corner {corner:?} refers to a missing {what} ({count} so far)",
                                index + 1
                            ));
                        }
                    }
                }
            }
            _ => {}
        }
    }
    None
}

/// tobj's errors carry no line: find the first line of `v`/`vt`/`vn`/`f` data that does not
/// parse, or a face corner that refers to a missing vertex, as `"LINE: what"`.
fn locate_error(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut vertices = 0i64;
    for (index, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        let (Some(tag), rest) = (words.next(), words) else { continue };
        let fields: Vec<&str> = rest.collect();
        let line_number = index + 1;
        match tag {
            "v" | "vn" | "vt" => {
                let needed = if tag == "vt" { 1 } else { 3 };
                if fields.len() < needed {
                    return Some(format!("{line_number}: `{tag}` needs {needed} numbers: {line:?}"));
                }
                if let Some(bad) = fields.iter().find(|w| w.parse::<f32>().map_or(true, |v| !v.is_finite())) {
                    return Some(format!("{line_number}: {bad:?} is not a finite number"));
                }
                vertices += (tag == "v") as i64;
            }
            "f" => {
                for corner in &fields {
                    let position = corner.split('/').next().unwrap_or("");
                    let Ok(i) = position.parse::<i64>() else {
                        return Some(format!("{line_number}: face corner {corner:?} is not a vertex index"));
                    };
                    // OBJ indices are 1-based, negative ones count back from the last vertex.
                    let resolved = if i < 0 { vertices + i + 1 } else { i };
                    if resolved < 1 || resolved > vertices {
                        return Some(format!(
                            "{line_number}: face corner {corner:?} refers to a missing vertex ({vertices} so far)"
                        ));
                    }
                }
            }
            _ => {}
        }
    }
    None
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

//! glTF 2.0 (`.gltf` + buffers, or binary `.glb`) as a scene, through the `gltf` crate.
//!
//! Every node of the default scene (or the first) that has a mesh contributes one
//! [`super::Mesh`] per primitive, in world space: the node's transform chained with its
//! parents', normals by the inverse transpose, winding reversed under a mirroring transform
//! (glTF's rule for a negative determinant). Meshes are named after their node (Blender writes
//! the object's name there). glTF is +Y up; Blender's exporter writes Blender's (x, y, z) as
//! (x, z, −y), the same axes as its OBJ exporter, so both files of one Blender scene coincide.
//!
//! Materials: the metallic-roughness base colour is the diffuse albedo — `baseColorFactor`
//! (linear) times `baseColorTexture` (sRGB, decoded only when a drawn primitive uses it) —
//! two-sided when the material is `doubleSided`. glTF's texture v points down; ours points up,
//! so v is stored as 1 − v. Primitives that are not triangle lists (points, lines, strips,
//! fans), extensions, cameras and metallic materials (read as their base colour) are reported in
//! [`Loaded::unsupported`].
//! The stage before is the file; after is the renderer.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::{anyhow, bail, ensure, Context, Result};
use glam::{DMat4, Vec2, Vec3};

use super::{obj::DEFAULT_ALBEDO, shapes, texture, Material, Mesh, Texture};
use crate::io::Image;

/// What a glTF file holds for us: meshes, materials, and the names of what we skipped.
pub struct Loaded {
    pub meshes: Vec<Mesh>,
    pub materials: Vec<Material>,
    pub unsupported: Vec<String>,
}

/// A binary glTF's 12-byte header (magic, version, total length) checked against the file
/// before the gltf crate reads it: that crate subtracts the header from a length below 12.
fn check_glb_header(path: &Path) -> Result<()> {
    use std::io::Read;
    let mut head = [0u8; 12];
    let mut file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let size = file.metadata().with_context(|| format!("reading {}", path.display()))?.len();
    let got = file.read(&mut head).with_context(|| format!("reading {}", path.display()))?;
    if got < 4 || &head[..4] != b"glTF" {
        return Ok(());
    }
    ensure!(
        got == 12,
        "{}: invalid glTF (a binary glTF needs a 12-byte header, the file has {got} bytes)",
        path.display()
    );
    let length = u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as u64;
    ensure!(
        (12..=size).contains(&length),
        "{}: invalid glTF (its binary header says {length} bytes, but the file has {size}; at least 12)",
        path.display()
    );
    Ok(())
}

/// Loads a `.gltf` or `.glb` file as a scene (see the module documentation).
pub fn load(path: &Path) -> Result<Loaded> {
    let here = || path.display().to_string();
    if !path.is_file() {
        bail!("{}: no such glTF file", here());
    }
    check_glb_header(path)?;
    let gltf::Gltf { document, blob } =
        gltf::Gltf::open(path).map_err(|e| anyhow!("{}: invalid glTF ({e})", here()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf::import_buffers(&document, Some(base), blob)
        .map_err(|e| anyhow!("{}: cannot read its buffers ({e})", here()))?;

    let mut loaded = Loaded { meshes: Vec::new(), materials: Vec::new(), unsupported: Vec::new() };
    // glTF material index (None = the default material) → our material slot, filled lazily.
    let mut slots: HashMap<Option<usize>, usize> = HashMap::new();
    let scene = document.default_scene().or_else(|| document.scenes().next());
    let Some(scene) = scene else {
        return Ok(loaded);
    };
    for extension in document.extensions_used() {
        loaded.unsupported.push(format!("glTF extension {extension}"));
    }
    if document.cameras().next().is_some() {
        loaded.unsupported.push("glTF camera (the renderer places its own)".into());
    }
    let mut visit = Visit { path, base, buffers: &buffers, slots: &mut slots, loaded: &mut loaded };
    for node in scene.nodes() {
        visit.node(&node, DMat4::IDENTITY)?;
    }
    Ok(loaded)
}

/// Depth-first traversal in document order, carrying the parent's world transform.
struct Visit<'a> {
    path: &'a Path,
    base: &'a Path,
    buffers: &'a [gltf::buffer::Data],
    slots: &'a mut HashMap<Option<usize>, usize>,
    loaded: &'a mut Loaded,
}

impl Visit<'_> {
    fn node(&mut self, node: &gltf::Node, world_from_parent: DMat4) -> Result<()> {
        let local = glam::Mat4::from_cols_array_2d(&node.transform().matrix()).as_dmat4();
        let world_from_node = world_from_parent * local;
        if let Some(mesh) = node.mesh() {
            let name =
                node.name().or(mesh.name()).map(str::to_owned).unwrap_or_else(|| format!("node{}", node.index()));
            for primitive in mesh.primitives() {
                if primitive.mode() != gltf::mesh::Mode::Triangles {
                    let what = format!("glTF primitive mode {:?}", primitive.mode());
                    if !self.loaded.unsupported.contains(&what) {
                        self.loaded.unsupported.push(what);
                    }
                    continue;
                }
                let context = || format!("{}: node {name:?}", self.path.display());
                let mut out = read_primitive(&primitive, self.buffers).with_context(context)?;
                out.name = name.clone();
                shapes::transform_mesh(&mut out, &world_from_node);
                shapes::fix_winding(&mut out, &world_from_node);
                let key = primitive.material().index();
                out.material = match self.slots.get(&key) {
                    Some(&slot) => slot,
                    None => {
                        let material = convert_material(
                            &primitive.material(),
                            self.base,
                            self.buffers,
                            &mut self.loaded.unsupported,
                        )
                        .with_context(context)?;
                        self.loaded.materials.push(material);
                        self.slots.insert(key, self.loaded.materials.len() - 1);
                        self.loaded.materials.len() - 1
                    }
                };
                self.loaded.meshes.push(out);
            }
        }
        for child in node.children() {
            self.node(&child, world_from_node)?;
        }
        Ok(())
    }
}

fn read_primitive(primitive: &gltf::Primitive, buffers: &[gltf::buffer::Data]) -> Result<Mesh> {
    let reader = primitive.reader(|buffer| buffers.get(buffer.index()).map(|data| &data.0[..]));
    let positions: Vec<Vec3> =
        reader.read_positions().context("a primitive without POSITION")?.map(Vec3::from).collect();
    if let Some(bad) = positions.iter().find(|p| !p.is_finite()) {
        bail!("a non-finite vertex position {bad}");
    }
    let indices: Vec<u32> = match reader.read_indices() {
        Some(indices) => indices.into_u32().collect(),
        None => (0..positions.len() as u32).collect(),
    };
    if let Some(bad) = indices.iter().find(|&&i| i as usize >= positions.len()) {
        bail!("index {bad} beyond the {} vertices", positions.len());
    }
    let triangles = indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
    let normals = reader.read_normals().map(|n| n.map(Vec3::from).collect::<Vec<_>>());
    let uvs = reader.read_tex_coords(0).map(|t| t.into_f32().map(|[u, v]| Vec2::new(u, 1.0 - v)).collect::<Vec<_>>());
    let same_length = |n: usize| n == positions.len();
    Ok(Mesh {
        name: String::new(),
        normals: normals.filter(|n| same_length(n.len())),
        uvs: uvs.filter(|t| same_length(t.len())),
        positions,
        triangles,
        material: 0,
    })
}

fn convert_material(
    material: &gltf::Material,
    base: &Path,
    buffers: &[gltf::buffer::Data],
    unsupported: &mut Vec<String>,
) -> Result<Material> {
    let pbr = material.pbr_metallic_roughness();
    if material.index().is_some() && (pbr.metallic_factor() > 0.0 || pbr.metallic_roughness_texture().is_some()) {
        let what = "glTF metallic material (read as diffuse base colour)".to_owned();
        if !unsupported.contains(&what) {
            unsupported.push(what);
        }
    }
    let [r, g, b, _alpha] = pbr.base_color_factor();
    let factor = if material.index().is_none() { DEFAULT_ALBEDO } else { [r, g, b] };
    let twosided = material.double_sided() || material.index().is_none();
    let reflectance = match pbr.base_color_texture() {
        None => Texture::Constant(factor),
        Some(info) => {
            let name = material.name().unwrap_or("unnamed");
            let mut image = decode_image(&info.texture().source(), base, buffers)
                .with_context(|| format!("material {name:?} baseColorTexture"))?;
            if info.tex_coord() != 0 {
                bail!("material {name:?}: baseColorTexture uses TEXCOORD_{} (only 0 is read)", info.tex_coord());
            }
            for px in image.data.chunks_exact_mut(3) {
                for (v, f) in px.iter_mut().zip(factor) {
                    *v *= f;
                }
            }
            Texture::Bitmap(Arc::new(image))
        }
    };
    Ok(Material::Diffuse { reflectance, twosided })
}

fn decode_image(image: &gltf::Image, base: &Path, buffers: &[gltf::buffer::Data]) -> Result<Image> {
    let data = gltf::image::Data::from_source(image.source(), Some(base), buffers)
        .map_err(|e| anyhow!("cannot decode image {} ({e})", image.index()))?;
    use gltf::image::Format;
    let (width, height) = (data.width as usize, data.height as usize);
    let channels = match data.format {
        Format::R8 => 1,
        Format::R8G8 => 2,
        Format::R8G8B8 => 3,
        Format::R8G8B8A8 => 4,
        other => bail!("image {}: pixel format {other:?} is not supported (8-bit only)", image.index()),
    };
    if channels == 2 {
        // Grey + alpha: keep the grey.
        let grey: Vec<u8> = data.pixels.chunks_exact(2).map(|p| p[0]).collect();
        return texture::from_srgb8(width, height, 1, &grey);
    }
    texture::from_srgb8(width, height, channels, &data.pixels)
}

//! Mitsuba scenes (XML version 0.6 and 3.x) into a [`Scene`].
//!
//! The stage before is `converters::mitsuba`, which owns the XML: the element tree with file
//! and line of every element, the 0.6 → 3 upgrade (camelCase names), `<default>`/`$param`
//! substitution, `<include>`, typed property getters, `to_world` chains and sensor → [`Camera`].
//! This module builds the objects from that tree; the stage after is `render`.
//!
//! # What is read
//! - `shape`: `obj`, `ply` (with `filename`, `face_normals`, `flip_normals`), `rectangle`,
//!   `cube`, `sphere` (`center`, `radius`), `disk` — all with `to_world` — tessellated by
//!   [`super::shapes`]. As in Mitsuba, a mesh without normals in its file gets angle-weighted
//!   smooth vertex normals unless `face_normals` is set. The shape's `id` names the mesh.
//! - `bsdf`: `diffuse` (`reflectance` as `rgb`, `spectrum` or a `bitmap` texture; default 0.5),
//!   `twosided`, and, with documented approximations (the renderer is monochrome and uses
//!   Schlick's Fresnel):
//!   - `plastic` / `roughplastic` → [`Material::Plastic`]: `diffuse` = `diffuse_reflectance`
//!     (default 0.5); `specular` = F0 · Y(`specular_reflectance`) with F0 = ((η − 1)/(η + 1))²,
//!     η = `int_ior` / `ext_ior` (defaults 1.49 and 1.000277: F0 ≈ 0.0386); `alpha` (0 for
//!     `plastic`, default 0.1 for `roughplastic`). Mitsuba's internal-reflection series is not
//!     modelled.
//!   - `conductor` / `roughconductor` → [`Material::Conductor`]: the normal-incidence reflectance
//!     per RGB channel, ((η − 1)² + k²)/((η + 1)² + k²), from `eta`/`k`, or for a named
//!     `material` from the linear-RGB F0 table of Hoffman's "Physics and Math of Shading"
//!     (SIGGRAPH 2015 course), times `specular_reflectance`; `none` (Mitsuba's default) is a
//!     perfect mirror, 1. `alpha` as for plastic; anisotropic `alpha_u`/`alpha_v` are averaged.
//!   - `mask`, `bumpmap`, `normalmap` wrappers: the wrapped BSDF is used and the wrapper is
//!     reported as unsupported.
//!
//!   BSDFs are declared at the top level with an `id` and referenced (`<ref id>`), or nested in
//!   a shape. A shape without a BSDF gets Mitsuba's default, a one-sided diffuse 0.5.
//! - `texture` `bitmap`: PNG (sRGB, linearised unless `raw`) or EXR (linear), decoded only when
//!   a shape's BSDF uses it, once per (file, raw).
//! - `sensor` `perspective` (and `thinlens`, read as a pinhole and reported) through the
//!   converters, with its `film` (`hdrfilm` or mitransient's `transient_hdr_film`:
//!   `temporal_bins`, `start_opl`, `bin_width_opl`; width and height of the crop window).
//! - `integrator` `path` / `transient_path`: `max_depth` in Mitsuba's counting (1 = emitters
//!   seen directly, 2 = direct only, −1 = unbounded; when absent, −1 for `path` as Mitsuba's
//!   C++ integrator and 6 for `transient_path` as mitransient's) and `rr_depth`.
//! - `emitter` `point`: `position` or `to_world`'s translation; `intensity` (default 1) reduced to
//!   luminance Y = 0.2126 R + 0.7152 G + 0.0722 B.
//!
//! Spectra given as `wavelength:value` lists are reduced to their luminance (weighted by the CIE
//! 1931 ȳ curve, in Wyman et al.'s 2013 analytic fit) and used as grey.
//!
//! # What is not
//! Everything else (other emitters, media, other shapes, integrators, sensors or films,
//! unused BSDFs of unknown type, `rfilter`s other than `box`…) is reported once per element
//! name in [`Scene::unsupported`] and on stderr, never dropped silently. A BSDF or texture of an
//! unknown type that a shape USES is an error (file, line, element): rendering the shape with a
//! made-up material would give numbers that look right and are not. Malformed XML, a missing
//! mesh or texture file, a bad number, an unknown `ref` id, a reference cycle: errors with file
//! and line.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use glam::{DMat4, DVec3};

use super::{obj, ply, shapes, texture, Emitter, Film, IntegratorSettings, Material, Scene, Sensor, Texture};
use crate::converters::mitsuba::{self as mi, Color, Document, Element};
use crate::converters::Camera;
use crate::io::Image;

/// Mitsuba's default `diffuse` reflectance.
const DEFAULT_REFLECTANCE: [f32; 3] = [0.5, 0.5, 0.5];
/// Mitsuba's default interior / exterior indices of refraction for `plastic` (polypropylene, air).
const DEFAULT_INT_IOR: f64 = 1.49;
const DEFAULT_EXT_IOR: f64 = 1.000_277;
/// Mitsuba's default roughness of the rough BSDFs.
const DEFAULT_ROUGH_ALPHA: f64 = 0.1;

/// Loads the Mitsuba scene at `path`; `params` override its `<default>`s (Mitsuba's `-D`).
pub fn load(path: &Path, params: &[(String, String)]) -> Result<Scene> {
    if !path.is_file() {
        bail!("{}: no such Mitsuba scene file", path.display());
    }
    let doc = mi::parse_file(path, params).map_err(converted)?;
    let mut loader = Loader::new(&doc)?;
    loader.run()?;
    let mut scene = loader.scene;
    scene.source = path.to_path_buf();
    Ok(scene)
}

/// A converters error as an anyhow error (its `Display` already names file and line).
fn converted(e: crate::converters::Error) -> anyhow::Error {
    anyhow!(e)
}

/// A converters error about a property of `e`, with `e` named in front (the converters' own
/// message gives the property's file and line).
fn in_element(err: crate::converters::Error, e: &Element) -> anyhow::Error {
    converted(err).context(at(e))
}

/// `file:line: <tag type="…" id="…">` — how messages point at an element.
fn at(e: &Element) -> String {
    let mut s = format!("{}: <{}", e.location(), e.tag);
    if let Some(kind) = e.kind() {
        s += &format!(" type=\"{kind}\"");
    }
    if let Some(id) = e.id() {
        s += &format!(" id=\"{id}\"");
    }
    if let Some(name) = e.name() {
        s += &format!(" name=\"{name}\"");
    }
    s + ">"
}

struct Loader<'d> {
    doc: &'d Document,
    /// Top-level objects with an `id` (BSDFs, textures, …), for `<ref>`.
    by_id: HashMap<&'d str, &'d Element>,
    /// Material slot of each referenced top-level BSDF id (built once, on first use).
    material_of_id: HashMap<&'d str, usize>,
    /// Decoded textures by (file, raw).
    textures: HashMap<(PathBuf, bool), Arc<Image>>,
    /// Ids being built, to catch reference cycles.
    building: Vec<&'d str>,
    reported: HashSet<String>,
    scene: Scene,
}

impl<'d> Loader<'d> {
    fn new(doc: &'d Document) -> Result<Loader<'d>> {
        // Ids are global in Mitsuba: a BSDF nested in one shape can be referenced by another.
        let mut by_id: HashMap<&str, &Element> = HashMap::new();
        for e in doc
            .root
            .descendants()
            .into_iter()
            .skip(1)
            .filter(|e| e.tag != "ref" && !mi::xml::PROPERTY_TAGS.contains(&e.tag.as_str()))
        {
            if let Some(id) = e.id() {
                if let Some(first) = by_id.insert(id, e) {
                    bail!("{}: the id \"{id}\" is already used at line {}", at(e), first.line);
                }
            }
        }
        Ok(Loader {
            doc,
            by_id,
            material_of_id: HashMap::new(),
            textures: HashMap::new(),
            building: Vec::new(),
            reported: HashSet::new(),
            scene: Scene::default(),
        })
    }

    /// Records an unsupported element once per name, and says so on stderr.
    fn report(&mut self, what: String, e: &Element) {
        if self.reported.insert(what.clone()) {
            eprintln!("warning: {}: {what} is not supported and was skipped", e.location());
            self.scene.unsupported.push(what);
        }
    }

    fn run(&mut self) -> Result<()> {
        let root = &self.doc.root;
        if root.tag != "scene" {
            bail!("{}: the root element must be <scene>", at(root));
        }
        let mut sensor_index = 0;
        for e in &root.children {
            match e.tag.as_str() {
                "shape" => self.shape(e)?,
                "sensor" => {
                    self.sensor(e, &mut sensor_index)?;
                }
                "integrator" => self.integrator(e)?,
                "emitter" => self.emitter(e)?,
                // Built when a shape references them; unused ones are checked at the end.
                "bsdf" | "texture" => {}
                // Already applied by the converters (substitution, splicing).
                "default" | "include" => {}
                tag => {
                    let what = match e.kind() {
                        Some(kind) => format!("{tag} {kind}"),
                        None => format!("element <{tag}>"),
                    };
                    self.report(what, e)
                }
            }
        }
        // Unused top-level BSDFs: nothing is lost by skipping them, but an unknown type is still
        // worth reporting (the file may be meant for a renderer that knows it).
        for e in root.children_tagged("bsdf") {
            let used = e.id().is_some_and(|id| self.material_of_id.contains_key(id));
            if !used && !is_supported_bsdf(e.kind().unwrap_or("")) {
                self.report(format!("bsdf {}", e.kind().unwrap_or("(no type)")), e);
            }
        }
        Ok(())
    }

    /// A file named by property `name` of `e`: relative names resolve against the folder of the
    /// file that holds `e` (an included file's own folder), then against the main scene's
    /// folder (Mitsuba's file resolver searches the scene's folder). A name found in neither
    /// is returned in the first, for the error message.
    fn file_property(&self, e: &Element, name: &str) -> Result<PathBuf> {
        let file = e
            .string(name)
            .map_err(|x| in_element(x, e))?
            .with_context(|| format!("{}: needs a <string name=\"{name}\">", at(e)))?;
        let folder_of = |path: &Path| path.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
        let own = folder_of(&e.file).join(file);
        let main = folder_of(&self.doc.path).join(file);
        Ok(if !own.exists() && main.exists() { main } else { own })
    }

    fn shape(&mut self, e: &'d Element) -> Result<()> {
        let kind = e.kind().unwrap_or("");
        let to_world = e.transform("to_world").map_err(|x| in_element(x, e))?.unwrap_or(DMat4::IDENTITY);
        let flip_normals = e.boolean("flip_normals").map_err(|x| in_element(x, e))?.unwrap_or(false);
        let mut mesh = match kind {
            "obj" | "ply" => {
                let file = self.file_property(e, "filename")?;
                let mut mesh = match kind {
                    "obj" => obj::load_merged(&file),
                    _ => ply::load(&file),
                }
                .with_context(|| at(e))?;
                if e.boolean("face_normals").map_err(|x| in_element(x, e))?.unwrap_or(false) {
                    mesh.normals = None;
                } else if mesh.normals.is_none() {
                    mesh.normals = Some(shapes::vertex_normals(&mesh));
                }
                if !e.boolean("flip_tex_coords").map_err(|x| in_element(x, e))?.unwrap_or(true) {
                    // Mitsuba flips v by default to reach its v-down convention; ours is v up,
                    // so a file read without that flip has its v reversed here.
                    if let Some(uvs) = &mut mesh.uvs {
                        uvs.iter_mut().for_each(|t| t.y = 1.0 - t.y);
                    }
                }
                shapes::transform_mesh(&mut mesh, &to_world);
                mesh
            }
            "rectangle" | "cube" | "sphere" | "disk" => {
                let (mut mesh, world_from_object) = match kind {
                    "rectangle" => (shapes::rectangle(), to_world),
                    "cube" => (shapes::cube(), to_world),
                    "disk" => (shapes::disk(), to_world),
                    _ => {
                        let center = e.point("center").map_err(|x| in_element(x, e))?.unwrap_or(DVec3::ZERO);
                        let radius = e.float("radius").map_err(|x| in_element(x, e))?.unwrap_or(1.0);
                        (
                            shapes::sphere(),
                            to_world * DMat4::from_translation(center) * DMat4::from_scale(DVec3::splat(radius)),
                        )
                    }
                };
                if DMat4::determinant(&world_from_object) == 0.0 {
                    bail!("{}: the to_world transform is singular (the shape has no area)", at(e));
                }
                shapes::transform_mesh(&mut mesh, &world_from_object);
                shapes::fix_winding(&mut mesh, &world_from_object);
                mesh
            }
            other => {
                self.report(format!("shape {other}"), e);
                return Ok(());
            }
        };
        if flip_normals {
            shapes::flip(&mut mesh, true);
        }
        if let Some(bad) = mesh.positions.iter().find(|p| !p.is_finite()) {
            bail!("{}: a vertex is not finite after to_world ({bad})", at(e));
        }
        mesh.name = match e.id() {
            Some(id) => id.to_owned(),
            None if mesh.name.is_empty() => format!("{kind}_{}", self.scene.meshes.len()),
            None => mesh.name,
        };
        mesh.material = self.shape_material(e)?;
        for child in &e.children {
            match child.tag.as_str() {
                "emitter" => self.report(format!("emitter {} (on a shape)", child.kind().unwrap_or("")), child),
                "medium" => self.report(format!("medium {}", child.kind().unwrap_or("")), child),
                "ref" if matches!(child.name(), Some("interior" | "exterior")) => {
                    self.report("medium (referenced by a shape)".into(), child)
                }
                _ => {}
            }
        }
        self.scene.meshes.push(mesh);
        Ok(())
    }

    /// The material slot of a shape: its nested `<bsdf>`, its `<ref>` to a BSDF, or the default.
    fn shape_material(&mut self, e: &'d Element) -> Result<usize> {
        let mut candidates = e
            .children
            .iter()
            .filter(|c| c.tag == "bsdf" || (c.tag == "ref" && !matches!(c.name(), Some("interior" | "exterior"))));
        let (Some(first), second) = (candidates.next(), candidates.next()) else {
            self.scene
                .materials
                .push(Material::Diffuse { reflectance: Texture::Constant(DEFAULT_REFLECTANCE), twosided: false });
            return Ok(self.scene.materials.len() - 1);
        };
        if let Some(second) = second {
            bail!("{}: a shape can have only one BSDF (another at line {})", at(e), second.line);
        }
        self.material_slot(first)
    }

    /// The slot of the material that `e` (a `<bsdf>` or a `<ref>` to one) describes.
    /// BSDFs with an id are built once and shared by every shape that uses them.
    fn material_slot(&mut self, e: &'d Element) -> Result<usize> {
        let target = if e.tag == "ref" { self.resolve_ref(e, "bsdf")? } else { e };
        if let Some(&slot) = target.id().and_then(|id| self.material_of_id.get(id)) {
            return Ok(slot);
        }
        let material = self.material(target)?;
        self.scene.materials.push(material);
        let slot = self.scene.materials.len() - 1;
        if let Some(id) = target.id() {
            self.material_of_id.insert(id, slot);
        }
        Ok(slot)
    }

    /// The top-level element with `<ref id>`'s id, which must have tag `tag`.
    fn resolve_ref(&self, r: &Element, tag: &str) -> Result<&'d Element> {
        let id = r.attr("id").with_context(|| format!("{}: <ref> needs an \"id\" attribute", at(r)))?;
        let target = *self.by_id.get(id).with_context(|| format!("{}: no object has the id \"{id}\"", at(r)))?;
        if target.tag != tag {
            bail!("{}: \"{id}\" is a <{}> (line {}), expected a <{tag}>", at(r), target.tag, target.line);
        }
        Ok(target)
    }

    /// Builds a material from a `<bsdf>` element (following `twosided` and wrappers).
    fn material(&mut self, e: &'d Element) -> Result<Material> {
        if let Some(id) = e.id() {
            if self.building.contains(&id) {
                bail!("{}: the BSDF \"{id}\" contains itself", at(e));
            }
            self.building.push(id);
        }
        let result = self.material_inner(e);
        if e.id().is_some() {
            self.building.pop();
        }
        result
    }

    fn nested_bsdfs(&self, e: &'d Element) -> Result<Vec<&'d Element>> {
        e.children
            .iter()
            .filter(|c| c.tag == "bsdf" || c.tag == "ref")
            .map(|c| if c.tag == "ref" { self.resolve_ref(c, "bsdf") } else { Ok(c) })
            .collect()
    }

    fn material_inner(&mut self, e: &'d Element) -> Result<Material> {
        let kind = e.kind().unwrap_or("");
        Ok(match kind {
            "diffuse" => Material::Diffuse {
                reflectance: self.reflectance(e, "reflectance", DEFAULT_REFLECTANCE)?,
                twosided: false,
            },
            "twosided" => {
                let inner = self.nested_bsdfs(e)?;
                let Some(&front) = inner.first() else {
                    bail!("{}: twosided needs a nested BSDF", at(e));
                };
                if inner.len() > 1 {
                    self.report(
                        "bsdf twosided with a separate back BSDF (the front one is used on both \
                        sides)"
                            .into(),
                        e,
                    );
                }
                let mut material = self.material(front)?;
                match &mut material {
                    Material::Diffuse { twosided, .. }
                    | Material::Plastic { twosided, .. }
                    | Material::Conductor { twosided, .. } => *twosided = true,
                }
                material
            }
            "plastic" | "roughplastic" => {
                let int_ior = ior(e, "int_ior", DEFAULT_INT_IOR)?;
                let ext_ior = ior(e, "ext_ior", DEFAULT_EXT_IOR)?;
                let eta = int_ior / ext_ior;
                let f0 = ((eta - 1.0) / (eta + 1.0)).powi(2);
                let scale = self.constant_color(e, "specular_reflectance", [1.0; 3])?;
                Material::Plastic {
                    diffuse: self.reflectance(e, "diffuse_reflectance", DEFAULT_REFLECTANCE)?,
                    specular: (f0 * luminance(scale) as f64) as f32,
                    alpha: roughness(e, kind == "roughplastic")?,
                    twosided: false,
                }
            }
            "conductor" | "roughconductor" => {
                let f0 = match (
                    e.property("eta").map_err(|x| in_element(x, e))?,
                    e.property("k").map_err(|x| in_element(x, e))?,
                ) {
                    (Some(_), _) | (_, Some(_)) => {
                        let eta = self.constant_color(e, "eta", [0.0; 3])?;
                        let k = self.constant_color(e, "k", [1.0; 3])?;
                        std::array::from_fn(|c| {
                            let (n, k) = (eta[c] as f64, k[c] as f64);
                            (((n - 1.0).powi(2) + k * k) / ((n + 1.0).powi(2) + k * k)) as f32
                        })
                    }
                    _ => {
                        let name = e.string("material").map_err(|x| in_element(x, e))?.unwrap_or("none");
                        conductor_f0(name).with_context(|| {
                            format!(
                                "{}: conductor material \"{name}\" is not in the table (none, Au, Ag, Al, Cu, Cr, \
                                    Ni_palik, Ti, W); give eta and k",
                                at(e)
                            )
                        })?
                    }
                };
                let scale = self.constant_color(e, "specular_reflectance", [1.0; 3])?;
                Material::Conductor {
                    reflectance: std::array::from_fn(|c| f0[c] * scale[c]),
                    alpha: roughness(e, kind == "roughconductor")?,
                    twosided: false,
                }
            }
            "mask" | "bumpmap" | "normalmap" => {
                let inner = self.nested_bsdfs(e)?;
                let Some(&wrapped) = inner.first() else {
                    bail!("{}: {kind} needs a nested BSDF", at(e));
                };
                self.report(format!("bsdf {kind} (the wrapped BSDF is used without it)"), e);
                self.material(wrapped)?
            }
            other => bail!(
                "{}: unknown BSDF type \"{other}\" (supported: diffuse, twosided, plastic, roughplastic, conductor, \
                    roughconductor)",
                at(e)
            ),
        })
    }

    /// A reflectance property: a colour, a nested `<texture>`, or a `<ref>` to one.
    fn reflectance(&mut self, e: &'d Element, name: &str, default: [f32; 3]) -> Result<Texture> {
        let texture = e.children.iter().find(|c| (c.tag == "texture" || c.tag == "ref") && c.name() == Some(name));
        if let Some(t) = texture {
            let t = if t.tag == "ref" { self.resolve_ref(t, "texture")? } else { t };
            return self.texture(t);
        }
        Ok(Texture::Constant(self.constant_color(e, name, default)?))
    }

    /// A colour property as linear RGB (spectra reduced to grey luminance).
    fn constant_color(&self, e: &Element, name: &str, default: [f32; 3]) -> Result<[f32; 3]> {
        let Some(color) = e.color(name).map_err(|x| in_element(x, e))? else {
            if let Some(p) = e.property(name).map_err(|x| in_element(x, e))? {
                bail!("{}: \"{name}\" must be an <rgb> or <spectrum> here", at(p));
            }
            return Ok(default);
        };
        let p = e.property(name).map_err(|x| in_element(x, e))?.expect("present");
        let rgb = match color {
            Color::Rgb(rgb) => rgb.map(|v| v as f32),
            Color::Constant(v) => [v as f32; 3],
            Color::Sampled { wavelengths_nm, values } => [spectrum_luminance(&wavelengths_nm, &values) as f32; 3],
            Color::File(file) => bail!("{}: spectrum files ({file}) are not supported; give rgb or value pairs", at(p)),
        };
        Ok(rgb)
    }

    fn texture(&mut self, t: &Element) -> Result<Texture> {
        match t.kind().unwrap_or("") {
            "bitmap" => {
                let file = self.file_property(t, "filename")?;
                let raw = t.boolean("raw").map_err(|x| in_element(x, t))?.unwrap_or(false);
                for unsupported in ["to_uv"] {
                    if t.property(unsupported).map_err(|x| in_element(x, t))?.is_some() {
                        self.report(format!("texture bitmap {unsupported}"), t);
                    }
                }
                if let Some(mode) = t.string("wrap_mode").map_err(|x| in_element(x, t))? {
                    if mode != "repeat" {
                        self.report(format!("texture bitmap wrap_mode {mode} (repeat is used)"), t);
                    }
                }
                if let Some(filter) = t.string("filter_type").map_err(|x| in_element(x, t))? {
                    if filter != "bilinear" {
                        self.report(format!("texture bitmap filter_type {filter} (bilinear is used)"), t);
                    }
                }
                let key = (file.clone(), raw);
                if let Some(image) = self.textures.get(&key) {
                    return Ok(Texture::Bitmap(image.clone()));
                }
                let image = Arc::new(texture::decode(&file, raw).with_context(|| at(t))?);
                self.textures.insert(key, image.clone());
                Ok(Texture::Bitmap(image))
            }
            other => bail!("{}: unknown texture type \"{other}\" (supported: bitmap)", at(t)),
        }
    }

    fn sensor(&mut self, e: &Element, index: &mut usize) -> Result<()> {
        let kind = e.kind().unwrap_or("");
        if kind != "perspective" && kind != "thinlens" {
            self.report(format!("sensor {kind}"), e);
            return Ok(());
        }
        if kind == "thinlens" {
            self.report("sensor thinlens (read as a pinhole camera)".into(), e);
        }
        let sensor = mi::Sensor::from_element(e, *index).map_err(converted)?;
        *index += 1;
        let film = self.film(&sensor)?;
        self.scene.sensors.push(Sensor { camera: sensor.camera, film });
        Ok(())
    }

    fn film(&mut self, sensor: &mi::Sensor) -> Result<Film> {
        let camera: &Camera = &sensor.camera;
        let mut film = Film {
            width: camera.intrinsics.width,
            height: camera.intrinsics.height,
            temporal_bins: None,
            start_opl: None,
            bin_width_opl: None,
        };
        let Some(f) = &sensor.film.element else { return Ok(film) };
        match sensor.film.kind.as_str() {
            "hdrfilm" => {}
            "transient_hdr_film" => {
                if let Some(bins) = f.integer("temporal_bins").map_err(|x| in_element(x, f))? {
                    if !(1..=u32::MAX as i64).contains(&bins) {
                        bail!(
                            "{}: temporal_bins {bins} must be at least 1",
                            at(f.property("temporal_bins").map_err(|x| in_element(x, f))?.unwrap_or(f))
                        );
                    }
                    crate::limits::TEMPORAL_BINS
                        .check(bins as u64, "temporal_bins")
                        .with_context(|| at(f.property("temporal_bins").ok().flatten().unwrap_or(f)))?;
                    film.temporal_bins = Some(bins as u32);
                }
                film.start_opl = f.float("start_opl").map_err(|x| in_element(x, f))?;
                film.bin_width_opl = f.float("bin_width_opl").map_err(|x| in_element(x, f))?;
                if let Some(width) = film.bin_width_opl.filter(|w| w.is_nan() || *w <= 0.0) {
                    bail!(
                        "{}: bin_width_opl {width} must be positive",
                        at(f.property("bin_width_opl").map_err(|x| in_element(x, f))?.unwrap_or(f))
                    );
                }
            }
            other => self.report(format!("film {other} (only its size is used)"), f),
        }
        for child in &f.children {
            if child.tag == "rfilter" && child.kind() != Some("box") {
                self.report(format!("rfilter {} (pixels are box-filtered)", child.kind().unwrap_or("")), child);
            }
        }
        Ok(film)
    }

    fn integrator(&mut self, e: &Element) -> Result<()> {
        let kind = e.kind().unwrap_or("");
        if kind != "path" && kind != "transient_path" {
            self.report(format!("integrator {kind}"), e);
            return Ok(());
        }
        if self.scene.integrator.is_some() {
            self.report("a second <integrator> (the first one is used)".into(), e);
            return Ok(());
        }
        let depth = |name: &str| -> Result<Option<i32>> {
            match e.integer(name).map_err(|x| in_element(x, e))? {
                None => Ok(None),
                Some(v) if v >= -1 && v <= i32::MAX as i64 => Ok(Some(v as i32)),
                Some(v) => bail!(
                    "{}: {name} {v} must be −1 (unbounded) or at least 0",
                    at(e.property(name).map_err(|x| in_element(x, e))?.unwrap_or(e))
                ),
            }
        };
        // The defaults differ between the two plugins: Mitsuba's `path` is unbounded, while
        // mitransient's `transient_path` inherits Mitsuba's Python ADIntegrator default of 6.
        let default_max_depth = if kind == "transient_path" { 6 } else { -1 };
        self.scene.integrator = Some(IntegratorSettings {
            max_depth: depth("max_depth")?.unwrap_or(default_max_depth),
            rr_depth: depth("rr_depth")?,
        });
        Ok(())
    }

    fn emitter(&mut self, e: &Element) -> Result<()> {
        let kind = e.kind().unwrap_or("");
        if kind != "point" {
            self.report(format!("emitter {kind}"), e);
            return Ok(());
        }
        let position = match (
            e.point("position").map_err(|x| in_element(x, e))?,
            e.transform("to_world").map_err(|x| in_element(x, e))?,
        ) {
            (Some(_), Some(_)) => {
                bail!("{}: give either \"position\" or \"to_world\", not both (as Mitsuba requires)", at(e))
            }
            (Some(p), None) => p,
            (None, Some(m)) => m.w_axis.truncate(),
            (None, None) => DVec3::ZERO,
        };
        let intensity = luminance(self.constant_color(e, "intensity", [1.0; 3])?);
        if intensity.is_nan() || intensity < 0.0 {
            bail!("{}: intensity {intensity} must be non-negative", at(e));
        }
        self.scene.emitters.push(Emitter::Point { position, intensity });
        Ok(())
    }
}

fn is_supported_bsdf(kind: &str) -> bool {
    matches!(
        kind,
        "diffuse"
            | "twosided"
            | "plastic"
            | "roughplastic"
            | "conductor"
            | "roughconductor"
            | "mask"
            | "bumpmap"
            | "normalmap"
    )
}

/// An index of refraction: a number or one of Mitsuba's named media we know.
fn ior(e: &Element, name: &str, default: f64) -> Result<f64> {
    let value = match e.property(name).map_err(|x| in_element(x, e))? {
        None => default,
        Some(p) if p.tag == "string" => {
            let text = p.require_attr("value").map_err(|x| in_element(x, e))?;
            named_ior(text).with_context(|| format!("{}: unknown index of refraction \"{text}\"", at(p)))?
        }
        Some(_) => e.float(name).map_err(|x| in_element(x, e))?.expect("present"),
    };
    if value.is_nan() || value <= 0.0 {
        bail!("{}: {name} {value} must be positive", at(e));
    }
    Ok(value)
}

/// Mitsuba's table of named indices of refraction (the common ones).
fn named_ior(name: &str) -> Option<f64> {
    Some(match name {
        "vacuum" => 1.0,
        "air" => 1.000_277,
        "water" => 1.3330,
        "acrylic glass" => 1.49,
        "polypropylene" => 1.49,
        "bk7" => 1.5046,
        "diamond" => 2.419,
        "polycarbonate" => 1.58,
        "pet" => 1.575,
        _ => return None,
    })
}

/// `alpha` (or the mean of `alpha_u`, `alpha_v`) for rough BSDFs; 0 for smooth ones.
fn roughness(e: &Element, rough: bool) -> Result<f32> {
    if !rough {
        return Ok(0.0);
    }
    let alpha = match (
        e.float("alpha").map_err(|x| in_element(x, e))?,
        e.float("alpha_u").map_err(|x| in_element(x, e))?,
        e.float("alpha_v").map_err(|x| in_element(x, e))?,
    ) {
        (Some(a), _, _) => a,
        (None, Some(u), Some(v)) => 0.5 * (u + v),
        _ => DEFAULT_ROUGH_ALPHA,
    };
    if alpha.is_nan() || alpha < 0.0 {
        bail!("{}: alpha {alpha} must be non-negative", at(e));
    }
    Ok(alpha as f32)
}

/// Linear-RGB normal-incidence reflectance of named conductors (Hoffman, "Physics and Math of
/// Shading", SIGGRAPH 2015 course notes, table of F0 values); `none` is Mitsuba's perfect mirror.
fn conductor_f0(name: &str) -> Option<[f32; 3]> {
    Some(match name {
        "none" => [1.0, 1.0, 1.0],
        "Au" => [1.000, 0.782, 0.344],
        "Ag" => [0.972, 0.960, 0.915],
        "Al" => [0.913, 0.922, 0.924],
        "Cu" => [0.955, 0.638, 0.538],
        "Cr" => [0.549, 0.556, 0.554],
        "Ni_palik" => [0.660, 0.609, 0.526],
        "Ti" => [0.542, 0.497, 0.449],
        "W" => [0.504, 0.498, 0.478],
        _ => return None,
    })
}

/// Luminance Y of linear Rec. 709 RGB (Mitsuba's mono variants use the same weights).
pub fn luminance(rgb: [f32; 3]) -> f32 {
    0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]
}

/// The CIE 1931 ȳ colour-matching function, Wyman, Sloan and Shirley's 2013 two-lobe fit.
fn cie_y(lambda_nm: f64) -> f64 {
    let g = |mu: f64, s1: f64, s2: f64| {
        let t = (lambda_nm - mu) / if lambda_nm < mu { s1 } else { s2 };
        (-0.5 * t * t).exp()
    };
    0.821 * g(568.8, 46.9, 40.5) + 0.286 * g(530.9, 16.3, 31.1)
}

/// The ȳ-weighted mean of a piecewise-linear spectrum (constant beyond its end points), over
/// 360–830 nm in 1 nm steps: the luminance of a reflectance spectrum.
fn spectrum_luminance(wavelengths_nm: &[f64], values: &[f64]) -> f64 {
    let value_at = |l: f64| -> f64 {
        match wavelengths_nm.iter().position(|&w| w >= l) {
            None => *values.last().unwrap_or(&0.0),
            Some(0) => values[0],
            Some(i) => {
                let t = (l - wavelengths_nm[i - 1]) / (wavelengths_nm[i] - wavelengths_nm[i - 1]);
                values[i - 1] + t * (values[i] - values[i - 1])
            }
        }
    };
    let (mut num, mut den) = (0.0, 0.0);
    for l in 360..=830 {
        let y = cie_y(l as f64);
        num += y * value_at(l as f64);
        den += y;
    }
    num / den
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cie_y_fit_peaks_near_555_nm() {
        // The photopic curve peaks at 555 nm with ȳ = 1; the fit is within 1.5 % of that there.
        let peak = (360..=830).max_by(|&a, &b| cie_y(a as f64).total_cmp(&cie_y(b as f64))).unwrap();
        assert!((550..=560).contains(&peak), "{peak}");
        assert!((cie_y(555.0) - 1.0).abs() < 0.015, "{}", cie_y(555.0));
        assert!(cie_y(400.0) < 0.01 && cie_y(700.0) < 0.01);
    }

    #[test]
    fn spectrum_luminance_of_flat_and_step_spectra() {
        // A flat spectrum is its own luminance (values beyond the ends are held).
        assert!((spectrum_luminance(&[400.0, 700.0], &[0.5, 0.5]) - 0.5).abs() < 1e-12);
        // All reflectance above 555 nm: about half the ȳ weight (the fit is slightly skewed).
        let step = spectrum_luminance(&[554.5, 555.5], &[0.0, 1.0]);
        assert!((step - 0.5).abs() < 0.1, "{step}");
    }

    #[test]
    fn conductor_table_has_mitsubas_default() {
        assert_eq!(conductor_f0("none"), Some([1.0; 3]));
        assert!(conductor_f0("Unobtainium").is_none());
    }
}

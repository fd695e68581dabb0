//! The `blender` pose format: the JSON the Blender add-on writes (`fixtures/bpy/README.md`).
//!
//! A JSON object with `cameras` (and optionally `objects`). Each camera has `name`,
//! `matrix_world` (4×4 row-major, camera looks −Z, +Y up, +X right), `data` (type, lens,
//! sensor size and fit, shifts, clip range, ortho_scale) and `render` (resolution, percentage,
//! pixel aspect). Unknown fields are ignored; the fixtures carry golden answers beside them.
//!
//! Intrinsics follow Blender's own `BKE_camera_params_compute_viewplane` (blenkernel/camera.cc),
//! which is how Cycles and EEVEE render:
//! - image size `W = resolution_x · percentage / 100` (integer division), same for `H`;
//! - `ycor = pixel_aspect_y / pixel_aspect_x`;
//! - the fitted axis: `sensor_fit` HORIZONTAL or VERTICAL as set; AUTO picks horizontal when
//!   `pixel_aspect_x · W ≥ pixel_aspect_y · H`;
//! - the sensor size is `sensor_height` only for sensor_fit VERTICAL (AUTO uses the width even
//!   when it fits vertically);
//! - `viewfac = W` (horizontal fit) or `ycor · H` (vertical fit);
//! - in pixels: `fl_x = lens · viewfac / sensor`, `fl_y = fl_x / ycor`,
//!   `cx = W/2 − shift_x · viewfac`, `cy = H/2 + shift_y · viewfac / ycor` (top-left origin).
//! - ORTHO cameras: the half extents of the view are `(W/2, ycor·H/2) · ortho_scale / viewfac`
//!   with the shift moving the window by `shift · ortho_scale`; they have no pinhole intrinsics.
//!
//! Values are clamped to the ranges Blender's RNA enforces when they are set (rna_camera.cc,
//! rna_scene.cc): lens ≥ 1 mm, sensor sizes ≥ 1 mm, clip_start/clip_end ≥ 1e-6, ortho_scale > 0,
//! resolution 4…65536, percentage 1…32767, pixel aspect 1…200. Shift is unclamped.
//!
//! `matrix_world` may carry scale and shear (parented cameras): it is normalised with
//! [`crate::camera::orthonormal_pose`].

use std::path::Path;

use glam::{DMat4, DVec3};
use serde_json::{json, Map, Value};

use crate::camera::{orthonormal_pose, Camera, Intrinsics, PoseProblem};
use crate::error::{invalid, missing, unsupported, Error, ErrorKind, Result};

/// Blender's `sensor_fit`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SensorFit {
    Auto,
    Horizontal,
    Vertical,
}

impl SensorFit {
    fn parse(s: &str) -> Option<SensorFit> {
        match s {
            "AUTO" => Some(SensorFit::Auto),
            "HORIZONTAL" => Some(SensorFit::Horizontal),
            "VERTICAL" => Some(SensorFit::Vertical),
            _ => None,
        }
    }

    fn as_str(self) -> &'static str {
        match self {
            SensorFit::Auto => "AUTO",
            SensorFit::Horizontal => "HORIZONTAL",
            SensorFit::Vertical => "VERTICAL",
        }
    }
}

/// A camera's projection as Blender defines it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// A pinhole camera with these intrinsics.
    Perspective(Intrinsics),
    /// An orthographic camera: image `width × height`, the view window in camera units
    /// centred at `(center_x, center_y)` with half extents `(half_x, half_y)`.
    Orthographic { width: u32, height: u32, half_x: f64, half_y: f64, center_x: f64, center_y: f64 },
}

/// The raw camera parameters of one Blender camera record (after Blender's clamping).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraParams {
    pub ortho: bool,
    pub lens_mm: f64,
    pub sensor_width_mm: f64,
    pub sensor_height_mm: f64,
    pub sensor_fit: SensorFit,
    pub shift_x: f64,
    pub shift_y: f64,
    pub clip_start: f64,
    pub clip_end: f64,
    pub ortho_scale: f64,
    pub resolution_x: u32,
    pub resolution_y: u32,
    pub resolution_percentage: u32,
    pub pixel_aspect_x: f64,
    pub pixel_aspect_y: f64,
}

impl CameraParams {
    /// The rendered image size: `resolution · percentage / 100`, integer division as Blender.
    pub fn image_size(&self) -> (u32, u32) {
        let p = self.resolution_percentage as u64;
        (((self.resolution_x as u64 * p) / 100) as u32, ((self.resolution_y as u64 * p) / 100) as u32)
    }

    /// Blender's view plane rules (see the module documentation).
    pub fn projection(&self) -> Projection {
        let (w, h) = self.image_size();
        let (wf, hf) = (w as f64, h as f64);
        let ycor = self.pixel_aspect_y / self.pixel_aspect_x;
        let horizontal = match self.sensor_fit {
            SensorFit::Auto => self.pixel_aspect_x * wf >= self.pixel_aspect_y * hf,
            SensorFit::Horizontal => true,
            SensorFit::Vertical => false,
        };
        let viewfac = if horizontal { wf } else { ycor * hf };
        if self.ortho {
            let pix = self.ortho_scale / viewfac;
            return Projection::Orthographic {
                width: w,
                height: h,
                half_x: 0.5 * wf * pix,
                half_y: 0.5 * ycor * hf * pix,
                center_x: self.shift_x * self.ortho_scale,
                center_y: self.shift_y * self.ortho_scale,
            };
        }
        let sensor = if self.sensor_fit == SensorFit::Vertical { self.sensor_height_mm } else { self.sensor_width_mm };
        let fl_x = self.lens_mm * viewfac / sensor;
        Projection::Perspective(Intrinsics {
            width: w,
            height: h,
            fl_x,
            fl_y: fl_x / ycor,
            cx: 0.5 * wf - self.shift_x * viewfac,
            cy: 0.5 * hf + self.shift_y * viewfac / ycor,
        })
    }

    /// Parameters that Blender renders with exactly `k` (square or not, any principal point):
    /// horizontal fit on a 36 mm sensor (wider when the lens would fall under Blender's 1 mm
    /// minimum), 100 % (25 % of 4× the size for images under 4 px), pixel aspect `fl_x / fl_y`.
    pub fn from_intrinsics(k: &Intrinsics, clip_start: f64, clip_end: f64) -> CameraParams {
        let (w, h) = (k.width as f64, k.height as f64);
        let ycor = k.fl_x / k.fl_y;
        let (pixel_aspect_x, pixel_aspect_y) = if ycor >= 1.0 { (1.0, ycor) } else { (1.0 / ycor, 1.0) };
        let small = k.width < 4 || k.height < 4;
        let mut sensor = 36.0;
        let mut lens = k.fl_x * sensor / w;
        if lens < 1.0 {
            sensor = w / k.fl_x;
            lens = 1.0;
        }
        CameraParams {
            ortho: false,
            lens_mm: lens,
            sensor_width_mm: sensor,
            sensor_height_mm: 24.0,
            sensor_fit: SensorFit::Horizontal,
            shift_x: (0.5 * w - k.cx) / w,
            shift_y: (k.cy - 0.5 * h) * ycor / w,
            clip_start,
            clip_end,
            ortho_scale: 1.0,
            // Blender's resolution is at least 4 px: smaller images are written at 25 %, which
            // gives them back exactly (4·W · 25 / 100 = W, integer division).
            resolution_x: if small { 4 * k.width } else { k.width },
            resolution_y: if small { 4 * k.height } else { k.height },
            resolution_percentage: if small { 25 } else { 100 },
            pixel_aspect_x,
            pixel_aspect_y,
        }
    }
}

/// One camera record of a blender JSON file.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraRecord {
    pub name: String,
    /// `matrix_world` as stored (may carry scale).
    pub matrix_world: DMat4,
    pub params: CameraParams,
}

impl CameraRecord {
    /// The pinhole [`Camera`] (an error for ORTHO cameras, which have no pinhole intrinsics).
    pub fn camera(&self) -> Result<Camera> {
        let world_from_camera = orthonormal_pose(&self.matrix_world).map_err(pose_error)?;
        match self.params.projection() {
            Projection::Perspective(intrinsics) => Ok(Camera {
                name: self.name.clone(),
                world_from_camera,
                intrinsics,
                near_clip: self.params.clip_start,
                far_clip: self.params.clip_end,
            }),
            Projection::Orthographic { .. } => {
                Err(unsupported("ORTHO camera: the pose formats are pinhole cameras (leave it out with --skip-ortho)"))
            }
        }
    }
}

pub(crate) fn pose_error(p: PoseProblem) -> Error {
    let kind = if p == PoseProblem::NonFinite { ErrorKind::NonFinite } else { ErrorKind::Invalid };
    Error::new(kind, format!("matrix is not a camera pose: {p}"))
}

/// An object record: its name and world bounding box (Blender Z-up world).
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    pub name: String,
    /// The exact vertex box when the file has it (`vertices_world_min/max`), else the box of
    /// the transformed bounding-box corners (`world_min/max`).
    pub world_min: DVec3,
    pub world_max: DVec3,
    /// The object's origin (translation of `matrix_world`), which Blender's TRACK_TO aims at.
    pub origin: Option<DVec3>,
}

/// A parsed blender JSON file.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct File {
    pub cameras: Vec<CameraRecord>,
    pub objects: Vec<Object>,
}

/// Reads a blender JSON file.
pub fn read(path: &Path) -> Result<File> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e, "reading blender JSON"))?;
    parse(&text).map_err(|e| e.in_file(path))
}

/// Parses blender JSON text (errors name the camera or object index; add the file yourself).
pub fn parse(text: &str) -> Result<File> {
    if let Ok(raw) = serde_json::from_str::<RawFile>(text) {
        if raw.cameras.is_some() || raw.objects.is_some() {
            let mut cameras = Vec::new();
            for (i, c) in raw.cameras.unwrap_or_default().into_iter().enumerate() {
                let name = c.name.clone().unwrap_or_else(|| format!("camera_{i}"));
                cameras.push(camera_record(c, &name).map_err(|e| e.for_camera(i, name.clone()))?);
            }
            return Ok(File { cameras, objects: objects(raw.objects.as_deref().unwrap_or_default())? });
        }
    }
    let v: Value = serde_json::from_str(text)
        .map_err(|e| Error::new(ErrorKind::Syntax, format!("malformed JSON: {e}")).at_line(e.line()))?;
    if v.get("cameras").is_none() && v.get("objects").is_none() {
        return Err(missing("neither a \"cameras\" nor an \"objects\" array (not a blender pose file?)"));
    }
    let empty = Vec::new();
    let cams = match v.get("cameras") {
        None => &empty,
        Some(c) => c.as_array().ok_or_else(|| invalid("\"cameras\" must be an array"))?,
    };
    let mut cameras = Vec::with_capacity(cams.len());
    for (i, c) in cams.iter().enumerate() {
        let name = c.get("name").and_then(Value::as_str).map(str::to_string).unwrap_or_else(|| format!("camera_{i}"));
        let record = raw_camera(c).and_then(|raw| camera_record(raw, &name));
        cameras.push(record.map_err(|e| e.for_camera(i, name.clone()))?);
    }
    let objs = match v.get("objects") {
        None => &empty,
        Some(o) => o.as_array().ok_or_else(|| invalid("\"objects\" must be an array"))?,
    };
    Ok(File { cameras, objects: objects(objs)? })
}

/// The object records that carry a box.
fn objects(objs: &[Value]) -> Result<Vec<Object>> {
    let mut objects = Vec::new();
    for (i, o) in objs.iter().enumerate() {
        let name = o.get("name").and_then(Value::as_str).unwrap_or("").to_string();
        let boxed = |lo: &str, hi: &str| -> Result<Option<(DVec3, DVec3)>> {
            match (o.get(lo), o.get(hi)) {
                (Some(a), Some(b)) => Ok(Some((vec3(a, lo)?, vec3(b, hi)?))),
                _ => Ok(None),
            }
        };
        let b = boxed("vertices_world_min", "vertices_world_max")
            .and_then(|b| match b {
                Some(b) => Ok(Some(b)),
                None => boxed("world_min", "world_max"),
            })
            .map_err(|e| invalid(format!("object {i} \"{name}\": {}", e.message())))?;
        let Some((world_min, world_max)) = b else { continue };
        let origin = o.get("matrix_world").map(|m| matrix(m).map(|m| m.w_axis.truncate())).transpose().ok().flatten();
        objects.push(Object { name, world_min, world_max, origin });
    }
    Ok(objects)
}

fn num(v: &Value, what: &str) -> Result<f64> {
    let x = v.as_f64().ok_or_else(|| invalid(format!("\"{what}\" must be a number, found {v}")))?;
    if !x.is_finite() {
        return Err(Error::new(ErrorKind::NonFinite, format!("\"{what}\" is not finite")));
    }
    Ok(x)
}

fn field<'a>(v: &'a Value, key: &str, within: &str) -> Result<&'a Value> {
    v.get(key).ok_or_else(|| missing(format!("missing field \"{within}{key}\"")))
}

fn vec3(v: &Value, what: &str) -> Result<DVec3> {
    let a = v.as_array().filter(|a| a.len() == 3).ok_or_else(|| invalid(format!("\"{what}\" must be 3 numbers")))?;
    Ok(DVec3::new(num(&a[0], what)?, num(&a[1], what)?, num(&a[2], what)?))
}

/// A row-major 4×4 JSON matrix (`m[row][col]`). NaN cannot be written in JSON; `null`s or
/// strings there are reported as not numbers.
pub fn matrix(v: &Value) -> Result<DMat4> {
    let rows = v.as_array().ok_or_else(|| invalid(format!("matrix must be 4 rows of 4 numbers, found {v}")))?;
    if rows.len() != 4 {
        return Err(invalid(format!("matrix must be 4 rows of 4 numbers, found {} rows", rows.len())));
    }
    let mut m = [[0.0; 4]; 4];
    for (r, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|c| c.len() == 4).ok_or_else(|| {
            let found = row.as_array().map_or_else(|| row.to_string(), |c| format!("{} numbers", c.len()));
            invalid(format!("matrix row {r} must be 4 numbers, found {found}"))
        })?;
        for (c, x) in row.iter().enumerate() {
            m[r][c] = num(x, "matrix")?;
        }
    }
    Ok(DMat4::from_cols_array_2d(&m).transpose())
}

/// Writes a row-major JSON matrix.
pub fn matrix_json(m: &DMat4) -> Value {
    let t = m.transpose().to_cols_array_2d();
    json!(t)
}

/// A camera record as the file spells it (before Blender's clamping and checks).
#[derive(serde::Deserialize)]
struct RawCamera {
    #[serde(default)]
    name: Option<String>,
    matrix_world: [[f64; 4]; 4],
    data: RawData,
    render: RawRender,
}

#[derive(serde::Deserialize)]
struct RawData {
    #[serde(rename = "type")]
    kind: String,
    lens: f64,
    sensor_width: f64,
    sensor_height: f64,
    sensor_fit: String,
    shift_x: Option<f64>,
    shift_y: Option<f64>,
    clip_start: Option<f64>,
    clip_end: Option<f64>,
    ortho_scale: Option<f64>,
}

#[derive(serde::Deserialize)]
struct RawRender {
    resolution_x: i64,
    resolution_y: i64,
    resolution_percentage: Option<i64>,
    pixel_aspect_x: Option<f64>,
    pixel_aspect_y: Option<f64>,
}

/// The fast path: the whole file typed at once. Any mismatch falls back to the field-by-field
/// reader, which names the field at fault.
#[derive(serde::Deserialize)]
struct RawFile {
    cameras: Option<Vec<RawCamera>>,
    objects: Option<Vec<Value>>,
}

/// The field-by-field reader: the same record, with an error naming the missing or mistyped field.
fn raw_camera(c: &Value) -> Result<RawCamera> {
    let m = matrix(field(c, "matrix_world", "")?).map_err(|e| invalid(format!("matrix_world: {}", e.message())))?;
    let d = field(c, "data", "")?;
    let r = field(c, "render", "")?;
    let f = |v: &Value, k: &str, within: &str| -> Result<f64> { num(field(v, k, within)?, k) };
    let opt = |v: &Value, k: &str| -> Result<Option<f64>> { v.get(k).map(|x| num(x, k)).transpose() };
    let int = |x: &Value, k: &str| -> Result<i64> {
        x.as_i64().ok_or_else(|| invalid(format!("\"render.{k}\" must be an integer, found {x}")))
    };
    let text = |k: &str| -> Result<String> {
        let x = field(d, k, "data.")?;
        x.as_str().map(str::to_string).ok_or_else(|| invalid(format!("\"data.{k}\" must be a string, found {x}")))
    };
    Ok(RawCamera {
        name: None,
        matrix_world: m.transpose().to_cols_array_2d(),
        data: RawData {
            kind: text("type")?,
            lens: f(d, "lens", "data.")?,
            sensor_width: f(d, "sensor_width", "data.")?,
            sensor_height: f(d, "sensor_height", "data.")?,
            sensor_fit: text("sensor_fit")?,
            shift_x: opt(d, "shift_x")?,
            shift_y: opt(d, "shift_y")?,
            clip_start: opt(d, "clip_start")?,
            clip_end: opt(d, "clip_end")?,
            ortho_scale: opt(d, "ortho_scale")?,
        },
        render: RawRender {
            resolution_x: int(field(r, "resolution_x", "render.")?, "resolution_x")?,
            resolution_y: int(field(r, "resolution_y", "render.")?, "resolution_y")?,
            resolution_percentage: r
                .get("resolution_percentage")
                .map(|x| int(x, "resolution_percentage"))
                .transpose()?,
            pixel_aspect_x: opt(r, "pixel_aspect_x")?,
            pixel_aspect_y: opt(r, "pixel_aspect_y")?,
        },
    })
}

/// Blender's clamping and checks on a raw record.
fn camera_record(raw: RawCamera, name: &str) -> Result<CameraRecord> {
    let finite = |x: f64, k: &str| -> Result<f64> {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(Error::new(ErrorKind::NonFinite, format!("\"{k}\" is not finite")))
        }
    };
    let matrix_world = DMat4::from_cols_array_2d(&raw.matrix_world).transpose();
    let (d, r) = (&raw.data, &raw.render);
    let ortho = match d.kind.as_str() {
        "PERSP" => false,
        "ORTHO" => true,
        other => return Err(unsupported(format!("camera type \"{other}\" (only PERSP and ORTHO)"))),
    };
    let sensor_fit = SensorFit::parse(&d.sensor_fit)
        .ok_or_else(|| invalid(format!("unknown sensor_fit \"{}\" (AUTO, HORIZONTAL or VERTICAL)", d.sensor_fit)))?;
    let res = |v: i64, lo: i64, hi: i64| v.clamp(lo, hi) as u32;
    // Blender's RNA ranges (rna_camera.cc, rna_scene.cc): FLT_MIN for ortho_scale.
    let params = CameraParams {
        ortho,
        lens_mm: finite(d.lens, "lens")?.max(1.0),
        sensor_width_mm: finite(d.sensor_width, "sensor_width")?.max(1.0),
        sensor_height_mm: finite(d.sensor_height, "sensor_height")?.max(1.0),
        sensor_fit,
        shift_x: finite(d.shift_x.unwrap_or(0.0), "shift_x")?,
        shift_y: finite(d.shift_y.unwrap_or(0.0), "shift_y")?,
        clip_start: finite(d.clip_start.unwrap_or(0.1), "clip_start")?.max(1e-6),
        clip_end: finite(d.clip_end.unwrap_or(1000.0), "clip_end")?.max(1e-6),
        ortho_scale: finite(d.ortho_scale.unwrap_or(6.0), "ortho_scale")?.max(f32::MIN_POSITIVE as f64),
        resolution_x: res(r.resolution_x, 4, 65536),
        resolution_y: res(r.resolution_y, 4, 65536),
        resolution_percentage: res(r.resolution_percentage.unwrap_or(100), 1, 32767),
        pixel_aspect_x: finite(r.pixel_aspect_x.unwrap_or(1.0), "pixel_aspect_x")?.clamp(1.0, 200.0),
        pixel_aspect_y: finite(r.pixel_aspect_y.unwrap_or(1.0), "pixel_aspect_y")?.clamp(1.0, 200.0),
    };
    let (w, h) = params.image_size();
    if w == 0 || h == 0 {
        // Blender refuses to render this too ("image too small").
        return Err(invalid(format!(
            "the rendered image is {w} × {h} px (resolution {} × {} at {} %): under one pixel",
            params.resolution_x, params.resolution_y, params.resolution_percentage
        )));
    }
    Ok(CameraRecord { name: name.to_string(), matrix_world, params })
}

/// The blender JSON text of `cameras` (as [`to_json`], written directly: one camera is a few
/// lines, and a million cameras write in seconds).
pub fn to_string(cameras: &[Camera]) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(64 + cameras.len() * 640);
    s.push_str("{\n  \"cameras\": [");
    for (i, c) in cameras.iter().enumerate() {
        let p = CameraParams::from_intrinsics(&c.intrinsics, c.near_clip, c.far_clip);
        s.push_str(if i > 0 { ",\n    {\"name\": " } else { "\n    {\"name\": " });
        crate::json::push_str_literal(&mut s, &c.name);
        s.push_str(",\n     \"matrix_world\": ");
        crate::json::push_matrix(&mut s, &c.world_from_camera);
        let _ = write!(
            s,
            ",\n     \"data\": {{\"type\": \"PERSP\", \"lens\": {}, \"sensor_width\": {}, \"sensor_height\": {}, \
             \"sensor_fit\": \"{}\", \"shift_x\": {}, \"shift_y\": {}, \"clip_start\": {}, \"clip_end\": {}}},",
            p.lens_mm,
            p.sensor_width_mm,
            p.sensor_height_mm,
            p.sensor_fit.as_str(),
            p.shift_x,
            p.shift_y,
            p.clip_start,
            p.clip_end,
        );
        let _ = write!(
            s,
            "\n     \"render\": {{\"resolution_x\": {}, \"resolution_y\": {}, \"resolution_percentage\": {}, \
             \"pixel_aspect_x\": {}, \"pixel_aspect_y\": {}}}}}",
            p.resolution_x, p.resolution_y, p.resolution_percentage, p.pixel_aspect_x, p.pixel_aspect_y
        );
    }
    s.push_str("\n  ]\n}\n");
    s
}

/// The blender JSON of `cameras` (the add-on's layout: name, matrix_world, data, render).
pub fn to_json(cameras: &[Camera], objects: &[Object]) -> Value {
    let cams: Vec<Value> = cameras
        .iter()
        .map(|c| {
            let p = CameraParams::from_intrinsics(&c.intrinsics, c.near_clip, c.far_clip);
            json!({
                "name": c.name,
                "matrix_world": matrix_json(&c.world_from_camera),
                "data": {
                    "type": "PERSP",
                    "lens": p.lens_mm,
                    "sensor_width": p.sensor_width_mm,
                    "sensor_height": p.sensor_height_mm,
                    "sensor_fit": p.sensor_fit.as_str(),
                    "shift_x": p.shift_x,
                    "shift_y": p.shift_y,
                    "clip_start": p.clip_start,
                    "clip_end": p.clip_end,
                },
                "render": {
                    "resolution_x": p.resolution_x,
                    "resolution_y": p.resolution_y,
                    "resolution_percentage": p.resolution_percentage,
                    "pixel_aspect_x": p.pixel_aspect_x,
                    "pixel_aspect_y": p.pixel_aspect_y,
                },
            })
        })
        .collect();
    let mut root = Map::new();
    root.insert("cameras".into(), Value::Array(cams));
    if !objects.is_empty() {
        let objs: Vec<Value> = objects
            .iter()
            .map(|o| json!({"name": o.name, "world_min": o.world_min.to_array(), "world_max": o.world_max.to_array()}))
            .collect();
        root.insert("objects".into(), Value::Array(objs));
    }
    Value::Object(root)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(fit: SensorFit, w: u32, h: u32) -> CameraParams {
        CameraParams {
            ortho: false,
            lens_mm: 50.0,
            sensor_width_mm: 36.0,
            sensor_height_mm: 24.0,
            sensor_fit: fit,
            shift_x: 0.0,
            shift_y: 0.0,
            clip_start: 0.1,
            clip_end: 100.0,
            ortho_scale: 7.3,
            resolution_x: w,
            resolution_y: h,
            resolution_percentage: 100,
            pixel_aspect_x: 1.0,
            pixel_aspect_y: 1.0,
        }
    }

    #[test]
    fn readme_focal_lengths() {
        // fixtures/bpy/README.md: fl = lens / S · D, (S, D) per sensor fit.
        let fl = |p: CameraParams| match p.projection() {
            Projection::Perspective(k) => k.fl_x,
            _ => unreachable!(),
        };
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-13 * b;
        assert!(close(fl(params(SensorFit::Auto, 1080, 1920)), 50.0 / 36.0 * 1920.0));
        assert!(close(fl(params(SensorFit::Horizontal, 1080, 1920)), 50.0 / 36.0 * 1080.0));
        assert!(close(fl(params(SensorFit::Vertical, 1080, 1920)), 50.0 / 24.0 * 1920.0));
    }

    #[test]
    fn percentage_is_integer_division_and_shift_moves_principal_point() {
        let mut p = params(SensorFit::Horizontal, 801, 601);
        p.resolution_percentage = 50;
        p.shift_x = 0.1;
        p.shift_y = -0.2;
        let Projection::Perspective(k) = p.projection() else { unreachable!() };
        assert_eq!((k.width, k.height), (400, 300));
        // A positive shift_x moves the view window right, so the optical axis lands left of centre.
        assert!((k.cx - (200.0 - 0.1 * 400.0)).abs() < 1e-12);
        // A negative shift_y moves the window down: the axis lands above centre (smaller row).
        assert!((k.cy - (150.0 - 0.2 * 400.0)).abs() < 1e-12);
    }

    #[test]
    fn from_intrinsics_round_trips_including_pixel_aspect() {
        for k in [
            Intrinsics { width: 640, height: 480, fl_x: 500.0, fl_y: 650.0, cx: 300.0, cy: 250.0 },
            Intrinsics { width: 16, height: 4096, fl_x: 0.5, fl_y: 0.25, cx: 8.0, cy: 2048.0 },
            Intrinsics { width: 1, height: 1, fl_x: 3e5, fl_y: 3e5, cx: 0.5, cy: 0.5 },
        ] {
            let Projection::Perspective(back) = CameraParams::from_intrinsics(&k, 0.1, 10.0).projection() else {
                unreachable!()
            };
            for (a, b) in [(back.fl_x, k.fl_x), (back.fl_y, k.fl_y), (back.cx, k.cx), (back.cy, k.cy)] {
                assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{k:?} -> {back:?}");
            }
        }
    }

    fn record(data: &str, render: &str, matrix: &str) -> Result<CameraRecord> {
        let text = format!(
            r#"{{"cameras": [{{"name": "c", "matrix_world": {matrix}, "data": {data}, "render": {render}}}]}}"#
        );
        parse(&text).map(|mut f| f.cameras.remove(0))
    }

    const IDENTITY: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";

    #[test]
    fn values_are_clamped_as_blenders_rna_clamps_them() {
        let r = record(
            concat!(
                r#"{"type": "PERSP", "lens": 0.5, "sensor_width": 0.2, "sensor_height": 24, "#,
                r#""sensor_fit": "HORIZONTAL", "clip_start": 0}"#
            ),
            concat!(
                r#"{"resolution_x": 2, "resolution_y": 100000, "resolution_percentage": 100, "#,
                r#""pixel_aspect_x": 0.5, "pixel_aspect_y": 300}"#
            ),
            IDENTITY,
        )
        .unwrap();
        let p = &r.params;
        assert_eq!((p.lens_mm, p.sensor_width_mm, p.clip_start), (1.0, 1.0, 1e-6));
        assert_eq!((p.resolution_x, p.resolution_y, p.resolution_percentage), (4, 65536, 100));
        let r = record(
            r#"{"type": "PERSP", "lens": 50, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "AUTO"}"#,
            r#"{"resolution_x": 1000, "resolution_y": 800, "resolution_percentage": 0}"#,
            IDENTITY,
        )
        .unwrap();
        assert_eq!((r.params.resolution_percentage, r.params.image_size()), (1, (10, 8)));
        let p = &record(
            r#"{"type": "PERSP", "lens": 50, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "AUTO"}"#,
            r#"{"resolution_x": 100, "resolution_y": 100, "pixel_aspect_x": 0.5, "pixel_aspect_y": 300}"#,
            IDENTITY,
        )
        .unwrap()
        .params;
        assert_eq!((p.pixel_aspect_x, p.pixel_aspect_y), (1.0, 200.0));
        // 4 px at 1 % is under one pixel: Blender cannot render it, the reader says so.
        let e = record(
            r#"{"type": "PERSP", "lens": 50, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "AUTO"}"#,
            r#"{"resolution_x": 4, "resolution_y": 400, "resolution_percentage": 1}"#,
            IDENTITY,
        )
        .unwrap_err();
        assert!(e.to_string().contains("0 × 4 px"), "{e}");
    }

    #[test]
    fn lens_extremes_and_scaled_matrices() {
        for lens in [1.0, 5000.0] {
            let r = record(
                &format!(
                    r#"{{"type": "PERSP", "lens": {lens}, "sensor_width": 36, "sensor_height": 24, {fit}}}"#,
                    fit = r#""sensor_fit": "AUTO""#
                ),
                r#"{"resolution_x": 1000, "resolution_y": 500}"#,
                "[[2,0,0,1],[0,0,-3,2],[0,0.5,0,3],[0,0,0,1]]",
            )
            .unwrap();
            let c = r.camera().unwrap();
            // fl = lens / 36 mm · 1000 px (AUTO, landscape: the width is fitted).
            assert!((c.intrinsics.fl_x - lens / 36.0 * 1000.0).abs() < 1e-9 * c.intrinsics.fl_x);
            // The scaled matrix_world is normalised: a rotation, translation kept.
            let m = c.world_from_camera;
            assert!((m.x_axis.truncate() - DVec3::X).length() < 1e-15);
            assert!((m.y_axis.truncate() - DVec3::Z).length() < 1e-15);
            assert!((m.z_axis.truncate() - DVec3::NEG_Y).length() < 1e-15);
            assert_eq!(m.w_axis.truncate(), DVec3::new(1.0, 2.0, 3.0));
        }
    }

    #[test]
    fn ortho_and_bad_values_are_errors_naming_the_camera() {
        let ortho = record(
            concat!(
                r#"{"type": "ORTHO", "lens": 50, "sensor_width": 36, "sensor_height": 24, "#,
                r#""sensor_fit": "AUTO", "ortho_scale": 4}"#
            ),
            r#"{"resolution_x": 400, "resolution_y": 200}"#,
            IDENTITY,
        )
        .unwrap();
        let projection = ortho.params.projection();
        assert!(
            matches!(projection, Projection::Orthographic { half_x, half_y, .. } if half_x == 2.0 && half_y == 1.0)
        );
        assert_eq!(ortho.camera().unwrap_err().kind(), ErrorKind::Unsupported);
        let e = record(
            r#"{"type": "PERSP", "lens": 50, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "DIAGONAL"}"#,
            r#"{"resolution_x": 4, "resolution_y": 4}"#,
            IDENTITY,
        )
        .unwrap_err();
        assert!(e.to_string().contains("camera 0 \"c\": unknown sensor_fit \"DIAGONAL\""), "{e}");
        let e = record(
            r#"{"type": "PERSP", "lens": 50, "sensor_width": 36, "sensor_height": 24, "sensor_fit": "AUTO"}"#,
            r#"{"resolution_x": 4, "resolution_y": 4}"#,
            "[[0,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]",
        )
        .unwrap()
        .camera()
        .unwrap_err();
        assert!(e.to_string().contains("singular"), "{e}");
    }

    #[test]
    fn direct_text_equals_the_json_value() {
        let k = Intrinsics { width: 64, height: 48, fl_x: 50.5, fl_y: 60.25, cx: 30.0, cy: 20.0 };
        let m = DMat4::from_rotation_z(0.3) * DMat4::from_translation(DVec3::new(1e-7, -3.0, 1e5));
        let cams = vec![
            Camera {
                name: "a \"quoted\"".into(),
                world_from_camera: m,
                intrinsics: k,
                near_clip: 0.1,
                far_clip: 100.0,
            },
            Camera {
                name: "b".into(),
                world_from_camera: DMat4::IDENTITY,
                intrinsics: k,
                near_clip: 1e-6,
                far_clip: 1e9,
            },
        ];
        // Same records (numbers compare as f64: the direct text writes 100 where serde writes 100.0).
        assert_eq!(parse(&to_string(&cams)).unwrap(), parse(&to_json(&cams, &[]).to_string()).unwrap());
    }

    #[test]
    fn missing_fields_name_the_camera() {
        let e =
            parse(r#"{"cameras":[{"name":"A","matrix_world":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]],"render":{}}]}"#)
                .unwrap_err();
        assert_eq!(e.to_string(), "camera 0 \"A\": missing field \"data\"");
        let e = parse("{\"cameras\": [\n  {]}").unwrap_err();
        assert_eq!((e.kind(), e.line()), (ErrorKind::Syntax, Some(2)));
    }
}

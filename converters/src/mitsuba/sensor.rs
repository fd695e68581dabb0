//! Mitsuba `<sensor>` elements ⇄ [`Camera`]s.
//!
//! Conventions (measured on real Mitsuba 3, see `fixtures/mitsuba/README.md`):
//! - Mitsuba's camera looks along local +Z with +Y up and +X LEFT, so
//!   `world_from_camera (OpenGL) = to_world · diag(−1, 1, −1, 1)` (and back, the same product).
//! - The field of view follows `parse_fov` of Mitsuba's `sensor.cpp`: `fov` along `fov_axis`
//!   (`x` default, `y`, `diagonal`, `smaller`, `larger`, case-insensitive), or a `focal_length`
//!   string (`"50mm"`, the default) meaning a 35 mm-equivalent lens measured on the 36×24 mm
//!   diagonal. Everything becomes the horizontal `x_fov` over the FULL film width; pixels are
//!   square, so `fl_x = fl_y = W / (2 tan(x_fov/2))`.
//! - `principal_point_offset_x/y` are fractions of the film size that shift the sample point:
//!   the image centre's ray is seen at `(0.5 − offset)` of the film, so
//!   `cx = W (0.5 − offset_x)`, `cy = H (0.5 − offset_y)`; a film crop window moves the origin
//!   to its corner and makes the image the crop's size.
//! - `near_clip` (default 0.01) and `far_clip` (default 10⁴) are planar depths; `0 < near < far`.
//!   The film defaults to Mitsuba's `hdrfilm` 768 × 576.
//! - A `to_world` with scale or shear (which Mitsuba rejects for perspective sensors) is made a
//!   rigid pose with [`crate::camera::orthonormal_pose`]; `Sensor::to_world` keeps it as written.
//!
//! The stage before is [`super::xml`]/[`super::props`]; after it come the pose formats
//! (`convert`) and the scene loader, which reads the same `Sensor`s with their films.

use glam::{DMat4, DVec4};

use super::xml::{Document, Element};
use crate::camera::{orthonormal_pose, Camera, Intrinsics};
use crate::error::{invalid, unsupported, Error, ErrorKind, Result};

/// Mitsuba's `<hdrfilm>` default resolution.
pub const DEFAULT_FILM_SIZE: (u32, u32) = (768, 576);
/// Mitsuba's default clip range (`ProjectiveCamera`).
pub const DEFAULT_NEAR_CLIP: f64 = 1e-2;
pub const DEFAULT_FAR_CLIP: f64 = 1e4;

/// `diag(−1, 1, −1, 1)`: flips between Mitsuba's camera frame and OpenGL's (it is its own
/// inverse).
pub const MITSUBA_FROM_OPENGL_CAMERA: DMat4 = DMat4::from_cols(DVec4::NEG_X, DVec4::Y, DVec4::NEG_Z, DVec4::W);

/// The axis a Mitsuba `fov` is measured along.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FovAxis {
    X,
    Y,
    /// Corner to corner.
    Diagonal,
    /// The smaller image side (y when width > height).
    Smaller,
    /// The larger image side (x when width > height).
    Larger,
}

impl FovAxis {
    pub const ALL: [FovAxis; 5] = [FovAxis::X, FovAxis::Y, FovAxis::Diagonal, FovAxis::Smaller, FovAxis::Larger];

    /// Parses Mitsuba's spelling (case-insensitive, as Mitsuba lower-cases it).
    pub fn parse(text: &str) -> Option<FovAxis> {
        match text.to_ascii_lowercase().as_str() {
            "x" => Some(FovAxis::X),
            "y" => Some(FovAxis::Y),
            "diagonal" => Some(FovAxis::Diagonal),
            "smaller" => Some(FovAxis::Smaller),
            "larger" => Some(FovAxis::Larger),
            _ => None,
        }
    }

    /// The name Mitsuba uses.
    pub fn as_str(self) -> &'static str {
        match self {
            FovAxis::X => "x",
            FovAxis::Y => "y",
            FovAxis::Diagonal => "diagonal",
            FovAxis::Smaller => "smaller",
            FovAxis::Larger => "larger",
        }
    }

    /// The code of DESIGN.md's 15-number camera vector: 0 = x, 1 = y, 2 = diagonal,
    /// 3 = smaller, 4 = larger.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The axis of a vector code (see [`FovAxis::code`]).
    pub fn from_code(code: u8) -> Option<FovAxis> {
        FovAxis::ALL.get(code as usize).copied()
    }

    /// The concrete axis for an image of `aspect = width / height`, as Mitsuba resolves
    /// `smaller`/`larger` (a square image counts as "not wider": smaller → x, larger → y).
    fn resolve(self, aspect: f64) -> FovAxis {
        match self {
            FovAxis::Smaller => {
                if aspect > 1.0 {
                    FovAxis::Y
                } else {
                    FovAxis::X
                }
            }
            FovAxis::Larger => {
                if aspect > 1.0 {
                    FovAxis::X
                } else {
                    FovAxis::Y
                }
            }
            a => a,
        }
    }
}

/// The 35 mm film diagonal Mitsuba measures `focal_length` on: √(36² + 24²) mm.
pub fn full_frame_diagonal_mm() -> f64 {
    (36.0f64 * 36.0 + 24.0 * 24.0).sqrt()
}

/// Mitsuba's horizontal field of view (degrees) from `fov_deg` along `axis` on a film of
/// `aspect = width / height` (`parse_fov`). Errors outside (0°, 180°), as Mitsuba does.
pub fn x_fov_deg(fov_deg: f64, axis: FovAxis, aspect: f64) -> Result<f64> {
    let half_tan = (0.5 * fov_deg.to_radians()).tan();
    let x = match axis.resolve(aspect) {
        FovAxis::X => fov_deg,
        FovAxis::Y => (2.0 * (half_tan * aspect).atan()).to_degrees(),
        FovAxis::Diagonal => {
            // diagonal = 2 tan(fov/2); width = diagonal / √(1 + 1/aspect²).
            let width = 2.0 * half_tan / (1.0 + 1.0 / (aspect * aspect)).sqrt();
            (2.0 * (0.5 * width).atan()).to_degrees()
        }
        FovAxis::Smaller | FovAxis::Larger => unreachable!("resolved above"),
    };
    if !(x > 0.0 && x < 180.0 && fov_deg.is_finite()) {
        return Err(invalid(format!(
            "the horizontal field of view must be in (0, 180) degrees (fov {fov_deg} along {} gives {x})",
            axis.as_str()
        )));
    }
    Ok(x)
}

/// The inverse of [`x_fov_deg`]: the `fov` (degrees) to write along `axis` so that Mitsuba
/// computes horizontal field of view `x_fov_deg`.
pub fn fov_along_axis_deg(x_fov_deg: f64, axis: FovAxis, aspect: f64) -> f64 {
    let tx = (0.5 * x_fov_deg.to_radians()).tan();
    match axis.resolve(aspect) {
        FovAxis::X => x_fov_deg,
        FovAxis::Y => (2.0 * (tx / aspect).atan()).to_degrees(),
        FovAxis::Diagonal => (2.0 * (tx * (1.0 + 1.0 / (aspect * aspect)).sqrt()).atan()).to_degrees(),
        FovAxis::Smaller | FovAxis::Larger => unreachable!("resolved above"),
    }
}

/// The film of a sensor: its resolution and crop window, and the element for every other
/// property (`temporal_bins`, `start_opl`, `rfilter`, …).
#[derive(Clone, Debug, PartialEq)]
pub struct Film {
    /// The plugin (`hdrfilm`, `transient_hdr_film`, …).
    pub kind: String,
    /// The full film size in pixels (`width`, `height`).
    pub width: u32,
    pub height: u32,
    /// The crop window (`crop_offset_x/y`, `crop_width/height`); the whole film when absent.
    pub crop_offset: (u32, u32),
    pub crop_size: (u32, u32),
    /// The `<film>` element, when the sensor has one.
    pub element: Option<Element>,
}

/// A Mitsuba sensor read into a [`Camera`], with what else a renderer may need.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensor {
    /// The camera: OpenGL-convention pose, intrinsics of the (cropped) image, clip range. Its
    /// name is the sensor's `id`, else `sensor_<index>`.
    pub camera: Camera,
    /// The plugin (`perspective`, `thinlens`).
    pub kind: String,
    /// Mitsuba's `to_world` exactly as composed (before normalisation).
    pub to_world: DMat4,
    /// Mitsuba's horizontal field of view in degrees (over the full film width).
    pub x_fov_deg: f64,
    pub film: Film,
    /// The `<sensor>` element (sampler, aperture, focus distance, …).
    pub element: Element,
}

impl Film {
    /// Reads the sensor's `<film>` child (Mitsuba's `hdrfilm` 768 × 576 when absent).
    pub fn from_sensor(sensor: &Element) -> Result<Film> {
        let (mut film, f) = Film::borrowed(sensor)?;
        film.element = f.cloned();
        Ok(film)
    }

    /// The film without a copy of its element, and the element itself.
    fn borrowed(sensor: &Element) -> Result<(Film, Option<&Element>)> {
        let Some(f) = sensor.child_tagged("film") else {
            let (w, h) = DEFAULT_FILM_SIZE;
            return Ok((
                Film {
                    kind: "hdrfilm".into(),
                    width: w,
                    height: h,
                    crop_offset: (0, 0),
                    crop_size: (w, h),
                    element: None,
                },
                None,
            ));
        };
        let dim = |name: &str, default: u32| -> Result<u32> {
            match f.integer(name)? {
                None => Ok(default),
                Some(v) if v >= 0 && v <= u32::MAX as i64 => Ok(v as u32),
                Some(v) => {
                    Err(f.property(name)?.map_or(f, |p| p).error(invalid(format!("film {name} {v} is out of range"))))
                }
            }
        };
        let width = dim("width", DEFAULT_FILM_SIZE.0)?;
        let height = dim("height", DEFAULT_FILM_SIZE.1)?;
        for (name, v) in [("width", width), ("height", height)] {
            crate::limits::IMAGE_SIDE
                .check(v as u64, format!("film {name}"))
                .map_err(|e| f.property(name).ok().flatten().map_or(f, |p| p).error(e.into()))?;
        }
        if width == 0 || height == 0 {
            return Err(f.error(invalid(format!("film size {width} × {height} must be at least 1 × 1"))));
        }
        let crop_offset = (dim("crop_offset_x", 0)?, dim("crop_offset_y", 0)?);
        let crop_size = (dim("crop_width", width)?, dim("crop_height", height)?);
        if crop_size.0 == 0
            || crop_size.1 == 0
            || crop_offset.0 as u64 + crop_size.0 as u64 > width as u64
            || crop_offset.1 as u64 + crop_size.1 as u64 > height as u64
        {
            return Err(f.error(invalid(format!(
                "crop window {}×{} at ({}, {}) does not fit the {width}×{height} film",
                crop_size.0, crop_size.1, crop_offset.0, crop_offset.1
            ))));
        }
        Ok((
            Film {
                kind: f.kind().unwrap_or("hdrfilm").to_string(),
                width,
                height,
                crop_offset,
                crop_size,
                element: None,
            },
            Some(f),
        ))
    }
}

impl Sensor {
    /// Reads one `<sensor>` element; `index` names it when it has no `id`.
    pub fn from_element(e: &Element, index: usize) -> Result<Sensor> {
        let mut s = Sensor::read_borrowed(e, index)?;
        s.film.element = e.child_tagged("film").cloned();
        s.element = e.clone();
        Ok(s)
    }

    /// Only the [`Camera`] of a `<sensor>` (no copies of its elements: the fast path of the
    /// pose formats).
    pub fn camera_from_element(e: &Element, index: usize) -> Result<Camera> {
        Sensor::read_borrowed(e, index).map(|s| s.camera)
    }

    /// Everything but the element copies (`element` is an empty placeholder until filled).
    fn read_borrowed(e: &Element, index: usize) -> Result<Sensor> {
        let name = e.id().map(str::to_string).unwrap_or_else(|| format!("sensor_{index}"));
        Sensor::read(e, &name).map_err(|err| e.error(err.for_camera(index, name.clone())))
    }

    fn read(e: &Element, name: &str) -> Result<Sensor> {
        let kind = e.kind().unwrap_or("").to_string();
        if kind != "perspective" && kind != "thinlens" {
            return Err(e.error(unsupported(format!(
                "sensor type \"{kind}\" is not a pinhole camera (perspective or thinlens)"
            ))));
        }
        let (film, _) = Film::borrowed(e)?;
        let aspect = film.width as f64 / film.height as f64;
        let x_fov_deg = match (e.property("fov")?, e.property("focal_length")?) {
            (Some(p), Some(_)) => {
                return Err(p.error(invalid(
                    "specify either a focal length ('focal_length') or a field of view ('fov'), not both",
                )))
            }
            (Some(p), None) => {
                let fov = e.float("fov")?.expect("present");
                let axis = match e.string("fov_axis")? {
                    None => FovAxis::X,
                    Some(s) => FovAxis::parse(s).ok_or_else(|| {
                        let at = e.property("fov_axis").ok().flatten().unwrap_or(e);
                        at.error(invalid(format!(
                            "unknown fov_axis \"{s}\": must be one of x, y, diagonal, smaller, larger"
                        )))
                    })?,
                };
                x_fov_deg(fov, axis, aspect).map_err(|err| p.error(err))?
            }
            (None, focal) => {
                let text = match focal {
                    None => "50mm".to_string(),
                    // Mitsuba reads it as a string ("50mm"); a <float> is accepted as millimetres.
                    Some(p) if p.tag == "float" => p.require_attr("value")?.to_string(),
                    Some(_) => e.string("focal_length")?.expect("present").to_string(),
                };
                let at = focal.unwrap_or(e);
                let mm = super::props::parse_f64(text.trim().trim_end_matches("mm"))
                    .ok()
                    .filter(|v| *v > 0.0)
                    .ok_or_else(|| {
                        at.error(invalid(format!(
                            "could not parse the focal length \"{text}\" (must be of the form <x>mm with x > 0)"
                        )))
                    })?;
                let fov = 2.0 * (full_frame_diagonal_mm() / (2.0 * mm)).atan().to_degrees();
                x_fov_deg(fov, FovAxis::Diagonal, aspect).map_err(|err| at.error(err))?
            }
        };
        let near_clip = e.float_or("near_clip", DEFAULT_NEAR_CLIP)?;
        let far_clip = e.float_or("far_clip", DEFAULT_FAR_CLIP)?;
        if !(near_clip > 0.0) {
            return Err(e.error(invalid(format!("near_clip {near_clip} must be greater than zero"))));
        }
        if !(near_clip < far_clip) {
            return Err(e.error(invalid(format!("near_clip {near_clip} must be smaller than far_clip {far_clip}"))));
        }
        let ppo_x = e.float_or("principal_point_offset_x", 0.0)?;
        let ppo_y = e.float_or("principal_point_offset_y", 0.0)?;
        let to_world = e.transform("to_world")?.unwrap_or(DMat4::IDENTITY);
        let world_from_camera = orthonormal_pose(&(to_world * MITSUBA_FROM_OPENGL_CAMERA)).map_err(|p| {
            let at = e.property("to_world").ok().flatten().unwrap_or(e);
            at.error(Error::new(
                if p == crate::camera::PoseProblem::NonFinite { ErrorKind::NonFinite } else { ErrorKind::Invalid },
                format!("to_world is not a camera pose: {p}"),
            ))
        })?;
        let (w, h) = (film.width as f64, film.height as f64);
        let fl = 0.5 * w / (0.5 * x_fov_deg.to_radians()).tan();
        let intrinsics = Intrinsics {
            width: film.crop_size.0,
            height: film.crop_size.1,
            fl_x: fl,
            fl_y: fl,
            cx: w * (0.5 - ppo_x) - film.crop_offset.0 as f64,
            cy: h * (0.5 - ppo_y) - film.crop_offset.1 as f64,
        };
        Ok(Sensor {
            camera: Camera { name: name.to_string(), world_from_camera, intrinsics, near_clip, far_clip },
            kind,
            to_world,
            x_fov_deg,
            film,
            element: Element {
                tag: String::new(),
                attributes: Vec::new(),
                children: Vec::new(),
                file: e.file.clone(),
                line: e.line,
                span: 0..0,
            },
        })
    }
}

/// Every `<sensor>` of a scene, in document order: the root's sensor children and those
/// nested in a `batch` sensor (whose own film and sampler they share in Mitsuba; here each is
/// read on its own).
pub fn sensors(doc: &Document) -> Result<Vec<Sensor>> {
    let mut out = Vec::new();
    for e in doc.root.children_tagged("sensor") {
        if e.kind() == Some("batch") {
            for inner in e.children_tagged("sensor") {
                out.push(Sensor::from_element(inner, out.len())?);
            }
        } else {
            out.push(Sensor::from_element(e, out.len())?);
        }
    }
    Ok(out)
}

/// The cameras of every `<sensor>` (as [`sensors`], without copying elements).
pub fn cameras(doc: &Document) -> Result<Vec<Camera>> {
    let mut out = Vec::new();
    for e in doc.root.children_tagged("sensor") {
        if e.kind() == Some("batch") {
            for inner in e.children_tagged("sensor") {
                out.push(Sensor::camera_from_element(inner, out.len())?);
            }
        } else {
            out.push(Sensor::camera_from_element(e, out.len())?);
        }
    }
    Ok(out)
}

/// Reads every sensor of the Mitsuba scene at `path` (see [`super::xml::parse_file`] for
/// `overrides`).
pub fn read_sensors(path: &std::path::Path, overrides: &[(String, String)]) -> Result<Vec<Sensor>> {
    sensors(&super::xml::parse_file(path, overrides)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mitsuba::xml::parse_str;
    use glam::DVec3;
    use std::path::Path;

    fn one(body: &str) -> Result<Sensor> {
        let text = format!("<scene version=\"3.0.0\">\n<sensor type=\"perspective\">\n{body}\n</sensor>\n</scene>");
        let doc = parse_str(&text, Path::new("s.xml"), &[])?;
        sensors(&doc).map(|mut v| v.remove(0))
    }

    #[test]
    fn plane_fixture_sensor() {
        let doc = crate::mitsuba::xml::parse_file(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/mitsuba/plane/plane.xml"),
            &[],
        )
        .unwrap();
        let s = sensors(&doc).unwrap();
        assert_eq!(s.len(), 1);
        let c = &s[0].camera;
        assert_eq!((c.intrinsics.width, c.intrinsics.height), (32, 32));
        // Looking from (0,0,2) at the origin: OpenGL forward is −z, up +y, right +x.
        assert!((c.forward() - DVec3::NEG_Z).length() < 1e-15);
        assert!((c.world_from_camera.x_axis.truncate() - DVec3::X).length() < 1e-15);
        assert!((c.intrinsics.fov_x_rad() - 40f64.to_radians()).abs() < 1e-14);
        assert_eq!((c.near_clip, c.far_clip), (1e-4, 100.0));
        assert_eq!(s[0].film.kind, "transient_hdr_film");
        assert_eq!(s[0].film.element.as_ref().unwrap().integer("temporal_bins").unwrap(), Some(300));
    }

    #[test]
    fn fov_axes_follow_parse_fov() {
        let film = "<film type=\"hdrfilm\"><integer name=\"width\" value=\"200\"/><integer name=\"height\" \
            value=\"100\"/></film>";
        let fl = |axis: &str, fov: f64| {
            one(&format!("<float name=\"fov\" value=\"{fov}\"/><string name=\"fov_axis\" value=\"{axis}\"/>{film}"))
                .unwrap()
                .camera
                .intrinsics
                .fl_x
        };
        // y: tan(vfov/2) = (H/2)/fl  ⇒ fl = 50 / tan(fov/2).
        let t = (30f64.to_radians()).tan();
        assert!((fl("y", 60.0) - 50.0 / t).abs() < 1e-10);
        assert!((fl("x", 60.0) - 100.0 / t).abs() < 1e-10);
        assert!((fl("smaller", 60.0) - fl("y", 60.0)).abs() < 1e-10);
        assert!((fl("LARGER", 60.0) - fl("x", 60.0)).abs() < 1e-10);
        // diagonal: half-diagonal in pixels = √(100² + 50²).
        assert!((fl("diagonal", 60.0) - (100f64 * 100.0 + 50.0 * 50.0).sqrt() / t).abs() < 1e-9);
        let err = one(&format!("<float name=\"fov\" value=\"40\"/>\n<string name=\"fov_axis\" value=\"w\"/>{film}"))
            .unwrap_err();
        assert!(err.to_string().starts_with("s.xml:4: camera 0 \"sensor_0\": unknown fov_axis \"w\""), "{err}");
    }

    #[test]
    fn focal_length_is_35mm_equivalent_on_the_diagonal() {
        // 50 mm on a 36×24 film: half-diagonal 21.63 mm; the film diagonal in pixels maps to it.
        let s = one("<string name=\"focal_length\" value=\"50mm\"/><film type=\"hdrfilm\"><integer name=\"width\" \
            value=\"300\"/><integer name=\"height\" value=\"200\"/></film>")
        .unwrap();
        let want = (150f64.hypot(100.0)) / (full_frame_diagonal_mm() / 2.0 / 50.0);
        assert!((s.camera.intrinsics.fl_x - want).abs() < 1e-9 * want);
        // The default (no fov, no focal_length) is 50mm too.
        let d = one("<film type=\"hdrfilm\"><integer name=\"width\" value=\"300\"/><integer name=\"height\" \
            value=\"200\"/></film>")
        .unwrap();
        assert!((d.camera.intrinsics.fl_x - want).abs() < 1e-9 * want);
    }

    #[test]
    fn principal_point_offset_and_crop() {
        let s = one("<float name=\"fov\" value=\"90\"/><float name=\"principal_point_offset_x\" value=\"0.1\"/>\
             <float name=\"principal_point_offset_y\" value=\"-0.2\"/>\
             <film type=\"hdrfilm\"><integer name=\"width\" value=\"100\"/><integer name=\"height\" value=\"50\"/>\
             <integer name=\"crop_offset_x\" value=\"10\"/><integer name=\"crop_width\" value=\"20\"/></film>")
        .unwrap();
        let k = s.camera.intrinsics;
        assert_eq!((k.width, k.height), (20, 50));
        assert!((k.cx - (100.0 * 0.4 - 10.0)).abs() < 1e-12);
        assert!((k.cy - 50.0 * 0.7).abs() < 1e-12);
        assert!((k.fl_x - 50.0).abs() < 1e-12);
    }

    #[test]
    fn bad_sensors_are_named() {
        let e = one("<float name=\"fov\" value=\"40\"/><string name=\"focal_length\" value=\"50mm\"/>").unwrap_err();
        assert!(e.to_string().contains("not both"), "{e}");
        let e = one("<float name=\"fov\" value=\"180\"/>").unwrap_err();
        assert!(e.to_string().contains("(0, 180)"), "{e}");
        let e = one("<float name=\"near_clip\" value=\"0\"/>").unwrap_err();
        assert!(e.to_string().contains("near_clip"), "{e}");
        let e =
            one("<transform name=\"to_world\">\n<lookat origin=\"0,0,0\" target=\"0,1,0\" up=\"0,1,0\"/></transform>")
                .unwrap_err();
        assert_eq!(e.line(), Some(4), "{e}");
    }
}

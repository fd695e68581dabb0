//! `transforms.json` as NeRF-synthetic, instant-ngp and nerfstudio load it.
//!
//! All three store `transform_matrix` = camera-to-world, row-major, OpenGL camera (looks −Z,
//! +Y up, +X right) — the same matrix as Blender's `matrix_world` and our
//! [`Camera::world_from_camera`]. They differ in the intrinsics:
//! - NeRF-synthetic: `camera_angle_x` only (square pixels, centred principal point, one camera
//!   for all frames; the image size comes from the images: the reader takes it from the caller
//!   or from the first frame's PNG header). Frames have `file_path` (no extension), `rotation`.
//! - instant-ngp: `fl_x, fl_y, cx, cy, w, h`, `camera_angle_x/y`, `aabb_scale` at the top; a
//!   frame may carry its own `fl_x … h`, which instant-ngp reads per frame.
//! - nerfstudio: `camera_model` (`OPENCV` written; `PINHOLE`/`OPENCV` read without distortion),
//!   `fl_x, fl_y, cx, cy, w, h`, frames with `file_path` (with extension); per-frame intrinsics
//!   override the top-level ones.
//!
//! Writers put the intrinsics shared by every camera at the top and per frame only those that
//! differ. Frame names derive from camera names; reading takes the camera name from the
//! `file_path` stem. Clip ranges are not stored (read back as 0.1 … 1000, Blender's defaults).

use std::path::Path;

use serde_json::{json, Map, Value};

use crate::blender::{matrix, matrix_json, pose_error};
use crate::camera::{orthonormal_pose, Camera, Intrinsics};
use crate::error::{invalid, missing, unsupported, Error, ErrorKind, Result};

/// Which tool's flavour of transforms.json.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flavor {
    NerfSynthetic,
    InstantNgp,
    Nerfstudio,
}

/// Clip range given to cameras read from transforms.json (which has none).
pub const DEFAULT_CLIP: (f64, f64) = (0.1, 1000.0);

/// A file-name-safe frame name from a camera name.
pub fn frame_name(camera: &str) -> String {
    let s: String =
        camera.chars().map(|c| if c.is_alphanumeric() || c == '_' || c == '-' || c == '.' { c } else { '_' }).collect();
    if s.is_empty() {
        "frame".into()
    } else {
        s
    }
}

/// The `file_path` of a frame: `./{folder}/{name}` (NeRF-synthetic, no extension), with
/// `.png` for instant-ngp and nerfstudio.
pub fn file_path(flavor: Flavor, folder: &str, camera: &str) -> String {
    let name = frame_name(camera);
    match flavor {
        Flavor::NerfSynthetic => format!("./{folder}/{name}"),
        Flavor::InstantNgp => format!("./{folder}/{name}.png"),
        Flavor::Nerfstudio => format!("{folder}/{name}.png"),
    }
}

fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-300)
}

fn intrinsics_equal(a: &Intrinsics, b: &Intrinsics) -> bool {
    a.width == b.width
        && a.height == b.height
        && same(a.fl_x, b.fl_x)
        && same(a.fl_y, b.fl_y)
        && same(a.cx, b.cx)
        && same(a.cy, b.cy)
}

fn intrinsics_json(k: &Intrinsics, out: &mut Map<String, Value>) {
    out.insert("fl_x".into(), json!(k.fl_x));
    out.insert("fl_y".into(), json!(k.fl_y));
    out.insert("cx".into(), json!(k.cx));
    out.insert("cy".into(), json!(k.cy));
    out.insert("w".into(), json!(k.width));
    out.insert("h".into(), json!(k.height));
}

/// The transforms.json of `cameras` in `flavor`, frames' images in `folder`.
pub fn to_json(flavor: Flavor, cameras: &[Camera], folder: &str) -> Result<Value> {
    let first = cameras.first().map(|c| c.intrinsics);
    let mut root = Map::new();
    if let Some(k) = first {
        match flavor {
            Flavor::NerfSynthetic => {
                for (i, c) in cameras.iter().enumerate() {
                    let ck = &c.intrinsics;
                    let fail = |what: &str| {
                        Err(unsupported(format!(
                        "NeRF-synthetic stores one camera_angle_x for all frames (square pixels, centred principal point); {what} — write instant-ngp or nerfstudio, which keep per-frame intrinsics"
                    )).for_camera(i, c.name.clone()))
                    };
                    if !same(ck.fl_x, ck.fl_y) {
                        return fail("this camera has fl_x ≠ fl_y");
                    }
                    if !same(ck.cx, 0.5 * ck.width as f64) || !same(ck.cy, 0.5 * ck.height as f64) {
                        return fail("this camera's principal point is off-centre");
                    }
                    if !intrinsics_equal(ck, &k) {
                        return fail("this camera's intrinsics differ from the first camera's");
                    }
                }
                root.insert("camera_angle_x".into(), json!(k.fov_x_rad()));
            }
            Flavor::InstantNgp => {
                root.insert("camera_angle_x".into(), json!(k.fov_x_rad()));
                root.insert("camera_angle_y".into(), json!(k.fov_y_rad()));
                intrinsics_json(&k, &mut root);
                // Object-centric scenes (the paper's) fit instant-ngp's unit cube after its
                // default scale; 1 keeps the occupancy grid dense around them.
                root.insert("aabb_scale".into(), json!(1));
            }
            Flavor::Nerfstudio => {
                root.insert("camera_model".into(), json!("OPENCV"));
                intrinsics_json(&k, &mut root);
            }
        }
    }
    let frames: Vec<Value> = cameras
        .iter()
        .map(|c| {
            let mut f = Map::new();
            f.insert("file_path".into(), json!(file_path(flavor, folder, &c.name)));
            if flavor == Flavor::NerfSynthetic {
                f.insert("rotation".into(), json!(0.0));
            }
            f.insert("transform_matrix".into(), matrix_json(&c.world_from_camera));
            if flavor != Flavor::NerfSynthetic && !intrinsics_equal(&c.intrinsics, first.as_ref().expect("non-empty")) {
                intrinsics_json(&c.intrinsics, &mut f);
            }
            Value::Object(f)
        })
        .collect();
    root.insert("frames".into(), Value::Array(frames));
    Ok(Value::Object(root))
}

/// Reads a transforms.json of any flavour. `image_size` is needed for NeRF-synthetic files,
/// which do not store it; without it the first frame's PNG is looked at.
pub fn read(path: &Path, image_size: Option<(u32, u32)>) -> Result<Vec<Camera>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e, "reading transforms.json"))?;
    let base = path.parent().unwrap_or(Path::new("."));
    parse(&text, base, image_size).map_err(|e| e.in_file(path))
}

/// Parses transforms.json text; `base` resolves frame images (for their size).
pub fn parse(text: &str, base: &Path, image_size: Option<(u32, u32)>) -> Result<Vec<Camera>> {
    let v: Value = serde_json::from_str(text)
        .map_err(|e| Error::new(ErrorKind::Syntax, format!("malformed JSON: {e}")).at_line(e.line()))?;
    let frames = v
        .get("frames")
        .and_then(Value::as_array)
        .ok_or_else(|| missing("no \"frames\" array (not a transforms.json?)"))?;
    crate::limits::CAMERAS.check(frames.len() as u64, "\"frames\"")?;
    let mut cameras = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let path = f.get("file_path").and_then(Value::as_str).unwrap_or("");
        let name = Path::new(path)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| format!("frame_{i}"));
        let cam = frame(&v, f, &name, base, path, image_size).map_err(|e| e.for_camera(i, name.clone()))?;
        cameras.push(cam);
    }
    Ok(cameras)
}

/// A frame's number `key`, the frame's own value over the top level's (instant-ngp and
/// nerfstudio both do this): None when neither has it; an error when it is present but not a
/// finite number. The one rule for every reader of transforms.json (the NeRF dataset too).
pub fn frame_number(root: &Value, frame: &Value, key: &str) -> Result<Option<f64>> {
    match frame.get(key).or_else(|| root.get(key)) {
        None => Ok(None),
        Some(x) => {
            let n = x.as_f64().ok_or_else(|| invalid(format!("\"{key}\" must be a number, found {x}")))?;
            if !n.is_finite() {
                return Err(Error::new(ErrorKind::NonFinite, format!("\"{key}\" is not finite")));
            }
            Ok(Some(n))
        }
    }
}

/// A frame's pixel count `key` (`w`, `h`; see [`frame_number`]): a whole number from 1 to the
/// image side limit ([`crate::limits::IMAGE_SIDE`]).
pub fn frame_pixels(root: &Value, frame: &Value, key: &str) -> Result<Option<u32>> {
    match frame_number(root, frame, key)? {
        None => Ok(None),
        Some(n) if n >= 1.0 && n.fract() == 0.0 => {
            let n = crate::limits::IMAGE_SIDE.check_f64(n, format!("\"{key}\""))?;
            Ok(Some(n.min(u32::MAX as u64) as u32))
        }
        Some(n) => Err(invalid(format!("\"{key}\" must be a positive whole number of pixels, found {n}"))),
    }
}

/// A frame's `transform_matrix` (row-major camera-to-world) as a rigid pose: non-finite,
/// projective, singular and mirrored matrices are errors; scale and shear are removed as
/// [`orthonormal_pose`] documents.
pub fn frame_pose(frame: &Value) -> Result<glam::DMat4> {
    let m = frame.get("transform_matrix").ok_or_else(|| missing("missing field \"transform_matrix\""))?;
    let m = matrix(m).map_err(|e| Error::new(e.kind(), format!("transform_matrix: {}", e.message())))?;
    orthonormal_pose(&m).map_err(pose_error)
}

fn frame(
    root: &Value,
    f: &Value,
    name: &str,
    base: &Path,
    path: &str,
    image_size: Option<(u32, u32)>,
) -> Result<Camera> {
    let world_from_camera = frame_pose(f)?;
    let get = |k: &str| frame_number(root, f, k);
    let dim = |k: &str| frame_pixels(root, f, k);
    let (width, height) = match (dim("w")?, dim("h")?) {
        (Some(w), Some(h)) => (w, h),
        _ => match image_size {
            Some(s) => s,
            None => png_size(base, path)?,
        },
    };
    let (wf, hf) = (width as f64, height as f64);
    let fl_x = match (get("fl_x")?, get("camera_angle_x")?) {
        (Some(fl), _) => fl,
        (None, Some(a)) => 0.5 * wf / (0.5 * a).tan(),
        (None, None) => return Err(missing("missing field \"fl_x\" or \"camera_angle_x\"")),
    };
    let fl_y = match (get("fl_y")?, get("camera_angle_y")?) {
        (Some(fl), _) => fl,
        (None, Some(a)) => 0.5 * hf / (0.5 * a).tan(),
        (None, None) => fl_x,
    };
    if !(fl_x > 0.0 && fl_y > 0.0) {
        return Err(invalid(format!("focal lengths must be positive (fl_x {fl_x}, fl_y {fl_y})")));
    }
    let cx = get("cx")?.unwrap_or(0.5 * wf);
    let cy = get("cy")?.unwrap_or(0.5 * hf);
    Ok(Camera {
        name: name.to_string(),
        world_from_camera,
        intrinsics: Intrinsics { width, height, fl_x, fl_y, cx, cy },
        near_clip: DEFAULT_CLIP.0,
        far_clip: DEFAULT_CLIP.1,
    })
}

/// The size of the frame's PNG (`file_path`, `.png` added when it has no extension), from its
/// IHDR chunk.
fn png_size(base: &Path, file_path: &str) -> Result<(u32, u32)> {
    let mut p = base.join(file_path);
    if p.extension().is_none() {
        p.set_extension("png");
    }
    let no_size = |why: String| missing(format!("the file has no image size (w, h) and {why}; pass --width/--height"));
    let bytes = std::fs::read(&p).map_err(|e| no_size(format!("its image {} cannot be read ({e})", p.display())))?;
    // PNG: 8-byte signature, then the IHDR chunk: length(4) "IHDR"(4) width(4) height(4), big-endian.
    if bytes.len() < 24 || &bytes[..8] != b"\x89PNG\r\n\x1a\n" || &bytes[12..16] != b"IHDR" {
        return Err(no_size(format!("{} is not a PNG", p.display())));
    }
    let w = u32::from_be_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let h = u32::from_be_bytes(bytes[20..24].try_into().expect("4 bytes"));
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixture_dataset_reads_its_png_size() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/nerf/suzanne");
        let cams = read(&dir.join("transforms_train.json"), None).unwrap();
        assert_eq!(cams.len(), 100);
        assert_eq!((cams[0].intrinsics.width, cams[0].intrinsics.height), (100, 100));
        assert_eq!(cams[0].name, "r_0");
        // camera_angle_x is exact for these square images.
        assert!((cams[0].intrinsics.fov_x_rad() - 0.8575560450553894).abs() < 1e-15);
    }

    #[test]
    fn per_frame_intrinsics_only_where_they_differ() {
        let k = Intrinsics { width: 10, height: 8, fl_x: 9.0, fl_y: 9.0, cx: 5.0, cy: 4.0 };
        let mut cams = vec![
            Camera {
                name: "a".into(),
                world_from_camera: glam::DMat4::IDENTITY,
                intrinsics: k,
                near_clip: 0.1,
                far_clip: 1000.0,
            },
            Camera {
                name: "b c".into(),
                world_from_camera: glam::DMat4::IDENTITY,
                intrinsics: k,
                near_clip: 0.1,
                far_clip: 1000.0,
            },
        ];
        cams[1].intrinsics.cx = 4.0;
        let v = to_json(Flavor::Nerfstudio, &cams, "images").unwrap();
        assert!(v["frames"][0].get("cx").is_none());
        assert_eq!(v["frames"][1]["cx"], json!(4.0));
        assert_eq!(v["frames"][1]["file_path"], json!("images/b_c.png"));
        let back = parse(&v.to_string(), Path::new("."), None).unwrap();
        assert_eq!(back[1].intrinsics, cams[1].intrinsics);
        let e = to_json(Flavor::NerfSynthetic, &cams, "train").unwrap_err();
        assert!(e.to_string().contains("camera 1 \"b c\""), "{e}");
    }
}

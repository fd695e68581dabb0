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
//! - nerfstudio (1.1.5's `nerfstudio-data` parser, `nerfstudio_dataparser.py`): one
//!   `transforms.json` in the dataset folder (`ns-train nerfacto --data DIR` opens
//!   `DIR/transforms.json`), `camera_model` (`OPENCV` written; `PINHOLE`/`OPENCV` read without
//!   distortion), `fl_x, fl_y, cx, cy, w, h`, frames with `file_path` relative to the folder
//!   (with extension). A top-level intrinsic applies to every frame and the frames' own values
//!   of it are ignored, so the writer puts one at the top only when every camera shares it.
//!   `applied_transform` (world of the saved poses from the original world) is the identity:
//!   the poses are the scene's own. The split is given by `train_filenames`, `val_filenames`
//!   and `test_filenames` ([`nerfstudio_with_splits`]); without them nerfstudio splits 90/10
//!   itself.
//!
//! Writers put the intrinsics shared by every camera at the top and per frame only those that
//! differ (nerfstudio: all of them per frame when any differs). Frame names derive from camera
//! names; reading takes the camera name from the `file_path` stem. Clip ranges are not stored
//! (read back as 0.1 … 1000, Blender's defaults).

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
    let all_share = first.is_some_and(|k| cameras.iter().all(|c| intrinsics_equal(&c.intrinsics, &k)));
    let mut root = Map::new();
    if let Some(k) = first {
        match flavor {
            Flavor::NerfSynthetic => {
                for (i, c) in cameras.iter().enumerate() {
                    let ck = &c.intrinsics;
                    let fail = |what: &str| {
                        Err(unsupported(format!(
                        "NeRF-synthetic stores one camera_angle_x for all frames (square pixels, centred principal \
                            point); {what} — write instant-ngp or nerfstudio, which keep per-frame intrinsics"
                    ))
                        .for_camera(i, c.name.clone()))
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
                if all_share {
                    intrinsics_json(&k, &mut root);
                }
                root.insert(
                    "applied_transform".into(),
                    json!([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]),
                );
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
            let own = match flavor {
                Flavor::NerfSynthetic => false,
                // instant-ngp lets a frame's values override the top-level ones.
                Flavor::InstantNgp => !intrinsics_equal(&c.intrinsics, first.as_ref().expect("non-empty")),
                Flavor::Nerfstudio => !all_share,
            };
            if own {
                intrinsics_json(&c.intrinsics, &mut f);
            }
            Value::Object(f)
        })
        .collect();
    root.insert("frames".into(), Value::Array(frames));
    Ok(Value::Object(root))
}

/// One nerfstudio `transforms.json` holding both splits, so that nerfstudio trains and
/// evaluates on exactly ours: `train` cameras' images in `train/`, `test` cameras' in `test/`,
/// and `train_filenames`, `val_filenames` and `test_filenames` listing them by the frames'
/// `file_path` (nerfstudio resolves both against the folder and matches them as paths). Its
/// evaluation split is `val` during training and `test` in `ns-eval`: both are our test views.
pub fn nerfstudio_with_splits(train: &[Camera], test: &[Camera]) -> Result<Value> {
    if train.is_empty() || test.is_empty() {
        return Err(invalid(format!(
            "a nerfstudio split needs training and test views (got {} and {}); nerfstudio stops without either",
            train.len(),
            test.len()
        )));
    }
    let all: Vec<Camera> = train.iter().chain(test).cloned().collect();
    let mut root = to_json(Flavor::Nerfstudio, &all, "train")?;
    let paths: Vec<String> = train
        .iter()
        .map(|c| file_path(Flavor::Nerfstudio, "train", &c.name))
        .chain(test.iter().map(|c| file_path(Flavor::Nerfstudio, "test", &c.name)))
        .collect();
    let mut seen = std::collections::HashSet::new();
    for (i, (frame, path)) in root["frames"].as_array_mut().expect("frames").iter_mut().zip(&paths).enumerate() {
        if !seen.insert(path.clone()) {
            return Err(invalid(format!(
                "two cameras have the same image {path}; nerfstudio's split would be ambiguous"
            ))
            .for_camera(i, all[i].name.clone()));
        }
        frame["file_path"] = json!(path);
    }
    let (train_paths, test_paths) = paths.split_at(train.len());
    root["train_filenames"] = json!(train_paths);
    root["val_filenames"] = json!(test_paths);
    root["test_filenames"] = json!(test_paths);
    Ok(root)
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

/// A frame's number `key` (instant-ngp: the frame's own value over the top level's; nerfstudio: the top
/// level's over the frame's): None when neither has it; an error when it is present but not a
/// finite number. The one rule for every reader of transforms.json (the NeRF dataset too).
pub fn frame_number(root: &Value, frame: &Value, key: &str) -> Result<Option<f64>> {
    // instant-ngp lets a frame's value override the top-level one; nerfstudio (a file with a
    // `camera_model`) takes a top-level value for every frame and ignores the frame's.
    let nerfstudio = root.get("camera_model").is_some();
    let value =
        if nerfstudio { root.get(key).or_else(|| frame.get(key)) } else { frame.get(key).or_else(|| root.get(key)) };
    match value {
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
        // Intrinsics that differ go to every frame and none to the top, where nerfstudio would
        // apply them to all frames.
        assert!(v.get("cx").is_none() && v.get("fl_x").is_none());
        assert_eq!(v["frames"][0]["cx"], json!(k.cx));
        assert_eq!(v["frames"][1]["cx"], json!(4.0));
        assert_eq!(v["frames"][1]["file_path"], json!("images/b_c.png"));
        let back = parse(&v.to_string(), Path::new("."), None).unwrap();
        assert_eq!(back[1].intrinsics, cams[1].intrinsics);
        let e = to_json(Flavor::NerfSynthetic, &cams, "train").unwrap_err();
        assert!(e.to_string().contains("camera 1 \"b c\""), "{e}");
    }

    #[test]
    fn nerfstudio_splits_list_the_frames_file_paths() {
        let k = Intrinsics { width: 8, height: 6, fl_x: 7.0, fl_y: 7.0, cx: 4.0, cy: 3.0 };
        let cam = |name: &str| Camera {
            name: name.into(),
            world_from_camera: glam::DMat4::IDENTITY,
            intrinsics: k,
            near_clip: 0.1,
            far_clip: 1000.0,
        };
        let v = nerfstudio_with_splits(&[cam("v0"), cam("v2")], &[cam("v1")]).unwrap();
        let paths: Vec<&str> =
            v["frames"].as_array().unwrap().iter().map(|f| f["file_path"].as_str().unwrap()).collect();
        assert_eq!(paths, ["train/v0.png", "train/v2.png", "test/v1.png"]);
        assert_eq!(v["train_filenames"], json!(["train/v0.png", "train/v2.png"]));
        assert_eq!(v["val_filenames"], json!(["test/v1.png"]));
        assert_eq!(v["test_filenames"], v["val_filenames"]);
        assert_eq!(v["fl_x"], json!(7.0), "shared intrinsics at the top");
        assert!(nerfstudio_with_splits(&[cam("v0")], &[]).is_err());
        assert!(nerfstudio_with_splits(&[cam("v0")], &[cam("v0")]).is_ok(), "different folders");
        assert!(nerfstudio_with_splits(&[cam("v0"), cam("v0")], &[cam("v1")]).is_err());
    }

    /// A top-level intrinsic wins over a frame's in a nerfstudio file, as nerfstudio reads it,
    /// and loses in an instant-ngp one.
    #[test]
    fn top_level_intrinsics_rule_per_flavour() {
        let frame =
            r#"{"file_path": "a.png", "fl_x": 9, "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#;
        let text = |model: &str| format!(r#"{{{model} "fl_x": 5, "w": 8, "h": 6, "frames": [{frame}]}}"#);
        let ns = parse(&text(r#""camera_model": "OPENCV","#), Path::new("."), None).unwrap();
        assert_eq!(ns[0].intrinsics.fl_x, 5.0);
        let ngp = parse(&text(""), Path::new("."), None).unwrap();
        assert_eq!(ngp[0].intrinsics.fl_x, 9.0);
    }
}

//! Loading a NeRF-synthetic style dataset: a transforms json and its images, and the HDR
//! normalisation that puts every dataset on the [0, 1] scale the field is trained and measured on.
//!
//! The json: `camera_angle_x` (horizontal field of view, radians) or `fl_x`/`fl_y`
//! (+ optional `cx`, `cy`, `w`, `h`), top level or per frame; `frames[]` with `file_path`
//! (relative to the json's folder; with an extension `.png`/`.exr` it is used as is, without one
//! `.png` is appended — the NeRF-synthetic layout — falling back to `.exr` when no PNG exists)
//! and `transform_matrix` (camera-to-world, OpenGL convention, see `converters::camera`).
//! Numbers, image sizes and matrices follow the converters crate's rules for transforms.json
//! (`converters::nerf::frame_number`, `frame_pixels`, `frame_pose`): a key that is present but
//! not a finite number is an error, sizes are whole pixels within the size policy, and mirrored
//! matrices are rejected while scale and shear are removed the one documented way.
//! Optional top-level keys read here: `white_level` (see below) and `aabb`
//! (`[[xmin, ymin, zmin], [xmax, ymax, zmax]]`, the scene box; the cube around it is used).
//!
//! Normalisation: every pixel is divided by the dataset's white level W and the training target
//! is clipped to [0, 1]; metrics compare the normalised, clipped images (DESIGN.md). W is
//! - for PNG images, 1 (their code values are already display-referred [0, 1]);
//! - for EXR images, the json's `"white_level"` when present, else the 0.999 quantile of all
//!   training pixel values (`io::quantile`: robust to fireflies, and for black-background
//!   renders it lands on the object); 1 when that is not positive (an all-black dataset).
//!
//! Evaluation reuses the white level the model was trained with, so that held-out views are
//! measured on the training scale. RGBA images are composited onto the background colour
//! (PNG alpha is straight, EXR alpha premultiplied); grey images become R = G = B.

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde_json::Value;

use crate::converters::{nerf, Camera, Intrinsics};
use crate::io;

/// The quantile of training values that sets an EXR dataset's white level.
pub const WHITE_QUANTILE: f64 = 0.999;

/// One view: its camera and, once loaded, its normalised (unclipped) RGB pixels.
#[derive(Clone, Debug)]
pub struct View {
    /// The image's file stem (`r_0`), used to name outputs.
    pub name: String,
    pub image_path: PathBuf,
    pub camera: Camera,
    /// Row-major RGB, divided by the white level.
    pub pixels: Vec<[f32; 3]>,
}

#[derive(Clone, Debug)]
pub struct Dataset {
    pub json_path: PathBuf,
    pub views: Vec<View>,
    pub white_level: f32,
    /// Where the white level came from ("png", "json", "quantile", "model", "default").
    pub white_level_source: String,
    /// Whether the images are linear HDR (EXR).
    pub hdr: bool,
    /// The `aabb` key, if present.
    pub aabb: Option<([f64; 3], [f64; 3])>,
}

/// A frame of a transforms json: its name, its image's path and its camera.
pub type FrameCamera = (String, PathBuf, Camera);

/// Poses and intrinsics of a transforms json, without images (for `render-nerf`), and the
/// json itself.
pub fn read_cameras(json_path: &Path) -> Result<(Vec<FrameCamera>, Value)> {
    let text = std::fs::read_to_string(json_path).with_context(|| format!("reading {}", json_path.display()))?;
    let root: Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {} as JSON", json_path.display()))?;
    let frames = root
        .get("frames")
        .and_then(Value::as_array)
        .with_context(|| format!("{}: expected a \"frames\" array", json_path.display()))?;
    ensure!(!frames.is_empty(), "{}: \"frames\" is empty", json_path.display());
    let dir = json_path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let at = || format!("{}: frame {i}", json_path.display());
        let file = frame
            .get("file_path")
            .and_then(Value::as_str)
            .with_context(|| format!("{}: expected a \"file_path\" string", at()))?;
        let matrix = nerf::frame_pose(frame).with_context(at)?;
        let image_path = resolve_image(dir, file);
        let name = Path::new(file)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| format!("view_{i}"));
        let size = match (nerf::frame_pixels(&root, frame, "w"), nerf::frame_pixels(&root, frame, "h")) {
            (Ok(Some(w)), Ok(Some(h))) => Some((w, h)),
            (Err(e), _) | (_, Err(e)) => return Err(anyhow::Error::new(e).context(at())),
            _ => None,
        };
        let camera = Camera {
            name: name.clone(),
            world_from_camera: matrix,
            intrinsics: Intrinsics {
                width: size.map_or(0, |s| s.0),
                height: size.map_or(0, |s| s.1),
                fl_x: 0.0,
                fl_y: 0.0,
                cx: 0.0,
                cy: 0.0,
            },
            near_clip: 0.0,
            far_clip: f64::INFINITY,
        };
        out.push((name, image_path, camera));
    }
    Ok((out, root))
}

/// Sets a camera's intrinsics for an image of `width × height` from the json (frame keys
/// override top-level keys).
fn intrinsics(frame: &Value, root: &Value, width: u32, height: u32, at: &str) -> Result<Intrinsics> {
    let (w, h) = (width as f64, height as f64);
    let number = |key: &str| nerf::frame_number(root, frame, key).with_context(|| at.to_string());
    if let Some(fl_x) = number("fl_x")? {
        let fl_y = number("fl_y")?.unwrap_or(fl_x);
        let cx = number("cx")?.unwrap_or(0.5 * w);
        let cy = number("cy")?.unwrap_or(0.5 * h);
        ensure!(fl_x > 0.0 && fl_y > 0.0, "{at}: focal lengths must be positive, got {fl_x}, {fl_y}");
        return Ok(Intrinsics { width, height, fl_x, fl_y, cx, cy });
    }
    let angle = number("camera_angle_x")?.with_context(|| format!("{at}: expected \"camera_angle_x\" or \"fl_x\""))?;
    ensure!(angle > 0.0 && angle < std::f64::consts::PI, "{at}: camera_angle_x must be in (0, π), got {angle}");
    Ok(Intrinsics::from_fov_x(width, height, angle))
}

/// `file_path` with `.png` appended when it has no extension, or `.exr` when only that exists.
fn resolve_image(dir: &Path, file: &str) -> PathBuf {
    let base = dir.join(file);
    match io::extension(&base).as_str() {
        "png" | "exr" => base,
        _ => {
            let png = PathBuf::from(format!("{}.png", base.display()));
            let exr = PathBuf::from(format!("{}.exr", base.display()));
            if !png.exists() && exr.exists() {
                exr
            } else {
                png
            }
        }
    }
}

/// Loads a dataset. `white_level`: the model's, for evaluation; None to derive it (training).
pub fn load(json_path: &Path, background: [f32; 3], white_level: Option<f32>) -> Result<Dataset> {
    let (cams, root) = read_cameras(json_path)?;
    let frames = root["frames"].as_array().unwrap();
    let mut raw = Vec::with_capacity(cams.len());
    let mut kinds = Vec::new();
    for (i, (name, path, mut camera)) in cams.into_iter().enumerate() {
        let at = format!("{}: frame {i} ({})", json_path.display(), path.display());
        ensure!(path.exists(), "{at}: image not found");
        let image = io::read_image(&path).with_context(|| at.clone())?;
        let hdr = io::extension(&path) == "exr";
        kinds.push(hdr);
        if let Some(bad) = image.data.iter().position(|v| !v.is_finite()) {
            let px = bad / image.channels;
            bail!("{at}: pixel (row {}, col {}) is not finite", px / image.width, px % image.width);
        }
        camera.intrinsics = intrinsics(&frames[i], &root, image.width as u32, image.height as u32, &at)?;
        let pixels: Vec<[f32; 3]> = image
            .data
            .chunks_exact(image.channels)
            .map(|p| match image.channels {
                1 => [p[0]; 3],
                3 => [p[0], p[1], p[2]],
                _ => {
                    let a = p[3].clamp(0.0, 1.0);
                    // Straight alpha for PNG, premultiplied for EXR.
                    let f = if hdr { 1.0 } else { a };
                    std::array::from_fn(|c| p[c] * f + background[c] * (1.0 - a))
                }
            })
            .collect();
        raw.push(View { name, image_path: path, camera, pixels });
    }
    let hdr = kinds[0];
    ensure!(kinds.iter().all(|&k| k == hdr), "{}: mixes PNG and EXR images; use one kind", json_path.display());
    let (white, source) = match white_level {
        Some(w) => (w, "model".to_string()),
        None if !hdr => (1.0, "png".to_string()),
        None => match nerf::frame_number(&root, &Value::Null, "white_level")
            .with_context(|| json_path.display().to_string())?
        {
            Some(w) => {
                ensure!(w.is_finite() && w > 0.0, "{}: \"white_level\" must be positive, got {w}", json_path.display());
                (w as f32, "json".to_string())
            }
            None => {
                let values: Vec<f32> = raw.iter().flat_map(|v| v.pixels.iter().flatten().copied()).collect();
                let q = io::quantile(&values, WHITE_QUANTILE);
                if q > 0.0 {
                    (q, "quantile".to_string())
                } else {
                    (1.0, "default".to_string())
                }
            }
        },
    };
    for v in &mut raw {
        for p in &mut v.pixels {
            for c in p.iter_mut() {
                *c /= white;
            }
        }
    }
    let aabb = match root.get("aabb") {
        None => None,
        Some(v) => Some(read_aabb(v).with_context(|| format!("{}: \"aabb\"", json_path.display()))?),
    };
    Ok(Dataset {
        json_path: json_path.to_path_buf(),
        views: raw,
        white_level: white,
        white_level_source: source,
        hdr,
        aabb,
    })
}

fn read_aabb(v: &Value) -> Result<([f64; 3], [f64; 3])> {
    let (lo, hi) = read_corners(v)?;
    ensure!((0..3).all(|a| hi[a] > lo[a]), "the maximum corner must exceed the minimum on every axis");
    Ok((lo, hi))
}

/// The two corners `[[x, y, z], [x, y, z]]` of a box as JSON gives them, finite (their order is
/// the caller's to check).
pub fn read_corners(v: &Value) -> Result<([f64; 3], [f64; 3])> {
    let corner = |c: Option<&Value>| -> Result<[f64; 3]> {
        let a = c
            .and_then(Value::as_array)
            .filter(|a| a.len() == 3)
            .context("expected [[xmin, ymin, zmin], [xmax, ymax, zmax]]")?;
        let mut out = [0.0; 3];
        for (i, x) in a.iter().enumerate() {
            out[i] = x.as_f64().filter(|x| x.is_finite()).context("corner values must be finite numbers")?;
        }
        Ok(out)
    };
    Ok((corner(v.get(0))?, corner(v.get(1))?))
}

/// The region a radiance field reconstructs: the scene's geometry box `bounds` — a floor
/// around the object is lit, and casts indirect light, in every view — cut to the part `within`
/// that its caller can see, and padded by `pad` times its largest side, so that no surface lies
/// on the box's face (a flat floor has no height). Both boxes are `(min, max)`.
pub fn reconstruction_region(
    (lo, hi): (glam::DVec3, glam::DVec3),
    (within_lo, within_hi): (glam::DVec3, glam::DVec3),
    pad: f64,
) -> [[f64; 3]; 2] {
    let box_lo = lo.max(within_lo);
    let box_hi = hi.min(within_hi);
    let pad = pad * (box_hi - box_lo).max_element();
    [(box_lo - glam::DVec3::splat(pad)).to_array(), (box_hi + glam::DVec3::splat(pad)).to_array()]
}

impl Dataset {
    /// The cubic scene box: the `aabb` key's bounding cube when given; else centred on the
    /// point closest (least squares) to all optical axes — where a ring or sphere of cameras
    /// looks — with a side of 1.2 × the median camera distance to it, which for NeRF-synthetic
    /// (cameras at 4, box ±1.5) is close to nerfacc's box and keeps the cameras outside it.
    pub fn scene_box(&self) -> super::march::SceneBox {
        if let Some((lo, hi)) = self.aabb {
            let size = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
            let c: Vec<f64> = (0..3).map(|a| 0.5 * (lo[a] + hi[a]) - 0.5 * size).collect();
            return super::march::SceneBox { min: [c[0] as f32, c[1] as f32, c[2] as f32], size: size as f32 };
        }
        let centre = self.look_at_centre();
        let mut dist: Vec<f64> = self.views.iter().map(|v| (v.camera.origin() - centre).length()).collect();
        dist.sort_by(f64::total_cmp);
        let median = dist[dist.len() / 2].max(1e-3);
        let size = 1.2 * median;
        let min = centre - glam::DVec3::splat(0.5 * size);
        super::march::SceneBox { min: [min.x as f32, min.y as f32, min.z as f32], size: size as f32 }
    }

    /// Least-squares point nearest to every camera's optical axis: Σ (I − d dᵀ) p = Σ (I − d dᵀ) o.
    /// Falls back to the camera centroid plus the mean forward direction when the axes are
    /// (nearly) parallel.
    pub fn look_at_centre(&self) -> glam::DVec3 {
        let mut a = glam::DMat3::ZERO;
        let mut b = glam::DVec3::ZERO;
        for v in &self.views {
            let (o, d) = (v.camera.origin(), v.camera.forward());
            let m = glam::DMat3::IDENTITY - glam::DMat3::from_cols(d * d.x, d * d.y, d * d.z);
            a += m;
            b += m * o;
        }
        let n = self.views.len() as f64;
        if a.determinant().abs() > 1e-6 * n * n * n {
            a.inverse() * b
        } else {
            let o: glam::DVec3 = self.views.iter().map(|v| v.camera.origin()).sum::<glam::DVec3>() / n;
            let d: glam::DVec3 = self.views.iter().map(|v| v.camera.forward()).sum::<glam::DVec3>() / n;
            o + d.normalize_or_zero()
        }
    }

    /// Pixel footprint (scene units a pixel) at the scene box's centre, median over views.
    pub fn pixel_footprint(&self) -> f64 {
        let sb = self.scene_box();
        let c = glam::DVec3::new(sb.min[0] as f64, sb.min[1] as f64, sb.min[2] as f64)
            + glam::DVec3::splat(0.5 * sb.size as f64);
        let mut f: Vec<f64> =
            self.views.iter().map(|v| (v.camera.origin() - c).length() / v.camera.intrinsics.fl_x).collect();
        f.sort_by(f64::total_cmp);
        f[f.len() / 2]
    }

    /// Total pixel count.
    pub fn n_pixels(&self) -> usize {
        self.views.iter().map(|v| v.pixels.len()).sum()
    }
}

/// The world ray (origin, unit direction) through the centre of pixel (row, col), f32.
pub fn pixel_ray(camera: &Camera, row: u32, col: u32) -> ([f32; 3], [f32; 3]) {
    pixel_ray_at(camera, row, col, 0.5, 0.5)
}

/// The world ray (origin, unit direction) through the point (fx, fy) ∈ [0, 1]² of pixel (row,
/// col), f32.
pub fn pixel_ray_at(camera: &Camera, row: u32, col: u32, fx: f64, fy: f64) -> ([f32; 3], [f32; 3]) {
    let d = camera.pixel_ray(row, col, fx, fy);
    let o = camera.origin();
    ([o.x as f32, o.y as f32, o.z as f32], [d.x as f32, d.y as f32, d.z as f32])
}

/// The cameras of a transforms json with intrinsics but no images loaded: each frame's size is
/// `width`/`height` when given, else the json's `w`/`h`, else the size of its image file.
pub fn cameras_with_intrinsics(json_path: &Path, width: Option<u32>, height: Option<u32>) -> Result<Vec<Camera>> {
    let (cams, root) = read_cameras(json_path)?;
    let frames = root["frames"].as_array().unwrap();
    let mut out = Vec::with_capacity(cams.len());
    for (i, (_, path, mut camera)) in cams.into_iter().enumerate() {
        let at = format!("{}: frame {i}", json_path.display());
        let (mut w, mut h) = (camera.intrinsics.width, camera.intrinsics.height);
        if width.is_none() && height.is_none() && (w == 0 || h == 0) {
            let image = io::read_image(&path)
                .with_context(|| format!("{at}: no --width/--height or w/h, and its image is unreadable"))?;
            (w, h) = (image.width as u32, image.height as u32);
        }
        let (w, h) = match (width, height) {
            (Some(a), Some(b)) => (a, b),
            (Some(a), None) => (a, if w > 0 { (a as u64 * h as u64 / w as u64) as u32 } else { a }),
            (None, Some(b)) => (if h > 0 { (b as u64 * w as u64 / h as u64) as u32 } else { b }, b),
            (None, None) => (w, h),
        };
        ensure!(w > 0 && h > 0, "{at}: image size is zero");
        camera.intrinsics = intrinsics(&frames[i], &root, w, h, &at)?;
        out.push(camera);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cameras_with_intrinsics` on a one-frame transforms.json whose frame has `extra` keys
    /// and `matrix` as its transform; the error (or camera) it gives.
    fn camera_of(extra: &str, matrix: &str) -> Result<Camera> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("transforms.json");
        let text = format!(r#"{{"frames": [{{"file_path": "r_0", {extra} "transform_matrix": {matrix}}}]}}"#);
        std::fs::write(&path, text).unwrap();
        cameras_with_intrinsics(&path, None, None).map(|mut c| c.remove(0))
    }

    const IDENTITY: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";

    #[test]
    fn sizes_and_focal_lengths_follow_the_converters_rules() {
        let ok = camera_of(r#""w": 8, "h": 6, "fl_x": 10,"#, IDENTITY).unwrap();
        assert_eq!((ok.intrinsics.width, ok.intrinsics.height, ok.intrinsics.fl_y), (8, 6, 10.0));
        // -5 became 0 and 1e20 became u32::MAX through `as u32`; a text focal length was ignored.
        for (extra, expect) in [
            (r#""w": -5, "h": 6, "fl_x": 10,"#, "\"w\" must be a positive whole number"),
            (r#""w": 1e20, "h": 6, "fl_x": 10,"#, "pixels along an image side"),
            (r#""w": 8, "h": 6.5, "fl_x": 10,"#, "\"h\" must be a positive whole number"),
            (r#""w": 8, "h": 6, "fl_x": "ten","#, "\"fl_x\" must be a number"),
            (r#""w": 8, "h": 6, "fl_x": 10, "cy": "3","#, "\"cy\" must be a number"),
        ] {
            let m = format!("{:#}", camera_of(extra, IDENTITY).unwrap_err());
            assert!(m.contains(expect) && m.contains("frame 0"), "{extra}: {m}");
        }
    }

    #[test]
    fn mirrored_matrices_are_rejected_and_shear_is_removed_as_the_converters_do() {
        let keys = r#""w": 8, "h": 6, "fl_x": 10,"#;
        let m = format!("{:#}", camera_of(keys, "[[-1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]").unwrap_err());
        assert!(m.contains("mirrors"), "{m}");
        // A sheared matrix: its rotation comes out orthonormal and equal to the converters' pose.
        let sheared = "[[1,0,0.5,0],[0,1,0,0],[0,0,1,2],[0,0,0,1]]";
        let cam = camera_of(keys, sheared).unwrap();
        let value: Value = serde_json::from_str(&format!(r#"{{"transform_matrix": {sheared}}}"#)).unwrap();
        assert_eq!(cam.world_from_camera, nerf::frame_pose(&value).unwrap());
        let r = glam::DMat3::from_mat4(cam.world_from_camera);
        assert!((r.transpose() * r - glam::DMat3::IDENTITY).abs_diff_eq(glam::DMat3::ZERO, 1e-12));
    }
}

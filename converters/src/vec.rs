//! `mitsuba-vec`: DESIGN.md's 15-number Mitsuba camera vectors, one camera a line.
//!
//! `origin.xyz, target.xyz, up.xyz, fov_degrees, near_clip, far_clip, width, height, fov_axis`
//! with fov_axis coded 0 = x, 1 = y, 2 = diagonal, 3 = smaller, 4 = larger. Numbers are
//! separated by commas or white space; `#` starts a comment; blank lines are skipped. The
//! writer puts each camera's name in a trailing comment (`… 0  # view_007`), and the reader
//! takes a single-word trailing comment as the name (else `view_<index>`).
//!
//! A line means what Mitsuba makes of `<lookat origin target up/>` with that `fov` and
//! `fov_axis` on a `width × height` film, so the pose is
//! `world_from_camera = look_at(origin, target, up) · diag(−1, 1, −1, 1)` and the intrinsics are
//! square-pixel, centred ([`crate::mitsuba::sensor`]). Writing puts the target at distance
//! `max(1, |origin|)` along the view axis (so that `target − origin` keeps full precision at any
//! scale), `up` = the camera's own up axis and the horizontal fov (`fov_axis = 0`).

use std::fmt::Write as _;
use std::path::Path;

use glam::DVec3;

use crate::camera::{orthonormal_pose, Camera, Intrinsics};
use crate::error::{invalid, unsupported, Error, Result};
use crate::mitsuba::props::{look_at, parse_f64};
use crate::mitsuba::sensor::{x_fov_deg, FovAxis, MITSUBA_FROM_OPENGL_CAMERA};

/// Reads a file of camera vectors (names from trailing comments, else `view_<index>`).
pub fn read(path: &Path) -> Result<Vec<Camera>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e, "reading camera vectors"))?;
    parse(&text).map_err(|e| e.in_file(path))
}

/// Parses camera vectors (errors carry the line).
pub fn parse(text: &str) -> Result<Vec<Camera>> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let (line, comment) = raw.split_once('#').unwrap_or((raw, ""));
        let fields: Vec<&str> = line.split(|c: char| c == ',' || c.is_whitespace()).filter(|t| !t.is_empty()).collect();
        if fields.is_empty() {
            continue;
        }
        let index = out.len();
        let comment: Vec<&str> = comment.split_whitespace().collect();
        let name = match comment.as_slice() {
            [one] => one.to_string(),
            _ => format!("view_{index:03}"),
        };
        let mut cam = parse_line(&fields).map_err(|e| e.at_line(i + 1).for_camera(index, name.clone()))?;
        cam.name = name;
        out.push(cam);
    }
    Ok(out)
}

fn parse_line(fields: &[&str]) -> Result<Camera> {
    if fields.len() != 15 {
        return Err(invalid(format!(
            "expected 15 numbers (origin xyz, target xyz, up xyz, fov_degrees, near_clip, far_clip, width, height, \
                fov_axis), found {}",
            fields.len()
        )));
    }
    let mut n = [0.0; 15];
    for (k, f) in fields.iter().enumerate() {
        n[k] = parse_f64(f).map_err(|e| Error::new(e.kind(), format!("number {}: {}", k + 1, e.message())))?;
    }
    let whole = |x: f64, what: &str, lo: f64| -> Result<u32> {
        if x.fract() != 0.0 || x < lo || x > u32::MAX as f64 {
            return Err(invalid(format!("{what} must be a whole number ≥ {lo}, found {x}")));
        }
        Ok(x as u32)
    };
    let (width, height) = (whole(n[12], "width", 1.0)?, whole(n[13], "height", 1.0)?);
    let code = whole(n[14], "fov_axis", 0.0)?;
    let axis = u8::try_from(code).ok().and_then(FovAxis::from_code).ok_or_else(|| {
        invalid(format!("unknown fov_axis {code} (0 = x, 1 = y, 2 = diagonal, 3 = smaller, 4 = larger)"))
    })?;
    let (near_clip, far_clip) = (n[10], n[11]);
    if !(near_clip > 0.0 && near_clip < far_clip) {
        return Err(invalid(format!("clip range must satisfy 0 < near < far, found {near_clip} … {far_clip}")));
    }
    let origin = DVec3::new(n[0], n[1], n[2]);
    let to_world = look_at(origin, DVec3::new(n[3], n[4], n[5]), DVec3::new(n[6], n[7], n[8]))
        .ok_or_else(|| invalid("degenerate look-at: target equals origin or up is parallel to the view direction"))?;
    let world_from_camera =
        orthonormal_pose(&(to_world * MITSUBA_FROM_OPENGL_CAMERA)).map_err(crate::blender::pose_error)?;
    let fov_x = x_fov_deg(n[9], axis, width as f64 / height as f64)?;
    Ok(Camera {
        name: String::new(),
        world_from_camera,
        intrinsics: Intrinsics::from_fov_x(width, height, fov_x.to_radians()),
        near_clip,
        far_clip,
    })
}

/// Checks that `k` is what a Mitsuba perspective sensor can express: square pixels. (A
/// principal point offset is expressible in XML but not in the 15-number vector.)
pub(crate) fn require_square(k: &Intrinsics) -> Result<()> {
    if (k.fl_x - k.fl_y).abs() > 1e-12 * k.fl_x.abs() {
        return Err(unsupported(format!(
            "Mitsuba cameras have square pixels, this one has fl_x {} ≠ fl_y {}",
            k.fl_x, k.fl_y
        )));
    }
    Ok(())
}

/// One camera as its 15 numbers.
pub fn to_numbers(c: &Camera) -> Result<[f64; 15]> {
    let k = &c.intrinsics;
    require_square(k)?;
    if (k.cx - 0.5 * k.width as f64).abs() > 1e-9 * k.width as f64
        || (k.cy - 0.5 * k.height as f64).abs() > 1e-9 * k.height as f64
    {
        return Err(unsupported(format!(
            "the 15-number vector has no principal point; this camera's is ({}, {}), not the image centre — write \
                mitsuba-xml instead",
            k.cx, k.cy
        )));
    }
    let origin = c.origin();
    let d = origin.length().max(1.0);
    let target = origin + c.forward() * d;
    let up = c.world_from_camera.y_axis.truncate();
    let fov = k.fov_x_rad().to_degrees();
    Ok([
        origin.x,
        origin.y,
        origin.z,
        target.x,
        target.y,
        target.z,
        up.x,
        up.y,
        up.z,
        fov,
        c.near_clip,
        c.far_clip,
        k.width as f64,
        k.height as f64,
        0.0,
    ])
}

/// The file text for `cameras` (a header comment, then one line a camera).
pub fn to_string(cameras: &[Camera]) -> Result<String> {
    let mut s = String::with_capacity(64 + cameras.len() * 200);
    s.push_str("# origin.xyz target.xyz up.xyz fov_degrees near_clip far_clip width height fov_axis(0=x)\n");
    for (i, c) in cameras.iter().enumerate() {
        let n = to_numbers(c).map_err(|e| e.for_camera(i, c.name.clone()))?;
        for (k, x) in n.iter().enumerate() {
            if k > 0 {
                s.push(' ');
            }
            // `{}` on f64 prints the shortest text that parses back to the same number.
            let _ = write!(s, "{x}");
        }
        // The name as a trailing comment when it is one word (the reader takes it back).
        if !c.name.is_empty() && !c.name.contains(char::is_whitespace) && !c.name.contains('#') {
            let _ = write!(s, "  # {}", c.name);
        }
        s.push('\n');
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorKind;

    #[test]
    fn design_example_and_errors() {
        let c = parse(
            "# comment\n\n0,0,2, 0,0,0, 0,1,0, 40, 0.01, 100, 32, 16, 0\n0 0 2 0 0 0 0 1 0 40 0.01 100 32 \
            16 0 # front\n",
        )
        .unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!((c[0].name.as_str(), c[1].name.as_str()), ("view_000", "front"));
        assert!((c[0].forward() - DVec3::NEG_Z).length() < 1e-15);
        assert!((c[0].intrinsics.fov_x_rad() - 40f64.to_radians()).abs() < 1e-15);
        let e = parse("0 0 2 0 0 0 0 1 0 40 0.01 100 32 16\n").unwrap_err();
        assert_eq!(e.line(), Some(1));
        assert!(e.to_string().contains("expected 15 numbers") && e.to_string().contains("found 14"), "{e}");
        let e = parse("\n0 0 2 0 0 0 0 1 0 40 0.01 100 32 16 7\n").unwrap_err();
        assert!(e.to_string().starts_with("line 2: camera 0 \"view_000\": unknown fov_axis 7"), "{e}");
        let e = parse("0 0 2 0 0 0 0 0 1 40 0.01 100 32 16 0").unwrap_err();
        assert!(e.to_string().contains("parallel"), "{e}");
        assert_eq!(parse("0 0 2 0 0 0 0 1 0 nan 0.01 100 32 16 0").unwrap_err().kind(), ErrorKind::NonFinite);
    }
}

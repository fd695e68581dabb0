//! The camera every format converts through.
//!
//! Conventions (DESIGN.md):
//! - `world_from_camera` is camera-to-world in f64, rotation orthonormal (no scale or shear),
//!   the camera looking along its local −Z with +Y up and +X right — Blender's `matrix_world`
//!   with scale removed, and NeRF's `transform_matrix`.
//! - Intrinsics are in pixels with the origin at the top-left corner of the image and v growing
//!   downward: pixel (row i, col j) has its centre at (u, v) = (j + ½, i + ½), and the camera-space
//!   direction through image point (u, v) is ((u − cx)/fl_x, −(v − cy)/fl_y, −1).

use glam::{DMat4, DVec3};

/// Pinhole intrinsics in pixels (top-left origin, v down).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fl_x: f64,
    pub fl_y: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, centred principal point, horizontal field of view `fov_x_rad`.
    pub fn from_fov_x(width: u32, height: u32, fov_x_rad: f64) -> Intrinsics {
        let fl = 0.5 * width as f64 / (0.5 * fov_x_rad).tan();
        Intrinsics { width, height, fl_x: fl, fl_y: fl, cx: 0.5 * width as f64, cy: 0.5 * height as f64 }
    }

    /// The full horizontal field of view in radians (for a centred principal point).
    pub fn fov_x_rad(&self) -> f64 {
        2.0 * (0.5 * self.width as f64 / self.fl_x).atan()
    }

    /// The full vertical field of view in radians (for a centred principal point).
    pub fn fov_y_rad(&self) -> f64 {
        2.0 * (0.5 * self.height as f64 / self.fl_y).atan()
    }

    /// The camera-space direction (not normalised, z = −1) through image point (u, v) in pixels.
    pub fn direction_camera(&self, u: f64, v: f64) -> DVec3 {
        DVec3::new((u - self.cx) / self.fl_x, -(v - self.cy) / self.fl_y, -1.0)
    }
}

/// A named camera: pose, intrinsics and clip range.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub name: String,
    /// Camera-to-world; see the module documentation for the convention.
    pub world_from_camera: DMat4,
    pub intrinsics: Intrinsics,
    /// Near and far clip distances along the view axis (planar depth), in scene units.
    pub near_clip: f64,
    pub far_clip: f64,
}

impl Camera {
    /// The camera centre in world space.
    pub fn origin(&self) -> DVec3 {
        self.world_from_camera.w_axis.truncate()
    }

    /// The unit view direction in world space (the camera's −Z axis).
    pub fn forward(&self) -> DVec3 {
        -self.world_from_camera.z_axis.truncate().normalize()
    }

    /// The world-space unit direction through pixel centre (row, col) offset by (du, dv) ∈ [0,1)².
    pub fn pixel_ray(&self, row: u32, col: u32, du: f64, dv: f64) -> DVec3 {
        let d = self.intrinsics.direction_camera(col as f64 + du, row as f64 + dv);
        self.world_from_camera.transform_vector3(d).normalize()
    }
}

/// Why a 4×4 matrix is not a usable camera pose (see [`orthonormal_pose`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseProblem {
    /// A NaN or infinite entry.
    NonFinite,
    /// The bottom row is not (0, 0, 0, 1).
    Projective,
    /// The rotation part is singular (a zero axis, or two parallel axes).
    Degenerate,
    /// The rotation part has a negative determinant (a mirror).
    Mirrored,
}

impl std::fmt::Display for PoseProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PoseProblem::NonFinite => "the matrix has a NaN or infinite entry",
            PoseProblem::Projective => "the matrix's bottom row is not (0, 0, 0, 1)",
            PoseProblem::Degenerate => "the matrix's rotation part is singular (zero or parallel axes)",
            PoseProblem::Mirrored => "the matrix mirrors (negative determinant); a camera cannot",
        })
    }
}

/// The rigid pose nearest in spirit to `m` (camera-to-world, OpenGL camera convention):
/// scale is removed, and a non-orthonormal (sheared) rotation part is made orthonormal keeping
/// the view axis exactly (local Z column), then the up axis (local Y) projected off it; X
/// completes the right-handed frame. The translation is kept.
///
/// This is the documented normalisation for Blender's `matrix_world` (which may carry the
/// scale and shear of parents) and for any input matrix: for a rotation times a positive scale
/// it equals normalising each column, which is what Blender does for rendering.
pub fn orthonormal_pose(m: &DMat4) -> Result<DMat4, PoseProblem> {
    if !m.is_finite() {
        return Err(PoseProblem::NonFinite);
    }
    let row3 = m.row(3);
    // Exact comparison: a pose file either has the affine bottom row or it is not a pose.
    let tol = 1e-9;
    if row3.x.abs() > tol || row3.y.abs() > tol || row3.z.abs() > tol || (row3.w - 1.0).abs() > tol {
        return Err(PoseProblem::Projective);
    }
    let (x, y, z) = (m.x_axis.truncate(), m.y_axis.truncate(), m.z_axis.truncate());
    let det = x.cross(y).dot(z);
    let scale = x.length() * y.length() * z.length();
    if !(det.abs() > 1e-12 * scale) || scale == 0.0 {
        return Err(PoseProblem::Degenerate);
    }
    if det < 0.0 {
        return Err(PoseProblem::Mirrored);
    }
    let z = z.normalize();
    let x = y.cross(z).normalize();
    let y = z.cross(x);
    Ok(DMat4::from_cols(x.extend(0.0), y.extend(0.0), z.extend(0.0), m.w_axis.truncate().extend(1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_and_shear_are_removed() {
        let r = DMat4::from_rotation_y(0.3) * DMat4::from_rotation_x(-1.1);
        let t = DVec3::new(1.0, -2.0, 3.0);
        let scaled = DMat4::from_translation(t) * r * DMat4::from_scale(DVec3::new(2.0, 0.5, 7.0));
        let p = orthonormal_pose(&scaled).unwrap();
        let want = DMat4::from_translation(t) * r;
        for (a, b) in p.to_cols_array().iter().zip(want.to_cols_array()) {
            assert!((a - b).abs() < 1e-14);
        }
        // Shear: y leans toward z; the view axis (z) stays, y is straightened.
        let mut sheared = r;
        sheared.y_axis += 0.4 * r.z_axis;
        let p = orthonormal_pose(&sheared).unwrap();
        assert!((p.z_axis - r.z_axis).length() < 1e-14 && (p.y_axis - r.y_axis).length() < 1e-14);
    }

    #[test]
    fn bad_matrices_are_named() {
        let mut m = DMat4::IDENTITY;
        m.x_axis.y = f64::NAN;
        assert_eq!(orthonormal_pose(&m), Err(PoseProblem::NonFinite));
        assert_eq!(orthonormal_pose(&DMat4::from_scale(DVec3::new(-1.0, 1.0, 1.0))), Err(PoseProblem::Mirrored));
        assert_eq!(orthonormal_pose(&DMat4::from_scale(DVec3::new(0.0, 1.0, 1.0))), Err(PoseProblem::Degenerate));
        let mut p = DMat4::IDENTITY;
        p.x_axis.w = 0.5;
        assert_eq!(orthonormal_pose(&p), Err(PoseProblem::Projective));
    }
}

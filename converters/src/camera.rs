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

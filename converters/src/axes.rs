//! World-axis conversion as Blender's exporters do it (`bpy_extras.io_utils.axis_conversion`).
//!
//! Blender's world is Z up with −Y toward the viewer of the front view ("forward" = +Y, up =
//! +Z). Its OBJ exporter writes forward −Z, up Y by default and its glTF exporter always writes
//! Y up (the same mapping): a Blender point (x, y, z) lands at (x, z, −y) in the file. An
//! [`AxisConversion`] maps the `from` frame (forward, up) onto the `to` frame; the third axis
//! completes a right-handed frame (x = forward × up), so the conversion is a proper rotation
//! and applies to poses (`world_from_camera' = M · world_from_camera`) and to boxes alike.

use glam::{DMat4, DVec3};

use crate::camera::Camera;
use crate::error::{invalid, Result};

/// A signed world axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
    Z,
    NegX,
    NegY,
    NegZ,
}

impl Axis {
    /// Parses `X`, `-Y`, `z`, … (Blender's enum names `NEGATIVE_Z` too).
    pub fn parse(s: &str) -> Option<Axis> {
        match s.to_ascii_uppercase().as_str() {
            "X" | "+X" => Some(Axis::X),
            "Y" | "+Y" => Some(Axis::Y),
            "Z" | "+Z" => Some(Axis::Z),
            "-X" | "NEGATIVE_X" => Some(Axis::NegX),
            "-Y" | "NEGATIVE_Y" => Some(Axis::NegY),
            "-Z" | "NEGATIVE_Z" => Some(Axis::NegZ),
            _ => None,
        }
    }

    pub fn vector(self) -> DVec3 {
        match self {
            Axis::X => DVec3::X,
            Axis::Y => DVec3::Y,
            Axis::Z => DVec3::Z,
            Axis::NegX => DVec3::NEG_X,
            Axis::NegY => DVec3::NEG_Y,
            Axis::NegZ => DVec3::NEG_Z,
        }
    }
}

/// A rotation taking one (forward, up) axis frame to another.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisConversion {
    /// `to_from_from`: applied to points and poses of the `from` world.
    pub matrix: DMat4,
}

impl AxisConversion {
    /// The identity.
    pub const IDENTITY: AxisConversion = AxisConversion { matrix: DMat4::IDENTITY };

    /// Maps `from_forward`/`from_up` onto `to_forward`/`to_up` (an error when forward and up
    /// are the same or opposite axes, as Blender refuses too).
    pub fn new(from_forward: Axis, from_up: Axis, to_forward: Axis, to_up: Axis) -> Result<AxisConversion> {
        let frame = |f: Axis, u: Axis| -> Result<DMat4> {
            let (f, u) = (f.vector(), u.vector());
            if f.cross(u) == DVec3::ZERO {
                return Err(invalid("forward and up must be different axes (not the same or opposite)"));
            }
            Ok(DMat4::from_cols(f.cross(u).extend(0.0), f.extend(0.0), u.extend(0.0), glam::DVec4::W))
        };
        let from = frame(from_forward, from_up)?;
        let to = frame(to_forward, to_up)?;
        // `from`'s columns are (right, forward, up) of the from-frame; the rotation is orthonormal,
        // so its inverse is the transpose.
        Ok(AxisConversion { matrix: to * from.transpose() })
    }

    /// Blender (forward Y, up Z) → the given file axes, as Blender's exporters take them.
    pub fn from_blender(to_forward: Axis, to_up: Axis) -> Result<AxisConversion> {
        AxisConversion::new(Axis::Y, Axis::Z, to_forward, to_up)
    }

    /// Blender Z-up → Y-up (glTF; OBJ's default forward −Z, up Y): (x, y, z) ↦ (x, z, −y).
    pub fn blender_to_y_up() -> AxisConversion {
        AxisConversion::from_blender(Axis::NegZ, Axis::Y).expect("valid axes")
    }

    /// The inverse conversion.
    pub fn inverse(&self) -> AxisConversion {
        AxisConversion { matrix: self.matrix.transpose() }
    }

    pub fn point(&self, p: DVec3) -> DVec3 {
        self.matrix.transform_point3(p)
    }

    /// Converts a pose (the camera's own axes are unchanged).
    pub fn camera(&self, c: &Camera) -> Camera {
        Camera { world_from_camera: self.matrix * c.world_from_camera, ..c.clone() }
    }

    /// The axis-aligned box of a converted box (exact: the conversion permutes axes).
    pub fn bounds(&self, min: DVec3, max: DVec3) -> (DVec3, DVec3) {
        let (a, b) = (self.point(min), self.point(max));
        (a.min(b), a.max(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blender_to_y_up_maps_as_the_exporters() {
        let m = AxisConversion::blender_to_y_up();
        assert_eq!(m.point(DVec3::new(1.0, 2.0, 3.0)), DVec3::new(1.0, 3.0, -2.0));
        assert_eq!(m.inverse().point(DVec3::new(1.0, 3.0, -2.0)), DVec3::new(1.0, 2.0, 3.0));
        assert!(AxisConversion::from_blender(Axis::Z, Axis::NegZ).is_err());
        assert_eq!(AxisConversion::from_blender(Axis::Y, Axis::Z).unwrap(), AxisConversion::IDENTITY);
    }
}

//! Camera pose conversions between Blender, Mitsuba and NeRF formats, with few dependencies so
//! that an external tool can use this crate on its own.
//!
//! The one currency is [`Camera`]: a camera-to-world pose in the OpenGL / Blender / NeRF camera
//! convention (looks along local −Z, +Y up, +X right) and pinhole intrinsics in pixels. Every
//! format reads into it and writes from it; conventions are documented where they are used.
//! Errors are one typed [`Error`] naming the file, line and camera at fault.

pub mod camera;
pub mod error;
pub mod mitsuba;

pub use camera::{Camera, Intrinsics};
pub use error::{Error, ErrorKind, Result};

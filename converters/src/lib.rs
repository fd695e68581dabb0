//! Camera pose conversions between Blender, Mitsuba and NeRF formats, with few dependencies so
//! that an external tool can use this crate on its own.
//!
//! The one currency is [`Camera`]: a camera-to-world pose in the OpenGL / Blender / NeRF camera
//! convention (looks along local −Z, +Y up, +X right) and pinhole intrinsics in pixels. Every
//! format reads into it and writes from it; conventions are documented where they are used:
//! [`blender`] (the add-on's JSON, Blender's own projection rules), [`mitsuba`] (scene XML:
//! element tree, transforms, sensors, writers), [`vec`](mod@vec) (15-number camera vectors), [`nerf`]
//! (transforms.json for NeRF-synthetic, instant-ngp and nerfstudio), [`formats`] (names,
//! detection), [`axes`] (world-axis conversion as Blender's exporters do it), [`sweep`]
//! (camera placements around an object), [`limits`] (the size policy every parser and flag is checked
//! against, shared with the `scene2nerf` crate). Errors are one typed [`Error`] naming the file, line
//! and camera at fault.

// `!(x > 0.0)` is how this crate rejects NaN together with out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod axes;
pub mod blender;
pub mod camera;
pub mod error;
pub mod formats;
pub mod hash;
pub mod json;
pub mod limits;
pub mod mitsuba;
pub mod nerf;
pub mod sweep;
pub mod vec;

pub use camera::{Camera, Intrinsics};
pub use error::{Error, ErrorKind, Result};
pub use formats::Format;

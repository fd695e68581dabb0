//! Mitsuba scene XML: the element tree, typed properties, transform chains and sensors.
//!
//! # API (for the scene loader and the pose formats)
//!
//! ```text
//! xml::parse_file(path, &overrides) -> Result<Document>     // version check, 0.6 upgrade,
//! xml::parse_str(text, path, &overrides) -> Result<Document> //   $param/<default>, <include>
//! xml::parse_file_allowing_unused(path, &overrides)          // unused overrides recorded, not errors
//! xml::parse_defines(&["name=value", ..]) -> Result<Vec<(name, value)>>  // Mitsuba's -D rules
//! Document { root: Element, version, text, path, unused_overrides }
//! Element { tag, attributes, children, file, line, span }
//!   .attr(k) .require_attr(k) .name() .id() .kind() .children_tagged(t) .child_tagged(t)
//!   .descendants() .location() .error(err)                  // attach file:line to an Error
//!   .property(name) .float(name) .float_or(name, d) .integer(name) .boolean(name)
//!   .string(name) .color(name) -> Color { Rgb | Constant | Sampled | File }
//!   .point(name) .vector(name) .transform(name) -> Option<DMat4>   // to_world etc.
//! props::transform_chain(&elem) / transform_op / rotate / look_at / coordinate_system
//! sensor::sensors(&doc) -> Result<Vec<Sensor>>; sensor::read_sensors(path, &overrides)
//! sensor::cameras(&doc) -> Result<Vec<Camera>>          // cameras only, no element copies
//! Sensor { camera: Camera, kind, to_world, x_fov_deg, film: Film, element }
//! Film { kind, width, height, crop_offset, crop_size, element }   // other film props via element
//! sensor::FovAxis, x_fov_deg, fov_along_axis_deg, MITSUBA_FROM_OPENGL_CAMERA
//! write::sensor_xml(camera, indent), write::sensors_scene(cameras), write::scene_from_template(doc, camera)
//! ```
//!
//! Every getter returns `Ok(None)` for an absent property and an [`Error`](crate::Error)
//! carrying the file and line for a malformed one. `overrides` are `(name, value)` pairs that
//! win over the file's `<default>`s, like Mitsuba's `-D name=value`, and must each be referenced
//! by the file (Mitsuba's rule; see [`xml`]).
//!
//! Conventions: Mitsuba's camera looks along local +Z, +Y up, +X left;
//! `world_from_camera (OpenGL) = to_world · diag(−1, 1, −1, 1)`. Transform operations compose in
//! document order, each left-multiplied (`M = op · M`). See each module for its rules.

pub mod props;
pub mod sensor;
pub mod write;
pub mod xml;

pub use props::Color;
pub use sensor::{Film, FovAxis, Sensor};
pub use xml::{parse_defines, parse_file, parse_file_allowing_unused, parse_str, Document, Element, Version};

//! Writing Mitsuba XML: one `<sensor>` per camera, a sensors-only scene, and complete per-pose
//! scenes made from a template scene whose sensor is replaced.
//!
//! A written sensor is `perspective` with `fov` along `x` (the horizontal field of view over
//! the film width), `principal_point_offset_x/y` when the principal point is off-centre
//! (`offset = 0.5 − c/size`, see [`super::sensor`]), `near_clip`/`far_clip`, and `to_world`
//! as one row-major `<matrix>` = `world_from_camera · diag(−1, 1, −1, 1)`, with an `hdrfilm`
//! of the camera's size. Numbers are printed in Rust's shortest round-trip form, so reading the
//! file back gives the same f64 values.
//!
//! A template scene keeps everything as it was, byte for byte, except its first `<sensor>`:
//! that element is rebuilt with the new pose, fov and clip range, keeping its other children
//! (sampler, `focus_distance`, …) as written — `$parameters` included — and its film with only
//! `width`/`height` replaced.

use std::fmt::Write as _;

use super::sensor::MITSUBA_FROM_OPENGL_CAMERA;
use super::xml::{Document, Element};
use crate::camera::Camera;
use crate::error::{invalid, missing, unsupported, Result};

/// Escapes text for an XML attribute value.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}

/// The sensor's property lines (fov, offsets, clip, to_world), each starting with `indent`.
fn sensor_properties(c: &Camera, indent: &str) -> Result<String> {
    let k = &c.intrinsics;
    crate::vec::require_square(k)?;
    let mut s = String::new();
    let fov = k.fov_x_rad().to_degrees();
    let _ = writeln!(s, "{indent}<float name=\"fov\" value=\"{fov}\"/>");
    let _ = writeln!(s, "{indent}<string name=\"fov_axis\" value=\"x\"/>");
    let (ox, oy) = (0.5 - k.cx / k.width as f64, 0.5 - k.cy / k.height as f64);
    if ox != 0.0 {
        let _ = writeln!(s, "{indent}<float name=\"principal_point_offset_x\" value=\"{ox}\"/>");
    }
    if oy != 0.0 {
        let _ = writeln!(s, "{indent}<float name=\"principal_point_offset_y\" value=\"{oy}\"/>");
    }
    let _ = writeln!(s, "{indent}<float name=\"near_clip\" value=\"{}\"/>", c.near_clip);
    let _ = writeln!(s, "{indent}<float name=\"far_clip\" value=\"{}\"/>", c.far_clip);
    let m = (c.world_from_camera * MITSUBA_FROM_OPENGL_CAMERA).transpose().to_cols_array();
    let values: Vec<String> = m.iter().map(|x| format!("{x}")).collect();
    let _ = writeln!(s, "{indent}<transform name=\"to_world\">");
    let _ = writeln!(s, "{indent}    <matrix value=\"{}\"/>", values.join(" "));
    let _ = writeln!(s, "{indent}</transform>");
    Ok(s)
}

fn film_size(c: &Camera, indent: &str) -> String {
    format!(
        "{indent}<integer name=\"width\" value=\"{}\"/>\n{indent}<integer name=\"height\" value=\"{}\"/>\n",
        c.intrinsics.width, c.intrinsics.height
    )
}

/// One `<sensor>` element for `camera` (its `id` is the camera name), indented by `indent`.
pub fn sensor_xml(camera: &Camera, indent: &str) -> Result<String> {
    let inner = format!("{indent}    ");
    let mut s = format!("{indent}<sensor type=\"perspective\" id=\"{}\">\n", escape(&camera.name));
    s.push_str(&sensor_properties(camera, &inner)?);
    let _ = writeln!(s, "{inner}<film type=\"hdrfilm\">");
    s.push_str(&film_size(camera, &format!("{inner}    ")));
    let _ = writeln!(s, "{inner}</film>");
    let _ = writeln!(s, "{indent}</sensor>");
    Ok(s)
}

/// A scene holding only the sensors of `cameras` (Mitsuba loads it; render it with shapes added).
pub fn sensors_scene(cameras: &[Camera]) -> Result<String> {
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<scene version=\"3.0.0\">\n");
    for (i, c) in cameras.iter().enumerate() {
        s.push_str(&sensor_xml(c, "    ").map_err(|e| e.for_camera(i, c.name.clone()))?);
    }
    s.push_str("</scene>\n");
    Ok(s)
}

/// The raw text of `e` in the template (it must come from the template file itself).
fn raw<'a>(doc: &'a Document, e: &Element) -> Result<&'a str> {
    if e.file != doc.path {
        return Err(e.error(unsupported(
            "the template's sensor comes from an included file; put the sensor in the template itself",
        )));
    }
    Ok(&doc.text[e.span.clone()])
}

/// The properties the writer replaces in a template's sensor.
const REPLACED: [&str; 8] = [
    "fov",
    "fov_axis",
    "focal_length",
    "near_clip",
    "far_clip",
    "principal_point_offset_x",
    "principal_point_offset_y",
    "to_world",
];

/// The template scene with its first `<sensor>` replaced by `camera` (see the module docs).
pub fn scene_from_template(doc: &Document, camera: &Camera) -> Result<String> {
    let sensor = doc
        .root
        .children_tagged("sensor")
        .next()
        .ok_or_else(|| doc.root.error(missing("the template has no <sensor> to replace")))?;
    let kind = sensor.kind().unwrap_or("");
    if kind != "perspective" && kind != "thinlens" {
        return Err(sensor.error(unsupported(format!(
            "the template's sensor is \"{kind}\"; only perspective or thinlens can take a pinhole pose"
        ))));
    }
    raw(doc, sensor)?;
    // Indentation of the sensor's line and of its children, to keep the file's layout.
    let line_start = doc.text[..sensor.span.start].rfind('\n').map_or(0, |p| p + 1);
    let indent: String = doc.text[line_start..sensor.span.start].chars().take_while(|c| c.is_whitespace()).collect();
    let inner = format!("{indent}    ");
    let mut s = String::new();
    s.push_str(&doc.text[..sensor.span.start]);
    s.push_str("<sensor");
    for (k, v) in &sensor.attributes {
        let _ = write!(s, " {k}=\"{}\"", escape(v));
    }
    s.push_str(">\n");
    s.push_str(&sensor_properties(camera, &inner).map_err(|e| sensor.error(e))?);
    let mut has_film = false;
    for c in &sensor.children {
        if c.name().is_some_and(|n| REPLACED.contains(&n)) {
            continue;
        }
        if c.tag == "film" {
            has_film = true;
            let _ = write!(s, "{inner}<film");
            for (k, v) in &c.attributes {
                let _ = write!(s, " {k}=\"{}\"", escape(v));
            }
            s.push_str(">\n");
            s.push_str(&film_size(camera, &format!("{inner}    ")));
            for fc in &c.children {
                match fc.name() {
                    Some("width" | "height") => {}
                    Some(n) if n.starts_with("crop_") => {
                        return Err(fc.error(invalid(format!(
                            "the template's film has a crop window ({n}); remove it so that the written image is the \
                                camera's"
                        ))))
                    }
                    _ => {
                        let _ = writeln!(s, "{inner}    {}", raw(doc, fc)?);
                    }
                }
            }
            let _ = writeln!(s, "{inner}</film>");
        } else {
            let _ = writeln!(s, "{inner}{}", raw(doc, c)?);
        }
    }
    if !has_film {
        let _ = writeln!(s, "{inner}<film type=\"hdrfilm\">");
        s.push_str(&film_size(camera, &format!("{inner}    ")));
        let _ = writeln!(s, "{inner}</film>");
    }
    let _ = write!(s, "{indent}</sensor>");
    s.push_str(&doc.text[sensor.span.end..]);
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mitsuba::{sensor, xml};
    use std::path::Path;

    #[test]
    fn template_keeps_everything_else_and_reads_back() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/mitsuba/corner/corner.xml");
        let doc = xml::parse_file(&path, &[]).unwrap();
        let mut cam = sensor::sensors(&doc).unwrap().remove(0).camera;
        cam.world_from_camera.w_axis.x += 0.5;
        cam.intrinsics = crate::Intrinsics::from_fov_x(64, 48, 0.7);
        let text = scene_from_template(&doc, &cam).unwrap();
        // Unchanged parts are byte-identical: everything before the sensor and after it.
        let s = doc.root.child_tagged("sensor").unwrap();
        assert!(text.starts_with(&doc.text[..s.span.start]));
        assert!(text.ends_with(&doc.text[s.span.end..]));
        assert!(text.contains("value=\"$spp\""), "the sampler keeps its parameter");
        assert!(text.contains("<integer name=\"temporal_bins\" value=\"$temporal_bins\"/>"));
        let back = xml::parse_str(&text, &path, &[]).unwrap();
        let c = sensor::sensors(&back).unwrap().remove(0).camera;
        assert_eq!(c.intrinsics.width, 64);
        assert!((c.intrinsics.fl_x - cam.intrinsics.fl_x).abs() < 1e-12 * cam.intrinsics.fl_x);
        assert!((c.world_from_camera.w_axis - cam.world_from_camera.w_axis).length() < 1e-15);
    }
}

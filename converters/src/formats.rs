//! The pose formats by name, their auto-detection, and reading/writing any of them.
//!
//! Detection on read: `.xml` → mitsuba-xml; `.txt`, `.vec`, `.csv` → mitsuba-vec; `.json` by
//! content — a `cameras` array is blender, `frames` with `camera_model` is nerfstudio, `frames`
//! with `fl_x` or `aabb_scale` is instant-ngp, other `frames` are NeRF-synthetic.

use std::path::Path;

use crate::camera::Camera;
use crate::error::{invalid, Error, ErrorKind, Result};
use crate::nerf::Flavor;
use crate::{blender, mitsuba, nerf, vec};

/// A pose format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    Blender,
    MitsubaXml,
    MitsubaVec,
    NerfSynthetic,
    InstantNgp,
    Nerfstudio,
}

impl Format {
    pub const ALL: [Format; 6] = [
        Format::Blender,
        Format::MitsubaXml,
        Format::MitsubaVec,
        Format::NerfSynthetic,
        Format::InstantNgp,
        Format::Nerfstudio,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Format::Blender => "blender",
            Format::MitsubaXml => "mitsuba-xml",
            Format::MitsubaVec => "mitsuba-vec",
            Format::NerfSynthetic => "nerf-synthetic",
            Format::InstantNgp => "instant-ngp",
            Format::Nerfstudio => "nerfstudio",
        }
    }

    pub fn parse(name: &str) -> Option<Format> {
        Format::ALL.into_iter().find(|f| f.name() == name)
    }

    /// The transforms.json flavour, for the NeRF formats.
    pub fn flavor(self) -> Option<Flavor> {
        match self {
            Format::NerfSynthetic => Some(Flavor::NerfSynthetic),
            Format::InstantNgp => Some(Flavor::InstantNgp),
            Format::Nerfstudio => Some(Flavor::Nerfstudio),
            _ => None,
        }
    }

    /// The usual file name extension.
    pub fn extension(self) -> &'static str {
        match self {
            Format::MitsubaXml => "xml",
            Format::MitsubaVec => "txt",
            _ => "json",
        }
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Detects the format of `path` from its extension and, for JSON, its content.
pub fn detect(path: &Path) -> Result<Format> {
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    match ext.as_str() {
        "xml" => return Ok(Format::MitsubaXml),
        "txt" | "vec" | "csv" => return Ok(Format::MitsubaVec),
        "json" => {}
        _ => {
            return Err(invalid(format!(
                "cannot tell the pose format from the extension \".{ext}\"; pass --from (one of {})",
                names()
            ))
            .in_file(path))
        }
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e, "reading"))?;
    detect_json(&text).map_err(|e| e.in_file(path))
}

/// Detects which JSON pose format `text` is.
pub fn detect_json(text: &str) -> Result<Format> {
    let v: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| Error::new(ErrorKind::Syntax, format!("malformed JSON: {e}")).at_line(e.line()))?;
    if v.get("cameras").is_some() || v.get("objects").is_some() {
        return Ok(Format::Blender);
    }
    if v.get("frames").is_some() {
        if v.get("camera_model").is_some() {
            return Ok(Format::Nerfstudio);
        }
        let first = v["frames"].get(0);
        if v.get("fl_x").is_some() || v.get("aabb_scale").is_some() || first.is_some_and(|f| f.get("fl_x").is_some()) {
            return Ok(Format::InstantNgp);
        }
        return Ok(Format::NerfSynthetic);
    }
    Err(invalid("JSON with neither \"cameras\" (blender) nor \"frames\" (transforms.json)"))
}

/// The format names, for messages.
pub fn names() -> String {
    Format::ALL.iter().map(|f| f.name()).collect::<Vec<_>>().join(", ")
}

/// Options for reading.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// The image size for NeRF-synthetic files (which do not store it).
    pub image_size: Option<(u32, u32)>,
    /// `$name` values for Mitsuba scenes (win over `<default>`s).
    pub overrides: Vec<(String, String)>,
    /// Leave Blender ORTHO cameras out instead of failing.
    pub skip_ortho: bool,
}

/// Reads every camera of `path` in `format`.
pub fn read(path: &Path, format: Format, opts: &ReadOptions) -> Result<Vec<Camera>> {
    match format {
        Format::Blender => {
            let file = blender::read(path)?;
            let mut out = Vec::with_capacity(file.cameras.len());
            for (i, rec) in file.cameras.iter().enumerate() {
                if opts.skip_ortho && rec.params.ortho {
                    continue;
                }
                out.push(rec.camera().map_err(|e| e.for_camera(i, rec.name.clone()).in_file(path))?);
            }
            Ok(out)
        }
        Format::MitsubaXml => mitsuba::sensor::cameras(&mitsuba::parse_file(path, &opts.overrides)?),
        Format::MitsubaVec => vec::read(path),
        Format::NerfSynthetic | Format::InstantNgp | Format::Nerfstudio => nerf::read(path, opts.image_size),
    }
}

/// The text of a single-file output: every format but mitsuba-xml with a template (see
/// [`mitsuba::write::scene_from_template`]). `folder` names the images of NeRF frames.
pub fn write_string(format: Format, cameras: &[Camera], folder: &str) -> Result<String> {
    match format {
        Format::Blender => Ok(blender::to_string(cameras)),
        Format::MitsubaXml => mitsuba::write::sensors_scene(cameras),
        Format::MitsubaVec => vec::to_string(cameras),
        f => Ok(pretty(&nerf::to_json(f.flavor().expect("a NeRF format"), cameras, folder)?)),
    }
}

fn pretty(v: &serde_json::Value) -> String {
    crate::json::to_string(v)
}

//! `scene2nerf export`: a run's direct and indirect datasets in the layout external NeRF tools
//! load — `OUT/<component>/train/` and `test/` images with, for NeRF-synthetic and instant-ngp,
//! `transforms_train.json` and `transforms_test.json`, and for nerfstudio one
//! `transforms.json` whose `train_filenames` / `val_filenames` / `test_filenames` carry the
//! run's split (`ns-train nerfacto --data OUT/direct` reads it; see converters::nerf).
//!
//! Images: the run's datasets are linear EXR with a white level (see `run`). Every tool gets
//! 8-bit PNGs of `srgb(clip(value / white_level))`, the encoding NeRF tools assume for PNGs;
//! instant-ngp, which reads EXR as linear, also gets EXRs scaled by `1 / white_level` (so that
//! 1.0 is white) and its transforms point at them, keeping the full dynamic range. NeRF-synthetic
//! `file_path`s carry no extension (its loaders append `.png`); instant-ngp and nerfstudio ones
//! do. Transforms come from the converters crate, so the poses are exactly those of the run.

use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Value};

use super::run::{write_dataset, COMPONENTS};
use crate::converters::nerf::{self as nerf_format, Flavor};
use crate::converters::{Camera, Intrinsics};
use crate::io::{self, Image};

/// What `export` wrote for one component and split.
#[derive(Clone, Debug)]
pub struct Exported {
    pub component: String,
    pub split: String,
    pub frames: usize,
}

/// Exports `run_dir`'s datasets as `flavor` into `out`. `run_dir` is a `scene2nerf run` folder
/// (its `datasets/`), or a folder holding `render/` and `separate/` from `scene2nerf render` and
/// `scene2nerf separate` (the Blender add-on's stage-by-stage build), whose datasets are then
/// made first, in `out/.datasets`, with the run's split and white levels.
pub fn export(run_dir: &Path, flavor: Flavor, out: &Path) -> Result<Vec<Exported>> {
    let mut datasets = run_dir.join("datasets");
    if !datasets.is_dir() {
        let (render_dir, separate_dir) = (run_dir.join("render"), run_dir.join("separate"));
        ensure!(
            render_dir.join("render.json").exists() && separate_dir.join("separation.json").exists(),
            "{}: not a run folder (no datasets/) nor a folder with render/ and separate/ outputs",
            run_dir.display()
        );
        let cameras = render_cameras(&render_dir.join("render.json"))?;
        datasets = out.join(".datasets");
        for component in COMPONENTS {
            write_dataset(&cameras, &separate_dir, component, None, &datasets.join(component))?;
        }
    }
    let mut written = Vec::new();
    for component in COMPONENTS {
        let mut split_cameras = Vec::new();
        for split in ["train", "test"] {
            let source = datasets.join(component).join(format!("transforms_{split}.json"));
            let (exported, cameras) = export_split(&source, flavor, component, split, &out.join(component))?;
            written.push(exported);
            split_cameras.push(cameras);
        }
        if flavor == Flavor::Nerfstudio {
            // One file for both splits: nerfstudio opens DIR/transforms.json, and a file of one
            // split would be split again 90/10 by it.
            let json = nerf_format::nerfstudio_with_splits(&split_cameras[0], &split_cameras[1])
                .with_context(|| format!("the nerfstudio dataset of {component}"))?;
            io::write_json_atomic(&out.join(component).join("transforms.json"), &json)?;
        }
    }
    Ok(written)
}

/// Writes one split's images (and, but for nerfstudio, its transforms); returns its cameras.
fn export_split(
    source: &Path,
    flavor: Flavor,
    component: &str,
    split: &str,
    out: &Path,
) -> Result<(Exported, Vec<Camera>)> {
    let text = std::fs::read_to_string(source).with_context(|| format!("reading {}", source.display()))?;
    let original: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", source.display()))?;
    let white =
        original["white_level"].as_f64().filter(|w| *w > 0.0 && w.is_finite()).with_context(|| {
            format!("{}: no positive white_level (written by `run`'s datasets stage)", source.display())
        })? as f32;
    let cameras =
        nerf_format::read(source, None).with_context(|| format!("reading the poses of {}", source.display()))?;
    let frames = original["frames"].as_array().with_context(|| format!("{}: no frames", source.display()))?;
    ensure!(frames.len() == cameras.len(), "{}: frames and cameras differ in number", source.display());
    let base = source.parent().unwrap_or(Path::new("."));

    let mut json = nerf_format::to_json(flavor, &cameras, split)?;
    for (i, (frame, camera)) in frames.iter().zip(&cameras).enumerate() {
        let file =
            frame["file_path"].as_str().with_context(|| format!("{}: frame {i} has no file_path", source.display()))?;
        let image =
            io::read_exr(&base.join(file)).with_context(|| format!("{}: frame {i}", source.display()))?.to_rgb();
        let name = nerf_format::frame_name(&camera.name);
        let png = display_encoded(&image, white);
        io::write_png(&out.join(split).join(format!("{name}.png")), &png)?;
        if flavor == Flavor::InstantNgp {
            let mut scaled = image.clone();
            scaled.data.iter_mut().for_each(|v| *v /= white);
            io::write_exr(&out.join(split).join(format!("{name}.exr")), &scaled)?;
            json["frames"][i]["file_path"] = json!(format!("./{split}/{name}.exr"));
        }
    }
    if flavor != Flavor::Nerfstudio {
        io::write_json_atomic(&out.join(format!("transforms_{split}.json")), &json)?;
    }
    let exported = Exported { component: component.into(), split: split.into(), frames: cameras.len() };
    Ok((exported, cameras))
}

/// The cameras of a render, from its `render.json` views (pose and intrinsics).
fn render_cameras(render_json: &Path) -> Result<Vec<Camera>> {
    let text = std::fs::read_to_string(render_json).with_context(|| format!("reading {}", render_json.display()))?;
    let root: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", render_json.display()))?;
    let views = root["views"].as_array().with_context(|| format!("{}: no views", render_json.display()))?;
    views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let at = || format!("{}: view {i}", render_json.display());
            let number = |key: &str| v[key].as_f64().with_context(|| format!("{}: no {key}", at()));
            let rows = v["transform_matrix"].as_array().with_context(|| format!("{}: no transform_matrix", at()))?;
            let mut m = [[0.0; 4]; 4];
            for (r, row) in rows.iter().enumerate().take(4) {
                for (c, x) in row.as_array().into_iter().flatten().enumerate().take(4) {
                    m[r][c] = x.as_f64().with_context(|| format!("{}: transform_matrix[{r}][{c}]", at()))?;
                }
            }
            Ok(Camera {
                name: v["name"].as_str().unwrap_or("view").to_string(),
                // Stored row-major; glam is column-major.
                world_from_camera: glam::DMat4::from_cols_array_2d(&m).transpose(),
                intrinsics: Intrinsics {
                    width: number("w")? as u32,
                    height: number("h")? as u32,
                    fl_x: number("fl_x")?,
                    fl_y: number("fl_y")?,
                    cx: number("cx")?,
                    cy: number("cy")?,
                },
                near_clip: v["near_clip"].as_f64().unwrap_or(0.1),
                far_clip: v["far_clip"].as_f64().unwrap_or(1000.0),
            })
        })
        .collect()
}

/// `srgb(clip(v / white))`: what a PNG of a NeRF dataset holds.
fn display_encoded(image: &Image, white: f32) -> Image {
    let mut out = image.clone();
    for v in &mut out.data {
        let x = if v.is_finite() { (*v / white).clamp(0.0, 1.0) } else { 0.0 };
        *v = io::srgb_encode(x);
    }
    out
}

/// The flavour named on the command line.
pub fn parse_flavor(name: &str) -> Result<Flavor> {
    Ok(match name {
        "nerf-synthetic" => Flavor::NerfSynthetic,
        "instant-ngp" => Flavor::InstantNgp,
        "nerfstudio" => Flavor::Nerfstudio,
        other => bail!("unknown export format {other:?}: expected nerf-synthetic, instant-ngp or nerfstudio"),
    })
}

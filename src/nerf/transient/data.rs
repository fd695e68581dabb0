//! A render folder (the layout of `render/mod.rs`, or what `spad` wrote) as the transient
//! field's training and test data: the cameras of render.json, the split, the time window,
//! the illumination, the sensor's instrument response, and the cubes divided by the white level.
//!
//! The white level W is the 0.999 quantile of the training views' time-integrated pixels
//! (`nerf::dataset`'s rule for HDR images, on the steady image each cube integrates to), 1 when
//! that is not positive. Every cube is read through [`read_cube`], the one call into the cube
//! reader. Checks before anything is trained or written, each naming the view: every view is
//! complete and its cube has render.json's shape (`RenderDir::check_views`), its view.json was
//! rendered with render.json's time window, and its values are finite.

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use glam::DMat4;
use serde_json::Value;

use super::time::TimeAxis;
use crate::converters::{Camera, Intrinsics};
use crate::nerf::dataset::{self, Dataset};
use crate::render::Illumination;
use crate::transient::cube::Cube;
use crate::transient::layout::{RenderDir, View};

/// The quantile of training pixel totals that sets the white level.
pub const WHITE_QUANTILE: f64 = 0.999;

/// Which views train.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Split {
    /// View i is held out when i % every == 1 (2: odd views test, as the pipeline's datasets);
    /// 1 trains on every view.
    pub holdout_every: usize,
}

impl Default for Split {
    fn default() -> Split {
        Split { holdout_every: 2 }
    }
}

impl Split {
    pub fn is_test(&self, index: usize) -> bool {
        self.holdout_every > 1 && index % self.holdout_every == 1
    }
}

/// A render folder opened for the transient field.
pub struct RenderData {
    pub render: RenderDir,
    /// One camera a view of `render.views`, in its order.
    pub cameras: Vec<Camera>,
    pub axis: TimeAxis,
    pub illumination: Illumination,
    /// The instrument response's σ in bins (the SPAD jitter; 0 for clean renders).
    pub irf_sigma_bins: f64,
    /// render.json's `scene_bounds` (the scene's geometry box), when the renderer wrote it: the
    /// field reconstructs the part of it a training camera can record ([`Self::camera_dataset`]);
    /// without it, the box the cameras look at ([`Dataset::scene_box`]).
    pub scene_bounds: Option<(glam::DVec3, glam::DVec3)>,
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

/// Reads view `view`'s cube: the one place the cube reader is called (so that a change of
/// the cube format is one edit).
pub fn read_cube(render: &RenderDir, view: &View) -> Result<Cube> {
    let path = crate::cubes::view_cube(&render.view_dir(view), &view.name)?;
    Cube::read(&path, &view.name, render.dims())
}

impl RenderData {
    /// Opens and checks `root` (see the module documentation).
    pub fn open(root: &Path, split: Split) -> Result<RenderData> {
        let render = RenderDir::open(root)?;
        render.check_views()?;
        let axis =
            TimeAxis { bins: render.temporal_bins, start_opl: render.start_opl, bin_width_opl: render.bin_width_opl };
        let json_path = root.join(crate::transient::layout::RENDER_JSON);
        let illumination = match render.json.get("illumination") {
            None => Illumination::Coaxial,
            Some(v) => serde_json::from_value(v.clone()).with_context(|| {
                format!("{}: `illumination` must be \"coaxial\" or \"confocal\"", json_path.display())
            })?,
        };
        let scene_bounds = match render.json.get("scene_bounds") {
            None | Some(Value::Null) => None,
            Some(v) => Some(read_bounds(v).with_context(|| {
                format!(
                    "{}: `scene_bounds` must be [[min x, y, z], [max x, y, z]] of finite numbers",
                    json_path.display()
                )
            })?),
        };
        let irf_sigma_bins = render.sensor.as_ref().map_or(0.0, |s| s.jitter_opl / render.bin_width_opl);
        let list = render.json["views"].as_array().context("render.json has no views")?;
        let mut cameras = Vec::with_capacity(render.views.len());
        for view in &render.views {
            let at = || format!("{}: view {} ({})", json_path.display(), view.name, view.dir);
            let entry = list.iter().find(|v| v["dir"].as_str() == Some(view.dir.as_str())).with_context(at)?;
            let camera = camera_of(entry, &view.name, render.width as u32, render.height as u32).with_context(at)?;
            check_window(&render, view, &axis)?;
            cameras.push(camera);
        }
        let (test, train): (Vec<usize>, Vec<usize>) =
            (0..render.views.len()).partition(|&i| split.is_test(render.views[i].index));
        ensure!(!train.is_empty(), "{}: the split leaves no training view", root.display());
        Ok(RenderData { render, cameras, axis, illumination, irf_sigma_bins, scene_bounds, train, test })
    }

    /// The training cubes, read and checked, and the white level they set.
    pub fn training_cubes(&self) -> Result<(Vec<Cube>, f32)> {
        let mut cubes = Vec::with_capacity(self.train.len());
        let mut totals = Vec::new();
        for &i in &self.train {
            let cube = read_cube(&self.render, &self.render.views[i])?;
            totals.extend((0..cube.pixels()).map(|p| cube.histogram(p).iter().sum::<f32>()));
            cubes.push(cube);
        }
        let q = crate::io::quantile(&totals, WHITE_QUANTILE);
        let white = if q > 0.0 && q.is_finite() { q } else { 1.0 };
        for cube in &mut cubes {
            for v in &mut cube.data {
                *v /= white;
            }
        }
        Ok((cubes, white))
    }

    /// The training views' cameras as a NeRF dataset without images: the steady field's scene
    /// box and model defaults are derived from it.
    pub fn camera_dataset(&self) -> Dataset {
        let mut cams = Dataset {
            json_path: self.render.root.join(crate::transient::layout::RENDER_JSON),
            views: self
                .train
                .iter()
                .map(|&i| dataset::View {
                    name: self.render.views[i].name.clone(),
                    image_path: PathBuf::new(),
                    camera: self.cameras[i].clone(),
                    pixels: Vec::new(),
                })
                .collect(),
            white_level: 1.0,
            white_level_source: "cubes".into(),
            hdr: true,
            aabb: None,
        };
        if let Some(bounds) = self.scene_bounds {
            // What a training camera can record: a surface whose one-bounce path ends inside
            // the time window, at most half its end OPL from the camera. Light from farther
            // surfaces that the box cut off would have to come from its face, and arrive late
            // there, which the field could only explain as indirect light.
            let reach = glam::DVec3::splat(0.5 * self.axis.end_opl());
            let origins = || self.train.iter().map(|&i| self.cameras[i].origin());
            let cams_lo = origins().fold(glam::DVec3::INFINITY, glam::DVec3::min);
            let cams_hi = origins().fold(glam::DVec3::NEG_INFINITY, glam::DVec3::max);
            let [lo, hi] = dataset::reconstruction_region(bounds, (cams_lo - reach, cams_hi + reach));
            if (0..3).all(|a| hi[a] > lo[a]) {
                cams.aabb = Some((lo, hi));
            }
        }
        cams
    }
}

/// `[[min x, y, z], [max x, y, z]]`, finite, with max ≥ min on every axis.
fn read_bounds(v: &Value) -> Result<(glam::DVec3, glam::DVec3)> {
    let corner = |c: Option<&Value>| -> Result<glam::DVec3> {
        let a = c.and_then(Value::as_array).filter(|a| a.len() == 3).context("a corner is not 3 numbers")?;
        let mut p = [0.0; 3];
        for (k, x) in a.iter().enumerate() {
            p[k] = x.as_f64().filter(|x| x.is_finite()).context("a coordinate is not a finite number")?;
        }
        Ok(glam::DVec3::from(p))
    };
    let a = v.as_array().filter(|a| a.len() == 2).context("not a pair of corners")?;
    let (lo, hi) = (corner(a.first())?, corner(a.get(1))?);
    ensure!(lo.cmple(hi).all(), "the minimum corner exceeds the maximum");
    Ok((lo, hi))
}

/// A view's camera from its render.json entry (NeRF convention, as `render` writes it).
pub fn camera_of(entry: &Value, name: &str, width: u32, height: u32) -> Result<Camera> {
    let rows = entry["transform_matrix"].as_array().context("no `transform_matrix`")?;
    ensure!(rows.len() == 4, "`transform_matrix` must have 4 rows");
    let mut m = [[0.0f64; 4]; 4];
    for (r, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|a| a.len() == 4).context("`transform_matrix` rows must be 4 numbers")?;
        for (c, x) in row.iter().enumerate() {
            m[r][c] = x.as_f64().filter(|x| x.is_finite()).context("`transform_matrix` holds a non-number")?;
        }
    }
    let num = |key: &str| -> Result<f64> {
        entry[key].as_f64().filter(|x| x.is_finite()).with_context(|| format!("`{key}` must be a finite number"))
    };
    let (fl_x, fl_y, cx, cy) = (num("fl_x")?, num("fl_y")?, num("cx")?, num("cy")?);
    ensure!(fl_x > 0.0 && fl_y > 0.0, "focal lengths must be positive, got {fl_x}, {fl_y}");
    let w = entry["w"].as_u64().unwrap_or(width as u64) as u32;
    let h = entry["h"].as_u64().unwrap_or(height as u64) as u32;
    ensure!((w, h) == (width, height), "the camera is {w}×{h} pixels but render.json's cubes are {width}×{height}");
    Ok(Camera {
        name: name.to_string(),
        world_from_camera: DMat4::from_cols_array_2d(&m).transpose(),
        intrinsics: Intrinsics { width: w, height: h, fl_x, fl_y, cx, cy },
        near_clip: entry["near_clip"].as_f64().unwrap_or(0.0),
        far_clip: entry["far_clip"].as_f64().unwrap_or(f64::INFINITY),
    })
}

/// Fails when the view's view.json records a time window other than render.json's.
fn check_window(render: &RenderDir, view: &View, axis: &TimeAxis) -> Result<()> {
    let path = render.view_dir(view).join("view.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("view {}: reading {}", view.name, path.display()))?;
    let json: Value =
        serde_json::from_str(&text).with_context(|| format!("view {}: parsing {}", view.name, path.display()))?;
    let Some(window) = json.get("settings").and_then(|s| s.get("window")) else {
        // Folders from other tools record no window: the shape check is all there is.
        return Ok(());
    };
    let bins = window["temporal_bins"].as_u64();
    let start = window["start_opl"].as_f64();
    let width = window["bin_width_opl"].as_f64();
    let same = |a: Option<f64>, b: f64| a.is_some_and(|a| (a - b).abs() <= 1e-9 * (1.0 + b.abs()));
    if bins != Some(axis.bins as u64) || !same(start, axis.start_opl) || !same(width, axis.bin_width_opl) {
        bail!(
            "view {}: {} was rendered with the time window {window} but render.json says {} bins of {} from OPL {}",
            view.name,
            path.display(),
            axis.bins,
            axis.bin_width_opl,
            axis.start_opl
        );
    }
    Ok(())
}

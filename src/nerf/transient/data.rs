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

/// What `separate`'s default method finds in one training cube ([`prior_direct`]), one entry
/// a pixel: its direct light (divided by the white level, on the cube's scale) and the bins of
/// its direct window (`transient::footprint::Window`: from the first arrival to the end of the
/// footprint's depths), `[first, last + 1)` (empty, `[0, 0)`, where it found no return).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SplitPrior {
    pub direct: Vec<f32>,
    pub window: Vec<[u32; 2]>,
    /// The bins from the first arrival to the end of the footprint's depths, without the
    /// jitter margins (0 without a return): how far in depth the pixel's surfaces spread.
    pub span: Vec<u32>,
}

/// The direct light of one training cube (divided by `white`) as `separate`'s default method
/// splits it, on the cube's scale, and the bins it spans ([`SplitPrior`]). `sensor`: a SPAD
/// folder's (gain, dark counts a bin), whose counts are taken back to the render's units as
/// `separate` takes them (dark counts subtracted, ÷ gain) and separated with its noise model;
/// `jitter_bins` widens the window as `separate --jitter` does.
pub fn prior_direct(cube: &Cube, white: f32, sensor: Option<(f64, f64)>, jitter_bins: f64) -> SplitPrior {
    use crate::transient::footprint::{split_neighbours_in, windows, Footprint};
    use crate::transient::separation::{Detector, Noise};
    let noise = sensor.map_or(Noise::CLEAN, |(gain, dark)| Noise { counts_per_unit: gain, background_counts: dark });
    let footprint = Footprint { detector: Detector::DEFAULT, jitter_bins };
    let mut c = cube.clone();
    for v in &mut c.data {
        *v *= white;
        if let Some((gain, dark)) = sensor {
            *v = ((*v as f64 - dark) / gain) as f32;
        }
    }
    // The windows once, for the split and for the opacity prior.
    let windows = windows(&c, &footprint, &noise);
    let splits = split_neighbours_in(&c, &footprint, &windows);
    // The cube's own scale again: × gain for counts, ÷ white.
    let back = sensor.map_or(1.0, |(gain, _)| gain) as f32 / white;
    let margin = footprint.margin_bins();
    SplitPrior {
        direct: splits.iter().map(|s| s.direct as f32 * back).collect(),
        window: windows.iter().map(|w| w.map_or([0, 0], |w| [w.first as u32, w.last as u32 + 1])).collect(),
        span: windows.iter().map(|w| w.map_or(0, |w| (w.last + 1).saturating_sub(margin + w.start) as u32)).collect(),
    }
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

    /// Per training cube (as [`Self::training_cubes`] returns them, divided by `white`) the
    /// direct image that `separate`'s default method (`Method::DEFAULT`, the footprint window
    /// with neighbour indirect) finds in it, one value a pixel on the same scale: the prior the
    /// field's own split is drawn towards (`TransientConfig::split_prior_weight`). A SPAD
    /// folder's counts are separated as `separate` does: dark counts subtracted, the noise
    /// model of its gain, the window widened by its jitter.
    pub fn prior_direct(&self, cubes: &[Cube], white: f32) -> Vec<SplitPrior> {
        let sensor = self.render.sensor.as_ref().map(|s| (s.gain, s.dark_counts_per_bin));
        cubes.iter().map(|cube| prior_direct(cube, white, sensor, self.irf_sigma_bins)).collect()
    }

    /// The pixels of the training views.
    pub fn train_pixels(&self) -> usize {
        let (height, width, _) = self.render.dims();
        self.train.len() * height * width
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
            // What a training camera can record: the part of the scene's box inside its view
            // frustum, out to half the window's end OPL (no one-bounce path from farther ends
            // inside the window). Light from surfaces that a smaller box cut off would have to
            // come from its face, and arrive late there, which the field could only explain as
            // indirect light; a larger box spends the first steps marching space no view sees.
            let cameras: Vec<&Camera> = self.train.iter().map(|&i| &self.cameras[i]).collect();
            if let Some(seen) = visible_region(bounds, &cameras, 0.5 * self.axis.end_opl()) {
                let [lo, hi] = dataset::reconstruction_region(bounds, seen, BOX_PAD);
                if (0..3).all(|a| hi[a] > lo[a]) {
                    cams.aabb = Some((lo, hi));
                }
            }
        }
        cams
    }
}

/// The scene box's padding, a fraction of its largest side. On the two planes of
/// `tests/cli/tfield.rs` (300 steps, the power loss then) padding by 1 % left the floor 0.02
/// inside the box's face, and the field put the second bounce at the direct return
/// (1487 pixels: 43 peaks after the second bounce's arrival); 3, 5, 10, 20 and 30 % put the
/// median peak 2.4, 3.2, 1.4, 1.9 and 9.0 bins past it (the truth 4.8) holding 0.31, 0.30,
/// 0.28, 0.21 and 0.18 of the truth's energy.
pub const BOX_PAD: f64 = 0.05;

/// Rays a side of the interior grid, and along each image edge, that [`visible_region`] casts
/// per camera.
const VISIBILITY_GRID: u32 = 32;
const VISIBILITY_EDGE: u32 = 512;

/// The box `(lo, hi)` ∩ the cameras' view frusta cut at `max_distance` from each, as a box
/// (None when no camera sees any of it). The intersection is convex, so its box is that of its
/// extreme points: where the frustum's edge rays cross the box (exact: the image corners are
/// cast), box corners inside the frustum (tested exactly), box edges crossing the frustum's
/// faces (rays along the image edges, 1/512 of the side apart) and the cap where the reach
/// ends (an interior grid of 33 × 33 rays); the last two to within their spacing, which the
/// region's padding covers. Each ray's segment [0, max_distance] inside the box counts.
pub fn visible_region(
    (lo, hi): (glam::DVec3, glam::DVec3),
    cameras: &[&Camera],
    max_distance: f64,
) -> Option<(glam::DVec3, glam::DVec3)> {
    let mut seen: Option<(glam::DVec3, glam::DVec3)> = None;
    let mut add = |p: glam::DVec3| {
        let (a, b) = seen.unwrap_or((p, p));
        seen = Some((a.min(p), b.max(p)));
    };
    for camera in cameras {
        let (w, h) = (camera.intrinsics.width as f64, camera.intrinsics.height as f64);
        let o = camera.origin();
        let mut cast = |x: f64, y: f64| {
            let d = camera.pixel_ray(0, 0, x, y);
            // The slab test; an axis the ray runs parallel to either holds it or not.
            let (mut t0, mut t1) = (0.0f64, max_distance);
            for a in 0..3 {
                if d[a] == 0.0 {
                    if o[a] < lo[a] || o[a] > hi[a] {
                        return;
                    }
                    continue;
                }
                let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            if t0 <= t1 {
                add(o + t0 * d);
                add(o + t1 * d);
            }
        };
        let n = VISIBILITY_GRID as f64;
        for gy in 0..=VISIBILITY_GRID {
            for gx in 0..=VISIBILITY_GRID {
                cast(w * gx as f64 / n, h * gy as f64 / n);
            }
        }
        let n = VISIBILITY_EDGE as f64;
        for k in 0..=VISIBILITY_EDGE {
            let f = k as f64 / n;
            for (x, y) in [(w * f, 0.0), (w * f, h), (0.0, h * f), (w, h * f)] {
                cast(x, y);
            }
        }
        let camera_from_world = camera.world_from_camera.inverse();
        for c in 0..8 {
            let p = glam::DVec3::new(
                if c & 1 == 0 { lo.x } else { hi.x },
                if c & 2 == 0 { lo.y } else { hi.y },
                if c & 4 == 0 { lo.z } else { hi.z },
            );
            let q = camera_from_world.transform_point3(p);
            let k = &camera.intrinsics;
            let (u, v) = (k.cx + k.fl_x * q.x / -q.z, k.cy - k.fl_y * q.y / -q.z);
            if q.z < 0.0 && (0.0..=w).contains(&u) && (0.0..=h).contains(&v) && (p - o).length() <= max_distance {
                add(p);
            }
        }
    }
    seen.map(|(a, b)| (a.max(lo), b.min(hi)))
}

/// `[[min x, y, z], [max x, y, z]]`, finite, with max ≥ min on every axis (a flat scene has
/// no extent along one).
fn read_bounds(v: &Value) -> Result<(glam::DVec3, glam::DVec3)> {
    ensure!(v.as_array().is_some_and(|a| a.len() == 2), "not a pair of corners");
    let (lo, hi) = dataset::read_corners(v)?;
    let (lo, hi) = (glam::DVec3::from(lo), glam::DVec3::from(hi));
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

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    /// A 4 × 4 cube whose every pixel holds a direct pulse of 1 in bins 10–11 (0.6, 0.4) and a
    /// late indirect bump of 0.3 over bins 30–35: what `separate` calls direct is the pulse.
    fn pulse_and_bump() -> Cube {
        let mut cube = Cube::zeros(4, 4, 50);
        for p in 0..16 {
            let h = &mut cube.data[p * 50..(p + 1) * 50];
            h[10] = 0.6;
            h[11] = 0.4;
            h[30..36].fill(0.05);
        }
        cube
    }

    #[test]
    fn the_prior_is_the_default_split_on_the_cubes_scale() {
        // Clean, divided by a white level of 2: the direct light 1 is 0.5 on the cube's scale.
        let mut cube = pulse_and_bump();
        cube.data.iter_mut().for_each(|v| *v /= 2.0);
        let prior = prior_direct(&cube, 2.0, None, 0.0);
        assert_eq!(prior.direct.len(), 16);
        assert!(prior.direct.iter().all(|&d| (d - 0.5).abs() < 1e-4), "{prior:?}");
        // The window: the pulse's two bins, not the bump's.
        assert!(prior.window.iter().all(|&w| w == [10, 12]), "{:?}", prior.window);
        assert!(prior.span.iter().all(|&s| s == 2), "{:?}", prior.span);
        // Counts: 1000 a unit plus 0.5 dark counts a bin, the cube divided by its white level of
        // 1300 counts; the direct light is 1000 counts, 1000 / 1300 on the cube's scale.
        let (gain, dark, white) = (1000.0, 0.5, 1300.0f32);
        let mut counts = pulse_and_bump();
        counts.data.iter_mut().for_each(|v| *v = ((*v as f64 * gain + dark) / white as f64) as f32);
        let prior = prior_direct(&counts, white, Some((gain, dark)), 0.0);
        let want = gain as f32 / white;
        assert!(prior.direct.iter().all(|&d| (d - want).abs() < 2e-3 * want), "{prior:?} vs {want}");
    }

    /// A camera at `origin` looking down −Z (NeRF convention), 90° horizontal field of view.
    fn camera(origin: DVec3, width: u32, height: u32) -> Camera {
        Camera {
            name: "c".into(),
            world_from_camera: DMat4::from_translation(origin),
            intrinsics: Intrinsics::from_fov_x(width, height, std::f64::consts::FRAC_PI_2),
            near_clip: 0.0,
            far_clip: f64::INFINITY,
        }
    }

    #[test]
    fn the_visible_region_is_the_frustum_inside_the_box_out_to_the_reach() {
        // Inside a large box, reach 3: the central ray ends at z = 5 − 3, and the farthest
        // sideways point is on the side face's middle ray (45° off the axis) at 3/√2.
        let big = (DVec3::splat(-10.0), DVec3::splat(10.0));
        let c = camera(DVec3::new(0.0, 0.0, 5.0), 40, 40);
        let (lo, hi) = visible_region(big, &[&c], 3.0).unwrap();
        let s = 3.0 / 2f64.sqrt();
        for (got, want) in [(lo, DVec3::new(-s, -s, 2.0)), (hi, DVec3::new(s, s, 5.0))] {
            assert!((got - want).abs().max_element() < 1e-9, "{got} vs {want}");
        }
        // A unit cube far away and well inside the view: all of it, and no more.
        let cube = (DVec3::splat(-0.5), DVec3::splat(0.5));
        let (lo, hi) = visible_region(cube, &[&c], 100.0).unwrap();
        assert!((lo - cube.0).abs().max_element() < 1e-9 && (hi - cube.1).abs().max_element() < 1e-9, "{lo} {hi}");
        // Out of reach, behind the camera, or beside the frustum: nothing.
        assert!(visible_region(cube, &[&c], 4.0).is_none());
        assert!(visible_region(cube, &[&camera(DVec3::new(0.0, 0.0, -5.0), 40, 40)], 100.0).is_none());
        assert!(visible_region(cube, &[&camera(DVec3::new(20.0, 0.0, 5.0), 40, 40)], 100.0).is_none());
        // A wide floor seen from above at 45° down: only the part in view, within the box.
        let floor = (DVec3::new(-50.0, -0.01, -50.0), DVec3::new(50.0, 0.01, 50.0));
        let tilted = Camera {
            world_from_camera: DMat4::from_translation(DVec3::new(0.0, 2.0, 2.0))
                * DMat4::from_rotation_x(-std::f64::consts::FRAC_PI_4),
            ..camera(DVec3::ZERO, 32, 24)
        };
        let (lo, hi) = visible_region(floor, &[&tilted], 10.0).unwrap();
        // Half the vertical field of view is atan(12/16) = 36.87°: the lowest row looks 81.87°
        // down (tan = 7) and enters the floor's slab (top at 0.01) at z = 2 − 1.99/7. The top row looks 8.13°
        // down, so the reach of 10 ends before the floor there; the farthest floor point is
        // where the reach meets it, 9.80 away horizontally: z = −7.80, which the interior grid
        // finds to within its spacing (−7.68 here, 1.2 % of the extent).
        assert!((hi.z - (2.0 - 1.99 / 7.0)).abs() < 1e-9, "{lo} {hi}");
        assert!(lo.z >= -7.80 && lo.z < -7.5, "{lo} {hi}");
        assert!(lo.y >= -0.01 && hi.y <= 0.01 && hi.x < 10.0 && lo.x > -10.0, "{lo} {hi}");
    }
}

//! Rendering a transient model into a render folder, and scoring it on a render folder's
//! held-out views (what `render-nerf` and `eval` run on a transient model).
//!
//! The folder [`write_render_folder`] writes has the layout of `render/mod.rs`, so `separate`,
//! `spad` and the rest read it unchanged: `render.json` (the window, the illumination, the
//! views), and per view `transient.npy` (H×W×T float32, the field's clean histogram
//! direct + indirect in the training render's units), `steady.exr` (its time integral),
//! `direct_gt.exr` / `indirect_gt.exr` (the field's own split, which is exact for the field as
//! the renderer's is for a scene), PNG previews and `view.json` last.
//!
//! Metrics ([`evaluate`], `metrics.json`), on cubes and images divided by the model's white
//! level W; for SPAD folders the exact images are first multiplied by the sensor's gain, the
//! counts a unit of radiance:
//! - `median_correlation`: the median over pixels with signal (a target total above 10⁻³ of
//!   the view's largest) of the Pearson correlation of predicted and target histograms;
//! - `relative_l1`: Σ|y − x| / Σ x over the whole cube;
//! - `log_psnr`: PSNR of the cubes compressed by φ(v) = ln(1 + v/ε) / ln(1 + 1/ε), ε = 10⁻³,
//!   clipped to [0, 1] (the dynamic range a histogram has, in one number);
//! - `arrival_error_bins`: the mean over pixels with signal of |mean arrival bin of y − of x|;
//! - `direct_psnr`/`_ssim`, `indirect_psnr`/`_ssim`: the field's direct and indirect images
//!   against the renderer's exact split (DESIGN.md: truth first), PSNR and SSIM as `metrics`.

use std::path::Path;
use std::time::Instant;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::checkpoint;
use super::data::{read_cube, RenderData, Split};
use super::model::{RenderedView, TransientModel};
use crate::converters::Camera;
use crate::io::{self, Image};
use crate::metrics;
use crate::render::view_dir_name;
use crate::transient::layout::View;

/// ε of the log-compressed cube's PSNR (normalised units).
pub const LOG_EPSILON: f32 = 1e-3;

/// One view's numbers.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ViewMetrics {
    pub name: String,
    pub median_correlation: f64,
    pub relative_l1: f64,
    pub log_psnr: f64,
    pub arrival_error_bins: f64,
    pub direct_psnr: Option<f64>,
    pub direct_ssim: Option<f64>,
    pub indirect_psnr: Option<f64>,
    pub indirect_ssim: Option<f64>,
    pub render_seconds: f64,
}

/// What `metrics.json` holds: per view and means over views.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalMetrics {
    pub model: String,
    pub render_dir: String,
    pub trained_steps: Option<u64>,
    pub trained_seconds: Option<f64>,
    pub white_level: f32,
    pub definitions: String,
    pub mean: ViewMeans,
    pub views: Vec<ViewMetrics>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ViewMeans {
    pub median_correlation: f64,
    pub relative_l1: f64,
    pub log_psnr: f64,
    pub arrival_error_bins: f64,
    pub direct_psnr: Option<f64>,
    pub direct_ssim: Option<f64>,
    pub indirect_psnr: Option<f64>,
    pub indirect_ssim: Option<f64>,
}

fn image(width: usize, height: usize, data: Vec<f32>) -> Image {
    Image { width, height, channels: 1, data }
}

/// Renders `cameras` into `out_dir` as a render folder (see the module documentation). All
/// cameras must share one image size (a render folder has one). `source` is recorded in
/// render.json.
pub fn write_render_folder(model: &TransientModel, cameras: &[Camera], out_dir: &Path, source: &str) -> Result<()> {
    ensure!(!cameras.is_empty(), "no cameras to render");
    let k0 = cameras[0].intrinsics;
    for (i, c) in cameras.iter().enumerate() {
        let k = c.intrinsics;
        ensure!(k.width > 0 && k.height > 0, "camera {i} ({}): empty image size", c.name);
        ensure!(
            (k.width, k.height) == (k0.width, k0.height),
            "camera {i} ({}) is {}×{} but camera 0 is {}×{}: a render folder has one image size",
            c.name,
            k.width,
            k.height,
            k0.width,
            k0.height
        );
    }
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let axis = model.config.time.axis;
    let w = model.white_level;
    let mut views = Vec::new();
    for (i, camera) in cameras.iter().enumerate() {
        let dir_name = view_dir_name(i, cameras.len());
        let dir = out_dir.join(&dir_name);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let tick = Instant::now();
        let r = model.render_view(camera);
        let seconds = tick.elapsed().as_secs_f64();
        let cube: Vec<f32> = r.direct.iter().zip(&r.indirect).map(|(a, b)| (a + b) * w).collect();
        io::write_npy(&dir.join("transient.npy"), &[r.height, r.width, r.bins], &cube)?;
        let direct = image(r.width, r.height, r.direct_image.iter().map(|v| v * w).collect());
        let indirect = image(r.width, r.height, r.indirect_image.iter().map(|v| v * w).collect());
        let steady = image(r.width, r.height, direct.data.iter().zip(&indirect.data).map(|(a, b)| a + b).collect());
        let white = io::quantile(&steady.data, 0.99).max(1e-30);
        for (name, img) in [("steady", &steady), ("direct_gt", &direct), ("indirect_gt", &indirect)] {
            io::write_exr(&dir.join(format!("{name}.exr")), img)?;
            io::write_png_preview(&dir.join(format!("{name}.png")), img, white)?;
        }
        let entry = camera_json(camera, i, &dir_name);
        let view_json = json!({
            "index": i,
            "name": camera.name,
            "source": source,
            "seconds": seconds,
            "samples": r.samples,
            "settings": {"window": {"temporal_bins": axis.bins, "start_opl": axis.start_opl,
                                     "bin_width_opl": axis.bin_width_opl}, "camera": entry},
        });
        io::write_json_atomic(&dir.join("view.json"), &view_json)?;
        eprintln!("{}: {}×{}, {} samples, {seconds:.2} s", camera.name, r.width, r.height, r.samples);
        let mut entry = entry;
        entry["complete"] = json!(true);
        entry["seconds"] = json!(seconds);
        views.push(entry);
    }
    let body = json!({
        "scene": source,
        "renderer": "scene2nerf transient field (render-nerf)",
        "width": k0.width,
        "height": k0.height,
        "temporal_bins": axis.bins,
        "start_opl": axis.start_opl,
        "bin_width_opl": axis.bin_width_opl,
        "end_opl": axis.start_opl + axis.bins as f64 * axis.bin_width_opl,
        "time_unit": "optical path length in scene units; time = OPL / 299792458 m/s for metres",
        "illumination": model.config.illumination,
        "white_level": model.white_level,
        "views_total": cameras.len(),
        "views_complete": cameras.len(),
        "views": views,
    });
    io::write_json_atomic(&out_dir.join(crate::transient::layout::RENDER_JSON), &body)
}

/// A camera as render.json lists it (row-major `transform_matrix`, NeRF convention).
fn camera_json(camera: &Camera, index: usize, dir: &str) -> Value {
    let m = camera.world_from_camera;
    let rows: Vec<Vec<f64>> = (0..4).map(|r| (0..4).map(|c| m.col(c)[r]).collect()).collect();
    let k = camera.intrinsics;
    json!({
        "index": index, "name": camera.name, "dir": dir, "transform_matrix": rows,
        "fl_x": k.fl_x, "fl_y": k.fl_y, "cx": k.cx, "cy": k.cy, "w": k.width, "h": k.height,
        "camera_angle_x": k.fov_x_rad(), "near_clip": camera.near_clip,
        "far_clip": if camera.far_clip.is_finite() { json!(camera.far_clip) } else { Value::Null },
    })
}

/// The histogram metrics of one view: (median correlation, relative L1, log PSNR, arrival
/// error in bins) of `pred` against `truth`, both H·W·T on the normalised scale.
pub fn cube_metrics(pred: &[f32], truth: &[f32], bins: usize) -> (f64, f64, f64, f64) {
    let pixels = truth.len() / bins;
    let totals: Vec<f64> =
        (0..pixels).map(|p| truth[p * bins..(p + 1) * bins].iter().map(|&v| v as f64).sum()).collect();
    let floor = 1e-3 * totals.iter().copied().fold(0.0, f64::max);
    let (mut corr, mut arrival) = (Vec::new(), Vec::new());
    for p in (0..pixels).filter(|&p| totals[p] > floor && totals[p] > 0.0) {
        let (y, x) = (&pred[p * bins..(p + 1) * bins], &truth[p * bins..(p + 1) * bins]);
        let n = bins as f64;
        let (my, mx) = (y.iter().map(|&v| v as f64).sum::<f64>() / n, x.iter().map(|&v| v as f64).sum::<f64>() / n);
        let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
        for b in 0..bins {
            let (dy, dx) = (y[b] as f64 - my, x[b] as f64 - mx);
            sxy += dx * dy;
            sxx += dx * dx;
            syy += dy * dy;
        }
        corr.push(if sxx > 0.0 && syy > 0.0 { sxy / (sxx * syy).sqrt() } else { 0.0 });
        let mean_bin = |h: &[f32]| {
            let s: f64 = h.iter().map(|&v| v.max(0.0) as f64).sum();
            (s > 0.0).then(|| h.iter().enumerate().map(|(b, &v)| b as f64 * v.max(0.0) as f64).sum::<f64>() / s)
        };
        if let (Some(a), Some(b)) = (mean_bin(y), mean_bin(x)) {
            arrival.push((a - b).abs());
        } else {
            arrival.push(bins as f64);
        }
    }
    corr.sort_by(f64::total_cmp);
    let median = if corr.is_empty() { f64::NAN } else { corr[corr.len() / 2] };
    let mass: f64 = truth.iter().map(|&v| v.abs() as f64).sum();
    let l1: f64 = pred.iter().zip(truth).map(|(a, b)| (a - b).abs() as f64).sum();
    let phi = |v: f32| (v.max(0.0) / LOG_EPSILON).ln_1p() / (1.0 / LOG_EPSILON).ln_1p();
    let (py, px): (Vec<f32>, Vec<f32>) = pred.iter().zip(truth).map(|(&a, &b)| (phi(a), phi(b))).unzip();
    let log_psnr = metrics::psnr_from_mse(metrics::mse_clipped(&py, &px));
    let arrival = if arrival.is_empty() { f64::NAN } else { arrival.iter().sum::<f64>() / arrival.len() as f64 };
    (median, l1 / mass.max(1e-30), log_psnr, arrival)
}

/// Scores the model at `model_path` on `render_dir`'s held-out views under `split` (every view
/// when the split holds none out) and writes `out_dir/metrics.json`.
pub fn evaluate(model_path: &Path, render_dir: &Path, out_dir: &Path, split: Split) -> Result<EvalMetrics> {
    evaluate_with(model_path, render_dir, out_dir, split, |_, _, _| Ok(()))
}

/// [`evaluate`], handing every scored view's render (normalised scale) and the model's white
/// level to `on_view` as it goes, so that a caller can keep the images without a second render
/// (the pipeline writes the direct and indirect images it scores side by side with the steady
/// fields').
pub fn evaluate_with(
    model_path: &Path,
    render_dir: &Path,
    out_dir: &Path,
    split: Split,
    mut on_view: impl FnMut(&View, &RenderedView, f32) -> Result<()>,
) -> Result<EvalMetrics> {
    let (model, train) = checkpoint::load(model_path)?;
    let data = RenderData::open(render_dir, split)?;
    let axis = model.config.time.axis;
    ensure!(
        data.axis.bins == axis.bins
            && (data.axis.start_opl - axis.start_opl).abs() <= 1e-9 * (1.0 + axis.start_opl.abs())
            && (data.axis.bin_width_opl - axis.bin_width_opl).abs() <= 1e-9 * axis.bin_width_opl,
        "{}: its time window ({} bins of {} from OPL {}) is not the model's ({} bins of {} from OPL {})",
        render_dir.display(),
        data.axis.bins,
        data.axis.bin_width_opl,
        data.axis.start_opl,
        axis.bins,
        axis.bin_width_opl,
        axis.start_opl
    );
    let indices: Vec<usize> = if data.test.is_empty() { data.train.clone() } else { data.test.clone() };
    let gain = data.render.sensor.as_ref().map_or(1.0, |s| s.gain) as f32;
    let white = model.white_level;
    let mut views = Vec::new();
    for &i in &indices {
        let view = &data.render.views[i];
        let mut truth = read_cube(&data.render, view)?;
        truth.data.iter_mut().for_each(|v| *v /= white);
        let tick = Instant::now();
        let r: RenderedView = model.render_view(&data.cameras[i]);
        let seconds = tick.elapsed().as_secs_f64();
        on_view(view, &r, white)?;
        let (corr, l1, log_psnr, arrival) = cube_metrics(&r.measured, &truth.data, axis.bins);
        let dir = data.render.view_dir(view);
        let exact = |name: &str| -> Result<Option<Image>> {
            let path = dir.join(name);
            if !path.is_file() {
                return Ok(None);
            }
            let img = io::read_exr(&path).with_context(|| format!("view {}", view.name))?;
            ensure!(
                (img.width, img.height) == (r.width, r.height),
                "view {}: {} is {}×{}, the cube {}×{}",
                view.name,
                path.display(),
                img.width,
                img.height,
                r.width,
                r.height
            );
            let data: Vec<f32> = img.data.chunks_exact(img.channels).map(|p| p[0] * gain / white).collect();
            Ok(Some(image(img.width, img.height, data)))
        };
        let score = |truth: Option<Image>, pred: &[f32]| {
            truth.map(|t| {
                let p = image(r.width, r.height, pred.to_vec());
                (metrics::psnr(&p, &t), metrics::ssim(&p, &t))
            })
        };
        let d = score(exact("direct_gt.exr")?, &r.direct_image);
        let ind = score(exact("indirect_gt.exr")?, &r.indirect_image);
        let m = ViewMetrics {
            name: view.name.clone(),
            median_correlation: corr,
            relative_l1: l1,
            log_psnr,
            arrival_error_bins: arrival,
            direct_psnr: d.map(|v| v.0),
            direct_ssim: d.map(|v| v.1),
            indirect_psnr: ind.map(|v| v.0),
            indirect_ssim: ind.map(|v| v.1),
            render_seconds: seconds,
        };
        eprintln!(
            "{}: correlation {corr:.4}, rel. L1 {l1:.4}, log PSNR {log_psnr:.2} dB, arrival error {arrival:.2} bins, \
             direct {}, indirect {}",
            view.name,
            d.map_or("-".into(), |v| format!("{:.2} dB", v.0)),
            ind.map_or("-".into(), |v| format!("{:.2} dB", v.0))
        );
        views.push(m);
    }
    let n = views.len() as f64;
    let mean = |f: &dyn Fn(&ViewMetrics) -> f64| views.iter().map(f).sum::<f64>() / n;
    let mean_opt = |f: &dyn Fn(&ViewMetrics) -> Option<f64>| {
        let v: Vec<f64> = views.iter().filter_map(f).collect();
        (v.len() == views.len()).then(|| v.iter().sum::<f64>() / n)
    };
    let means = ViewMeans {
        median_correlation: mean(&|v| v.median_correlation),
        relative_l1: mean(&|v| v.relative_l1),
        log_psnr: mean(&|v| v.log_psnr),
        arrival_error_bins: mean(&|v| v.arrival_error_bins),
        direct_psnr: mean_opt(&|v| v.direct_psnr),
        direct_ssim: mean_opt(&|v| v.direct_ssim),
        indirect_psnr: mean_opt(&|v| v.indirect_psnr),
        indirect_ssim: mean_opt(&|v| v.indirect_ssim),
    };
    let metrics = EvalMetrics {
        model: model_path.display().to_string(),
        render_dir: render_dir.display().to_string(),
        trained_steps: train.as_ref().map(|t| t.0.step),
        trained_seconds: train.as_ref().map(|t| t.0.seconds),
        white_level: white,
        definitions: "see nerf::transient::evaluate: cubes and images divided by white_level; correlation and \
                      arrival over pixels with signal; log PSNR with eps 1e-3; PSNR/SSIM as for steady fields"
            .into(),
        mean: means,
        views,
    };
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    io::write_json_atomic(&out_dir.join("metrics.json"), &metrics)?;
    Ok(metrics)
}

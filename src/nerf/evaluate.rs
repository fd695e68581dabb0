//! Evaluation of a trained field on a dataset's views (what `scene2nerf eval` and the pipeline's
//! eval stage run): each view is rendered, measured against its image, and written out.
//!
//! Outputs in the folder: `<view>.exr` (linear, in the dataset's own units: the normalised render
//! times the model's white level), `<view>.png` (an sRGB preview of the normalised render for HDR
//! datasets, the code values for PNG datasets) and `metrics.json`: per view and mean PSNR and
//! SSIM on both images divided by the model's white level and clipped to [0, 1] (DESIGN.md,
//! `crate::metrics`). Metrics are computed in dataset order and averaged over views.

use std::path::Path;
use std::time::Instant;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::{checkpoint, dataset};
use crate::io::{self, Image};
use crate::metrics;

/// One view's numbers.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ViewMetrics {
    pub name: String,
    pub psnr: f64,
    pub ssim: f64,
    pub render_seconds: f64,
}

/// What `metrics.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalMetrics {
    pub model: String,
    pub transforms: String,
    pub trained_steps: Option<u64>,
    pub trained_seconds: Option<f64>,
    pub white_level: f32,
    pub definitions: String,
    pub mean_psnr: f64,
    pub mean_ssim: f64,
    pub views: Vec<ViewMetrics>,
}

/// Renders every `every`-th view of `transforms` with the model at `model_path` into `out_dir`
/// and writes `out_dir/metrics.json`; returns the metrics.
pub fn evaluate(
    model_path: &Path,
    transforms: &Path,
    out_dir: &Path,
    every: usize,
    verbose: bool,
) -> Result<EvalMetrics> {
    ensure!(every >= 1, "every must be at least 1");
    let (model, train) = checkpoint::load(model_path)?;
    let data = dataset::load(transforms, model.config.render.background, Some(model.white_level))
        .with_context(|| format!("loading the dataset {}", transforms.display()))?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let mut views = Vec::new();
    for view in data.views.iter().step_by(every) {
        let tick = Instant::now();
        let rendered = model.render_view(&view.camera);
        let seconds = tick.elapsed().as_secs_f64();
        let (w, h) = (rendered.colour.width, rendered.colour.height);
        let truth = Image { width: w, height: h, channels: 3, data: view.pixels.iter().flatten().copied().collect() };
        let psnr = metrics::psnr(&rendered.colour, &truth);
        let ssim = metrics::ssim(&rendered.colour, &truth);
        write_outputs(out_dir, &view.name, &rendered.colour, model.white_level, model.hdr)?;
        if verbose {
            eprintln!("{}: PSNR {psnr:.2} dB, SSIM {ssim:.4} ({seconds:.2} s)", view.name);
        }
        views.push(ViewMetrics { name: view.name.clone(), psnr, ssim, render_seconds: seconds });
    }
    ensure!(!views.is_empty(), "{}: no views to evaluate", transforms.display());
    let n = views.len() as f64;
    let metrics = EvalMetrics {
        model: model_path.display().to_string(),
        transforms: transforms.display().to_string(),
        trained_steps: train.as_ref().map(|t| t.0.step),
        trained_seconds: train.as_ref().map(|t| t.0.seconds),
        white_level: model.white_level,
        definitions: "PSNR = 10 log10(1/MSE) and SSIM (Wang et al. 2004, 11x11 Gaussian window, sigma 1.5, K1 0.01, \
            K2 0.03, per channel, averaged) on images divided by white_level and clipped to [0, 1]; means are over \
            views"
            .into(),
        mean_psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        mean_ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
        views,
    };
    io::write_json_atomic(&out_dir.join("metrics.json"), &metrics)?;
    Ok(metrics)
}

/// `<name>.exr` in dataset units and `<name>.png` for viewing (see the module documentation).
pub fn write_outputs(dir: &Path, name: &str, normalised: &Image, white_level: f32, hdr: bool) -> Result<()> {
    let mut linear = normalised.clone();
    for v in &mut linear.data {
        *v *= white_level;
    }
    io::write_exr(&dir.join(format!("{name}.exr")), &linear)?;
    if hdr {
        io::write_png_preview(&dir.join(format!("{name}.png")), normalised, 1.0)
    } else {
        io::write_png(&dir.join(format!("{name}.png")), normalised)
    }
}

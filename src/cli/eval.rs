//! `scene2nerf eval MODEL TRANSFORMS_JSON -o DIR`: renders every view of the json with a trained
//! model and measures it against the view's image. Writes `DIR/<view>.exr` (linear, in the
//! dataset's own units: the normalised render × the model's white level), `DIR/<view>.png`
//! (for PNG datasets the render's code values; for EXR datasets an sRGB preview of the
//! normalised render) and `DIR/metrics.json`: per view and mean PSNR and SSIM, computed on both
//! images divided by the model's white level and clipped to [0, 1] (DESIGN.md, `metrics`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{ensure, Context, Result};
use serde::Serialize;

use scene2nerf::io::{self, Image};
use scene2nerf::metrics;
use scene2nerf::nerf::{checkpoint, dataset};

#[derive(clap::Args)]
pub struct Args {
    /// A model written by `scene2nerf train`.
    pub model: PathBuf,
    /// The transforms json of the views to evaluate (e.g. transforms_test.json).
    pub transforms: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Evaluate every k-th view only (1 = all).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
}

#[derive(Serialize)]
struct ViewMetrics {
    name: String,
    psnr: f64,
    ssim: f64,
    render_seconds: f64,
}

#[derive(Serialize)]
struct Metrics {
    model: String,
    transforms: String,
    trained_steps: Option<u64>,
    trained_seconds: Option<f64>,
    white_level: f32,
    definitions: &'static str,
    mean_psnr: f64,
    mean_ssim: f64,
    views: Vec<ViewMetrics>,
}

pub fn run(args: Args) -> Result<()> {
    ensure!(args.every >= 1, "--every must be at least 1");
    let (model, train) = checkpoint::load(&args.model)?;
    let data = dataset::load(&args.transforms, model.config.render.background, Some(model.white_level))
        .with_context(|| format!("loading the dataset {}", args.transforms.display()))?;
    std::fs::create_dir_all(&args.output).with_context(|| format!("creating {}", args.output.display()))?;
    let mut views = Vec::new();
    for view in data.views.iter().step_by(args.every) {
        let tick = Instant::now();
        let rendered = model.render_view(&view.camera);
        let seconds = tick.elapsed().as_secs_f64();
        let (w, h) = (rendered.colour.width, rendered.colour.height);
        let truth = Image { width: w, height: h, channels: 3, data: view.pixels.iter().flatten().copied().collect() };
        let psnr = metrics::psnr(&rendered.colour, &truth);
        let ssim = metrics::ssim(&rendered.colour, &truth);
        write_outputs(&args.output, &view.name, &rendered.colour, model.white_level, model.hdr)?;
        eprintln!("{}: PSNR {psnr:.2} dB, SSIM {ssim:.4} ({seconds:.2} s)", view.name);
        views.push(ViewMetrics { name: view.name.clone(), psnr, ssim, render_seconds: seconds });
    }
    let n = views.len() as f64;
    let metrics = Metrics {
        model: args.model.display().to_string(),
        transforms: args.transforms.display().to_string(),
        trained_steps: train.as_ref().map(|t| t.0.step),
        trained_seconds: train.as_ref().map(|t| t.0.seconds),
        white_level: model.white_level,
        definitions: "PSNR = 10 log10(1/MSE) and SSIM (Wang et al. 2004, 11x11 Gaussian window, sigma 1.5, K1 0.01, K2 0.03, per channel, averaged) on images divided by white_level and clipped to [0, 1]; means are over views",
        mean_psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        mean_ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
        views,
    };
    io::write_json_atomic(&args.output.join("metrics.json"), &metrics)?;
    println!("{} views: mean PSNR {:.2} dB, mean SSIM {:.4}; {}", metrics.views.len(), metrics.mean_psnr, metrics.mean_ssim, args.output.join("metrics.json").display());
    Ok(())
}

/// `<name>.exr` in dataset units and `<name>.png` for viewing (see the module documentation).
pub fn write_outputs(dir: &std::path::Path, name: &str, normalised: &Image, white_level: f32, hdr: bool) -> Result<()> {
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

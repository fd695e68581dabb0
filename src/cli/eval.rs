//! `scene2nerf eval MODEL TRANSFORMS_JSON -o DIR`: renders every view of the json with a trained
//! model and measures it against the view's image. Writes `DIR/<view>.exr` (linear, in the
//! dataset's own units: the normalised render × the model's white level), `DIR/<view>.png`
//! (for PNG datasets the render's code values; for EXR datasets an sRGB preview of the
//! normalised render) and `DIR/metrics.json`: per view and mean PSNR and SSIM, computed on both
//! images divided by the model's white level and clipped to [0, 1] (DESIGN.md, `metrics`).

use std::path::PathBuf;

use anyhow::Result;

use scene2nerf::nerf::evaluate;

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

pub fn run(args: Args) -> Result<()> {
    let metrics = evaluate::evaluate(&args.model, &args.transforms, &args.output, args.every, true)?;
    println!(
        "{} views: mean PSNR {:.2} dB, mean SSIM {:.4}; {}",
        metrics.views.len(),
        metrics.mean_psnr,
        metrics.mean_ssim,
        args.output.join("metrics.json").display()
    );
    Ok(())
}

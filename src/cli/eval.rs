//! `scene2nerf eval MODEL TRANSFORMS_JSON -o DIR`: renders every view of the json with a trained
//! model and measures it against the view's image. Writes `DIR/<view>.exr` (linear, in the
//! dataset's own units: the normalised render × the model's white level), `DIR/<view>.png`
//! (for PNG datasets the render's code values; for EXR datasets an sRGB preview of the
//! normalised render) and `DIR/metrics.json`: per view and mean PSNR and SSIM, computed on both
//! images divided by the model's white level and clipped to [0, 1] (DESIGN.md, `metrics`).
//! `scene2nerf eval MODEL RENDER_DIR -o DIR` on a transient model scores the render folder's
//! held-out views instead (histogram correlation, relative L1, log PSNR, arrival error, and
//! direct/indirect PSNR/SSIM against the exact split; `nerf::transient::evaluate`).

use std::path::PathBuf;

use anyhow::Result;

use scene2nerf::nerf::{evaluate, transient};

#[derive(clap::Args)]
pub struct Args {
    /// A model written by `scene2nerf train`.
    pub model: PathBuf,
    /// The transforms json of the views to evaluate (e.g. transforms_test.json); for a
    /// transient model, a render folder.
    pub transforms: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Evaluate every k-th view only (1 = all).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Transient models: view i is held out (and scored) when i % N == 1; 1 scores every view.
    #[arg(long, default_value_t = 2)]
    pub holdout_every: usize,
}

pub fn run(args: Args) -> Result<()> {
    if transient::checkpoint::is_transient_model(&args.model) {
        anyhow::ensure!(args.holdout_every >= 1, "--holdout-every must be at least 1");
        let split = transient::data::Split { holdout_every: args.holdout_every };
        let m = transient::evaluate::evaluate(&args.model, &args.transforms, &args.output, split)?;
        let db = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2} dB"));
        println!(
            "{} views: median histogram correlation {:.4}, relative L1 {:.4}, log PSNR {:.2} dB, \
             arrival error {:.2} bins; direct {} (SSIM {}), indirect {} (SSIM {}); {}",
            m.views.len(),
            m.mean.median_correlation,
            m.mean.relative_l1,
            m.mean.log_psnr,
            m.mean.arrival_error_bins,
            db(m.mean.direct_psnr),
            m.mean.direct_ssim.map_or("-".into(), |v| format!("{v:.4}")),
            db(m.mean.indirect_psnr),
            m.mean.indirect_ssim.map_or("-".into(), |v| format!("{v:.4}")),
            args.output.join("metrics.json").display()
        );
        return Ok(());
    }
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

//! `scene2nerf separate RENDER_DIR -o OUT_DIR [--method NAME] [options]`: direct and indirect
//! images from transient renders (or SPAD output), with their error against the exact split.
//! `--compare` runs every method and prints the table a paper would print. The work is in
//! `transient::batch`; this file parses and validates the flags.

use std::path::PathBuf;

use anyhow::{ensure, Result};
use clap::ValueEnum;

use scene2nerf::transient::batch::{self, SeparateOptions};
use scene2nerf::transient::footprint::Footprint;
use scene2nerf::transient::gmm::Mixture;
use scene2nerf::transient::separation::{Detector, Method};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum MethodName {
    /// The paper's heuristic: the highest bin and the K after it.
    PeakWindow,
    /// First return above a noise-aware threshold, window mirrored about the half-maximum centre.
    FirstReturn,
    /// The first-return window with the neighbourhood's median length, minus the indirect ramp
    /// under its falling half.
    SpatialWindow,
    /// From the first arrival to the end of the footprint's depth range (the neighbours' latest
    /// first arrival, or the pulse's own mirrored end), minus the indirect ramp under it.
    Footprint,
    /// The footprint window, minus the indirect light under it taken bin by bin from the 8
    /// neighbours at the same time (the best; the default).
    FootprintNeighbours,
    /// Flying with Photons' Gaussian mixture: components at or before the direct return.
    GaussianMixture,
}

#[derive(clap::Args)]
pub struct Args {
    /// A render folder (render.json + view folders), clean or written by `scene2nerf spad`.
    pub render_dir: PathBuf,
    /// Where the images and separation.json go.
    #[arg(short, long)]
    pub output: PathBuf,
    /// The separation method; `peak-window` with the default --after/--before is the paper's.
    #[arg(long, value_enum, default_value = Method::DEFAULT.name())]
    pub method: MethodName,
    /// peak-window: bins after the peak counted as direct.
    #[arg(long, default_value_t = 5)]
    pub after: usize,
    /// peak-window: bins before the peak counted as direct.
    #[arg(long, default_value_t = 0)]
    pub before: usize,
    /// first-return/spatial-window/footprint(-neighbours): a bin is signal above this many noise σ (SPAD input).
    #[arg(long, default_value_t = Detector::default().threshold_sigmas)]
    pub threshold_sigmas: f64,
    /// first-return/spatial-window/footprint(-neighbours): ... and above this fraction of the pixel's highest bin.
    #[arg(long, default_value_t = Detector::default().relative_threshold)]
    pub relative_threshold: f64,
    /// first-return/spatial-window/footprint(-neighbours): a dip of this fraction below the top ends the climb.
    #[arg(long, default_value_t = Detector::default().prominence)]
    pub prominence: f64,
    /// first-return/spatial-window/footprint(-neighbours): half-width in bins of the box filter used for detection
    /// [default: 0 for clean renders; for SPAD output the jitter's σ in bins, at least 1].
    #[arg(long)]
    pub smooth_bins: Option<usize>,
    /// spatial-window: neighbourhood radius in pixels ((2r+1)² pixels).
    #[arg(long, default_value_t = Method::SPATIAL_RADIUS)]
    pub radius: usize,
    /// gaussian-mixture: Gaussians fitted to each histogram.
    #[arg(long, default_value_t = Mixture::default().components)]
    pub components: usize,
    /// Undo pile-up with Coates' correction first (SPAD output simulated with --pile-up).
    #[arg(long)]
    pub coates: bool,
    /// Run every method into OUT_DIR/compare/<method>/, print a table, write OUT_DIR/compare.json.
    #[arg(long)]
    pub compare: bool,
    /// Separate the views whose render is complete and skip the others (listed in
    /// separation.json), instead of failing on them: for a render still running.
    #[arg(long)]
    pub complete_only: bool,
    /// No per-view progress lines.
    #[arg(long, short)]
    pub quiet: bool,
}

/// `sensor_sigma_bins`: the SPAD's timing jitter σ in bins, None for a clean render.
fn detector(args: &Args, sensor_sigma_bins: Option<f64>) -> Result<Detector> {
    ensure!(args.threshold_sigmas.is_finite() && args.threshold_sigmas >= 0.0, "--threshold-sigmas must be ≥ 0");
    ensure!(
        args.relative_threshold.is_finite() && (0.0..1.0).contains(&args.relative_threshold),
        "--relative-threshold must be in [0, 1)"
    );
    ensure!(args.prominence.is_finite() && (0.0..1.0).contains(&args.prominence), "--prominence must be in [0, 1)");
    Ok(Detector {
        threshold_sigmas: args.threshold_sigmas,
        relative_threshold: args.relative_threshold,
        prominence: args.prominence,
        // Noise is averaged over about one jitter σ, the width below which the pulse's shape is
        // already blurred; a clean render is not smoothed at all.
        smooth_bins: args.smooth_bins.unwrap_or_else(|| sensor_sigma_bins.map_or(0, |s| (s.round() as usize).max(1))),
    })
}

pub fn run(args: Args) -> Result<()> {
    let render = scene2nerf::transient::layout::RenderDir::open(&args.render_dir)?;
    let sigma_bins = render.sensor.map(|s| s.jitter_opl / render.bin_width_opl);
    let detector = detector(&args, sigma_bins)?;
    ensure!(args.components >= 1, "--components must be at least 1");
    let jitter_bins = sigma_bins.unwrap_or(0.0);
    let all = [
        Method::PeakWindow { after: args.after, before: args.before },
        Method::FirstReturn(detector),
        Method::SpatialWindow { detector, radius: args.radius },
        Method::Footprint(Footprint { detector, jitter_bins }),
        Method::FootprintNeighbours(Footprint { detector, jitter_bins }),
        Method::GaussianMixture(Mixture { components: args.components, jitter_bins, ..Mixture::default() }),
    ];
    if args.compare {
        let rows = batch::compare(&args.render_dir, &args.output, &all, args.coates, args.complete_only, !args.quiet)?;
        print!("{}", batch::compare_table(&rows));
        return Ok(());
    }
    let method = match args.method {
        MethodName::PeakWindow => all[0],
        MethodName::FirstReturn => all[1],
        MethodName::SpatialWindow => all[2],
        MethodName::Footprint => all[3],
        MethodName::FootprintNeighbours => all[4],
        MethodName::GaussianMixture => all[5],
    };
    let options = SeparateOptions { method, coates: args.coates };
    let report = batch::separate_render(&args.render_dir, &args.output, &options, args.complete_only, !args.quiet)?;
    if !report.views_incomplete.is_empty() {
        eprintln!("skipped {} incomplete views: {}", report.views_incomplete.len(), report.views_incomplete.join(", "));
    }
    let db = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2} dB"));
    println!(
        "{}: {} views, mean direct PSNR {}, indirect PSNR {}, {:.3} s; wrote {}",
        report.method,
        report.views.len(),
        db(report.mean.direct_psnr),
        db(report.mean.indirect_psnr),
        report.seconds_total,
        args.output.join("separation.json").display()
    );
    Ok(())
}

//! `scene2nerf spad RENDER_DIR -o NOISY_DIR [--photons P] [--jitter-ps S] [--dark-rate R]
//! [--pile-up] [--rep-rate HZ] [--cycles N] [--seed S]`: clean transient renders → what a SPAD
//! camera records, in the same layout (render.json gains a `spad` section), so that `separate`
//! runs on it unchanged. The model is documented in `transient::spad`.

use std::path::PathBuf;

use anyhow::Result;

use scene2nerf::transient::batch;
use scene2nerf::transient::spad::SpadOptions;

#[derive(clap::Args)]
pub struct Args {
    /// A clean render folder (render.json + view folders).
    pub render_dir: PathBuf,
    /// Where the noisy render goes.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Photon budget: mean detected signal photons per pixel over all views.
    #[arg(long, default_value_t = SpadOptions::default().photons)]
    pub photons: f64,
    /// Gaussian timing jitter σ in picoseconds (OPL = σ · c, scene units metres).
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ps: f64,
    /// Dark count rate per pixel in counts per second.
    #[arg(long, default_value_t = 0.0)]
    pub dark_rate: f64,
    /// Simulate pile-up: at most one detection per laser cycle (undo with `separate --coates`).
    #[arg(long)]
    pub pile_up: bool,
    /// Laser repetition rate in Hz (the time window must fit in one period).
    #[arg(long, default_value_t = SpadOptions::default().rep_rate_hz)]
    pub rep_rate: f64,
    /// Laser cycles in the acquisition (sets dark counts and the per-cycle flux for pile-up).
    #[arg(long, default_value_t = SpadOptions::default().cycles)]
    pub cycles: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No per-view progress lines.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(args: Args) -> Result<()> {
    let options = SpadOptions {
        photons: args.photons,
        jitter_ps: args.jitter_ps,
        dark_rate_hz: args.dark_rate,
        pile_up: args.pile_up,
        rep_rate_hz: args.rep_rate,
        cycles: args.cycles,
        seed: args.seed,
    };
    let report = batch::spad_render(&args.render_dir, &args.output, &options, !args.quiet)?;
    println!(
        "spad: {} views simulated, {} already done; gain {:.4e} counts per unit, {:.3e} dark counts a bin; {:.3} s; \
            wrote {}",
        report.views_simulated,
        report.views_skipped,
        report.sensor.gain,
        report.sensor.dark_counts_per_bin,
        report.seconds,
        args.output.display()
    );
    Ok(())
}

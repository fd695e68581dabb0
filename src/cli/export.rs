//! `scene2nerf export RUN_DIR --format F -o OUT`: a run's datasets for external NeRF tools.

use std::path::PathBuf;

use anyhow::Result;
use scene2nerf::pipeline::export;

#[derive(clap::Args)]
pub struct Args {
    /// A folder written by `scene2nerf run`.
    pub run_dir: PathBuf,
    /// nerf-synthetic, instant-ngp or nerfstudio.
    #[arg(long)]
    pub format: String,
    /// Output folder: OUT/direct and OUT/indirect, each with transforms_{train,test}.json.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let flavor = export::parse_flavor(&args.format)?;
    let written = export::export(&args.run_dir, flavor, &args.output)?;
    for e in &written {
        println!("{}/{}: {} frames", e.component, e.split, e.frames);
    }
    println!("wrote {}", args.output.display());
    Ok(())
}

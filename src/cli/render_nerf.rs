//! `scene2nerf render-nerf MODEL --poses POSES -o DIR`: novel views of a trained model at any
//! poses. POSES is a transforms json (NeRF convention); each frame's resolution comes from
//! `--width/--height`, else the json's `w`/`h`, else the frame's image when it exists. Writes
//! `DIR/<name>.exr` (dataset units), `DIR/<name>.png` (as `eval` does) and
//! `DIR/<name>_depth.exr` (expected depth along the ray, scene units; 0 where transparent).

use std::path::PathBuf;

use anyhow::{ensure, Context, Result};

use scene2nerf::io::{self, Image};
use scene2nerf::nerf::{checkpoint, dataset};

#[derive(clap::Args)]
pub struct Args {
    pub model: PathBuf,
    /// The poses to render (a transforms json).
    #[arg(long)]
    pub poses: PathBuf,
    #[arg(short, long)]
    pub output: PathBuf,
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
}

pub fn run(args: Args) -> Result<()> {
    let (model, _) = checkpoint::load(&args.model)?;
    let cameras = dataset::cameras_with_intrinsics(&args.poses, args.width, args.height)?;
    std::fs::create_dir_all(&args.output).with_context(|| format!("creating {}", args.output.display()))?;
    for camera in &cameras {
        ensure!(camera.intrinsics.width > 0 && camera.intrinsics.height > 0, "camera {}: empty image size", camera.name);
        let rendered = model.render_view(camera);
        super::eval::write_outputs(&args.output, &camera.name, &rendered.colour, model.white_level, model.hdr)?;
        let depth: Image = rendered.depth;
        io::write_exr(&args.output.join(format!("{}_depth.exr", camera.name)), &depth)?;
        eprintln!("{}: {}×{}, {} samples", camera.name, camera.intrinsics.width, camera.intrinsics.height, rendered.samples);
    }
    println!("rendered {} views into {}", cameras.len(), args.output.display());
    Ok(())
}

//! `scene2nerf render-nerf MODEL --poses POSES -o DIR`: novel views of a trained model at any
//! poses, in any pose format the converters crate reads (Blender JSON, Mitsuba XML, Mitsuba
//! 15-vectors, NeRF-synthetic, instant-ngp, nerfstudio; detected as `scene2nerf convert` does).
//! For a transforms json each frame's resolution comes from `--width/--height`, else the json's
//! `w`/`h`, else the frame's image when it exists; for the other formats from the file, scaled
//! to `--width/--height` when given. Writes
//! `DIR/<name>.exr` (dataset units), `DIR/<name>.png` (as `eval` does) and
//! `DIR/<name>_depth.exr` (expected depth along the ray, scene units; 0 where transparent).
//! A transient model (`train --transient`) writes a render folder instead (render.json and
//! `view_NNNN/` with transient.npy, steady, direct_gt and indirect_gt EXRs: the layout of
//! `render/mod.rs`, see `nerf::transient::evaluate`), which `separate` and the rest read.

use std::path::PathBuf;

use anyhow::{ensure, Context, Result};

use scene2nerf::converters::{self, Camera, Format};
use scene2nerf::io::{self, Image};
use scene2nerf::nerf::{checkpoint, dataset, transient};

/// `camera` with its intrinsics scaled to the requested size (the field of view is kept).
fn resize(mut camera: Camera, width: Option<u32>, height: Option<u32>) -> Camera {
    let k = camera.intrinsics;
    let (w, h) = match (width, height) {
        (Some(w), Some(h)) => (w, h),
        (Some(w), None) => (w, (w as u64 * k.height as u64 / k.width.max(1) as u64) as u32),
        (None, Some(h)) => ((h as u64 * k.width as u64 / k.height.max(1) as u64) as u32, h),
        (None, None) => return camera,
    };
    let (sx, sy) = (w as f64 / k.width.max(1) as f64, h as f64 / k.height.max(1) as f64);
    camera.intrinsics = converters::Intrinsics {
        width: w,
        height: h,
        fl_x: k.fl_x * sx,
        fl_y: k.fl_y * sy,
        cx: k.cx * sx,
        cy: k.cy * sy,
    };
    camera
}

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
    let cameras = read_cameras(&args)?;
    if transient::checkpoint::is_transient_model(&args.model) {
        let (model, _) = transient::checkpoint::load(&args.model)?;
        let source = format!("{} at the poses of {}", args.model.display(), args.poses.display());
        transient::evaluate::write_render_folder(&model, &cameras, &args.output, &source)?;
        println!("rendered {} transient views into {}", cameras.len(), args.output.display());
        return Ok(());
    }
    let (model, _) = checkpoint::load(&args.model)?;
    std::fs::create_dir_all(&args.output).with_context(|| format!("creating {}", args.output.display()))?;
    for camera in &cameras {
        ensure!(
            camera.intrinsics.width > 0 && camera.intrinsics.height > 0,
            "camera {}: empty image size",
            camera.name
        );
        let rendered = model.render_view(camera);
        scene2nerf::nerf::evaluate::write_outputs(
            &args.output,
            &camera.name,
            &rendered.colour,
            model.white_level,
            model.hdr,
        )?;
        let depth: Image = rendered.depth;
        io::write_exr(&args.output.join(format!("{}_depth.exr", camera.name)), &depth)?;
        eprintln!(
            "{}: {}×{}, {} samples",
            camera.name, camera.intrinsics.width, camera.intrinsics.height, rendered.samples
        );
    }
    println!("rendered {} views into {}", cameras.len(), args.output.display());
    Ok(())
}

/// The cameras of `--poses`, sized as the module documentation says.
fn read_cameras(args: &Args) -> Result<Vec<Camera>> {
    let format = converters::formats::detect(&args.poses)?;
    let cameras = match format {
        Format::NerfSynthetic | Format::InstantNgp => {
            dataset::cameras_with_intrinsics(&args.poses, args.width, args.height)?
        }
        _ => {
            let options =
                converters::formats::ReadOptions { image_size: args.width.zip(args.height), ..Default::default() };
            let cams = converters::formats::read(&args.poses, format, &options)?;
            cams.into_iter().map(|c| resize(c, args.width, args.height)).collect()
        }
    };
    Ok(cameras)
}

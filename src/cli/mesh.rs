//! `scene2nerf mesh MODEL -o mesh.ply|mesh.obj [--resolution R] [--threshold T]`: the
//! isosurface σ = T of a trained model's density (scene units⁻¹) on an R³ lattice over its
//! scene box (`nerf::mesh`). The default T is ln 2 / step: a march step is half opaque there.

use std::path::PathBuf;

use anyhow::{ensure, Result};

use scene2nerf::nerf::{checkpoint, mesh};

#[derive(clap::Args)]
pub struct Args {
    pub model: PathBuf,
    /// Output mesh: .ply (binary) or .obj.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Lattice cells a side of the scene box.
    #[arg(long, default_value_t = 128)]
    pub resolution: usize,
    /// Density of the surface (scene units⁻¹).
    #[arg(long)]
    pub threshold: Option<f32>,
}

pub fn run(args: Args) -> Result<()> {
    ensure!((2..=1024).contains(&args.resolution), "--resolution must be in 2..=1024, got {}", args.resolution);
    let ext = scene2nerf::io::extension(&args.output);
    ensure!(ext == "ply" || ext == "obj", "{}: the mesh must be .ply or .obj", args.output.display());
    let (model, _) = checkpoint::load(&args.model)?;
    let threshold = args.threshold.unwrap_or_else(|| mesh::default_threshold(&model));
    ensure!(threshold.is_finite() && threshold > 0.0, "--threshold must be a positive density");
    let density = mesh::sample_density(&model, args.resolution);
    let scene = model.config.scene;
    let m = mesh::extract(&density, args.resolution, threshold, |u| scene.to_world(u));
    mesh::write(&args.output, &m)?;
    println!("{}: {} vertices, {} triangles at density {threshold}", args.output.display(), m.vertices.len(), m.triangles.len());
    Ok(())
}

//! `scene2nerf mesh MODEL -o mesh.ply|mesh.obj [--resolution R] [--threshold T]`: the
//! isosurface σ = T of a trained model's density (scene units⁻¹) on an R³ lattice over its
//! scene box (`nerf::mesh`). The default T is ln 2 / step, where a march step is half opaque, or
//! for a field that nowhere reaches it the 99.5th percentile of the lattice's densities (see
//! `mesh::default_threshold`); the rule taken is printed. A transient model (`train --transient`)
//! is meshed from its shared density the same way.

use std::path::PathBuf;

use anyhow::{ensure, Result};

use scene2nerf::nerf::{checkpoint, mesh, transient};

#[derive(clap::Args)]
pub struct Args {
    pub model: PathBuf,
    /// Output mesh: .ply (binary) or .obj.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Lattice cells a side of the scene box.
    #[arg(long, default_value_t = 128)]
    pub resolution: usize,
    /// Density of the surface (scene units⁻¹). Default: ln 2 / march step (a step half opaque),
    /// or the 99.5th percentile of the lattice's densities when the field is nowhere that dense.
    #[arg(long)]
    pub threshold: Option<f32>,
}

pub fn run(args: Args) -> Result<()> {
    ensure!((2..=1024).contains(&args.resolution), "--resolution must be in 2..=1024, got {}", args.resolution);
    let ext = scene2nerf::io::extension(&args.output);
    ensure!(ext == "ply" || ext == "obj", "{}: the mesh must be .ply or .obj", args.output.display());
    if let Some(t) = args.threshold {
        ensure!(t.is_finite() && t > 0.0, "--threshold must be a positive density, got {t}");
    }
    // A transient model's density is the steady field's (shared by its direct and indirect
    // parts): it is meshed the same way.
    let (density, step, scene) = if transient::checkpoint::is_transient_model(&args.model) {
        let (model, _) = transient::checkpoint::load(&args.model)?;
        let base = &model.config.base;
        (mesh::sample_field_density(&model.field, &model.params, args.resolution), base.render.march.step, base.scene)
    } else {
        let (model, _) = checkpoint::load(&args.model)?;
        (mesh::sample_density(&model, args.resolution), model.config.render.march.step, model.config.scene)
    };
    let (threshold, rule) = match args.threshold {
        Some(t) => (t, "--threshold"),
        None => mesh::default_threshold_for_step(step, &density),
    };
    let m = mesh::extract(&density, args.resolution, threshold, |u| scene.to_world(u));
    mesh::write(&args.output, &m)?;
    println!(
        "{}: {} vertices, {} triangles at density {threshold} ({rule})",
        args.output.display(),
        m.vertices.len(),
        m.triangles.len()
    );
    Ok(())
}

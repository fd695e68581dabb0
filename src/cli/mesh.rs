//! `scene2nerf mesh MODEL -o mesh.ply|mesh.obj [--resolution R] [--threshold T] [--score SCENE]`:
//! the isosurface σ = T of a trained model's density (scene units⁻¹) on an R³ lattice over its
//! scene box, or over the cube of it holding `--region` (with `--score`, the region it is scored
//! in): the resolution goes where the mesh is looked at (`nerf::mesh::LatticeCube`). The default
//! T is ln 2 / step, where a march step is half opaque, or for a field that nowhere reaches it the
//! 99.5th percentile of the lattice's densities (see `mesh::default_threshold`); the rule taken is
//! printed. A transient model (`train --transient`) is meshed from its shared density the same
//! way.
//!
//! `--score SCENE` scores the mesh against the scene's own triangles (any scene `render` reads,
//! loaded by the same loader, `-D` as there; `nerf::mesh_score`): Chamfer distance and F-score
//! at `--f-threshold` (a fraction, 1 % by default) of the object's box diagonal, the object being
//! `--object`'s shapes or the whole scene, both surfaces clipped to `--region` (default: the
//! object's box grown by a tenth of its diagonal on every side, `mesh_score::object_region`).
//! The scores are printed and written to `--score-json` when given.

use std::path::PathBuf;

use anyhow::{ensure, Context, Result};
use glam::DVec3;

use scene2nerf::nerf::mesh;
use scene2nerf::nerf::mesh_score::{self, ScoreOptions};

#[derive(clap::Args)]
pub struct Args {
    pub model: PathBuf,
    /// Output mesh: .ply (binary) or .obj.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Lattice cells a side of the cube it spans: the scene box, or the cube holding --region
    /// (with --score, its default region) when one is given.
    #[arg(long, default_value_t = 128)]
    pub resolution: usize,
    /// Density of the surface (scene units⁻¹). Default: ln 2 / march step (a step half opaque),
    /// or the 99.5th percentile of the lattice's densities when the field is nowhere that dense.
    #[arg(long)]
    pub threshold: Option<f32>,
    /// Score the mesh against this scene's triangles (Mitsuba XML, OBJ, PLY, glTF/GLB).
    #[arg(long, value_name = "SCENE")]
    pub score: Option<PathBuf>,
    /// With --score: the shapes whose bounding box sets the F-score's scale, comma-separated
    /// (default: the whole scene).
    #[arg(long, requires = "score")]
    pub object: Option<String>,
    /// With --score: the F-score's distance threshold as a fraction of the object's box diagonal.
    #[arg(long, default_value_t = mesh_score::DEFAULT_THRESHOLD_OF_DIAGONAL, requires = "score")]
    pub f_threshold: f64,
    /// The box to mesh, as X0,Y0,Z0,X1,Y1,Z1 in scene units: the lattice spans the smallest cube
    /// holding it (inside the scene box). With --score, also the box both surfaces are clipped
    /// to (default: the object's box grown by a tenth of its diagonal on every side).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub region: Option<Vec<f64>>,
    /// With --score: sample points on each surface.
    #[arg(long, default_value_t = mesh_score::DEFAULT_POINTS, requires = "score")]
    pub points: usize,
    /// With --score: the samples' seed.
    #[arg(long, default_value_t = 0, requires = "score")]
    pub seed: u64,
    /// With --score: set the Mitsuba scene's `$NAME` (repeatable), as `render -D` does.
    #[arg(short = 'D', value_name = "NAME=VALUE", requires = "score")]
    pub define: Vec<String>,
    /// With --score: also write the scores as JSON here.
    #[arg(long, requires = "score")]
    pub score_json: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    ensure!((2..=1024).contains(&args.resolution), "--resolution must be in 2..=1024, got {}", args.resolution);
    let ext = scene2nerf::io::extension(&args.output);
    ensure!(ext == "ply" || ext == "obj", "{}: the mesh must be .ply or .obj", args.output.display());
    if let Some(t) = args.threshold {
        ensure!(t.is_finite() && t > 0.0, "--threshold must be a positive density, got {t}");
    }
    ensure!(
        args.f_threshold.is_finite() && args.f_threshold > 0.0,
        "--f-threshold must be a positive fraction of the diagonal, got {}",
        args.f_threshold
    );
    ensure!(args.points >= 1, "--points must be at least 1");
    let region = match &args.region {
        Some(v) => {
            ensure!(v.len() == 6, "--region must be six numbers X0,Y0,Z0,X1,Y1,Z1, got {}", v.len());
            let (lo, hi) = (DVec3::new(v[0], v[1], v[2]), DVec3::new(v[3], v[4], v[5]));
            ensure!(
                lo.is_finite() && hi.is_finite() && lo.cmplt(hi).all(),
                "--region must be X0,Y0,Z0,X1,Y1,Z1 with each lower corner below the upper"
            );
            Some((lo, hi))
        }
        None => None,
    };
    // The scene is loaded before anything is written, so that a bad scene leaves no mesh behind.
    let reference = match &args.score {
        Some(path) => {
            let defines = scene2nerf::converters::mitsuba::parse_defines(&args.define)?;
            let scene =
                scene2nerf::scene::load(path, &defines).with_context(|| format!("loading {}", path.display()))?;
            ensure!(!scene.is_empty(), "{}: the scene has no triangles to score against", path.display());
            let (lo, hi) = match &args.object {
                None => scene.bounds(),
                Some(names) => object_bounds(&scene, names).with_context(|| format!("{}", path.display()))?,
            };
            let box_region = mesh_score::object_region(lo.as_dvec3(), hi.as_dvec3());
            Some((mesh_score::scene_triangles(&scene), (hi - lo).as_dvec3().length(), box_region))
        }
        None => None,
    };
    // The lattice spans the region the mesh is looked at: --region, or with --score the region
    // it is scored in; the whole scene box otherwise. A transient model's density is the steady
    // field's (shared by its direct and indirect parts): it is meshed the same way.
    let lattice = region.or(reference.as_ref().map(|r| r.2)).map(|(lo, hi)| [lo.to_array(), hi.to_array()]);
    let (m, threshold, rule) = mesh::extract_model(&args.model, args.resolution, lattice, args.threshold)?;
    let score = match &reference {
        Some((triangles, diagonal, object_region)) => {
            let region = region.unwrap_or(*object_region);
            let options = ScoreOptions { points: args.points, seed: args.seed, threshold: args.f_threshold * diagonal };
            let score = mesh_score::score(&mesh_score::mesh_triangles(&m), triangles, Some(region), &options)
                .with_context(|| format!("scoring the mesh against {}", args.score.as_ref().unwrap().display()))?;
            Some(score)
        }
        None => None,
    };
    mesh::write(&args.output, &m)?;
    println!(
        "{}: {} vertices, {} triangles at density {threshold} ({rule})",
        args.output.display(),
        m.vertices.len(),
        m.triangles.len()
    );
    if let Some(s) = score {
        let chamfer = s.chamfer.map_or_else(|| "- (no surface in the region)".to_string(), |c| format!("{c:.6}"));
        println!(
            "against {}: Chamfer {chamfer} scene units, F-score {:.4} (precision {:.4}, recall {:.4}) at {:.6} \
             ({} of the object's box diagonal), {} points a surface, seed {}",
            args.score.as_ref().unwrap().display(),
            s.f_score,
            s.precision,
            s.recall,
            s.threshold,
            args.f_threshold,
            s.points,
            s.seed
        );
        if let Some(path) = &args.score_json {
            scene2nerf::io::write_json_atomic(path, &s)?;
        }
    }
    Ok(())
}

/// The box of the named shapes (comma-separated), as `run --object` fits cameras to.
fn object_bounds(scene: &scene2nerf::scene::Scene, names: &str) -> Result<(glam::Vec3, glam::Vec3)> {
    let (mut lo, mut hi) = (glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY));
    for name in names.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let mesh = scene.mesh(name).with_context(|| {
            let all: Vec<&str> = scene.meshes.iter().map(|m| m.name.as_str()).collect();
            format!("no shape named {name:?} (shapes: {})", all.join(", "))
        })?;
        let (a, b) = mesh.bounds();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    ensure!(lo.cmple(hi).all(), "--object names no shape");
    Ok((lo, hi))
}

//! `scene2nerf sweep`: N cameras around a centre, or fitted to an object of a scene, written in
//! any pose format (the outputs of `convert`, see `cli/convert.rs`).
//!
//! Stage: flags (and for `--fit`, a scene file) in, a pose file out; the placement maths is
//! `scene2nerf_converters::sweep`. `--fit SCENE [--object NAME] [--margin M]` takes the
//! object's world bounding box (all objects when no name is given): its centre is the sweep
//! centre and the distance is the one at which the box's bounding sphere, enlarged by M
//! (default 1.1), just fits the smaller field of view — so the object fills the frame from
//! every direction. The box comes from the blender JSON's object boxes (Blender Z-up world) or
//! from the scene loader's meshes for Mitsuba XML, OBJ, PLY and glTF (their own world, Y up).
//! `--up` defaults to the input's convention: z for blender JSON and for `--center`, y otherwise.

// `!(x > 0.0)` rejects NaN together with out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use glam::DVec3;
use scene2nerf_converters::formats::Format;
use scene2nerf_converters::sweep::{self, Pattern, Up};

use super::convert::{parse_format, write_output, OutputArgs};

#[derive(clap::Args)]
pub struct Args {
    /// Number of cameras.
    #[arg(long)]
    pub count: usize,
    /// Output format (see `convert --to`).
    #[arg(long, value_parser = parse_format)]
    pub to: Format,
    /// Output file; a folder for mitsuba-xml with --template (one scene per camera) and for the
    /// NeRF formats with --split-every (transforms_train.json, transforms_test.json).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The point the cameras look at, X,Y,Z.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "fit")]
    pub center: Option<String>,
    /// Camera distance R, or RX,RY,RZ per world axis (an elliptical sweep).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "fit")]
    pub radius: Option<String>,
    /// Fit to an object of this scene (blender JSON, Mitsuba XML, OBJ, PLY, glTF/GLB).
    #[arg(long)]
    pub fit: Option<PathBuf>,
    /// The object to fit (default: the whole scene).
    #[arg(long, requires = "fit")]
    pub object: Option<String>,
    /// Margin for --fit: 1 = the bounding sphere touches the frame.
    #[arg(long, default_value_t = 1.1, requires = "fit")]
    pub margin: f64,
    /// ring | arc | spiral | hemisphere | random.
    #[arg(long, default_value = "ring", value_parser = parse_pattern)]
    pub pattern: Pattern,
    /// Start of the azimuth range, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub start_angle: f64,
    /// End of the azimuth range, degrees.
    #[arg(long, default_value_t = 360.0, allow_hyphen_values = true)]
    pub end_angle: f64,
    /// Elevation in degrees (ring/arc: 30; spiral: the start, 0; hemisphere: the lowest, 0;
    /// random: the lowest, −90).
    #[arg(long, allow_hyphen_values = true)]
    pub elevation: Option<f64>,
    /// Highest / final elevation (spiral: 80; hemisphere and random: 90).
    #[arg(long, allow_hyphen_values = true)]
    pub elevation_end: Option<f64>,
    /// World up axis, z or y (default: the input's convention, see the module docs).
    #[arg(long, value_parser = parse_up)]
    pub up: Option<Up>,
    /// Horizontal field of view in degrees (default: Blender's 50 mm on 36 mm, 39.6°).
    #[arg(long)]
    pub fov: Option<f64>,
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    #[arg(long, default_value_t = 800)]
    pub height: u32,
    /// Seed of the random pattern.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub out: OutputArgs,
}

fn parse_vec3(s: &str) -> Result<DVec3, String> {
    let n: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("\"{t}\" is not a number")))
        .collect::<Result<_, _>>()?;
    match n.as_slice() {
        [x, y, z] if n.iter().all(|v| v.is_finite()) => Ok(DVec3::new(*x, *y, *z)),
        _ => Err(format!("expected X,Y,Z (three finite numbers), got \"{s}\"")),
    }
}

fn parse_radius(s: &str) -> Result<DVec3, String> {
    let v = if s.contains(',') {
        parse_vec3(s)?
    } else {
        DVec3::splat(s.trim().parse::<f64>().map_err(|_| format!("\"{s}\" is not a number"))?)
    };
    if !(v.min_element() > 0.0) || !v.is_finite() {
        return Err(format!("radius must be positive and finite, got \"{s}\""));
    }
    Ok(v)
}

fn parse_pattern(s: &str) -> Result<Pattern, String> {
    Pattern::parse(s).ok_or_else(|| format!("unknown pattern \"{s}\" (ring, arc, spiral, hemisphere, random)"))
}

fn parse_up(s: &str) -> Result<Up, String> {
    match s.to_ascii_lowercase().as_str() {
        "z" => Ok(Up::Z),
        "y" => Ok(Up::Y),
        _ => Err(format!("--up must be z or y, got \"{s}\"")),
    }
}

/// The world box of the object (or of the whole scene) and the scene's up convention.
fn scene_box(path: &std::path::Path, object: Option<&str>) -> Result<((DVec3, DVec3), Up)> {
    if scene2nerf::io::extension(path) == "json" {
        let file = scene2nerf_converters::blender::read(path)?;
        let objects: Vec<_> = match object {
            Some(name) => file.objects.iter().filter(|o| o.name == name).collect(),
            None => file.objects.iter().collect(),
        };
        if objects.is_empty() {
            let names: Vec<&str> = file.objects.iter().map(|o| o.name.as_str()).collect();
            match object {
                Some(n) => bail!("{}: no object named {n:?} (objects: {})", path.display(), names.join(", ")),
                None => bail!("{}: the file has no objects with boxes to fit", path.display()),
            }
        }
        let lo = objects.iter().fold(DVec3::INFINITY, |a, o| a.min(o.world_min));
        let hi = objects.iter().fold(DVec3::NEG_INFINITY, |a, o| a.max(o.world_max));
        return Ok(((lo, hi), Up::Z));
    }
    let scene =
        scene2nerf::scene::load(path, &[]).with_context(|| format!("loading {} to fit the sweep", path.display()))?;
    let (lo, hi) = match object {
        Some(name) => match scene.mesh(name) {
            Some(m) if !m.positions.is_empty() => m.bounds(),
            _ => {
                let names: Vec<&str> = scene.meshes.iter().map(|m| m.name.as_str()).collect();
                bail!("{}: no mesh named {name:?} with vertices (meshes: {})", path.display(), names.join(", "));
            }
        },
        None => {
            if scene.meshes.iter().all(|m| m.positions.is_empty()) {
                bail!("{}: the scene has no geometry to fit", path.display());
            }
            scene.bounds()
        }
    };
    Ok(((lo.as_dvec3(), hi.as_dvec3()), Up::Y))
}

pub fn run(args: Args) -> Result<()> {
    let defaults = sweep::Options::default();
    let fov_x_deg = args.fov.unwrap_or(defaults.fov_x_deg);
    // Second stage of argument handling: validated here so that bad values are errors of the
    // command (exit 1, with the value quoted), not usage errors.
    let center = args.center.as_deref().map(parse_vec3).transpose().map_err(|e| anyhow::anyhow!("--center: {e}"))?;
    let radius = args.radius.as_deref().map(parse_radius).transpose().map_err(|e| anyhow::anyhow!("--radius: {e}"))?;
    let (center, radii, input_up) = match (&args.fit, center, radius) {
        (Some(path), _, _) => {
            if !(args.margin > 0.0) {
                bail!("--margin must be positive, got {}", args.margin);
            }
            let ((lo, hi), up) = scene_box(path, args.object.as_deref())?;
            let half_diagonal = 0.5 * (hi - lo).length();
            if !(half_diagonal > 0.0) {
                bail!("{}: the object's box is a single point; nothing to fit", path.display());
            }
            let d = sweep::fit_distance(half_diagonal, fov_x_deg, args.width, args.height, args.margin);
            eprintln!(
                "fit: box {:?} … {:?}, centre {:?}, distance {d:.6}",
                lo.to_array(),
                hi.to_array(),
                (0.5 * (lo + hi)).to_array()
            );
            (0.5 * (lo + hi), DVec3::splat(d), up)
        }
        (None, Some(c), Some(r)) => (c, r, Up::Z),
        _ => bail!("give either --center X,Y,Z with --radius R (or RX,RY,RZ), or --fit SCENE"),
    };
    let opts = sweep::Options {
        count: args.count,
        center,
        radii,
        pattern: args.pattern,
        start_deg: args.start_angle,
        end_deg: args.end_angle,
        elevation_deg: args.elevation,
        elevation_end_deg: args.elevation_end,
        up: args.up.unwrap_or(input_up),
        fov_x_deg,
        width: args.width,
        height: args.height,
        seed: args.seed,
        prefix: defaults.prefix,
    };
    let cameras = sweep::sweep(&opts)?;
    let written = write_output(args.to, &cameras, &args.output, &args.out)
        .with_context(|| format!("writing {} as {}", args.output.display(), args.to))?;
    eprintln!("{} camera(s) → {}: {}", cameras.len(), args.to, written.join(", "));
    Ok(())
}

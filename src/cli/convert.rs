//! `scene2nerf convert INPUT --to FORMAT -o OUTPUT`: any pose format to any other.
//!
//! Stage: pose files in (blender JSON, Mitsuba XML, 15-number vectors, transforms.json), pose
//! files out; the maths lives in `scene2nerf_converters`. Outputs are computed completely in
//! memory first and then written atomically, so a failure leaves no output file behind.
//!
//! Output layout by format:
//! - blender, mitsuba-vec: one file `OUTPUT`;
//! - mitsuba-xml: without `--template`, one sensors-only scene `OUTPUT`; with `--template
//!   scene.xml`, a folder `OUTPUT/` with one complete scene per camera (`<camera>.xml`), the
//!   template's sensor replaced and everything else kept;
//! - nerf-synthetic, instant-ngp, nerfstudio: `OUTPUT` is a `.json` file, or a folder that gets
//!   `transforms.json`; with `--split-every K`, a folder with `transforms_train.json` (views
//!   0, K, 2K, …) and `transforms_test.json` (the rest), frames in `./train/`, `./test/`;
//!   for nerfstudio instead one `transforms.json` of all views whose `train_filenames`,
//!   `val_filenames` and `test_filenames` give that split (nerfstudio opens `DIR/transforms.json`
//!   and would split a one-split file again).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use scene2nerf_converters::axes::{Axis, AxisConversion};
use scene2nerf_converters::formats::{self, Format, ReadOptions};
use scene2nerf_converters::{mitsuba, Camera};

use scene2nerf::io::write_bytes_atomic;

#[derive(clap::Args)]
pub struct Args {
    /// The pose file to read.
    pub input: PathBuf,
    /// Output format: blender, mitsuba-xml, mitsuba-vec, nerf-synthetic, instant-ngp, nerfstudio.
    #[arg(long, value_parser = parse_format)]
    pub to: Format,
    /// Output file; a folder for mitsuba-xml with --template (one scene per camera) and for the
    /// NeRF formats with --split-every (transforms_train.json, transforms_test.json).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Input format (default: detected from the extension and content).
    #[arg(long, value_parser = parse_format)]
    pub from: Option<Format>,
    #[command(flatten)]
    pub out: OutputArgs,
    /// Image width: the size of NeRF-synthetic input images (which the file does not store),
    /// else the output size (intrinsics scaled to it).
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height (see --width).
    #[arg(long)]
    pub height: Option<u32>,
    /// World-axis conversion preset: `blender-to-y-up` ((x, y, z) ↦ (x, z, −y), what Blender's
    /// OBJ and glTF exporters write) or `y-up-to-blender` (its inverse).
    #[arg(long, conflicts_with_all = ["forward", "up"])]
    pub axes: Option<String>,
    /// Target forward axis for Blender's +Y (X, Y, Z, -X, -Y, -Z), as Blender's exporters.
    #[arg(long, requires = "up", allow_hyphen_values = true)]
    pub forward: Option<String>,
    /// Target up axis for Blender's +Z.
    #[arg(long, requires = "forward", allow_hyphen_values = true)]
    pub up: Option<String>,
    /// Leave Blender ORTHO cameras out (the pose formats are pinhole) instead of failing.
    #[arg(long)]
    pub skip_ortho: bool,
    /// A Mitsuba `$name` value for the input scene, NAME=VALUE (repeatable), like `mitsuba -D`.
    #[arg(short = 'D', value_name = "NAME=VALUE")]
    pub define: Vec<String>,
}

/// The output options `convert` and `sweep` share.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct OutputArgs {
    /// A Mitsuba scene whose sensor is replaced per camera (mitsuba-xml output: one complete
    /// scene per camera in the output folder).
    #[arg(long)]
    pub template: Option<PathBuf>,
    /// NeRF outputs: every K-th view (from 0) to transforms_train.json, the rest to
    /// transforms_test.json (K = 2 is the paper's split); nerfstudio: one transforms.json
    /// with the split in train_filenames / val_filenames / test_filenames.
    #[arg(long, value_name = "K")]
    pub split_every: Option<usize>,
    /// `$name` values for the template scene, NAME=VALUE (repeatable).
    #[arg(long = "template-define", value_name = "NAME=VALUE")]
    pub template_define: Vec<String>,
}

pub fn parse_format(s: &str) -> Result<Format, String> {
    Format::parse(s).ok_or_else(|| format!("unknown pose format \"{s}\" (one of {})", formats::names()))
}

fn axis(s: &str) -> Result<Axis> {
    Axis::parse(s).with_context(|| format!("unknown axis {s:?} (X, Y, Z, -X, -Y, -Z)"))
}

pub fn run(args: Args) -> Result<()> {
    let from = match args.from {
        Some(f) => f,
        None => formats::detect(&args.input)?,
    };
    let conversion = match (&args.axes, &args.forward, &args.up) {
        (Some(p), _, _) => Some(match p.as_str() {
            "blender-to-y-up" => AxisConversion::blender_to_y_up(),
            "y-up-to-blender" => AxisConversion::blender_to_y_up().inverse(),
            other => bail!("unknown --axes preset {other:?} (blender-to-y-up, y-up-to-blender)"),
        }),
        (None, Some(f), Some(u)) => Some(AxisConversion::from_blender(axis(f)?, axis(u)?)?),
        _ => None,
    };
    let size = match (args.width, args.height) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Some((w, h)),
        (None, None) => None,
        _ => bail!("--width and --height go together and must be positive"),
    };
    let opts = ReadOptions {
        image_size: if from.flavor() == Some(scene2nerf_converters::nerf::Flavor::NerfSynthetic) { size } else { None },
        overrides: mitsuba::parse_defines(&args.define)?,
        skip_ortho: args.skip_ortho,
    };
    let mut cameras = formats::read(&args.input, from, &opts)
        .with_context(|| format!("reading {} as {from}", args.input.display()))?;
    if cameras.is_empty() {
        bail!("{}: no cameras to convert", args.input.display());
    }
    if let Some(c) = conversion {
        cameras = cameras.iter().map(|cam| c.camera(cam)).collect();
    }
    if let (Some((w, h)), true) = (size, opts.image_size.is_none()) {
        for c in &mut cameras {
            resize(c, w, h);
        }
    }
    let written = write_output(args.to, &cameras, &args.output, &args.out)
        .with_context(|| format!("writing {} as {}", args.output.display(), args.to))?;
    eprintln!("{} camera(s) {from} → {}: {}", cameras.len(), args.to, written.join(", "));
    Ok(())
}

/// Scales a camera's intrinsics to a `w × h` image of the same view.
fn resize(c: &mut Camera, w: u32, h: u32) {
    let k = &mut c.intrinsics;
    let (sx, sy) = (w as f64 / k.width as f64, h as f64 / k.height as f64);
    k.fl_x *= sx;
    k.cx *= sx;
    k.fl_y *= sy;
    k.cy *= sy;
    k.width = w;
    k.height = h;
}

/// Writes `cameras` as `format` to `output` (layouts in the module docs); returns the paths.
pub fn write_output(format: Format, cameras: &[Camera], output: &Path, out: &OutputArgs) -> Result<Vec<String>> {
    // Everything is rendered to strings first: a failure writes nothing.
    let mut files: Vec<(PathBuf, String)> = Vec::new();
    if out.split_every.is_some() && format.flavor().is_none() {
        bail!("--split-every applies to the NeRF formats (nerf-synthetic, instant-ngp, nerfstudio), not {format}");
    }
    if out.template.is_some() && format != Format::MitsubaXml {
        bail!("--template applies to mitsuba-xml output, not {format}");
    }
    match (format, &out.template, out.split_every) {
        (Format::MitsubaXml, Some(template), _) => {
            let defs = mitsuba::parse_defines(&out.template_define)?;
            let doc = mitsuba::parse_file(template, &defs)?;
            let mut seen = std::collections::HashSet::new();
            for (i, c) in cameras.iter().enumerate() {
                let name = scene2nerf_converters::nerf::frame_name(&c.name);
                if !seen.insert(name.clone()) {
                    bail!("camera {i} \"{}\": another camera has the same file name {name}.xml", c.name);
                }
                let text = mitsuba::write::scene_from_template(&doc, c)
                    .map_err(|e| e.for_camera(i, c.name.clone()))
                    .with_context(|| format!("writing a scene from template {}", template.display()))?;
                files.push((output.join(format!("{name}.xml")), text));
            }
        }
        (f, None, Some(k)) => {
            if k == 0 {
                bail!("--split-every must be at least 1");
            }
            let (train, test): (Vec<_>, Vec<_>) = cameras.iter().enumerate().partition(|(i, _)| i % k == 0);
            let strip = |v: Vec<(usize, &Camera)>| v.into_iter().map(|(_, c)| c.clone()).collect::<Vec<_>>();
            let (train, test) = (strip(train), strip(test));
            if output.extension().is_some_and(|e| e == "json") {
                bail!(
                    "with --split-every, -o is a folder (it gets transforms_train.json and transforms_test.json, \
                     or one transforms.json with the split for nerfstudio)"
                );
            }
            if f == Format::Nerfstudio {
                // nerfstudio reads one DIR/transforms.json and takes the split from its lists.
                let json = scene2nerf_converters::nerf::nerfstudio_with_splits(&train, &test)?;
                files.push((output.join("transforms.json"), scene2nerf_converters::json::to_string(&json)));
            } else {
                files.push((output.join("transforms_train.json"), formats::write_string(f, &train, "train")?));
                if !test.is_empty() {
                    files.push((output.join("transforms_test.json"), formats::write_string(f, &test, "test")?));
                }
            }
        }
        (f, None, None) if f.flavor().is_some() => {
            let path = if output.extension().is_some_and(|e| e == "json") {
                output.to_path_buf()
            } else {
                output.join("transforms.json")
            };
            files.push((path, formats::write_string(f, cameras, "images")?));
        }
        (f, _, _) => files.push((output.to_path_buf(), formats::write_string(f, cameras, "images")?)),
    }
    let mut written = Vec::with_capacity(files.len());
    for (path, text) in &files {
        write_bytes_atomic(path, text.as_bytes())?;
        written.push(path.display().to_string());
    }
    if written.len() > 3 {
        let n = written.len();
        written.truncate(2);
        written.push(format!("… ({n} files)"));
    }
    Ok(written)
}

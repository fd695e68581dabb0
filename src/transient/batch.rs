//! Separation and the SPAD model applied to whole render folders, view by view and resumable:
//! a view whose output `view.json` records the same options is not redone.
//!
//! The stage before is a render folder (`render/mod.rs` layout, or `spad`'s output, which has the
//! same layout); `separate_render` writes the folder `pipeline` builds datasets from:
//!
//! ```text
//! OUT/separation.json              method, white level, per view and mean PSNR/SSIM/relative L1
//!                                  of direct and indirect against the exact split, seconds
//! OUT/<view dir>/direct.exr        linear, the render's radiance units (SPAD counts scaled back)
//! OUT/<view dir>/indirect.exr
//! OUT/<view dir>/direct.png, indirect.png   previews: ÷ white level, sRGB (io::write_png_preview)
//! OUT/<view dir>/view.json         written last: {options, result}; marks the view complete
//! ```
//!
//! Cubes are streamed through `cubes::CubeReader` in bands of tile rows (plus the separation
//! method's support radius of halo rows), so memory is bounded by a few bands, not a view;
//! `spad` writes its counts in the compact format, band by band.
//!
//! Every input is checked before anything is written (render.json, every view's completeness and
//! cube shape, the exact images), so bad input leaves no output behind.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::cube::{self, Cube, CubeReader};
use super::layout::{read_done, Done, RenderDir, View, RENDER_JSON};
use super::separation::{self, Method, Noise, Score};
use super::spad::{self, SensorRecord, SpadOptions};
use crate::cubes::{CompactWriter, Layout, COMPACT_NAME, NPY_NAME};
use crate::io::{self, Image};

/// What `separate` does.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeparateOptions {
    pub method: Method,
    /// Undo pile-up with Coates' correction before separating (SPAD output with pile-up only).
    pub coates: bool,
}

/// One view's measurements.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewResult {
    pub index: usize,
    pub name: String,
    pub dir: String,
    /// None when the render has no exact split for this view.
    pub direct: Option<Score>,
    pub indirect: Option<Score>,
    /// Reading the cube, correcting it and separating it (not writing images).
    pub seconds: f64,
}

/// Means over the views that have an exact split.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Means {
    pub views_scored: usize,
    pub direct_psnr: Option<f64>,
    pub indirect_psnr: Option<f64>,
    pub direct_ssim: Option<f64>,
    pub indirect_ssim: Option<f64>,
    pub direct_rel_l1: Option<f64>,
    pub indirect_rel_l1: Option<f64>,
    /// Mean seconds a view.
    pub seconds: f64,
}

/// `OUT/separation.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeparationReport {
    pub method: String,
    pub options: SeparateOptions,
    pub input: PathBuf,
    /// The white level PSNR and SSIM were computed at (separation::white_level), None without gt.
    pub white_level: Option<f32>,
    pub white_level_definition: String,
    pub views: Vec<ViewResult>,
    /// Views skipped because their render was not complete (`--complete-only`).
    pub views_incomplete: Vec<String>,
    pub mean: Means,
    /// Seconds summed over views, including views done by an earlier run.
    pub seconds_total: f64,
}

/// The exact split of one view.
struct Exact {
    direct: Image,
    indirect: Image,
}

/// Reads `name` (an EXR) of a view as a one-channel image of the render's size.
fn read_gt(dir: &Path, name: &str, view: &View, width: usize, height: usize) -> Result<Image> {
    let path = dir.join(name);
    let rgba = io::read_exr(&path).with_context(|| format!("view {}", view.name))?;
    ensure!(
        (rgba.width, rgba.height) == (width, height),
        "view {}: {} is {}×{} but render.json says {width}×{height}",
        view.name,
        path.display(),
        rgba.width,
        rgba.height
    );
    let data: Vec<f32> = rgba.data.chunks_exact(rgba.channels).map(|p| p[0]).collect();
    if let Some(at) = data.iter().position(|v| !v.is_finite()) {
        bail!("view {}: {} pixel (row {}, col {}) is {}", view.name, path.display(), at / width, at % width, data[at]);
    }
    Ok(Image { width, height, channels: 1, data })
}

/// The exact split of every view that has both images (None for the others).
fn read_exact(render: &RenderDir) -> Result<Vec<Option<Exact>>> {
    render
        .views
        .iter()
        .map(|view| {
            let dir = render.view_dir(view);
            let (d, i) = (dir.join("direct_gt.exr"), dir.join("indirect_gt.exr"));
            if !d.is_file() || !i.is_file() {
                return Ok(None);
            }
            Ok(Some(Exact {
                direct: read_gt(&dir, "direct_gt.exr", view, render.width, render.height)?,
                indirect: read_gt(&dir, "indirect_gt.exr", view, render.width, render.height)?,
            }))
        })
        .collect()
}

/// The noise model and the per-pixel conversion of a cube to the render's units.
fn input_transform(render: &RenderDir, coates: bool) -> Result<(Noise, Option<SensorRecord>)> {
    match (render.sensor, coates) {
        (None, true) => bail!(
            "--coates needs SPAD output with pile-up, but {} has no `spad` section (run `scene2nerf spad --pile-up` \
                first)",
            render.root.join(RENDER_JSON).display()
        ),
        (Some(s), true) if !s.options.pile_up => {
            bail!("--coates corrects pile-up, but {} was simulated without --pile-up", render.root.display())
        }
        (None, false) => Ok((Noise::CLEAN, None)),
        (Some(s), _) => Ok((Noise { counts_per_unit: s.gain, background_counts: s.dark_counts_per_bin }, Some(s))),
    }
}

/// Counts → the render's units: (Coates if asked) − dark counts, ÷ gain. Clean cubes pass through.
fn to_radiance(cube: &mut Cube, sensor: Option<&SensorRecord>, coates: bool) {
    let Some(s) = sensor else { return };
    let bins = cube.bins;
    cube.data.par_chunks_mut(bins).for_each(|hist| {
        let corrected: Vec<f64> =
            if coates { spad::coates(hist, s.options.cycles) } else { hist.iter().map(|&v| v as f64).collect() };
        for (v, c) in hist.iter_mut().zip(corrected) {
            *v = ((c - s.dark_counts_per_bin) / s.gain) as f32;
        }
    });
}

/// The checked cube reader of a view.
fn open_cube(render: &RenderDir, view: &View) -> Result<CubeReader> {
    let reader = CubeReader::open(&cube::view_cube(&render.view_dir(view), &view.name)?, &view.name)?;
    reader.expect_dims(render.dims())?;
    Ok(reader)
}

/// Bands of whole tile rows that a view is streamed in: at least `halo` rows each, so that a
/// band's halo lies within its two neighbours.
fn bands(reader: &CubeReader, halo: usize) -> Vec<std::ops::Range<usize>> {
    let tile = reader.band_rows().max(1);
    let band = tile * halo.div_ceil(tile).max(1);
    let height = reader.dims().0;
    (0..height).step_by(band).map(|r0| r0..(r0 + band).min(height)).collect()
}

/// Separates one view streamed band by band: each band of tile rows is split with `halo` rows
/// of its neighbours on either side (the method's support radius), so memory holds three bands,
/// not the view, and the images equal those of the whole cube bit for bit.
fn split_view(
    reader: &CubeReader,
    method: &Method,
    sensor: Option<&SensorRecord>,
    coates: bool,
    noise: &Noise,
) -> Result<(Image, Image)> {
    let (height, width, bins) = reader.dims();
    let halo = method.support_radius();
    let list = bands(reader, halo);
    let (mut direct, mut indirect) = (Image::new(width, height, 1), Image::new(width, height, 1));
    let read = |rows: &std::ops::Range<usize>| -> Result<Cube> {
        let mut band = reader.read_rows(rows.clone())?;
        to_radiance(&mut band, sensor, coates);
        Ok(band)
    };
    let (mut previous, mut current): (Option<Cube>, Cube) = (None, read(&list[0])?);
    for (b, rows) in list.iter().enumerate() {
        let next = list.get(b + 1).map(&read).transpose()?;
        // The band with `halo` rows of each neighbour (fewer at the image's edges).
        let above = previous.as_ref().map_or(0, |p| halo.min(p.height));
        let below = next.as_ref().map_or(0, |n| halo.min(n.height));
        let mut data = Vec::with_capacity((above + current.height + below) * width * bins);
        if let Some(p) = &previous {
            data.extend_from_slice(&p.data[(p.height - above) * width * bins..]);
        }
        data.extend_from_slice(&current.data);
        if let Some(n) = &next {
            data.extend_from_slice(&n.data[..below * width * bins]);
        }
        let window = Cube::from_data(above + current.height + below, width, bins, data)?;
        let (d, i) = separation::split_cube(method, &window, noise);
        let core = above * width..(above + current.height) * width;
        direct.data[rows.start * width..rows.end * width].copy_from_slice(&d.data[core.clone()]);
        indirect.data[rows.start * width..rows.end * width].copy_from_slice(&i.data[core]);
        previous = Some(current);
        match next {
            Some(n) => current = n,
            None => break,
        }
    }
    Ok((direct, indirect))
}

fn mean_of(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = values.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Separates every view of `input` into `out` (see the module docs), printing one line a view
/// when `verbose`. An incomplete view is an error unless `complete_only`, which skips it.
pub fn separate_render(
    input: &Path,
    out: &Path,
    options: &SeparateOptions,
    complete_only: bool,
    verbose: bool,
) -> Result<SeparationReport> {
    let mut render = RenderDir::open(input)?;
    let views_incomplete = if complete_only { render.drop_incomplete()? } else { Vec::new() };
    ensure!(
        fs::canonicalize(input).ok() != fs::canonicalize(out).ok(),
        "the output folder must differ from the render folder {} (separate would overwrite its view.json files)",
        input.display()
    );
    render.check_views()?;
    let (noise, sensor) = input_transform(&render, options.coates)?;
    let exact = read_exact(&render)?;
    let steady: Vec<f32> =
        exact.iter().flatten().flat_map(|e| e.direct.data.iter().zip(&e.indirect.data).map(|(d, i)| d + i)).collect();
    let white = (!steady.is_empty()).then(|| separation::white_level(&steady));
    let options_json = serde_json::to_value(options)?;

    let mut results = Vec::with_capacity(render.views.len());
    for (view, exact) in render.views.iter().zip(&exact) {
        let view_out = out.join(&view.dir);
        let done_path = view_out.join("view.json");
        if let Some(done) = read_done::<ViewResult>(&done_path, &options_json) {
            if verbose {
                eprintln!("view {}: already separated, skipped", view.name);
            }
            results.push(done);
            continue;
        }
        let clock = Instant::now();
        let reader = open_cube(&render, view)?;
        let (direct, indirect) = split_view(&reader, &options.method, sensor.as_ref(), options.coates, &noise)?;
        let seconds = clock.elapsed().as_secs_f64();
        let (direct_score, indirect_score) = match (exact, white) {
            (Some(e), Some(w)) => {
                (Some(separation::score(&direct, &e.direct, w)), Some(separation::score(&indirect, &e.indirect, w)))
            }
            _ => (None, None),
        };
        io::write_exr(&view_out.join("direct.exr"), &direct)?;
        io::write_exr(&view_out.join("indirect.exr"), &indirect)?;
        let preview_white = |img: &Image| white.unwrap_or_else(|| io::quantile(&img.data, 0.99));
        io::write_png_preview(&view_out.join("direct.png"), &direct, preview_white(&direct))?;
        io::write_png_preview(&view_out.join("indirect.png"), &indirect, preview_white(&indirect))?;
        let result = ViewResult {
            index: view.index,
            name: view.name.clone(),
            dir: view.dir.clone(),
            direct: direct_score,
            indirect: indirect_score,
            seconds,
        };
        io::write_json_atomic(&done_path, &Done { options: options_json.clone(), result: result.clone() })?;
        if verbose {
            let db = |s: &Option<Score>| s.and_then(|s| s.psnr).map_or("-".to_string(), |p| format!("{p:.2} dB"));
            eprintln!(
                "view {}: direct {} indirect {} ({seconds:.3} s)",
                view.name,
                db(&direct_score),
                db(&indirect_score)
            );
        }
        results.push(result);
    }

    let scored: Vec<&ViewResult> = results.iter().filter(|r| r.direct.is_some()).collect();
    let pick = |f: fn(&ViewResult) -> Option<f64>| mean_of(scored.iter().map(|r| f(r)));
    let seconds_total: f64 = results.iter().map(|r| r.seconds).sum();
    let mean = Means {
        views_scored: scored.len(),
        direct_psnr: pick(|r| r.direct.and_then(|s| s.psnr)),
        indirect_psnr: pick(|r| r.indirect.and_then(|s| s.psnr)),
        direct_ssim: pick(|r| r.direct.map(|s| s.ssim)),
        indirect_ssim: pick(|r| r.indirect.map(|s| s.ssim)),
        direct_rel_l1: pick(|r| r.direct.and_then(|s| s.rel_l1)),
        indirect_rel_l1: pick(|r| r.indirect.and_then(|s| s.rel_l1)),
        seconds: seconds_total / results.len() as f64,
    };
    let report = SeparationReport {
        method: options.method.name().to_string(),
        options: *options,
        input: input.to_path_buf(),
        white_level: white,
        white_level_definition: format!(
            "the {} quantile of direct_gt + indirect_gt over all views' pixels; PSNR/SSIM on images divided by it and \
                clipped to [0, 1]",
            separation::WHITE_QUANTILE
        ),
        views: results,
        views_incomplete,
        mean,
        seconds_total,
    };
    io::write_json_atomic(&out.join("separation.json"), &report)?;
    Ok(report)
}

/// One row of the `--compare` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompareRow {
    pub method: String,
    pub options: SeparateOptions,
    pub mean: Means,
    pub seconds_total: f64,
}

/// Runs every method on the same renders (each into `out/compare/<method>/`, resumable) and
/// writes `out/compare.json`.
pub fn compare(
    input: &Path,
    out: &Path,
    methods: &[Method],
    coates: bool,
    complete_only: bool,
    verbose: bool,
) -> Result<Vec<CompareRow>> {
    let mut rows = Vec::new();
    for method in methods {
        let options = SeparateOptions { method: *method, coates };
        let report =
            separate_render(input, &out.join("compare").join(method.name()), &options, complete_only, verbose)?;
        rows.push(CompareRow {
            method: report.method,
            options,
            mean: report.mean,
            seconds_total: report.seconds_total,
        });
    }
    io::write_json_atomic(&out.join("compare.json"), &json!({ "input": input, "rows": rows }))?;
    Ok(rows)
}

/// The table `--compare` prints.
pub fn compare_table(rows: &[CompareRow]) -> String {
    let f = |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |x| format!("{x:.digits$}"));
    let mut text = format!(
        "{:<20} {:>12} {:>14} {:>12} {:>14} {:>10}\n",
        "method", "direct PSNR", "indirect PSNR", "direct SSIM", "indirect SSIM", "seconds"
    );
    for r in rows {
        text.push_str(&format!(
            "{:<20} {:>12} {:>14} {:>12} {:>14} {:>10.3}\n",
            r.method,
            f(r.mean.direct_psnr, 2),
            f(r.mean.indirect_psnr, 2),
            f(r.mean.direct_ssim, 4),
            f(r.mean.indirect_ssim, 4),
            r.seconds_total
        ));
    }
    text
}

/// What `spad` measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpadReport {
    pub sensor: SensorRecord,
    pub views_simulated: usize,
    pub views_skipped: usize,
    pub seconds: f64,
}

/// Turns the clean render `input` into SPAD output `out` with the same layout (see spad.rs).
/// Every view must be complete: the photon budget is spread over all of them.
pub fn spad_render(input: &Path, out: &Path, options: &SpadOptions, verbose: bool) -> Result<SpadReport> {
    let clock = Instant::now();
    let render = RenderDir::open(input)?;
    ensure!(
        render.sensor.is_none(),
        "{} is already SPAD output (render.json has a `spad` section): simulate from the clean render",
        input.display()
    );
    ensure!(
        fs::canonicalize(input).ok() != fs::canonicalize(out).ok(),
        "the output folder must differ from the input folder {}",
        input.display()
    );
    render.check_views()?;
    // Every cube is read (and checked) before anything is written, band by band; its total sets
    // the gain.
    let mut total = 0.0f64;
    for view in &render.views {
        let reader = open_cube(&render, view)?;
        for rows in bands(&reader, 0) {
            let band = reader.read_rows(rows.clone())?;
            spad::check_non_negative_from(&band, rows.start).with_context(|| format!("view {}", view.name))?;
            total += band.data.par_iter().map(|&v| v as f64).sum::<f64>();
        }
    }
    let mean_pixel_total = total / (render.views.len() * render.width * render.height) as f64;
    let record = spad::sensor_record(options, render.temporal_bins, render.bin_width_opl, mean_pixel_total)?;
    let record_json = serde_json::to_value(record)?;

    let mut json = render.json.clone();
    json["spad"] = record_json.clone();
    io::write_json_atomic(&out.join(RENDER_JSON), &json)?;
    let (mut simulated, mut skipped) = (0, 0);
    for view in &render.views {
        let (src, dst) = (render.view_dir(view), out.join(&view.dir));
        let done = dst.join("view.json");
        let finished = fs::read_to_string(&done)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .is_some_and(|v| v.get("spad") == Some(&record_json));
        if finished {
            skipped += 1;
            continue;
        }
        copy_view_files(&src, &dst)?;
        simulate_view(&open_cube(&render, view)?, &record, render.bin_width_opl, view, &dst)?;
        let view_json_path = src.join("view.json");
        let mut view_json: Value = serde_json::from_str(
            &fs::read_to_string(&view_json_path).with_context(|| format!("reading {}", view_json_path.display()))?,
        )
        .with_context(|| format!("parsing {}", view_json_path.display()))?;
        ensure!(view_json.is_object(), "{} must hold a JSON object", view_json_path.display());
        view_json["spad"] = record_json.clone();
        io::write_json_atomic(&done, &view_json)?;
        simulated += 1;
        if verbose {
            eprintln!("view {}: simulated", view.name);
        }
    }
    let report = SpadReport {
        sensor: record,
        views_simulated: simulated,
        views_skipped: skipped,
        seconds: clock.elapsed().as_secs_f64(),
    };
    io::write_json_atomic(&out.join("spad.json"), &report)?;
    Ok(report)
}

/// Simulates the sensor on one view band by band into `dst/transient.cube` (counts compress
/// well: they are small integers), atomically; a stale dense cube there is removed.
fn simulate_view(
    reader: &CubeReader,
    record: &SensorRecord,
    bin_width_opl: f64,
    view: &View,
    dst: &Path,
) -> Result<()> {
    let (height, width, bins) = reader.dims();
    let list = bands(reader, 0);
    let band_rows = list[0].len();
    io::atomic_write(&dst.join(COMPACT_NAME), |tmp| {
        let writer = CompactWriter::create(tmp, height, width, bins, (band_rows, width), Layout::DEFAULT)?;
        for rows in &list {
            let clean = reader.read_rows(rows.clone())?;
            let noisy = spad::simulate_rows(&clean, rows.start, record, bin_width_opl, view.index as u64)
                .with_context(|| format!("view {}", view.name))?;
            writer.write_tile(rows.clone(), 0..width, &noisy.data)?;
        }
        writer.finish().map(|_| ())
    })?;
    let stale = dst.join(NPY_NAME);
    if stale.exists() {
        fs::remove_file(&stale).with_context(|| format!("removing stale {}", stale.display()))?;
    }
    Ok(())
}

/// Copies a view's files other than the cube and view.json (exact images, previews) atomically.
fn copy_view_files(src: &Path, dst: &Path) -> Result<()> {
    for entry in fs::read_dir(src).with_context(|| format!("listing {}", src.display()))? {
        let entry = entry?;
        let name = entry.file_name();
        let name_str = name.to_string_lossy();
        if !entry.file_type()?.is_file()
            || name_str == COMPACT_NAME
            || name_str == NPY_NAME
            || name_str == "view.json"
            || name_str.starts_with('.')
        {
            continue;
        }
        let bytes = fs::read(entry.path()).with_context(|| format!("reading {}", entry.path().display()))?;
        io::write_bytes_atomic(&dst.join(&name), &bytes)?;
    }
    Ok(())
}

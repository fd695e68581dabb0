//! One view on disk (the layout of `render/mod.rs`): the cube (`transient.cube`, or
//! `transient.npy` on request; formats in `crate::cubes`) written tile by tile into a temporary
//! file that is renamed into place when complete, the steady, direct and indirect EXRs, their
//! PNG previews, and `view.json` last, atomically, as the mark that the view is complete.
//!
//! The stage before is the integrator (tiles); the stage after is whoever reads the folder
//! (separation, the pipeline). Memory stays bounded by the tiles in flight: a view's H×W×T cube
//! is never held in memory.

use std::fs;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::ProgressBar;
use rayon::prelude::*;

use super::integrator::{tiles, Integrator, Tile, TileResult, TraceStats, ViewCamera};
use crate::cubes::{CubeFormat, CubeWriter, Precision};
use crate::io::{self, Image};

/// What a finished view reports (the body of `view.json` besides its settings).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct ViewReport {
    pub seconds: f64,
    pub stats: TraceStats,
    pub paths_per_second: f64,
    pub rays_per_second: f64,
    /// Means over pixels of the steady, direct and indirect images.
    pub steady_mean: f64,
    pub direct_mean: f64,
    pub indirect_mean: f64,
    /// The white level of the PNG previews (the 99th percentile of the steady image).
    pub preview_white: f32,
    /// The cube's file and its size in bytes.
    #[serde(default)]
    pub cube_file: String,
    #[serde(default)]
    pub cube_bytes: u64,
    /// The precision of the cube's values (float16 is lossy; views written before the option
    /// existed are float32).
    #[serde(default)]
    pub cube_precision: Precision,
}

/// The three images of a view, assembled from tiles.
pub struct ViewImages {
    pub steady: Image,
    pub direct: Image,
    pub indirect: Image,
}

impl ViewImages {
    fn new(width: u32, height: u32) -> ViewImages {
        let blank = Image::new(width as usize, height as usize, 1);
        ViewImages { steady: blank.clone(), direct: blank.clone(), indirect: blank }
    }

    fn put(&mut self, tile: Tile, steady: &[f32], direct: &[f32], indirect: &[f32]) {
        let w = self.steady.width;
        let mut p = 0;
        for row in tile.row0..tile.row1 {
            for col in tile.col0..tile.col1 {
                let at = row as usize * w + col as usize;
                self.steady.data[at] = steady[p];
                self.direct.data[at] = direct[p];
                self.indirect.data[at] = indirect[p];
                p += 1;
            }
        }
    }
}

/// Renders every tile of a view in parallel into `cube` (when given); returns the images and
/// the summed statistics. `progress` advances by each tile's paths; `keep` sees every tile
/// (one at a time) before its histograms are dropped.
pub fn render_tiles(
    integrator: &Integrator,
    camera: &ViewCamera,
    spp: u32,
    seed: u64,
    tile_size: u32,
    cube: Option<&CubeWriter>,
    progress: Option<&ProgressBar>,
    mut keep: impl FnMut(&TileResult) -> Result<()> + Send,
) -> Result<(ViewImages, TraceStats)> {
    let list = tiles(camera.width, camera.height, tile_size);
    let keep = Mutex::new(&mut keep);
    // A tile with its steady, direct and indirect pixels and what tracing it counted.
    type TileImages = (Tile, Vec<f32>, Vec<f32>, Vec<f32>, TraceStats);
    let parts: Vec<TileImages> = list
        .par_iter()
        .map(|&tile| -> Result<_> {
            let result = integrator.render_tile(camera, tile, spp, seed);
            if let Some(cube) = cube {
                let (rows, cols) = (tile.row0 as usize..tile.row1 as usize, tile.col0 as usize..tile.col1 as usize);
                cube.write_tile(rows, cols, &result.transient)?;
            }
            (keep.lock().map_err(|_| anyhow::anyhow!("a tile consumer panicked"))?)(&result)?;
            if let Some(bar) = progress {
                bar.inc(result.stats.paths);
            }
            Ok((tile, result.steady, result.direct, result.indirect, result.stats))
        })
        .collect::<Result<_>>()?;
    let mut images = ViewImages::new(camera.width, camera.height);
    let mut stats = TraceStats::default();
    for (tile, steady, direct, indirect, s) in parts {
        images.put(tile, &steady, &direct, &indirect);
        stats.add(&s);
    }
    Ok((images, stats))
}

/// Renders one view into `dir` with the layout of `render/mod.rs`. `view_json` is the settings
/// object that identifies the render; the report is merged into it and written last.
#[allow(clippy::too_many_arguments)]
pub fn render_view_to_dir(
    integrator: &Integrator,
    camera: &ViewCamera,
    spp: u32,
    seed: u64,
    tile_size: u32,
    dir: &Path,
    (format, precision): (CubeFormat, Precision),
    mut view_json: serde_json::Map<String, serde_json::Value>,
    progress: Option<&ProgressBar>,
) -> Result<ViewReport> {
    fs::create_dir_all(dir).with_context(|| format!("creating folder {}", dir.display()))?;
    // A stale completion mark must go first: if this run dies half-way, the folder must not
    // look complete with new files under an old mark.
    let marker = dir.join("view.json");
    if marker.exists() {
        fs::remove_file(&marker).with_context(|| format!("removing stale {}", marker.display()))?;
    }
    let started = Instant::now();
    let bins = integrator.window().temporal_bins as usize;
    let mut result = None;
    let mut cube_bytes = 0;
    io::atomic_write(&dir.join(format.file_name()), |tmp| {
        let dims = (camera.height as usize, camera.width as usize, bins);
        let cube = CubeWriter::create(tmp, format, precision, dims, (tile_size as usize, tile_size as usize))?;
        result = Some(render_tiles(integrator, camera, spp, seed, tile_size, Some(&cube), progress, |_| Ok(()))?);
        cube_bytes = cube.finish()?;
        Ok(())
    })?;
    // A cube of the other format left by an earlier render is stale now, and readers prefer the
    // compact one.
    let stale = dir.join(format.other().file_name());
    if stale.exists() {
        fs::remove_file(&stale).with_context(|| format!("removing stale {}", stale.display()))?;
    }
    let (images, stats) = result.expect("set by the writer");
    let seconds = started.elapsed().as_secs_f64();

    io::write_exr(&dir.join("steady.exr"), &images.steady)?;
    io::write_exr(&dir.join("direct_gt.exr"), &images.direct)?;
    io::write_exr(&dir.join("indirect_gt.exr"), &images.indirect)?;
    // One white level for the three previews so that they compare by eye.
    let white = io::quantile(&images.steady.data, 0.99);
    io::write_png_preview(&dir.join("steady.png"), &images.steady, white)?;
    io::write_png_preview(&dir.join("direct_gt.png"), &images.direct, white)?;
    io::write_png_preview(&dir.join("indirect_gt.png"), &images.indirect, white)?;

    let mean = |img: &Image| img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len().max(1) as f64;
    let report = ViewReport {
        seconds,
        stats,
        paths_per_second: stats.paths as f64 / seconds.max(1e-9),
        rays_per_second: stats.rays as f64 / seconds.max(1e-9),
        steady_mean: mean(&images.steady),
        direct_mean: mean(&images.direct),
        indirect_mean: mean(&images.indirect),
        preview_white: white,
        cube_file: format.file_name().to_string(),
        cube_bytes,
        cube_precision: precision,
    };
    if let serde_json::Value::Object(body) = serde_json::to_value(&report)? {
        view_json.extend(body);
    }
    io::write_json_atomic(&marker, &view_json)?;
    Ok(report)
}

/// The FNV-1a hash (hex) of the settings' canonical JSON text, stored in `view.json`.
pub fn settings_fingerprint(settings: &serde_json::Value) -> String {
    let h = crate::converters::hash::fnv1a(settings.to_string().as_bytes(), crate::converters::hash::FNV_OFFSET);
    format!("{h:016x}")
}

/// The files a complete view folder has besides `view.json` and its cube.
pub const VIEW_FILES: [&str; 6] =
    ["steady.exr", "direct_gt.exr", "indirect_gt.exr", "steady.png", "direct_gt.png", "indirect_gt.png"];

/// The report of a complete view in `dir` rendered with exactly `settings` into a cube of
/// `format` at `precision`, else None (no `view.json`, other settings, another precision, or a
/// missing file).
pub fn complete_view(
    dir: &Path,
    settings: &serde_json::Value,
    (format, precision): (CubeFormat, Precision),
) -> Option<ViewReport> {
    let text = fs::read_to_string(dir.join("view.json")).ok()?;
    let json: serde_json::Value = serde_json::from_str(&text).ok()?;
    // Compared by fingerprint: floats need not survive a JSON round trip bit for bit.
    if json.get("settings_fingerprint").and_then(|v| v.as_str()) != Some(settings_fingerprint(settings).as_str()) {
        return None;
    }
    if !VIEW_FILES.iter().chain([&format.file_name()]).all(|f| dir.join(f).is_file()) {
        return None;
    }
    let report: ViewReport = serde_json::from_value(json).ok()?;
    (report.cube_precision == precision).then_some(report)
}

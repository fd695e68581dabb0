//! One view on disk (the layout of `render/mod.rs`): `transient.npy` written tile by tile into a
//! preallocated temporary file that is renamed into place when complete, the steady, direct
//! and indirect EXRs, their PNG previews, and `view.json` last, atomically, as the mark that the
//! view is complete. Also the tile reader used to compare against reference cubes.
//!
//! The stage before is the integrator (tiles); the stage after is whoever reads the folder
//! (separation, the pipeline). Memory stays bounded by the tiles in flight: a view's H×W×T cube
//! is never held in memory.

use std::fs::{self, File};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use indicatif::ProgressBar;
use rayon::prelude::*;

use super::integrator::{tiles, Integrator, Tile, TileResult, TraceStats, ViewCamera};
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

/// A float32 H×W×T `.npy` file open for positional tile writes.
pub struct CubeWriter {
    file: Mutex<File>,
    header_len: u64,
    width: u32,
    bins: usize,
    path: PathBuf,
}

impl CubeWriter {
    /// Creates `path` with the `.npy` header of shape (height, width, bins) and its full size
    /// preallocated (sparse where the file system allows).
    pub fn create(path: &Path, width: u32, height: u32, bins: usize) -> Result<CubeWriter> {
        let header = io::npy_header(&[height as usize, width as usize, bins]);
        let mut file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        file.write_all(&header).with_context(|| format!("writing {}", path.display()))?;
        let body = width as u64 * height as u64 * bins as u64 * 4;
        file.set_len(header.len() as u64 + body).with_context(|| format!("preallocating {}", path.display()))?;
        Ok(CubeWriter {
            file: Mutex::new(file),
            header_len: header.len() as u64,
            width,
            bins,
            path: path.to_path_buf(),
        })
    }

    /// Writes a tile's histograms (pixel-major within the tile) at their place in the cube.
    pub fn write_tile(&self, tile: Tile, transient: &[f32]) -> Result<()> {
        let cols = (tile.col1 - tile.col0) as usize;
        let mut bytes = Vec::with_capacity(cols * self.bins * 4);
        let mut file = self.file.lock().map_err(|_| anyhow::anyhow!("a tile writer panicked"))?;
        for (r, row) in (tile.row0..tile.row1).enumerate() {
            bytes.clear();
            for v in &transient[r * cols * self.bins..(r + 1) * cols * self.bins] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            let offset = self.header_len + (row as u64 * self.width as u64 + tile.col0 as u64) * self.bins as u64 * 4;
            file.seek(SeekFrom::Start(offset))
                .and_then(|_| file.write_all(&bytes))
                .with_context(|| format!("writing {}", self.path.display()))?;
        }
        Ok(())
    }

    pub fn finish(self) -> Result<()> {
        let file = self.file.into_inner().map_err(|_| anyhow::anyhow!("a tile writer panicked"))?;
        file.sync_all().with_context(|| format!("flushing {}", self.path.display()))
    }
}

/// A float32 `.npy` cube of shape (H, W, T) or (H, W, T, 1) (Mitsuba's layout) opened for
/// reading tiles.
pub struct CubeReader {
    file: Mutex<File>,
    data_start: u64,
    pub height: usize,
    pub width: usize,
    pub bins: usize,
    path: PathBuf,
}

impl CubeReader {
    pub fn open(path: &Path) -> Result<CubeReader> {
        let mut file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
        let mut head = [0u8; 12];
        file.read_exact(&mut head[..10]).with_context(|| format!("reading {}", path.display()))?;
        ensure!(&head[..6] == b"\x93NUMPY", "{}: not a .npy file", path.display());
        let (len, start) = match head[6] {
            1 => (u16::from_le_bytes([head[8], head[9]]) as usize, 10),
            2 | 3 => {
                file.read_exact(&mut head[10..12])?;
                (u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize, 12)
            }
            v => bail!("{}: unsupported .npy version {v}", path.display()),
        };
        let mut text = vec![0u8; len];
        file.read_exact(&mut text).with_context(|| format!("reading {}", path.display()))?;
        let text = String::from_utf8_lossy(&text);
        ensure!(
            text.contains("'<f4'") && text.contains("False"),
            "{}: expected a little-endian float32 C-order array, header {text}",
            path.display()
        );
        let open = text.find("'shape'").and_then(|at| text[at..].find('(').map(|p| at + p));
        let close = open.and_then(|at| text[at..].find(')').map(|p| at + p));
        let (Some(open), Some(close)) = (open, close) else {
            bail!("{}: malformed .npy shape in {text}", path.display())
        };
        let shape: Vec<usize> = text[open + 1..close]
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().with_context(|| format!("{}: malformed .npy shape {s:?}", path.display())))
            .collect::<Result<_>>()?;
        let (height, width, bins) = match shape.as_slice() {
            [h, w, t] | [h, w, t, 1] => (*h, *w, *t),
            _ => bail!("{}: expected shape (H, W, T) or (H, W, T, 1), found {shape:?}", path.display()),
        };
        let data_start = (start + len) as u64;
        let size = file.metadata()?.len();
        ensure!(
            size == data_start + (height * width * bins * 4) as u64,
            "{}: shape {shape:?} does not match the file size {size}",
            path.display()
        );
        Ok(CubeReader { file: Mutex::new(file), data_start, height, width, bins, path: path.to_path_buf() })
    }

    /// The tile's histograms, pixel-major within the tile (as [`TileResult::transient`]).
    pub fn read_tile(&self, tile: Tile) -> Result<Vec<f32>> {
        let cols = (tile.col1 - tile.col0) as usize;
        let mut out = Vec::with_capacity(tile.pixels() * self.bins);
        let mut bytes = vec![0u8; cols * self.bins * 4];
        let mut file = self.file.lock().map_err(|_| anyhow::anyhow!("a tile reader panicked"))?;
        for row in tile.row0..tile.row1 {
            let offset = self.data_start + ((row as usize * self.width + tile.col0 as usize) * self.bins * 4) as u64;
            file.seek(SeekFrom::Start(offset))
                .and_then(|_| file.read_exact(&mut bytes))
                .with_context(|| format!("reading {}", self.path.display()))?;
            out.extend(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        }
        Ok(out)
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
    let parts: Vec<(Tile, Vec<f32>, Vec<f32>, Vec<f32>, TraceStats)> = list
        .par_iter()
        .map(|&tile| -> Result<_> {
            let result = integrator.render_tile(camera, tile, spp, seed);
            if let Some(cube) = cube {
                cube.write_tile(tile, &result.transient)?;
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
    io::atomic_write(&dir.join("transient.npy"), |tmp| {
        let cube = CubeWriter::create(tmp, camera.width, camera.height, bins)?;
        result = Some(render_tiles(integrator, camera, spp, seed, tile_size, Some(&cube), progress, |_| Ok(()))?);
        cube.finish()
    })?;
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

/// The files a complete view folder has besides `view.json`.
pub const VIEW_FILES: [&str; 7] = [
    "transient.npy",
    "steady.exr",
    "direct_gt.exr",
    "indirect_gt.exr",
    "steady.png",
    "direct_gt.png",
    "indirect_gt.png",
];

/// The report of a complete view in `dir` rendered with exactly `settings`, else None (no
/// `view.json`, other settings, or a missing file).
pub fn complete_view(dir: &Path, settings: &serde_json::Value) -> Option<ViewReport> {
    let text = fs::read_to_string(dir.join("view.json")).ok()?;
    let json: serde_json::Value = serde_json::from_str(&text).ok()?;
    // Compared by fingerprint: floats need not survive a JSON round trip bit for bit.
    if json.get("settings_fingerprint").and_then(|v| v.as_str()) != Some(settings_fingerprint(settings).as_str()) {
        return None;
    }
    if !VIEW_FILES.iter().all(|f| dir.join(f).is_file()) {
        return None;
    }
    serde_json::from_value(json).ok()
}

//! Transient cubes on disk: the compact format `render` and `spad` write by default
//! (`transient.cube`), the dense `.npy` (`transient.npy`, on request, and mitransient's
//! H×W×T×1), and the one reader every consumer streams through, tile by tile.
//!
//! The stage before is the integrator's tiles (`render/output.rs`) or the SPAD model
//! (`transient/batch.rs`); the stages after are separation, SPAD, the report's figures and the
//! time-resolved field, which all read through [`CubeReader`], so no consumer needs to hold a
//! view's whole cube: memory is bounded by the rows asked for.
//!
//! # The compact format (`transient.cube`, little-endian)
//!
//! ```text
//! header   64 bytes: magic "S2NCUBE1", height, width, bins, tile_rows, tile_cols (u32 each),
//!          encoding (u32: 1 = spans + zstd, 2 = spans + byte planes + zstd, 3 = lossy float16
//!          spans + zstd), the FNV-1a hash (u64) of the 32 bytes before it, zeros to 64 bytes
//! chunks   one zstd frame (with its content checksum) a tile of the tile_rows × tile_cols grid
//!          (smaller at the right and bottom edges), in the order the tiles were finished
//! index    one entry a tile, row-major over the grid: offset, compressed length, raw length (u64)
//! trailer  32 bytes: index offset (u64), tile count (u64), FNV-1a hash of the index (u64),
//!          magic "S2NCEND1"
//! ```
//!
//! The hashes and zstd's checksums make a damaged file an error rather than wrong numbers.
//!
//! A chunk's raw bytes are, for its pixels in row-major order within the tile, `first` (u32 a
//! pixel) then `count` (u32 a pixel), then the values of every pixel's bins `first ..
//! first + count` (f32), concatenated. The span runs from a pixel's first to its last bin whose
//! bit pattern is not zero, so `-0.0`, NaN and every other value survive bit for bit and the
//! zeros outside the span are implied; an empty pixel has count 0. Encoding 2 stores the values
//! as four byte planes (every value's byte 0, then every byte 1, ...).
//!
//! Encoding 3 is lossy and only written on request (`render --cube-precision float16`): after
//! the counts, a power-of-two exponent s a pixel (i16), then every span value v as the IEEE
//! half float nearest v · 2^−s (u16), s chosen so that the pixel's largest value lands in
//! [2^14, 2^15). Every bin down to 2^−28 of its pixel's largest is then a normal half float,
//! within 2^−11 (4.9e-4) of its float32 value; the reader returns float32 and
//! [`CubeReader::precision`] says the values were rounded.
//!
//! # Why this layout (`cargo bench --bench cubes`, the README's Benchmarks section)
//!
//! Spans drop the bins before a pixel's first return and after its last light, which are zero,
//! and zstd the zeros inside spans and the values that repeat: at the spp the pipeline renders
//! with, most bins of a span hold a few samples, so the same float recurs. Measured (README,
//! with the load): on the bundled scenes at the quick preset (48×48, 170–546 bins, 256 spp)
//! whole floats take 2.5–4.9 % of the dense size where byte planes take 2.9–5.4 %; on
//! toy_loader at 256×256 with 1000 bins and 32 spp, 0.52 % against 0.69 %; on ten views of
//! the default `run` preset (100×100, 839 bins, 128 spp), 1.55 % against 1.86 % (the same
//! layouts in NumPy over the run's dense cubes). Byte planes split a repeated float into four
//! unrelated byte streams; they win only on converged cubes, where no value repeats but the
//! exponents of neighbouring bins agree: the 262,144-spp Mitsuba references take 50 % as planes
//! and 58 % as floats. zstd level 3 is within 1 % of level 1 in size and level 9 saves 2–4 %,
//! at a half to a third of level 1's write speed per CPU-second; tiles of 32 pixels save up to
//! 2 % over 16 and tiles of 8 cost 2–8 %, so the tile stays the renderer's 16-pixel tile, which
//! also keeps a reader's band (tile rows × width × bins) small. Float16 takes 57–61 % of the
//! float32 cube's bytes (0.32 % of dense at 256×256×1000); as whole halves it is 5–13 % smaller
//! than as two byte planes on the bundled scenes (9 % on the default run's cubes; the planes
//! win on the converged references, 24 % against 30 %).
//!
//! A tile of the render's tile grid is the unit because the renderer finishes tiles in parallel
//! and out of order: each is encoded on its worker thread and appended under a lock, and a
//! reader decodes only the tiles its rows touch.
//!
//! Every size the reader allocates is either what the caller asked for (rows × width × bins)
//! or bytes that actually came out of the file: chunk lengths and the index are checked against
//! the file size first, and a chunk is decompressed incrementally up to its stated raw length.
//! Errors name the view, the file and the byte offset of what is wrong.

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::ops::Range;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{anyhow, bail, ensure, Context, Result};
use rayon::prelude::*;

use crate::io;

/// The compact cube's file name in a view folder.
pub const COMPACT_NAME: &str = "transient.cube";
/// The dense cube's file name in a view folder.
pub const NPY_NAME: &str = "transient.npy";

const MAGIC: &[u8; 8] = b"S2NCUBE1";
const END_MAGIC: &[u8; 8] = b"S2NCEND1";
const HEADER_LEN: u64 = 64;
const TRAILER_LEN: u64 = 32;
const ENTRY_LEN: u64 = 24;

/// The 64-bit FNV-1a hash of `bytes`: cheap, and enough to tell a damaged header or index.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// How a cube is stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CubeFormat {
    /// `transient.cube`: per-pixel spans in zstd-compressed tiles (see the module docs).
    #[default]
    Compact,
    /// `transient.npy`: dense float32 H×W×T, what `np.load` reads.
    Npy,
}

impl CubeFormat {
    /// The file name of a view's cube in this format.
    pub fn file_name(self) -> &'static str {
        match self {
            CubeFormat::Compact => COMPACT_NAME,
            CubeFormat::Npy => NPY_NAME,
        }
    }

    /// The other format (whose stale file a new render removes).
    pub fn other(self) -> CubeFormat {
        match self {
            CubeFormat::Compact => CubeFormat::Npy,
            CubeFormat::Npy => CubeFormat::Compact,
        }
    }
}

/// The cube of a view folder: `transient.cube` when present, else `transient.npy`.
pub fn view_cube(dir: &Path, view: &str) -> Result<PathBuf> {
    [COMPACT_NAME, NPY_NAME]
        .iter()
        .map(|name| dir.join(name))
        .find(|p| p.is_file())
        .ok_or_else(|| anyhow!("view {view}: {} has neither {COMPACT_NAME} nor {NPY_NAME}", dir.display()))
}

/// How a compact chunk stores its span values (the header's `encoding` field).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// Encoding 1: whole little-endian f32 values, lossless.
    Floats,
    /// Encoding 2: the f32 values as four byte planes, lossless.
    BytePlanes,
    /// Encoding 3, lossy: a power-of-two scale a pixel and its values as whole little-endian
    /// IEEE half floats (see the module docs for the error).
    Float16,
}

impl Encoding {
    fn code(self) -> u32 {
        match self {
            Encoding::Floats => 1,
            Encoding::BytePlanes => 2,
            Encoding::Float16 => 3,
        }
    }

    fn from_code(code: u32) -> Option<Encoding> {
        [Encoding::Floats, Encoding::BytePlanes, Encoding::Float16].into_iter().find(|e| e.code() == code)
    }

    /// The precision the reader gets back: float32 exactly, or float16-rounded values.
    pub fn precision(self) -> Precision {
        match self {
            Encoding::Floats | Encoding::BytePlanes => Precision::Float32,
            Encoding::Float16 => Precision::Float16,
        }
    }
}

/// The precision of a compact cube's values, named as NumPy's dtypes and Mitsuba's film
/// `component_format` name them: `float32` (lossless, the default) or `float16` (lossy, opt-in).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    Float32,
    Float16,
}

/// The compact layout's choices; [`Layout::DEFAULT`] is what the writers use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub encoding: Encoding,
    /// The zstd level.
    pub level: i32,
}

impl Layout {
    /// Whole floats and zstd level 1, the smallest and fastest to write of the measured
    /// layouts: see the module docs and `cargo bench --bench cubes`.
    pub const DEFAULT: Layout = Layout { encoding: Encoding::Floats, level: 1 };

    /// The default layout at `precision`: float16 values in place of the float32 ones.
    pub fn with_precision(precision: Precision) -> Layout {
        match precision {
            Precision::Float32 => Layout::DEFAULT,
            Precision::Float16 => Layout { encoding: Encoding::Float16, ..Layout::DEFAULT },
        }
    }
}

/// A transient cube: `data[(row * width + col) * bins + k]` is bin k of pixel (row, col).
#[derive(Clone, Debug, PartialEq)]
pub struct Cube {
    pub height: usize,
    pub width: usize,
    pub bins: usize,
    pub data: Vec<f32>,
}

impl Cube {
    /// A cube of zeros.
    pub fn zeros(height: usize, width: usize, bins: usize) -> Cube {
        Cube { height, width, bins, data: vec![0.0; height * width * bins] }
    }

    /// Wraps `data` (length `height·width·bins`).
    pub fn from_data(height: usize, width: usize, bins: usize, data: Vec<f32>) -> Result<Cube> {
        ensure!(
            data.len() == height * width * bins,
            "a {height}×{width}×{bins} cube needs {} values, got {}",
            height * width * bins,
            data.len()
        );
        Ok(Cube { height, width, bins, data })
    }

    pub fn pixels(&self) -> usize {
        self.height * self.width
    }

    /// The histogram of pixel `index` (= row · width + col).
    pub fn histogram(&self, index: usize) -> &[f32] {
        &self.data[index * self.bins..(index + 1) * self.bins]
    }

    /// Reads the whole cube of view `view` (compact or `.npy`), checks it is `expected` = (H, W, T)
    /// and finite everywhere.
    pub fn read(path: &Path, view: &str, expected: (usize, usize, usize)) -> Result<Cube> {
        let reader = CubeReader::open(path, view)?;
        reader.expect_dims(expected)?;
        reader.read_all()
    }

    /// Writes the cube as a dense H×W×T float32 `.npy`, atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        io::write_npy(path, &[self.height, self.width, self.bins], &self.data)
    }

    /// Fails on the first NaN or ±Inf, naming its pixel and bin; `row0` is the image row of the
    /// cube's first row (non-zero for a band read by [`CubeReader::read_rows`]).
    pub fn check_finite_from(&self, row0: usize) -> Result<()> {
        if let Some(at) = self.data.iter().position(|v| !v.is_finite()) {
            let (pixel, bin) = (at / self.bins, at % self.bins);
            bail!(
                "pixel (row {}, col {}) bin {bin} is {}: transient values must be finite",
                row0 + pixel / self.width,
                pixel % self.width,
                self.data[at]
            );
        }
        Ok(())
    }

    /// Fails on the first NaN or ±Inf, naming its pixel and bin.
    pub fn check_finite(&self) -> Result<()> {
        self.check_finite_from(0)
    }
}

/// The first bin and the number of bins from it to the last bin whose bits are not zero.
fn span(hist: &[f32]) -> (usize, usize) {
    match hist.iter().position(|v| v.to_bits() != 0) {
        None => (0, 0),
        Some(first) => {
            let last = hist.iter().rposition(|v| v.to_bits() != 0).unwrap_or(first);
            (first, last + 1 - first)
        }
    }
}

/// The raw (uncompressed) bytes that `transient` (pixels × `bins`) takes in a compact chunk
/// at `precision`: 8 a pixel for its span (10 with a float16 pixel's scale), 4 a stored value
/// (2 in float16). The compressed chunk is smaller.
pub fn span_bytes(transient: &[f32], bins: usize, precision: Precision) -> u64 {
    transient.chunks_exact(bins.max(1)).map(|h| pixel_bytes(span(h).1, precision)).sum()
}

/// The raw bytes of one pixel whose span stores `count` values at `precision`.
pub fn pixel_bytes(count: usize, precision: Precision) -> u64 {
    let (pixel, value) = match precision {
        Precision::Float32 => (8, 4),
        Precision::Float16 => (10, 2),
    };
    pixel + value * count as u64
}

/// The exponent s a float16 pixel's values are stored under, as v · 2^−s: its largest finite
/// magnitude times 2^−s lies in [2^14, 2^15), an octave below float16's largest value (65504),
/// so that rounding cannot overflow and every value down to 2^−28 of the largest is a normal
/// float16 (relative error at most 2^−11). 0 for a pixel with no finite non-zero value.
fn half_exponent(values: &[f32]) -> i16 {
    let max = values.iter().filter(|v| v.is_finite()).fold(0.0f32, |m, v| m.max(v.abs()));
    if max == 0.0 {
        return 0;
    }
    // max = m · 2^e with m in [0.5, 1); e − 15 lies in −163..=113 for every finite f32.
    let (_, e) = libm::frexpf(max);
    (e - 15) as i16
}

/// The largest error the float16 encoding leaves on `value` in a pixel whose largest finite
/// magnitude is `pixel_max` (see [`half_exponent`]): none on a zero, at most 2^−11 of the value
/// down to 2^−28 of `pixel_max` (a normal half float's rounding), and below that at most
/// 2^−39 of `pixel_max` (half the spacing of the subnormal half floats under a largest value of
/// at least 2^14).
pub fn float16_tolerance(value: f32, pixel_max: f32) -> f64 {
    let (x, max) = (value.abs() as f64, pixel_max.abs() as f64);
    if x == 0.0 {
        0.0
    } else if x >= max * 2f64.powi(-28) {
        x * 2f64.powi(-11)
    } else {
        max * 2f64.powi(-39)
    }
}

/// Appends `values` N-byte values as N planes: every value's byte 0, then every byte 1, ...
fn push_planes<const N: usize>(raw: &mut Vec<u8>, values: usize, stored: impl Iterator<Item = [u8; N]>) {
    let start = raw.len();
    raw.resize(start + N * values, 0);
    let planes = &mut raw[start..];
    for (i, bytes) in stored.enumerate() {
        for (j, byte) in bytes.iter().enumerate() {
            planes[j * values + i] = *byte;
        }
    }
}

/// The raw (uncompressed) bytes of a chunk: firsts, counts (and the float16 scales), then the
/// span values.
fn encode_raw(transient: &[f32], bins: usize, encoding: Encoding) -> Vec<u8> {
    let bins = bins.max(1);
    let spans: Vec<(usize, usize)> = transient.chunks_exact(bins).map(span).collect();
    let values: usize = spans.iter().map(|s| s.1).sum();
    let stored = |p: usize| {
        let (first, count) = spans[p];
        &transient[p * bins + first..p * bins + first + count]
    };
    let mut raw = Vec::with_capacity(10 * spans.len() + 4 * values);
    for s in &spans {
        raw.extend_from_slice(&(s.0 as u32).to_le_bytes());
    }
    for s in &spans {
        raw.extend_from_slice(&(s.1 as u32).to_le_bytes());
    }
    let pixels = 0..spans.len();
    match encoding {
        Encoding::Floats => {
            for v in pixels.flat_map(stored) {
                raw.extend_from_slice(&v.to_le_bytes());
            }
        }
        Encoding::BytePlanes => push_planes(&mut raw, values, pixels.flat_map(stored).map(|v| v.to_le_bytes())),
        Encoding::Float16 => {
            let exponents: Vec<i16> = pixels.clone().map(|p| half_exponent(stored(p))).collect();
            for e in &exponents {
                raw.extend_from_slice(&e.to_le_bytes());
            }
            // Scaling by a power of two is exact in f64, so the float16 rounding is the only error.
            for p in pixels {
                let scale = 2f64.powi(-i32::from(exponents[p]));
                for &v in stored(p) {
                    raw.extend_from_slice(&half::f16::from_f64(v as f64 * scale).to_bits().to_le_bytes());
                }
            }
        }
    }
    raw
}

/// Fills `out` (the tile's pixels × bins, pixel-major, zeros outside spans) from raw chunk bytes;
/// errors say what is inconsistent, the caller adds where.
fn decode_raw(raw: &[u8], pixels: usize, bins: usize, encoding: Encoding, out: &mut [f32]) -> Result<()> {
    let (head, value_bytes) = match encoding {
        Encoding::Float16 => (10, 2),
        Encoding::Floats | Encoding::BytePlanes => (8, 4),
    };
    ensure!(raw.len() >= head * pixels, "{} bytes cannot hold the spans of {pixels} pixels", raw.len());
    let word = |i: usize| u32::from_le_bytes([raw[4 * i], raw[4 * i + 1], raw[4 * i + 2], raw[4 * i + 3]]) as usize;
    let mut values = 0usize;
    for p in 0..pixels {
        let (first, count) = (word(p), word(pixels + p));
        ensure!(
            first.checked_add(count).is_some_and(|end| end <= bins),
            "pixel {p} of the tile claims bins {first}..{} of {bins}",
            first.saturating_add(count)
        );
        values += count;
    }
    let body = &raw[head * pixels..];
    ensure!(
        body.len() == value_bytes * values,
        "the spans hold {values} values but the chunk has {} bytes of them",
        body.len()
    );
    out.fill(0.0);
    let mut i = 0;
    for p in 0..pixels {
        let (first, count) = (word(p), word(pixels + p));
        let dst = &mut out[p * bins + first..p * bins + first + count];
        match encoding {
            Encoding::Floats => {
                for (slot, b) in dst.iter_mut().zip(body[4 * i..].chunks_exact(4)) {
                    *slot = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                }
            }
            Encoding::BytePlanes => {
                for (k, slot) in dst.iter_mut().enumerate() {
                    let at = i + k;
                    *slot =
                        f32::from_le_bytes([body[at], body[values + at], body[2 * values + at], body[3 * values + at]]);
                }
            }
            Encoding::Float16 => {
                let e = i16::from_le_bytes([raw[8 * pixels + 2 * p], raw[8 * pixels + 2 * p + 1]]);
                let scale = 2f64.powi(i32::from(e));
                for (slot, b) in dst.iter_mut().zip(body[2 * i..].chunks_exact(2)) {
                    *slot = (half::f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f64() * scale) as f32;
                }
            }
        }
        i += count;
    }
    Ok(())
}

/// One chunk's place in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Entry {
    offset: u64,
    len: u64,
    raw_len: u64,
}

/// The tile grid of a compact cube.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Grid {
    height: usize,
    width: usize,
    tile_rows: usize,
    tile_cols: usize,
}

impl Grid {
    fn tiles_x(&self) -> usize {
        self.width.div_ceil(self.tile_cols)
    }

    fn tiles_y(&self) -> usize {
        self.height.div_ceil(self.tile_rows)
    }

    /// Rows and columns of tile `i` (row-major over the grid).
    fn rect(&self, i: usize) -> (Range<usize>, Range<usize>) {
        let (ty, tx) = (i / self.tiles_x(), i % self.tiles_x());
        let (r0, c0) = (ty * self.tile_rows, tx * self.tile_cols);
        (r0..(r0 + self.tile_rows).min(self.height), c0..(c0 + self.tile_cols).min(self.width))
    }
}

/// Where a writer's bytes go: a file, or (in tests) anything that can fail like one.
pub trait Sink: Write + Send {}
impl<T: Write + Send> Sink for T {}

struct CompactState {
    out: Box<dyn Sink>,
    written: u64,
    entries: Vec<Option<Entry>>,
}

/// Writes a compact cube tile by tile, from any number of threads.
pub struct CompactWriter {
    state: Mutex<CompactState>,
    grid: Grid,
    bins: usize,
    layout: Layout,
    path: PathBuf,
}

impl CompactWriter {
    /// Creates `path` for a `height × width × bins` cube written in `tile_rows × tile_cols` tiles.
    pub fn create(
        path: &Path,
        height: usize,
        width: usize,
        bins: usize,
        (tile_rows, tile_cols): (usize, usize),
        layout: Layout,
    ) -> Result<CompactWriter> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Self::to_sink(Box::new(BufWriter::new(file)), path, height, width, bins, (tile_rows, tile_cols), layout)
    }

    /// As [`CompactWriter::create`], onto `out`; `path` only names it in errors.
    pub fn to_sink(
        mut out: Box<dyn Sink>,
        path: &Path,
        height: usize,
        width: usize,
        bins: usize,
        (tile_rows, tile_cols): (usize, usize),
        layout: Layout,
    ) -> Result<CompactWriter> {
        let fits = |v: usize| u32::try_from(v).is_ok();
        ensure!(
            [height, width, bins, tile_rows, tile_cols].iter().all(|&v| v > 0 && fits(v)),
            "{}: a compact cube needs sizes between 1 and 2^32 − 1, got {height}×{width}×{bins} in \
             {tile_rows}×{tile_cols} tiles",
            path.display()
        );
        let grid = Grid { height, width, tile_rows, tile_cols };
        let mut header = Vec::with_capacity(HEADER_LEN as usize);
        header.extend_from_slice(MAGIC);
        for v in [height, width, bins, tile_rows, tile_cols, layout.encoding.code() as usize] {
            header.extend_from_slice(&(v as u32).to_le_bytes());
        }
        let hash = fnv1a(&header);
        header.extend_from_slice(&hash.to_le_bytes());
        header.resize(HEADER_LEN as usize, 0);
        out.write_all(&header).with_context(|| format!("writing {}", path.display()))?;
        let tiles = grid.tiles_x() * grid.tiles_y();
        Ok(CompactWriter {
            state: Mutex::new(CompactState { out, written: HEADER_LEN, entries: vec![None; tiles] }),
            grid,
            bins,
            layout,
            path: path.to_path_buf(),
        })
    }

    /// Writes the tile whose rows are `rows` and columns `cols` (one tile of the grid);
    /// `transient` holds its pixels × bins, pixel-major, row-major within the tile.
    pub fn write_tile(&self, rows: Range<usize>, cols: Range<usize>, transient: &[f32]) -> Result<()> {
        let g = self.grid;
        ensure!(
            rows.start.is_multiple_of(g.tile_rows)
                && cols.start.is_multiple_of(g.tile_cols)
                && rows.start < g.height
                && cols.start < g.width,
            "{}: rows {rows:?} cols {cols:?} do not start a tile of the {}×{} grid",
            self.path.display(),
            g.tile_rows,
            g.tile_cols
        );
        let index = rows.start / g.tile_rows * g.tiles_x() + cols.start / g.tile_cols;
        let (want_rows, want_cols) = g.rect(index);
        ensure!(
            (want_rows.clone(), want_cols.clone()) == (rows.clone(), cols.clone())
                && transient.len() == rows.len() * cols.len() * self.bins,
            "{}: tile {index} is rows {want_rows:?} cols {want_cols:?} ({} values), given rows {rows:?} cols {cols:?} \
             ({} values)",
            self.path.display(),
            want_rows.len() * want_cols.len() * self.bins,
            transient.len()
        );
        let raw = encode_raw(transient, self.bins, self.layout.encoding);
        let packed = zstd::bulk::Compressor::new(self.layout.level)
            .and_then(|mut c| {
                c.include_checksum(true)?;
                c.compress(&raw)
            })
            .with_context(|| format!("{}: compressing tile {index}", self.path.display()))?;
        let mut state = self.state.lock().map_err(|_| anyhow!("a cube writer panicked"))?;
        ensure!(state.entries[index].is_none(), "{}: tile {index} written twice", self.path.display());
        state.out.write_all(&packed).with_context(|| format!("writing {}", self.path.display()))?;
        let entry = Entry { offset: state.written, len: packed.len() as u64, raw_len: raw.len() as u64 };
        state.written += entry.len;
        state.entries[index] = Some(entry);
        Ok(())
    }

    /// Writes the index and trailer and flushes; returns the file's size in bytes. Fails when a
    /// tile was never written.
    pub fn finish(self) -> Result<u64> {
        let state = self.state.into_inner().map_err(|_| anyhow!("a cube writer panicked"))?;
        let CompactState { mut out, written, entries } = state;
        let mut tail = Vec::with_capacity(entries.len() * ENTRY_LEN as usize + TRAILER_LEN as usize);
        for (i, entry) in entries.iter().enumerate() {
            let e = entry.with_context(|| format!("{}: tile {i} was never written", self.path.display()))?;
            for v in [e.offset, e.len, e.raw_len] {
                tail.extend_from_slice(&v.to_le_bytes());
            }
        }
        let hash = fnv1a(&tail);
        tail.extend_from_slice(&written.to_le_bytes());
        tail.extend_from_slice(&(entries.len() as u64).to_le_bytes());
        tail.extend_from_slice(&hash.to_le_bytes());
        tail.extend_from_slice(END_MAGIC);
        out.write_all(&tail).and_then(|()| out.flush()).with_context(|| format!("writing {}", self.path.display()))?;
        Ok(written + tail.len() as u64)
    }
}

/// A dense float32 H×W×T `.npy` file open for positional tile writes, preallocated (sparse where
/// the file system allows).
pub struct NpyWriter {
    file: File,
    header_len: u64,
    width: usize,
    bins: usize,
    path: PathBuf,
}

impl NpyWriter {
    pub fn create(path: &Path, height: usize, width: usize, bins: usize) -> Result<NpyWriter> {
        let header = io::npy_header(&[height, width, bins]);
        let mut file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        file.write_all(&header).with_context(|| format!("writing {}", path.display()))?;
        let body = (height as u64 * width as u64)
            .checked_mul(bins as u64 * 4)
            .with_context(|| format!("{}: a {height}×{width}×{bins} cube is too large", path.display()))?;
        file.set_len(header.len() as u64 + body).with_context(|| format!("preallocating {}", path.display()))?;
        Ok(NpyWriter { file, header_len: header.len() as u64, width, bins, path: path.to_path_buf() })
    }

    /// Writes a tile's histograms (pixel-major within the tile) at their place in the cube.
    pub fn write_tile(&self, rows: Range<usize>, cols: Range<usize>, transient: &[f32]) -> Result<()> {
        ensure!(
            cols.end <= self.width && transient.len() == rows.len() * cols.len() * self.bins,
            "{}: a tile of rows {rows:?} cols {cols:?} needs {} values, got {}",
            self.path.display(),
            rows.len() * cols.len() * self.bins,
            transient.len()
        );
        let per_row = cols.len() * self.bins;
        let mut bytes = Vec::with_capacity(per_row * 4);
        for (r, row) in rows.enumerate() {
            bytes.clear();
            for v in &transient[r * per_row..(r + 1) * per_row] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            let offset = self.header_len + ((row * self.width + cols.start) * self.bins * 4) as u64;
            self.file.write_all_at(&bytes, offset).with_context(|| format!("writing {}", self.path.display()))?;
        }
        Ok(())
    }

    pub fn finish(self) -> Result<u64> {
        self.file.sync_all().with_context(|| format!("flushing {}", self.path.display()))?;
        Ok(self.file.metadata().with_context(|| format!("reading {}", self.path.display()))?.len())
    }
}

/// A cube writer of either format, shared by the threads that finish tiles.
pub enum CubeWriter {
    Compact(CompactWriter),
    Npy(NpyWriter),
}

impl CubeWriter {
    /// Creates `path` in `format` at `precision`; the compact format's tiles are
    /// `tile_rows × tile_cols`. The dense `.npy` is float32 only.
    pub fn create(
        path: &Path,
        format: CubeFormat,
        precision: Precision,
        (height, width, bins): (usize, usize, usize),
        tile: (usize, usize),
    ) -> Result<CubeWriter> {
        Ok(match format {
            CubeFormat::Compact => {
                let layout = Layout::with_precision(precision);
                CubeWriter::Compact(CompactWriter::create(path, height, width, bins, tile, layout)?)
            }
            CubeFormat::Npy => {
                ensure!(
                    precision == Precision::Float32,
                    "{}: a dense .npy cube is float32; float16 values need the compact format",
                    path.display()
                );
                CubeWriter::Npy(NpyWriter::create(path, height, width, bins)?)
            }
        })
    }

    pub fn write_tile(&self, rows: Range<usize>, cols: Range<usize>, transient: &[f32]) -> Result<()> {
        match self {
            CubeWriter::Compact(w) => w.write_tile(rows, cols, transient),
            CubeWriter::Npy(w) => w.write_tile(rows, cols, transient),
        }
    }

    /// Completes the file; returns its size in bytes.
    pub fn finish(self) -> Result<u64> {
        match self {
            CubeWriter::Compact(w) => w.finish(),
            CubeWriter::Npy(w) => w.finish(),
        }
    }
}

/// Writes a whole in-memory cube to `path` in `format`, atomically, in bands of `band_rows`
/// full-width rows; returns the file's size.
pub fn write_cube(path: &Path, format: CubeFormat, cube: &Cube, band_rows: usize) -> Result<u64> {
    let mut size = 0;
    io::atomic_write(path, |tmp| {
        let band_rows = band_rows.clamp(1, cube.height.max(1));
        let dims = (cube.height, cube.width, cube.bins);
        let writer = CubeWriter::create(tmp, format, Precision::Float32, dims, (band_rows, cube.width))?;
        let per_row = cube.width * cube.bins;
        (0..cube.height).step_by(band_rows).collect::<Vec<_>>().par_iter().try_for_each(|&r0| {
            let r1 = (r0 + band_rows).min(cube.height);
            writer.write_tile(r0..r1, 0..cube.width, &cube.data[r0 * per_row..r1 * per_row])
        })?;
        size = writer.finish()?;
        Ok(())
    })?;
    Ok(size)
}

enum Source {
    Npy { data_start: u64 },
    Compact { grid: Grid, encoding: Encoding, entries: Vec<Entry> },
}

/// One view's cube opened for reading rows, tiles or pixels, in either format.
pub struct CubeReader {
    file: File,
    source: Source,
    height: usize,
    width: usize,
    bins: usize,
    path: PathBuf,
    view: String,
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

impl CubeReader {
    /// Opens the cube `path` of view `view` (named in every error): compact or `.npy`, told
    /// apart by their magic bytes. Checks the structure (sizes against the file's length)
    /// without reading the values.
    pub fn open(path: &Path, view: &str) -> Result<CubeReader> {
        Self::open_inner(path, view).with_context(|| format!("view {view}: {}", path.display()))
    }

    fn open_inner(path: &Path, view: &str) -> Result<CubeReader> {
        let mut file = File::open(path).context("opening the cube")?;
        let size = file.metadata().context("reading the cube's size")?.len();
        let mut magic = [0u8; 8];
        let got = file.read(&mut magic).context("reading the cube")?;
        file.seek(SeekFrom::Start(0))?;
        let reader = |file, source, (height, width, bins)| CubeReader {
            file,
            source,
            height,
            width,
            bins,
            path: path.to_path_buf(),
            view: view.to_string(),
        };
        if got >= 6 && &magic[..6] == b"\x93NUMPY" {
            let header = io::NpyHeader::read(&mut file, size)?;
            ensure!(header.dtype == io::NpyDtype::F4, "expected float32 ('<f4') values, found {:?}", header.dtype);
            let dims = cube_dims(&header.shape)?;
            return Ok(reader(file, Source::Npy { data_start: header.data_start }, dims));
        }
        ensure!(got == 8 && &magic == MAGIC, "not a transient cube: expected a .npy file or the magic {MAGIC:?}");
        ensure!(
            size >= HEADER_LEN + TRAILER_LEN,
            "truncated: the file ends at byte offset {size}, before its 64-byte header and 32-byte trailer"
        );
        let mut header = [0u8; HEADER_LEN as usize];
        file.read_exact(&mut header).context("reading the header at byte offset 0")?;
        ensure!(
            le_u64(&header, 32) == fnv1a(&header[..32]) && header[40..].iter().all(|&b| b == 0),
            "the header (byte offset 0) is damaged: its hash at byte offset 32 does not match"
        );
        let field = |i: usize| le_u32(&header, 8 + 4 * i) as usize;
        let (height, width, bins, tile_rows, tile_cols, encoding) =
            (field(0), field(1), field(2), field(3), field(4), field(5));
        ensure!(
            [height, width, bins, tile_rows, tile_cols].iter().all(|&v| v > 0),
            "the header (byte offset 8) has a zero size: {height}×{width}×{bins} in {tile_rows}×{tile_cols} tiles"
        );
        let encoding = Encoding::from_code(encoding as u32)
            .with_context(|| format!("unknown encoding {encoding} at byte offset 28 (expected 1, 2 or 3)"))?;
        let grid = Grid { height, width, tile_rows, tile_cols };
        let mut trailer = [0u8; TRAILER_LEN as usize];
        let trailer_at = size - TRAILER_LEN;
        file.read_exact_at(&mut trailer, trailer_at)
            .with_context(|| format!("reading the trailer at byte offset {trailer_at}"))?;
        ensure!(
            &trailer[24..] == END_MAGIC,
            "no trailer at byte offset {trailer_at}: the file is truncated or was not finished"
        );
        let (index_at, count) = (le_u64(&trailer, 0), le_u64(&trailer, 8));
        let tiles = (grid.tiles_x() as u64).checked_mul(grid.tiles_y() as u64).context("tile count overflows")?;
        ensure!(
            count == tiles,
            "the trailer (byte offset {trailer_at}) lists {count} tiles but a {height}×{width} image in \
             {tile_rows}×{tile_cols} tiles has {tiles}"
        );
        let index_len = count.checked_mul(ENTRY_LEN).context("index size overflows")?;
        ensure!(
            index_at >= HEADER_LEN && index_at.checked_add(index_len) == Some(trailer_at),
            "the trailer (byte offset {trailer_at}) puts a {index_len}-byte index at byte offset {index_at}, \
             which does not end where the trailer starts: the file is truncated or corrupt"
        );
        let mut index = vec![0u8; index_len as usize];
        file.read_exact_at(&mut index, index_at)
            .with_context(|| format!("reading the index at byte offset {index_at}"))?;
        ensure!(
            fnv1a(&index) == le_u64(&trailer, 16),
            "the index at byte offset {index_at} is damaged: its hash (trailer, byte offset {}) does not match",
            trailer_at + 16
        );
        let mut entries = Vec::with_capacity(count as usize);
        for i in 0..count as usize {
            let at = i * ENTRY_LEN as usize;
            let e = Entry { offset: le_u64(&index, at), len: le_u64(&index, at + 8), raw_len: le_u64(&index, at + 16) };
            let (rows, cols) = grid.rect(i);
            let pixels = (rows.len() * cols.len()) as u64;
            let max_raw = pixels.checked_mul(8 + 4 * bins as u64);
            ensure!(
                e.offset >= HEADER_LEN
                    && e.offset.checked_add(e.len).is_some_and(|end| end <= index_at)
                    && max_raw.is_some_and(|m| e.raw_len >= 8 * pixels && e.raw_len <= m),
                "index entry {i} (byte offset {}) is corrupt: chunk at byte offset {} of {} bytes ({} raw) does \
                 not fit the file or its {pixels} pixels",
                index_at + at as u64,
                e.offset,
                e.len,
                e.raw_len
            );
            entries.push(e);
        }
        Ok(reader(file, Source::Compact { grid, encoding, entries }, (height, width, bins)))
    }

    /// (height, width, bins).
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.height, self.width, self.bins)
    }

    pub fn format(&self) -> CubeFormat {
        match self.source {
            Source::Npy { .. } => CubeFormat::Npy,
            Source::Compact { .. } => CubeFormat::Compact,
        }
    }

    /// What the values are: float32 as written, or float16-rounded (a lossy compact cube).
    pub fn precision(&self) -> Precision {
        match self.source {
            Source::Npy { .. } => Precision::Float32,
            Source::Compact { encoding, .. } => encoding.precision(),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's size in bytes.
    pub fn file_bytes(&self) -> Result<u64> {
        Ok(self.file.metadata().with_context(|| format!("reading {}", self.path.display()))?.len())
    }

    /// Rows a band should have so that reading bands decodes every tile once: the compact
    /// grid's tile rows, or 16 rows of a `.npy`.
    pub fn band_rows(&self) -> usize {
        match &self.source {
            Source::Compact { grid, .. } => grid.tile_rows,
            Source::Npy { .. } => 16,
        }
    }

    /// Checks that the image is (height, width, bins) = `expected` (what render.json says).
    pub fn expect_dims(&self, expected: (usize, usize, usize)) -> Result<()> {
        ensure!(
            self.dims() == expected,
            "view {}: {} is {}×{}×{} but render.json says height × width × temporal_bins = {} × {} × {}",
            self.view,
            self.path.display(),
            self.height,
            self.width,
            self.bins,
            expected.0,
            expected.1,
            expected.2
        );
        Ok(())
    }

    /// The histograms of rows `rows` (all columns) as a cube of `rows.len()` rows, checked finite.
    pub fn read_rows(&self, rows: Range<usize>) -> Result<Cube> {
        let data = self.read_rect(rows.clone(), 0..self.width)?;
        let cube = Cube { height: rows.len(), width: self.width, bins: self.bins, data };
        cube.check_finite_from(rows.start).with_context(|| format!("view {}: {}", self.view, self.path.display()))?;
        Ok(cube)
    }

    /// The whole cube, checked finite.
    pub fn read_all(&self) -> Result<Cube> {
        self.read_rows(0..self.height)
    }

    /// The histogram of pixel (row, col).
    pub fn pixel(&self, row: usize, col: usize) -> Result<Vec<f32>> {
        self.read_rect(row..row + 1, col..col + 1)
    }

    /// The histograms of the rectangle `rows × cols`, pixel-major and row-major within it.
    pub fn read_rect(&self, rows: Range<usize>, cols: Range<usize>) -> Result<Vec<f32>> {
        ensure!(
            rows.start <= rows.end && rows.end <= self.height && cols.start <= cols.end && cols.end <= self.width,
            "view {}: {}: rows {rows:?} cols {cols:?} are outside its {}×{} pixels",
            self.view,
            self.path.display(),
            self.height,
            self.width
        );
        let bins = self.bins;
        let count = rows.len().checked_mul(cols.len()).and_then(|n| n.checked_mul(bins));
        let count = count.with_context(|| format!("view {}: rows {rows:?} cols {cols:?} overflow", self.view))?;
        // The sizes come from the file's header: checked against the memory limit before the
        // buffer exists, so a header that claims a huge cube is an error, not an abort.
        crate::limits::check_memory(
            format_args!("view {}: {}: rows {rows:?} of the cube", self.view, self.path.display()),
            &[rows.len() as u64, cols.len() as u64, bins as u64],
            4,
        )?;
        let mut out = vec![0.0f32; count];
        match &self.source {
            Source::Npy { data_start } => {
                let mut bytes = vec![0u8; cols.len() * bins * 4];
                for (r, row) in rows.clone().enumerate() {
                    let offset = data_start + ((row * self.width + cols.start) * bins * 4) as u64;
                    self.file.read_exact_at(&mut bytes, offset).with_context(|| {
                        format!(
                            "view {}: {}: reading row {row} at byte offset {offset}",
                            self.view,
                            self.path.display()
                        )
                    })?;
                    let dst = &mut out[r * cols.len() * bins..(r + 1) * cols.len() * bins];
                    for (v, c) in dst.iter_mut().zip(bytes.chunks_exact(4)) {
                        *v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    }
                }
            }
            Source::Compact { grid, encoding, entries } => {
                let (ty0, ty1) = (rows.start / grid.tile_rows, rows.end.div_ceil(grid.tile_rows));
                let (tx0, tx1) = (cols.start / grid.tile_cols, cols.end.div_ceil(grid.tile_cols));
                let wanted: Vec<usize> =
                    (ty0..ty1).flat_map(|ty| (tx0..tx1).map(move |tx| ty * grid.tiles_x() + tx)).collect();
                let decoded: Vec<(usize, Vec<f32>)> = wanted
                    .par_iter()
                    .map(|&i| Ok((i, self.decode_tile(grid, *encoding, &entries[i], i)?)))
                    .collect::<Result<_>>()?;
                let width_out = cols.len();
                for (i, tile) in decoded {
                    let (trows, tcols) = grid.rect(i);
                    for row in trows.start.max(rows.start)..trows.end.min(rows.end) {
                        for col in tcols.start.max(cols.start)..tcols.end.min(cols.end) {
                            let src = ((row - trows.start) * tcols.len() + col - tcols.start) * bins;
                            let dst = ((row - rows.start) * width_out + col - cols.start) * bins;
                            out[dst..dst + bins].copy_from_slice(&tile[src..src + bins]);
                        }
                    }
                }
            }
        }
        Ok(out)
    }

    /// Tile `i`, dense (pixels × bins).
    fn decode_tile(&self, grid: &Grid, encoding: Encoding, e: &Entry, i: usize) -> Result<Vec<f32>> {
        let (rows, cols) = grid.rect(i);
        let pixels = rows.len() * cols.len();
        let place = || {
            format!(
                "view {}: {}: tile {i} (rows {rows:?}, cols {cols:?}) at byte offset {}",
                self.view,
                self.path.display(),
                e.offset
            )
        };
        let mut packed = vec![0u8; e.len as usize];
        self.file.read_exact_at(&mut packed, e.offset).with_context(place)?;
        // Decompressed incrementally, so memory grows with what the chunk really holds, never
        // with what its index entry claims.
        let mut raw = Vec::new();
        zstd::stream::read::Decoder::with_buffer(&packed[..])
            .and_then(|d| d.take(e.raw_len + 1).read_to_end(&mut raw))
            .with_context(|| format!("{}: the compressed chunk is corrupt", place()))?;
        ensure!(
            raw.len() as u64 == e.raw_len,
            "{}: the chunk holds {} bytes but the index says {}",
            place(),
            raw.len(),
            e.raw_len
        );
        let mut out = vec![0.0f32; pixels * self.bins];
        decode_raw(&raw, pixels, self.bins, encoding, &mut out).with_context(place)?;
        Ok(out)
    }
}

/// (H, W, T) of an H×W×T or H×W×T×1 array shape (mitransient writes a trailing channel axis).
pub fn cube_dims(shape: &[usize]) -> Result<(usize, usize, usize)> {
    match shape {
        [h, w, t] | [h, w, t, 1] => Ok((*h, *w, *t)),
        _ => bail!("expected an H×W×T (or H×W×T×1) array, found shape {shape:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
    }

    /// Bits of every value, so that NaN payloads and −0.0 compare exactly.
    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    fn write_compact(path: &Path, cube: &Cube, tile: (usize, usize), layout: Layout) -> u64 {
        let w = CompactWriter::create(path, cube.height, cube.width, cube.bins, tile, layout).unwrap();
        let grid = Grid { height: cube.height, width: cube.width, tile_rows: tile.0, tile_cols: tile.1 };
        // Out of order, as the renderer's threads finish them.
        for i in (0..grid.tiles_x() * grid.tiles_y()).rev() {
            let (rows, cols) = grid.rect(i);
            let mut data = Vec::new();
            for r in rows.clone() {
                for c in cols.clone() {
                    let at = (r * cube.width + c) * cube.bins;
                    data.extend_from_slice(&cube.data[at..at + cube.bins]);
                }
            }
            w.write_tile(rows, cols, &data).unwrap();
        }
        w.finish().unwrap()
    }

    /// A random cube whose histograms are mostly zero with a span of values, some special.
    fn arb_cube() -> impl Strategy<Value = (Cube, (usize, usize))> {
        (1usize..7, 1usize..7, 1usize..20, 1usize..5, 1usize..5).prop_flat_map(|(h, w, t, tr, tc)| {
            let values = prop::collection::vec(
                prop_oneof![
                    4 => Just(0.0f32),
                    1 => Just(-0.0f32),
                    1 => any::<u32>().prop_map(f32::from_bits),
                    3 => 0.0f32..10.0,
                ],
                h * w * t,
            );
            values.prop_map(move |data| (Cube { height: h, width: w, bins: t, data }, (tr, tc)))
        })
    }

    proptest! {
        #[test]
        fn compact_round_trips_bit_for_bit((cube, tile) in arb_cube(), planes in any::<bool>()) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("c.cube");
            let encoding = if planes { Encoding::BytePlanes } else { Encoding::Floats };
            let size = write_compact(&path, &cube, tile, Layout { encoding, level: 1 });
            prop_assert_eq!(size, std::fs::metadata(&path).unwrap().len());
            let reader = CubeReader::open(&path, "v").unwrap();
            prop_assert_eq!(reader.dims(), (cube.height, cube.width, cube.bins));
            let all = reader.read_rect(0..cube.height, 0..cube.width).unwrap();
            prop_assert_eq!(bits(&all), bits(&cube.data));
            let (r, c) = (cube.height / 2, cube.width - 1);
            let at = (r * cube.width + c) * cube.bins;
            prop_assert_eq!(bits(&reader.pixel(r, c).unwrap()), bits(&cube.data[at..at + cube.bins]));
        }

        #[test]
        fn damaged_compact_cubes_fail_cleanly(cut in 0.0f64..1.0, flip in 0.0f64..1.0, bit in 0u8..8) {
            let mut cube = Cube::zeros(5, 6, 12);
            for (i, v) in cube.data.iter_mut().enumerate() {
                *v = if i % 12 > 3 && i % 12 < 9 { (i as f32).sin().abs() } else { 0.0 };
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("c.cube");
            write_compact(&path, &cube, (2, 4), Layout::DEFAULT);
            let good = std::fs::read(&path).unwrap();
            let check = |bytes: &[u8]| -> std::result::Result<(), TestCaseError> {
                std::fs::write(&path, bytes).unwrap();
                let read = CubeReader::open(&path, "view_0007").and_then(|r| r.read_rect(0..5, 0..6));
                match read {
                    // A flip that zstd's frame format ignores (a bit it does not use) may decode
                    // to the original; nothing else may come back.
                    Ok(data) => prop_assert_eq!(bits(&data), bits(&cube.data)),
                    Err(e) => {
                        let text = format!("{e:#}");
                        prop_assert!(text.contains("view_0007") && text.contains("c.cube"), "{}", text);
                        prop_assert!(text.contains("byte offset") || text.contains("not a transient cube"), "{}", text);
                    }
                }
                Ok(())
            };
            let keep = (good.len() as f64 * cut) as usize;
            check(&good[..keep])?;
            let mut flipped = good.clone();
            let at = ((good.len() as f64 * flip) as usize).min(good.len() - 1);
            flipped[at] ^= 1 << bit;
            check(&flipped)?;
        }
    }

    proptest! {
        /// Float16 with a pixel's power-of-two scale, over magnitudes from 2^−120 to 2^120:
        /// every value within [`float16_tolerance`].
        #[test]
        fn float16_cubes_are_within_half_float_rounding(
            (cube, tile) in arb_cube(),
            magnitude in -120i32..120,
        ) {
            let mut cube = cube;
            // Finite values only: NaN and ±Inf have no relative error to bound.
            for v in &mut cube.data {
                let scaled = *v * 2f32.powi(magnitude);
                *v = if scaled.is_finite() { scaled } else { 1.5 };
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("c.cube");
            write_compact(&path, &cube, tile, Layout::with_precision(Precision::Float16));
            let reader = CubeReader::open(&path, "v").unwrap();
            prop_assert_eq!(reader.precision(), Precision::Float16);
            let back = reader.read_rect(0..cube.height, 0..cube.width).unwrap();
            for (h, b) in cube.data.chunks_exact(cube.bins).zip(back.chunks_exact(cube.bins)) {
                let max = h.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                for (&x, &y) in h.iter().zip(b) {
                    let tolerance = float16_tolerance(x, max);
                    prop_assert!((y as f64 - x as f64).abs() <= tolerance, "{} read back as {}", x, y);
                }
            }
        }
    }

    #[test]
    fn lossless_cubes_say_float32_and_npy_refuses_float16() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.cube");
        let mut cube = Cube::zeros(3, 2, 5);
        cube.data[7] = 0.25;
        write_compact(&path, &cube, (2, 2), Layout::DEFAULT);
        assert_eq!(CubeReader::open(&path, "v").unwrap().precision(), Precision::Float32);
        let npy = dir.path().join(NPY_NAME);
        let err = CubeWriter::create(&npy, CubeFormat::Npy, Precision::Float16, (3, 2, 5), (2, 2)).err().unwrap();
        assert!(err.to_string().contains("float16 values need the compact format"), "{err}");
    }

    #[test]
    fn an_unknown_encoding_is_refused_at_its_offset() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.cube");
        write_compact(&path, &Cube::zeros(2, 2, 4), (2, 2), Layout::DEFAULT);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[28] = 9;
        let hash = fnv1a(&bytes[..32]);
        bytes[32..40].copy_from_slice(&hash.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let err = format!("{:#}", CubeReader::open(&path, "view_0001").err().unwrap());
        assert!(err.contains("unknown encoding 9 at byte offset 28") && err.contains("view_0001"), "{err}");
    }

    #[test]
    fn a_truncated_cube_names_the_view_and_the_offset() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.cube");
        write_compact(&path, &Cube::zeros(4, 4, 8), (2, 2), Layout::DEFAULT);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let err = format!("{:#}", CubeReader::open(&path, "view_0003").err().unwrap());
        let trailer_at = bytes.len() - 5 - TRAILER_LEN as usize;
        assert!(err.contains("view view_0003") && err.contains(&format!("byte offset {trailer_at}")), "{err}");
    }

    #[test]
    fn the_mitsuba_fixture_cubes_round_trip_bit_for_bit() {
        for name in ["corner", "plane"] {
            for kind in ["all", "direct"] {
                let npy = fixture(&format!("mitsuba/{name}/transient_{kind}.npy"));
                let dense = io::read_npy(&npy).unwrap();
                let reader = CubeReader::open(&npy, name).unwrap();
                let cube = reader.read_all().unwrap();
                assert_eq!(bits(&cube.data), bits(&dense.data), "{name} {kind}: npy reader");
                let dir = tempfile::tempdir().unwrap();
                let path = dir.path().join(COMPACT_NAME);
                let size = write_cube(&path, CubeFormat::Compact, &cube, 16).unwrap();
                let back = CubeReader::open(&path, name).unwrap().read_all().unwrap();
                assert_eq!(bits(&back.data), bits(&dense.data), "{name} {kind}: compact");
                // These references are 262,144-spp renders, light in nearly every bin: spans save
                // little, and the default layout compresses them to 58 % (the module docs).
                assert!(size < (dense.data.len() * 4) as u64, "{name} {kind}: {size} bytes");
            }
        }
    }

    #[test]
    fn tiles_must_match_the_grid_and_all_be_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.cube");
        let w = CompactWriter::create(&path, 4, 4, 2, (2, 2), Layout::DEFAULT).unwrap();
        assert!(w.write_tile(1..3, 0..2, &[0.0; 8]).is_err());
        assert!(w.write_tile(0..2, 0..2, &[0.0; 7]).is_err());
        w.write_tile(0..2, 0..2, &[0.0; 8]).unwrap();
        assert!(w.write_tile(0..2, 0..2, &[0.0; 8]).is_err());
        let err = w.finish().unwrap_err().to_string();
        assert!(err.contains("tile 1 was never written"), "{err}");
    }

    /// A sink that accepts `room` bytes and then fails as a full disk does.
    struct FullDisk {
        room: usize,
    }

    impl Write for FullDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if buf.len() > self.room {
                return Err(std::io::Error::new(std::io::ErrorKind::StorageFull, "No space left on device"));
            }
            self.room -= buf.len();
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_full_disk_is_an_error_naming_the_file() {
        let path = Path::new("/out/view_0000/transient.cube");
        let w =
            CompactWriter::to_sink(Box::new(FullDisk { room: 80 }), path, 2, 2, 50, (1, 2), Layout::DEFAULT).unwrap();
        let data: Vec<f32> = (0..100).map(|i| (i as f32 * 0.37).sin()).collect();
        let err = w.write_tile(0..1, 0..2, &data).unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("transient.cube") && text.contains("No space left"), "{text}");
    }
}

//! File formats shared by every stage: NumPy `.npy` arrays (float32, C order; [`NpyHeader`] is
//! the crate's one header parser), OpenEXR and PNG images, and atomic writes. Transient cubes
//! (compact or `.npy`) are read and written through `crate::cubes`.
//!
//! Every writer here goes through [`atomic_write`]: the bytes land in a hidden temporary file in
//! the destination's folder, which is renamed over the destination only once complete, so a
//! killed run never leaves a half-written file that a later run would mistake for finished work.
//!
//! Image readers check the size a header claims against the size policy
//! ([`crate::limits`]) and, where the format allows, against the file's length before any
//! pixel memory is allocated.
//!
//! Images are [`Image`]: row-major, row 0 at the top, `channels` interleaved f32 values a pixel.
//! EXR values are linear radiance. PNG values are the 8-bit code values / 255, left in their
//! sRGB encoding, which is how NeRF datasets of PNGs are trained and measured.

use std::fs;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};

/// Writes `path` atomically: `write` fills a temporary file next to it, which is then renamed
/// over `path`. On error the temporary file is removed and `path` is left as it was.
pub fn atomic_write(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = temp_path_for(path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).with_context(|| format!("creating folder {}", dir.display()))?;
    }
    let result = write(&tmp).and_then(|()| {
        fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
    });
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically (see [`atomic_write`]).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write(path, |tmp| fs::write(tmp, bytes).with_context(|| format!("writing {}", tmp.display())))
}

/// Serialises `value` as pretty JSON to `path` atomically.
pub fn write_json_atomic<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("serialising JSON")?;
    text.push('\n');
    write_bytes_atomic(path, text.as_bytes())
}

/// The hidden temporary sibling used by [`atomic_write`]: `dir/.name.PID.tmp`. It keeps the
/// destination's folder so that the final rename never crosses file systems.
fn temp_path_for(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// A dense float32 array read from or written to `.npy`, C (row-major) order.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// The `.npy` version 1.0 header for a little-endian float32 C-order array of `shape`, padded
/// so that the data starts at a multiple of 64 bytes as NumPy writes it.
pub fn npy_header(shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_text}, }}");
    // magic (6) + version (2) + header length (2) + dict + '\n' is a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut header = Vec::with_capacity(10 + dict.len());
    header.extend_from_slice(b"\x93NUMPY\x01\x00");
    header.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    header.extend_from_slice(dict.as_bytes());
    header
}

/// Writes a float32 array of `shape` (C order) to `path` atomically.
pub fn write_npy(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    let count: usize = shape.iter().product();
    ensure!(
        count == data.len(),
        "writing {}: shape {shape:?} holds {count} values but {} were given",
        path.display(),
        data.len()
    );
    atomic_write(path, |tmp| {
        let file = fs::File::create(tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut out = BufWriter::new(file);
        out.write_all(&npy_header(shape))?;
        for v in data {
            out.write_all(&v.to_le_bytes())?;
        }
        out.flush().with_context(|| format!("writing {}", tmp.display()))?;
        Ok(())
    })
}

/// Reads a `.npy` array of little-endian float32 or float64 in C order (float64 is narrowed).
pub fn read_npy(path: &Path) -> Result<Array> {
    let mut bytes = Vec::new();
    fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .with_context(|| format!("reading {}", path.display()))?;
    parse_npy(&bytes).with_context(|| format!("reading {} as .npy", path.display()))
}

/// The element types a `.npy` may hold here.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NpyDtype {
    /// `'<f4'`, little-endian float32.
    F4,
    /// `'<f8'`, little-endian float64.
    F8,
}

impl NpyDtype {
    pub fn size(self) -> usize {
        match self {
            NpyDtype::F4 => 4,
            NpyDtype::F8 => 8,
        }
    }
}

/// A checked `.npy` header: the crate's one parser of it (every reader of `.npy` goes through
/// [`NpyHeader::parse`]). Versions 1.0, 2.0 and 3.0; C order only; the data's length is checked
/// against the shape and the file size before anything of that size is allocated.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    pub dtype: NpyDtype,
    pub shape: Vec<usize>,
    /// Byte offset of the first value.
    pub data_start: u64,
}

impl NpyHeader {
    /// The number of values (the product of the shape, checked for overflow).
    pub fn count(&self) -> Result<usize> {
        self.shape
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(d))
            .with_context(|| format!("shape {:?} has more values than this machine can address", self.shape))
    }

    /// Parses the header at the start of `head` (the file's first bytes, at least the whole
    /// header) of a file of `file_size` bytes.
    pub fn parse(head: &[u8], file_size: u64) -> Result<NpyHeader> {
        ensure!(head.len() >= 10 && &head[..6] == b"\x93NUMPY", "not a .npy file (bad magic)");
        let (len, start) = match head[6] {
            1 => (u16::from_le_bytes([head[8], head[9]]) as u64, 10u64),
            2 | 3 => {
                ensure!(head.len() >= 12, "truncated .npy header");
                (u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as u64, 12)
            }
            v => bail!("unsupported .npy version {v}"),
        };
        ensure!(
            start + len <= file_size,
            "the .npy header claims {len} bytes but the file has only {} after its preamble",
            file_size.saturating_sub(start)
        );
        ensure!(head.len() as u64 >= start + len, "truncated .npy header");
        let text = &head[start as usize..(start + len) as usize];
        ensure!(text.is_ascii(), "the .npy header is not ASCII text");
        let header = std::str::from_utf8(text).context("the .npy header is not text")?;
        let field = |key: &str| -> Result<&str> {
            let at = header.find(&format!("'{key}'")).with_context(|| format!("header has no '{key}'"))?;
            Ok(header[at + key.len() + 2..].trim_start().trim_start_matches(':').trim_start())
        };
        let descr = field("descr")?;
        let dtype = if descr.starts_with("'<f4'") {
            NpyDtype::F4
        } else if descr.starts_with("'<f8'") {
            NpyDtype::F8
        } else {
            bail!("unsupported dtype {}: expected '<f4' or '<f8'", &descr[..descr.find(',').unwrap_or(descr.len())]);
        };
        ensure!(field("fortran_order")?.starts_with("False"), "Fortran-order arrays are not supported");
        let shape_text = field("shape")?;
        ensure!(shape_text.starts_with('('), "malformed shape {shape_text:?}");
        let close = shape_text.find(')').context("malformed shape")?;
        let shape: Vec<usize> = shape_text[1..close]
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<usize>().with_context(|| format!("malformed shape entry {s:?}")))
            .collect::<Result<_>>()?;
        let parsed = NpyHeader { dtype, shape, data_start: start + len };
        let bytes = (parsed.count()? as u64).checked_mul(dtype.size() as u64);
        let body = file_size - parsed.data_start;
        ensure!(
            bytes == Some(body),
            "shape {:?} needs {} bytes of data but the file has {body}",
            parsed.shape,
            bytes.map_or("more than 2^64".to_string(), |b| b.to_string())
        );
        Ok(parsed)
    }

    /// Reads and parses the header of `file` (of `file_size` bytes) from its start, reading no
    /// more than the header.
    pub fn read(file: &mut fs::File, file_size: u64) -> Result<NpyHeader> {
        use std::io::{Seek, SeekFrom};
        file.seek(SeekFrom::Start(0)).context("reading the .npy header")?;
        let mut pre = [0u8; 12];
        let got = Read::by_ref(file).take(12).read(&mut pre).context("reading the .npy header")?;
        let len = match pre[6] {
            1 if got >= 10 => u16::from_le_bytes([pre[8], pre[9]]) as u64 + 10,
            2 | 3 if got >= 12 => u32::from_le_bytes([pre[8], pre[9], pre[10], pre[11]]) as u64 + 12,
            _ => return NpyHeader::parse(&pre[..got], file_size),
        };
        // The header's stated length is checked against the file before it is read.
        ensure!(len <= file_size, "the .npy header claims {len} bytes but the file has {file_size}");
        let mut head = Vec::with_capacity(len as usize);
        file.seek(SeekFrom::Start(0)).context("reading the .npy header")?;
        Read::by_ref(file).take(len).read_to_end(&mut head).context("reading the .npy header")?;
        NpyHeader::parse(&head, file_size)
    }
}

/// Parses the bytes of a `.npy` file (see [`read_npy`]).
pub fn parse_npy(bytes: &[u8]) -> Result<Array> {
    let header = NpyHeader::parse(bytes, bytes.len() as u64)?;
    let body = &bytes[header.data_start as usize..];
    let data = match header.dtype {
        NpyDtype::F4 => body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        NpyDtype::F8 => {
            body.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")) as f32).collect()
        }
    };
    Ok(Array { shape: header.shape, data })
}

/// An image: `height` rows of `width` pixels, row 0 at the top, `channels` interleaved values
/// a pixel (1 = grey, 3 = RGB, 4 = RGBA).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl Image {
    pub fn new(width: usize, height: usize, channels: usize) -> Image {
        Image { width, height, channels, data: vec![0.0; width * height * channels] }
    }

    /// The pixel at (row, col): `channels` values.
    pub fn pixel(&self, row: usize, col: usize) -> &[f32] {
        let at = (row * self.width + col) * self.channels;
        &self.data[at..at + self.channels]
    }

    /// The same image as RGB: grey is replicated, alpha is dropped.
    pub fn to_rgb(&self) -> Image {
        if self.channels == 3 {
            return self.clone();
        }
        let mut out = Image::new(self.width, self.height, 3);
        for (dst, src) in out.data.chunks_exact_mut(3).zip(self.data.chunks_exact(self.channels)) {
            match self.channels {
                1 => dst.fill(src[0]),
                _ => dst.copy_from_slice(&src[..3]),
            }
        }
        out
    }
}

/// Writes a linear HDR image to OpenEXR (32-bit float RGB; grey images are written with R = G = B
/// so that every EXR viewer and NeRF tool reads them), atomically.
///
/// ZIP compression in blocks of 16 scan lines (lossless, read by every OpenEXR reader): it
/// finds the repeated G and B of a grey image, which the exr crate's default run-length coding
/// cannot, so a 100×100 grey image takes about a third of its 120 kB.
pub fn write_exr(path: &Path, image: &Image) -> Result<()> {
    use exr::prelude::{Encoding, SpecificChannels, WritableImage};
    let rgb = image.to_rgb();
    atomic_write(path, |tmp| {
        let channels = SpecificChannels::rgb(|exr::math::Vec2(x, y)| {
            let p = rgb.pixel(y, x);
            (p[0], p[1], p[2])
        });
        exr::prelude::Image::from_encoded_channels((rgb.width, rgb.height), Encoding::SMALL_LOSSLESS, channels)
            .write()
            .to_file(tmp)
            .with_context(|| format!("writing EXR {}", tmp.display()))
    })
}

/// Reads the first RGB(A) layer of an OpenEXR file as a linear RGBA or RGB image.
pub fn read_exr(path: &Path) -> Result<Image> {
    check_exr_header(path).with_context(|| format!("reading EXR {}", path.display()))?;
    let image = exr::prelude::read_first_rgba_layer_from_file(
        path,
        |resolution, _| Image::new(resolution.width(), resolution.height(), 4),
        |image: &mut Image, position: exr::math::Vec2<usize>, (r, g, b, a): (f32, f32, f32, f32)| {
            let at = (position.y() * image.width + position.x()) * 4;
            image.data[at..at + 4].copy_from_slice(&[r, g, b, a]);
        },
    )
    .with_context(|| format!("reading EXR {}", path.display()))?;
    Ok(image.layer_data.channel_data.pixels)
}

/// The sizes an EXR header claims, checked before its pixels are read: every layer's side
/// against [`crate::limits::IMAGE_SIDE`], its RGBA f32 image against the memory limit, and its
/// chunk offset table (8 bytes a chunk, before any pixel data) against the file's length.
fn check_exr_header(path: &Path) -> Result<()> {
    use crate::limits;
    let file_len = fs::metadata(path).with_context(|| format!("reading {}", path.display()))?.len();
    let meta = exr::meta::MetaData::read_from_file(path, false).context("reading the header")?;
    for (i, header) in meta.headers.iter().enumerate() {
        let (w, h) = (header.layer_size.width() as u64, header.layer_size.height() as u64);
        let layer = format!("layer {i} ({w}×{h})");
        limits::IMAGE_SIDE.check(w.max(h), &layer)?;
        limits::check_memory(&layer, &[w, h, 4], 4)?;
        limits::check_claim(format!("{layer}: the chunk offset table"), header.chunk_count as u64, 8, file_len)?;
    }
    Ok(())
}

/// Reads an 8- or 16-bit PNG: values are code values scaled to [0, 1] (sRGB-encoded, as stored).
/// The decoder is held to the size policy (side and memory limits) before it allocates.
pub fn read_png(path: &Path) -> Result<Image> {
    use crate::limits;
    let decode = || -> Result<image::DynamicImage> {
        let mut reader = image::ImageReader::open(path)?.with_guessed_format()?;
        let side = limits::IMAGE_SIDE.value()?.min(u32::MAX as u64) as u32;
        let mut bounds = image::Limits::default();
        bounds.max_image_width = Some(side);
        bounds.max_image_height = Some(side);
        bounds.max_alloc = Some(limits::MEMORY.value()?);
        reader.limits(bounds.clone());
        let (w, h) = reader.into_dimensions()?;
        // The f32 image below takes 4 bytes a channel, up to 4 channels.
        limits::check_memory(format!("a {w}×{h} image"), &[w as u64, h as u64, 4], 4)?;
        let mut reader = image::ImageReader::open(path)?.with_guessed_format()?;
        reader.limits(bounds);
        Ok(reader.decode()?)
    };
    let decoded = decode().with_context(|| format!("reading PNG {}", path.display()))?;
    let channels = match decoded.color().channel_count() {
        1 | 2 => 1,
        3 => 3,
        _ => 4,
    };
    let data: Vec<f32> = match channels {
        1 => decoded.to_luma32f().into_raw(),
        3 => decoded.to_rgb32f().into_raw(),
        _ => decoded.to_rgba32f().into_raw(),
    };
    Ok(Image { width: decoded.width() as usize, height: decoded.height() as usize, channels, data })
}

/// Reads an image by extension: `.exr` (linear) or `.png` (code values / 255).
pub fn read_image(path: &Path) -> Result<Image> {
    match extension(path).as_str() {
        "exr" => read_exr(path),
        "png" => read_png(path),
        other => bail!("{}: unsupported image extension {other:?} (expected .exr or .png)", path.display()),
    }
}

/// Encodes display values in [0, 1] (clipped) as an 8-bit PNG in memory.
pub fn encode_png(image: &Image) -> Result<Vec<u8>> {
    use image::ImageEncoder as _;
    let bytes: Vec<u8> = image.data.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8).collect();
    let color = match image.channels {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        4 => image::ExtendedColorType::Rgba8,
        c => bail!("cannot encode a {c}-channel image as PNG"),
    };
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&bytes, image.width as u32, image.height as u32, color)
        .context("encoding PNG")?;
    Ok(png)
}

/// Writes an 8-bit PNG of already display-encoded values in [0, 1] (clipped), atomically.
pub fn write_png(path: &Path, image: &Image) -> Result<()> {
    let png = encode_png(image).with_context(|| format!("writing {}", path.display()))?;
    write_bytes_atomic(path, &png)
}

/// Writes a viewing preview of a linear HDR image: each value is divided by `white` (values at
/// or above it are clipped to white), then encoded with the sRGB transfer curve to 8 bits.
/// NaN becomes 0. Pass the image's own white level (e.g. a high percentile) for a useful view.
pub fn write_png_preview(path: &Path, image: &Image, white: f32) -> Result<()> {
    let scale = if white.is_finite() && white > 0.0 { 1.0 / white } else { 1.0 };
    let mut display = image.clone();
    for v in &mut display.data {
        let x = if v.is_finite() { (*v * scale).clamp(0.0, 1.0) } else { 0.0 };
        *v = srgb_encode(x);
    }
    write_png(path, &display)
}

/// The sRGB transfer curve (IEC 61966-2-1) from linear [0, 1] to encoded [0, 1].
pub fn srgb_encode(linear: f32) -> f32 {
    if linear <= 0.003_130_8 {
        12.92 * linear
    } else {
        1.055 * linear.powf(1.0 / 2.4) - 0.055
    }
}

/// The `q`-quantile (0..=1) of the finite values, by sorting a copy; 0 when there are none.
/// Used to choose white levels robust to a few fireflies.
pub fn quantile(values: &[f32], q: f64) -> f32 {
    let mut finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return 0.0;
    }
    finite.sort_by(f32::total_cmp);
    let at = ((finite.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    finite[at]
}

/// The lowercase extension of `path` ("" when it has none).
pub fn extension(path: &Path) -> String {
    path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_64_byte_aligned_and_parses_back() {
        for shape in [vec![3], vec![2, 3], vec![32, 32, 300], vec![1, 1, 1, 1]] {
            let header = npy_header(&shape);
            assert_eq!(header.len() % 64, 0, "{shape:?}");
            let count: usize = shape.iter().product();
            let data: Vec<f32> = (0..count).map(|i| i as f32 * 0.5 - 3.0).collect();
            let mut bytes = header.clone();
            for v in &data {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            let back = parse_npy(&bytes).unwrap();
            assert_eq!(back, Array { shape, data });
        }
    }

    #[test]
    fn npy_reads_the_mitsuba_reference_cube() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba/plane/transient_all.npy");
        let cube = read_npy(&path).unwrap();
        assert_eq!(cube.shape, vec![32, 32, 300, 1]);
        assert!(cube.data.iter().all(|v| v.is_finite() && *v >= 0.0));
        assert!(cube.data.iter().any(|v| *v > 0.0));
    }

    #[test]
    fn npy_rejects_truncated_and_foreign_files() {
        let mut bytes = npy_header(&[4]);
        bytes.extend_from_slice(&[0u8; 12]);
        let err = parse_npy(&bytes).unwrap_err().to_string();
        assert!(err.contains("needs 16 bytes"), "{err}");
        assert!(parse_npy(b"PK\x03\x04 not numpy").is_err());
    }

    #[test]
    fn npy_headers_that_lie_are_errors_not_panics() {
        // A version-2 header claiming 4 GB in a 20-byte file is refused before allocating.
        let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
        v2.extend_from_slice(&u32::MAX.to_le_bytes());
        v2.extend_from_slice(b"{'descr'");
        let err = parse_npy(&v2).unwrap_err().to_string();
        assert!(err.contains("claims"), "{err}");
        // Non-ASCII text where the dtype is named.
        let mut bad = npy_header(&[2]);
        let at = bad.iter().position(|&b| b == b'<').unwrap();
        bad[at] = 0xc3;
        bad.extend_from_slice(&[0u8; 8]);
        let err = parse_npy(&bad).unwrap_err().to_string();
        assert!(err.contains("ASCII"), "{err}");
        // A shape whose product overflows.
        let mut huge = npy_header(&[usize::MAX / 2, 3]);
        huge.extend_from_slice(&[0u8; 4]);
        let err = parse_npy(&huge).unwrap_err().to_string();
        assert!(err.contains("more values"), "{err}");
    }

    #[test]
    fn exr_and_png_round_trip_and_writes_are_atomic() {
        let dir = tempfile::tempdir().unwrap();
        let mut image = Image::new(5, 3, 3);
        for (i, v) in image.data.iter_mut().enumerate() {
            *v = i as f32 * 0.01 + 1e-4;
        }
        let exr_path = dir.path().join("a.exr");
        write_exr(&exr_path, &image).unwrap();
        let back = read_exr(&exr_path).unwrap();
        assert_eq!((back.width, back.height), (5, 3));
        assert_eq!(back.pixel(2, 4)[..3], image.pixel(2, 4)[..]);

        let png_path = dir.path().join("a.png");
        write_png(&png_path, &image).unwrap();
        let png = read_png(&png_path).unwrap();
        let err = png.data.iter().zip(&image.data).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err <= 0.5 / 255.0 + 1e-6, "8-bit quantisation error {err}");

        // A failed write leaves neither the destination nor a temporary behind.
        let bad = dir.path().join("bad.npy");
        assert!(write_npy(&bad, &[2, 2], &[1.0]).is_err());
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    /// Replaces the first `box2i` attribute named `name` of an EXR header with `value`.
    fn patch_exr_box(bytes: &mut [u8], name: &str, value: [i32; 4]) {
        let key = format!("{name}\0box2i\0");
        let at = bytes.windows(key.len()).position(|w| w == key.as_bytes()).unwrap() + key.len() + 4;
        for (k, v) in value.iter().enumerate() {
            bytes[at + 4 * k..at + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
    }

    #[test]
    fn exr_header_claiming_a_huge_image_is_an_error_before_allocation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.exr");
        write_exr(&path, &Image::new(4, 4, 3)).unwrap();
        let good = fs::read(&path).unwrap();
        // 10^6 × 10^6 pixels (16 TB as RGBA f32), and 60000 × 60000 (within the side limit,
        // 55 GiB as RGBA f32: beyond the memory limit), in a file of a few hundred bytes.
        for (side, expect) in [(1_000_000, "pixels along an image side"), (60_000, "memory limit")] {
            let mut bytes = good.clone();
            patch_exr_box(&mut bytes, "dataWindow", [0, 0, side - 1, side - 1]);
            patch_exr_box(&mut bytes, "displayWindow", [0, 0, side - 1, side - 1]);
            fs::write(&path, &bytes).unwrap();
            let m = format!("{:#}", read_exr(&path).unwrap_err());
            assert!(m.contains(expect) && m.contains("a.exr"), "{m}");
        }
        // 4 × 40000: small in memory, but 40000 scanline chunks need a 320 KB offset table.
        let mut bytes = good.clone();
        patch_exr_box(&mut bytes, "dataWindow", [0, 0, 3, 39_999]);
        patch_exr_box(&mut bytes, "displayWindow", [0, 0, 3, 39_999]);
        fs::write(&path, &bytes).unwrap();
        let m = format!("{:#}", read_exr(&path).unwrap_err());
        assert!(m.contains("offset table") && m.contains("bytes follow"), "{m}");
    }

    /// The CRC-32 of PNG chunks (ISO 3309, reflected, polynomial 0xEDB88320).
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= b as u32;
            for _ in 0..8 {
                crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }

    #[test]
    fn png_header_claiming_a_huge_image_is_an_error_before_allocation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        write_png(&path, &Image::new(4, 4, 3)).unwrap();
        let mut bytes = fs::read(&path).unwrap();
        // IHDR: length (4) and type (4) at byte 8, then width and height, the rest, the CRC.
        for (w, h) in [(100_000u32, 100_000u32), (60_000, 60_000)] {
            bytes[16..20].copy_from_slice(&w.to_be_bytes());
            bytes[20..24].copy_from_slice(&h.to_be_bytes());
            let crc = crc32(&bytes[12..29]);
            bytes[29..33].copy_from_slice(&crc.to_be_bytes());
            fs::write(&path, &bytes).unwrap();
            let m = format!("{:#}", read_png(&path).unwrap_err());
            assert!(m.contains("a.png") && (m.contains("limit") || m.contains("Limit")), "{w}×{h}: {m}");
        }
    }

    #[test]
    fn quantile_ignores_non_finite_values() {
        let v = [f32::NAN, 1.0, 2.0, f32::INFINITY, 3.0];
        assert_eq!(quantile(&v, 1.0), 3.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }
}

//! One view's transient cube: `height × width` pixels, each a histogram of `bins` float32 values
//! (C order, row 0 = top of the image), as `render` writes `transient.npy`.
//!
//! The stage before is the `.npy` file on disk; the stages after are [`super::separation`] and
//! [`super::spad`], which assume what is checked here: the shape matches what render.json says
//! and every value is finite. mitransient writes H×W×T×1 (a trailing channel axis); that is
//! accepted and dropped. Errors name the file, and for bad values the pixel (row, col) and bin.

use std::fs;
use std::io::Read;
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};

use crate::io;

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

    /// Reads `transient.npy` of the view `view` and checks it is `expected` = (H, W, T) (a trailing
    /// axis of length 1 is accepted) and finite everywhere.
    pub fn read(path: &Path, view: &str, expected: (usize, usize, usize)) -> Result<Cube> {
        let array = io::read_npy(path)?;
        let (height, width, bins) =
            cube_dims(&array.shape).with_context(|| format!("view {view}: {}", path.display()))?;
        ensure!(
            (height, width, bins) == expected,
            "view {view}: {} has shape {:?} but render.json says height × width × temporal_bins = {} × {} × {}",
            path.display(),
            array.shape,
            expected.0,
            expected.1,
            expected.2
        );
        let cube = Cube { height, width, bins, data: array.data };
        cube.check_finite().with_context(|| format!("view {view}: {}", path.display()))?;
        Ok(cube)
    }

    /// Writes the cube as an H×W×T float32 `.npy`, atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        io::write_npy(path, &[self.height, self.width, self.bins], &self.data)
    }

    /// Fails on the first NaN or ±Inf, naming its pixel and bin.
    pub fn check_finite(&self) -> Result<()> {
        if let Some(at) = self.data.iter().position(|v| !v.is_finite()) {
            let (pixel, bin) = (at / self.bins, at % self.bins);
            bail!(
                "pixel (row {}, col {}) bin {bin} is {}: transient values must be finite",
                pixel / self.width,
                pixel % self.width,
                self.data[at]
            );
        }
        Ok(())
    }
}

/// (H, W, T) of an H×W×T or H×W×T×1 array shape.
pub fn cube_dims(shape: &[usize]) -> Result<(usize, usize, usize)> {
    match shape {
        [h, w, t] | [h, w, t, 1] => Ok((*h, *w, *t)),
        _ => bail!("expected an H×W×T (or H×W×T×1) array, found shape {shape:?}"),
    }
}

/// The shape of a `.npy` file from its header alone, so that every view of a render can be
/// checked before any output is written.
pub fn npy_shape(path: &Path) -> Result<Vec<usize>> {
    let mut head = Vec::with_capacity(4096);
    fs::File::open(path)
        .and_then(|f| f.take(65_536 + 12).read_to_end(&mut head))
        .with_context(|| format!("reading {}", path.display()))?;
    parse_shape(&head).with_context(|| format!("reading the .npy header of {}", path.display()))
}

fn parse_shape(head: &[u8]) -> Result<Vec<usize>> {
    ensure!(head.len() >= 10 && &head[..6] == b"\x93NUMPY", "not a .npy file (bad magic)");
    let (len, start) = match head[6] {
        1 => (u16::from_le_bytes([head[8], head[9]]) as usize, 10),
        2 | 3 if head.len() >= 12 => (u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize, 12),
        v => bail!("unsupported .npy version {v}"),
    };
    ensure!(head.len() >= start + len, "truncated .npy header");
    let text = std::str::from_utf8(&head[start..start + len]).context(".npy header is not text")?;
    let at = text.find("'shape'").context("header has no 'shape'")?;
    let rest = &text[at + 7..];
    let open = rest.find('(').context("malformed shape")?;
    let close = rest.find(')').context("malformed shape")?;
    ensure!(open < close, "malformed shape");
    rest[open + 1..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().with_context(|| format!("malformed shape entry {s:?}")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_mitsuba_cube_with_its_trailing_channel_axis() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba/corner/transient_all.npy");
        assert_eq!(npy_shape(&path).unwrap(), vec![32, 32, 300, 1]);
        let cube = Cube::read(&path, "corner", (32, 32, 300)).unwrap();
        assert_eq!((cube.height, cube.width, cube.bins), (32, 32, 300));
        let err = Cube::read(&path, "corner", (32, 32, 200)).unwrap_err().to_string();
        assert!(err.contains("view corner") && err.contains("[32, 32, 300, 1]"), "{err}");
    }

    #[test]
    fn non_finite_values_are_reported_with_their_pixel() {
        let mut cube = Cube::zeros(3, 4, 5);
        cube.data[(2 * 4 + 1) * 5 + 3] = f32::NAN;
        let err = cube.check_finite().unwrap_err().to_string();
        assert!(err.contains("row 2, col 1") && err.contains("bin 3") && err.contains("NaN"), "{err}");
        cube.data[(2 * 4 + 1) * 5 + 3] = 0.0;
        cube.data[0] = f32::INFINITY;
        let err = cube.check_finite().unwrap_err().to_string();
        assert!(err.contains("row 0, col 0") && err.contains("inf"), "{err}");
    }

    #[test]
    fn wrong_ranks_are_rejected() {
        assert!(cube_dims(&[32, 32]).is_err());
        assert!(cube_dims(&[32, 32, 300, 3]).is_err());
        assert_eq!(cube_dims(&[2, 3, 4, 1]).unwrap(), (2, 3, 4));
    }
}

//! One view's transient cube as the transient stage sees it: `height × width` pixels, each a
//! histogram of `bins` float32 values (C order, row 0 = top of the image).
//!
//! The type and its files live in `crate::cubes` (shared with `render`, which writes them);
//! this module re-exports them for the stages after the render. [`Cube::read`] and
//! [`CubeReader::read_rows`] check what separation and SPAD assume: the shape matches what
//! render.json says and every value is finite. mitransient writes H×W×T×1 (a trailing channel
//! axis); that is accepted and dropped. Errors name the view, the file, and for bad values the
//! pixel (row, col) and bin.

pub use crate::cubes::{cube_dims, view_cube, Cube, CubeReader};

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn reads_the_mitsuba_cube_with_its_trailing_channel_axis() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mitsuba/corner/transient_all.npy");
        assert_eq!(CubeReader::open(&path, "corner").unwrap().dims(), (32, 32, 300));
        let cube = Cube::read(&path, "corner", (32, 32, 300)).unwrap();
        assert_eq!((cube.height, cube.width, cube.bins), (32, 32, 300));
        let err = Cube::read(&path, "corner", (32, 32, 200)).unwrap_err().to_string();
        assert!(err.contains("view corner") && err.contains("32×32×300"), "{err}");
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
        let err = cube.check_finite_from(10).unwrap_err().to_string();
        assert!(err.contains("row 10, col 0"), "{err}");
    }

    #[test]
    fn wrong_ranks_are_rejected() {
        assert!(cube_dims(&[32, 32]).is_err());
        assert!(cube_dims(&[32, 32, 300, 3]).is_err());
        assert_eq!(cube_dims(&[2, 3, 4, 1]).unwrap(), (2, 3, 4));
    }
}

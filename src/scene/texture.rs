//! Decoding reflectance textures: PNG (8/16-bit, sRGB-encoded unless `raw`) and EXR (linear), to
//! linear RGB [`Image`]s, as Mitsuba's `bitmap` texture does (`raw = false`: 8- and 16-bit
//! images are sRGB and linearised; float images are linear).
//!
//! Textures are decoded only when a shape uses them; every decode is counted per thread so that
//! tests can check that nothing unreferenced was read. The stage before is a material that names
//! a file; after is [`super::Texture::Bitmap`].

use std::cell::Cell;
use std::path::Path;

use anyhow::{bail, Result};

use crate::io::{self, Image};

thread_local! {
    static DECODED: Cell<usize> = const { Cell::new(0) };
}

/// The number of textures decoded on this thread so far (for tests of lazy loading).
#[cfg(test)]
pub(crate) fn decoded_on_this_thread() -> usize {
    DECODED.with(Cell::get)
}

/// The inverse of the sRGB transfer curve (IEC 61966-2-1), encoded [0, 1] → linear.
pub fn srgb_to_linear(encoded: f32) -> f32 {
    if encoded <= 0.040_45 {
        encoded / 12.92
    } else {
        ((encoded + 0.055) / 1.055).powf(2.4)
    }
}

/// Reads an image file as linear RGB. PNG values are linearised unless `raw` (Mitsuba's
/// `raw` flag, for data that is not colour); EXR values are taken as they are.
pub fn decode(path: &Path, raw: bool) -> Result<Image> {
    if !path.is_file() {
        bail!("{}: no such texture file", path.display());
    }
    DECODED.with(|n| n.set(n.get() + 1));
    let image = match io::extension(path).as_str() {
        "png" => {
            let mut image = io::read_png(path)?.to_rgb();
            if !raw {
                image.data.iter_mut().for_each(|v| *v = srgb_to_linear(*v));
            }
            image
        }
        "exr" => io::read_exr(path)?.to_rgb(),
        other => bail!("{}: unsupported texture format {other:?} (expected .png or .exr)", path.display()),
    };
    if let Some(bad) = image.data.iter().find(|v| !v.is_finite()) {
        bail!("{}: the texture holds a non-finite value ({bad})", path.display());
    }
    Ok(image)
}

/// Linear RGB from 8-bit sRGB-encoded bytes (`channels` per pixel, 1–4; alpha dropped), for
/// textures embedded in glTF files.
pub fn from_srgb8(width: usize, height: usize, channels: usize, bytes: &[u8]) -> Result<Image> {
    if channels == 0 || channels > 4 || bytes.len() != width * height * channels {
        bail!("a {width}×{height} image with {channels} channels cannot hold {} bytes", bytes.len());
    }
    DECODED.with(|n| n.set(n.get() + 1));
    let mut image = Image::new(width, height, 3);
    for (dst, src) in image.data.chunks_exact_mut(3).zip(bytes.chunks_exact(channels)) {
        for (c, d) in dst.iter_mut().enumerate() {
            let code = if channels < 3 { src[0] } else { src[c] };
            *d = srgb_to_linear(code as f32 / 255.0);
        }
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_round_trips_through_io_encode() {
        for k in 0..=255 {
            let encoded = k as f32 / 255.0;
            let back = io::srgb_encode(srgb_to_linear(encoded));
            assert!((back - encoded).abs() < 1e-5, "{k}");
        }
        // Code value 188/255 is linear ≈ 0.5 (the familiar mid-grey).
        assert!((srgb_to_linear(188.0 / 255.0) - 0.5).abs() < 0.005);
    }

    #[test]
    fn png_textures_are_linearised_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.png");
        let mut image = Image::new(2, 1, 3);
        image.data = vec![1.0, 0.0, 0.0, 188.0 / 255.0, 188.0 / 255.0, 188.0 / 255.0];
        io::write_png(&path, &image).unwrap();
        let before = decoded_on_this_thread();
        let linear = decode(&path, false).unwrap();
        assert_eq!(decoded_on_this_thread(), before + 1);
        assert_eq!(&linear.data[..3], &[1.0, 0.0, 0.0]);
        assert!((linear.data[3] - 0.5).abs() < 0.005);
        let raw = decode(&path, true).unwrap();
        assert!((raw.data[3] - 188.0 / 255.0).abs() < 1e-6);
        let missing = format!("{:#}", decode(&dir.path().join("none.png"), false).unwrap_err());
        assert!(missing.contains("none.png"), "{missing}");
    }
}

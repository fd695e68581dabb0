//! The disk check before a render: how many bytes the pending views will take (their cubes,
//! compact or dense, and their images) against the free space on the output's file system, so
//! that a render that cannot fit is refused before it starts instead of failing hours later.
//!
//! The stage before is the prepared scene and the list of pending views (`render/mod.rs`); the
//! stage after is the views loop. A full disk that still happens (other writers) leaves no
//! half-written view: every file goes through `io::atomic_write` and `view.json` comes last.
//!
//! The compact size is an estimate: a probe renders the first pending view at a few samples
//! per pixel and counts the bytes its pixels' spans would take uncompressed (8 a pixel plus 4 a
//! stored bin, `cubes::span_bytes`), times [`SPAN_GROWTH`], capped at the most a span can take
//! (every bin stored). More samples widen spans (rarer, later paths are found) and compression
//! shrinks them, and the two need not cancel: the default `run` preset's 128-spp cubes came to
//! 0.87× the raw bytes of the 8-spp probe's spans on toy_loader (105.3 MB against 120.9 MB;
//! 1.05× in the byte-plane layout measured first), a 32-spp toy_loader render at 256×256 with
//! 1000 bins to 0.19×. The dense size is exact.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{bail, Context, Result};

use super::integrator::{Integrator, ViewCamera};
use super::output::render_tiles;
use super::RenderOptions;
use crate::converters::Camera;
use crate::cubes::{self, CubeFormat};

/// Samples per pixel of the probe: enough to find where each pixel's light starts and ends.
const PROBE_SPP: u32 = 8;

/// How much more than the probe's raw span bytes the compact cubes are allowed for: the largest
/// measured ratio (1.05, the module docs) with room, as an estimate that comes out low lets a
/// render start that the disk cannot hold.
pub const SPAN_GROWTH: f64 = 1.5;

/// What the pending views will take, in bytes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiskNeed {
    pub views: usize,
    /// The cubes in the compact format (an estimate, see the module docs).
    pub compact_cubes: u64,
    /// The cubes as dense float32 `.npy` (exact).
    pub dense_cubes: u64,
    /// The EXR images and PNG previews (an upper bound: three uncompressed RGB float32 EXRs
    /// and three 8-bit PNGs a view).
    pub images: u64,
}

impl DiskNeed {
    /// Bytes the render needs in `format`.
    pub fn total(&self, format: CubeFormat) -> u64 {
        self.images
            + match format {
                CubeFormat::Compact => self.compact_cubes,
                CubeFormat::Npy => self.dense_cubes,
            }
    }

    /// The line the render prints.
    pub fn describe(&self, free: u64, format: CubeFormat, out: &Path) -> String {
        let mb = |b: u64| b as f64 / 1e6;
        format!(
            "disk: {} views need about {:.1} MB ({} cubes; compact about {:.1} MB, dense {:.1} MB; images {:.1} MB); \
             {:.1} MB free at {}",
            self.views,
            mb(self.total(format)),
            match format {
                CubeFormat::Compact => "compact",
                CubeFormat::Npy => "dense .npy",
            },
            mb(self.compact_cubes),
            mb(self.dense_cubes),
            mb(self.images),
            mb(free),
            out.display()
        )
    }

    /// Refuses a render that will not fit in `free` bytes.
    pub fn check(&self, free: u64, format: CubeFormat, out: &Path) -> Result<()> {
        let need = self.total(format);
        if need > free {
            let hint = match format {
                CubeFormat::Npy => " (the compact format, the default, would need about {compact} MB)",
                CubeFormat::Compact => "",
            }
            .replace("{compact}", &format!("{:.1}", (self.compact_cubes + self.images) as f64 / 1e6));
            bail!(
                "not enough disk space for the render: {} views need about {:.1} MB but only {:.1} MB are free \
                 at {}{hint}; free space, write elsewhere with -o, or render fewer views with --views",
                self.views,
                need as f64 / 1e6,
                free as f64 / 1e6,
                out.display()
            );
        }
        Ok(())
    }
}

/// Estimates what `pending` views of `cameras` will take, probing the first with `probe`.
pub fn estimate(
    integrator: &Integrator,
    probe: &ViewCamera,
    options: &RenderOptions,
    cameras: &[Camera],
    pending: &[usize],
) -> Result<DiskNeed> {
    let bins = integrator.window().temporal_bins as u64;
    let span = AtomicU64::new(0);
    render_tiles(integrator, probe, options.spp.min(PROBE_SPP), options.seed, options.tile_size, None, None, |t| {
        span.fetch_add(cubes::span_bytes(&t.transient, bins as usize, options.cube_precision), Ordering::Relaxed);
        Ok(())
    })
    .context("probing the render's size")?;
    let probe_pixels = (probe.width as u64 * probe.height as u64).max(1);
    // A pixel's span cannot take more than all its bins.
    let full = cubes::pixel_bytes(bins as usize, options.cube_precision) as f64;
    let per_pixel = (SPAN_GROWTH * span.into_inner() as f64 / probe_pixels as f64).min(full);
    let (mut compact, mut dense, mut images) = (0u64, 0u64, 0u64);
    for &i in pending {
        let pixels = cameras[i].intrinsics.width as u64 * cameras[i].intrinsics.height as u64;
        // Header, index and trailer of the compact file: a few hundred bytes a view.
        compact += (per_pixel * pixels as f64) as u64 + 4096;
        dense += 128 + pixels * bins * 4;
        images += pixels * (3 * 12 + 3 * 3) + 4096;
    }
    Ok(DiskNeed { views: pending.len(), compact_cubes: compact, dense_cubes: dense, images })
}

/// Free bytes for an unprivileged writer on the file system that holds `path` (or its nearest
/// existing ancestor, when `path` does not exist yet).
pub fn free_bytes(path: &Path) -> Result<u64> {
    let mut at = if path.as_os_str().is_empty() { Path::new(".") } else { path };
    while !at.exists() {
        at = match at.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
    }
    let c_path = std::ffi::CString::new(at.as_os_str().as_encoded_bytes())
        .with_context(|| format!("{}: a path with a NUL byte", at.display()))?;
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c_path` is a NUL-terminated string and `stat` a valid out-pointer for the call.
    let rc = unsafe { libc::statvfs(c_path.as_ptr(), &mut stat) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error()).with_context(|| format!("reading free space at {}", at.display()));
    }
    Ok(stat.f_bavail as u64 * stat.f_frsize as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_render_that_does_not_fit_is_refused_with_both_sizes() {
        let need = DiskNeed { views: 3, compact_cubes: 2_000_000, dense_cubes: 90_000_000, images: 1_000_000 };
        assert!(need.check(3_000_000, CubeFormat::Compact, Path::new("/o")).is_ok());
        let err = need.check(2_999_999, CubeFormat::Compact, Path::new("/o")).unwrap_err().to_string();
        assert!(err.contains("3 views need about 3.0 MB") && err.contains("/o"), "{err}");
        let err = need.check(10_000_000, CubeFormat::Npy, Path::new("/o")).unwrap_err().to_string();
        assert!(err.contains("91.0 MB") && err.contains("compact format, the default, would need about 3.0"), "{err}");
    }

    #[test]
    fn free_space_is_read_from_the_nearest_existing_folder() {
        let dir = tempfile::tempdir().unwrap();
        let free = free_bytes(&dir.path().join("not/yet/made")).unwrap();
        assert!(free > 0);
    }
}

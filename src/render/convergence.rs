//! Error against run time (`error_vs_time.csv`): one view rendered at spp/64, spp/16, spp/4 and
//! spp, each timed, each compared with a reference cube, so a user sees the convergence and
//! what a given error costs.
//!
//! The reference is a render of the same view at 4× spp under another seed (the default; its
//! own noise is then half the noise of the last row, so that row's error is overstated by
//! √(1 + 1/4) ≈ 1.12), or a given cube: a render folder's view cube (`transient.cube` or
//! `transient.npy`), a compact cube, or any float32 `.npy` of shape (H, W, T) or Mitsuba's
//! (H, W, T, 1) — e.g. a high-spp Mitsuba render.
//!
//! Columns: `spp`; `seconds`, the wall time of rendering that level on all threads (reading
//! the reference tiles included; it is small next to rendering); over every (pixel, bin) of the
//! cube, `rmse` = √(mean (x − r)²), `relative_l1` = Σ|x − r| / Σ|r| and
//! `relative_rmse` = ‖x − r‖₂ / ‖r‖₂; and `steady_relative_l1`, the same L1 on the images
//! summed over time. The cube is streamed tile by tile, never held in memory.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{ensure, Result};

use super::integrator::{Integrator, ViewCamera};
use super::output::render_tiles;
use super::sampling::mix64;
use super::{Reference, RenderOptions};
use crate::cubes::{self, CubeFormat, CubeReader, CubeWriter, Precision};
use crate::io;

/// One row of `error_vs_time.csv`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ErrorRow {
    pub spp: u32,
    pub seconds: f64,
    pub rmse: f64,
    pub relative_l1: f64,
    pub relative_rmse: f64,
    pub steady_relative_l1: f64,
}

#[derive(Default)]
struct Sums {
    sq: f64,
    abs: f64,
    ref_abs: f64,
    ref_sq: f64,
    steady_abs: f64,
    steady_ref: f64,
    count: u64,
}

/// The spp levels of the study: spp/64, spp/16, spp/4, spp (those ≥ 1, without repeats).
pub fn levels(spp: u32) -> Vec<u32> {
    let mut out: Vec<u32> = [spp / 64, spp / 16, spp / 4, spp].into_iter().filter(|&s| s >= 1).collect();
    out.dedup();
    out
}

/// Runs the study on `camera` (whose folder is `view_name`, as in a reference render folder)
/// and writes `csv`; `scratch` holds the 4× reference while it is needed.
pub fn error_vs_time(
    integrator: &Integrator,
    camera: &ViewCamera,
    view_name: &str,
    options: &RenderOptions,
    reference: &Reference,
    scratch: &Path,
    csv: &Path,
) -> Result<Vec<ErrorRow>> {
    let bins = integrator.window().temporal_bins as usize;
    let mut temporary = None;
    let cube_path = match reference {
        Reference::Path(p) if p.is_dir() => cubes::view_cube(&p.join(view_name), view_name)?,
        Reference::Path(p) => p.clone(),
        Reference::FourTimesSpp => {
            let path = scratch.join(format!(".error_reference_view_{}.cube", camera.view_index));
            let dims = (camera.height as usize, camera.width as usize, bins);
            let tile = (options.tile_size as usize, options.tile_size as usize);
            let cube = CubeWriter::create(&path, CubeFormat::Compact, Precision::Float32, dims, tile)?;
            let seed = mix64(options.seed ^ 0x5eed_4e4e_0000_0004);
            render_tiles(
                integrator,
                camera,
                options.spp.saturating_mul(4),
                seed,
                options.tile_size,
                Some(&cube),
                None,
                |_| Ok(()),
            )?;
            cube.finish()?;
            temporary = Some(path.clone());
            path
        }
    };
    let result = study(integrator, camera, options, &cube_path, bins);
    if let Some(path) = temporary {
        let _ = std::fs::remove_file(path);
    }
    let rows = result?;
    let mut text = String::from("spp,seconds,rmse,relative_l1,relative_rmse,steady_relative_l1\n");
    for r in &rows {
        writeln!(
            text,
            "{},{:.6},{:.6e},{:.6e},{:.6e},{:.6e}",
            r.spp, r.seconds, r.rmse, r.relative_l1, r.relative_rmse, r.steady_relative_l1
        )?;
    }
    io::write_bytes_atomic(csv, text.as_bytes())?;
    Ok(rows)
}

fn study(
    integrator: &Integrator,
    camera: &ViewCamera,
    options: &RenderOptions,
    cube: &Path,
    bins: usize,
) -> Result<Vec<ErrorRow>> {
    let reader = CubeReader::open(cube, "reference")?;
    let (height, width, ref_bins) = reader.dims();
    ensure!(
        (height, width, ref_bins) == (camera.height as usize, camera.width as usize, bins),
        "{}: the reference has shape ({height}, {width}, {ref_bins}) but this render is ({}, {}, {bins})",
        cube.display(),
        camera.height,
        camera.width
    );
    let mut rows = Vec::new();
    for spp in levels(options.spp) {
        let sums = Mutex::new(Sums::default());
        let started = Instant::now();
        render_tiles(integrator, camera, spp, options.seed, options.tile_size, None, None, |tile| {
            let t = tile.tile;
            let r = reader.read_rect(t.row0 as usize..t.row1 as usize, t.col0 as usize..t.col1 as usize)?;
            let mut s = sums.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
            for (p, (x, y)) in tile.transient.chunks_exact(bins).zip(r.chunks_exact(bins)).enumerate() {
                let mut steady_ref = 0.0f64;
                for (&a, &b) in x.iter().zip(y) {
                    let (a, b) = (a as f64, b as f64);
                    s.sq += (a - b) * (a - b);
                    s.abs += (a - b).abs();
                    s.ref_abs += b.abs();
                    s.ref_sq += b * b;
                    steady_ref += b;
                }
                s.steady_abs += (tile.steady[p] as f64 - steady_ref).abs();
                s.steady_ref += steady_ref.abs();
                s.count += bins as u64;
            }
            Ok(())
        })?;
        let seconds = started.elapsed().as_secs_f64();
        let s = sums.into_inner().map_err(|_| anyhow::anyhow!("poisoned"))?;
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        rows.push(ErrorRow {
            spp,
            seconds,
            rmse: (s.sq / s.count.max(1) as f64).sqrt(),
            relative_l1: ratio(s.abs, s.ref_abs),
            relative_rmse: ratio(s.sq.sqrt(), s.ref_sq.sqrt()),
            steady_relative_l1: ratio(s.steady_abs, s.steady_ref),
        });
    }
    Ok(rows)
}

//! The transient model file (`scene2nerf train --transient -o MODEL`): the layout of the steady
//! model file (`nerf::checkpoint`) under its own magic, so that every command can tell the two
//! apart from the first 8 bytes. Written atomically (`io::atomic_write`): a killed run leaves
//! the previous checkpoint intact.
//!
//! Layout (little endian): `S2NTNRF2`, a u64 header length, the header as JSON ([`Header`]),
//! then the f32 arrays the header lists, in order: `params`, `occupancy`, and with training
//! state `adam_m`, `adam_v` and, when training draws pixels through an error map, its per-tile
//! errors `error_map` (skipped by readers that do not take it), and when the grid holds cells the
//! measurements marked (`carve`) its flags `occupied` (0 or 1 a cell). Without them the
//! occupied flags are recomputed from the values on load exactly as training thresholds them;
//! either way a resumed run continues bit for bit.
//!
//! Versions: 2 gave the indirect basis kernels onsets (`time::Basis::onset_bins`, eight
//! kernels); a version 1 file (four kernels at zero delay) is refused with a message saying
//! to retrain, as is any other version.

use std::fs;
use std::io::Read;
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::model::{TransientConfig, TransientModel};
use super::trainer::TrainState;
use crate::nerf::adam::Adam;
use crate::nerf::checkpoint::{
    array_list, check_model_config, model_arrays, occupancy_threshold, read_file, split_header, write_file, Arrays,
    WithErrorMap,
};
use crate::nerf::field::Field;

const MAGIC: &[u8; 8] = b"S2NTNRF2";
/// What every version's magic starts with (the last byte is the version).
const MAGIC_PREFIX: &[u8; 7] = b"S2NTNRF";

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Header {
    pub model: TransientConfig,
    pub white_level: f32,
    /// The threshold the occupied flags were computed with (`OccupancyGrid::apply`).
    pub occupancy_threshold: f32,
    pub train: Option<TrainState>,
    /// (name, length) of each f32 array that follows.
    pub arrays: Vec<(String, usize)>,
}

/// Whether `path` starts like a transient model file of any version (false when it cannot be
/// read), so that an old one reaches [`load`] and its message.
pub fn is_transient_model(path: &Path) -> bool {
    let mut head = [0u8; 8];
    fs::File::open(path).and_then(|mut f| f.read_exact(&mut head)).is_ok() && head.starts_with(MAGIC_PREFIX)
}

/// Writes `model` (and `train`/`adam` when given) to `path` atomically.
pub fn save(path: &Path, model: &TransientModel, train: Option<(&TrainState, &Adam)>) -> Result<()> {
    save_with_error_map(path, model, train, &[])
}

/// [`save`] with a training error map's per-tile errors (not written when empty or without
/// training state).
pub fn save_with_error_map(
    path: &Path,
    model: &TransientModel,
    train: Option<(&TrainState, &Adam)>,
    error_map: &[f32],
) -> Result<()> {
    let mut arrays = model_arrays(&model.params, &model.occupancy, train.map(|(_, adam)| (adam, error_map)));
    // A grid with cells the measurements marked (`carve`) is not its values thresholded: its
    // flags are written as they are.
    let grid = &model.occupancy;
    let occupied: Vec<f32> =
        if grid.free.is_empty() { Vec::new() } else { grid.occupied.iter().map(|&o| o as u8 as f32).collect() };
    if !occupied.is_empty() {
        arrays.push(("occupied", &occupied));
    }
    let header = Header {
        model: model.config.clone(),
        white_level: model.white_level,
        occupancy_threshold: occupancy_threshold(&model.occupancy, model.config.base.occupancy.threshold),
        train: train.map(|(t, _)| t.clone()),
        arrays: array_list(&arrays),
    };
    write_file(path, MAGIC, &header, &arrays)
}

/// Reads a transient model file; returns the model and, if present, its training state.
pub fn load(path: &Path) -> Result<(TransientModel, Option<(TrainState, Adam)>)> {
    read_file(path, |bytes| parse(bytes).map(|(model, train, _)| (model, train)))
}

/// [`load`], with the training error map's per-tile errors beside the model (the shape
/// `train_loop::resume_or_start` takes).
pub fn load_with_error_map(path: &Path) -> Result<WithErrorMap<TransientModel, TrainState>> {
    read_file(path, |bytes| {
        let (model, train, error_map) = parse(bytes)?;
        let error_map = train.as_ref().and(error_map);
        Ok(((model, error_map), train))
    })
}

/// A parsed transient model file: the model, its training state and its error map's errors.
type Parsed = (TransientModel, Option<(TrainState, Adam)>, Option<Vec<f32>>);

/// Parses a transient model file: the steady file's checks (`nerf::checkpoint`: header and
/// array lengths against the bytes present, every number a render loop depends on) and the
/// time model's sizes.
fn parse(bytes: &[u8]) -> Result<Parsed> {
    if bytes.len() >= 8 && bytes.starts_with(MAGIC_PREFIX) && bytes[7] != MAGIC[7] {
        bail!(
            "a transient model file of version {} (this build reads version {}: its indirect basis changed); \
             train it again with `scene2nerf train --transient`",
            bytes[7] as char,
            MAGIC[7] as char
        );
    }
    let (json, at) = split_header(bytes, MAGIC, "scene2nerf transient model file")?;
    let header: Header = serde_json::from_slice(json).context("malformed header")?;
    check_model_config(&header.model.base, header.white_level, header.occupancy_threshold)?;
    let time = &header.model.time;
    ensure!(time.axis.bins >= 1 && time.axis.bins <= 1 << 16, "the time axis must have 1..=65536 bins");
    ensure!(time.basis.len() <= 16, "at most 16 indirect basis kernels");
    ensure!(
        time.basis.onset_bins.len() == time.basis.len(),
        "the indirect basis has {} decay factors but {} onsets",
        time.basis.len(),
        time.basis.onset_bins.len()
    );
    let k = header.model.rays_per_pixel;
    ensure!(super::model::valid_rays_per_pixel(k), "rays_per_pixel must be 1, 4, 9 or 16, not {k}");
    ensure!(
        k == 1 || k == 4 || !header.model.footprint_spread,
        "footprint_spread takes one or 2 × 2 rays a pixel, not rays_per_pixel {k}"
    );
    let w = header.model.distortion_weight;
    ensure!(w.is_finite() && w >= 0.0, "distortion_weight must be finite and ≥ 0, not {w}");
    let w = header.model.split_prior_weight;
    ensure!(w.is_finite() && w >= 0.0, "split_prior_weight must be finite and ≥ 0, not {w}");
    let w = header.model.space_carving_weight;
    ensure!(w.is_finite() && w >= 0.0, "space_carving_weight must be finite and ≥ 0, not {w}");
    let w = header.model.opacity_weight;
    ensure!(w.is_finite() && w >= 0.0, "opacity_weight must be finite and ≥ 0, not {w}");
    if let Some(f) = header.model.opacity_fade {
        ensure!(f.is_finite() && f >= 0.0, "opacity_fade must be finite and ≥ 0, not {f}");
    }
    let mut arrays = Arrays::read(bytes, at, &header.arrays)?;
    let field = Field::with_outputs(&header.model.base.field, time.outputs());
    let (params, occupancy, train) = arrays.model_parts(
        field.n_params,
        header.model.base.occupancy.resolution,
        header.occupancy_threshold,
        header.train,
    )?;
    let error_map = arrays.take_optional("error_map");
    let mut occupancy = occupancy;
    if let Some(flags) = arrays.take_optional("occupied") {
        ensure!(
            flags.len() == occupancy.occupied.len(),
            "the array \"occupied\" holds {} flags for a grid of {} cells",
            flags.len(),
            occupancy.occupied.len()
        );
        ensure!(flags.iter().all(|&f| f == 0.0 || f == 1.0), "the array \"occupied\" holds a value other than 0 and 1");
        occupancy.occupied = flags.iter().map(|&f| f == 1.0).collect();
    }
    let model = TransientModel { config: header.model, field, params, occupancy, white_level: header.white_level };
    Ok((model, train, error_map))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_of_another_version_is_refused_with_a_message_saying_to_retrain() {
        // A version 1 header: the magic and a header length; nothing past them is read.
        let mut bytes = b"S2NTNRF1".to_vec();
        bytes.extend_from_slice(&0u64.to_le_bytes());
        let message = |bytes: &[u8]| match parse(bytes) {
            Ok(_) => panic!("the file must be refused"),
            Err(e) => format!("{e:#}"),
        };
        let err = message(&bytes);
        assert!(err.contains("version 1") && err.contains("version 2") && err.contains("train it again"), "{err}");
        // Not a transient model at all: the magic check's message.
        let err = message(b"S2NNERF1\0\0\0\0\0\0\0\0");
        assert!(err.contains("bad magic"), "{err}");
    }

    #[test]
    fn an_error_map_round_trips_and_plain_loading_skips_it() {
        use super::super::field::{SampleSpread, TimeModel};
        use super::super::time;
        let config = TransientConfig {
            base: crate::nerf::model::ModelConfig::tiny(),
            time: TimeModel {
                axis: time::TimeAxis { bins: 20, start_opl: 1.0, bin_width_opl: 0.05 },
                basis: time::Basis::new(&[(0, 2.0), (4, 6.0)]),
                irf: time::Irf::gaussian(1.5),
                reference_distance: 2.0,
                view_bands: 4,
                spread: SampleSpread::Interval,
            },
            illumination: crate::render::Illumination::Coaxial,
            loss: time::HistogramLoss::default(),
            image_weight: 1.0,
            arrival_weight: 0.0,
            distortion_weight: 0.01,
            rays_per_pixel: 4,
            split_prior_weight: 3.0,
            footprint_spread: false,
            space_carving_weight: 0.1,
            carve_free_space: true,
            opacity_weight: 0.5,
            opacity_fade: Some(0.25),
        };
        // Footprint spreads round trip; with 9 rays a pixel, which they do not take, the file is
        // refused with what is wrong.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("spread.tmodel");
        let spread = TransientConfig { rays_per_pixel: 1, footprint_spread: true, ..config.clone() };
        save(&path, &TransientModel::new(spread.clone(), 3, 1.0), None).unwrap();
        assert_eq!(load(&path).unwrap().0.config, spread);
        save(&path, &TransientModel::new(TransientConfig { rays_per_pixel: 9, ..spread }, 3, 1.0), None).unwrap();
        let err = format!("{:#}", load(&path).unwrap_err());
        assert!(err.contains("footprint_spread") && err.contains("rays_per_pixel 9"), "{err}");

        let model = TransientModel::new(config, 3, 1.0);
        let state = TrainState {
            step: 5,
            seconds: 1.5,
            rays: 256,
            config: crate::nerf::trainer::TrainConfig::default(),
            dataset: "d".into(),
            log: Vec::new(),
            loss_window: (0.0, 0),
        };
        let n = model.field.n_params;
        let adam = Adam { m: vec![0.125; n], v: vec![0.25; n], t: 5 };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.tmodel");
        save_with_error_map(&path, &model, Some((&state, &adam)), &[0.5, -1.0, 2.0, 0.0]).unwrap();
        let ((back, errors), train) = load_with_error_map(&path).unwrap();
        let (state_back, adam_back) = train.unwrap();
        assert_eq!((state_back.step, adam_back, back.params.clone()), (5, adam.clone(), model.params.clone()));
        assert_eq!(errors.unwrap(), [0.5, -1.0, 2.0, 0.0]);
        let (plain, train) = load(&path).unwrap();
        assert_eq!((plain.params, train.map(|t| t.1)), (model.params.clone(), Some(adam.clone())));
        // No errors, or no training state: no array.
        save_with_error_map(&path, &model, Some((&state, &adam)), &[]).unwrap();
        assert!(load_with_error_map(&path).unwrap().0 .1.is_none());
        save_with_error_map(&path, &model, None, &[1.0]).unwrap();
        let ((_, errors), train) = load_with_error_map(&path).unwrap();
        assert!(errors.is_none() && train.is_none());
    }
}

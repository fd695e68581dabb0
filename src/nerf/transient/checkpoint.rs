//! The transient model file (`scene2nerf train --transient -o MODEL`): the layout of the steady
//! model file (`nerf::checkpoint`) under its own magic, so that every command can tell the two
//! apart from the first 8 bytes. Written atomically (`io::atomic_write`): a killed run leaves
//! the previous checkpoint intact.
//!
//! Layout (little endian): `S2NTNRF1`, a u64 header length, the header as JSON ([`Header`]),
//! then the f32 arrays the header lists, in order: `params`, `occupancy`, and with training
//! state `adam_m`, `adam_v`. Occupied flags are recomputed from the values on load exactly as
//! training thresholds them, so a resumed run continues bit for bit.

use std::fs;
use std::io::Read;
use std::path::Path;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::model::{TransientConfig, TransientModel};
use super::trainer::TrainState;
use crate::nerf::adam::Adam;
use crate::nerf::checkpoint::{
    array_list, check_model_config, model_arrays, occupancy_threshold, read_file, split_header, write_file, Arrays,
};
use crate::nerf::field::Field;

const MAGIC: &[u8; 8] = b"S2NTNRF1";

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

/// Whether `path` starts like a transient model file (false when it cannot be read).
pub fn is_transient_model(path: &Path) -> bool {
    let mut head = [0u8; 8];
    fs::File::open(path).and_then(|mut f| f.read_exact(&mut head)).is_ok() && &head == MAGIC
}

/// Writes `model` (and `train`/`adam` when given) to `path` atomically.
pub fn save(path: &Path, model: &TransientModel, train: Option<(&TrainState, &Adam)>) -> Result<()> {
    let arrays = model_arrays(&model.params, &model.occupancy, train.map(|(_, adam)| adam));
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
    read_file(path, parse)
}

/// Parses a transient model file: the steady file's checks (`nerf::checkpoint`: header and
/// array lengths against the bytes present, every number a render loop depends on) and the
/// time model's sizes.
fn parse(bytes: &[u8]) -> Result<(TransientModel, Option<(TrainState, Adam)>)> {
    let (json, at) = split_header(bytes, MAGIC, "scene2nerf transient model file")?;
    let header: Header = serde_json::from_slice(json).context("malformed header")?;
    check_model_config(&header.model.base, header.white_level, header.occupancy_threshold)?;
    let time = &header.model.time;
    ensure!(time.axis.bins >= 1 && time.axis.bins <= 1 << 16, "the time axis must have 1..=65536 bins");
    ensure!(time.basis.len() <= 16, "at most 16 indirect basis kernels");
    let mut arrays = Arrays::read(bytes, at, &header.arrays)?;
    let field = Field::with_outputs(&header.model.base.field, time.outputs());
    let (params, occupancy, train) = arrays.model_parts(
        field.n_params,
        header.model.base.occupancy.resolution,
        header.occupancy_threshold,
        header.train,
    )?;
    Ok((TransientModel { config: header.model, field, params, occupancy, white_level: header.white_level }, train))
}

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
use std::io::{BufWriter, Read, Write};
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::model::{TransientConfig, TransientModel};
use super::trainer::TrainState;
use crate::nerf::adam::Adam;
use crate::nerf::field::Field;
use crate::nerf::occupancy::OccupancyGrid;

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
    let mut arrays: Vec<(&str, &[f32])> = vec![("params", &model.params), ("occupancy", &model.occupancy.values)];
    if let Some((_, adam)) = train {
        arrays.push(("adam_m", &adam.m));
        arrays.push(("adam_v", &adam.v));
    }
    let values = &model.occupancy.values;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len().max(1) as f64;
    let header = Header {
        model: model.config.clone(),
        white_level: model.white_level,
        occupancy_threshold: (mean as f32).min(model.config.base.occupancy.threshold),
        train: train.map(|(t, _)| t.clone()),
        arrays: arrays.iter().map(|(n, a)| (n.to_string(), a.len())).collect(),
    };
    let json = serde_json::to_vec(&header).context("serialising the model header")?;
    crate::io::atomic_write(path, |tmp| {
        let file = fs::File::create(tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        out.write_all(MAGIC)?;
        out.write_all(&(json.len() as u64).to_le_bytes())?;
        out.write_all(&json)?;
        for (_, a) in &arrays {
            let bytes: Vec<u8> = a.iter().flat_map(|v| v.to_le_bytes()).collect();
            out.write_all(&bytes)?;
        }
        out.flush().with_context(|| format!("writing {}", tmp.display()))
    })
}

/// Reads a transient model file; returns the model and, if present, its training state.
pub fn load(path: &Path) -> Result<(TransientModel, Option<(TrainState, Adam)>)> {
    let mut bytes = Vec::new();
    fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .with_context(|| format!("reading model {}", path.display()))?;
    parse(&bytes).with_context(|| format!("reading model {}", path.display()))
}

fn parse(bytes: &[u8]) -> Result<(TransientModel, Option<(TrainState, Adam)>)> {
    ensure!(bytes.len() >= 16 && &bytes[..8] == MAGIC, "not a scene2nerf transient model file (bad magic)");
    let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap());
    ensure!(len <= (bytes.len() - 16) as u64, "truncated header");
    let len = len as usize;
    let header: Header = serde_json::from_slice(&bytes[16..16 + len]).context("malformed header")?;
    header.model.base.field.validate().context("invalid field configuration")?;
    let time = &header.model.time;
    ensure!(time.axis.bins >= 1 && time.axis.bins <= 1 << 16, "the time axis must have 1..=65536 bins");
    ensure!(time.basis.len() <= 16, "at most 16 indirect basis kernels");
    let mut at = 16 + len;
    let mut arrays = std::collections::HashMap::new();
    for (name, n) in &header.arrays {
        // Checked against the file's size before anything is allocated.
        let end = n.checked_mul(4).and_then(|b| b.checked_add(at)).filter(|&e| e <= bytes.len());
        let end = end.with_context(|| format!("truncated array {name:?}"))?;
        let a: Vec<f32> = bytes[at..end].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        arrays.insert(name.clone(), a);
        at = end;
    }
    ensure!(at == bytes.len(), "{} trailing bytes", bytes.len() - at);
    let field = Field::with_outputs(&header.model.base.field, time.outputs());
    let mut take = |name: &str, want: usize| -> Result<Vec<f32>> {
        let a = arrays.remove(name).with_context(|| format!("missing array {name:?}"))?;
        ensure!(a.len() == want, "array {name:?} has {} values, the configuration needs {want}", a.len());
        Ok(a)
    };
    let params = take("params", field.n_params)?;
    let r = header.model.base.occupancy.resolution;
    ensure!((1..=1024).contains(&r), "the occupancy grid must have 1..=1024 cells a side, got {r}");
    let values = take("occupancy", r * r * r)?;
    let occupied = values.iter().map(|&v| v > header.occupancy_threshold).collect();
    let occupancy = OccupancyGrid { resolution: r, values, occupied };
    let train = match header.train {
        None => None,
        Some(state) => {
            let m = take("adam_m", field.n_params)?;
            let v = take("adam_v", field.n_params)?;
            let t = state.step;
            Some((state, Adam { m, v, t }))
        }
    };
    if params.iter().any(|p| !p.is_finite()) {
        bail!("the parameters contain NaN or infinity");
    }
    Ok((TransientModel { config: header.model, field, params, occupancy, white_level: header.white_level }, train))
}

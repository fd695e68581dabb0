//! The model file (`scene2nerf train -o MODEL`): one file holding a model and, while training,
//! the state to resume it. Written atomically (`io::atomic_write`), so a killed run leaves the
//! previous checkpoint intact.
//!
//! Layout (little endian): the 8 bytes `S2NNERF1`, a u64 header length, the header as JSON
//! ([`Header`]), then the f32 arrays the header lists, in order: `params`, `occupancy`
//! (values), then with training state `adam_m`, `adam_v`. Occupied flags are recomputed from
//! the values on load exactly as training thresholds them.

use std::fs;
use std::io::{BufWriter, Read, Write};
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use super::field::Field;
use super::model::{Model, ModelConfig};
use super::occupancy::OccupancyGrid;
use super::trainer::TrainState;

const MAGIC: &[u8; 8] = b"S2NNERF1";

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Header {
    pub model: ModelConfig,
    pub white_level: f32,
    pub hdr: bool,
    /// The threshold the occupied flags were computed with (`OccupancyGrid::apply`): the flags
    /// are rebuilt from the stored values with it instead of being stored.
    pub occupancy_threshold: f32,
    pub train: Option<TrainState>,
    /// (name, length) of each f32 array that follows.
    pub arrays: Vec<(String, usize)>,
}

/// Writes `model` (and `train`/`adam` when given) to `path` atomically.
pub fn save(path: &Path, model: &Model, train: Option<(&TrainState, &Adam)>) -> Result<()> {
    let mut arrays: Vec<(&str, &[f32])> = vec![("params", &model.params), ("occupancy", &model.occupancy.values)];
    if let Some((_, adam)) = train {
        arrays.push(("adam_m", &adam.m));
        arrays.push(("adam_v", &adam.v));
    }
    let header = Header {
        model: model.config.clone(),
        white_level: model.white_level,
        hdr: model.hdr,
        occupancy_threshold: occupancy_threshold(&model.occupancy, model.config.occupancy.threshold),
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
            let mut bytes = Vec::with_capacity(a.len() * 4);
            for v in a.iter() {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            out.write_all(&bytes)?;
        }
        out.flush().with_context(|| format!("writing {}", tmp.display()))
    })
}

fn occupancy_threshold(grid: &OccupancyGrid, cap: f32) -> f32 {
    let mean = grid.values.iter().map(|&v| v as f64).sum::<f64>() / grid.values.len().max(1) as f64;
    (mean as f32).min(cap)
}

/// Reads a model file; returns the model and, if present, its training state.
pub fn load(path: &Path) -> Result<(Model, Option<(TrainState, Adam)>)> {
    let mut bytes = Vec::new();
    fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .with_context(|| format!("reading model {}", path.display()))?;
    parse(&bytes).with_context(|| format!("reading model {}", path.display()))
}

fn parse(bytes: &[u8]) -> Result<(Model, Option<(TrainState, Adam)>)> {
    ensure!(bytes.len() >= 16 && &bytes[..8] == MAGIC, "not a scene2nerf model file (bad magic)");
    let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
    ensure!(bytes.len() >= 16 + len, "truncated header");
    let header: Header = serde_json::from_slice(&bytes[16..16 + len]).context("malformed header")?;
    header.model.field.validate().context("invalid field configuration")?;
    let mut at = 16 + len;
    let mut arrays = std::collections::HashMap::new();
    for (name, n) in &header.arrays {
        let end = at + n * 4;
        ensure!(bytes.len() >= end, "truncated array {name:?}");
        let a: Vec<f32> = bytes[at..end].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        arrays.insert(name.clone(), a);
        at = end;
    }
    ensure!(at == bytes.len(), "{} trailing bytes", bytes.len() - at);
    let field = Field::new(&header.model.field);
    let mut take = |name: &str, want: usize| -> Result<Vec<f32>> {
        let a = arrays.remove(name).with_context(|| format!("missing array {name:?}"))?;
        ensure!(a.len() == want, "array {name:?} has {} values, the configuration needs {want}", a.len());
        Ok(a)
    };
    let params = take("params", field.n_params)?;
    let r = header.model.occupancy.resolution;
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
    let model =
        Model { config: header.model, field, params, occupancy, white_level: header.white_level, hdr: header.hdr };
    Ok((model, train))
}

//! The model file (`scene2nerf train -o MODEL`): one file holding a model and, while training,
//! the state to resume it. Written atomically (`io::atomic_write`), so a killed run leaves the
//! previous checkpoint intact.
//!
//! Layout (little endian): the 8 bytes `S2NNERF1`, a u64 header length, the header as JSON
//! ([`Header`]), then the f32 arrays the header lists, in order: `params`, `occupancy`
//! (values), then with training state `adam_m`, `adam_v` and, when training draws rays through
//! an error map (`error_map`), its per-tile errors `error_map`. Occupied flags are recomputed
//! from the values on load exactly as training thresholds them. A reader skips arrays it does
//! not take, so files with an error map load in any version that reads the rest.
//!
//! Reading trusts nothing in the file: the header length and every array length are checked
//! against the bytes that follow, the occupancy resolution against the size policy
//! ([`crate::limits`]), and every number a render loop depends on (march step, sample cap,
//! scene box, white level) for being finite and in range, so that a broken or hostile file is
//! an error naming what is wrong, never a panic, a huge allocation or a loop without end.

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
    save_with_error_map(path, model, train, &[])
}

/// [`save`] with a training error map's per-tile errors (not written when empty).
pub fn save_with_error_map(
    path: &Path,
    model: &Model,
    train: Option<(&TrainState, &Adam)>,
    error_map: &[f32],
) -> Result<()> {
    let arrays = model_arrays(&model.params, &model.occupancy, train.map(|(_, adam)| (adam, error_map)));
    let header = Header {
        model: model.config.clone(),
        white_level: model.white_level,
        hdr: model.hdr,
        occupancy_threshold: occupancy_threshold(&model.occupancy, model.config.occupancy.threshold),
        train: train.map(|(t, _)| t.clone()),
        arrays: array_list(&arrays),
    };
    write_file(path, MAGIC, &header, &arrays)
}

/// The arrays of a model file in order: parameters, occupancy values and, while training,
/// Adam's moments and the error map's per-tile errors (not written when empty).
pub(crate) fn model_arrays<'a>(
    params: &'a [f32],
    occupancy: &'a OccupancyGrid,
    train: Option<(&'a Adam, &'a [f32])>,
) -> Vec<(&'static str, &'a [f32])> {
    let mut arrays: Vec<(&str, &[f32])> = vec![("params", params), ("occupancy", &occupancy.values)];
    if let Some((adam, error_map)) = train {
        arrays.push(("adam_m", &adam.m));
        arrays.push(("adam_v", &adam.v));
        if !error_map.is_empty() {
            arrays.push(("error_map", error_map));
        }
    }
    arrays
}

/// The header's (name, length) list of `arrays`.
pub(crate) fn array_list(arrays: &[(&str, &[f32])]) -> Vec<(String, usize)> {
    arrays.iter().map(|(n, a)| (n.to_string(), a.len())).collect()
}

/// Writes a model file atomically: `magic`, the header's JSON length (u64) and JSON, then the
/// f32 arrays in order, little endian.
pub(crate) fn write_file<H: Serialize>(
    path: &Path,
    magic: &[u8; 8],
    header: &H,
    arrays: &[(&str, &[f32])],
) -> Result<()> {
    let json = serde_json::to_vec(header).context("serialising the model header")?;
    crate::io::atomic_write(path, |tmp| {
        let file = fs::File::create(tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        out.write_all(magic)?;
        out.write_all(&(json.len() as u64).to_le_bytes())?;
        out.write_all(&json)?;
        for (_, a) in arrays {
            let mut bytes = Vec::with_capacity(a.len() * 4);
            for v in a.iter() {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            out.write_all(&bytes)?;
        }
        out.flush().with_context(|| format!("writing {}", tmp.display()))
    })
}

/// The threshold the occupied flags are computed with (`OccupancyGrid::apply`): the mean
/// value, capped at the configured threshold.
pub(crate) fn occupancy_threshold(grid: &OccupancyGrid, cap: f32) -> f32 {
    let mean = grid.values.iter().map(|&v| v as f64).sum::<f64>() / grid.values.len().max(1) as f64;
    (mean as f32).min(cap)
}

/// Reads a model file; returns the model and, if present, its training state.
pub fn load(path: &Path) -> Result<(Model, Option<(TrainState, Adam)>)> {
    read_file(path, |bytes| parse(bytes).map(|(model, train, _)| (model, train)))
}

/// A model file read for training: the model with its error map's per-tile errors (None
/// without training state, or when the file has none), and the training state `S` with Adam's
/// moments, as [`load_with_error_map`] and its transient twin return it.
pub type WithErrorMap<M, S> = ((M, Option<Vec<f32>>), Option<(S, Adam)>);

/// [`load`], with the training error map's per-tile errors beside the model (the shape
/// `train_loop::resume_or_start` takes).
pub fn load_with_error_map(path: &Path) -> Result<WithErrorMap<Model, TrainState>> {
    read_file(path, |bytes| {
        let (model, train, error_map) = parse(bytes)?;
        let error_map = train.as_ref().and(error_map);
        Ok(((model, error_map), train))
    })
}

/// Reads the file at `path` whole and parses it with `parse`; errors name the file.
pub(crate) fn read_file<T>(path: &Path, parse: impl FnOnce(&[u8]) -> Result<T>) -> Result<T> {
    let mut bytes = Vec::new();
    fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .with_context(|| format!("reading model {}", path.display()))?;
    parse(&bytes).with_context(|| format!("reading model {}", path.display()))
}

/// The largest march sample cap a model may ask for (`ModelConfig::for_dataset` chooses at most
/// 4096): the cap bounds the work a ray can take when the step is tiny.
const MAX_MARCH_SAMPLES: usize = 1 << 16;

/// Checks the numbers of a model's configuration that loops and allocations depend on, with
/// the header's white level and occupancy threshold.
pub(crate) fn check_model_config(m: &ModelConfig, white_level: f32, occupancy_threshold: f32) -> Result<()> {
    m.field.validate().context("invalid field configuration")?;
    let march = &m.render.march;
    ensure!(march.step.is_finite() && march.step > 0.0, "the march step must be positive, got {}", march.step);
    ensure!(
        (1..=MAX_MARCH_SAMPLES).contains(&march.max_samples),
        "the march sample cap must be 1..={MAX_MARCH_SAMPLES}, got {}",
        march.max_samples
    );
    ensure!(march.near.is_finite() && march.near >= 0.0, "the near distance must be ≥ 0, got {}", march.near);
    ensure!(
        m.scene.min.iter().all(|v| v.is_finite()) && m.scene.size.is_finite() && m.scene.size > 0.0,
        "the scene box must be finite with a positive size, got min {:?} size {}",
        m.scene.min,
        m.scene.size
    );
    ensure!(
        m.render.background.iter().all(|v| v.is_finite()) && m.render.stop_transmittance.is_finite(),
        "the background and stop transmittance must be finite"
    );
    ensure!(white_level.is_finite() && white_level > 0.0, "the white level must be positive, got {}", white_level);
    ensure!(occupancy_threshold.is_finite(), "the occupancy threshold is {}", occupancy_threshold);
    let r = m.occupancy.resolution as u64;
    ensure!(r >= 1, "the occupancy resolution must be at least 1");
    crate::limits::OCCUPANCY_RESOLUTION.check(r, "the occupancy grid")?;
    crate::limits::check_memory("the occupancy grid", &[r, r, r], 4)?;
    Ok(())
}

/// Splits a model file into its header's JSON and the offset of the arrays after it, checking
/// the magic (`what` names the kind of file) and the header length against the bytes present.
pub(crate) fn split_header<'a>(bytes: &'a [u8], magic: &[u8; 8], what: &str) -> Result<(&'a [u8], usize)> {
    ensure!(bytes.len() >= 16 && &bytes[..8] == magic, "not a {what} (bad magic)");
    let claimed = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    let after = (bytes.len() - 16) as u64;
    ensure!(claimed <= after, "the header length is {claimed} bytes but only {after} bytes follow it (truncated?)");
    let len = claimed as usize;
    Ok((&bytes[16..16 + len], 16 + len))
}

/// The named f32 arrays of a model file.
pub(crate) struct Arrays(std::collections::HashMap<String, Vec<f32>>);

impl Arrays {
    /// Takes the array `name` out, if the file has it (optional arrays such as `error_map`).
    pub(crate) fn take_optional(&mut self, name: &str) -> Option<Vec<f32>> {
        self.0.remove(name)
    }

    /// Reads the arrays `list` names from `bytes[at..]`, each length checked against the bytes
    /// left before anything is allocated; the arrays must end the file.
    pub(crate) fn read(bytes: &[u8], mut at: usize, list: &[(String, usize)]) -> Result<Arrays> {
        let mut arrays = std::collections::HashMap::new();
        for (name, n) in list {
            let left = (bytes.len() - at) as u64;
            crate::limits::check_claim(format!("array {name:?}"), *n as u64, 4, left)?;
            let end = at + n * 4;
            let a: Vec<f32> =
                bytes[at..end].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
            arrays.insert(name.clone(), a);
            at = end;
        }
        ensure!(at == bytes.len(), "{} trailing bytes", bytes.len() - at);
        Ok(Arrays(arrays))
    }

    /// Takes array `name`, which must hold `want` values.
    pub(crate) fn take(&mut self, name: &str, want: usize) -> Result<Vec<f32>> {
        let a = self.0.remove(name).with_context(|| format!("missing array {name:?}"))?;
        ensure!(a.len() == want, "array {name:?} has {} values, the configuration needs {want}", a.len());
        Ok(a)
    }

    /// A model's arrays (see [`model_arrays`]): its `n_params` parameters (all finite), its
    /// occupancy grid of `resolution`³ cells with the flags recomputed at `threshold` exactly as
    /// training thresholds them, and, when `train` is given, Adam's moments at its step.
    pub(crate) fn model_parts<R>(
        &mut self,
        n_params: usize,
        resolution: usize,
        threshold: f32,
        train: Option<TrainState<R>>,
    ) -> Result<ModelParts<R>> {
        let params = self.take("params", n_params)?;
        let r = resolution;
        let values = self.take("occupancy", r * r * r)?;
        let occupied = values.iter().map(|&v| v > threshold).collect();
        let occupancy = OccupancyGrid { resolution: r, values, occupied, free: Vec::new() };
        let train = match train {
            None => None,
            Some(state) => {
                let m = self.take("adam_m", n_params)?;
                let v = self.take("adam_v", n_params)?;
                let t = state.step;
                Some((state, Adam { m, v, t }))
            }
        };
        if params.iter().any(|p| !p.is_finite()) {
            bail!("the parameters contain NaN or infinity");
        }
        Ok((params, occupancy, train))
    }
}

/// Parameters, occupancy grid and training state of a model file.
pub(crate) type ModelParts<R> = (Vec<f32>, OccupancyGrid, Option<(TrainState<R>, Adam)>);

/// A parsed model file: the model, its training state and its error map's errors.
type Parsed = (Model, Option<(TrainState, Adam)>, Option<Vec<f32>>);

fn parse(bytes: &[u8]) -> Result<Parsed> {
    let (json, at) = split_header(bytes, MAGIC, "scene2nerf model file")?;
    let header: Header = serde_json::from_slice(json).context("malformed header")?;
    check_model_config(&header.model, header.white_level, header.occupancy_threshold)?;
    let mut arrays = Arrays::read(bytes, at, &header.arrays)?;
    let field = Field::new(&header.model.field);
    let (params, occupancy, train) = arrays.model_parts(
        field.n_params,
        header.model.occupancy.resolution,
        header.occupancy_threshold,
        header.train,
    )?;
    let error_map = arrays.take_optional("error_map");
    let model =
        Model { config: header.model, field, params, occupancy, white_level: header.white_level, hdr: header.hdr };
    Ok((model, train, error_map))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes of a tiny model file (2 hash levels of 16 entries, one 32-wide MLP layer each).
    fn tiny_model_bytes() -> Vec<u8> {
        let config = ModelConfig::tiny();
        let model = Model::new(config, 7, 1.0, false);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.model");
        save(&path, &model, None).unwrap();
        fs::read(&path).unwrap()
    }

    /// The same file with its header changed by `edit` (and its length field updated).
    fn with_header(bytes: &[u8], edit: impl FnOnce(&mut Header)) -> Vec<u8> {
        let len = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
        let mut header: Header = serde_json::from_slice(&bytes[16..16 + len]).unwrap();
        edit(&mut header);
        let json = serde_json::to_vec(&header).unwrap();
        [MAGIC.as_slice(), &(json.len() as u64).to_le_bytes(), &json, &bytes[16 + len..]].concat()
    }

    fn message(bytes: &[u8]) -> String {
        match parse(bytes) {
            Ok(_) => panic!("the file must be rejected"),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn a_saved_model_parses_back() {
        let bytes = tiny_model_bytes();
        let (model, train, error_map) = parse(&bytes).unwrap();
        assert!(train.is_none() && error_map.is_none());
        assert_eq!(model.occupancy.values.len(), 64);
        assert_eq!(model.params.len(), model.field.n_params);
    }

    #[test]
    fn an_error_map_round_trips_and_plain_loading_skips_it() {
        let model = Model::new(ModelConfig::tiny(), 7, 1.0, false);
        let state = TrainState {
            step: 3,
            seconds: 0.5,
            rays: 64,
            config: crate::nerf::trainer::TrainConfig::default(),
            dataset: "d".into(),
            log: Vec::new(),
            loss_window: (0.0, 0),
        };
        let adam = Adam { m: vec![0.25; model.field.n_params], v: vec![0.5; model.field.n_params], t: 3 };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.model");
        save_with_error_map(&path, &model, Some((&state, &adam)), &[0.5, -1.0, 2.0]).unwrap();
        let ((_, errors), train) = load_with_error_map(&path).unwrap();
        let (back, moments) = train.unwrap();
        assert_eq!((back.step, moments), (3, adam.clone()));
        assert_eq!(errors.unwrap(), [0.5, -1.0, 2.0]);
        let (loaded, train) = load(&path).unwrap();
        assert_eq!((loaded.params, train.map(|t| t.1)), (model.params.clone(), Some(adam.clone())));
        // Without an error map (or without training state) the array is not written.
        save_with_error_map(&path, &model, Some((&state, &adam)), &[]).unwrap();
        assert!(load_with_error_map(&path).unwrap().0 .1.is_none());
    }

    #[test]
    fn header_length_of_u64_max_is_an_error_not_a_wrapped_slice() {
        let mut bytes = tiny_model_bytes();
        for claimed in [u64::MAX, u64::MAX - 15, bytes.len() as u64] {
            bytes[8..16].copy_from_slice(&claimed.to_le_bytes());
            let m = message(&bytes);
            assert!(m.contains("header length") && m.contains(&claimed.to_string()), "{m}");
        }
    }

    #[test]
    fn array_lengths_near_2_pow_62_are_errors_not_wrapped_slices() {
        let bytes = tiny_model_bytes();
        for n in [1usize << 62, (1 << 62) + 1, usize::MAX / 4 + 1, usize::MAX] {
            let broken = with_header(&bytes, |h| h.arrays[0].1 = n);
            let m = message(&broken);
            assert!(m.contains("\"params\"") && m.contains(&n.to_string()), "{m}");
        }
    }

    #[test]
    fn occupancy_resolution_whose_cube_overflows_is_an_error() {
        let bytes = tiny_model_bytes();
        // (2^22)^3 = 2^66 overflows usize; 2000^3 × 4 bytes = 32 GB is beyond the memory limit.
        for (r, expect) in [(1usize << 22, "occupancy grid cells a side"), (1025, "occupancy grid cells a side")] {
            let m = message(&with_header(&bytes, |h| h.model.occupancy.resolution = r));
            assert!(m.contains(expect) && m.contains(&r.to_string()), "{m}");
        }
        assert!(message(&with_header(&bytes, |h| h.model.occupancy.resolution = 0)).contains("at least 1"));
    }

    #[test]
    fn numbers_render_loops_depend_on_are_checked() {
        let bytes = tiny_model_bytes();
        let m = message(&with_header(&bytes, |h| h.model.render.march.step = 0.0));
        assert!(m.contains("march step"), "{m}");
        let m = message(&with_header(&bytes, |h| h.model.render.march.max_samples = usize::MAX));
        assert!(m.contains("sample cap"), "{m}");
        let m = message(&with_header(&bytes, |h| h.model.scene.size = -2.0));
        assert!(m.contains("scene box"), "{m}");
        let m = message(&with_header(&bytes, |h| h.white_level = -1.0));
        assert!(m.contains("white level"), "{m}");
    }
}

//! A CPU radiance field in the design of Instant-NGP (Müller et al. 2022) as nerfacc's
//! instant-ngp example trains it: hash encoding, tiny MLPs, spherical-harmonics view encoding,
//! occupancy grid, forward and backward by hand. Trains on NeRF-synthetic style datasets
//! (transforms json + PNG or EXR images); stage before: `transient` separation (or any
//! dataset); after: `pipeline` (report).
//!
//! Modules, primitive to whole: `rng`, `hash_grid`, `mlp`, `sh`, `composite`, `adam`,
//! `occupancy`, `march` (the primitives, each with its own tests), `field` (the network),
//! `dataset` (loading and HDR normalisation), `model` (a trained field with its scene box and
//! grid, rendering), `checkpoint` (the model file), `trainer`, `mesh` (marching cubes).
//! Units: world positions in scene units, the scene box mapped to the unit cube for the
//! encoding and the grid; colours linear in the dataset's normalised [0, 1] scale.

pub mod adam;
pub mod composite;
pub mod field;
pub mod hash_grid;
pub mod march;
pub mod mlp;
pub mod occupancy;
pub mod rng;
pub mod sh;
pub mod checkpoint;
pub mod dataset;
pub mod model;
pub mod trainer;
pub mod evaluate;
pub mod mesh;

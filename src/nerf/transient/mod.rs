//! A time-resolved radiance field trained on the transient cubes themselves (after Transient
//! NeRF, Malik et al. 2023, and Flying with Photons, Malik et al. 2024, on the CPU): one shared
//! density, per sample a direct response placed in time by geometry and a few indirect
//! coefficients on a fixed delay basis, so that one field renders novel-view transients, their
//! direct and indirect parts and depth. Stage before: `render` (or `spad`) folders; after:
//! `render-nerf` writes render folders that `separate` and the rest read unchanged.
//!
//! Modules: `time` (splats, the delay basis, the instrument response, the losses), `field`
//! (the network's forward and backward, built on the steady field's hash grid, MLP kernels and
//! compositing), `data` (a render folder as training data), `carve` (the free space the cubes show, for the
//! occupancy grid), `model` (a trained field and its
//! rendering), `checkpoint` (the model file), `trainer`, `evaluate` (held-out metrics).

pub mod carve;
pub mod checkpoint;
pub mod data;
pub mod evaluate;
pub mod field;
pub mod model;
pub mod time;
pub mod trainer;

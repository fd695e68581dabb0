//! Transient cubes after rendering: reading them, splitting them into direct and indirect
//! images, and turning clean ones into what a SPAD camera records.
//!
//! The stage before is `render`, whose output layout (`render/mod.rs`) is read by [`layout`];
//! the stage after is `pipeline`, which turns the separated images into NeRF datasets.
//!
//! - [`cube`]: one view's H×W×T histogram cube, validated (finite values, the shape render.json
//!   promises) with errors naming the view and the pixel.
//! - [`separation`]: per-pixel direct/indirect separation methods (the paper's peak window and
//!   better ones) and their error against the renderer's exact split.
//! - [`footprint`]: the footprint window, the indirect light under it a ramp or taken from the
//!   neighbours (the default, the best measured).
//! - [`gmm`]: the Gaussian-mixture split of Flying with Photons, a baseline.
//! - [`spad`]: the SPAD sensor model (photon budget, Poisson counts, timing jitter, dark counts,
//!   pile-up) and Coates' pile-up correction.
//! - [`batch`]: both applied to a whole render folder, resumable view by view.
//! - [`rng`]: the counter-seeded random streams and samplers the sensor model draws from.
//!
//! Time is optical path length (OPL) in scene units (metres): bin k covers
//! `[start_opl + k·bin_width_opl, start_opl + (k+1)·bin_width_opl)`, time = OPL / [`SPEED_OF_LIGHT_M_PER_S`].

pub mod batch;
pub mod cube;
pub mod footprint;
pub mod gmm;
pub mod layout;
pub mod rng;
pub mod separation;
pub mod spad;

/// c in metres per second: converts OPL in metres to time and picoseconds of jitter to OPL.
pub const SPEED_OF_LIGHT_M_PER_S: f64 = 299_792_458.0;

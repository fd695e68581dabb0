//! scene2nerf: a Blender or Mitsuba scene in, a multi-view transient (time-of-flight) dataset,
//! its direct/indirect separation and one radiance field per component out, on the CPU.
//!
//! The module tree follows the data flow of `DESIGN.md`; data moves forward through it and
//! nothing reaches back:
//!
//! ```text
//! scene2nerf_converters (poses) → scene (loading) → render (transient path tracer)
//!   → transient (separation, SPAD model) → nerf (hash-grid radiance field) → pipeline (run, report, export)
//! ```
//!
//! `io` (npy/EXR/PNG, atomic writes), `clock` (process CPU time), `cubes` (transient cubes on disk: the compact format,
//! `.npy`, the one reader), `metrics` (PSNR/SSIM) and `limits` (the size policy every parser and flag is checked
//! against, from the converters crate) are shared by every stage.
//! This crate is the application's library: its functions return `anyhow::Result` with context
//! naming the file and element at fault; the standalone converters crate has a typed error.

pub mod clock;
pub mod cubes;
pub mod io;
pub use scene2nerf_converters::limits;
pub mod metrics;
pub mod nerf;
pub mod pipeline;
pub mod render;
pub mod scene;
pub mod transient;

pub use scene2nerf_converters as converters;

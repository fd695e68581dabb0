//! Integration tests: each runs the real `scene2nerf` executable in a fresh temporary folder on
//! the small fixtures in `fixtures/`. One binary, one module a subcommand.

mod blender;
mod convert;
mod limits;
mod nerf;
mod nerfstudio;
mod render;
mod run;
mod scene;
mod separate;
mod slurm;
mod spad;
mod sweep;
mod tfield;
mod util;

//! One module a subcommand: its clap arguments, their validation into library options, and the
//! call into the library.

pub mod convert;
pub mod eval;
pub mod export;
pub mod mesh;
pub mod render;
pub mod render_nerf;
pub mod run;
pub mod separate;
pub mod spad;
pub mod sweep;
pub mod train;

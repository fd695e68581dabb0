//! Integration tests: each runs the real `scene2nerf` executable in a fresh temporary folder on
//! the small fixtures in `fixtures/`. One binary, one module a subcommand.

mod util;
mod convert;
mod nerf;
mod sweep;

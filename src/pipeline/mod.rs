//! The whole pipeline (`scene2nerf run`): sweep → render → separate → datasets → two NeRFs →
//! evaluation → mesh → report, each stage resumable; and `export` for external NeRF tools.

pub mod plot;
pub mod stage;
pub mod report;

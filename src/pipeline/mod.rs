//! The whole pipeline (`scene2nerf run`): sweep → render → separate → datasets → two NeRFs →
//! evaluation → mesh → report, each stage resumable; and `export` for external NeRF tools.

pub mod bundled;
pub mod export;
pub mod figures;
pub mod input;
pub mod plot;
pub mod report;
pub mod run;
pub mod stage;

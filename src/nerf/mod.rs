//! A CPU radiance field in the design of Instant-NGP (Müller et al. 2022) as nerfacc's
//! instant-ngp example trains it: hash encoding, tiny MLPs, spherical-harmonics view encoding,
//! occupancy grid, forward and backward by hand. Trains on NeRF-synthetic style datasets
//! (transforms json + PNG or EXR images); stage before: `transient` separation (or any
//! dataset); after: `pipeline` (report).
//!
//! Modules, primitive to whole: `rng`, `hash_grid`, `mlp`, `sh`, `composite`, `adam`,
//! `occupancy`, `march`, `error_map` (the primitives, each with its own tests), `field` (the network),
//! `dataset` (loading and HDR normalisation), `model` (a trained field with its scene box and
//! grid, rendering), `checkpoint` (the model file), `train_loop` (the loop, batch layout and
//! log both fields train with), `trainer`, `mesh` (marching cubes), `mesh_score` (Chamfer and F-score against the scene), `transient` (the
//! time-resolved field built on these).
//! Units: world positions in scene units, the scene box mapped to the unit cube for the
//! encoding and the grid; colours linear in the dataset's normalised [0, 1] scale.

/// Defines `fn $name(args) -> ret` (with the given visibility) that runs `$generic::<G>(args)`
/// compiled for the detected instruction set ([`field::Isa::detect`]), G being that set's
/// matrix kernel ([`mlp::Gemm`]). Defined here, before the modules, so that all of them can use
/// it. (A closure inside a `#[target_feature]` function is compiled without those features:
/// parallel loops call a function made by this macro from inside their closures.)
macro_rules! per_isa {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty = $generic:ident) => {
        $(#[$doc])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                unsafe fn with_avx512($($arg: $ty),*) -> $ret {
                    $generic::<$crate::nerf::mlp::Avx512>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn with_avx2($($arg: $ty),*) -> $ret {
                    $generic::<$crate::nerf::mlp::Avx2>($($arg),*)
                }
                match $crate::nerf::field::Isa::detect() {
                    // SAFETY: `Isa::detect` only returns these when the CPU has the features.
                    $crate::nerf::field::Isa::Avx512 => return unsafe { with_avx512($($arg),*) },
                    $crate::nerf::field::Isa::Avx2 => return unsafe { with_avx2($($arg),*) },
                    $crate::nerf::field::Isa::Portable => {}
                }
            }
            $generic::<$crate::nerf::mlp::Portable>($($arg),*)
        }
    };
}

pub mod adam;
pub mod checkpoint;
pub mod composite;
pub mod dataset;
pub mod error_map;
pub mod evaluate;
pub mod field;
pub mod hash_grid;
pub mod march;
pub mod mesh;
pub mod mesh_score;
pub mod mlp;
pub mod model;
pub mod occupancy;
pub mod rng;
pub mod sh;
pub mod train_loop;
pub mod trainer;
pub mod transient;

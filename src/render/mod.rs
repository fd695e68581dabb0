//! The transient path tracer: BVH ray casting, next-event estimation toward the pulsed source,
//! per-bounce time-resolved histograms. Consumes `scene`, writes the render layout below, which
//! `transient` (separation, SPAD) and `pipeline` read.
//!
//! # The render layout (a contract: users, scripts and later stages rely on it)
//!
//! ```text
//! DIR/render.json                  every parameter, the time window, timings, paths/s, and the
//!                                  views: {index, name, dir, transform_matrix (4×4 camera-to-world,
//!                                  NeRF convention), fl_x, fl_y, cx, cy, w, h, seconds, ...}
//! DIR/view_NNNN/transient.npy      float32, shape H×W×T (C order, row 0 = top of the image):
//!                                  radiance arriving in time bin k, all bounces
//! DIR/view_NNNN/steady.exr         Σ_k transient (the image without time)
//! DIR/view_NNNN/direct_gt.exr      the exact one-bounce image (same window)
//! DIR/view_NNNN/indirect_gt.exr    the exact two-or-more-bounce image; direct + indirect = steady
//! DIR/view_NNNN/*.png              previews (tone mapping described in io::write_png_preview)
//! DIR/view_NNNN/view.json          written last, atomically: the view is complete
//! ```
//!
//! Bin k covers optical path length [start_opl + k·bin_width_opl, start_opl + (k+1)·bin_width_opl)
//! in scene units (time = OPL / c). Images are monochrome; EXRs store R = G = B.

pub mod accel;
pub mod bsdf;
pub mod integrator;
pub mod sampling;
pub mod window;

//! The transient path tracer: for each pixel sample, a camera path with next-event estimation
//! toward the pulsed source at every vertex; each connection's optical path length (laser →
//! surfaces → sensor) picks its time bin, and its bounce count picks the direct (one bounce) or
//! indirect (two or more) image.
//!
//! The stage before is [`Accel`] (the scene's triangles) and the BSDFs; the stage after is the
//! view writer in `render::output`. Hot loops are f32 and infallible; OPL is summed in f64.
//!
//! # What a pixel measures
//! Radiance (W·sr⁻¹·m⁻²) arriving at the camera centre through the pixel, averaged over the
//! pixel's area with a box filter, as Mitsuba's `transient_hdr_film` with `rfilter box`
//! records it; bin k holds the part of it whose path length falls in bin k, so Σ_k = steady.
//!
//! # Illumination (DESIGN.md), radiometry
//! - `coaxial`: an isotropic point source of radiant intensity I (W/sr) at the camera centre,
//!   as a flash lidar. A vertex x with normal n at distance d from the source receives
//!   irradiance E = I·cos θ/d², and reflects L = f·E toward the previous vertex. For the first
//!   vertex the source ray is the camera ray reversed, so no shadow ray is traced for it (the
//!   camera ray found nothing closer; geometry inside the near clip is not seen by the camera
//!   and is not allowed to shadow either, unlike Mitsuba, which would trace the shadow ray).
//!   Example: a Lambertian plane at distance d facing the camera, seen at range r, gives
//!   L = ρ/π · I·(d/r)/r² = ρ·I·d/(π·r³) at OPL 2r.
//! - `confocal`: a laser at the camera centre scanned so that for each pixel it lights exactly
//!   the spot x₁ that pixel sees. The beam for a pixel carries the power the coaxial source
//!   would send into that pixel's cone, Φ = I·Ω_pix with Ω_pix = cos³θ/(f_x·f_y) the pinhole
//!   pixel's solid angle (θ from the optical axis), spread over the pixel's footprint on x₁.
//!   So the direct (one-bounce) image equals the coaxial one exactly, and the spot acts as a
//!   secondary source of radiant intensity I_spot(ω) = Φ·f₁(ω_laser, ω)·cos θ₁(ω) that lights
//!   the rest of the scene; indirect paths are laser → x₁ → x_k … x₂ → x₁ → camera, found by
//!   connecting each later camera-path vertex x_k to the spot. Their OPL counts the beam, the
//!   loop and the camera segment. Indirect light in this mode scales with Ω_pix: it is the
//!   physically faint signal of a single scanned spot.
//!
//! # Depth
//! `max_bounces` counts surface vertices: 1 = direct only, None = unbounded. Mitsuba's
//! `max_depth` is this plus one (its 2 = direct only). Russian roulette starts after
//! `rr_depth` bounces with survival probability min(throughput, 0.95), as Mitsuba's `path`.
//!
//! # Sampling
//! The pixel position and the first bounce direction are correlated multi-jittered over the
//! pixel's `spp` samples (one pattern each per render seed, toroidally shifted by a random
//! offset per pixel, Cranley–Patterson, and paired by a random per-pixel offset); later
//! dimensions come from the pixel's PCG32 stream. All are keyed by (pixel, view, seed), so
//! images do not depend on threads or tiles.

use glam::Vec3;

#[cfg(target_arch = "x86_64")]
use super::accel::SlabAvx;
use super::accel::{isa_dispatch, offset_origin, Accel, Hit, Isa, Slab, SlabHalves};
use super::bsdf::{Bsdf, MonoMaterial};
use super::sampling::{cmj_2d, mix64, pixel_key, Pcg32, ONE_MINUS_EPSILON};
use super::window::TimeWindow;
use crate::converters::Camera;

/// Where the pulsed light comes from (DESIGN.md); the radiometry is in the module docs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Illumination {
    /// A point source at the camera centre lights the whole scene (flash lidar).
    #[default]
    Coaxial,
    /// A scanned laser spot lights exactly the point each pixel sees.
    Confocal,
}

/// The light-transport settings of a render.
#[derive(Clone, Debug)]
pub struct TransportSettings {
    /// Surface vertices per path: 1 = direct only; None = unbounded.
    pub max_bounces: Option<u32>,
    /// Russian roulette applies after this many bounces.
    pub rr_depth: u32,
    pub illumination: Illumination,
    /// Radiant intensity of the source, W/sr (luminance).
    pub intensity: f32,
}

/// One view's camera in the f32 form the hot loop uses.
#[derive(Clone, Debug)]
pub struct ViewCamera {
    pub origin: Vec3,
    right: Vec3,
    up: Vec3,
    back: Vec3,
    fl_x: f32,
    fl_y: f32,
    cx: f32,
    cy: f32,
    pub width: u32,
    pub height: u32,
    near: f32,
    far: f32,
    /// The index of the view in the full list (it keys the random streams).
    pub view_index: u64,
}

impl ViewCamera {
    pub fn new(camera: &Camera, view_index: u64) -> ViewCamera {
        let m = camera.world_from_camera;
        let k = camera.intrinsics;
        ViewCamera {
            origin: m.w_axis.truncate().as_vec3(),
            right: m.x_axis.truncate().normalize().as_vec3(),
            up: m.y_axis.truncate().normalize().as_vec3(),
            back: m.z_axis.truncate().normalize().as_vec3(),
            fl_x: k.fl_x as f32,
            fl_y: k.fl_y as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            width: k.width,
            height: k.height,
            near: camera.near_clip.max(0.0) as f32,
            far: if camera.far_clip > 0.0 { camera.far_clip as f32 } else { f32::INFINITY },
            view_index,
        }
    }

    /// The unit world direction through image point (u, v) (pixels, top-left origin) and the
    /// length of the camera-space direction (u − cx)/f_x, −(v − cy)/f_y, −1, i.e. 1/cos θ.
    #[inline]
    fn ray(&self, u: f32, v: f32) -> (Vec3, f32) {
        let x = (u - self.cx) / self.fl_x;
        let y = -(v - self.cy) / self.fl_y;
        let d = self.right * x + self.up * y - self.back;
        let len = (x * x + y * y + 1.0).sqrt();
        (d / d.length(), len)
    }
}

/// Counters of a tile or view.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TraceStats {
    /// Camera paths (pixel samples).
    pub paths: u64,
    /// Rays cast: camera, continuation and shadow rays.
    pub rays: u64,
    /// Radiance·samples that landed in the window / fell outside it (before the 1/spp).
    pub energy_in_window: f64,
    pub energy_outside_window: f64,
    /// Contributions that were NaN, infinite or negative and were dropped (should stay 0).
    pub non_finite_dropped: u64,
}

impl TraceStats {
    pub fn add(&mut self, o: &TraceStats) {
        self.paths += o.paths;
        self.rays += o.rays;
        self.energy_in_window += o.energy_in_window;
        self.energy_outside_window += o.energy_outside_window;
        self.non_finite_dropped += o.non_finite_dropped;
    }
}

/// A rectangle of pixels: rows [row0, row1), columns [col0, col1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tile {
    pub row0: u32,
    pub row1: u32,
    pub col0: u32,
    pub col1: u32,
}

impl Tile {
    pub fn pixels(&self) -> usize {
        ((self.row1 - self.row0) * (self.col1 - self.col0)) as usize
    }
}

/// The tiles covering a width×height image, `size`×`size` each (smaller at the edges), in
/// row-major order.
pub fn tiles(width: u32, height: u32, size: u32) -> Vec<Tile> {
    let size = size.max(1);
    let mut out = Vec::new();
    for row0 in (0..height).step_by(size as usize) {
        for col0 in (0..width).step_by(size as usize) {
            out.push(Tile { row0, row1: (row0 + size).min(height), col0, col1: (col0 + size).min(width) });
        }
    }
    out
}

/// A rendered tile: per pixel (row-major within the tile) T bins, and the three images.
#[derive(Clone, Debug)]
pub struct TileResult {
    pub tile: Tile,
    /// pixels × T, pixel-major (each pixel's histogram contiguous).
    pub transient: Vec<f32>,
    /// Σ_k transient, per pixel.
    pub steady: Vec<f32>,
    pub direct: Vec<f32>,
    pub indirect: Vec<f32>,
    pub stats: TraceStats,
}

/// The scene, prepared once per render.
pub struct Integrator<'a> {
    accel: &'a Accel,
    materials: Vec<MonoMaterial>,
    settings: TransportSettings,
    window: TimeWindow,
    /// The instruction set the path loop is compiled for (the same bits with any).
    isa: Isa,
}

/// The spot a confocal laser lights: the first vertex of the camera path.
struct Spot {
    hit: Hit,
    n: Vec3,
    bsdf: Bsdf,
    /// Unit direction from the spot toward the laser (the camera centre).
    to_laser: Vec3,
    /// The beam's length (laser → spot).
    beam_opl: f64,
    /// The beam's power Φ = I·Ω_pix.
    power: f32,
}

/// The spp-point stratified 2D patterns of a tile, for the pixel position and the first bounce.
struct StratifiedPatterns {
    pixel: Vec<[f32; 2]>,
    bounce: Vec<[f32; 2]>,
}

/// `u` shifted by `shift` on the unit torus.
#[inline]
fn rotate(u: [f32; 2], shift: [f32; 2]) -> [f32; 2] {
    let wrap = |v: f32| if v >= 1.0 { (v - 1.0).min(ONE_MINUS_EPSILON) } else { v };
    [wrap(u[0] + shift[0]), wrap(u[1] + shift[1])]
}

/// Per-pixel accumulation: f64 bins plus the touched range, reused across pixels.
struct PixelAccumulator {
    bins: Vec<f64>,
    lo: usize,
    hi: usize,
    direct: f64,
    indirect: f64,
}

impl<'a> Integrator<'a> {
    pub fn new(
        accel: &'a Accel,
        materials: Vec<MonoMaterial>,
        settings: TransportSettings,
        window: TimeWindow,
    ) -> Self {
        Integrator { accel, materials, settings, window, isa: accel.isa() }
    }

    pub fn window(&self) -> &TimeWindow {
        &self.window
    }

    /// Makes the path loop use `isa`, one of [`Isa::available`] (tests compare them bit for bit).
    #[cfg(test)]
    pub(crate) fn set_isa(&mut self, isa: Isa) {
        assert!(Isa::available().contains(&isa), "{isa:?} is not available on this CPU");
        self.isa = isa;
    }

    isa_dispatch! {
        /// Renders `tile` of `camera` with `spp` samples a pixel under `seed`, by the path loop
        /// compiled for this CPU's [`Isa`] (the same bits with any).
        pub fn render_tile<>(&self, camera: &ViewCamera, tile: Tile, spp: u32, seed: u64) -> TileResult
            = render_tile_on;
        isa: isa;
        variants: render_tile_avx, render_tile_avx2, render_tile_avx512;
        slab: SlabHalves, SlabAvx;
    }

    /// [`Integrator::render_tile`]'s body, inlined into each [`Isa`]'s copy with that copy's
    /// slab test `S`, so that the traversals inline into the path loop.
    #[inline(always)]
    fn render_tile_on<S: Slab>(&self, camera: &ViewCamera, tile: Tile, spp: u32, seed: u64) -> TileResult {
        let bins = self.window.temporal_bins as usize;
        let pixels = tile.pixels();
        let mut result = TileResult {
            tile,
            transient: vec![0.0; pixels * bins],
            steady: vec![0.0; pixels],
            direct: vec![0.0; pixels],
            indirect: vec![0.0; pixels],
            stats: TraceStats::default(),
        };
        let mut acc = PixelAccumulator { bins: vec![0.0; bins], lo: usize::MAX, hi: 0, direct: 0.0, indirect: 0.0 };
        let inv_spp = 1.0 / spp.max(1) as f64;
        // The stratified patterns are computed once per tile; each pixel rotates them by its
        // own random toroidal shift (Cranley–Patterson), which keeps the stratification.
        let spp = spp.max(1);
        let seed_pattern = mix64(seed) as u32;
        let patterns = StratifiedPatterns {
            pixel: (0..spp).map(|s| cmj_2d(s, spp, seed_pattern)).collect(),
            bounce: (0..spp).map(|s| cmj_2d(s, spp, seed_pattern ^ 0x9e37_79b9)).collect(),
        };
        let mut p = 0;
        for row in tile.row0..tile.row1 {
            for col in tile.col0..tile.col1 {
                let pixel = row as u64 * camera.width as u64 + col as u64;
                self.render_pixel::<S>(camera, row, col, pixel, &patterns, seed, &mut acc, &mut result.stats);
                let out = &mut result.transient[p * bins..(p + 1) * bins];
                let mut sum = 0.0f64;
                if acc.lo <= acc.hi {
                    for k in acc.lo..=acc.hi {
                        let v = (acc.bins[k] * inv_spp) as f32;
                        out[k] = v;
                        sum += v as f64;
                        acc.bins[k] = 0.0;
                    }
                }
                result.steady[p] = sum as f32;
                result.direct[p] = (acc.direct * inv_spp) as f32;
                result.indirect[p] = (acc.indirect * inv_spp) as f32;
                acc.lo = usize::MAX;
                acc.hi = 0;
                acc.direct = 0.0;
                acc.indirect = 0.0;
                p += 1;
            }
        }
        result
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn render_pixel<S: Slab>(
        &self,
        camera: &ViewCamera,
        row: u32,
        col: u32,
        pixel: u64,
        patterns: &StratifiedPatterns,
        seed: u64,
        acc: &mut PixelAccumulator,
        stats: &mut TraceStats,
    ) {
        let key = pixel_key(pixel, camera.view_index, seed);
        let mut rng = Pcg32::new(key, 0);
        let spp = patterns.pixel.len();
        let shift_pixel = rng.next_2d();
        let shift_bounce = rng.next_2d();
        // Pair pixel positions with bounce directions differently in every pixel.
        let pairing = (rng.next_u32() as usize) % spp;
        for s in 0..spp {
            stats.paths += 1;
            let [du, dv] = rotate(patterns.pixel[s], shift_pixel);
            let (dir, len) = camera.ray(col as f32 + du, row as f32 + dv);
            stats.rays += 1;
            // Near and far clip are planar depths: along a ray at 1/cos θ = len they are scaled.
            let Some(first) = self.accel.intersect_with::<S>(camera.origin, dir, camera.near * len, camera.far * len)
            else {
                continue;
            };
            let omega_pixel = 1.0 / (camera.fl_x * camera.fl_y * len * len * len);
            let u_bounce = rotate(patterns.bounce[(s + pairing) % spp], shift_bounce);
            self.trace_path::<S>(camera.origin, dir, first, omega_pixel, u_bounce, &mut rng, acc, stats);
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn trace_path<S: Slab>(
        &self,
        light: Vec3,
        mut dir: Vec3,
        mut hit: Hit,
        omega_pixel: f32,
        u_bounce: [f32; 2],
        rng: &mut Pcg32,
        acc: &mut PixelAccumulator,
        stats: &mut TraceStats,
    ) {
        if self.settings.max_bounces == Some(0) {
            // Mitsuba's max_depth 1: only emitters seen directly, and a point source never is.
            return;
        }
        let intensity = self.settings.intensity;
        let mut opl_camera = hit.t as f64;
        let mut beta = 1.0f32;
        let mut bounce = 1u32;
        let mut spot: Option<Spot> = None;
        loop {
            let wi = -dir;
            let material = &self.materials[hit.material as usize];
            let mut n = hit.ns;
            if n.dot(wi) <= 0.0 {
                if !material.twosided() {
                    // The back of a one-sided BSDF is black, and so is everything beyond it.
                    return;
                }
                n = -n;
            }
            let bsdf = material.at(hit.uv);

            // Next-event estimation.
            match self.settings.illumination {
                Illumination::Coaxial => {
                    let to_light = light - hit.position;
                    let dist2 = to_light.length_squared();
                    let dist = dist2.sqrt();
                    let wl = to_light / dist;
                    let cos_l = n.dot(wl);
                    if cos_l > 0.0 && dist > 0.0 {
                        let f = bsdf.eval(n, wi, wl);
                        if f > 0.0 {
                            let visible = bounce == 1 || {
                                stats.rays += 1;
                                let o = offset_origin(&hit, wl);
                                self.accel.unoccluded_with::<S>(o, light - o, 1.0)
                            };
                            if visible {
                                let c = beta * f * cos_l * intensity / dist2;
                                self.splat(acc, stats, bounce, opl_camera + dist as f64, c);
                            }
                        }
                    }
                }
                Illumination::Confocal => match &spot {
                    None => {
                        // The spot is this vertex; the laser is at the camera, along wi.
                        let dist = hit.t;
                        let cos_l = n.dot(wi);
                        let f = bsdf.eval(n, wi, wi);
                        if cos_l > 0.0 && f > 0.0 && dist > 0.0 {
                            let c = beta * f * cos_l * intensity / (dist * dist);
                            self.splat(acc, stats, 1, opl_camera + dist as f64, c);
                        }
                        spot = Some(Spot {
                            hit,
                            n,
                            bsdf,
                            to_laser: wi,
                            beam_opl: dist as f64,
                            power: intensity * omega_pixel,
                        });
                    }
                    Some(spot) => {
                        let to_spot = spot.hit.position - hit.position;
                        let dist2 = to_spot.length_squared();
                        let dist = dist2.sqrt();
                        if dist > 0.0 {
                            let ws = to_spot / dist;
                            let cos_k = n.dot(ws);
                            let cos_1 = spot.n.dot(-ws);
                            if cos_k > 0.0 && cos_1 > 0.0 {
                                let f_k = bsdf.eval(n, wi, ws);
                                let f_1 = spot.bsdf.eval(spot.n, spot.to_laser, -ws);
                                if f_k > 0.0 && f_1 > 0.0 {
                                    stats.rays += 1;
                                    let o = offset_origin(&hit, ws);
                                    let target = offset_origin(&spot.hit, -ws);
                                    if self.accel.unoccluded_with::<S>(o, target - o, 1.0) {
                                        let spot_intensity = spot.power * f_1 * cos_1;
                                        let c = beta * f_k * cos_k * spot_intensity / dist2;
                                        let opl = spot.beam_opl + dist as f64 + opl_camera;
                                        // The spot's reflection is one more bounce.
                                        self.splat(acc, stats, bounce + 1, opl, c);
                                    }
                                }
                            }
                        }
                    }
                },
            }

            if self.settings.max_bounces.is_some_and(|m| bounce >= m) {
                return;
            }
            let u = if bounce == 1 { u_bounce } else { rng.next_2d() };
            let Some(sample) = bsdf.sample(n, wi, u, rng.next_f32()) else {
                return;
            };
            beta *= sample.weight;
            if !(beta > 0.0 && beta.is_finite()) {
                return;
            }
            if bounce >= self.settings.rr_depth {
                let q = beta.min(0.95);
                if rng.next_f32() >= q {
                    return;
                }
                beta /= q;
            }
            let origin = offset_origin(&hit, sample.wo);
            stats.rays += 1;
            let Some(next) = self.accel.intersect_with::<S>(origin, sample.wo, 0.0, f32::INFINITY) else {
                return;
            };
            opl_camera += next.t as f64;
            hit = next;
            dir = sample.wo;
            bounce += 1;
        }
    }

    /// Adds contribution `c` of a path with `bounces` surface vertices and length `opl`.
    #[inline]
    fn splat(&self, acc: &mut PixelAccumulator, stats: &mut TraceStats, bounces: u32, opl: f64, c: f32) {
        if !(c.is_finite() && c >= 0.0 && opl.is_finite()) {
            stats.non_finite_dropped += 1;
            return;
        }
        let c = c as f64;
        match self.window.bin(opl) {
            Some(k) => {
                acc.bins[k] += c;
                acc.lo = acc.lo.min(k);
                acc.hi = acc.hi.max(k);
                if bounces == 1 {
                    acc.direct += c;
                } else {
                    acc.indirect += c;
                }
                stats.energy_in_window += c;
            }
            None => stats.energy_outside_window += c,
        }
    }
}

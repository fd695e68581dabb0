//! Camera sweeps: N cameras around a centre, all looking at it.
//!
//! Positions, with azimuth `a` and elevation `e` (degrees) and per-axis radii `(rx, ry, rz)`
//! (the paper's separate x, y, z camera distances; equal radii give a sphere):
//! - Z up (Blender): `c + (rx cos e cos a, ry cos e sin a, rz sin e)`;
//! - Y up (Mitsuba, OBJ, glTF): `c + (rx cos e cos a, ry sin e, −rz cos e sin a)`, which is the
//!   Z-up sweep seen through Blender's Y-up export conversion `(x, y, z) ↦ (x, z, −y)`, so the
//!   same flags give the same views of a scene in either convention.
//!
//! Patterns (N cameras):
//! - `ring`: elevation `elevation`, azimuths evenly spaced over `[start, end)` (no duplicate
//!   view when the range is a full turn);
//! - `arc`: the same over `[start, end]`, both ends included;
//! - `spiral`: azimuth over `[start, end]` and elevation from `elevation` to `elevation_end`,
//!   both linear in the view index;
//! - `hemisphere`: a Fibonacci lattice, equal area per view, for elevations in
//!   `[elevation, elevation_end]` (default 0…90°) and azimuths over `[start, end)`;
//! - `random`: uniform on the sphere band between the elevation bounds, azimuths over
//!   `[start, end)`, from an explicit seed (SplitMix64), so a seed always gives the same views.
//!
//! Look-at rule (documented, never NaN): the camera looks at the centre with the world up
//! projected into its image plane as image up. When the view direction is within 1e-12 rad of
//! (anti-)parallel to up — a camera straight above or below — that projection is undefined;
//! the camera then takes as image up the limit of the rule as the elevation approaches ±90° at
//! its azimuth: the horizontal direction from the camera toward the centre (from above) or away
//! from it (from below). A camera exactly at the centre is an error.

use glam::{DMat4, DVec3};

use crate::camera::{Camera, Intrinsics};
use crate::error::{invalid, Result};

/// Which world axis is up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Up {
    Z,
    Y,
}

impl Up {
    pub fn vector(self) -> DVec3 {
        match self {
            Up::Z => DVec3::Z,
            Up::Y => DVec3::Y,
        }
    }
}

/// The placement pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pattern {
    Ring,
    Arc,
    Spiral,
    Hemisphere,
    Random,
}

impl Pattern {
    pub fn parse(s: &str) -> Option<Pattern> {
        match s {
            "ring" => Some(Pattern::Ring),
            "arc" => Some(Pattern::Arc),
            "spiral" => Some(Pattern::Spiral),
            "hemisphere" => Some(Pattern::Hemisphere),
            "random" => Some(Pattern::Random),
            _ => None,
        }
    }
}

/// Everything a sweep needs. Angles in degrees; `fov_x_deg` is the horizontal field of view.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    pub count: usize,
    pub center: DVec3,
    pub radii: DVec3,
    pub pattern: Pattern,
    pub start_deg: f64,
    pub end_deg: f64,
    pub elevation_deg: Option<f64>,
    pub elevation_end_deg: Option<f64>,
    pub up: Up,
    pub fov_x_deg: f64,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// Name prefix; cameras are `{prefix}_{index:0width$}`.
    pub prefix: String,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            count: 100,
            center: DVec3::ZERO,
            radii: DVec3::splat(4.0),
            pattern: Pattern::Ring,
            start_deg: 0.0,
            end_deg: 360.0,
            elevation_deg: None,
            elevation_end_deg: None,
            up: Up::Z,
            // Blender's default camera: 50 mm lens on a 36 mm sensor.
            fov_x_deg: 2.0 * (18.0f64 / 50.0).atan().to_degrees(),
            width: 800,
            height: 800,
            seed: 0,
            prefix: "view".into(),
        }
    }
}

/// The camera distance at which a box of half-diagonal `half_diagonal` fills the frame with
/// `margin` (≥ 1 leaves room): its bounding sphere, enlarged by `margin`, just fits the
/// smaller field of view, so the object is inside the frame from every direction.
pub fn fit_distance(half_diagonal: f64, fov_x_deg: f64, width: u32, height: u32, margin: f64) -> f64 {
    let k = Intrinsics::from_fov_x(width, height, fov_x_deg.to_radians());
    let half_fov = 0.5 * k.fov_x_rad().min(k.fov_y_rad());
    margin * half_diagonal / half_fov.sin()
}

/// The OpenGL-convention camera-to-world pose at `eye` looking at `target` (see the module's
/// look-at rule; `fallback_up` is the image up used when the view is parallel to `up`).
pub fn look_at(eye: DVec3, target: DVec3, up: DVec3, fallback_up: DVec3) -> Result<DMat4> {
    let f = (target - eye).normalize();
    if !f.is_finite() {
        return Err(invalid("camera position equals the look-at target"));
    }
    let mut right = f.cross(up);
    if right.length() < 1e-12 * up.length() {
        right = f.cross(fallback_up);
    }
    let right = right.normalize();
    if !right.is_finite() {
        return Err(invalid("look-at fallback up is parallel to the view direction"));
    }
    let cam_up = right.cross(f);
    Ok(DMat4::from_cols(right.extend(0.0), cam_up.extend(0.0), (-f).extend(0.0), eye.extend(1.0)))
}

/// SplitMix64: a tiny, well-mixed, seedable generator (Steele et al. 2014).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_f64(&mut self) -> f64 {
        let z = crate::hash::splitmix64(&mut self.0);
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// (azimuth, elevation) in degrees for view `i` of the pattern.
fn angles(o: &Options) -> Vec<(f64, f64)> {
    let n = o.count;
    let span = o.end_deg - o.start_deg;
    let lerp = |t: f64, a: f64, b: f64| a + (b - a) * t;
    let t_closed = |i: usize| if n > 1 { i as f64 / (n - 1) as f64 } else { 0.0 };
    let t_open = |i: usize| i as f64 / n as f64;
    match o.pattern {
        Pattern::Ring => (0..n).map(|i| (o.start_deg + span * t_open(i), o.elevation_deg.unwrap_or(30.0))).collect(),
        Pattern::Arc => (0..n).map(|i| (o.start_deg + span * t_closed(i), o.elevation_deg.unwrap_or(30.0))).collect(),
        Pattern::Spiral => {
            let (e0, e1) = (o.elevation_deg.unwrap_or(0.0), o.elevation_end_deg.unwrap_or(80.0));
            (0..n).map(|i| (o.start_deg + span * t_closed(i), lerp(t_closed(i), e0, e1))).collect()
        }
        Pattern::Hemisphere | Pattern::Random => {
            let (e0, e1) = match o.pattern {
                Pattern::Hemisphere => (o.elevation_deg.unwrap_or(0.0), o.elevation_end_deg.unwrap_or(90.0)),
                _ => (o.elevation_deg.unwrap_or(-90.0), o.elevation_end_deg.unwrap_or(90.0)),
            };
            let (z0, z1) = (e0.to_radians().sin(), e1.to_radians().sin());
            let mut rng = SplitMix64(o.seed);
            // Golden-angle increment for the Fibonacci lattice, as a fraction of the span.
            let golden = (3.0 - 5f64.sqrt()) * 0.5;
            (0..n)
                .map(|i| {
                    let (u, w) = match o.pattern {
                        Pattern::Hemisphere => ((i as f64 + 0.5) / n as f64, (i as f64 * golden).fract()),
                        _ => (rng.next_f64(), rng.next_f64()),
                    };
                    // Equal area: sin(elevation) uniform in [z0, z1].
                    let z = lerp(u, z0, z1).clamp(-1.0, 1.0);
                    (o.start_deg + span * w, z.asin().to_degrees())
                })
                .collect()
        }
    }
}

/// The cameras of the sweep.
pub fn sweep(o: &Options) -> Result<Vec<Camera>> {
    if o.count == 0 {
        return Err(invalid("a sweep needs at least one camera (--count ≥ 1)"));
    }
    crate::limits::CAMERAS.check(o.count as u64, "--count")?;
    crate::limits::IMAGE_SIDE.check(o.width.max(o.height) as u64, "--width/--height")?;
    if !(o.radii.min_element() > 0.0) || !o.radii.is_finite() {
        return Err(invalid(format!("radii must be positive and finite, got {:?}", o.radii.to_array())));
    }
    if !(o.fov_x_deg > 0.0 && o.fov_x_deg < 180.0) {
        return Err(invalid(format!("--fov must be in (0, 180) degrees, got {}", o.fov_x_deg)));
    }
    if o.width == 0 || o.height == 0 {
        return Err(invalid("image size must be at least 1 × 1"));
    }
    let intrinsics = Intrinsics::from_fov_x(o.width, o.height, o.fov_x_deg.to_radians());
    let digits = (o.count.max(2) - 1).to_string().len().max(3);
    let (rmin, rmax) = (o.radii.min_element(), o.radii.max_element());
    angles(o)
        .into_iter()
        .enumerate()
        .map(|(i, (az, el))| {
            let (sa, ca) = az.to_radians().sin_cos();
            let (se, ce) = el.to_radians().sin_cos();
            let r = o.radii;
            let (offset, horizontal) = match o.up {
                Up::Z => (DVec3::new(r.x * ce * ca, r.y * ce * sa, r.z * se), DVec3::new(ca, sa, 0.0)),
                Up::Y => (DVec3::new(r.x * ce * ca, r.y * se, -r.z * ce * sa), DVec3::new(ca, 0.0, -sa)),
            };
            let eye = o.center + offset;
            // The limit of the projected-up rule at the poles (module docs): toward the centre's
            // side from above, away from it from below.
            let fallback = if se >= 0.0 { -horizontal } else { horizontal };
            let pose = look_at(eye, o.center, o.up.vector(), fallback)?;
            Ok(Camera {
                name: format!("{}_{:0digits$}", o.prefix, i),
                world_from_camera: pose,
                intrinsics,
                near_clip: 1e-3 * rmin,
                far_clip: 10.0 * rmax,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn orthonormal(m: &DMat4) -> bool {
        let (x, y, z) = (m.x_axis.truncate(), m.y_axis.truncate(), m.z_axis.truncate());
        [x.dot(y), y.dot(z), z.dot(x), x.length() - 1.0, y.length() - 1.0, z.length() - 1.0]
            .iter()
            .all(|e| e.abs() < 1e-12)
            && x.cross(y).dot(z) > 0.0
    }

    #[test]
    fn ring_looks_at_centre_with_world_up() {
        let o = Options { count: 8, center: DVec3::new(0.3, -0.2, 0.5), ..Options::default() };
        for c in sweep(&o).unwrap() {
            assert!(orthonormal(&c.world_from_camera));
            assert!(((o.center - c.origin()).normalize() - c.forward()).length() < 1e-12);
            assert!((c.origin() - o.center).length() - 4.0 < 1e-12);
            // Image up has a positive world-z component and the right axis is horizontal.
            assert!(c.world_from_camera.y_axis.z > 0.0 && c.world_from_camera.x_axis.z.abs() < 1e-12);
        }
    }

    #[test]
    fn poles_are_valid_and_continuous() {
        for up in [Up::Z, Up::Y] {
            for el in [90.0, -90.0] {
                let at = |e: f64| {
                    let o = Options {
                        count: 1,
                        pattern: Pattern::Arc,
                        start_deg: 30.0,
                        end_deg: 30.0,
                        elevation_deg: Some(e),
                        up,
                        ..Options::default()
                    };
                    sweep(&o).unwrap().remove(0)
                };
                let pole = at(el);
                assert!(pole.world_from_camera.is_finite() && orthonormal(&pole.world_from_camera));
                // The pole's pose is the limit of its neighbours' (within 1e-6 rad of 90°).
                let near = at(el - el.signum() * 1e-7);
                let d = (pole.world_from_camera.y_axis - near.world_from_camera.y_axis).length();
                assert!(d < 1e-6, "up {up:?} el {el}: jump {d}");
            }
        }
    }

    #[test]
    fn y_up_is_the_exported_z_up_sweep() {
        let base = Options {
            count: 5,
            pattern: Pattern::Spiral,
            radii: DVec3::new(2.0, 3.0, 4.0),
            center: DVec3::new(1.0, 2.0, 3.0),
            ..Options::default()
        };
        let z = sweep(&base).unwrap();
        let conv = crate::axes::AxisConversion::blender_to_y_up();
        let y_opts =
            Options { up: Up::Y, center: conv.point(base.center), radii: DVec3::new(2.0, 4.0, 3.0), ..base.clone() };
        let y = sweep(&y_opts).unwrap();
        for (a, b) in z.iter().zip(&y) {
            let a = conv.camera(a);
            for (p, q) in a.world_from_camera.to_cols_array().iter().zip(b.world_from_camera.to_cols_array()) {
                assert!((p - q).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn fit_distance_puts_the_sphere_in_the_frame() {
        // 90° fov, square: the sphere of radius 1 is tangent to the frustum at distance √2.
        let d = fit_distance(1.0, 90.0, 100, 100, 1.0);
        assert!((d - 2f64.sqrt()).abs() < 1e-12);
        // The fit uses the smaller field of view: on a portrait image that is the horizontal
        // 60° (d = 1.1 / sin 30° = 2.2); a landscape one with the same fov_x is narrower vertically.
        assert!((fit_distance(1.0, 60.0, 50, 100, 1.1) - 2.2).abs() < 1e-12);
        assert!(fit_distance(1.0, 60.0, 100, 50, 1.1) > 2.2);
    }

    #[test]
    fn random_is_seeded_and_hemisphere_stays_above() {
        let o = Options { count: 50, pattern: Pattern::Random, seed: 7, ..Options::default() };
        assert_eq!(sweep(&o).unwrap(), sweep(&o).unwrap());
        assert_ne!(sweep(&o).unwrap(), sweep(&Options { seed: 8, ..o.clone() }).unwrap());
        let h = Options { count: 50, pattern: Pattern::Hemisphere, ..Options::default() };
        assert!(sweep(&h).unwrap().iter().all(|c| c.origin().z > 0.0));
    }
}

//! The time window of a render: which optical path lengths (OPL, scene units; time = OPL / c)
//! the histogram bins cover, and how the window is chosen when the user does not give it.
//!
//! Bin k covers [start_opl + k·bin_width_opl, start_opl + (k+1)·bin_width_opl) (mitransient's
//! convention and names). Contributions outside the window are dropped (and their energy is
//! reported), as Mitsuba drops them.
//!
//! # Resolution rule (each field separately: a flag, else the scene's transient film, else derived)
//!
//! The derived range [min, max] bounds every path the renderer can produce, with the light at
//! the camera centre (both illumination modes):
//! - min = 2 · (the exact distance from the camera centre to the nearest triangle), minimised
//!   over views: no path can be shorter than going there and back, and this one exists when
//!   that point is in view.
//! - max = 2 · (the distance to the farthest vertex) + (D − 1)·diam for coaxial, or with
//!   D·diam in place of (D − 1)·diam for confocal (its indirect paths close a loop back to the
//!   spot), maximised over views, where diam is the diagonal of the scene's bounding box and D the bounce limit. The
//!   farthest point of a triangle is one of its vertices, so for D = 1 this is exact.
//! - With unbounded depth no finite window holds every path. D is then the bounce count after
//!   which the brightest material's albedo ρ has attenuated light a hundredfold,
//!   D = 1 + ⌈ln 0.01 / ln ρ⌉, clamped to [2, 8]; the energy that still falls outside is
//!   counted and written to `render.json` (`energy_outside_window`).
//!
//! Then: start = min (less a 1e-6 relative margin for rounding), end = max (plus the same);
//! with only the bin count known the width is (end − start)/bins; with only the width known
//! the count is ⌈(end − start)/width⌉; with neither, [`DEFAULT_BINS`] bins span the range.
//! An empty scene has no range: the window falls back to start 0 and width 1.

use anyhow::{bail, ensure, Result};
use glam::DVec3;
use rayon::prelude::*;

use super::accel::Accel;

/// The number of bins when neither `--bins` nor the scene's film gives one.
pub const DEFAULT_BINS: u32 = 256;

/// The most bins a derived window may have (about 1 GiB per 256×256 view at f32).
pub const MAX_BINS: u32 = 1 << 16;

/// The histogram window, in scene units of optical path length.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TimeWindow {
    pub temporal_bins: u32,
    pub start_opl: f64,
    pub bin_width_opl: f64,
}

impl TimeWindow {
    /// A validated window: at least one bin, a finite positive width, a finite start.
    pub fn new(temporal_bins: u32, start_opl: f64, bin_width_opl: f64) -> Result<TimeWindow> {
        ensure!(temporal_bins >= 1, "the time window needs at least one bin (got {temporal_bins})");
        crate::limits::TEMPORAL_BINS.check(temporal_bins as u64, "the time window")?;
        ensure!(
            bin_width_opl.is_finite() && bin_width_opl > 0.0,
            "the bin width must be a positive optical path length (got {bin_width_opl})"
        );
        ensure!(start_opl.is_finite(), "the window start must be finite (got {start_opl})");
        ensure!(
            (start_opl + bin_width_opl * temporal_bins as f64).is_finite(),
            "the window end start + bins·width overflows"
        );
        Ok(TimeWindow { temporal_bins, start_opl, bin_width_opl })
    }

    /// The bin holding optical path length `opl`, or None outside the window (NaN included).
    #[inline]
    pub fn bin(&self, opl: f64) -> Option<usize> {
        // For x ≥ 0, floor(x) is the truncation `as usize` does, and x < bins exactly when
        // floor(x) < bins (bins is an integer): so no floor, which x86-64 without SSE4.1 makes
        // a libm call on every contribution.
        let x = (opl - self.start_opl) / self.bin_width_opl;
        (x >= 0.0 && x < self.temporal_bins as f64).then_some(x as usize)
    }

    pub fn end_opl(&self) -> f64 {
        self.start_opl + self.bin_width_opl * self.temporal_bins as f64
    }
}

/// The window fields the user or the scene fixed; the rest is derived.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindowSpec {
    pub temporal_bins: Option<u32>,
    pub start_opl: Option<f64>,
    pub bin_width_opl: Option<f64>,
}

impl WindowSpec {
    /// Each field from `self`, else from `fallback`.
    pub fn or(self, fallback: WindowSpec) -> WindowSpec {
        WindowSpec {
            temporal_bins: self.temporal_bins.or(fallback.temporal_bins),
            start_opl: self.start_opl.or(fallback.start_opl),
            bin_width_opl: self.bin_width_opl.or(fallback.bin_width_opl),
        }
    }

    pub fn is_complete(&self) -> bool {
        self.temporal_bins.is_some() && self.start_opl.is_some() && self.bin_width_opl.is_some()
    }

    /// The window: the fixed fields, the rest from `range` (called only when needed; None for an
    /// empty scene). See the module documentation for the rule.
    pub fn resolve(&self, range: impl FnOnce() -> Option<OplRange>) -> Result<TimeWindow> {
        if let (Some(bins), Some(start), Some(width)) = (self.temporal_bins, self.start_opl, self.bin_width_opl) {
            return TimeWindow::new(bins, start, width);
        }
        let Some(range) = range() else {
            let bins = self.temporal_bins.unwrap_or(1);
            return TimeWindow::new(bins, self.start_opl.unwrap_or(0.0), self.bin_width_opl.unwrap_or(1.0));
        };
        let margin = 1e-6 * range.max.abs().max(range.min.abs()).max(f64::MIN_POSITIVE);
        let start = self.start_opl.unwrap_or(range.min - margin);
        let mut end = range.max + margin;
        if end <= start {
            // The user's start lies beyond every path; keep a valid (empty) window anyway.
            end = start + margin.max(start.abs() * 1e-6).max(1e-30);
        }
        let (bins, width) = match (self.temporal_bins, self.bin_width_opl) {
            (Some(bins), Some(width)) => (bins, width),
            (Some(bins), None) => (bins, (end - start) / bins as f64),
            (None, Some(width)) => {
                let count = ((end - start) / width).ceil();
                if !(count <= MAX_BINS as f64) {
                    bail!(
                        "a bin width of {width} needs {count} bins to cover the derived window [{start:.6}, {end:.6}); \
                         give --bins (at most {MAX_BINS}) or a wider --bin-width"
                    );
                }
                ((count as u32).max(1), width)
            }
            (None, None) => (DEFAULT_BINS, (end - start) / DEFAULT_BINS as f64),
        };
        TimeWindow::new(bins, start, width)
    }
}

/// Bounds on the optical path length of every path a render can produce.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OplRange {
    pub min: f64,
    pub max: f64,
}

/// The closest point to `p` on triangle (a, b, c) (Ericson, "Real-Time Collision Detection",
/// §5.1.5), in f64.
pub fn closest_point_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// The bounce count the derived window covers: `max_bounces`, or for unbounded depth the
/// hundredfold-attenuation rule of the module documentation.
pub fn window_bounces(max_bounces: Option<u32>, max_albedo: f32) -> u32 {
    match max_bounces {
        Some(d) => d.max(1),
        None => {
            let rho = max_albedo as f64;
            if !(rho > 0.0 && rho < 1.0) {
                return 8;
            }
            // The 1e-6 keeps an exact power (0.1² = 0.01, with 0.1 rounded to f32) from rounding up.
            (1.0 + (0.01f64.ln() / rho.ln() - 1e-6).ceil()).clamp(2.0, 8.0) as u32
        }
    }
}

/// The derived OPL range for cameras at `origins` (light at each camera centre) over the
/// scene's triangles, for paths of up to `bounces` surface vertices; `loop_back` adds the
/// confocal closing segment. None for an empty scene.
pub fn derive_opl_range(accel: &Accel, origins: &[DVec3], bounces: u32, loop_back: bool) -> Option<OplRange> {
    let (lo, hi) = accel.bounds?;
    if origins.is_empty() {
        return None;
    }
    let diam = (hi - lo).as_dvec3().length();
    let tris: Vec<[DVec3; 3]> = accel.triangles().map(|t| t.map(|v| v.as_dvec3())).collect();
    let per_view: Vec<(f64, f64)> = origins
        .par_iter()
        .map(|&c| {
            let mut near = f64::INFINITY;
            let mut far = 0.0f64;
            for [a, b, v] in &tris {
                near = near.min((closest_point_on_triangle(c, *a, *b, *v) - c).length());
                far = far.max((*a - c).length()).max((*b - c).length()).max((*v - c).length());
            }
            (near, far)
        })
        .collect();
    let near = per_view.iter().map(|v| v.0).fold(f64::INFINITY, f64::min);
    let far = per_view.iter().map(|v| v.1).fold(0.0, f64::max);
    let loops = if loop_back && bounces >= 2 { bounces as f64 } else { (bounces - 1) as f64 };
    Some(OplRange { min: 2.0 * near, max: 2.0 * far + loops * diam })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_follow_the_half_open_convention() {
        let w = TimeWindow::new(4, 1.0, 0.5).unwrap();
        assert_eq!(w.bin(1.0), Some(0));
        assert_eq!(w.bin(1.49), Some(0));
        assert_eq!(w.bin(1.5), Some(1));
        assert_eq!(w.bin(2.999), Some(3));
        assert_eq!(w.bin(3.0), None);
        assert_eq!(w.bin(0.999), None);
        assert_eq!(w.bin(f64::NAN), None);
        assert_eq!(w.bin(f64::INFINITY), None);
        assert!(TimeWindow::new(0, 0.0, 1.0).is_err());
        assert!(TimeWindow::new(3, 0.0, 0.0).is_err());
        assert!(TimeWindow::new(3, f64::NAN, 1.0).is_err());
    }

    #[test]
    fn partial_specs_derive_the_missing_fields() {
        let range = || Some(OplRange { min: 4.0, max: 6.0 });
        let w = WindowSpec { temporal_bins: Some(100), ..Default::default() }.resolve(range).unwrap();
        assert!((w.start_opl - 4.0).abs() < 1e-5 && (w.end_opl() - 6.0).abs() < 1e-5, "{w:?}");
        let w = WindowSpec { bin_width_opl: Some(0.3), ..Default::default() }.resolve(range).unwrap();
        // ⌈(2 + 2e-6·6·2)/0.3⌉ = 7 bins of 0.3 from just below 4.
        assert_eq!(w.temporal_bins, 7);
        let w = WindowSpec::default().resolve(range).unwrap();
        assert_eq!(w.temporal_bins, DEFAULT_BINS);
        let w = WindowSpec { temporal_bins: Some(3), start_opl: Some(1.0), bin_width_opl: Some(2.0) }
            .resolve(|| panic!("a complete spec must not derive"))
            .unwrap();
        assert_eq!(w, TimeWindow { temporal_bins: 3, start_opl: 1.0, bin_width_opl: 2.0 });
        let err = WindowSpec { bin_width_opl: Some(1e-9), ..Default::default() }.resolve(range).unwrap_err();
        assert!(err.to_string().contains("--bins"), "{err}");
        // An empty scene still gets a valid window.
        let w = WindowSpec { temporal_bins: Some(8), ..Default::default() }.resolve(|| None).unwrap();
        assert_eq!(w, TimeWindow { temporal_bins: 8, start_opl: 0.0, bin_width_opl: 1.0 });
    }

    #[test]
    fn closest_point_matches_brute_force_sampling() {
        let (a, b, c) = (DVec3::new(0.0, 0.0, 0.0), DVec3::new(2.0, 0.0, 0.0), DVec3::new(0.5, 1.5, 0.3));
        let mut rng = super::super::sampling::Pcg32::new(3, 3);
        for _ in 0..200 {
            let p = DVec3::new(rng.next_f32() as f64, rng.next_f32() as f64, rng.next_f32() as f64) * 6.0 - 3.0;
            let q = closest_point_on_triangle(p, a, b, c);
            let d = (q - p).length();
            // No point of a fine barycentric grid is closer.
            let n = 60;
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                    let s = a + (b - a) * u + (c - a) * v;
                    assert!((s - p).length() >= d - 1e-9, "{p} {q} {s}");
                }
            }
        }
    }

    #[test]
    fn unbounded_depth_covers_a_hundredfold_attenuation() {
        // 0.5^(D−1) ≤ 0.01 ⇒ D − 1 ≥ 6.64 ⇒ D = 8; 0.1 ⇒ D = 3; 0.8 would need 22 ⇒ 8.
        assert_eq!(window_bounces(None, 0.5), 8);
        assert_eq!(window_bounces(None, 0.1), 3);
        assert_eq!(window_bounces(None, 0.8), 8);
        assert_eq!(window_bounces(None, 0.0), 8);
        assert_eq!(window_bounces(Some(1), 0.8), 1);
    }
}

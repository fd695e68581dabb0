//! Direct/indirect separation of transient histograms, one pixel at a time, and the error of a
//! separation against the renderer's exact split.
//!
//! The stage before is a checked [`Cube`] (clean from `render`, or counts from `spad`, already
//! background-subtracted and scaled back to radiance by [`super::batch`]); the stage after is
//! the direct and indirect images that `pipeline` trains radiance fields on.
//!
//! Methods (all per pixel, so results do not depend on threads):
//! - [`Method::PeakWindow`] — the paper's heuristic (its §3.2, summarised in DESIGN.md): the
//!   highest bin is the direct peak; it, the `before` bins ahead of it and the `after` bins
//!   behind it are direct, the rest indirect. Ties go to the earliest bin; an all-zero pixel is zero in both.
//! - [`Method::FirstReturn`] — a first-return detector with a noise-aware threshold and a window
//!   sized from the pulse itself. A direct pulse at 32×32 spans the depth range of the pixel's
//!   footprint (a median of 8–17 bins on the fixture scenes) and, for a locally planar surface,
//!   is the convolution of two boxes: a trapezoid, symmetric about the OPL of the pixel centre.
//!   Indirect light arrives after the first surface's direct light (a two-bounce path is longer
//!   than the one-bounce path to the same first vertex), so the rising edge is clean. The window
//!   runs from the first bin above threshold to that start mirrored about the pulse's
//!   half-maximum centre (the midpoint of its rising and falling half-maximum crossings, exact for
//!   any symmetric pulse), the last bin counted by the fraction the window covers.
//! - [`Method::SpatialWindow`] — the first-return window, with its length replaced by the median
//!   of the first-return lengths over the pixel's (2r+1)² neighbourhood. The length is set by
//!   the depth gradient, which is smooth over a surface; indirect light arriving under a pulse
//!   (near concave edges, where the second surface is adjacent) inflates that pixel's own
//!   half-maximum and length, and the median discards it. The indirect light that still falls
//!   inside the window is then removed as a ramp under the pulse's falling half, from zero at
//!   the centre to the level measured just behind the window. The best on the fixture scenes.
//!
//! - [`Method::Footprint`] — the footprint window (`super::footprint`): from the first arrival to
//!   the latest first arrival among the 8 neighbours (the end of the footprint's depth range) or
//!   the pulse's own mirrored end, minus the indirect ramp under it.
//! - [`Method::FootprintNeighbours`] — the same window, minus the indirect light under it taken
//!   bin by bin from the 8 neighbours at the same time (their median, where a neighbour's window
//!   has ended or not begun). The best measured, and the default ([`Method::DEFAULT`]).
//! - [`Method::GaussianMixture`] — the Gaussian-mixture split of Flying with Photons
//!   (`super::gmm`), a baseline.
//!
//! [`Method::support_radius`] says how many neighbour rows and columns a method reads, so that a
//! reader that streams tiles can give each tile that halo.
//!
//! Time is in bins here (bin k covers [k, k+1) in bin units); OPL only enters through the noise
//! model and the sensor's jitter.

use std::ops::Range;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cube::Cube;
use super::footprint::{self, Footprint};
use super::gmm::{self, Mixture};
use crate::io::Image;
use crate::metrics;

/// What one count of noise means in the histogram's units, for noise-aware thresholds. A clean
/// render has no noise (`counts_per_unit = 0`); a SPAD histogram of counts `n_k` that was
/// scaled back as `x_k = (n_k − background) / counts_per_unit` has Poisson standard deviation
/// `sqrt(n_k) / counts_per_unit`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Noise {
    /// Detected counts per unit of histogram value; 0 for noise-free data.
    pub counts_per_unit: f64,
    /// Expected background counts a bin (dark counts), already subtracted from the values.
    pub background_counts: f64,
}

impl Noise {
    pub const CLEAN: Noise = Noise { counts_per_unit: 0.0, background_counts: 0.0 };

    pub fn is_clean(&self) -> bool {
        self.counts_per_unit <= 0.0
    }

    /// The standard deviation of a bin whose value is `x`, in histogram units. At least one
    /// count, so that a bin that happened to record nothing is not taken as noise-free.
    pub fn sigma(&self, x: f32) -> f32 {
        if self.is_clean() {
            return 0.0;
        }
        let counts = (x as f64 * self.counts_per_unit + self.background_counts).max(1.0);
        (counts.sqrt() / self.counts_per_unit) as f32
    }
}

/// The first-return detector's settings (shared by [`Method::FirstReturn`] and [`Method::SpatialWindow`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detector {
    /// A bin is signal when it exceeds this many noise standard deviations.
    pub threshold_sigmas: f64,
    /// ... and this fraction of the pixel's highest (smoothed) bin, which is what makes the
    /// detector ignore Monte Carlo dust on clean renders.
    pub relative_threshold: f64,
    /// The first pulse ends at a valley once the signal climbs out of it by this fraction of the
    /// pulse's height above the valley.
    pub prominence: f64,
    /// Half-width of the box filter applied before detecting (0 = none); the split itself always
    /// uses the unsmoothed values.
    pub smooth_bins: usize,
}

impl Detector {
    /// The settings `Default` gives, as a constant so that a default `Method` can be one.
    pub const DEFAULT: Detector =
        Detector { threshold_sigmas: 3.0, relative_threshold: 1e-3, prominence: 0.05, smooth_bins: 0 };
}

impl Default for Detector {
    fn default() -> Detector {
        Detector::DEFAULT
    }
}

/// A separation method with its settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "kebab-case")]
pub enum Method {
    PeakWindow { after: usize, before: usize },
    FirstReturn(Detector),
    SpatialWindow { detector: Detector, radius: usize },
    Footprint(Footprint),
    FootprintNeighbours(Footprint),
    GaussianMixture(Mixture),
}

impl Method {
    /// The paper's heuristic as published: the peak bin and the 5 after it.
    pub const PAPER: Method = Method::PeakWindow { after: 5, before: 0 };

    /// The command-line name.
    pub fn name(&self) -> &'static str {
        match self {
            Method::PeakWindow { .. } => "peak-window",
            Method::FirstReturn(_) => "first-return",
            Method::SpatialWindow { .. } => "spatial-window",
            Method::Footprint(_) => "footprint",
            Method::FootprintNeighbours(_) => "footprint-neighbours",
            Method::GaussianMixture(_) => "gaussian-mixture",
        }
    }

    /// Every method name `--method` accepts.
    pub const NAMES: [&'static str; 6] =
        ["peak-window", "first-return", "spatial-window", "footprint", "footprint-neighbours", "gaussian-mixture"];

    /// The method `separate` and `run` use unless told otherwise: the one that measures best
    /// (`cargo bench --bench separate`; README, "Separation"), for clean renders.
    pub const DEFAULT: Method =
        Method::FootprintNeighbours(Footprint { detector: Detector::DEFAULT, jitter_bins: 0.0 });

    /// How many neighbour rows and columns around a pixel the method reads: a tile of a cube
    /// split on its own must carry this many rows and columns of its neighbours (a halo).
    pub fn support_radius(&self) -> usize {
        match self {
            Method::PeakWindow { .. } | Method::FirstReturn(_) | Method::GaussianMixture(_) => 0,
            Method::SpatialWindow { radius, .. } => *radius,
            Method::Footprint(_) => footprint::SUPPORT_RADIUS,
            Method::FootprintNeighbours(_) => footprint::NEIGHBOURS_SUPPORT_RADIUS,
        }
    }

    /// The spatial window with its default 5×5 neighbourhood.
    pub const SPATIAL_RADIUS: usize = 2;
}

/// The per-pixel result: how much of the histogram is direct and how much indirect.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Split {
    pub direct: f64,
    pub indirect: f64,
}

/// The paper's window: the bins of the peak (highest bin, earliest on ties), `before` bins ahead
/// of it and `after` bins behind it, clipped to the histogram. None for a pixel with no positive
/// bin (all zero): it is zero in both images.
pub fn peak_window(hist: &[f32], after: usize, before: usize) -> Option<Range<usize>> {
    let mut peak: Option<(usize, f32)> = None;
    for (k, &v) in hist.iter().enumerate() {
        // Strictly greater: ties keep the earliest bin.
        if v > 0.0 && peak.is_none_or(|(_, best)| v > best) {
            peak = Some((k, v));
        }
    }
    let (k, _) = peak?;
    Some(k.saturating_sub(before)..(k + after + 1).min(hist.len()))
}

/// The first pulse of a histogram as the detector sees it. Positions are in bin-centre
/// coordinates (bin k's centre is k, it covers [k − ½, k + ½)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pulse {
    /// The first bin above the threshold.
    pub start: usize,
    /// The bin of the pulse's top (its first prominent maximum).
    pub top: usize,
    /// The pulse's centre: the midpoint of its rising and falling half-maximum crossings, which
    /// is the centre of any symmetric pulse and is set by the clean rising edge and the steep
    /// part of the falling edge, where indirect light is still weak.
    pub centre: f64,
    /// The pulse's far end, the start mirrored about the centre: `2·centre − (start − ½)`.
    pub end: f64,
}

/// Finds the first pulse: the first bin above a noise-aware threshold, the top it climbs to,
/// and its half-maximum centre. None when no bin rises above the threshold (e.g. all zero).
pub fn first_pulse(hist: &[f32], detector: &Detector, noise: &Noise) -> Option<Pulse> {
    let smoothed = box_smooth(hist, detector.smooth_bins);
    let peak = smoothed.iter().copied().fold(0.0f32, f32::max);
    if peak <= 0.0 {
        return None;
    }
    // The noise of a box average of 2r+1 bins is sqrt(2r+1) times smaller.
    let width = ((2 * detector.smooth_bins + 1) as f32).sqrt();
    let floor = (detector.relative_threshold * peak as f64) as f32;
    let z = detector.threshold_sigmas as f32;
    let threshold = |k: usize| floor.max(z * noise.sigma(smoothed[k]) / width);
    let start = (0..hist.len()).find(|&k| smoothed[k] > threshold(k))?;

    // Climb while the signal has not fallen below the top by the prominence (and the noise):
    // small dips on a long plateau do not end the climb.
    let mut top = start;
    for k in start + 1..hist.len() {
        let v = smoothed[k];
        if v > smoothed[top] {
            top = k;
        } else {
            let drop = smoothed[top] - v;
            if drop > (detector.prominence as f32 * smoothed[top]).max(z * noise.sigma(smoothed[top]) / width) {
                break;
            }
        }
    }
    let half = smoothed[top] / 2.0;
    let value = |k: isize| if k < 0 || k as usize >= hist.len() { 0.0 } else { smoothed[k as usize] };
    // Linear interpolation of where the signal crosses `half` between bins a and a + 1.
    let cross = |a: isize| {
        let (p, q) = (value(a), value(a + 1));
        if (q - p).abs() < f32::MIN_POSITIVE {
            a as f64 + 0.5
        } else {
            a as f64 + ((half - p) / (q - p)).clamp(0.0, 1.0) as f64
        }
    };
    let rise_bin = (start..=top).find(|&k| smoothed[k] >= half).unwrap_or(top) as isize;
    let rise = cross(rise_bin - 1);
    let fall_bin = (top + 1..hist.len()).find(|&k| smoothed[k] < half).unwrap_or(hist.len()) as isize;
    let fall = cross(fall_bin - 1);
    let centre = 0.5 * (rise + fall);
    let end = (2.0 * centre - (start as f64 - 0.5)).max(top as f64 + 0.5);
    Some(Pulse { start, top, centre, end })
}

/// Splits one histogram with `method`.
pub fn split(method: &Method, hist: &[f32], noise: &Noise) -> Split {
    let total: f64 = hist.iter().map(|&v| v as f64).sum();
    let direct = match method {
        Method::PeakWindow { after, before } => peak_window(hist, *after, *before).map_or(0.0, |w| sum(&hist[w])),
        Method::FirstReturn(detector) => first_pulse(hist, detector, noise).map_or(0.0, |p| window_sum(hist, &p)),
        // Alone, a pixel has no neighbours: the spatial window spans its own first return.
        Method::SpatialWindow { detector, .. } => {
            first_pulse(hist, detector, noise).map_or(0.0, |p| window_sum(hist, &p) - indirect_ramp(hist, &p))
        }
        // Alone, a pixel has no neighbours to take the indirect light from: the ramp stands in.
        Method::Footprint(f) | Method::FootprintNeighbours(f) => return footprint::split_pixel(hist, f, noise),
        Method::GaussianMixture(m) => return gmm::split_pixel(hist, m),
    };
    finish(direct, total)
}

pub(crate) fn finish(direct: f64, total: f64) -> Split {
    // An all-zero (or all-negative after background subtraction) pixel has no direct pulse.
    if direct <= 0.0 && total <= 0.0 {
        return Split { direct: 0.0, indirect: total.max(0.0) };
    }
    Split { direct, indirect: total - direct }
}

/// Σ of the bins from the pulse's start to its end, the last bin counted by the fraction of it
/// the window covers.
fn window_sum(hist: &[f32], pulse: &Pulse) -> f64 {
    let mut direct = 0.0;
    for (k, &v) in hist.iter().enumerate().skip(pulse.start) {
        let covered = (pulse.end - (k as f64 - 0.5)).clamp(0.0, 1.0);
        if covered <= 0.0 {
            break;
        }
        direct += covered * v as f64;
    }
    direct
}

/// The indirect light under the falling half of a pulse's window, modelled as a ramp from zero at
/// the pulse's centre (indirect light comes after the first surface's direct light, so it can
/// only start under the falling half) up to the level measured just behind the window, clipped
/// to what each bin holds. The level is the smaller of the two bins after the window's last,
/// partly covered bin, which may still hold the direct pulse's tail; the smaller of two also
/// resists a noise spike.
fn indirect_ramp(hist: &[f32], pulse: &Pulse) -> f64 {
    let at = |k: usize| hist.get(k).map_or(0.0, |&v| v.max(0.0) as f64);
    let edge = pulse.end.ceil() as usize;
    let level = at(edge + 1).min(at(edge + 2));
    let length = pulse.end + 0.5 - pulse.centre;
    if level <= 0.0 || length <= 0.0 {
        return 0.0;
    }
    let mut ramp = 0.0;
    for (k, &v) in hist.iter().enumerate().skip(pulse.start) {
        let x = k as f64;
        let covered = (pulse.end - (x - 0.5)).clamp(0.0, 1.0);
        if covered <= 0.0 {
            break;
        }
        if x > pulse.centre {
            let r = level * ((x - pulse.centre) / length).min(1.0);
            ramp += covered * r.min(v.max(0.0) as f64);
        }
    }
    ramp
}

pub(crate) fn sum(values: &[f32]) -> f64 {
    values.iter().map(|&v| v as f64).sum()
}

/// A centred box average of half-width `r` (shrunk at the ends).
fn box_smooth(hist: &[f32], r: usize) -> Vec<f32> {
    if r == 0 {
        return hist.to_vec();
    }
    let n = hist.len();
    let mut prefix = vec![0.0f64; n + 1];
    for (k, &v) in hist.iter().enumerate() {
        prefix[k + 1] = prefix[k] + v as f64;
    }
    (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(r), (k + r + 1).min(n));
            ((prefix[b] - prefix[a]) / (b - a) as f64) as f32
        })
        .collect()
}

/// The spatial window: every pixel's window spans, from its own first return, the median of the
/// first-return spans (end − start) in the (2r+1)² neighbourhood around it. The span is set by
/// the depth range a pixel's footprint covers, which is smooth over a surface, while indirect
/// light that arrives under a pixel's pulse lengthens that pixel's own span only; the median
/// ignores those outliers. Pixels without a pulse are not counted; windows keep their own start.
/// The indirect ramp under the falling half is then subtracted (see `indirect_ramp`).
fn spatial_window(cube: &Cube, detector: &Detector, radius: usize, noise: &Noise) -> Vec<Split> {
    let pulses: Vec<Option<Pulse>> =
        (0..cube.pixels()).into_par_iter().map(|p| first_pulse(cube.histogram(p), detector, noise)).collect();
    let span = |p: &Pulse| p.end - (p.start as f64 - 0.5);
    (0..cube.pixels())
        .into_par_iter()
        .map(|p| {
            let hist = cube.histogram(p);
            let total: f64 = sum(hist);
            let Some(own) = pulses[p] else { return finish(0.0, total) };
            let (row, col) = (p / cube.width, p % cube.width);
            let mut spans: Vec<f64> = Vec::with_capacity((2 * radius + 1).pow(2));
            for r in row.saturating_sub(radius)..(row + radius + 1).min(cube.height) {
                for c in col.saturating_sub(radius)..(col + radius + 1).min(cube.width) {
                    if let Some(q) = &pulses[r * cube.width + c] {
                        spans.push(span(q));
                    }
                }
            }
            spans.sort_by(f64::total_cmp);
            let median = spans[spans.len() / 2];
            // The pixel's own half-maximum centre is kept for the ramp: moving it to the middle
            // of the median window measured 0.2 dB worse on the corner reference.
            let window = Pulse { end: own.start as f64 - 0.5 + median, ..own };
            finish(window_sum(hist, &window) - indirect_ramp(hist, &window), total)
        })
        .collect()
}

/// The direct and indirect images of a whole cube (H×W, one value a pixel), pixels in parallel.
pub fn split_cube(method: &Method, cube: &Cube, noise: &Noise) -> (Image, Image) {
    let splits: Vec<Split> = match method {
        Method::SpatialWindow { detector, radius } => spatial_window(cube, detector, *radius, noise),
        Method::Footprint(f) => footprint::split_cube(cube, f, noise),
        Method::FootprintNeighbours(f) => footprint::split_cube_neighbours(cube, f, noise),
        _ => (0..cube.pixels()).into_par_iter().map(|p| split(method, cube.histogram(p), noise)).collect(),
    };
    let image = |f: fn(&Split) -> f64| Image {
        width: cube.width,
        height: cube.height,
        channels: 1,
        data: splits.iter().map(|s| f(s) as f32).collect(),
    };
    (image(|s| s.direct), image(|s| s.indirect))
}

/// The error of one separated image against the exact one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// dB, on both images divided by the white level and clipped to [0, 1] (metrics::psnr);
    /// `null` in JSON when the images are identical (infinite PSNR).
    pub psnr: Option<f64>,
    pub ssim: f64,
    /// Σ|estimate − exact| / Σ|exact|; `null` when the exact image is zero everywhere.
    pub rel_l1: Option<f64>,
}

/// Scores `estimate` against `exact` at `white` (see [`white_level`]).
pub fn score(estimate: &Image, exact: &Image, white: f32) -> Score {
    let scale = |img: &Image| Image { data: img.data.iter().map(|v| v / white).collect(), ..img.clone() };
    let (a, b) = (scale(estimate), scale(exact));
    let psnr = metrics::psnr(&a, &b);
    let l1: f64 = estimate.data.iter().zip(&exact.data).map(|(&e, &x)| (e as f64 - x as f64).abs()).sum();
    let norm: f64 = exact.data.iter().map(|&x| (x as f64).abs()).sum();
    Score {
        psnr: psnr.is_finite().then_some(psnr),
        ssim: metrics::ssim(&a, &b),
        rel_l1: (norm > 0.0).then(|| l1 / norm),
    }
}

/// The quantile of the exact steady image (direct + indirect, over every view's pixels) that
/// sets the white level.
pub const WHITE_QUANTILE: f64 = 0.99;

/// The dataset's white level (DESIGN.md, "Images"): the 99th percentile of the exact steady
/// image, direct_gt + indirect_gt, over all views — one level for both components, as one
/// camera exposure would record them, and robust to a few fireflies. On the Mitsuba corner
/// reference this reproduces the figure for the paper's window (16.6 dB). 1 when the
/// scene is black.
pub fn white_level(steady_values: &[f32]) -> f32 {
    let w = crate::io::quantile(steady_values, WHITE_QUANTILE);
    if w > 0.0 && w.is_finite() {
        w
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_window_takes_the_peak_and_k_after() {
        //            0    1    2    3    4    5    6    7    8    9
        let h = [0.0, 0.1, 0.2, 5.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.7, 0.3, 0.2];
        assert_eq!(peak_window(&h, 5, 0), Some(3..9));
        assert_eq!(peak_window(&h, 2, 1), Some(2..6));
        assert_eq!(peak_window(&h, 0, 0), Some(3..4));
        // Σ bins 3..9 = 5 + 5·1 = 10 direct; the rest 0.1+0.2+0.7+0.3+0.2 = 1.5 indirect.
        let s = split(&Method::PAPER, &h, &Noise::CLEAN);
        assert!((s.direct - 10.0).abs() < 1e-6 && (s.indirect - 1.5).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn peak_window_ties_go_to_the_earliest_bin() {
        let h = [0.0, 2.0, 1.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(peak_window(&h, 1, 0), Some(1..3));
        let flat = [3.0f32; 16];
        assert_eq!(peak_window(&flat, 5, 2), Some(0..6));
    }

    #[test]
    fn peak_window_clips_at_the_ends() {
        // A peak in the last bins with K larger than what remains, and `before` beyond bin 0.
        let h = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 4.0];
        assert_eq!(peak_window(&h, 5, 0), Some(7..8));
        assert_eq!(peak_window(&h, 100, 1), Some(6..8));
        let first = [9.0, 1.0, 1.0];
        assert_eq!(peak_window(&first, 0, 3), Some(0..1));
        let s = split(&Method::PeakWindow { after: 100, before: 1 }, &h, &Noise::CLEAN);
        assert!((s.direct - 4.5).abs() < 1e-6 && (s.indirect - 0.1).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn a_single_non_zero_bin_is_all_direct_and_zero_is_zero() {
        let mut h = [0.0f32; 300];
        h[123] = 7.0;
        for method in all_methods() {
            let s = split(&method, &h, &Noise::CLEAN);
            assert_eq!(s, Split { direct: 7.0, indirect: 0.0 }, "{}", method.name());
            let z = split(&method, &[0.0; 300], &Noise::CLEAN);
            assert_eq!(z, Split::default(), "{}", method.name());
        }
        assert_eq!(peak_window(&h, 5, 0), Some(123..129));
        assert_eq!(peak_window(&[0.0; 4], 5, 0), None);
    }

    #[test]
    fn first_return_follows_a_long_pulse_and_stops_at_the_valley() {
        // A 12-bin direct plateau starting at bin 4, then an indirect hump from bin 17.
        let mut h = vec![0.0f32; 40];
        for v in &mut h[4..16] {
            *v = 1.0;
        }
        h[16] = 0.05;
        for (i, v) in h[17..25].iter_mut().enumerate() {
            *v = 0.4 - 0.04 * (i as f32 - 3.5).abs();
        }
        let pulse = first_pulse(&h, &Detector::default(), &Noise::CLEAN).unwrap();
        // Half-maximum crossings at 3.5 (between bins 3 and 4) and 15.5 + 0.5/0.95·... : the
        // plateau 4..16 is symmetric about 9.5, and the fall from 1.0 to 0.05 crosses ½ at
        // 15 + 0.5/0.95 = 15.526, so the centre is (3.5 + 15.526)/2 = 9.513.
        assert!((pulse.centre - 9.513).abs() < 1e-3, "{pulse:?}");
        assert_eq!((pulse.start, pulse.top), (4, 4));
        let s = split(&Method::FirstReturn(Detector::default()), &h, &Noise::CLEAN);
        // The window [3.5, 15.526) holds the 12 plateau bins and 2.6% of bin 16 (0.05).
        assert!((s.direct - (12.0 + 0.026 * 0.05)).abs() < 1e-3, "{s:?}");
        // Peak-window with K = 5 cuts the plateau after 6 bins.
        assert_eq!(peak_window(&h, 5, 0), Some(4..10));
    }

    fn all_methods() -> [Method; 6] {
        let d = Detector::default();
        [
            Method::PAPER,
            Method::FirstReturn(d),
            Method::SpatialWindow { detector: d, radius: 2 },
            Method::Footprint(Footprint::default()),
            Method::DEFAULT,
            Method::GaussianMixture(Mixture::default()),
        ]
    }

    #[test]
    fn the_default_is_the_footprint_window_with_neighbour_indirect_and_the_default_detector() {
        assert_eq!(Method::DEFAULT, Method::FootprintNeighbours(Footprint::default()));
        let names: Vec<&str> = all_methods().iter().map(|m| m.name()).collect();
        assert_eq!(names, Method::NAMES);
        let radii: Vec<usize> = all_methods().iter().map(|m| m.support_radius()).collect();
        assert_eq!(radii, [0, 0, 2, 1, 2, 0]);
    }

    #[test]
    fn stiff_histograms_split_into_finite_parts_that_sum_to_the_total() {
        let mut outlier = vec![1.0f32; 200];
        outlier[77] = 1e30;
        let mut late = vec![0.0f32; 4096];
        late[4090] = 2.0;
        late[4095] = 1.0;
        let cases: Vec<(&str, Vec<f32>)> = vec![
            ("one bin", vec![3.0]),
            ("4096 bins", (0..4096).map(|k| (-((k as f32 - 1000.0) / 30.0).powi(2)).exp()).collect()),
            ("late in 4096", late),
            ("all equal", vec![0.5; 300]),
            ("huge outlier", outlier),
            ("negative after background", vec![-0.1; 50]),
        ];
        for (name, h) in &cases {
            let total: f64 = h.iter().map(|&v| v as f64).sum();
            for m in all_methods() {
                let cube = Cube::from_data(1, 1, h.len(), h.clone()).unwrap();
                let (d, i) = split_cube(&m, &cube, &Noise::CLEAN);
                let (d, i) = (d.data[0] as f64, i.data[0] as f64);
                assert!(d.is_finite() && i.is_finite(), "{name}/{}: {d} {i}", m.name());
                if total > 0.0 {
                    let (err, tol) = (((d + i) - total).abs(), 1e-6 * total.abs());
                    assert!(err <= tol, "{name}/{}: {d} + {i} ≠ {total}", m.name());
                }
            }
        }
        // One bin is all direct; all-equal bins are one pulse covering the whole window for the
        // first-return methods, and the first 6 bins for the paper's window (ties → earliest).
        assert_eq!(split(&Method::PAPER, &[3.0], &Noise::CLEAN), Split { direct: 3.0, indirect: 0.0 });
        let flat = vec![0.5f32; 300];
        assert_eq!(split(&Method::PAPER, &flat, &Noise::CLEAN), Split { direct: 3.0, indirect: 147.0 });
        let s = split(&Method::FirstReturn(Detector::default()), &flat, &Noise::CLEAN);
        assert!((s.direct - 150.0).abs() < 1e-9, "{s:?}");
        // The outlier is the peak and its window holds it.
        let s = split(&Method::PAPER, &cases[4].1, &Noise::CLEAN);
        assert!(s.direct >= 1e30 && s.indirect.abs() < 1e30 * 1e-6, "{s:?}");
    }

    #[test]
    fn noise_raises_the_threshold_so_dark_counts_are_not_a_first_return() {
        // Counts of background ~9 a bin (σ = 3) scaled by 1/100, with a pulse of 200 counts at
        // bins 40–44; one background bin fluctuates to 18 counts (3σ above) at bin 10.
        let gain = 100.0;
        let mut h: Vec<f32> = vec![0.0; 80];
        h[10] = 9.0 / gain as f32;
        for v in &mut h[40..45] {
            *v = 200.0 / gain as f32;
        }
        let noise = Noise { counts_per_unit: gain, background_counts: 9.0 };
        let clean = first_pulse(&h, &Detector::default(), &Noise::CLEAN).unwrap();
        assert_eq!(clean.start, 10, "without a noise model the fluctuation is a return");
        let noisy = first_pulse(&h, &Detector::default(), &noise).unwrap();
        assert_eq!((noisy.start, noisy.top), (40, 40));
        // σ of a value x: sqrt(x·gain + background)/gain = sqrt(9 + 9)/100 for bin 10.
        assert!((noise.sigma(0.09) - (18.0f32).sqrt() / 100.0).abs() < 1e-6);
    }

    #[test]
    fn the_spatial_window_uses_the_neighbourhood_span() {
        // A 3×3 image of 6-bin pulses, the centre pixel with indirect light right behind its
        // pulse: its own window grows, the neighbourhood median keeps 6 bins.
        let bins = 40;
        let mut cube = Cube::zeros(3, 3, bins);
        for p in 0..9 {
            let h = &mut cube.data[p * bins..(p + 1) * bins];
            for v in &mut h[10..16] {
                *v = 1.0;
            }
        }
        for v in &mut cube.data[4 * bins + 16..4 * bins + 20] {
            *v = 0.8;
        }
        let own = split(&Method::FirstReturn(Detector::default()), cube.histogram(4), &Noise::CLEAN);
        let (d, i) =
            split_cube(&Method::SpatialWindow { detector: Detector::default(), radius: 1 }, &cube, &Noise::CLEAN);
        // Its own half maximum falls at 19.375 (between 0.8 and 0): centre (9.5 + 19.375)/2,
        // window [9.5, 19.375), which takes 3 × 0.8 + 0.875 × 0.8 = 3.1 of the 3.2 indirect.
        assert!((own.direct - 9.1).abs() < 1e-5, "{own:?}");
        // The median window [9.5, 15.5) holds the 6 direct bins; the ramp model then takes
        // 0.8·(15 − 14.44)/(16 − 14.44) ≈ 0.29 from bin 15 as indirect (the indirect light here
        // starts right behind the pulse rather than under it): error ≈ 0.29 instead of 3.2.
        assert!((d.data[4] - 6.0).abs() < 0.3, "{}", d.data[4]);
        assert!((d.data[4] + i.data[4] - 9.2).abs() < 1e-5);
        // The clean neighbours have nothing behind their windows: exact.
        assert!((d.data[0] - 6.0).abs() < 1e-5 && i.data[0].abs() < 1e-5);
    }

    /// The paper's window, written as plainly as possible: the reference the fast one is checked
    /// against.
    fn peak_window_reference(hist: &[f32], after: usize, before: usize) -> Option<Range<usize>> {
        let max = hist.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if !(max > 0.0) {
            return None;
        }
        let peak = hist.iter().position(|&v| v == max).unwrap();
        let first = peak.saturating_sub(before);
        let last = std::cmp::min(peak + after, hist.len() - 1);
        Some(first..last + 1)
    }

    proptest::proptest! {
        #[test]
        fn peak_window_matches_its_reference(
            hist in proptest::collection::vec(
                proptest::prop_oneof![
                    proptest::strategy::Just(0.0f32),
                    0.0f32..4.0,
                    proptest::strategy::Just(2.0f32)
                ],
                1..60,
            ),
            after in 0usize..80,
            before in 0usize..10,
        ) {
            proptest::prop_assert_eq!(peak_window(&hist, after, before), peak_window_reference(&hist, after, before));
        }

        #[test]
        fn every_method_conserves_the_total(
            hist in proptest::collection::vec(0.0f32..10.0, 1..120),
            noisy in proptest::bool::ANY,
        ) {
            let total: f64 = hist.iter().map(|&v| v as f64).sum();
            let noise = if noisy { Noise { counts_per_unit: 50.0, background_counts: 2.0 } } else { Noise::CLEAN };
            for m in all_methods() {
                let s = split(&m, &hist, &noise);
                proptest::prop_assert!(s.direct.is_finite() && s.indirect.is_finite());
                proptest::prop_assert!((s.direct + s.indirect - total).abs() <= 1e-9 * total.max(1.0));
                // Direct light is a part of what was measured.
                proptest::prop_assert!(s.direct >= -1e-9 && s.direct <= total + 1e-9, "{} {s:?} of {total}", m.name());
            }
        }
    }
}

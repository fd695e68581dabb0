//! Direct/indirect separation of transient histograms, one pixel at a time, and the error of a
//! separation against the renderer's exact split.
//!
//! The stage before is a checked [`Cube`] (clean from `render`, or counts from `spad`, already
//! background-subtracted and scaled back to radiance by [`super::batch`]); the stage after is
//! the direct and indirect images that `pipeline` trains radiance fields on.
//!
//! Methods (all per pixel, so results do not depend on threads):
//! - [`Method::PeakWindow`] — the paper's heuristic (seed/paper.txt §3.2): the highest bin is the
//!   direct peak; it, the `before` bins ahead of it and the `after` bins behind it are direct,
//!   the rest indirect. Ties go to the earliest bin; an all-zero pixel is zero in both.
//! - [`Method::FirstReturn`] — a first-return detector with a noise-aware threshold, followed to
//!   the end of the first pulse: the first valley that the signal climbs out of by more than the
//!   prominence (and the noise), or the point where it falls back under the threshold. A direct
//!   pulse at 32×32 spans the pixel's whole depth range (a median of 8–17 bins on the fixture
//!   scenes, and its highest bin is rarely its first), so a window that follows the pulse beats
//!   any fixed width.
//! - [`Method::PulseFit`] — the first-return window, then the expected direct pulse shape instead
//!   of a hard cut. A pixel's direct pulse is the distribution of 2·range over its footprint: for
//!   a locally planar surface that is the convolution of two boxes (the depth gradient along the
//!   pixel's two sides), a trapezoid symmetric about the OPL of the pixel's centre. Indirect light
//!   arrives after the first surface's direct light (a two-bounce path is longer than the
//!   one-bounce path to the same first vertex), so the rising half of the pulse is clean; the
//!   falling half is where indirect light mixes in. PulseFit takes the pulse's centre, mirrors the
//!   clean rising half onto the falling half (never above the measured signal), and calls the
//!   rest indirect.
//!
//! Time is in bins here (bin k covers [k, k+1) in bin units); OPL only enters through the noise
//! model and the sensor's jitter.

use std::ops::Range;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cube::Cube;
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

/// The first-return detector's settings (shared by [`Method::FirstReturn`] and [`Method::PulseFit`]).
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

impl Default for Detector {
    fn default() -> Detector {
        Detector { threshold_sigmas: 3.0, relative_threshold: 1e-3, prominence: 0.1, smooth_bins: 0 }
    }
}

/// A separation method with its settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "kebab-case")]
pub enum Method {
    PeakWindow { after: usize, before: usize },
    FirstReturn(Detector),
    PulseFit(Detector),
}

impl Method {
    /// The paper's heuristic as published: the peak bin and the 5 after it.
    pub const PAPER: Method = Method::PeakWindow { after: 5, before: 0 };

    /// The command-line name.
    pub fn name(&self) -> &'static str {
        match self {
            Method::PeakWindow { .. } => "peak-window",
            Method::FirstReturn(_) => "first-return",
            Method::PulseFit(_) => "pulse-fit",
        }
    }

    /// Every method name `--method` accepts.
    pub const NAMES: [&'static str; 3] = ["peak-window", "first-return", "pulse-fit"];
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

/// The first pulse of a histogram as the detector sees it: `start..end` in bins.
pub fn first_return_window(hist: &[f32], detector: &Detector, noise: &Noise) -> Option<Range<usize>> {
    let smoothed = box_smooth(hist, detector.smooth_bins);
    let peak = smoothed.iter().copied().fold(0.0f32, f32::max);
    if peak <= 0.0 {
        return None;
    }
    // The noise of a box average of 2r+1 bins is sqrt(2r+1) times smaller.
    let width = (2 * detector.smooth_bins + 1) as f32;
    let floor = (detector.relative_threshold * peak as f64) as f32;
    let z = detector.threshold_sigmas as f32;
    let threshold = |k: usize| floor.max(z * noise.sigma(smoothed[k]) / width.sqrt());
    let start = (0..hist.len()).find(|&k| smoothed[k] > threshold(k))?;

    // Climb to the pulse's top, then descend; the pulse ends at the valley the signal climbs out
    // of by more than the prominence and the noise, or where it falls back under the threshold.
    let mut top = smoothed[start];
    let mut valley: Option<(usize, f32)> = None;
    let mut end = hist.len();
    for k in start + 1..hist.len() {
        let v = smoothed[k];
        if v <= threshold(k) {
            end = k;
            break;
        }
        match valley {
            None if v >= top => top = v,
            None => {
                if v < top * (1.0 - detector.prominence as f32) {
                    valley = Some((k, v));
                }
            }
            Some((at, low)) => {
                if v < low {
                    valley = Some((k, v));
                } else {
                    let rise = v - low;
                    let needed = (detector.prominence as f32 * (top - low)).max(z * noise.sigma(low) / width.sqrt());
                    if rise > needed {
                        end = at + 1;
                        break;
                    }
                    let _ = at;
                }
            }
        }
    }
    Some(start..end)
}

/// Splits one histogram with `method`.
pub fn split(method: &Method, hist: &[f32], noise: &Noise) -> Split {
    let total: f64 = hist.iter().map(|&v| v as f64).sum();
    let direct = match method {
        Method::PeakWindow { after, before } => {
            peak_window(hist, *after, *before).map_or(0.0, |w| sum(&hist[w]))
        }
        Method::FirstReturn(detector) => {
            first_return_window(hist, detector, noise).map_or(0.0, |w| sum(&hist[w]))
        }
        Method::PulseFit(detector) => match first_return_window(hist, detector, noise) {
            Some(w) => pulse_fit_direct(hist, w),
            None => 0.0,
        },
    };
    // An all-zero (or all-negative after background subtraction) pixel has no direct pulse.
    if direct <= 0.0 && total <= 0.0 {
        return Split { direct: 0.0, indirect: total.max(0.0) };
    }
    Split { direct, indirect: total - direct }
}

/// The direct share of `hist` under the symmetric-pulse model within the detected `window`.
fn pulse_fit_direct(hist: &[f32], window: Range<usize>) -> f64 {
    let w = &hist[window.clone()];
    let mass: f64 = sum(w);
    if mass <= 0.0 || w.len() < 3 {
        return mass.max(0.0);
    }
    // The pulse's centre in bin-centre coordinates (bin k's centre is k), from its centroid.
    let centroid = w.iter().enumerate().map(|(k, &v)| k as f64 * v as f64).sum::<f64>() / mass;
    let mut direct = 0.0;
    for (k, &v) in w.iter().enumerate() {
        let x = k as f64;
        if x <= centroid {
            direct += v as f64;
        } else {
            let mirrored = interpolate(w, 2.0 * centroid - x);
            direct += mirrored.min(v as f64).max(0.0);
        }
    }
    direct
}

/// Linear interpolation between bin centres; 0 outside.
fn interpolate(values: &[f32], x: f64) -> f64 {
    if x < 0.0 || x > (values.len() - 1) as f64 {
        return 0.0;
    }
    let i = x.floor() as usize;
    let f = x - i as f64;
    if i + 1 >= values.len() {
        return values[i] as f64;
    }
    values[i] as f64 * (1.0 - f) + values[i + 1] as f64 * f
}

fn sum(values: &[f32]) -> f64 {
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

/// The direct and indirect images of a whole cube (H×W, one value a pixel), pixels in parallel.
pub fn split_cube(method: &Method, cube: &Cube, noise: &Noise) -> (Image, Image) {
    let splits: Vec<Split> = (0..cube.pixels()).into_par_iter().map(|p| split(method, cube.histogram(p), noise)).collect();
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
        for method in [Method::PAPER, Method::FirstReturn(Detector::default()), Method::PulseFit(Detector::default())] {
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
        assert_eq!(first_return_window(&h, &Detector::default(), &Noise::CLEAN), Some(4..17));
        // Peak-window with K = 5 cuts the plateau after 6 bins.
        assert_eq!(peak_window(&h, 5, 0), Some(4..10));
    }
}

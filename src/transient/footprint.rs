//! The footprint window: direct light is the pulse the surface inside a pixel's footprint
//! returns, so it starts at the pixel's first arrival and ends where the footprint's depth range
//! ends, and the pixel's neighbours' first arrivals bound that end.
//!
//! The stage before is a checked [`Cube`] in the render's units (see [`super::separation`]); the
//! stage after is the direct and indirect images. Time is in bins (bin k covers [k, k+1) in bin
//! units, its centre is k in [`Pulse`] coordinates).
//!
//! The physics, for coaxial light (the source at the camera centre): a one-bounce path to a point
//! at range r has OPL 2r, so a pixel's direct histogram is the distribution of 2r over its
//! footprint. A two-bounce path through the same first vertex x₁ is longer by
//! |x₁x₂| + |x₂c| − |x₁c| ≥ 0 (the triangle inequality), so indirect light starts no earlier
//! than the first arrival and grows from zero. Where the depth over the footprint is linear in
//! the image coordinates, its maximum is the minimum of the diagonal neighbour in the uphill
//! direction: the end of a pixel's direct pulse is the latest first arrival among its 8
//! neighbours. Two effects move it one bin: a neighbour's first arrival is known only to the
//! bin it falls in, and a curved surface bends the linear bound. At a concave crease the depth
//! has a ridge inside the footprint, which no neighbour's start bounds; there the pulse's own
//! shape (its start mirrored about its half-maximum centre, [`first_pulse`]) is the bound.
//!
//! So the window runs from the first arrival to `max(latest neighbour start + 1, own end)`,
//! widened by 3 σ of the SPAD's timing jitter at both ends (the Gaussian mass outside is
//! 0.13 %; before the first arrival there is no indirect light to take in). Outside the
//! image, a neighbour's start is extrapolated linearly from the pixel and its opposite
//! neighbour; neighbours without a return (sky) bound nothing.
//!
//! The indirect light inside the window is removed in one of two ways:
//!
//! - [`split_cube`] (`footprint`): as a ramp from zero at the first arrival to the level measured
//!   just behind the window ([`Ramp`]), exact for indirect light that grows linearly.
//! - [`split_cube_neighbours`] (`footprint-neighbours`, the default): bin by bin, from the 8
//!   neighbours at the same time. Indirect light is smooth across the image at a given path
//!   length, while direct light moves with the depth: at a concave crease the interreflected
//!   light of every pixel near it arrives at the crease's own path length, which is the end of
//!   the crease pixel's pulse and behind its neighbours' windows. So a neighbour whose window
//!   ended before bin k shows, at k, the pixel's indirect light there (it holds nothing else), and
//!   a neighbour whose window starts after k shows that there is none yet (the triangle
//!   inequality again). The estimate at bin k is the median of those neighbours, which ignores a
//!   single neighbour's Monte Carlo spike; a bin inside every neighbour's window (a smooth
//!   surface's pulses overlap their neighbours') falls back to the ramp. A neighbour's window
//!   reads its own neighbours, so this reads two rows and columns around a pixel. The ramp is
//!   wrong in both directions the neighbours correct: it puts a crease's interreflection peak,
//!   which rises within a bin or two at the end of the pulse, into the direct light, and light
//!   that starts just behind the window raises its level and takes direct light from under it.
//!
//! Measured on the bundled scenes and the Mitsuba references (README, "Separation"). What is
//! left: at the crease pixel itself the interreflection is stronger than at its neighbours (the
//! median under-estimates it), and at an occluding edge a pixel whose footprint holds a near and
//! a far surface has two direct pulses, which one window either splits or bridges.

use rayon::prelude::*;

use super::cube::Cube;
use super::separation::{finish, first_pulse, sum, Detector, Noise, Pulse, Split};

/// How many neighbour rows and columns around a pixel the footprint window reads: its
/// neighbours' first arrivals.
pub const SUPPORT_RADIUS: usize = 1;

/// How many the neighbour estimate of the indirect light reads: its neighbours' windows, each
/// bounded by that neighbour's own neighbours.
pub const NEIGHBOURS_SUPPORT_RADIUS: usize = 2;

/// Gaussian timing jitter is counted out to this many σ on both sides of the window.
pub const JITTER_SIGMAS: f64 = 3.0;

/// The footprint window's settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Footprint {
    /// Detects each pixel's first arrival (and its own pulse's end).
    pub detector: Detector,
    /// The instrument's timing jitter σ in bins (0 for a clean render): the window grows by
    /// [`JITTER_SIGMAS`] of it at both ends.
    pub jitter_bins: f64,
}

impl Default for Footprint {
    fn default() -> Footprint {
        Footprint { detector: Detector::default(), jitter_bins: 0.0 }
    }
}

impl Footprint {
    /// The bins a window reaches beyond its pulse on each side for the instrument's jitter.
    pub fn margin_bins(&self) -> usize {
        (JITTER_SIGMAS * self.jitter_bins.max(0.0)).ceil() as usize
    }
}

/// The direct window of one pixel: bins `first..=last` are direct, less the ramp from `start`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Window {
    /// The first bin counted (the first arrival, less the jitter margin).
    pub first: usize,
    /// The first arrival: the indirect ramp starts at its left edge.
    pub start: usize,
    /// The last bin counted.
    pub last: usize,
}

/// The window of a pixel whose first pulse is `own` and whose neighbours' latest first arrival
/// is `neighbour_end` (None when no neighbour has a return), clipped to `bins`.
pub fn window(own: &Pulse, neighbour_end: Option<i64>, footprint: &Footprint, bins: usize) -> Window {
    let margin = footprint.margin_bins();
    // The bin that holds the pulse's own mirrored end (bin k spans [k − ½, k + ½) in the
    // pulse's bin-centre coordinates).
    let own_last = (own.end + 0.5).floor().max(own.start as f64) as i64;
    let last = neighbour_end.map_or(own_last, |n| own_last.max(n + 1)) + margin as i64;
    let last = last.clamp(own.start as i64, bins as i64 - 1) as usize;
    Window { first: own.start.saturating_sub(margin), start: own.start, last }
}

/// The indirect light under a window modelled as a ramp: a line from zero at the left edge of
/// the first-arrival bin to the level measured behind the window, at the centre of the bin after
/// it. The level is the smaller of the two (2m+1)-bin means after the window (m = the detector's
/// smoothing half-width, 0 on clean renders), which resists a noise spike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ramp {
    level: f64,
    start: usize,
    length: f64,
}

impl Ramp {
    /// The ramp under window `w` of `hist`.
    pub fn behind(hist: &[f32], w: &Window, smooth_bins: usize) -> Ramp {
        let block = 2 * smooth_bins + 1;
        let mean = |from: usize| {
            let to = (from + block).min(hist.len());
            if from >= to {
                0.0
            } else {
                hist[from..to].iter().map(|&v| v.max(0.0) as f64).sum::<f64>() / (to - from) as f64
            }
        };
        let level = mean(w.last + 1).min(mean(w.last + 1 + block));
        Ramp { level, start: w.start, length: (w.last + 1) as f64 + 0.5 - w.start as f64 }
    }

    /// The ramp's value at bin `k` of the window.
    pub fn at(&self, k: usize) -> f64 {
        if self.level > 0.0 {
            self.level * (k as f64 + 0.5 - self.start as f64) / self.length
        } else {
            0.0
        }
    }
}

/// Σ of the window's bins less the indirect ramp under it ([`Ramp`]); each bin gives up at most
/// what it holds.
pub fn window_direct(hist: &[f32], w: &Window, smooth_bins: usize) -> f64 {
    let ramp = Ramp::behind(hist, w, smooth_bins);
    let mut direct = sum(&hist[w.first..=w.last]);
    for (k, &v) in hist.iter().enumerate().take(w.last + 1).skip(w.start) {
        direct -= ramp.at(k).min(v.max(0.0) as f64);
    }
    direct
}

/// One pixel alone, without neighbours: its own pulse bounds the window.
pub fn split_pixel(hist: &[f32], footprint: &Footprint, noise: &Noise) -> Split {
    let total = sum(hist);
    let direct = first_pulse(hist, &footprint.detector, noise)
        .map_or(0.0, |p| window_direct(hist, &window(&p, None, footprint, hist.len()), footprint.detector.smooth_bins));
    finish(direct, total)
}

/// The latest first arrival among the 8 neighbours of (row, col), in bins. A neighbour outside
/// the image is extrapolated for a linear depth: from the pixel and the opposite neighbour, or,
/// for a diagonal whose opposite is outside too (an image corner), from the two axis neighbours
/// beside it. A neighbour without a return (sky) is skipped. None when no neighbour gives a start.
pub fn neighbour_end(starts: &[Option<usize>], width: usize, height: usize, row: usize, col: usize) -> Option<i64> {
    let inside = |dr: i64, dc: i64| {
        let (r, c) = (row as i64 + dr, col as i64 + dc);
        r >= 0 && c >= 0 && r < height as i64 && c < width as i64
    };
    let at = |dr: i64, dc: i64| -> Option<i64> {
        let (r, c) = (row as i64 + dr, col as i64 + dc);
        starts[r as usize * width + c as usize].map(|s| s as i64)
    };
    let own = at(0, 0)?;
    let axis = |dr: i64, dc: i64| -> Option<i64> {
        if inside(dr, dc) {
            at(dr, dc)
        } else if inside(-dr, -dc) {
            at(-dr, -dc).map(|o| 2 * own - o)
        } else {
            None
        }
    };
    let mut end: Option<i64> = None;
    for dr in -1..=1i64 {
        for dc in -1..=1i64 {
            if dr == 0 && dc == 0 {
                continue;
            }
            let mut start = axis(dr, dc);
            if start.is_none() && !inside(dr, dc) && !inside(-dr, -dc) && dr != 0 && dc != 0 {
                start = axis(dr, 0).zip(axis(0, dc)).map(|(a, b)| a + b - own);
            }
            if let Some(s) = start {
                end = Some(end.map_or(s, |e: i64| e.max(s)));
            }
        }
    }
    end
}

/// Every pixel's window (None for a pixel without a return), pixels in parallel.
pub fn windows(cube: &Cube, footprint: &Footprint, noise: &Noise) -> Vec<Option<Window>> {
    let pulses: Vec<Option<Pulse>> = (0..cube.pixels())
        .into_par_iter()
        .map(|p| first_pulse(cube.histogram(p), &footprint.detector, noise))
        .collect();
    let starts: Vec<Option<usize>> = pulses.iter().map(|p| p.map(|p| p.start)).collect();
    (0..cube.pixels())
        .into_par_iter()
        .map(|p| {
            let own = pulses[p]?;
            let end = neighbour_end(&starts, cube.width, cube.height, p / cube.width, p % cube.width);
            Some(window(&own, end, footprint, cube.bins))
        })
        .collect()
}

/// Splits every pixel of a cube by its window (`windows`, [`windows`]), `direct(p, window,
/// windows)` giving the direct light of pixel p from its window and every pixel's windows,
/// pixels in parallel; a pixel without a return is zero direct.
fn split_windows(
    cube: &Cube,
    windows: &[Option<Window>],
    direct: impl Fn(usize, &Window, &[Option<Window>]) -> f64 + Sync,
) -> Vec<Split> {
    (0..cube.pixels())
        .into_par_iter()
        .map(|p| {
            let total = sum(cube.histogram(p));
            finish(windows[p].map_or(0.0, |w| direct(p, &w, windows)), total)
        })
        .collect()
}

/// The footprint window over a whole cube, the indirect light under each window a ramp, pixels
/// in parallel.
pub fn split_cube(cube: &Cube, footprint: &Footprint, noise: &Noise) -> Vec<Split> {
    let smooth_bins = footprint.detector.smooth_bins;
    let windows = windows(cube, footprint, noise);
    split_windows(cube, &windows, |p, w, _| window_direct(cube.histogram(p), w, smooth_bins))
}

/// The footprint window over a whole cube, the indirect light under each window estimated bin by
/// bin from the pixel's 8 neighbours at the same time (see the module docs), pixels in parallel.
pub fn split_cube_neighbours(cube: &Cube, footprint: &Footprint, noise: &Noise) -> Vec<Split> {
    split_neighbours_in(cube, footprint, &windows(cube, footprint, noise))
}

/// [`split_cube_neighbours`] by windows already found ([`windows`] of the same cube, footprint
/// and noise), for a caller that needs them too.
pub fn split_neighbours_in(cube: &Cube, footprint: &Footprint, windows: &[Option<Window>]) -> Vec<Split> {
    let smooth_bins = footprint.detector.smooth_bins;
    split_windows(cube, windows, |p, w, windows| neighbours_direct(cube, windows, p, w, smooth_bins))
}

/// Σ of pixel p's window bins less the indirect light under them, bin by bin the median of its
/// neighbours that are known there (behind their own windows, or dark before them), else the
/// ramp; each bin gives up at most what it holds.
fn neighbours_direct(cube: &Cube, windows: &[Option<Window>], p: usize, w: &Window, smooth_bins: usize) -> f64 {
    let hist = cube.histogram(p);
    let (row, col) = (p / cube.width, p % cube.width);
    let mut neighbours: Vec<(&[f32], Window)> = Vec::with_capacity(8);
    for r in row.saturating_sub(1)..(row + 2).min(cube.height) {
        for c in col.saturating_sub(1)..(col + 2).min(cube.width) {
            let q = r * cube.width + c;
            if let (true, Some(wq)) = (q != p, windows[q]) {
                neighbours.push((cube.histogram(q), wq));
            }
        }
    }
    let ramp = Ramp::behind(hist, w, smooth_bins);
    let mut direct = sum(&hist[w.first..=w.last]);
    let mut known: Vec<f64> = Vec::with_capacity(8);
    for (k, &v) in hist.iter().enumerate().take(w.last + 1).skip(w.start) {
        known.clear();
        for (h, q) in &neighbours {
            // Behind its window a neighbour holds only indirect light; before its window, none.
            if k > q.last {
                known.push(h[k].max(0.0) as f64);
            } else if k < q.first {
                known.push(0.0);
            }
        }
        let indirect = median(&mut known).unwrap_or_else(|| ramp.at(k));
        direct -= indirect.min(v.max(0.0) as f64);
    }
    direct
}

/// The median of `values` (the mean of the middle two for an even count), None when empty.
fn median(values: &mut [f64]) -> Option<f64> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(if n % 2 == 1 { values[n / 2] } else { 0.5 * (values[n / 2 - 1] + values[n / 2]) })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct histogram of a pixel whose footprint sees a plane with OPL (in bins)
    /// `t0 + a·u + b·v`, u, v ∈ [−½, ½] across the pixel, under uniform radiance: the
    /// distribution of a linear function over a square, i.e. the convolution of boxes of widths
    /// |a| and |b| (a trapezoid), integrated into bins. Computed by a 400 × 400 midpoint rule,
    /// which is exact to 1/400 of a bin in each crossing.
    fn plane_pixel(t0: f64, a: f64, b: f64, bins: usize) -> Vec<f64> {
        let n = 400;
        let mut h = vec![0.0; bins];
        for i in 0..n {
            for j in 0..n {
                let (u, v) = ((i as f64 + 0.5) / n as f64 - 0.5, (j as f64 + 0.5) / n as f64 - 0.5);
                let t = t0 + a * u + b * v;
                h[t.floor() as usize] += 1.0 / (n * n) as f64;
            }
        }
        h
    }

    /// A tilted plane seen by `rows × cols` pixels: OPL in bins at pixel (r, c) is
    /// `t0 + a·c + b·r` at its centre. Returns the cube and the exact direct of every pixel.
    fn tilted_plane(rows: usize, cols: usize, t0: f64, a: f64, b: f64, bins: usize) -> (Cube, Vec<Vec<f64>>) {
        let mut cube = Cube::zeros(rows, cols, bins);
        let mut direct = vec![];
        for r in 0..rows {
            for c in 0..cols {
                let h = plane_pixel(t0 + a * c as f64 + b * r as f64, a, b, bins);
                let p = r * cols + c;
                for (k, v) in h.iter().enumerate() {
                    cube.data[p * bins + k] = *v as f32;
                }
                direct.push(h);
            }
        }
        (cube, direct)
    }

    #[test]
    fn the_window_of_a_tilted_plane_spans_its_footprint_depth_range() {
        // OPL gradients of 6.3 and 2.6 bins a pixel: each direct pulse is a trapezoid 8.9 bins
        // long (|a| + |b|), starting at t0 − 4.45. The paper's window (the top and 5 after it)
        // cuts it; the footprint window holds all of it, so with no indirect light the direct
        // image is the whole histogram, less what the detector does not see: a leading bin under
        // 1e-3 of the top bin (the plateau, 1/6.3 of the pulse), at most 1.6e-4 of it.
        let (cube, direct) = tilted_plane(5, 5, 20.3, 6.3, 2.6, 120);
        let splits = split_cube(&cube, &Footprint::default(), &Noise::CLEAN);
        for (p, s) in splits.iter().enumerate() {
            let want: f64 = direct[p].iter().sum();
            assert!((s.direct - want).abs() < 1.6e-4 * want && s.indirect.abs() < 1.6e-4 * want, "pixel {p}: {s:?}");
        }
        // The centre pixel's window: starts at bin ⌊20.3 + 6.3·2 + 2.6·2 − 4.45⌋ = 33 and ends
        // at its latest neighbour's start, the (+1, +1) diagonal: ⌊38.1 + 8.9 − 4.45⌋ = 42,
        // plus the quantisation bin: 43, while the pulse's last bin is ⌊38.1 + 4.45⌋ = 42.
        let starts: Vec<Option<usize>> = (0..25)
            .map(|p| first_pulse(cube.histogram(p), &Detector::default(), &Noise::CLEAN).map(|q| q.start))
            .collect();
        assert_eq!(starts[12], Some(33));
        assert_eq!(neighbour_end(&starts, 5, 5, 2, 2), Some(42));
        // A corner pixel's missing neighbours are extrapolated: (0, 0) has (1, 1) at
        // ⌊20.3 + 8.9 − 4.45⌋ = 24, so the (−1, −1) one is 2·15 − 24 = 6 and the latest is 24.
        assert_eq!(starts[0], Some(15));
        assert_eq!(neighbour_end(&starts, 5, 5, 0, 0), Some(24));
        let paper = super::super::separation::split(
            &super::super::separation::Method::PAPER,
            cube.histogram(12),
            &Noise::CLEAN,
        );
        assert!(paper.indirect > 0.1, "the paper's window leaves direct light out: {paper:?}");
    }

    #[test]
    fn two_perpendicular_planes_the_second_bounce_is_indirect() {
        // A pixel at a concave edge between two perpendicular planes: its footprint sees plane A
        // (a trapezoid 4.5 bins long) and the light that bounced once more off plane B arrives
        // from the first arrival on, growing linearly (the path excess grows with the distance
        // from the edge): 0.001 per bin from the left edge of the first-arrival bin, through the
        // window and far behind it. The ramp model is exact for such light, so the split is exact.
        let bins = 120;
        let (mut cube, direct) = tilted_plane(3, 3, 30.0, 3.0, 1.5, bins);
        let mut exact_indirect = [0.0f64; 9];
        for (p, indirect) in exact_indirect.iter_mut().enumerate() {
            let start = first_pulse(cube.histogram(p), &Detector::default(), &Noise::CLEAN).unwrap().start;
            for k in start..bins {
                let v = 0.001 * (k as f64 + 0.5 - start as f64);
                cube.data[p * bins + k] += v as f32;
                *indirect += v;
            }
        }
        let splits = split_cube(&cube, &Footprint::default(), &Noise::CLEAN);
        for p in 0..9 {
            let d: f64 = direct[p].iter().sum();
            assert!((splits[p].direct - d).abs() < 1e-4, "pixel {p}: {:?} vs {d}", splits[p]);
            assert!((splits[p].indirect - exact_indirect[p]).abs() < 1e-4 * exact_indirect[p], "pixel {p}");
        }
    }

    #[test]
    fn a_ridge_inside_the_footprint_is_bounded_by_the_pulse_itself() {
        // A pixel whose depth peaks inside its footprint (a concave crease seen edge-on): a
        // symmetric 12-bin pulse from bin 50, while its neighbours all start at 50 too. The
        // neighbour bound alone (51) would cut the pulse; the pulse mirrored about its
        // half-maximum centre ends at 61.5, so bins 50–61 are counted.
        let bins = 100;
        let mut cube = Cube::zeros(3, 3, bins);
        for p in 0..9 {
            let h = &mut cube.data[p * bins..(p + 1) * bins];
            if p == 4 {
                for (i, v) in h[50..62].iter_mut().enumerate() {
                    *v = 1.0 - (i as f32 - 5.5).abs() / 6.0;
                }
            } else {
                h[50] = 1.0;
            }
        }
        let splits = split_cube(&cube, &Footprint::default(), &Noise::CLEAN);
        let total: f64 = cube.histogram(4).iter().map(|&v| v as f64).sum();
        assert!((splits[4].direct - total).abs() < 1e-6, "{:?}", splits[4]);
    }

    #[test]
    fn jitter_widens_the_window_by_three_sigma_at_both_ends() {
        // The pulse's own end, 46.2, is in bin 46 ([45.5, 46.5) in bin-centre coordinates).
        let own = Pulse { start: 40, top: 42, centre: 43.0, end: 46.2 };
        let w = window(&own, Some(44), &Footprint { jitter_bins: 1.2, ..Footprint::default() }, 200);
        // ⌈3 · 1.2⌉ = 4 bins: from 36 to max(46, 44 + 1) + 4 = 50.
        assert_eq!(w, Window { first: 36, start: 40, last: 50 });
        // Clipped to the histogram at both ends.
        let own = Pulse { start: 1, top: 1, centre: 1.0, end: 1.5 };
        let w = window(&own, Some(9), &Footprint { jitter_bins: 1.2, ..Footprint::default() }, 8);
        assert_eq!(w, Window { first: 0, start: 1, last: 7 });
    }

    #[test]
    fn pixels_without_a_return_are_zero_and_do_not_bound_their_neighbours() {
        let bins = 40;
        let mut cube = Cube::zeros(1, 3, bins);
        cube.data[10] = 2.0; // pixel 0, bin 10
        let splits = split_cube(&cube, &Footprint::default(), &Noise::CLEAN);
        assert_eq!(splits[0], Split { direct: 2.0, indirect: 0.0 });
        assert_eq!(splits[1], Split::default());
        let starts = [Some(10), None, Some(30)];
        // Pixel 0's only neighbour inside is pixel 1 (no return); the one left of it is
        // extrapolated from pixel 1, which has none either.
        assert_eq!(neighbour_end(&starts, 3, 1, 0, 0), None);
        assert_eq!(neighbour_end(&starts, 3, 1, 0, 2), None);
    }

    /// A 3×3 cube whose every pixel holds a 4-bin direct plateau of height 1 starting at
    /// `starts[p]` (bins `start..start + 4`, so that its neighbours bound each window at the
    /// latest start + 1) plus the same indirect light, in absolute time, `indirect[k]`, from
    /// each pixel's first arrival on (none before it: the triangle inequality).
    fn shared_indirect(starts: [usize; 9], indirect: &[f32]) -> (Cube, [f64; 9]) {
        let bins = indirect.len();
        let mut cube = Cube::zeros(3, 3, bins);
        let mut exact = [0.0; 9];
        for (p, &s) in starts.iter().enumerate() {
            let h = &mut cube.data[p * bins..(p + 1) * bins];
            for v in &mut h[s..s + 4] {
                *v = 1.0;
            }
            for k in s..bins {
                h[k] += indirect[k];
                exact[p] += indirect[k] as f64;
            }
        }
        (cube, exact)
    }

    #[test]
    fn a_crease_peak_under_the_window_is_taken_from_the_neighbours() {
        // At a concave crease the interreflected light arrives at the crease's own path length,
        // the end of the crease pixel's pulse, in every pixel near it: here a peak of 0.5 at bins
        // 24–25 on a tail of 0.1. The centre pixel's pulse starts at 20 and its window (to its
        // latest neighbour's start, 21, plus the pulse's own end) holds the peak; its neighbours
        // start at 16–21 and their windows end before bin 24 or on it. The ramp (zero at the first
        // arrival, 0.1 behind the window) takes the peak for direct light; the neighbours, which
        // hold it behind their own windows at the same bins, give it back.
        let mut indirect = vec![0.0f32; 60];
        indirect[24] = 0.5;
        indirect[25] = 0.5;
        for v in &mut indirect[26..] {
            *v = 0.1;
        }
        let (cube, exact) = shared_indirect([16, 17, 16, 17, 20, 17, 16, 21, 16], &indirect);
        let f = Footprint::default();
        let w = windows(&cube, &f, &Noise::CLEAN);
        assert_eq!(w[4], Some(Window { first: 20, start: 20, last: 25 }));
        let ramp = split_cube(&cube, &f, &Noise::CLEAN);
        let neighbours = split_cube_neighbours(&cube, &f, &Noise::CLEAN);
        // Bins 20–25 hold 4 direct + 1.0 indirect; the ramp from 0 at bin 20's left edge to 0.1
        // at 26.5 takes (0.5 + 1.5 + … + 5.5)/6.5 · 0.1 = 0.277 of it. The neighbours' windows end
        // at 21–23 (each is bounded by the centre's start, 20, plus one): their median at bins
        // 22–25 is exact (0 and then 0.5), bin 20 is known to be dark from pixel 7 (which starts at
        // 21), and only bin 21, inside every neighbour's window, falls back to the ramp.
        assert!((ramp[4].direct - (5.0 - 1.8 / 6.5)).abs() < 1e-6, "{:?}", ramp[4]);
        assert!((neighbours[4].direct - (4.0 - 0.15 / 6.5)).abs() < 1e-6, "{:?}", neighbours[4]);
        assert!((neighbours[4].indirect - (exact[4] + 0.15 / 6.5)).abs() < 1e-5, "{:?}", neighbours[4]);
    }

    #[test]
    fn light_that_starts_behind_the_window_is_not_taken_from_under_it() {
        // Indirect light that starts right behind a window (the interreflection of a crease next
        // to the pixel, arriving at the crease's path length) makes the ramp's level high and its
        // subtraction wrong; the neighbours, whose windows ended earlier, show nothing there.
        let mut indirect = vec![0.0f32; 60];
        for v in &mut indirect[26..] {
            *v = 0.4;
        }
        let (cube, _) = shared_indirect([16, 17, 16, 17, 21, 17, 16, 21, 16], &indirect);
        let f = Footprint::default();
        assert_eq!(windows(&cube, &f, &Noise::CLEAN)[4], Some(Window { first: 21, start: 21, last: 25 }));
        let ramp = split_cube(&cube, &f, &Noise::CLEAN);
        let neighbours = split_cube_neighbours(&cube, &f, &Noise::CLEAN);
        // The ramp rises to 0.4 at 26.5 from 21: (0.5 + 1.5 + 2.5 + 3.5)/5.5 · 0.4 = 0.58 taken
        // from the pulse (bin 25 holds nothing to give). The neighbours read 0 at bins 23–25;
        // bins 21–22 are inside all their windows and fall back to the ramp: (0.5 + 1.5)/5.5 · 0.4.
        assert!((ramp[4].direct - (4.0 - 3.2 / 5.5)).abs() < 1e-6, "{:?}", ramp[4]);
        assert!((neighbours[4].direct - (4.0 - 0.8 / 5.5)).abs() < 1e-6, "{:?}", neighbours[4]);
    }

    #[test]
    fn one_neighbour_s_noise_spike_does_not_leak_into_a_pixel() {
        // Monte Carlo noise puts sparse spikes into one pixel's indirect light; the median of the
        // eight neighbours ignores one of them, where a mean would spread it.
        let (mut cube, _) = shared_indirect([16; 9], &[0.0; 40]);
        cube.data[40 + 21] = 5.0; // pixel 1, bin 21: behind its window 16..=20
        let s = split_cube_neighbours(&cube, &Footprint::default(), &Noise::CLEAN);
        assert_eq!(s[4], Split { direct: 4.0, indirect: 0.0 });
    }

    #[test]
    fn without_known_neighbours_the_ramp_stands_in() {
        // Every pixel of a tilted plane with light growing from its first arrival: each window
        // bin is inside its neighbours' windows too, so nothing is known and the ramp, exact for
        // such light, is used throughout (`two_perpendicular_planes_the_second_bounce_is_indirect`).
        let bins = 120;
        let (mut cube, _) = tilted_plane(1, 1, 30.0, 3.0, 1.5, bins);
        let start = first_pulse(cube.histogram(0), &Detector::default(), &Noise::CLEAN).unwrap().start;
        for k in start..bins {
            cube.data[k] += (0.001 * (k as f64 + 0.5 - start as f64)) as f32;
        }
        let f = Footprint::default();
        assert_eq!(split_cube_neighbours(&cube, &f, &Noise::CLEAN), split_cube(&cube, &f, &Noise::CLEAN));
    }

    #[test]
    fn bands_with_a_two_row_halo_split_like_the_whole_cube() {
        // The neighbour estimate reads the neighbours' windows, which read their neighbours'
        // first arrivals: two rows of halo give every core pixel what the whole cube gives it.
        // First arrivals that are not linear in the pixel (here pseudo-random, 10–25) make a
        // band's extrapolated outer neighbours differ from the real ones, so one row would not.
        let bins = 80;
        let mut cube = Cube::zeros(9, 5, bins);
        for p in 0..45 {
            let start = 10 + (p * 7919) % 16;
            for (k, v) in cube.data[p * bins..(p + 1) * bins].iter_mut().enumerate() {
                *v = if (start..start + 4).contains(&k) { 1.0 } else { 0.01 * ((k * 31 + p) % 13) as f32 };
            }
        }
        let f = Footprint::default();
        let whole = split_cube_neighbours(&cube, &f, &Noise::CLEAN);
        let halo = NEIGHBOURS_SUPPORT_RADIUS;
        for band in [0..3usize, 3..6, 6..9] {
            let (r0, r1) = (band.start.saturating_sub(halo), (band.end + halo).min(9));
            let rows = cube.data[r0 * 5 * bins..r1 * 5 * bins].to_vec();
            let part = split_cube_neighbours(&Cube::from_data(r1 - r0, 5, bins, rows).unwrap(), &f, &Noise::CLEAN);
            let core = (band.start - r0) * 5..(band.end - r0) * 5;
            assert_eq!(part[core], whole[band.start * 5..band.end * 5], "rows {band:?}");
        }
    }
}

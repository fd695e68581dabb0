//! The Gaussian-mixture split of *Flying with Photons* (Malik et al., ECCV 2024; their
//! `misc/direct_separation.py`), as a baseline: fit a few Gaussians to a pixel's histogram, find
//! the direct return by correlating the fit with the instrument's pulse, and call direct the
//! components at or before it.
//!
//! The stage before is a checked [`super::cube::Cube`] histogram (see [`super::separation`]);
//! the stage after is the direct and indirect images. Time is in bins, bin k's centre at k.
//!
//! Per pixel, as they do it: (1) a `components`-Gaussian mixture is fitted by EM to the
//! histogram read as a sample of arrival times (bin k's value is its weight; they expand counts
//! into samples, which is the same likelihood); (2) the fit, evaluated per bin, is correlated
//! with the instrument pulse after both are made zero-mean and unit-norm, and the best lag is
//! the direct position; (3) components whose mean lies within `distance` of it, or before it,
//! are direct; (4) a pixel whose best correlation is below `min_correlation` has no direct
//! light. Direct is the selected components' share of the fit, times the histogram's total.
//!
//! What is ours, since the paper's parameters are for its captured data: the mixture is fitted
//! deterministically (means at the weighted quantiles, a fixed number of EM steps) so results do
//! not depend on threads or runs; the instrument pulse is a Gaussian of the SPAD's jitter σ
//! widened by a bin's own width (σ² + 1/12, Sheppard's correction), which also floors every
//! component's variance; `distance` is 3 of that σ (at least 2 bins), since their 30 bins is
//! about 3 pulse widths of their system.

use super::separation::{finish, sum, Split};

/// The Gaussian-mixture baseline's settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mixture {
    /// Gaussians in the mixture (theirs: 5).
    pub components: usize,
    /// The instrument's timing jitter σ in bins (0 for a clean render).
    pub jitter_bins: f64,
    /// Below this normalised correlation with the pulse a pixel has no direct light (theirs: 0.5).
    pub min_correlation: f64,
    /// At most this many EM iterations (fewer once no mean moves by 0.001 bin).
    pub iterations: usize,
}

impl Default for Mixture {
    fn default() -> Mixture {
        Mixture { components: 5, jitter_bins: 0.0, min_correlation: 0.5, iterations: 100 }
    }
}

impl Mixture {
    /// The instrument pulse's σ in bins: the jitter and a bin's own width.
    pub fn pulse_sigma(&self) -> f64 {
        (self.jitter_bins.max(0.0).powi(2) + 1.0 / 12.0).sqrt()
    }

    /// How close to the direct position (in bins) a component's mean must be to count as direct.
    pub fn distance(&self) -> f64 {
        (3.0 * self.pulse_sigma()).max(2.0)
    }
}

/// A fitted mixture: weights sum to 1, positions in bins.
#[derive(Clone, Debug, PartialEq)]
pub struct Fit {
    pub weights: Vec<f64>,
    pub means: Vec<f64>,
    pub sigmas: Vec<f64>,
}

fn gauss(x: f64, mean: f64, sigma: f64) -> f64 {
    let z = (x - mean) / sigma;
    (-0.5 * z * z).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt())
}

/// Fits the mixture to the histogram's positive bins by EM. None when the histogram holds no
/// positive value.
pub fn fit(hist: &[f32], mixture: &Mixture) -> Option<Fit> {
    let points: Vec<(f64, f64)> =
        hist.iter().enumerate().filter(|(_, &v)| v > 0.0).map(|(k, &v)| (k as f64, v as f64)).collect();
    let total: f64 = points.iter().map(|p| p.1).sum();
    if points.is_empty() || total.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !total.is_finite() {
        return None;
    }
    let n = mixture.components.max(1);
    let floor = mixture.pulse_sigma();
    // Means at the weighted quantiles (j + ½)/n, a common σ of the spread over n.
    let mut means = Vec::with_capacity(n);
    let mut acc = 0.0;
    let mut it = points.iter();
    let mut current = points[0].0;
    for j in 0..n {
        let target = (j as f64 + 0.5) / n as f64 * total;
        while acc < target {
            match it.next() {
                Some(&(x, w)) => {
                    acc += w;
                    current = x;
                }
                None => break,
            }
        }
        means.push(current);
    }
    let mean_all = points.iter().map(|(x, w)| x * w).sum::<f64>() / total;
    let var_all = points.iter().map(|(x, w)| w * (x - mean_all).powi(2)).sum::<f64>() / total;
    let mut sigmas = vec![(var_all.sqrt() / n as f64).max(floor); n];
    let mut weights = vec![1.0 / n as f64; n];
    let mut resp = vec![0.0; n];
    for _ in 0..mixture.iterations {
        let before = means.clone();
        let mut sw = vec![0.0; n];
        let mut sx = vec![0.0; n];
        let mut sxx = vec![0.0; n];
        for &(x, w) in &points {
            let mut norm = 0.0;
            for j in 0..n {
                resp[j] = weights[j] * gauss(x, means[j], sigmas[j]);
                norm += resp[j];
            }
            if norm.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                // Far from every component: give it to the nearest one.
                let j = (0..n).min_by(|&a, &b| (x - means[a]).abs().total_cmp(&(x - means[b]).abs())).unwrap_or(0);
                resp.iter_mut().for_each(|r| *r = 0.0);
                resp[j] = 1.0;
                norm = 1.0;
            }
            for j in 0..n {
                let r = w * resp[j] / norm;
                sw[j] += r;
                sx[j] += r * x;
                sxx[j] += r * x * x;
            }
        }
        for j in 0..n {
            if sw[j] <= 1e-12 * total {
                // An empty component keeps its place with no weight.
                weights[j] = 0.0;
                continue;
            }
            weights[j] = sw[j] / total;
            means[j] = sx[j] / sw[j];
            sigmas[j] = (sxx[j] / sw[j] - means[j] * means[j]).max(0.0).sqrt().max(floor);
        }
        // Converged when no mean moves by a thousandth of a bin.
        if before.iter().zip(&means).all(|(a, b)| (a - b).abs() < 1e-3) {
            break;
        }
    }
    Some(Fit { weights, means, sigmas })
}

/// The fit evaluated at every bin centre.
fn evaluate(fit: &Fit, bins: usize, select: impl Fn(usize) -> bool) -> Vec<f64> {
    (0..bins)
        .map(|k| {
            (0..fit.weights.len())
                .filter(|&j| select(j))
                .map(|j| fit.weights[j] * gauss(k as f64, fit.means[j], fit.sigmas[j]))
                .sum()
        })
        .collect()
}

/// The lag (bin) of the best zero-mean, unit-norm correlation of `signal` with a Gaussian pulse
/// of σ `sigma` centred on the lag ('same' alignment), and that correlation.
fn best_correlation(signal: &[f64], sigma: f64) -> (usize, f64) {
    let half = (4.0 * sigma).ceil().max(2.0) as i64;
    let mut pulse: Vec<f64> = (-half..=half).map(|d| gauss(d as f64, 0.0, sigma)).collect();
    let pm = pulse.iter().sum::<f64>() / pulse.len() as f64;
    pulse.iter_mut().for_each(|v| *v -= pm);
    let pn = pulse.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sm = signal.iter().sum::<f64>() / signal.len() as f64;
    let centred: Vec<f64> = signal.iter().map(|v| v - sm).collect();
    let sn = centred.iter().map(|v| v * v).sum::<f64>().sqrt();
    if sn.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
        || pn.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
    {
        return (0, 0.0);
    }
    let mut best = (0, f64::NEG_INFINITY);
    for k in 0..signal.len() as i64 {
        let mut c = 0.0;
        for (i, p) in pulse.iter().enumerate() {
            let at = k + i as i64 - half;
            if at >= 0 && (at as usize) < centred.len() {
                c += centred[at as usize] * p;
            }
        }
        let c = c / (sn * pn);
        if c > best.1 {
            best = (k as usize, c);
        }
    }
    best
}

/// Splits one histogram with the Gaussian-mixture baseline.
pub fn split_pixel(hist: &[f32], mixture: &Mixture) -> Split {
    let total = sum(hist);
    let Some(fit) = fit(hist, mixture) else { return finish(0.0, total) };
    let all = evaluate(&fit, hist.len(), |_| true);
    let (position, correlation) = best_correlation(&all, mixture.pulse_sigma());
    if correlation < mixture.min_correlation {
        return finish(0.0, total);
    }
    let position = position as f64;
    let direct_component = |j: usize| (fit.means[j] - position).abs() < mixture.distance() || fit.means[j] < position;
    let direct: f64 = evaluate(&fit, hist.len(), direct_component).iter().sum();
    let fitted: f64 = all.iter().sum();
    let share = if fitted > 0.0 { (direct / fitted).clamp(0.0, 1.0) } else { 0.0 };
    finish(share * total, total)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian_histogram(bins: usize, parts: &[(f64, f64, f64)]) -> Vec<f32> {
        (0..bins).map(|k| parts.iter().map(|&(w, m, s)| w * gauss(k as f64, m, s)).sum::<f64>() as f32).collect()
    }

    #[test]
    fn em_recovers_two_separated_gaussians() {
        // 0.7 of the light at bin 40 (σ 2) and 0.3 at bin 120 (σ 10): with two components, EM
        // finds both to a few hundredths of a bin and of a weight (the histogram samples each
        // Gaussian at bin centres, an error of O(1/12 bin²) in the variance).
        let h = gaussian_histogram(200, &[(0.7, 40.0, 2.0), (0.3, 120.0, 10.0)]);
        let f = fit(&h, &Mixture { components: 2, ..Mixture::default() }).unwrap();
        let (a, b) = if f.means[0] < f.means[1] { (0, 1) } else { (1, 0) };
        assert!((f.means[a] - 40.0).abs() < 0.05 && (f.means[b] - 120.0).abs() < 0.05, "{f:?}");
        assert!((f.weights[a] - 0.7).abs() < 0.01 && (f.sigmas[a] - 2.0).abs() < 0.05, "{f:?}");
        assert!((f.sigmas[b] - 10.0).abs() < 0.1, "{f:?}");
    }

    #[test]
    fn a_sharp_return_and_a_late_broad_one_split_into_direct_and_indirect() {
        // A jittered direct return (σ = 1.5 bins) and indirect light 40 bins later: the pulse
        // correlates best at the direct peak, the late component is past the distance, so the
        // direct share is its weight, 0.8, to a percent.
        let h = gaussian_histogram(160, &[(0.8, 30.0, 1.5), (0.2, 70.0, 8.0)]);
        let s = split_pixel(&h, &Mixture { jitter_bins: 1.5, ..Mixture::default() });
        let total: f64 = h.iter().map(|&v| v as f64).sum();
        assert!((s.direct / total - 0.8).abs() < 0.01, "{s:?}");
        assert!((s.direct + s.indirect - total).abs() < 1e-9);
    }

    #[test]
    fn empty_and_single_bin_histograms() {
        assert_eq!(split_pixel(&[0.0; 20], &Mixture::default()), Split::default());
        let mut h = vec![0.0f32; 20];
        h[7] = 3.0;
        let s = split_pixel(&h, &Mixture::default());
        assert!((s.direct - 3.0).abs() < 1e-9, "{s:?}");
    }
}

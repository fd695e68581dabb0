//! The SPAD sensor model: what a single-photon camera records from a clean transient render, and
//! Coates' correction of its pile-up.
//!
//! The stage before is a clean [`Cube`] (radiance a bin); the stage after is the same layout with
//! photon counts, which `separate` reads unchanged (it scales counts back with the
//! [`SensorRecord`] this module writes into render.json).
//!
//! The model, per pixel and bin k (expected counts over the whole acquisition):
//! 1. Photon budget: `λ_k = gain · (g ⊛ x)_k + dark`, where `gain` makes the mean over all views'
//!    pixels of the detected signal photons equal the budget `photons` (one exposure for the whole
//!    dataset, so views keep their relative brightness).
//! 2. Timing jitter: `g` is a Gaussian of σ = `jitter_ps`·1e-12·c metres of OPL (c = 299 792 458
//!    m/s, scene units metres), integrated over each bin. Displacing every photon of a Poisson
//!    process independently gives a Poisson process of the convolved rate, so convolving the rate
//!    and then drawing counts is exact. Photons pushed outside the time window are lost, as in a
//!    real TDC window; inside it, jitter preserves the count. A histogram costs the smaller of
//!    the direct sum and one real FFT pair ([`Jitter`]), so even a jitter as wide as the window
//!    costs O(bins log bins), not O(bins²).
//! 3. Dark counts: `dark = dark_rate · (bin_width_opl / c) · cycles` a bin, uniform in time.
//! 4. Counts: Poisson(λ_k) independently per bin — or, with pile-up, the first-photon histogram of
//!    a detector that registers at most one photon per laser cycle (dead time longer than the
//!    window): with `μ_k = λ_k / cycles` photons per cycle, bin k fires in a cycle with
//!    probability `(1 − e^{−μ_k}) · Π_{j<k} e^{−μ_j}`, so over `cycles` cycles
//!    `n_k ~ Binomial(cycles − Σ_{j<k} n_j, 1 − e^{−μ_k})` in turn.
//!
//! Coates' correction (Coates 1968, "The correction for photon 'pile-up' in the measurement of
//! radiative lifetimes"): `μ̂_k = −ln(1 − n_k / (cycles − Σ_{j<k} n_j))` is the maximum-likelihood
//! estimate of the per-cycle rate, so `cycles · μ̂_k` estimates λ_k without the pile-up bias.

use anyhow::{ensure, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cube::Cube;
use super::rng::Stream;
use super::SPEED_OF_LIGHT_M_PER_S;

/// What the sensor does; the command line's flags.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpadOptions {
    /// Mean detected signal photons per pixel (over all views' pixels), dark counts excluded.
    pub photons: f64,
    /// Gaussian timing jitter, standard deviation in picoseconds.
    pub jitter_ps: f64,
    /// Dark count rate per pixel, counts per second while the detector is gated on.
    pub dark_rate_hz: f64,
    /// Simulate pile-up (at most one detection per laser cycle).
    pub pile_up: bool,
    /// Laser repetition rate: the time window must fit in one period.
    pub rep_rate_hz: f64,
    /// Laser cycles in the acquisition (sets the dark counts and the pile-up flux per cycle).
    pub cycles: u64,
    pub seed: u64,
}

impl Default for SpadOptions {
    fn default() -> SpadOptions {
        SpadOptions {
            photons: 1000.0,
            jitter_ps: 0.0,
            dark_rate_hz: 0.0,
            pile_up: false,
            rep_rate_hz: 10e6,
            cycles: 100_000,
            seed: 0,
        }
    }
}

/// What `spad` records in render.json (`"spad": {...}`) so that `separate` can undo the scaling,
/// subtract the dark counts, apply Coates' correction and set noise-aware thresholds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorRecord {
    pub options: SpadOptions,
    /// Counts per unit of clean histogram value: counts = gain · radiance (+ noise).
    pub gain: f64,
    /// Expected dark counts a bin.
    pub dark_counts_per_bin: f64,
    /// The jitter's σ as OPL in scene units (metres).
    pub jitter_opl: f64,
    /// Acquisition time, cycles / rep_rate, in seconds.
    pub exposure_s: f64,
}

/// Checks the options against a render's time window and derives the record; `mean_pixel_total`
/// is the mean over all views' pixels of Σ_k x_k of the clean cubes.
pub fn sensor_record(
    options: &SpadOptions,
    bins: usize,
    bin_width_opl: f64,
    mean_pixel_total: f64,
) -> Result<SensorRecord> {
    let o = options;
    ensure!(o.photons.is_finite() && o.photons > 0.0, "--photons must be a positive number, got {}", o.photons);
    ensure!(o.jitter_ps.is_finite() && o.jitter_ps >= 0.0, "--jitter-ps must be ≥ 0, got {}", o.jitter_ps);
    ensure!(o.dark_rate_hz.is_finite() && o.dark_rate_hz >= 0.0, "--dark-rate must be ≥ 0, got {}", o.dark_rate_hz);
    ensure!(o.rep_rate_hz.is_finite() && o.rep_rate_hz > 0.0, "--rep-rate must be positive, got {}", o.rep_rate_hz);
    ensure!(o.cycles > 0, "--cycles must be at least 1");
    let bin_s = bin_width_opl / SPEED_OF_LIGHT_M_PER_S;
    let window_s = bins as f64 * bin_s;
    ensure!(
        window_s * o.rep_rate_hz <= 1.0,
        "the time window ({} bins × {bin_width_opl} OPL = {:.4} ns) is longer than one laser period at --rep-rate {} \
            Hz ({:.4} ns)",
        bins,
        window_s * 1e9,
        o.rep_rate_hz,
        1e9 / o.rep_rate_hz
    );
    ensure!(
        mean_pixel_total > 0.0 && mean_pixel_total.is_finite(),
        "the render is black (mean pixel total {mean_pixel_total}): there is no light to detect"
    );
    Ok(SensorRecord {
        options: *o,
        gain: o.photons / mean_pixel_total,
        dark_counts_per_bin: o.dark_rate_hz * bin_s * o.cycles as f64,
        jitter_opl: o.jitter_ps * 1e-12 * SPEED_OF_LIGHT_M_PER_S,
        exposure_s: o.cycles as f64 / o.rep_rate_hz,
    })
}

/// The jitter kernel over bin offsets −r..=r (r = ⌈5σ⌉ bins), each weight the Gaussian mass of
/// one bin width around that offset, normalised to sum to 1. `[1]` for σ = 0.
///
/// Offsets of `bins` or more move every photon out of a window of `bins` bins, so the kernel
/// stops at r = `bins` (a jitter of 10^12 ps asked for terabytes of weights); it is then
/// normalised by the mass of the whole −⌈5σ⌉..=⌈5σ⌉ kernel, erf((⌈5σ⌉ + ½)/(σ√2)), so the
/// photons it drops are lost from the window exactly as the untruncated kernel loses them.
pub fn jitter_kernel(sigma_bins: f64, bins: usize) -> Vec<f64> {
    if sigma_bins.is_nan() || sigma_bins <= 0.0 {
        return vec![1.0];
    }
    let full = (5.0 * sigma_bins).ceil();
    let r = full.min(bins as f64) as i64;
    let s = sigma_bins * std::f64::consts::SQRT_2;
    let cdf = |x: f64| 0.5 * (1.0 + libm::erf(x / s));
    let weights: Vec<f64> = (-r..=r).map(|j| cdf(j as f64 + 0.5) - cdf(j as f64 - 0.5)).collect();
    let total: f64 = if (r as f64) < full { libm::erf((full + 0.5) / s) } else { weights.iter().sum() };
    weights.into_iter().map(|w| w / total).collect()
}

/// `values` convolved with `kernel` (centred), keeping the window: mass beyond either end is lost.
/// Costs (non-zero values) × (kernel length); [`Jitter`] picks this or the spectral product.
pub fn convolve(values: &[f32], kernel: &[f64]) -> Vec<f64> {
    let r = (kernel.len() / 2) as i64;
    let n = values.len() as i64;
    let mut out = vec![0.0f64; values.len()];
    for (k, &v) in values.iter().enumerate() {
        if v == 0.0 {
            continue;
        }
        for (j, &w) in kernel.iter().enumerate() {
            let to = k as i64 + j as i64 - r;
            if (0..n).contains(&to) {
                out[to as usize] += v as f64 * w;
            }
        }
    }
    out
}

/// One sensor's jitter on histograms of one length, prepared once per view: the kernel and, when
/// the kernel is long enough for it to pay, the kernel's spectrum.
///
/// Direct convolution costs (non-zero bins) × (2r + 1) a histogram; a jitter as wide as the window
/// (r is capped at `bins`) makes that bins² (10^12 multiply-adds a view at 1000 bins and 256²
/// pixels). The product of spectra costs about N log N with N ≥ bins + 2r a power of two, whatever
/// the kernel. Each histogram takes whichever costs less, so the short kernels of real detectors
/// (a few bins) keep the exact direct sum, and nothing is slower than the smaller of the two.
pub struct Jitter {
    kernel: Vec<f64>,
    bins: usize,
    spectral: Option<Spectral>,
}

/// The kernel's spectrum at the padded length `n`, with the plans that use it.
struct Spectral {
    n: usize,
    forward: std::sync::Arc<dyn realfft::RealToComplex<f64>>,
    inverse: std::sync::Arc<dyn realfft::ComplexToReal<f64>>,
    spectrum: Vec<realfft::num_complex::Complex<f64>>,
}

/// Multiply-adds a transform of length n is counted as, against the direct sum's one a tap: two
/// real transforms and a spectral product with allocation, measured at about 4 n log2 n.
fn spectral_cost(n: usize) -> usize {
    4 * n * (n.trailing_zeros() as usize).max(1)
}

impl Jitter {
    /// The jitter of σ = `sigma_bins` bins on histograms of `bins` bins (see [`jitter_kernel`]).
    pub fn new(sigma_bins: f64, bins: usize) -> Jitter {
        let kernel = jitter_kernel(sigma_bins, bins);
        let n = (bins + kernel.len()).next_power_of_two();
        // Build the spectrum only if a full histogram would take it: otherwise no pixel ever will.
        let spectral = (bins * kernel.len() > spectral_cost(n)).then(|| {
            let mut planner = realfft::RealFftPlanner::<f64>::new();
            let (forward, inverse) = (planner.plan_fft_forward(n), planner.plan_fft_inverse(n));
            let mut padded = vec![0.0f64; n];
            padded[..kernel.len()].copy_from_slice(&kernel);
            let mut spectrum = forward.make_output_vec();
            forward.process(&mut padded, &mut spectrum).expect("buffer lengths come from the plan");
            Spectral { n, forward, inverse, spectrum }
        });
        Jitter { kernel, bins, spectral }
    }

    /// Whether a histogram with every bin non-zero goes through the spectrum.
    pub fn is_spectral(&self) -> bool {
        self.spectral.is_some()
    }

    /// `hist` (of the `bins` this jitter was made for) convolved with the kernel, as [`convolve`].
    pub fn apply(&self, hist: &[f32]) -> Vec<f64> {
        debug_assert_eq!(hist.len(), self.bins);
        let nonzero = hist.iter().filter(|&&v| v != 0.0).count();
        match &self.spectral {
            Some(s) if nonzero * self.kernel.len() > spectral_cost(s.n) => s.apply(hist, self.kernel.len() / 2),
            _ => convolve(hist, &self.kernel),
        }
    }
}

impl Spectral {
    fn apply(&self, hist: &[f32], r: usize) -> Vec<f64> {
        let mut padded = vec![0.0f64; self.n];
        for (p, &v) in padded.iter_mut().zip(hist) {
            *p = v as f64;
        }
        let mut spectrum = self.forward.make_output_vec();
        self.forward.process(&mut padded, &mut spectrum).expect("buffer lengths come from the plan");
        for (a, b) in spectrum.iter_mut().zip(&self.spectrum) {
            *a *= *b;
        }
        // The inverse of a real signal's spectrum: the imaginary parts of the ends are zero up to
        // rounding, which realfft would reject, so they are zeroed as they are in exact arithmetic.
        spectrum[0].im = 0.0;
        if let Some(last) = spectrum.last_mut() {
            last.im = 0.0;
        }
        self.inverse.process(&mut spectrum, &mut padded).expect("buffer lengths come from the plan");
        // Linear convolution sits in the first bins + 2r of the circular one (n is at least that);
        // the window keeps bins r.. r + bins. Rounding leaves about 1e-16 of the total where the
        // exact result is zero: those are zeroed, so empty bins stay empty as in the direct sum.
        let scale = 1.0 / self.n as f64;
        let floor = 1e-13 * hist.iter().map(|&v| v.abs() as f64).sum::<f64>();
        padded[r..r + hist.len()].iter().map(|&x| if x * scale > floor { x * scale } else { 0.0 }).collect()
    }
}

/// The expected counts a bin of one clean histogram (steps 1–3 of the model).
pub fn expected_counts(hist: &[f32], record: &SensorRecord, bin_width_opl: f64) -> Vec<f64> {
    expected_counts_with(hist, record, &Jitter::new(record.jitter_opl / bin_width_opl, hist.len()))
}

/// [`expected_counts`] with the jitter prepared once for many histograms.
pub fn expected_counts_with(hist: &[f32], record: &SensorRecord, jitter: &Jitter) -> Vec<f64> {
    jitter.apply(hist).into_iter().map(|x| record.gain * x + record.dark_counts_per_bin).collect()
}

/// Draws one pixel's recorded histogram from its expected counts.
pub fn draw_counts(expected: &[f64], options: &SpadOptions, stream: &mut Stream) -> Vec<f32> {
    if !options.pile_up {
        return expected.iter().map(|&l| stream.poisson(l) as f32).collect();
    }
    let cycles = options.cycles as f64;
    let mut remaining = options.cycles;
    expected
        .iter()
        .map(|&l| {
            // -expm1(-μ) = 1 − e^{−μ}, accurate for the tiny per-cycle rates of most bins.
            let fire = -(-(l / cycles)).exp_m1();
            let n = stream.binomial(remaining, fire);
            remaining -= n;
            n as f32
        })
        .collect()
}

/// Simulates the sensor on a whole view: pixel p draws from stream (seed, view, p), so the result
/// does not depend on threads. Fails on a negative value (a rate cannot be negative).
pub fn simulate(clean: &Cube, record: &SensorRecord, bin_width_opl: f64, view: u64) -> Result<Cube> {
    simulate_rows(clean, 0, record, bin_width_opl, view)
}

/// [`simulate`] on a band of full-width rows whose first row is image row `row0`: pixel p of the
/// band is pixel `row0 · width + p` of the view and draws from that pixel's stream, so a view
/// simulated band by band equals the view simulated whole.
pub fn simulate_rows(clean: &Cube, row0: usize, record: &SensorRecord, bin_width_opl: f64, view: u64) -> Result<Cube> {
    check_non_negative_from(clean, row0)?;
    let first_pixel = row0 * clean.width;
    let jitter = Jitter::new(record.jitter_opl / bin_width_opl, clean.bins);
    let data: Vec<f32> = (0..clean.pixels())
        .into_par_iter()
        .flat_map_iter(|p| {
            let expected = expected_counts_with(clean.histogram(p), record, &jitter);
            let mut stream = Stream::new(record.options.seed, view, (first_pixel + p) as u64);
            draw_counts(&expected, &record.options, &mut stream)
        })
        .collect();
    Cube::from_data(clean.height, clean.width, clean.bins, data)
}

/// Fails on the first negative value, naming its pixel and bin: a rate cannot be negative.
pub fn check_non_negative(clean: &Cube) -> Result<()> {
    check_non_negative_from(clean, 0)
}

/// [`check_non_negative`] on a band whose first row is image row `row0` (named in the error).
pub fn check_non_negative_from(clean: &Cube, row0: usize) -> Result<()> {
    if let Some(at) = clean.data.iter().position(|&v| v < 0.0) {
        let (p, k) = (at / clean.bins, at % clean.bins);
        anyhow::bail!(
            "pixel (row {}, col {}) bin {k} is negative ({}): a SPAD needs non-negative radiance",
            row0 + p / clean.width,
            p % clean.width,
            clean.data[at]
        );
    }
    Ok(())
}

/// Coates' estimate of the pile-up-free expected counts a bin from a first-photon histogram of
/// `cycles` cycles. A bin that fired in every remaining cycle has no finite estimate; it is given
/// μ̂ = ln(remaining + 1), the estimate had one of those cycles not fired, so the result is finite.
pub fn coates(counts: &[f32], cycles: u64) -> Vec<f64> {
    let mut remaining = cycles as f64;
    counts
        .iter()
        .map(|&n| {
            let n = n.max(0.0) as f64;
            let rate = if remaining <= 0.0 {
                0.0
            } else if n >= remaining {
                (remaining + 1.0).ln()
            } else {
                -(-n / remaining).ln_1p()
            };
            remaining -= n;
            rate * cycles as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(options: SpadOptions, mean_total: f64) -> SensorRecord {
        sensor_record(&options, 300, 0.03, mean_total).unwrap()
    }

    #[test]
    fn units_convert_with_c() {
        // 100 ps of jitter is 100e-12 s · 299 792 458 m/s = 0.029979 m of OPL; 1 kHz of dark counts
        // over a 0.03 m bin (1.0007e-10 s) and 1e5 cycles is 1e3 · 1.0007e-10 · 1e5 = 1.0007e-2.
        let r = record(SpadOptions { jitter_ps: 100.0, dark_rate_hz: 1e3, ..Default::default() }, 2.0);
        assert!((r.jitter_opl - 0.029_979_245_8).abs() < 1e-12);
        assert!((r.dark_counts_per_bin - 1e3 * 0.03 / SPEED_OF_LIGHT_M_PER_S * 1e5).abs() < 1e-15);
        assert!((r.gain - 500.0).abs() < 1e-12);
        assert!((r.exposure_s - 0.01).abs() < 1e-15);
    }

    #[test]
    fn bad_options_are_refused() {
        for (o, want) in [
            (SpadOptions { photons: 0.0, ..Default::default() }, "--photons"),
            (SpadOptions { photons: f64::NAN, ..Default::default() }, "--photons"),
            (SpadOptions { jitter_ps: -1.0, ..Default::default() }, "--jitter-ps"),
            (SpadOptions { cycles: 0, ..Default::default() }, "--cycles"),
            // 300 bins of 0.03 m are 30 ns: a 100 MHz laser's 10 ns period is too short.
            (SpadOptions { rep_rate_hz: 100e6, ..Default::default() }, "longer than one laser period"),
        ] {
            let err = sensor_record(&o, 300, 0.03, 1.0).unwrap_err().to_string();
            assert!(err.contains(want), "{err}");
        }
        assert!(sensor_record(&SpadOptions::default(), 300, 0.03, 0.0).unwrap_err().to_string().contains("black"));
    }

    #[test]
    fn jitter_far_wider_than_the_window_is_capped_and_loses_its_share() {
        // 10^12 ps of jitter on 0.03 m bins is σ ≈ 10^10 bins: the kernel stops at the window's
        // 300 bins instead of asking for 10^11 weights.
        let r = record(SpadOptions { jitter_ps: 1e12, ..Default::default() }, 1.0);
        let sigma = r.jitter_opl / 0.03;
        let kernel = jitter_kernel(sigma, 300);
        assert_eq!(kernel.len(), 601);
        // A spike keeps the mass of ±300 bins of a Gaussian of σ bins: about 601 / (σ √(2π)).
        let mut h = vec![0.0f32; 300];
        h[150] = 1.0;
        let kept: f64 = convolve(&h, &kernel).iter().sum();
        let want = 300.0 / (sigma * (2.0 * std::f64::consts::PI).sqrt());
        assert!((kept - want).abs() < 1e-3 * want, "kept {kept}, want {want}");
        // A kernel that fits is the untruncated one, bit for bit.
        assert_eq!(jitter_kernel(4.0, 300), jitter_kernel(4.0, 1 << 20));
    }

    #[test]
    fn a_wide_jitter_goes_through_the_spectrum_and_equals_the_direct_sum() {
        // Histograms with a peak, a tail, isolated spikes and exact zeros, for kernels from a
        // few bins to wider than the window (σ = 10^4 bins is capped at the window's 1000 bins).
        let mut rng = Stream::new(7, 0, 0);
        let bins = 1000;
        let hist: Vec<f32> = (0..bins)
            .map(|k| match k {
                0..=99 => 0.0,
                100..=399 => (1e3 * (-((k as f64 - 120.0) / 6.0).powi(2)).exp() + 2.0 * rng.uniform()) as f32,
                _ if k % 97 == 0 => 50.0,
                _ => 0.0,
            })
            .collect();
        for sigma in [0.5, 3.0, 40.0, 300.0, 1e4] {
            let jitter = Jitter::new(sigma, bins);
            let direct = convolve(&hist, &jitter_kernel(sigma, bins));
            let fast = jitter.apply(&hist);
            // Short kernels stay on the direct sum, bit for bit.
            if sigma <= 3.0 {
                assert_eq!(fast, direct, "σ={sigma}");
                continue;
            }
            assert!(jitter.is_spectral(), "σ={sigma}: a {}-tap kernel should use the spectrum", 2 * bins + 1);
            // Double-precision FFTs of length 4096 round to about 1e-15 of the total; 1e-11 of the
            // largest bin leaves margin and is far below one photon of any budget.
            let peak = direct.iter().fold(0.0f64, |m, &x| m.max(x));
            for (k, (a, b)) in fast.iter().zip(&direct).enumerate() {
                assert!((a - b).abs() <= 1e-11 * peak, "σ={sigma} bin {k}: {a} vs {b}");
                assert!(*a >= 0.0, "σ={sigma} bin {k}: a rate cannot be negative");
            }
        }
        // An empty histogram stays empty on either path.
        assert!(Jitter::new(1e4, bins).apply(&vec![0.0; bins]).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn jitter_preserves_the_total_inside_the_window_and_spreads_as_sigma() {
        // Both spikes sit more than 5σ (63 bins at σ = 12.5) from the window's ends.
        let mut h = vec![0.0f32; 400];
        h[200] = 1000.0;
        h[140] = 5.0;
        for sigma in [0.3, 1.0, 4.0, 12.5] {
            let out = convolve(&h, &jitter_kernel(sigma, h.len()));
            let total: f64 = out.iter().sum();
            // The kernel is normalised, so only float rounding (≪ 1e-9 relative) differs.
            assert!((total - 1005.0).abs() < 1e-9, "σ={sigma}: total {total}");
            // For σ ≥ 1 bin the variance of the spread spike is σ² + 1/12 (Sheppard's correction
            // for integrating over a bin width) to within the truncation at 5σ; below a bin the
            // discretisation dominates and no such closed form holds.
            let near: Vec<(f64, f64)> = (175..226).map(|k| (k as f64 - 200.0, out[k])).collect();
            if (1.0..=4.0).contains(&sigma) {
                let mass: f64 = near.iter().map(|p| p.1).sum();
                let var = near.iter().map(|(x, w)| x * x * w).sum::<f64>() / mass;
                assert!(
                    (var - (sigma * sigma + 1.0 / 12.0)).abs() < 0.02 * (sigma * sigma) + 0.01,
                    "σ={sigma}: var {var}"
                );
            }
        }
        assert_eq!(jitter_kernel(0.0, 400), vec![1.0]);
    }

    #[test]
    fn coates_inverts_the_expected_pile_up_histogram() {
        // Feed Coates the *expected* first-photon histogram; it must return λ exactly.
        let cycles = 10_000u64;
        let lambda: Vec<f64> = (0..50).map(|k| 2000.0 * (-((k as f64 - 10.0) / 4.0).powi(2)).exp() + 5.0).collect();
        let mut survive = 1.0;
        let expected: Vec<f32> = lambda
            .iter()
            .map(|&l| {
                let fire = 1.0 - (-l / cycles as f64).exp();
                let n = cycles as f64 * survive * fire;
                survive *= 1.0 - fire;
                n as f32
            })
            .collect();
        let back = coates(&expected, cycles);
        for (k, (b, l)) in back.iter().zip(&lambda).enumerate() {
            // f32 storage of counts up to ~2000 carries ~1e-4 relative rounding.
            assert!((b - l).abs() < 1e-3 * l.max(1.0), "bin {k}: {b} vs {l}");
        }
        // Saturated and exhausted bins stay finite.
        let sat = coates(&[10.0, 0.0, 3.0], 10);
        assert!(sat.iter().all(|v| v.is_finite()), "{sat:?}");
    }

    /// A small cube: pixel p holds a pulse of height 1 + p at bin 10 + 3p, 4 bins wide, on a faint
    /// tail of 0.01 a bin, so bins span three orders of magnitude.
    fn pulses(height: usize, width: usize, bins: usize) -> Cube {
        let mut cube = Cube::zeros(height, width, bins);
        for p in 0..height * width {
            let h = &mut cube.data[p * bins..(p + 1) * bins];
            for (k, v) in h.iter_mut().enumerate() {
                *v = if (10 + 3 * p..14 + 3 * p).contains(&k) { 1.0 + p as f32 } else { 0.01 };
            }
        }
        cube
    }

    fn mean_total(cube: &Cube) -> f64 {
        cube.data.iter().map(|&v| v as f64).sum::<f64>() / cube.pixels() as f64
    }

    #[test]
    fn the_mean_over_seeds_is_the_clean_histogram_scaled_to_the_budget() {
        let clean = pulses(2, 3, 40);
        let options = SpadOptions { photons: 300.0, ..Default::default() };
        let mut rec = sensor_record(&options, 40, 0.03, mean_total(&clean)).unwrap();
        let seeds = 400;
        let mut sum = vec![0.0f64; clean.data.len()];
        for seed in 0..seeds {
            rec.options.seed = seed;
            let noisy = simulate(&clean, &rec, 0.03, 0).unwrap();
            for (s, v) in sum.iter_mut().zip(&noisy.data) {
                *s += *v as f64;
            }
        }
        for (i, (s, x)) in sum.iter().zip(&clean.data).enumerate() {
            let lambda = rec.gain * *x as f64;
            let mean = s / seeds as f64;
            // The mean of 400 Poisson draws has standard error sqrt(λ/400); 5 of them keep the
            // chance that any of the 240 bins fails a correct sampler below 1e-4, while a wrong
            // gain or a sampler bias of a few percent fails the pulse bins (λ ≈ 20–100) at once.
            assert!(
                (mean - lambda).abs() < 5.0 * (lambda / seeds as f64).sqrt() + 1e-9,
                "value {i}: {mean} vs {lambda}"
            );
        }
        // The budget: the expected signal photons a pixel average to `photons` exactly.
        let expected: f64 = clean.data.iter().map(|&x| rec.gain * x as f64).sum::<f64>() / clean.pixels() as f64;
        assert!((expected - 300.0).abs() < 1e-9);
    }

    #[test]
    fn jitter_preserves_total_counts_and_dark_counts_add_uniformly() {
        let clean = pulses(1, 4, 120);
        let base = SpadOptions { photons: 2000.0, ..Default::default() };
        let jittered = SpadOptions { jitter_ps: 200.0, dark_rate_hz: 5e4, ..base };
        let bw = 0.03;
        let r0 = sensor_record(&base, 120, bw, mean_total(&clean)).unwrap();
        let r1 = sensor_record(&jittered, 120, bw, mean_total(&clean)).unwrap();
        // 200 ps = 0.05996 m = 2 bins of σ: the pulses (bins 10–25) stay > 5σ from the ends.
        let seeds = 200;
        let (mut t0, mut t1) = (0.0, 0.0);
        for seed in 0..seeds {
            let (mut a, mut b) = (r0, r1);
            a.options.seed = seed;
            b.options.seed = seed;
            t0 += simulate(&clean, &a, bw, 1).unwrap().data.iter().map(|&v| v as f64).sum::<f64>();
            t1 += simulate(&clean, &b, bw, 1).unwrap().data.iter().map(|&v| v as f64).sum::<f64>();
        }
        let (t0, t1) = (t0 / seeds as f64, t1 / seeds as f64);
        let signal = 2000.0 * 4.0;
        let dark = r1.dark_counts_per_bin * 120.0 * 4.0;
        // Totals are Poisson with means 8000 and 8000 + dark: standard error of the mean of 200
        // is sqrt(8000/200) ≈ 6.3 counts; 5 of them.
        assert!((t0 - signal).abs() < 5.0 * (signal / seeds as f64).sqrt(), "no jitter: {t0}");
        assert!(
            (t1 - signal - dark).abs() < 5.0 * ((signal + dark) / seeds as f64).sqrt(),
            "jitter: {t1} (dark {dark})"
        );
        // And the jitter really moved photons: the expected histogram is spread.
        let e0 = expected_counts(clean.histogram(0), &r0, bw);
        let e1 = expected_counts(clean.histogram(0), &r1, bw);
        assert!(e1[12] < 0.9 * e0[12] && e1[8] > 10.0 * e0[8], "{} {} / {} {}", e0[12], e1[12], e0[8], e1[8]);
    }

    #[test]
    fn coates_removes_the_pile_up_bias_in_expectation() {
        // One pixel, 2.0 photons a cycle in a pulse at bins 5–9 plus 0.02 a cycle in each
        // later bin: heavy pile-up (the later bins see only the cycles the pulse left, e^{-2} ≈ 14%).
        let cycles = 1000u64;
        let lambda: Vec<f64> = (0..30).map(|k| if (5..10).contains(&k) { 400.0 } else { 20.0 }).collect();
        let options = SpadOptions { pile_up: true, cycles, ..Default::default() };
        let seeds = 500;
        let (mut raw, mut corr) = (vec![vec![]; 30], vec![vec![]; 30]);
        for seed in 0..seeds {
            let mut stream = Stream::new(seed, 0, 0);
            let counts = draw_counts(&lambda, &options, &mut stream);
            for (k, (c, e)) in counts.iter().zip(coates(&counts, cycles)).enumerate() {
                raw[k].push(*c as f64);
                corr[k].push(e);
            }
        }
        let stats = |xs: &[f64]| {
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64;
            (m, (v / xs.len() as f64).sqrt())
        };
        for k in 0..30 {
            let (rm, rse) = stats(&raw[k]);
            let (cm, cse) = stats(&corr[k]);
            // Coates is the maximum-likelihood estimate: unbiased up to O(1/remaining cycles),
            // ≤ 1% here, plus 5 standard errors of the mean of 500 corrected histograms.
            assert!((cm - lambda[k]).abs() < 5.0 * cse + 0.01 * lambda[k], "bin {k}: Coates {cm} vs {}", lambda[k]);
            if k >= 10 {
                // Behind the pulse only e^{-2} ≈ 14% of the cycles (fewer further on) are left to
                // register anything, so the raw histogram is biased by far more than its noise.
                assert!(lambda[k] - rm > 20.0 * rse, "bin {k}: raw {rm} vs {} (se {rse})", lambda[k]);
            }
        }
    }

    #[test]
    fn stiff_cubes_simulate_without_surprises() {
        // One bin, 4096 bins, all-equal bins, one huge outlier, and a near-zero budget.
        let one = Cube::from_data(2, 2, 1, vec![1.0, 2.0, 0.0, 3.0]).unwrap();
        let flat = Cube::from_data(1, 2, 4096, vec![0.25; 2 * 4096]).unwrap();
        let mut outlier = Cube::from_data(1, 3, 64, vec![1e-3; 3 * 64]).unwrap();
        outlier.data[70] = 1e30;
        for (name, cube, photons) in [
            ("one bin", &one, 100.0),
            ("4096 bins", &flat, 5000.0),
            ("outlier", &outlier, 1e4),
            ("near zero", &flat, 1e-6),
        ] {
            for pile_up in [false, true] {
                let o = SpadOptions {
                    photons,
                    pile_up,
                    jitter_ps: 50.0,
                    dark_rate_hz: 100.0,
                    cycles: 10_000,
                    rep_rate_hz: 1e3,
                    ..Default::default()
                };
                let rec = sensor_record(&o, cube.bins, 0.03, mean_total(cube)).unwrap();
                let noisy = simulate(cube, &rec, 0.03, 0).unwrap();
                assert!(noisy.data.iter().all(|v| v.is_finite() && *v >= 0.0), "{name}");
                let total: f64 = noisy.data.iter().map(|&v| v as f64).sum();
                if pile_up {
                    assert!(total <= (cube.pixels() as u64 * o.cycles) as f64, "{name}: at most one count a cycle");
                } else if photons <= 1e-6 {
                    // Expected signal is 2e-6 photons in total; dark counts 100 Hz × 0.1 ns × 1e4
                    // cycles × 8192 bins ≈ 0.8: a handful of counts at most.
                    assert!(total < 20.0, "{name}: {total}");
                }
                let back = coates(noisy.histogram(0), o.cycles);
                assert!(back.iter().all(|v| v.is_finite()), "{name}: Coates");
            }
        }
        // The outlier takes the whole budget: its bin gets ~3e4 counts (the mean pixel total is
        // dominated by it), the rest nearly nothing.
        let rec =
            sensor_record(&SpadOptions { photons: 1e4, ..Default::default() }, 64, 0.03, mean_total(&outlier)).unwrap();
        let noisy = simulate(&outlier, &rec, 0.03, 0).unwrap();
        assert!((noisy.data[70] - 3e4).abs() < 5.0 * 3e4f32.sqrt(), "{}", noisy.data[70]);
    }

    #[test]
    fn negative_radiance_is_refused_with_its_pixel() {
        let mut cube = Cube::zeros(2, 3, 4);
        // Pixel (row 1, col 2) of a 3-wide image is pixel 3 + 2; its bin 1.
        cube.data[(3 + 2) * 4 + 1] = -0.5;
        let err = check_non_negative(&cube).unwrap_err().to_string();
        assert!(err.contains("row 1, col 2") && err.contains("bin 1"), "{err}");
    }
}

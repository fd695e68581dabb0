//! Image metrics as NeRF papers report them (DESIGN.md, "Images").
//!
//! - PSNR: both images clipped to [0, 1] (the caller has already divided by the dataset's white
//!   level), `10 · log10(1 / MSE)` over all pixels and channels.
//! - SSIM: Wang et al. 2004, "Image quality assessment: from error visibility to structural
//!   similarity", as mip-NeRF's `compute_ssim` computes it: an 11-tap Gaussian window with
//!   σ = 1.5 applied separably with no padding ("valid"), K1 = 0.01, K2 = 0.03, data range 1,
//!   population (not sample) covariances, the SSIM map averaged over pixels per channel and the
//!   channels averaged. Matches scikit-image's `structural_similarity(gaussian_weights=True,
//!   sigma=1.5, use_sample_covariance=False, data_range=1)`, checked against
//!   `fixtures/metrics/ssim_psnr_golden.json`.
//!
//! Both work in f64: 100×100 images sum 10^4 values per channel and the golden file asks 1e-6.

use crate::io::Image;

/// PSNR in dB of `a` against `b` (same shape), both clipped to [0, 1]. Identical images give
/// `f64::INFINITY`.
pub fn psnr(a: &Image, b: &Image) -> f64 {
    assert_same_shape(a, b);
    let mse = mse_clipped(&a.data, &b.data);
    -10.0 * mse.log10()
}

/// Mean squared error of two equally long slices, each value clipped to [0, 1] first.
pub fn mse_clipped(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    if a.is_empty() {
        return 0.0;
    }
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = clip01(x) - clip01(y);
            d * d
        })
        .sum();
    sum / a.len() as f64
}

/// PSNR in dB from an MSE on [0, 1] data.
pub fn psnr_from_mse(mse: f64) -> f64 {
    -10.0 * mse.log10()
}

/// SSIM of `a` against `b` (same shape), both clipped to [0, 1], averaged over channels.
/// Images smaller than the 11×11 window in either side have no valid SSIM position; for them
/// the window is shrunk to the image (an odd size) so that tiny test images still get a score.
pub fn ssim(a: &Image, b: &Image) -> f64 {
    let per_channel = ssim_per_channel(a, b);
    per_channel.iter().sum::<f64>() / per_channel.len() as f64
}

/// SSIM of each channel (see [`ssim`]).
pub fn ssim_per_channel(a: &Image, b: &Image) -> Vec<f64> {
    assert_same_shape(a, b);
    (0..a.channels).map(|c| ssim_map(a, b, c).iter().sum::<f64>() / ssim_map_len(a) as f64).collect()
}

const SSIM_RADIUS: usize = 5;
const SSIM_SIGMA: f64 = 1.5;
const SSIM_C1: f64 = 0.01 * 0.01;
const SSIM_C2: f64 = 0.03 * 0.03;

fn ssim_radius(image: &Image) -> usize {
    SSIM_RADIUS.min((image.width.min(image.height).max(1) - 1) / 2)
}

fn ssim_map_len(image: &Image) -> usize {
    let r = ssim_radius(image);
    (image.width - 2 * r) * (image.height - 2 * r)
}

/// The normalised Gaussian taps of radius `r`.
fn gaussian_taps(r: usize) -> Vec<f64> {
    let taps: Vec<f64> = (0..=2 * r)
        .map(|i| {
            let x = i as f64 - r as f64;
            (-0.5 * x * x / (SSIM_SIGMA * SSIM_SIGMA)).exp()
        })
        .collect();
    let total: f64 = taps.iter().sum();
    taps.into_iter().map(|t| t / total).collect()
}

/// The SSIM map of channel `c` over the valid positions, row-major.
pub fn ssim_map(a: &Image, b: &Image, c: usize) -> Vec<f64> {
    let (w, h) = (a.width, a.height);
    let r = ssim_radius(a);
    let taps = gaussian_taps(r);
    let channel = |img: &Image| -> Vec<f64> { (0..w * h).map(|i| clip01(img.data[i * img.channels + c])).collect() };
    let (x, y) = (channel(a), channel(b));
    let products = [
        x.clone(),
        y.clone(),
        x.iter().map(|v| v * v).collect(),
        y.iter().map(|v| v * v).collect(),
        x.iter().zip(&y).map(|(p, q)| p * q).collect(),
    ];
    let filtered: Vec<Vec<f64>> = products.iter().map(|p| filter_valid(p, w, h, &taps)).collect();
    let (vw, vh) = (w - 2 * r, h - 2 * r);
    (0..vw * vh)
        .map(|i| {
            let (mx, my) = (filtered[0][i], filtered[1][i]);
            let sxx = filtered[2][i] - mx * mx;
            let syy = filtered[3][i] - my * my;
            let sxy = filtered[4][i] - mx * my;
            ((2.0 * mx * my + SSIM_C1) * (2.0 * sxy + SSIM_C2))
                / ((mx * mx + my * my + SSIM_C1) * (sxx + syy + SSIM_C2))
        })
        .collect()
}

/// Separable "valid" correlation of a `w`×`h` plane with `taps` along rows, then columns.
fn filter_valid(plane: &[f64], w: usize, h: usize, taps: &[f64]) -> Vec<f64> {
    let k = taps.len();
    let vw = w + 1 - k;
    let vh = h + 1 - k;
    let mut rows = vec![0.0; vw * h];
    for y in 0..h {
        for x in 0..vw {
            rows[y * vw + x] = (0..k).map(|t| taps[t] * plane[y * w + x + t]).sum();
        }
    }
    let mut out = vec![0.0; vw * vh];
    for y in 0..vh {
        for x in 0..vw {
            out[y * vw + x] = (0..k).map(|t| taps[t] * rows[(y + t) * vw + x]).sum();
        }
    }
    out
}

fn clip01(v: f32) -> f64 {
    if v.is_nan() {
        0.0
    } else {
        (v as f64).clamp(0.0, 1.0)
    }
}

fn assert_same_shape(a: &Image, b: &Image) {
    assert_eq!(
        (a.width, a.height, a.channels),
        (b.width, b.height, b.channels),
        "metrics need images of the same shape"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    fn image_from_json(rows: &Value) -> Image {
        let rows = rows.as_array().unwrap();
        let height = rows.len();
        let width = rows[0].as_array().unwrap().len();
        let channels = rows[0][0].as_array().unwrap().len();
        let mut data = Vec::with_capacity(width * height * channels);
        for row in rows {
            for px in row.as_array().unwrap() {
                data.extend(px.as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32));
            }
        }
        Image { width, height, channels, data }
    }

    #[test]
    fn psnr_and_ssim_match_the_golden_vectors() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/metrics/ssim_psnr_golden.json");
        let golden: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let cases = golden["cases"].as_array().unwrap();
        assert!(cases.len() >= 3);
        for case in cases {
            let name = case["name"].as_str().unwrap();
            let (a, b) = (image_from_json(&case["a"]), image_from_json(&case["b"]));
            let want_psnr = case["psnr"].as_f64().unwrap();
            let want_ssim = case["ssim"].as_f64().unwrap();
            assert!((psnr(&a, &b) - want_psnr).abs() < 1e-6, "{name}: psnr {} vs {want_psnr}", psnr(&a, &b));
            assert!((ssim(&a, &b) - want_ssim).abs() < 1e-6, "{name}: ssim {} vs {want_ssim}", ssim(&a, &b));
            let per = ssim_per_channel(&a, &b);
            for (got, want) in per.iter().zip(case["ssim_per_channel"].as_array().unwrap()) {
                assert!((got - want.as_f64().unwrap()).abs() < 1e-6, "{name}: channel ssim");
            }
            // The full map, channel 0, against the golden 6×6×3 map.
            let map = ssim_map(&a, &b, 0);
            let golden_map = case["ssim_map_valid_6x6x3"].as_array().unwrap();
            for (y, row) in golden_map.iter().enumerate() {
                for (x, px) in row.as_array().unwrap().iter().enumerate() {
                    let want = px[0].as_f64().unwrap();
                    assert!((map[y * 6 + x] - want).abs() < 1e-6, "{name}: map ({y},{x})");
                }
            }
        }
    }

    #[test]
    fn identical_images_score_perfectly_and_nan_is_treated_as_zero() {
        let mut a = Image::new(16, 16, 3);
        for (i, v) in a.data.iter_mut().enumerate() {
            *v = (i % 17) as f32 / 17.0;
        }
        assert_eq!(psnr(&a, &a), f64::INFINITY);
        assert!((ssim(&a, &a) - 1.0).abs() < 1e-12);
        // A tiny image still gets a finite score from a shrunken window.
        let tiny = Image { width: 3, height: 2, channels: 1, data: vec![0.1, 0.2, 0.3, 0.4, 0.5, f32::NAN] };
        assert!(ssim(&tiny, &tiny).is_finite());
        // Hand-computed PSNR: one of four values off by 0.5 → MSE 0.0625 → 12.0412 dB.
        let x = Image { width: 2, height: 2, channels: 1, data: vec![0.0, 0.0, 0.0, 0.5] };
        let y = Image::new(2, 2, 1);
        assert!((psnr(&x, &y) - 12.041_199_826_559_248).abs() < 1e-12);
    }
}

//! The report's figures, built from the stages' own outputs: a pixel's transient histogram with
//! the direct window marked, a held-out pixel's transient from the time-resolved field next to
//! the render's, render error against time, NeRF PSNR against time (SVG charts, `plot`), and for
//! a few test views the exact split, the separated image and the fields' renders side by side (PNG, enlarged by pixel repetition to at least [`MIN_DISPLAY_WIDTH`]).

use std::path::Path;

use anyhow::{Context, Result};

use super::plot::{Band, LineChart, Series, PALETTE};
use super::report::{side_by_side, Figure, Graphic};
use crate::cubes::{self, CubeReader};
use crate::io::{self, Image};

/// Reads a CSV with a header into (header, rows of numbers); unparsable cells are NaN.
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .with_context(|| format!("{}: empty", path.display()))?
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    let rows = lines.map(|l| l.split(',').map(|c| c.trim().parse::<f64>().unwrap_or(f64::NAN)).collect()).collect();
    Ok((header, rows))
}

/// The column `name` of a CSV read by [`read_csv`].
pub fn column(header: &[String], rows: &[Vec<f64>], name: &str) -> Option<Vec<f64>> {
    let at = header.iter().position(|h| h == name)?;
    Some(rows.iter().map(|r| r.get(at).copied().unwrap_or(f64::NAN)).collect())
}

/// The histogram of the brightest direct pixel of a view, against OPL, with the bins the
/// paper's peak window (`before` bins before the highest, `after` after it) marks as direct.
pub fn histogram_figure(
    view_dir: &Path,
    start_opl: f64,
    bin_width_opl: f64,
    before: usize,
    after: usize,
) -> Result<Figure> {
    let name = view_dir.file_name().map_or_else(|| view_dir.display().to_string(), |n| n.to_string_lossy().into());
    let cube = CubeReader::open(&cubes::view_cube(view_dir, &name)?, &name)?;
    let (h, w, t) = cube.dims();
    let direct = io::read_exr(&view_dir.join("direct_gt.exr"))?;
    // The pixel with the most direct light: a surface facing the camera.
    let (mut best, mut best_value) = ((h / 2, w / 2), f32::MIN);
    for y in 0..h {
        for x in 0..w {
            let v = direct.pixel(y, x)[0];
            if v.is_finite() && v > best_value {
                best = (y, x);
                best_value = v;
            }
        }
    }
    // One pixel is read, not the view's cube.
    let hist = &cube.pixel(best.0, best.1)?;
    let peak = hist.iter().enumerate().fold((0, f32::MIN), |acc, (k, &v)| if v > acc.1 { (k, v) } else { acc }).0;
    let opl = |k: f64| start_opl + k * bin_width_opl;
    // Only the bins that hold light, with a little room either side.
    let first = hist.iter().position(|v| *v > 0.0).unwrap_or(0).saturating_sub(3);
    let last = (hist.iter().rposition(|v| *v > 0.0).unwrap_or(t - 1) + 4).min(t);
    let points: Vec<(f64, f64)> =
        (first..last).flat_map(|k| [(opl(k as f64), hist[k] as f64), (opl(k as f64 + 1.0), hist[k] as f64)]).collect();
    let chart = LineChart {
        title: format!("Transient of pixel (row {}, col {})", best.0, best.1),
        x_label: "optical path length (scene units)".into(),
        y_label: "radiance per bin (linear)".into(),
        series: vec![Series { name: "histogram".into(), points, color: PALETTE[0] }],
        bands: vec![Band {
            x0: opl(peak.saturating_sub(before) as f64),
            x1: opl((peak + after + 1).min(t) as f64),
            color: [255, 226, 196],
            label: format!("peak window (+{after} bins)"),
        }],
        log_x: false,
        log_y: false,
        x_include: None,
    };
    Ok(Figure {
        caption: format!(
            "The transient histogram of the brightest direct pixel of {}; shaded, the bins the paper's peak-window \
                heuristic calls direct (the peak and the {after} after it).",
            view_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        ),
        graphic: Graphic::Svg(chart.svg(CHART_WIDTH, CHART_HEIGHT)),
        file: "figures/histogram.svg".into(),
    })
}

/// Render error against time from `error_vs_time.csv` (log–log).
pub fn render_error_figure(csv: &Path) -> Result<Figure> {
    let (header, rows) = read_csv(csv)?;
    let seconds = column(&header, &rows, "seconds").context("error_vs_time.csv has no seconds column")?;
    let mut series = Vec::new();
    for (i, (column_name, name)) in
        [("relative_rmse", "relative RMSE"), ("relative_l1", "relative L1")].iter().enumerate()
    {
        if let Some(values) = column(&header, &rows, column_name) {
            series.push(Series {
                name: name.to_string(),
                points: seconds.iter().copied().zip(values).collect(),
                color: PALETTE[i],
            });
        }
    }
    let chart = LineChart {
        title: "Render error against time (one view, against a 4× spp reference)".into(),
        x_label: "render time (s)".into(),
        y_label: "relative error".into(),
        series,
        bands: Vec::new(),
        log_x: true,
        log_y: true,
        x_include: None,
    };
    Ok(Figure {
        caption: "Transient render error against run time (log–log): the cube's relative RMSE and L1 against a \
            render at four times the samples; Monte Carlo error falls as 1/√time."
            .into(),
        graphic: Graphic::Svg(chart.svg(CHART_WIDTH, CHART_HEIGHT)),
        file: "figures/render_error_vs_time.svg".into(),
    })
}

/// NeRF PSNR against training time, one line per field (its label and its model's `.log.csv`).
pub fn psnr_figure(logs: &[(&str, &Path)]) -> Result<Figure> {
    let mut series = Vec::new();
    for (i, (name, path)) in logs.iter().enumerate() {
        let (header, rows) = read_csv(path)?;
        let seconds =
            column(&header, &rows, "seconds").with_context(|| format!("{}: no seconds column", path.display()))?;
        let psnr = column(&header, &rows, "psnr").with_context(|| format!("{}: no psnr column", path.display()))?;
        series.push(Series {
            name: name.to_string(),
            points: seconds.into_iter().zip(psnr).collect(),
            color: PALETTE[i % PALETTE.len()],
        });
    }
    let chart = LineChart {
        title: "Field PSNR against training time (a fixed subset of training pixels)".into(),
        x_label: "training time (s)".into(),
        y_label: "PSNR (dB)".into(),
        series,
        bands: Vec::new(),
        log_x: false,
        log_y: false,
        x_include: Some(0.0),
    };
    Ok(Figure {
        caption: "PSNR of each radiance field on a fixed subset of training rays against training time.".into(),
        graphic: Graphic::Svg(chart.svg(CHART_WIDTH, CHART_HEIGHT)),
        file: "figures/nerf_psnr_vs_time.svg".into(),
    })
}

/// The charts' size in SVG units: the report's text column is 1100 px wide at most.
const CHART_WIDTH: u32 = 760;
const CHART_HEIGHT: u32 = 360;

/// Small renders are enlarged by an integer factor to at least this many pixels wide, so that a
/// 48-pixel view is not a thumbnail in the report.
pub const MIN_DISPLAY_WIDTH: usize = 256;

/// One test view of one component: labelled panels (the renderer's exact split, the separated
/// image, the fields' renders), each divided by the white level and sRGB-encoded, enlarged by
/// pixel repetition, left to right.
pub fn comparison_figure(component: &str, view: &str, panels: &[(&str, &Image)], white: f32, file: String) -> Figure {
    let width = panels.first().map_or(1, |(_, i)| i.width.max(1));
    let factor = MIN_DISPLAY_WIDTH.div_ceil(width);
    let shown: Vec<Image> = panels.iter().map(|(_, image)| enlarge(&display(image, white), factor)).collect();
    let labels: Vec<&str> = panels.iter().map(|(label, _)| *label).collect();
    Figure {
        caption: format!(
            "{component}, test view {view}, left to right: {}; linear values divided by the white level {}, sRGB.",
            labels.join(", "),
            significant(white as f64, 3)
        ),
        graphic: Graphic::Raster(side_by_side(&shown.iter().collect::<Vec<_>>())),
        file,
    }
}

/// One held-out pixel's transient: `[truth, field, field's direct, field's indirect]` histograms
/// (the render's units, one value a bin) against OPL, over the bins that hold light.
pub fn transient_pixel_figure(
    view: &str,
    (row, col): (usize, usize),
    [truth, field, direct, indirect]: [&[f32]; 4],
    (start_opl, bin_width_opl): (f64, f64),
) -> Figure {
    // The bins that hold light: above a thousandth of the larger peak (a field is faintly
    // positive far along its delay kernels' tails, which would stretch the axis over nothing).
    let peak = truth.iter().chain(field).copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max);
    let lit = |h: &[f32]| (h.iter().position(|v| *v > 1e-3 * peak), h.iter().rposition(|v| *v > 1e-3 * peak));
    let bins = truth.len();
    let (mut first, mut last) = (bins, 0);
    for h in [truth, field] {
        if let (Some(a), Some(b)) = lit(h) {
            first = first.min(a);
            last = last.max(b);
        }
    }
    let (first, last) = if first > last { (0, bins) } else { (first.saturating_sub(3), (last + 4).min(bins)) };
    let opl = |k: usize| start_opl + k as f64 * bin_width_opl;
    // Steps, as the histogram figure draws them: each bin a flat run over its OPL interval.
    let steps = |h: &[f32]| -> Vec<(f64, f64)> {
        (first..last.min(h.len())).flat_map(|k| [(opl(k), h[k] as f64), (opl(k + 1), h[k] as f64)]).collect()
    };
    let series =
        [("rendered (truth)", truth), ("field", field), ("field: direct", direct), ("field: indirect", indirect)]
            .iter()
            .zip([PALETTE[0], PALETTE[1], PALETTE[2], PALETTE[3]])
            .map(|((name, h), color)| Series { name: name.to_string(), points: steps(h), color })
            .collect();
    let chart = LineChart {
        title: format!("Held-out transient of pixel (row {row}, col {col}) of {view}"),
        x_label: "optical path length (scene units)".into(),
        y_label: "radiance per bin (linear)".into(),
        series,
        bands: Vec::new(),
        log_x: false,
        log_y: false,
        x_include: None,
    };
    Figure {
        caption: format!(
            "Test view {view}, pixel (row {row}, col {col}): the rendered histogram and the time-resolved field's, \
             with the field's own direct and indirect parts (where the indirect part is small the field's total lies under \
             its direct part). The pixel is the one with the median exact direct light \
             among those whose centre ray first meets the object (the view's brightest direct pixel when none does)."
        ),
        graphic: Graphic::Svg(chart.svg(CHART_WIDTH, CHART_HEIGHT)),
        file: "figures/transient_pixel.svg".into(),
    }
}

/// `value` to `digits` significant digits, without an exponent for the values a white level
/// takes (1e-4 to 1e4).
pub fn significant(value: f64, digits: i32) -> String {
    if value == 0.0 || !value.is_finite() {
        return format!("{value}");
    }
    let decimals = (digits - 1 - value.abs().log10().floor() as i32).max(0) as usize;
    format!("{value:.decimals$}")
}

fn display(image: &Image, white: f32) -> Image {
    let mut out = image.to_rgb();
    for v in &mut out.data {
        *v = io::srgb_encode(if v.is_finite() { (*v / white).clamp(0.0, 1.0) } else { 0.0 });
    }
    out
}

/// Nearest-neighbour enlargement by an integer factor.
fn enlarge(image: &Image, factor: usize) -> Image {
    let mut out = Image::new(image.width * factor, image.height * factor, image.channels);
    for y in 0..out.height {
        for x in 0..out.width {
            let at = (y * out.width + x) * image.channels;
            out.data[at..at + image.channels].copy_from_slice(image.pixel(y / factor, x / factor));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_histogram_figure_marks_the_peak_window_of_the_brightest_pixel() {
        let dir = tempfile::tempdir().unwrap();
        // 2×2 pixels, 10 bins; pixel (1, 0) is the brightest with its peak in bin 4.
        let mut cube = vec![0.0f32; 2 * 2 * 10];
        for (k, v) in [(3, 0.2), (4, 1.0), (5, 0.5), (8, 0.1)] {
            cube[(2 * 10) + k] = v;
        }
        cube[7] = 0.3;
        io::write_npy(&dir.path().join("transient.npy"), &[2, 2, 10], &cube).unwrap();
        let direct = Image { width: 2, height: 2, channels: 1, data: vec![0.3, 0.0, 1.7, 0.0] };
        io::write_exr(&dir.path().join("direct_gt.exr"), &direct).unwrap();
        let figure = histogram_figure(dir.path(), 2.0, 0.5, 0, 5).unwrap();
        assert!(figure.caption.contains("the 5 after it"));
        let Graphic::Svg(svg) = &figure.graphic else { panic!("a chart is SVG") };
        let texts = crate::pipeline::plot::tests::svg_texts(svg);
        assert!(texts.iter().any(|t| t == "peak window (+5 bins)"), "{texts:?}");
        assert!(texts.iter().any(|t| t == "optical path length (scene units)"), "{texts:?}");
    }

    #[test]
    fn the_pixel_figure_draws_four_step_lines_over_the_lit_bins() {
        // 20 bins of 0.5 from OPL 2: the truth lit in bins 5–7, the field in 6–8 with a tail a
        // millionth of its peak out to bin 19, below the thousandth the axis keeps.
        let mut truth = vec![0.0f32; 20];
        truth[5..8].copy_from_slice(&[0.2, 1.0, 0.3]);
        let mut field = vec![1e-6f32; 20];
        field[6..9].copy_from_slice(&[0.8, 0.4, 0.1]);
        let (direct, indirect) =
            (field.iter().map(|v| 0.9 * v).collect::<Vec<_>>(), field.iter().map(|v| 0.1 * v).collect::<Vec<_>>());
        let figure = transient_pixel_figure("view_001", (3, 4), [&truth, &field, &direct, &indirect], (2.0, 0.5));
        let Graphic::Svg(svg) = &figure.graphic else { panic!("a chart is SVG") };
        let texts = crate::pipeline::plot::tests::svg_texts(svg);
        for name in ["rendered (truth)", "field", "field: direct", "field: indirect"] {
            assert!(texts.iter().any(|t| t == name), "{name:?} missing from {texts:?}");
        }
        assert_eq!(svg.matches("<polyline").count(), 4);
        // Lit bins 5..=8, three bins of room either side: bins 2..12, two points a bin.
        let points = svg.split("<polyline points=\"").nth(1).unwrap().split('"').next().unwrap();
        assert_eq!(points.split(' ').count(), 2 * 10, "{points}");
        assert!(figure.caption.contains("median exact direct light"));
    }

    #[test]
    fn csv_columns_are_read_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.csv");
        std::fs::write(&path, "step,seconds,loss,psnr\n0,0.5,0.1,10\n100,1.5,0.01,20.5\n").unwrap();
        let (header, rows) = read_csv(&path).unwrap();
        assert_eq!(column(&header, &rows, "psnr").unwrap(), vec![10.0, 20.5]);
        assert!(column(&header, &rows, "ssim").is_none());
        let figure = psnr_figure(&[("direct", &path)]).unwrap();
        assert_eq!(figure.file, "figures/nerf_psnr_vs_time.svg");
    }

    #[test]
    fn comparisons_are_enlarged_to_the_display_width_with_square_pixels() {
        let mut exact = Image::new(48, 32, 1);
        exact.data[0] = 2.0;
        let separated = Image::new(48, 32, 3);
        let nerf = Image::new(48, 32, 3);
        let panels = [("exact", &exact), ("separated", &separated), ("field", &nerf)];
        let figure = comparison_figure("direct", "view_0001", &panels, 2.0, "f.png".into());
        assert!(figure.caption.contains("left to right: exact, separated, field;"), "{}", figure.caption);
        let Graphic::Raster(image) = &figure.graphic else { panic!("a comparison is a raster") };
        // 256 / 48 rounds up to 6: three 288-pixel images and two 2-pixel gaps.
        assert_eq!((image.width, image.height), (3 * 288 + 4, 192));
        // The top-left pixel, at the white level, is white over its whole 6×6 block (sRGB's
        // 1.055 · 1^(1/2.4) − 0.055 is 1 − 2⁻²⁴ in f32).
        assert!(image.pixel(5, 5).iter().all(|v| (v - 1.0).abs() < 1e-6), "{:?}", image.pixel(5, 5));
        assert_eq!(image.pixel(6, 6), &[0.0, 0.0, 0.0]);
    }
}

//! Small line charts rendered to RGB images for the report (PSNR against time, render error
//! against time, a pixel's transient histogram with the direct window shaded).
//!
//! Self-contained on purpose: a report must open anywhere, so charts are PNGs drawn here with
//! the public-domain 8×8 bitmap font of `font8x8` for labels, rather than through a plotting
//! stack that needs system fonts. Coordinates: pixel (x, y) with y down; data space maps linearly
//! (or logarithmically on y) into the plot frame.

use font8x8::UnicodeFonts;

use crate::io::Image;

/// One line of a chart.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: [u8; 3],
}

/// A shaded vertical band in data x-coordinates, e.g. the direct-light window of a histogram.
#[derive(Clone, Debug)]
pub struct Band {
    pub x0: f64,
    pub x1: f64,
    pub color: [u8; 3],
    pub label: String,
}

/// A line chart: axes with "nice" ticks, labels, a legend, optional log-scale y.
#[derive(Clone, Debug, Default)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub bands: Vec<Band>,
    pub log_x: bool,
    pub log_y: bool,
}

/// Colours for successive series (colour-blind-safe, Okabe & Ito 2008).
pub const PALETTE: [[u8; 3]; 6] =
    [[0, 114, 178], [213, 94, 0], [0, 158, 115], [204, 121, 167], [230, 159, 0], [86, 180, 233]];

const MARGIN_LEFT: i64 = 72;
const MARGIN_RIGHT: i64 = 16;
const MARGIN_TOP: i64 = 40;
const MARGIN_BOTTOM: i64 = 44;

impl LineChart {
    /// Draws the chart into a `width`×`height` RGB image (values in [0, 1], display-encoded).
    pub fn render(&self, width: usize, height: usize) -> Image {
        let mut canvas = Canvas::new(width, height);
        let frame = (MARGIN_LEFT, MARGIN_TOP, width as i64 - MARGIN_RIGHT, height as i64 - MARGIN_BOTTOM);
        let (x_range, y_range) = self.ranges();
        let map_x = |x: f64| axis_map(x, x_range, self.log_x, frame.0 as f64, frame.2 as f64);
        let map_y = |y: f64| axis_map(y, y_range, self.log_y, frame.3 as f64, frame.1 as f64);

        for band in &self.bands {
            let (a, b) = (map_x(band.x0).max(frame.0 as f64), map_x(band.x1).min(frame.2 as f64));
            canvas.fill_rect(a as i64, frame.1, b as i64, frame.3, band.color);
        }
        // Grid and tick labels.
        for tick in ticks(x_range, self.log_x) {
            let x = map_x(tick).round() as i64;
            canvas.line(x, frame.1, x, frame.3, [225, 225, 225]);
            let label = format_tick(tick);
            canvas.text(x - 4 * label.len() as i64, frame.3 + 6, &label, [60, 60, 60]);
        }
        for tick in ticks(y_range, self.log_y) {
            let y = map_y(tick).round() as i64;
            canvas.line(frame.0, y, frame.2, y, [225, 225, 225]);
            let label = format_tick(tick);
            canvas.text(frame.0 - 6 - 8 * label.len() as i64, y - 4, &label, [60, 60, 60]);
        }
        canvas.rect_outline(frame.0, frame.1, frame.2, frame.3, [40, 40, 40]);
        for series in &self.series {
            let mapped: Vec<(f64, f64)> = series
                .points
                .iter()
                .filter(|(x, y)| usable(*x, self.log_x) && usable(*y, self.log_y))
                .map(|&(x, y)| (map_x(x), map_y(y)))
                .collect();
            for pair in mapped.windows(2) {
                canvas.thick_line(pair[0], pair[1], series.color, frame);
            }
            if mapped.len() == 1 {
                let (x, y) = (mapped[0].0 as i64, mapped[0].1 as i64);
                canvas.fill_rect(x - 2, y - 2, x + 3, y + 3, series.color);
            }
        }
        // Title, axis labels, legend.
        canvas.text(frame.0, 8, &self.title, [0, 0, 0]);
        let xl = &self.x_label;
        canvas.text((frame.0 + frame.2) / 2 - 4 * xl.len() as i64, height as i64 - 16, xl, [0, 0, 0]);
        canvas.text(4, 24, &self.y_label, [0, 0, 0]);
        let entries: Vec<(&str, [u8; 3])> = self
            .series
            .iter()
            .map(|s| (s.name.as_str(), s.color))
            .chain(self.bands.iter().filter(|b| !b.label.is_empty()).map(|b| (b.label.as_str(), b.color)))
            .collect();
        let widest = entries.iter().map(|(n, _)| n.len() as i64).max().unwrap_or(0);
        let legend_x = frame.2 - 8 * widest - 36;
        if !entries.is_empty() {
            // A white box behind the legend keeps it readable over the curves.
            canvas.fill_rect(
                legend_x - 4,
                frame.1 + 2,
                frame.2 - 2,
                frame.1 + 10 + 12 * entries.len() as i64,
                [255, 255, 255],
            );
        }
        let mut legend_y = frame.1 + 6;
        for (name, color) in entries {
            let x = legend_x;
            canvas.fill_rect(x, legend_y + 1, x + 12, legend_y + 7, color);
            canvas.text(x + 16, legend_y, name, [0, 0, 0]);
            legend_y += 12;
        }
        canvas.image
    }

    /// The data ranges of x and y, padded, never empty, and positive on log axes.
    fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let mut xs: Vec<f64> = Vec::new();
        let mut ys: Vec<f64> = Vec::new();
        for s in &self.series {
            for &(x, y) in &s.points {
                if usable(x, self.log_x) && usable(y, self.log_y) {
                    xs.push(x);
                    ys.push(y);
                }
            }
        }
        for b in &self.bands {
            xs.extend([b.x0, b.x1].into_iter().filter(|x| usable(*x, self.log_x)));
        }
        (span(&xs, self.log_x, false), span(&ys, self.log_y, true))
    }
}

fn usable(v: f64, log: bool) -> bool {
    v.is_finite() && (!log || v > 0.0)
}

fn span(values: &[f64], log: bool, pad: bool) -> (f64, f64) {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !lo.is_finite() {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        let (a, b) = (lo.log10(), hi.log10());
        let (a, b) = if b - a < 1e-9 { (a - 0.5, b + 0.5) } else { (a, b) };
        return (10f64.powf(a), 10f64.powf(b));
    }
    let (lo, hi) = if hi - lo < 1e-12 * hi.abs().max(1e-300) { (lo - 0.5, hi + 0.5) } else { (lo, hi) };
    let extra = if pad { 0.05 * (hi - lo) } else { 0.0 };
    (lo - extra, hi + extra)
}

fn axis_map(v: f64, (lo, hi): (f64, f64), log: bool, p0: f64, p1: f64) -> f64 {
    let t = if log { (v.log10() - lo.log10()) / (hi.log10() - lo.log10()) } else { (v - lo) / (hi - lo) };
    p0 + t * (p1 - p0)
}

/// Tick positions: 1-2-5 steps on linear axes, powers of ten on log axes.
fn ticks((lo, hi): (f64, f64), log: bool) -> Vec<f64> {
    if log {
        let (a, b) = (lo.log10().ceil() as i32, hi.log10().floor() as i32);
        return (a..=b).map(|e| 10f64.powi(e)).collect();
    }
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn format_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 100.0 || (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').to_string()
    }
}

/// An RGB image being drawn on, white to start.
struct Canvas {
    image: Image,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Canvas {
        let mut image = Image::new(width, height, 3);
        image.data.fill(1.0);
        Canvas { image }
    }

    fn put(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if x < 0 || y < 0 || x >= self.image.width as i64 || y >= self.image.height as i64 {
            return;
        }
        let at = (y as usize * self.image.width + x as usize) * 3;
        for c in 0..3 {
            self.image.data[at + c] = color[c] as f32 / 255.0;
        }
    }

    fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, color: [u8; 3]) {
        for y in y0.min(y1)..y0.max(y1) {
            for x in x0.min(x1)..x0.max(x1) {
                self.put(x, y, color);
            }
        }
    }

    fn rect_outline(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, color: [u8; 3]) {
        self.line(x0, y0, x1, y0, color);
        self.line(x0, y1, x1, y1, color);
        self.line(x0, y0, x0, y1, color);
        self.line(x1, y0, x1, y1, color);
    }

    /// Bresenham's line from (x0, y0) to (x1, y1), inclusive.
    fn line(&mut self, mut x0: i64, mut y0: i64, x1: i64, y1: i64, color: [u8; 3]) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        loop {
            self.put(x0, y0, color);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    /// A two-pixel-wide line clipped to the plot frame.
    fn thick_line(&mut self, a: (f64, f64), b: (f64, f64), color: [u8; 3], frame: (i64, i64, i64, i64)) {
        let clamp = |p: (f64, f64)| {
            (
                p.0.clamp(frame.0 as f64, frame.2 as f64).round() as i64,
                p.1.clamp(frame.1 as f64, frame.3 as f64).round() as i64,
            )
        };
        let (p, q) = (clamp(a), clamp(b));
        self.line(p.0, p.1, q.0, q.1, color);
        self.line(p.0, p.1 + 1, q.0, q.1 + 1, color);
    }

    fn text(&mut self, x: i64, y: i64, text: &str, color: [u8; 3]) {
        for (i, ch) in text.chars().enumerate() {
            let glyph = font8x8::BASIC_FONTS.get(ch).or_else(|| font8x8::BASIC_FONTS.get('?'));
            let Some(rows) = glyph else { continue };
            for (r, bits) in rows.iter().enumerate() {
                for c in 0..8 {
                    // font8x8 stores the leftmost pixel in the least significant bit.
                    if bits >> c & 1 == 1 {
                        self.put(x + 8 * i as i64 + c, y + r as i64, color);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dark_pixels(image: &Image) -> usize {
        image.data.chunks_exact(3).filter(|p| p.iter().all(|v| *v < 0.5)).count()
    }

    #[test]
    fn ticks_are_nice_and_cover_the_range() {
        assert_eq!(ticks((0.0, 10.0), false), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(ticks((0.013, 0.061), false), vec![0.02, 0.03, 0.04, 0.05, 0.06]);
        assert_eq!(ticks((0.5, 2000.0), true), vec![1.0, 10.0, 100.0, 1000.0]);
        assert_eq!(format_tick(0.25), "0.25");
        assert_eq!(format_tick(30.0), "30");
        assert_eq!(format_tick(2.4e-6), "2e-6");
    }

    #[test]
    fn a_chart_draws_its_series_in_its_colour_and_survives_bad_points() {
        let chart = LineChart {
            title: "PSNR against time".into(),
            x_label: "seconds".into(),
            y_label: "dB".into(),
            series: vec![Series {
                name: "direct".into(),
                points: vec![(0.0, 10.0), (1.0, f64::NAN), (2.0, 25.0), (4.0, 31.0)],
                color: PALETTE[1],
            }],
            bands: vec![Band { x0: 1.0, x1: 2.0, color: [230, 240, 255], label: "window".into() }],
            log_x: false,
            log_y: false,
        };
        let image = chart.render(400, 240);
        assert_eq!((image.width, image.height), (400, 240));
        let orange = image
            .data
            .chunks_exact(3)
            .filter(|p| (p[0] - 213.0 / 255.0).abs() < 1e-3 && (p[1] - 94.0 / 255.0).abs() < 1e-3)
            .count();
        assert!(orange > 200, "the series line is drawn ({orange} pixels)");
        assert!(dark_pixels(&image) > 500, "axes and labels are drawn");
        // An empty log chart still renders (no NaN ranges, no panic).
        let empty = LineChart { log_y: true, ..Default::default() }.render(200, 120);
        assert!(empty.data.iter().all(|v| v.is_finite()));
    }
}

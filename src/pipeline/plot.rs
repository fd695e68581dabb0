//! Small line charts for the report (PSNR against time, render error against time, a pixel's
//! transient histogram with the direct window shaded), written as SVG text.
//!
//! SVG rather than a raster: the browser draws the labels with its own fonts at any zoom, and
//! the file is a few kilobytes of text that `report.html` embeds inline, so the report stays one
//! self-contained file. Coordinates: SVG user units (pixels at 100 % zoom), x right, y down; data
//! space maps linearly (or logarithmically, per axis) into the plot frame. Axis titles carry the
//! units; tick positions are "nice" numbers (1-2-5 steps, or powers of ten on log axes).

use std::fmt::Write as _;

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

/// A line chart: axes with nice ticks, axis titles, a legend, optional log scales.
#[derive(Clone, Debug, Default)]
pub struct LineChart {
    pub title: String,
    /// The x axis title, with its unit (e.g. "training time (s)").
    pub x_label: String,
    /// The y axis title, with its unit.
    pub y_label: String,
    pub series: Vec<Series>,
    pub bands: Vec<Band>,
    pub log_x: bool,
    pub log_y: bool,
    /// A value the x axis must include (e.g. 0 s, so a curve's start is seen in context).
    pub x_include: Option<f64>,
}

/// Colours for successive series (colour-blind-safe, Okabe & Ito 2008).
pub const PALETTE: [[u8; 3]; 6] =
    [[0, 114, 178], [213, 94, 0], [0, 158, 115], [204, 121, 167], [230, 159, 0], [86, 180, 233]];

/// Room around the plot frame for tick labels and axis titles, in SVG units.
const MARGIN_LEFT: f64 = 78.0;
const MARGIN_RIGHT: f64 = 20.0;
const MARGIN_TOP: f64 = 36.0;
const MARGIN_BOTTOM: f64 = 56.0;
/// Label font size; tick labels are one pixel smaller.
const FONT_PX: f64 = 14.0;

impl LineChart {
    /// The chart as a standalone SVG document of `width`×`height` units.
    pub fn svg(&self, width: u32, height: u32) -> String {
        let (w, h) = (width as f64, height as f64);
        let frame = (MARGIN_LEFT, MARGIN_TOP, w - MARGIN_RIGHT, h - MARGIN_BOTTOM);
        let (x_range, y_range) = self.ranges();
        let map_x = |x: f64| axis_map(x, x_range, self.log_x, frame.0, frame.2);
        let map_y = |y: f64| axis_map(y, y_range, self.log_y, frame.3, frame.1);
        let mut svg = String::new();
        let _ = write!(
            svg,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" \
             viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\" font-size=\"{FONT_PX}\">\
             <rect width=\"100%\" height=\"100%\" fill=\"#fff\"/>"
        );
        // Series are clipped to the frame, so a point outside the padded range cannot draw over
        // the tick labels.
        let _ = write!(
            svg,
            "<defs><clipPath id=\"frame\"><rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\"/>\
             </clipPath></defs>",
            frame.0,
            frame.1,
            frame.2 - frame.0,
            frame.3 - frame.1
        );
        for band in &self.bands {
            let (a, b) = (map_x(band.x0).max(frame.0), map_x(band.x1).min(frame.2));
            if b > a {
                let _ = write!(
                    svg,
                    "<rect x=\"{a:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\"/>",
                    frame.1,
                    b - a,
                    frame.3 - frame.1,
                    hex(band.color)
                );
            }
        }
        // Grid lines and tick labels.
        let x_ticks = ticks(x_range, self.log_x);
        let x_powers = self.log_x && needs_powers(&x_ticks);
        for tick in x_ticks {
            let x = map_x(tick);
            let _ = write!(
                svg,
                "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#e2e2e2\"/>\
                 <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\" font-size=\"{}\" fill=\"#333\">{}</text>",
                frame.1,
                frame.3,
                frame.3 + FONT_PX + 4.0,
                FONT_PX - 1.0,
                tick_label(tick, x_powers)
            );
        }
        let y_ticks = ticks(y_range, self.log_y);
        let y_powers = self.log_y && needs_powers(&y_ticks);
        for tick in y_ticks {
            let y = map_y(tick);
            let _ = write!(
                svg,
                "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e2e2e2\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" font-size=\"{}\" fill=\"#333\">{}</text>",
                frame.0,
                frame.2,
                frame.0 - 6.0,
                y + 0.35 * FONT_PX,
                FONT_PX - 1.0,
                tick_label(tick, y_powers)
            );
        }
        let _ = write!(
            svg,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#333\"/>",
            frame.0,
            frame.1,
            frame.2 - frame.0,
            frame.3 - frame.1
        );
        for series in &self.series {
            let mapped: Vec<(f64, f64)> = series
                .points
                .iter()
                .filter(|(x, y)| usable(*x, self.log_x) && usable(*y, self.log_y))
                .map(|&(x, y)| (map_x(x), map_y(y)))
                .collect();
            let color = hex(series.color);
            if mapped.len() == 1 {
                let _ = write!(
                    svg,
                    "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{color}\" clip-path=\"url(#frame)\"/>",
                    mapped[0].0, mapped[0].1
                );
            } else if mapped.len() > 1 {
                let points: Vec<String> = mapped.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
                let _ = write!(
                    svg,
                    "<polyline points=\"{}\" fill=\"none\" stroke=\"{color}\" stroke-width=\"2\" \
                     stroke-linejoin=\"round\" clip-path=\"url(#frame)\"/>",
                    points.join(" ")
                );
            }
        }
        // Title, axis titles (the y title turned to read bottom to top), legend.
        let _ = write!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-weight=\"bold\">{}</text>",
            frame.0,
            MARGIN_TOP - 12.0,
            escape(&self.title)
        );
        let _ = write!(
            svg,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            0.5 * (frame.0 + frame.2),
            h - 12.0,
            escape(&self.x_label)
        );
        let (yx, yy) = (18.0, 0.5 * (frame.1 + frame.3));
        let _ = write!(
            svg,
            "<text x=\"{yx:.1}\" y=\"{yy:.1}\" text-anchor=\"middle\" \
             transform=\"rotate(-90 {yx:.1} {yy:.1})\">{}</text>",
            escape(&self.y_label)
        );
        self.legend(&mut svg, frame);
        svg.push_str("</svg>");
        svg
    }

    /// The legend in the frame's top right corner, on a translucent white box so that it stays
    /// readable over the curves. Its width is estimated from the label lengths (0.6 em a
    /// character, about the mean advance of a sans-serif font).
    fn legend(&self, svg: &mut String, frame: (f64, f64, f64, f64)) {
        let entries: Vec<(&str, [u8; 3], bool)> = self
            .series
            .iter()
            .map(|s| (s.name.as_str(), s.color, true))
            .chain(self.bands.iter().filter(|b| !b.label.is_empty()).map(|b| (b.label.as_str(), b.color, false)))
            .collect();
        if entries.is_empty() {
            return;
        }
        let row = FONT_PX + 6.0;
        let widest = entries.iter().map(|(n, _, _)| n.chars().count()).max().unwrap_or(0) as f64;
        let box_w = 0.6 * FONT_PX * widest + 40.0;
        let box_h = row * entries.len() as f64 + 8.0;
        let (x0, y0) = (frame.2 - box_w - 6.0, frame.1 + 6.0);
        let _ = write!(
            svg,
            "<rect x=\"{x0:.1}\" y=\"{y0:.1}\" width=\"{box_w:.1}\" height=\"{box_h:.1}\" fill=\"#fff\" \
             fill-opacity=\"0.85\" stroke=\"#bbb\"/>"
        );
        for (i, (name, color, line)) in entries.into_iter().enumerate() {
            let y = y0 + 4.0 + row * (i as f64 + 0.5);
            if line {
                let _ = write!(
                    svg,
                    "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"{}\" stroke-width=\"3\"/>",
                    x0 + 8.0,
                    x0 + 28.0,
                    hex(color)
                );
            } else {
                let _ = write!(
                    svg,
                    "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"20\" height=\"10\" fill=\"{}\"/>",
                    x0 + 8.0,
                    y - 5.0,
                    hex(color)
                );
            }
            let _ = write!(svg, "<text x=\"{:.1}\" y=\"{:.1}\">{}</text>", x0 + 34.0, y + 0.35 * FONT_PX, escape(name));
        }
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
        xs.extend(self.x_include.filter(|x| usable(*x, self.log_x)));
        (span(&xs, self.log_x, false), span(&ys, self.log_y, true))
    }
}

fn hex([r, g, b]: [u8; 3]) -> String {
    format!("#{r:02x}{g:02x}{b:02x}")
}

/// Escapes text for SVG (XML) character data and attribute values.
pub fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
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
        let extra = if pad { 0.05 * (b - a) } else { 0.0 };
        return (10f64.powf(a - extra), 10f64.powf(b + extra));
    }
    let (lo, hi) = if hi - lo < 1e-12 * hi.abs().max(1e-300) { (lo - 0.5, hi + 0.5) } else { (lo, hi) };
    let extra = if pad { 0.05 * (hi - lo) } else { 0.0 };
    (lo - extra, hi + extra)
}

fn axis_map(v: f64, (lo, hi): (f64, f64), log: bool, p0: f64, p1: f64) -> f64 {
    let t = if log { (v.log10() - lo.log10()) / (hi.log10() - lo.log10()) } else { (v - lo) / (hi - lo) };
    p0 + t * (p1 - p0)
}

/// Tick positions: 1-2-5 steps on linear axes; powers of ten on log axes, with the 2× and 5×
/// multiples added when the range spans less than two decades (else a short axis would have
/// one tick or none).
fn ticks((lo, hi): (f64, f64), log: bool) -> Vec<f64> {
    if log {
        let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        let multiples: &[f64] = if hi < 100.0 * lo { &[1.0, 2.0, 5.0] } else { &[1.0] };
        let inside = |v: &f64| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9);
        return (a..=b).flat_map(|e| multiples.iter().map(move |m| m * 10f64.powi(e))).filter(inside).collect();
    }
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    // k·step rather than repeated addition, so 0.1 + 0.2 never prints as 0.30000000000000004.
    (first..=last).map(|k| k as f64 * step).collect()
}

/// Whether a log axis labels its ticks as powers of ten: when any tick is far from 1, all of
/// them are, so one axis never mixes `0.01` with `2·10⁻³`.
fn needs_powers(ticks: &[f64]) -> bool {
    ticks.iter().any(|t| !(1e-2..1e4).contains(&t.abs()))
}

/// A tick label: plain decimals, or `m·10ⁿ` with a superscript exponent (`powers`, for log axes
/// far from 1, the form a reader expects there).
fn tick_label(v: f64, powers: bool) -> String {
    let a = v.abs();
    if powers && a > 0.0 {
        let exponent = a.log10().floor() as i32;
        let mantissa = (v / 10f64.powi(exponent)).round() as i64;
        let power = format!("10{}", superscript(exponent));
        return if mantissa == 1 { power } else { format!("{mantissa}·{power}") };
    }
    format_tick(v)
}

fn superscript(n: i32) -> String {
    const DIGITS: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let digits = n.unsigned_abs().to_string().chars().map(|c| DIGITS[c as usize - '0' as usize]).collect::<String>();
    if n < 0 {
        format!("⁻{digits}")
    } else {
        digits
    }
}

fn format_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 100.0 || (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        // The fewest decimals (up to four) that show the value: 0.25, 2.5, 0.002.
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Parses `svg` as XML and returns the text of its `<text>` elements; panics if it is not
    /// well-formed (mismatched or unclosed tags, bad escapes) or its root is not `<svg>`.
    pub(crate) fn svg_texts(svg: &str) -> Vec<String> {
        use quick_xml::events::Event;
        let mut reader = quick_xml::Reader::from_str(svg);
        let (mut depth, mut roots, mut in_text, mut texts) = (0usize, Vec::new(), false, Vec::new());
        loop {
            match reader.read_event().unwrap_or_else(|e| panic!("SVG not well-formed: {e}\n{svg}")) {
                Event::Start(e) => {
                    if depth == 0 {
                        roots.push(String::from_utf8_lossy(e.name().as_ref()).into_owned());
                    }
                    in_text = e.name().as_ref() == b"text";
                    if in_text {
                        texts.push(String::new());
                    }
                    depth += 1;
                }
                Event::End(_) => {
                    depth -= 1;
                    in_text = false;
                }
                Event::Text(t) if in_text => {
                    texts.last_mut().unwrap().push_str(&t.decode().unwrap());
                }
                Event::GeneralRef(r) if in_text => {
                    let name = String::from_utf8_lossy(&r).into_owned();
                    let ch = match name.as_str() {
                        "amp" => "&",
                        "lt" => "<",
                        "gt" => ">",
                        "quot" => "\"",
                        other => panic!("unexpected entity &{other};"),
                    };
                    texts.last_mut().unwrap().push_str(ch);
                }
                Event::Eof => break,
                _ => {}
            }
        }
        assert_eq!(depth, 0, "unclosed elements");
        assert_eq!(roots, ["svg"], "one <svg> root");
        texts
    }

    #[test]
    fn ticks_are_nice_and_cover_the_range() {
        assert_eq!(ticks((0.0, 10.0), false), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(ticks((0.013, 0.061), false), vec![0.02, 0.03, 0.04, 0.05, 0.06]);
        assert_eq!(ticks((0.5, 2000.0), true), vec![1.0, 10.0, 100.0, 1000.0]);
        // Less than two decades: the 2× and 5× multiples too; more: powers of ten only.
        assert_eq!(ticks((0.3, 20.0), true), vec![0.5, 1.0, 2.0, 5.0, 10.0, 20.0]);
        assert_eq!(ticks((0.3, 40.0), true), vec![1.0, 10.0]);
        assert_eq!(format_tick(0.25), "0.25");
        assert_eq!(format_tick(30.0), "30");
        assert_eq!(format_tick(2.4e-6), "2e-6");
        assert_eq!(tick_label(1e-4, true), "10⁻⁴");
        assert_eq!(tick_label(5e-3, true), "5·10⁻³");
        assert_eq!(tick_label(0.05, false), "0.05");
        assert_eq!(tick_label(0.01, true), "10⁻²");
        assert!(needs_powers(&[0.002, 0.005, 0.01]) && !needs_powers(&[0.1, 1.0, 10.0]));
    }

    #[test]
    fn a_chart_is_well_formed_svg_with_titles_ticks_legend_and_its_series() {
        let chart = LineChart {
            title: "PSNR <against> time".into(),
            x_label: "training time (s)".into(),
            y_label: "PSNR (dB)".into(),
            series: vec![Series {
                name: "direct & co".into(),
                points: vec![(0.0, 10.0), (1.0, f64::NAN), (2.0, 25.0), (4.0, 31.0)],
                color: PALETTE[1],
            }],
            bands: vec![Band { x0: 1.0, x1: 2.0, color: [230, 240, 255], label: "window".into() }],
            log_x: false,
            log_y: false,
            x_include: None,
        };
        let svg = chart.svg(640, 320);
        let texts = svg_texts(&svg);
        for wanted in ["PSNR <against> time", "training time (s)", "PSNR (dB)", "direct & co", "window", "0", "4"] {
            assert!(texts.iter().any(|t| t == wanted), "{wanted:?} missing from {texts:?}");
        }
        // The NaN point is left out: three points in the line, in the series' colour.
        let line = svg.split("<polyline points=\"").nth(1).unwrap();
        let points = line.split('"').next().unwrap();
        assert_eq!(points.split(' ').count(), 3, "{points}");
        assert!(line.contains("stroke=\"#d55e00\""));
        // An empty log chart still renders well-formed (no NaN coordinates).
        let empty = LineChart { log_y: true, ..Default::default() }.svg(200, 120);
        svg_texts(&empty);
        assert!(!empty.contains("NaN") && !empty.contains("inf"));
    }
}

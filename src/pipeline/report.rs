//! The run report: `report.md`, a self-contained `report.html` (images embedded as base64 PNG,
//! no external files), and `metrics.json` with the same numbers for machines.
//!
//! The report is built from a plain [`Report`] that the pipeline fills from the stages' own
//! outputs; nothing here reads the stage folders, so the layout can be tested on its own.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use base64::Engine as _;
use serde::{Deserialize, Serialize};

use crate::io::{self, Image};

/// One row of the paper's Fig. 5 table: a component's NeRF metrics over the test views.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ComponentRow {
    /// "direct" or "indirect".
    pub component: String,
    pub psnr: f64,
    pub ssim: f64,
    pub test_views: usize,
    pub train_seconds: f64,
    pub train_steps: u64,
}

/// How well the separation matched the renderer's exact per-bounce split (mean over views).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeparationRow {
    pub method: String,
    pub direct_psnr: f64,
    pub indirect_psnr: f64,
    pub direct_ssim: f64,
    pub indirect_ssim: f64,
    pub seconds: f64,
}

/// A stage's timing.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageTiming {
    pub name: String,
    pub seconds: f64,
    /// True when the stage was skipped because it had finished before with the same inputs.
    pub skipped: bool,
}

/// The bytes a stage's folder holds on disk after the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiskUse {
    pub stage: String,
    /// The folder or file, relative to the run's folder.
    pub path: String,
    pub bytes: u64,
    /// For the render stage: what its cubes take, and what they would take as dense `.npy`.
    pub cube_bytes: Option<u64>,
    pub dense_cube_bytes: Option<u64>,
}

/// "cubes X MB (dense would be Y MB)" for the render stage, else nothing.
fn disk_note(d: &DiskUse) -> String {
    match (d.cube_bytes, d.dense_cube_bytes) {
        (Some(c), Some(dense)) => {
            format!("cubes {:.1} MB (dense .npy would be {:.1} MB)", c as f64 / 1e6, dense as f64 / 1e6)
        }
        _ => String::new(),
    }
}

/// A figure: a PNG image with a caption.
#[derive(Clone, Debug)]
pub struct Figure {
    pub caption: String,
    pub image: Image,
    /// The file name it is saved under next to the report (e.g. `figures/psnr_vs_time.png`).
    pub file: String,
}

/// Everything the report shows.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    pub scene: String,
    pub preset: String,
    pub views: usize,
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub components: Vec<ComponentRow>,
    pub separation: Option<SeparationRow>,
    pub stages: Vec<StageTiming>,
    pub total_seconds: f64,
    /// Disk use per stage (and `total`).
    #[serde(default)]
    pub disk: Vec<DiskUse>,
    /// The commands that reproduce each stage by hand.
    pub commands: Vec<String>,
    #[serde(skip)]
    pub figures: Vec<Figure>,
}

/// The paper's Fig. 5 (NeRFAcc Instant-NGP on Mitsuba renders, 100 test views), for comparison.
pub const PAPER_TABLE: [(&str, &str, f64, f64); 4] = [
    ("Lego", "direct", 33.64, 0.98),
    ("Lego", "indirect", 28.50, 0.95),
    ("Car", "direct", 38.54, 0.98),
    ("Car", "indirect", 33.01, 0.90),
];

impl Report {
    /// Writes `report.md`, `report.html`, `metrics.json` and the figures' PNGs into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        for figure in &self.figures {
            io::write_png(&dir.join(&figure.file), &figure.image)?;
        }
        io::write_json_atomic(&dir.join("metrics.json"), self)?;
        io::write_bytes_atomic(&dir.join("report.md"), self.markdown().as_bytes())?;
        io::write_bytes_atomic(&dir.join("report.html"), self.html()?.as_bytes())?;
        Ok(())
    }

    /// The Fig. 5 table as plain text, for the terminal.
    pub fn summary_table(&self) -> String {
        let mut text = format!("{:<16} {:<10} {:>10} {:>7}\n", "scene", "component", "PSNR (dB)", "SSIM");
        for row in &self.components {
            let _ = writeln!(text, "{:<16} {:<10} {:>10.2} {:>7.3}", self.scene, row.component, row.psnr, row.ssim);
        }
        if let Some(sep) = &self.separation {
            let _ = writeln!(
                text,
                "separation ({}): direct {:.2} dB, indirect {:.2} dB against the exact split",
                sep.method, sep.direct_psnr, sep.indirect_psnr
            );
        }
        let _ = write!(text, "total {:.1} s", self.total_seconds);
        text
    }

    /// The report as Markdown (figures linked as files next to it).
    pub fn markdown(&self) -> String {
        let mut md = String::new();
        let _ = writeln!(md, "# scene2nerf report: {}\n", self.scene);
        let _ = writeln!(
            md,
            "Preset `{}`: {} views ({}×{} px, {} spp), even views train, odd views test.\n",
            self.preset, self.views, self.width, self.height, self.spp
        );
        md.push_str("## NeRF on the separated components (test views)\n\n");
        md.push_str("| scene | component | PSNR (dB) | SSIM | test views | training |\n|---|---|---|---|---|---|\n");
        for row in &self.components {
            let _ = writeln!(
                md,
                "| {} | {} | {:.2} | {:.3} | {} | {} steps, {:.0} s |",
                self.scene, row.component, row.psnr, row.ssim, row.test_views, row.train_steps, row.train_seconds
            );
        }
        md.push_str("\nThe paper's Fig. 5 for comparison (other scenes, 100 test views):\n\n");
        md.push_str("| scene | component | PSNR (dB) | SSIM |\n|---|---|---|---|\n");
        for (scene, component, psnr, ssim) in PAPER_TABLE {
            let _ = writeln!(md, "| {scene} | {component} | {psnr:.2} | {ssim:.2} |");
        }
        if let Some(sep) = &self.separation {
            md.push_str("\n## Separation against the renderer's exact split\n\n");
            md.push_str("| method | direct PSNR | indirect PSNR | direct SSIM | indirect SSIM | seconds |\n|---|---|---|---|---|---|\n");
            let _ = writeln!(
                md,
                "| {} | {:.2} | {:.2} | {:.3} | {:.3} | {:.2} |",
                sep.method, sep.direct_psnr, sep.indirect_psnr, sep.direct_ssim, sep.indirect_ssim, sep.seconds
            );
        }
        md.push_str("\n## Stages\n\n| stage | seconds | |\n|---|---|---|\n");
        for stage in &self.stages {
            let note = if stage.skipped { "skipped (unchanged)" } else { "" };
            let _ = writeln!(md, "| {} | {:.1} | {note} |", stage.name, stage.seconds);
        }
        let _ = writeln!(md, "| total | {:.1} | |", self.total_seconds);
        if !self.disk.is_empty() {
            md.push_str("\n## Disk use\n\n| stage | folder | MB | |\n|---|---|---|---|\n");
            for d in &self.disk {
                let _ = writeln!(md, "| {} | {} | {:.1} | {} |", d.stage, d.path, d.bytes as f64 / 1e6, disk_note(d));
            }
        }
        if !self.figures.is_empty() {
            md.push_str("\n## Figures\n\n");
            for figure in &self.figures {
                let _ = writeln!(md, "![{}]({})\n\n{}\n", figure.caption, figure.file, figure.caption);
            }
        }
        if !self.commands.is_empty() {
            md.push_str("## Reproduce by hand\n\n```sh\n");
            for command in &self.commands {
                let _ = writeln!(md, "{command}");
            }
            md.push_str("```\n");
        }
        md
    }

    /// The report as one HTML file with every image embedded.
    pub fn html(&self) -> Result<String> {
        let mut body = String::new();
        let _ = write!(body, "<h1>scene2nerf report: {}</h1>", escape(&self.scene));
        let _ = write!(
            body,
            "<p>Preset <code>{}</code>: {} views ({}×{} px, {} spp), even views train, odd views test.</p>",
            escape(&self.preset),
            self.views,
            self.width,
            self.height,
            self.spp
        );
        body.push_str("<h2>NeRF on the separated components (test views)</h2><table><tr><th>scene</th><th>component</th><th>PSNR (dB)</th><th>SSIM</th><th>test views</th><th>training</th></tr>");
        for row in &self.components {
            let _ = write!(
                body,
                "<tr><td>{}</td><td>{}</td><td>{:.2}</td><td>{:.3}</td><td>{}</td><td>{} steps, {:.0} s</td></tr>",
                escape(&self.scene),
                escape(&row.component),
                row.psnr,
                row.ssim,
                row.test_views,
                row.train_steps,
                row.train_seconds
            );
        }
        body.push_str("</table><p>The paper's Fig. 5 for comparison (other scenes):</p><table><tr><th>scene</th><th>component</th><th>PSNR (dB)</th><th>SSIM</th></tr>");
        for (scene, component, psnr, ssim) in PAPER_TABLE {
            let _ = write!(body, "<tr><td>{scene}</td><td>{component}</td><td>{psnr:.2}</td><td>{ssim:.2}</td></tr>");
        }
        body.push_str("</table>");
        if let Some(sep) = &self.separation {
            let _ = write!(
                body,
                "<h2>Separation against the exact split</h2><table><tr><th>method</th><th>direct PSNR</th><th>indirect PSNR</th><th>direct SSIM</th><th>indirect SSIM</th><th>seconds</th></tr><tr><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{:.3}</td><td>{:.3}</td><td>{:.2}</td></tr></table>",
                escape(&sep.method),
                sep.direct_psnr,
                sep.indirect_psnr,
                sep.direct_ssim,
                sep.indirect_ssim,
                sep.seconds
            );
        }
        body.push_str("<h2>Stages</h2><table><tr><th>stage</th><th>seconds</th><th></th></tr>");
        for stage in &self.stages {
            let note = if stage.skipped { "skipped (unchanged)" } else { "" };
            let _ =
                write!(body, "<tr><td>{}</td><td>{:.1}</td><td>{note}</td></tr>", escape(&stage.name), stage.seconds);
        }
        let _ = write!(body, "<tr><th>total</th><th>{:.1}</th><th></th></tr></table>", self.total_seconds);
        if !self.disk.is_empty() {
            body.push_str("<h2>Disk use</h2><table><tr><th>stage</th><th>folder</th><th>MB</th><th></th></tr>");
            for d in &self.disk {
                let _ = write!(
                    body,
                    "<tr><td>{}</td><td>{}</td><td>{:.1}</td><td>{}</td></tr>",
                    escape(&d.stage),
                    escape(&d.path),
                    d.bytes as f64 / 1e6,
                    escape(&disk_note(d))
                );
            }
            body.push_str("</table>");
        }
        for figure in &self.figures {
            let _ = write!(
                body,
                "<figure><img alt=\"{0}\" src=\"data:image/png;base64,{1}\"><figcaption>{0}</figcaption></figure>",
                escape(&figure.caption),
                png_base64(&figure.image)?
            );
        }
        if !self.commands.is_empty() {
            body.push_str("<h2>Reproduce by hand</h2><pre>");
            for command in &self.commands {
                let _ = writeln!(body, "{}", escape(command));
            }
            body.push_str("</pre>");
        }
        Ok(format!(
            "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>scene2nerf: {}</title><style>\
             body{{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}}\
             table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}\
             th{{background:#f3f3f3}}figure{{margin:1.5em 0}}img{{max-width:100%;image-rendering:pixelated}}\
             figcaption{{color:#555;font-size:90%}}pre{{background:#f6f6f6;padding:1em;overflow-x:auto}}\
             </style></head><body>{body}</body></html>\n",
            escape(&self.scene)
        ))
    }
}

/// Encodes an image (display values in [0, 1]) as PNG, base64.
fn png_base64(image: &Image) -> Result<String> {
    Ok(base64::engine::general_purpose::STANDARD.encode(io::encode_png(image)?))
}

/// Side-by-side strip of images of equal height (e.g. ground truth | NeRF), separated by a
/// 2-pixel white gap. Grey images are shown as RGB.
pub fn side_by_side(images: &[&Image]) -> Image {
    let height = images.iter().map(|i| i.height).max().unwrap_or(0);
    let width: usize = images.iter().map(|i| i.width).sum::<usize>() + 2 * images.len().saturating_sub(1);
    let mut out = Image::new(width, height, 3);
    out.data.fill(1.0);
    let mut x0 = 0;
    for image in images {
        let rgb = image.to_rgb();
        for y in 0..rgb.height {
            for x in 0..rgb.width {
                let at = (y * width + x0 + x) * 3;
                out.data[at..at + 3].copy_from_slice(rgb.pixel(y, x));
            }
        }
        x0 += rgb.width + 2;
    }
    out
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Report {
        let mut tiny = Image::new(4, 3, 3);
        tiny.data.fill(0.5);
        Report {
            scene: "toy <loader>".into(),
            preset: "quick".into(),
            views: 24,
            width: 48,
            height: 48,
            spp: 64,
            components: vec![ComponentRow {
                component: "direct".into(),
                psnr: 31.234,
                ssim: 0.95,
                test_views: 12,
                train_seconds: 20.0,
                train_steps: 500,
            }],
            separation: None,
            stages: vec![StageTiming { name: "render".into(), seconds: 3.0, skipped: true }],
            total_seconds: 30.0,
            disk: vec![DiskUse {
                stage: "render".into(),
                path: "render".into(),
                bytes: 2_500_000,
                cube_bytes: Some(2_000_000),
                dense_cube_bytes: Some(20_000_000),
            }],
            commands: vec!["scene2nerf render a.xml -o out".into()],
            figures: vec![Figure { caption: "a figure".into(), image: tiny, file: "figures/a.png".into() }],
        }
    }

    #[test]
    fn the_report_is_self_contained_and_escapes_names() {
        let dir = tempfile::tempdir().unwrap();
        let report = sample();
        report.write(dir.path()).unwrap();
        let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
        assert!(html.contains("toy &lt;loader&gt;"));
        assert!(html.contains("data:image/png;base64,iVBORw0KGgo"), "PNG signature, base64");
        assert!(!html.contains("src=\"figures/"), "no external image references");
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.contains("| toy <loader> | direct | 31.23 | 0.950 | 12 |"));
        assert!(md.contains("| Lego | direct | 33.64 | 0.98 |"));
        assert!(md.contains("| render | render | 2.5 | cubes 2.0 MB (dense .npy would be 20.0 MB) |"), "{md}");
        assert!(dir.path().join("figures/a.png").exists());
        let metrics: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("metrics.json")).unwrap()).unwrap();
        assert_eq!(metrics["components"][0]["psnr"], 31.234);
    }

    #[test]
    fn side_by_side_places_images_with_a_gap() {
        let a = Image { width: 2, height: 1, channels: 1, data: vec![0.25, 0.25] };
        let b = Image { width: 1, height: 2, channels: 3, data: vec![0.0, 0.5, 1.0, 0.0, 0.5, 1.0] };
        let s = side_by_side(&[&a, &b]);
        assert_eq!((s.width, s.height), (5, 2));
        assert_eq!(s.pixel(0, 0), &[0.25, 0.25, 0.25]);
        assert_eq!(s.pixel(0, 2), &[1.0, 1.0, 1.0]);
        assert_eq!(s.pixel(1, 4), &[0.0, 0.5, 1.0]);
    }
}

//! The run report: `report.md`, a self-contained `report.html` (charts inline as SVG, images
//! embedded as base64 PNG, no external files), and `metrics.json` with the same numbers for
//! machines.
//!
//! The report is built from a plain [`Report`] that the pipeline fills from the stages' own
//! outputs; nothing here reads the stage folders, so the layout can be tested on its own.
//! Truth first (DESIGN.md): the Fig. 5 table scores each field's test-view renders against the
//! renderer's exact per-bounce split of the same views, then against the separated images it was
//! trained on; the separation table scores the separated images against the exact split.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use base64::Engine as _;
use serde::{Deserialize, Serialize};

use super::plot::escape;
use crate::io::{self, Image};

/// One row of the paper's Fig. 5 table: a component of one approach, scored over the test
/// views. The per-component approach trains a field on one separation method's images of that
/// component; the time-resolved approach trains one field on the cubes and renders both
/// components from it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ComponentRow {
    /// Which approach: [`FIELD_COMPONENTS`] or [`FIELD_TRANSIENT`].
    #[serde(default = "components_field")]
    pub field: String,
    /// "direct" or "indirect".
    pub component: String,
    /// The separation method whose images trained the field (its CLI name); for the
    /// time-resolved field, which trains on the cubes, [`NO_SEPARATION`].
    pub method: String,
    /// Against the renderer's exact split of the test views (`direct_gt.exr`/`indirect_gt.exr`).
    pub psnr_exact: f64,
    pub ssim_exact: f64,
    /// Against the separated test images (what the paper reports); None for the time-resolved
    /// field, which was not trained on separated images.
    pub psnr_separated: Option<f64>,
    pub ssim_separated: Option<f64>,
    /// The separated test images themselves against the exact split, at the same white level:
    /// the separation's own error where the field is scored (a field reproducing its training
    /// images exactly would score this); None for the time-resolved field.
    #[serde(default)]
    pub separated_psnr_exact: Option<f64>,
    pub test_views: usize,
    /// The training of the field this row's images come from (the time-resolved field's
    /// seconds and steps are those of its one field, which renders both components).
    pub train_seconds: f64,
    pub train_steps: u64,
}

/// [`ComponentRow::field`] of a field trained on one component's separated images.
pub const FIELD_COMPONENTS: &str = "per component";
/// [`ComponentRow::field`] of the time-resolved field (`train --transient`).
pub const FIELD_TRANSIENT: &str = "time-resolved";
/// [`ComponentRow::method`] of the time-resolved field.
pub const NO_SEPARATION: &str = "none (cubes)";

fn components_field() -> String {
    FIELD_COMPONENTS.into()
}

/// The time-resolved field's histogram metrics on the test views (means over views,
/// `nerf::transient::evaluate` defines them; cubes divided by the model's white level).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TransientRow {
    pub median_correlation: f64,
    pub relative_l1: f64,
    pub log_psnr: f64,
    pub arrival_error_bins: f64,
    pub test_views: usize,
    pub train_seconds: f64,
    pub train_steps: u64,
}

/// A field's mesh scored against the scene's own triangles (`nerf::mesh_score`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MeshRow {
    /// The field meshed ("direct", "time-resolved").
    pub field: String,
    /// The mesh file, relative to the run's folder.
    pub file: String,
    pub triangles: usize,
    /// Scene units; None when the mesh has no surface in the scored region.
    pub chamfer: Option<f64>,
    pub precision: f64,
    pub recall: f64,
    pub f_score: f64,
    /// The F-score's threshold (scene units) and the object's box diagonal it is a fraction of.
    pub threshold: f64,
    pub object_diagonal: f64,
    /// Samples on each surface.
    pub points: usize,
}

/// How well a separation matched the renderer's exact per-bounce split (mean over views).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeparationRow {
    pub method: String,
    pub direct_psnr: f64,
    pub indirect_psnr: f64,
    pub direct_ssim: f64,
    pub indirect_ssim: f64,
    /// Mean seconds a view (reading the cube, splitting, scoring, writing).
    pub seconds: f64,
}

/// A stage's timing.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageTiming {
    pub name: String,
    /// Wall-clock seconds (of the run that did the work, for a skipped stage).
    pub seconds: f64,
    /// CPU seconds of all the process's threads (`crate::clock`), when recorded.
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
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

/// What a figure shows.
#[derive(Clone, Debug)]
pub enum Graphic {
    /// A chart as a standalone SVG document (`plot::LineChart::svg`), inlined in the HTML.
    Svg(String),
    /// Display-encoded RGB pixels (values in [0, 1]), already enlarged to their display size;
    /// the HTML keeps the pixels square and sharp (`image-rendering: pixelated`).
    Raster(Image),
}

/// A figure with a caption.
#[derive(Clone, Debug)]
pub struct Figure {
    pub caption: String,
    pub graphic: Graphic,
    /// The file name it is saved under next to the report (`figures/psnr_vs_time.svg`, `.png`).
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
    /// The separation method the run's fields were trained on.
    pub method: String,
    /// Fig. 5 rows: the run's method first, then any other method trained for comparison.
    pub components: Vec<ComponentRow>,
    /// Each separation of the renders against the exact split, the run's method first.
    pub separation: Vec<SeparationRow>,
    /// The time-resolved field's histogram metrics, when it was trained.
    #[serde(default)]
    pub transient: Option<TransientRow>,
    /// Each field's mesh against the scene's triangles.
    #[serde(default)]
    pub meshes: Vec<MeshRow>,
    /// Sentences the pipeline adds under the Fig. 5 table (what was compared and why).
    pub notes: Vec<String>,
    pub stages: Vec<StageTiming>,
    pub total_seconds: f64,
    /// CPU seconds of the whole run (all threads; `crate::clock`).
    #[serde(default)]
    pub total_cpu_seconds: Option<f64>,
    /// The 1-minute load average when the run started and ended (Linux's /proc/loadavg), so a
    /// reader can tell a run timed on a busy machine.
    pub load_average: Option<(f64, f64)>,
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

/// The Fig. 5 table's header; both the Markdown and the HTML tables use it.
const FIG5_HEADER: [&str; 11] = [
    "scene",
    "field",
    "separation",
    "component",
    "PSNR vs exact (dB)",
    "SSIM vs exact",
    "PSNR vs separated (dB)",
    "SSIM vs separated",
    "separated images vs exact (dB)",
    "test views",
    "training",
];

/// The stage table: wall-clock and CPU seconds (on a shared machine the CPU seconds say what a
/// stage costs; on idle cores its wall time is about its CPU seconds over the cores it keeps busy).
const STAGE_HEADER: [&str; 4] = ["stage", "seconds", "CPU seconds", ""];

const TRANSIENT_HEADER: [&str; 2] = ["metric", "value"];

const TRANSIENT_NOTE: &str = "Means over the test views of the field's histograms against the rendered cubes \
    (nerf::transient::evaluate): the median over lit pixels of the Pearson correlation of a pixel's histogram with \
    the truth; Σ|y − x| / Σx over the cube; the PSNR of both cubes compressed by ln(1 + v/ε), ε = 10⁻³ of the white \
    level; and the mean over lit pixels of the distance between the two histograms' mean arrival bins.";

const MESH_HEADER: [&str; 8] = [
    "field",
    "mesh",
    "triangles",
    "Chamfer (scene units)",
    "Chamfer (% of diagonal)",
    "precision",
    "recall",
    "F-score",
];

const SEPARATION_HEADER: [&str; 6] =
    ["method", "direct PSNR (dB)", "indirect PSNR (dB)", "direct SSIM", "indirect SSIM", "seconds a view"];

impl Report {
    /// Writes `report.md`, `report.html`, `metrics.json` and the figures' files into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        for figure in &self.figures {
            let path = dir.join(&figure.file);
            match &figure.graphic {
                Graphic::Svg(svg) => io::write_bytes_atomic(&path, svg.as_bytes())?,
                Graphic::Raster(image) => io::write_png(&path, image)?,
            }
        }
        io::write_json_atomic(&dir.join("metrics.json"), self)?;
        io::write_bytes_atomic(&dir.join("report.md"), self.markdown().as_bytes())?;
        io::write_bytes_atomic(&dir.join("report.html"), self.html()?.as_bytes())?;
        Ok(())
    }

    /// The Fig. 5 table as plain text, for the terminal.
    pub fn summary_table(&self) -> String {
        let mut text = format!(
            "{:<16} {:<14} {:<21} {:<9} {:>15} {:>6} {:>19}\n",
            "scene", "field", "separation", "component", "PSNR vs exact", "SSIM", "PSNR vs separated"
        );
        for row in &self.components {
            let separated = row.psnr_separated.map_or_else(|| "-".to_string(), |v| format!("{v:.2} dB"));
            let _ = writeln!(
                text,
                "{:<16} {:<14} {:<21} {:<9} {:>12.2} dB {:>6.3} {:>19}",
                self.scene, row.field, row.method, row.component, row.psnr_exact, row.ssim_exact, separated
            );
        }
        if let Some(t) = &self.transient {
            let _ = writeln!(
                text,
                "time-resolved field: median histogram correlation {:.3}, relative L1 {:.3}, log PSNR {:.2} dB, \
                 arrival error {:.2} bins",
                t.median_correlation, t.relative_l1, t.log_psnr, t.arrival_error_bins
            );
        }
        for m in &self.meshes {
            let _ = writeln!(text, "mesh ({}): {}", m.field, Self::mesh_sentence(m));
        }
        for sep in &self.separation {
            let _ = writeln!(
                text,
                "separation ({}): direct {:.2} dB, indirect {:.2} dB against the exact split",
                sep.method, sep.direct_psnr, sep.indirect_psnr
            );
        }
        let _ = write!(text, "total {:.1} s", self.total_seconds);
        if let Some(cpu) = self.total_cpu_seconds {
            let _ = write!(text, " ({cpu:.1} CPU s)");
        }
        text
    }

    fn fig5_cells(&self, row: &ComponentRow) -> [String; 11] {
        let or_dash = |v: Option<f64>, digits: usize| v.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$}"));
        [
            self.scene.clone(),
            row.field.clone(),
            row.method.clone(),
            row.component.clone(),
            format!("{:.2}", row.psnr_exact),
            format!("{:.3}", row.ssim_exact),
            or_dash(row.psnr_separated, 2),
            or_dash(row.ssim_separated, 3),
            or_dash(row.separated_psnr_exact, 2),
            row.test_views.to_string(),
            format!("{} steps, {:.0} s", row.train_steps, row.train_seconds),
        ]
    }

    fn separation_cells(sep: &SeparationRow) -> [String; 6] {
        [
            sep.method.clone(),
            format!("{:.2}", sep.direct_psnr),
            format!("{:.2}", sep.indirect_psnr),
            format!("{:.3}", sep.direct_ssim),
            format!("{:.3}", sep.indirect_ssim),
            format!("{:.3}", sep.seconds),
        ]
    }

    fn transient_rows(t: &TransientRow) -> Vec<[String; 2]> {
        vec![
            ["median histogram correlation".into(), format!("{:.3}", t.median_correlation)],
            ["relative L1 of the cube".into(), format!("{:.3}", t.relative_l1)],
            ["PSNR of the log-compressed cube (dB)".into(), format!("{:.2}", t.log_psnr)],
            ["mean arrival error (bins)".into(), format!("{:.2}", t.arrival_error_bins)],
            ["test views".into(), t.test_views.to_string()],
            ["training".into(), format!("{} steps, {:.0} s", t.train_steps, t.train_seconds)],
        ]
    }

    fn mesh_cells(m: &MeshRow) -> [String; 8] {
        let chamfer = m.chamfer.map_or_else(|| "-".to_string(), |c| format!("{c:.4}"));
        let relative = m.chamfer.map_or_else(|| "-".to_string(), |c| format!("{:.2}", 100.0 * c / m.object_diagonal));
        [
            m.field.clone(),
            m.file.clone(),
            m.triangles.to_string(),
            chamfer,
            relative,
            format!("{:.3}", m.precision),
            format!("{:.3}", m.recall),
            format!("{:.3}", m.f_score),
        ]
    }

    fn mesh_sentence(m: &MeshRow) -> String {
        format!(
            "Chamfer {}, F-score {:.3} (precision {:.3}, recall {:.3}) at {:.4} scene units",
            m.chamfer.map_or_else(|| "- (no surface)".to_string(), |c| format!("{c:.4}")),
            m.f_score,
            m.precision,
            m.recall,
            m.threshold
        )
    }

    fn mesh_note(&self) -> Option<String> {
        let m = self.meshes.first()?;
        Some(format!(
            "Each mesh and the scene's own triangles are clipped to the object's box grown by a tenth of its diagonal \
             on every side and sampled uniformly by area ({} points each, seeded); Chamfer is the mean of the two directions' mean \
             nearest-surface distances (scene units, and as % of the object's box diagonal {:.4}); precision and \
             recall are the fractions of mesh and scene samples within {:.4} (1 % of that diagonal) of the other \
             surface. Surfaces no camera sees (under the object, say) count against recall.",
            m.points, m.object_diagonal, m.threshold
        ))
    }

    fn preamble(&self) -> String {
        format!(
            "Preset {}: {} views ({}×{} px, {} spp), even views train, odd views test; per-component fields \
             trained on the {} separation.",
            self.preset, self.views, self.width, self.height, self.spp, self.method
        )
    }

    /// The stage table's rows (see [`STAGE_HEADER`]), the run's total last.
    fn stage_rows(&self) -> Vec<[String; 4]> {
        let cpu = |c: Option<f64>| c.map_or_else(|| "-".to_string(), |c| format!("{c:.1}"));
        let mut rows: Vec<[String; 4]> = self
            .stages
            .iter()
            .map(|s| {
                let note = if s.skipped { "skipped (unchanged)" } else { "" };
                [s.name.clone(), format!("{:.1}", s.seconds), cpu(s.cpu_seconds), note.to_string()]
            })
            .collect();
        rows.push(["total".into(), format!("{:.1}", self.total_seconds), cpu(self.total_cpu_seconds), String::new()]);
        rows
    }

    fn load_note(&self) -> Option<String> {
        self.load_average.map(|(start, end)| {
            format!("Load average (1 min) {start:.1} at the start and {end:.1} at the end of the run.")
        })
    }

    /// The report as Markdown (figures linked as files next to it).
    pub fn markdown(&self) -> String {
        let mut md = String::new();
        let _ = writeln!(md, "# scene2nerf report: {}\n", self.scene);
        let _ = writeln!(md, "{}\n", self.preamble());
        md.push_str("## Fig. 5: the fields on the test views\n\n");
        md.push_str(&md_table(&FIG5_HEADER, self.components.iter().map(|r| self.fig5_cells(r))));
        for note in &self.notes {
            let _ = writeln!(md, "\n{note}");
        }
        md.push_str(
            "\nThe paper's Fig. 5 for comparison (other scenes, 100 test views, against separated images):\n\n",
        );
        md.push_str(&md_table(
            &["scene", "component", "PSNR (dB)", "SSIM"],
            PAPER_TABLE.iter().map(|(s, c, p, q)| [s.to_string(), c.to_string(), format!("{p:.2}"), format!("{q:.2}")]),
        ));
        if !self.separation.is_empty() {
            md.push_str("\n## Separation against the renderer's exact split\n\n");
            md.push_str(&md_table(&SEPARATION_HEADER, self.separation.iter().map(Self::separation_cells)));
        }
        if let Some(t) = &self.transient {
            md.push_str("\n## The time-resolved field's histograms on the test views\n\n");
            md.push_str(&md_table(&TRANSIENT_HEADER, Self::transient_rows(t).into_iter()));
            let _ = writeln!(md, "\n{TRANSIENT_NOTE}");
        }
        if !self.meshes.is_empty() {
            md.push_str("\n## Meshes against the scene's triangles\n\n");
            md.push_str(&md_table(&MESH_HEADER, self.meshes.iter().map(Self::mesh_cells)));
            if let Some(note) = self.mesh_note() {
                let _ = writeln!(md, "\n{note}");
            }
        }
        md.push_str("\n## Stages\n\n");
        md.push_str(&md_table(&STAGE_HEADER, self.stage_rows().into_iter()));
        if let Some(note) = self.load_note() {
            let _ = writeln!(md, "\n{note}");
        }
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

    /// The report as one HTML file with every figure embedded.
    pub fn html(&self) -> Result<String> {
        let mut body = String::new();
        let _ = write!(body, "<h1>scene2nerf report: {}</h1>", escape(&self.scene));
        let _ = write!(body, "<p>{}</p>", escape(&self.preamble()));
        body.push_str("<h2>Fig. 5: the fields on the test views</h2>");
        body.push_str(&html_table(&FIG5_HEADER, self.components.iter().map(|r| self.fig5_cells(r))));
        for note in &self.notes {
            let _ = write!(body, "<p>{}</p>", escape(note));
        }
        body.push_str("<p>The paper's Fig. 5 for comparison (other scenes, against separated images):</p>");
        body.push_str(&html_table(
            &["scene", "component", "PSNR (dB)", "SSIM"],
            PAPER_TABLE.iter().map(|(s, c, p, q)| [s.to_string(), c.to_string(), format!("{p:.2}"), format!("{q:.2}")]),
        ));
        if !self.separation.is_empty() {
            body.push_str("<h2>Separation against the renderer's exact split</h2>");
            body.push_str(&html_table(&SEPARATION_HEADER, self.separation.iter().map(Self::separation_cells)));
        }
        if let Some(t) = &self.transient {
            body.push_str("<h2>The time-resolved field's histograms on the test views</h2>");
            body.push_str(&html_table(&TRANSIENT_HEADER, Self::transient_rows(t).into_iter()));
            let _ = write!(body, "<p>{}</p>", escape(TRANSIENT_NOTE));
        }
        if !self.meshes.is_empty() {
            body.push_str("<h2>Meshes against the scene's triangles</h2>");
            body.push_str(&html_table(&MESH_HEADER, self.meshes.iter().map(Self::mesh_cells)));
            if let Some(note) = self.mesh_note() {
                let _ = write!(body, "<p>{}</p>", escape(&note));
            }
        }
        body.push_str("<h2>Stages</h2>");
        body.push_str(&html_table(&STAGE_HEADER, self.stage_rows().into_iter()));
        if let Some(note) = self.load_note() {
            let _ = write!(body, "<p>{}</p>", escape(&note));
        }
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
        if !self.figures.is_empty() {
            body.push_str("<h2>Figures</h2>");
        }
        for figure in &self.figures {
            body.push_str("<figure>");
            match &figure.graphic {
                // An SVG document is valid inline HTML5 once its XML prolog, if any, is gone.
                Graphic::Svg(svg) => body.push_str(svg.trim_start_matches(|c| c != '<').trim()),
                Graphic::Raster(image) => {
                    let _ = write!(
                        body,
                        "<img alt=\"{}\" width=\"{}\" height=\"{}\" src=\"data:image/png;base64,{}\">",
                        escape(&figure.caption),
                        image.width,
                        image.height,
                        png_base64(image)?
                    );
                }
            }
            let _ = write!(body, "<figcaption>{}</figcaption></figure>", escape(&figure.caption));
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
             body{{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.4}}\
             table{{border-collapse:collapse;margin:1em 0}}\
             td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}\
             td:first-child,th:first-child{{text-align:left}}th{{background:#f3f3f3}}figure{{margin:1.5em 0}}\
             img{{max-width:100%;height:auto;image-rendering:pixelated}}svg{{max-width:100%;height:auto}}\
             figcaption{{color:#555;font-size:90%;max-width:760px}}\
             pre{{background:#f6f6f6;padding:1em;overflow-x:auto}}</style></head><body>{body}</body></html>\n",
            escape(&self.scene)
        ))
    }
}

/// A Markdown table (cells escaped for `|`).
fn md_table<const N: usize>(header: &[&str], rows: impl Iterator<Item = [String; N]>) -> String {
    let cell = |c: &str| c.replace('|', "\\|");
    let mut md = format!("| {} |\n|{}\n", header.join(" | "), "---|".repeat(header.len()));
    for row in rows {
        let cells: Vec<String> = row.iter().map(|c| cell(c)).collect();
        let _ = writeln!(md, "| {} |", cells.join(" | "));
    }
    md
}

/// An HTML table with a header row; the last row of the stage table is a plain row too.
fn html_table<const N: usize>(header: &[&str], rows: impl Iterator<Item = [String; N]>) -> String {
    let mut html = String::from("<table><tr>");
    for h in header {
        let _ = write!(html, "<th>{}</th>", escape(h));
    }
    html.push_str("</tr>");
    for row in rows {
        html.push_str("<tr>");
        for c in &row {
            let _ = write!(html, "<td>{}</td>", escape(c));
        }
        html.push_str("</tr>");
    }
    html.push_str("</table>");
    html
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::plot::{LineChart, Series, PALETTE};

    fn row(component: &str, method: &str, psnr_exact: f64, psnr_separated: f64) -> ComponentRow {
        ComponentRow {
            field: FIELD_COMPONENTS.into(),
            component: component.into(),
            method: method.into(),
            psnr_exact,
            ssim_exact: 0.95,
            psnr_separated: Some(psnr_separated),
            ssim_separated: Some(0.96),
            separated_psnr_exact: Some(psnr_exact - 0.5),
            test_views: 12,
            train_seconds: 20.0,
            train_steps: 500,
        }
    }

    fn sample() -> Report {
        let mut tiny = Image::new(4, 3, 3);
        tiny.data.fill(0.5);
        let chart = LineChart {
            title: "PSNR against time".into(),
            x_label: "training time (s)".into(),
            y_label: "PSNR (dB)".into(),
            series: vec![Series { name: "direct".into(), points: vec![(0.0, 10.0), (5.0, 20.0)], color: PALETTE[0] }],
            ..Default::default()
        };
        Report {
            scene: "toy <loader>".into(),
            preset: "quick".into(),
            views: 24,
            width: 48,
            height: 48,
            spp: 64,
            method: "first-return".into(),
            components: vec![row("direct", "first-return", 31.234, 32.5), row("direct", "peak-window", 27.5, 33.0)],
            separation: vec![SeparationRow {
                method: "first-return".into(),
                direct_psnr: 35.0,
                indirect_psnr: 30.0,
                direct_ssim: 0.99,
                indirect_ssim: 0.9,
                seconds: 1.5,
            }],
            transient: None,
            meshes: Vec::new(),
            notes: vec!["The paper's fields were trained too.".into()],
            stages: vec![StageTiming { name: "render".into(), seconds: 3.0, cpu_seconds: Some(5.5), skipped: true }],
            total_seconds: 30.0,
            total_cpu_seconds: Some(50.3),
            load_average: Some((1.5, 2.25)),
            disk: vec![DiskUse {
                stage: "render".into(),
                path: "render".into(),
                bytes: 2_500_000,
                cube_bytes: Some(2_000_000),
                dense_cube_bytes: Some(20_000_000),
            }],
            commands: vec!["scene2nerf render a.xml -o out".into()],
            figures: vec![
                Figure {
                    caption: "a chart".into(),
                    graphic: Graphic::Svg(chart.svg(400, 200)),
                    file: "figures/a.svg".into(),
                },
                Figure { caption: "an image".into(), graphic: Graphic::Raster(tiny), file: "figures/b.png".into() },
            ],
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
        assert!(html.contains("<svg xmlns=\"http://www.w3.org/2000/svg\""), "the chart inline");
        assert!(!html.contains("src=\"figures/"), "no external image references");
        // The raster keeps its size in the page, drawn with square pixels.
        assert!(html.contains("width=\"4\" height=\"3\"") && html.contains("image-rendering:pixelated"));
        assert!(html.contains("Load average (1 min) 1.5 at the start and 2.2 at the end"), "{html}");
        assert!(dir.path().join("figures/a.svg").exists() && dir.path().join("figures/b.png").exists());
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.contains("| render | render | 2.5 | cubes 2.0 MB (dense .npy would be 20.0 MB) |"), "{md}");
        let metrics: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("metrics.json")).unwrap()).unwrap();
        assert_eq!(metrics["components"][0]["psnr_exact"], 31.234);
        assert_eq!(metrics["components"][1]["method"], "peak-window");
        assert_eq!(metrics["separation"][0]["indirect_psnr"], 30.0);
    }

    #[test]
    fn fig5_puts_the_exact_split_first_and_both_methods_side_by_side() {
        let md = sample().markdown();
        let header = md.lines().find(|l| l.starts_with("| scene | field | separation |")).unwrap();
        let exact = header.find("PSNR vs exact").unwrap();
        assert!(exact < header.find("PSNR vs separated").unwrap(), "{header}");
        assert!(header.find("PSNR vs separated").unwrap() < header.find("separated images vs exact").unwrap());
        assert!(md.contains(
            "| toy <loader> | per component | first-return | direct | 31.23 | 0.950 | 32.50 | 0.960 | 30.73 | 12 | 500 steps, 20 s |"
        ));
        assert!(md.contains("| toy <loader> | per component | peak-window | direct | 27.50 |"));
        // The notes follow the table; the paper's own numbers follow them.
        let at = |needle: &str| md.find(needle).unwrap_or_else(|| panic!("{needle:?} missing:\n{md}"));
        assert!(at("| peak-window | direct") < at("The paper's fields were trained too."));
        assert!(at("The paper's fields were trained too.") < at("| Lego | direct | 33.64 | 0.98 |"));
        assert!(at("| first-return | 35.00 | 30.00 | 0.990 | 0.900 | 1.500 |") < at("## Stages"));
        assert!(
            md.contains("| render | 3.0 | 5.5 | skipped (unchanged) |") && md.contains("| total | 30.0 | 50.3 |  |")
        );
        assert!(md.contains("![a chart](figures/a.svg)"));
        let text = sample().summary_table();
        assert!(text.contains("first-return") && text.contains("31.23 dB") && text.contains("32.50 dB"), "{text}");
    }

    #[test]
    fn the_time_resolved_field_and_the_meshes_have_their_own_rows() {
        let mut report = sample();
        report.components.push(ComponentRow {
            field: FIELD_TRANSIENT.into(),
            method: NO_SEPARATION.into(),
            psnr_separated: None,
            ssim_separated: None,
            separated_psnr_exact: None,
            ..row("direct", "", 29.5, 0.0)
        });
        report.transient = Some(TransientRow {
            median_correlation: 0.9512,
            relative_l1: 0.25,
            log_psnr: 31.0,
            arrival_error_bins: 0.75,
            test_views: 12,
            train_seconds: 20.0,
            train_steps: 400,
        });
        let mesh = |field: &str, chamfer: Option<f64>, f_score: f64| MeshRow {
            field: field.into(),
            file: format!("mesh_{field}.ply"),
            triangles: 10,
            chamfer,
            precision: f_score,
            recall: f_score,
            f_score,
            threshold: 0.02,
            object_diagonal: 2.0,
            points: 1000,
        };
        report.meshes = vec![mesh("direct", Some(0.05), 0.5), mesh("time-resolved", None, 0.0)];
        let md = report.markdown();
        // The time-resolved field never saw separated images: dashes, not a made-up score.
        assert!(
            md.contains("| toy <loader> | time-resolved | none (cubes) | direct | 29.50 | 0.950 | - | - | - | 12 |"),
            "{md}"
        );
        assert!(md.contains("| median histogram correlation | 0.951 |"), "{md}");
        // 0.05 of a diagonal of 2 is 2.5 %; a mesh with no surface has no Chamfer distance.
        assert!(md.contains("| direct | mesh_direct.ply | 10 | 0.0500 | 2.50 | 0.500 | 0.500 | 0.500 |"), "{md}");
        assert!(md.contains("| time-resolved | mesh_time-resolved.ply | 10 | - | - | 0.000 |"), "{md}");
        let html = report.html().unwrap();
        assert!(html.contains("<h2>Meshes against the scene's triangles</h2>"), "{html}");
        let text = report.summary_table();
        assert!(
            text.contains("median histogram correlation 0.951") && text.contains("mesh (direct): Chamfer 0.0500"),
            "{text}"
        );
    }

    #[test]
    fn stages_show_wall_and_cpu_seconds() {
        // The sample's render stage: 3.0 s wall, 5.5 CPU s, skipped; the run: 30 s, 50.3 CPU s.
        let mut report = sample();
        let md = report.markdown();
        assert!(md.contains("| stage | seconds | CPU seconds |  |"), "{md}");
        assert!(md.contains("| render | 3.0 | 5.5 | skipped (unchanged) |"), "{md}");
        assert!(md.contains("| total | 30.0 | 50.3 |  |"), "{md}");
        let html = report.html().unwrap();
        assert!(html.contains("<td>render</td><td>3.0</td><td>5.5</td>"), "{html}");
        // A stage record from before CPU seconds were kept shows a dash, not a made-up number.
        report.stages[0].cpu_seconds = None;
        assert!(report.markdown().contains("| render | 3.0 | - | skipped (unchanged) |"));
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

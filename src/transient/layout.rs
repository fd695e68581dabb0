//! Reading a render folder (the layout `render/mod.rs` documents) as the separation and SPAD
//! stages need it: the film (width, height, temporal_bins, start_opl, bin_width_opl), the views
//! and, for SPAD output, the sensor parameters `spad` added.
//!
//! Only the keys this stage uses are required; everything else in render.json is kept verbatim
//! in [`RenderDir::json`] so that `spad` can copy it forward with its own section added.
//! A view is complete when its `view.json` exists (the renderer writes it last).

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::cube;
use super::spad::SensorRecord;

/// The render.json file name inside a render folder.
pub const RENDER_JSON: &str = "render.json";

/// One view of a render.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    pub index: usize,
    pub name: String,
    /// The view's folder, relative to the render folder as render.json gives it.
    pub dir: String,
}

/// A render folder, checked.
#[derive(Clone, Debug)]
pub struct RenderDir {
    pub root: PathBuf,
    pub width: usize,
    pub height: usize,
    pub temporal_bins: usize,
    pub start_opl: f64,
    pub bin_width_opl: f64,
    pub views: Vec<View>,
    /// The SPAD sensor that recorded the histograms, when `scene2nerf spad` wrote this folder.
    pub sensor: Option<SensorRecord>,
    /// The whole render.json as read.
    pub json: Value,
}

#[derive(Deserialize)]
struct ViewJson {
    index: usize,
    name: Option<String>,
    dir: String,
}

impl RenderDir {
    /// Reads and checks `root/render.json`.
    pub fn open(root: &Path) -> Result<RenderDir> {
        let path = root.join(RENDER_JSON);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "reading {} (is {} a render folder written by `scene2nerf render`?)",
                path.display(),
                root.display()
            )
        })?;
        let json: Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        Self::from_json(root, json).with_context(|| format!("in {}", path.display()))
    }

    fn from_json(root: &Path, json: Value) -> Result<RenderDir> {
        let count = |key: &str| -> Result<usize> {
            let v = json.get(key).with_context(|| format!("missing key `{key}`"))?;
            let n = v.as_u64().with_context(|| format!("`{key}` must be a positive integer, found {v}"))?;
            ensure!(n > 0, "`{key}` must be a positive integer, found 0");
            Ok(n as usize)
        };
        let real = |key: &str| -> Result<f64> {
            let v = json.get(key).with_context(|| format!("missing key `{key}`"))?;
            let x = v.as_f64().with_context(|| format!("`{key}` must be a number, found {v}"))?;
            ensure!(x.is_finite(), "`{key}` must be finite, found {x}");
            Ok(x)
        };
        let (width, height, temporal_bins) = (count("width")?, count("height")?, count("temporal_bins")?);
        // Separation and the SPAD model hold one view's cube whole.
        crate::limits::IMAGE_SIDE.check(width.max(height) as u64, "`width`/`height`")?;
        crate::limits::TEMPORAL_BINS.check(temporal_bins as u64, "`temporal_bins`")?;
        crate::limits::check_memory(
            format!("a view's cube ({width}×{height}×{temporal_bins} float32)"),
            &[width as u64, height as u64, temporal_bins as u64],
            4,
        )?;
        let (start_opl, bin_width_opl) = (real("start_opl")?, real("bin_width_opl")?);
        ensure!(bin_width_opl > 0.0, "`bin_width_opl` must be positive, found {bin_width_opl}");
        let list = json.get("views").and_then(Value::as_array).context("missing array `views`")?;
        let mut views = Vec::with_capacity(list.len());
        for (i, v) in list.iter().enumerate() {
            let parsed: ViewJson = serde_json::from_value(v.clone())
                .with_context(|| format!("views[{i}]: expected {{index, name, dir, ...}}"))?;
            ensure!(
                !parsed.dir.is_empty() && !Path::new(&parsed.dir).is_absolute() && !parsed.dir.contains(".."),
                "views[{i}]: `dir` must be a folder inside the render folder, found {:?}",
                parsed.dir
            );
            let name = parsed.name.filter(|n| !n.is_empty()).unwrap_or_else(|| parsed.dir.clone());
            views.push(View { index: parsed.index, name, dir: parsed.dir });
        }
        ensure!(!views.is_empty(), "`views` is empty: nothing to process");
        let mut dirs: Vec<&str> = views.iter().map(|v| v.dir.as_str()).collect();
        dirs.sort_unstable();
        if let Some(w) = dirs.windows(2).find(|w| w[0] == w[1]) {
            bail!("two views share the folder {:?}", w[0]);
        }
        let sensor = match json.get("spad") {
            Some(v) => Some(serde_json::from_value(v.clone()).context("the `spad` section")?),
            None => None,
        };
        Ok(RenderDir {
            root: root.to_path_buf(),
            width,
            height,
            temporal_bins,
            start_opl,
            bin_width_opl,
            views,
            sensor,
            json,
        })
    }

    /// A view's folder.
    pub fn view_dir(&self, view: &View) -> PathBuf {
        self.root.join(&view.dir)
    }

    /// (H, W, T) as render.json gives them.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.height, self.width, self.temporal_bins)
    }

    /// Drops the views whose render is not complete yet (no view.json) and returns their names:
    /// `separate --complete-only` processes the finished part of a render still running (as
    /// slices on a cluster). Fails when no view is complete.
    pub fn drop_incomplete(&mut self) -> Result<Vec<String>> {
        let (done, pending): (Vec<View>, Vec<View>) =
            self.views.drain(..).partition(|v| self.root.join(&v.dir).join("view.json").is_file());
        ensure!(!done.is_empty(), "no view of {} is complete yet (none has a view.json)", self.root.display());
        self.views = done;
        Ok(pending.into_iter().map(|v| v.name).collect())
    }

    /// Checks, before any output is written, that every view is complete and that its
    /// cube (`transient.cube` or `transient.npy`) has the promised shape, from its header and
    /// index alone.
    pub fn check_views(&self) -> Result<()> {
        for view in &self.views {
            let dir = self.view_dir(view);
            ensure!(
                dir.join("view.json").is_file(),
                "view {}: {} has no view.json, so its render is incomplete; finish the render first",
                view.name,
                dir.display()
            );
            let path = cube::view_cube(&dir, &view.name)?;
            cube::CubeReader::open(&path, &view.name)?.expect_dims(self.dims())?;
        }
        Ok(())
    }
}

/// What a stage writes per view to say it finished: its options (so a re-run with other options
/// redoes the view) and what it measured.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Done<T> {
    pub options: Value,
    pub result: T,
}

/// The finished record of a view, when it exists and was made with `options`.
pub fn read_done<T: for<'de> Deserialize<'de>>(path: &Path, options: &Value) -> Option<T> {
    let text = std::fs::read_to_string(path).ok()?;
    let done: Done<T> = serde_json::from_str(&text).ok()?;
    (done.options == *options).then_some(done.result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn minimal() -> Value {
        json!({"width": 4, "height": 3, "temporal_bins": 10, "start_opl": 1.0, "bin_width_opl": 0.1,
               "views": [{"index": 0, "name": "a", "dir": "view_0000", "transform_matrix": []}],
               "renderer": {"anything": "kept"}})
    }

    #[test]
    fn reads_the_keys_it_needs_and_keeps_the_rest() {
        let dir = RenderDir::from_json(Path::new("/r"), minimal()).unwrap();
        assert_eq!(dir.dims(), (3, 4, 10));
        assert_eq!(dir.views[0], View { index: 0, name: "a".into(), dir: "view_0000".into() });
        assert_eq!(dir.json["renderer"]["anything"], "kept");
        assert!(dir.sensor.is_none());
    }

    #[test]
    fn names_the_missing_or_wrong_key() {
        for (key, bad, want) in [
            ("width", json!(null), "`width`"),
            ("bin_width_opl", json!(-1.0), "`bin_width_opl` must be positive"),
            ("views", json!([]), "`views` is empty"),
            ("views", json!([{"index": 0, "dir": "../x"}]), "inside the render folder"),
            ("views", json!([{"index": 0, "dir": "a"}, {"index": 1, "dir": "a"}]), "share the folder"),
        ] {
            let mut j = minimal();
            j[key] = bad;
            let err = format!("{:#}", RenderDir::from_json(Path::new("/r"), j).unwrap_err());
            assert!(err.contains(want), "{key}: {err}");
        }
    }
}

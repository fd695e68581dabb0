//! What `export --format nerfstudio` and `convert --to nerfstudio` write, loaded by nerfstudio's
//! own parser (nerfstudio 1.1.5's `nerfstudio-data`, the one `ns-train nerfacto --data DIR`
//! uses): the split is ours, every image is there, and the poses are ours.
//!
//! The tests need a Python with nerfstudio: `SCENE2NERF_NERFSTUDIO_PYTHON`, else
//! `~/.cache/scene2nerf/nerfstudio-venv/bin/python` (what `.ci/run` installs). Without one they
//! print `SKIPPED` and why.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use crate::util::{fixture, run_ok, scene2nerf};

/// Loads the dataset folder argv[1] with nerfstudio's parser for the train, val and test
/// splits, once without any normalisation and once with nerfstudio's defaults, and prints
/// each split's image paths (relative to the folder), camera-to-world poses (3×4) and the
/// normalisation nerfstudio applied. argv[2] = "1" fixes the downscale factor, for datasets
/// without images (nerfstudio otherwise opens the first image to choose it).
const PARSER_SCRIPT: &str = r#"
import json, sys
from pathlib import Path
from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig
data = Path(sys.argv[1])
extra = {'downscale_factor': 1} if sys.argv[2] == '1' else {}
out = {}
for mode, options in [('raw', dict(orientation_method='none', center_method='none', auto_scale_poses=False)),
                      ('default', {})]:
    parser = NerfstudioDataParserConfig(data=data, **options, **extra).setup()
    for split in ['train', 'val', 'test']:
        o = parser.get_dataparser_outputs(split=split)
        out[mode + '/' + split] = {
            'files': [str(Path(f).relative_to(data)) for f in o.image_filenames],
            'poses': o.cameras.camera_to_worlds.double().tolist(),
            'transform': o.dataparser_transform.double().tolist(),
            'scale': float(o.dataparser_scale),
        }
print(json.dumps(out))
"#;

/// The Python that can import nerfstudio, or None after saying why the test skips.
fn nerfstudio_python() -> Option<PathBuf> {
    let python = std::env::var_os("SCENE2NERF_NERFSTUDIO_PYTHON").map(PathBuf::from).or_else(|| {
        let home = std::env::var_os("HOME")?;
        Some(Path::new(&home).join(".cache/scene2nerf/nerfstudio-venv/bin/python")).filter(|p| p.exists())
    });
    let Some(python) = python else {
        eprintln!("SKIPPED: no nerfstudio Python (set SCENE2NERF_NERFSTUDIO_PYTHON; .ci/run installs one)");
        return None;
    };
    let check = Command::new(&python).args(["-c", "import nerfstudio.data.dataparsers.nerfstudio_dataparser"]).output();
    match check {
        Ok(o) if o.status.success() => Some(python),
        Ok(o) => {
            eprintln!(
                "SKIPPED: {} cannot import nerfstudio's dataparser: {}",
                python.display(),
                String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")
            );
            None
        }
        Err(e) => {
            eprintln!("SKIPPED: cannot run {}: {e}", python.display());
            None
        }
    }
}

fn parse_with_nerfstudio(python: &Path, data: &Path, without_images: bool) -> Value {
    let out = Command::new(python)
        .arg("-c")
        .arg(PARSER_SCRIPT)
        .arg(data)
        .arg(if without_images { "1" } else { "0" })
        .output()
        .expect("running Python");
    assert!(
        out.status.success(),
        "nerfstudio's parser failed on {}:\n{}",
        data.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or("")).expect("the parser's JSON")
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

/// A 4×4 row-major matrix from JSON rows (3 or 4 of them; a missing last row is (0, 0, 0, 1)).
fn matrix(rows: &Value) -> [[f64; 4]; 4] {
    let mut m = [[0.0, 0.0, 0.0, 0.0], [0.0; 4], [0.0; 4], [0.0, 0.0, 0.0, 1.0]];
    for (r, row) in rows.as_array().unwrap().iter().enumerate() {
        for (c, v) in row.as_array().unwrap().iter().enumerate() {
            m[r][c] = v.as_f64().unwrap();
        }
    }
    m
}

/// Six cameras on a ring around the corner fixture, in Mitsuba's 15-number format.
fn ring_poses(dir: &Path) -> PathBuf {
    let mut text = String::from("# origin target up fov near far w h axis\n");
    for i in 0..6 {
        let a = i as f64 * std::f64::consts::TAU / 6.0 + 0.3;
        text +=
            &format!("{} 2.2 {}  0.7 0.7 0.7  0 1 0  40 0.01 100 8 6 0\n", 0.7 + 4.0 * a.cos(), 0.7 + 4.0 * a.sin());
    }
    let path = dir.join("ring.txt");
    fs::write(&path, text).unwrap();
    path
}

/// Checks one split as nerfstudio parsed it against `expected` (file path, our camera-to-world).
/// `raw`: no normalisation, so the poses are ours up to nerfstudio's float32 (about 1e-7
/// relative; poses here are within 5 units, so 1e-5 absolute holds). `default`: nerfstudio's
/// orientation, centring and scale, whose transform T and scale s it reports, so its poses must
/// be s·(T·ours) for the translation and T·ours for the rotation, to the same precision.
fn check_split(parsed: &Value, split: &str, expected: &[(String, [[f64; 4]; 4])]) {
    for mode in ["raw", "default"] {
        let got = &parsed[format!("{mode}/{split}")];
        let files: Vec<&str> = got["files"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
        let want: Vec<&str> = expected.iter().map(|(f, _)| f.as_str()).collect();
        assert_eq!(files, want, "{mode}/{split}: nerfstudio's images for the split");
        let t = matrix(&got["transform"]);
        let s = got["scale"].as_f64().unwrap();
        if mode == "raw" {
            assert_eq!((t, s), (matrix(&serde_json::json!([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])), 1.0));
        }
        for ((file, ours), theirs) in expected.iter().zip(got["poses"].as_array().unwrap()) {
            let theirs = matrix(theirs);
            for r in 0..3 {
                for c in 0..4 {
                    let mut v: f64 = (0..4).map(|k| t[r][k] * ours[k][c]).sum();
                    if c == 3 {
                        v *= s;
                    }
                    assert!(
                        (theirs[r][c] - v).abs() < 1e-5,
                        "{mode}/{split} {file}: [{r}][{c}] {} vs {v}",
                        theirs[r][c]
                    );
                }
            }
        }
    }
}

#[test]
fn exported_datasets_load_in_nerfstudio_with_our_split_and_poses() {
    let Some(python) = nerfstudio_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let poses = ring_poses(tmp.path());
    let scene = fixture("mitsuba/corner/corner.xml");
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).arg("--poses").arg(&poses).args([
        "-o",
        "work/render",
        "--spp",
        "4",
        // A window of our own: the fixture's film starts at OPL 6, past this ring's nearest paths.
        "--bins",
        "64",
        "--start",
        "0",
        "--bin-width",
        "0.5",
        "--no-error-vs-time",
        "--no-progress",
    ]));
    run_ok(scene2nerf(tmp.path()).args(["separate", "work/render", "-o", "work/separate"]));
    run_ok(scene2nerf(tmp.path()).args(["export", "work", "--format", "nerfstudio", "-o", "ns"]));

    let views = read_json(&tmp.path().join("work/render/render.json"))["views"].as_array().unwrap().clone();
    assert_eq!(views.len(), 6);
    let expected = |parity: usize, folder: &str| -> Vec<(String, [[f64; 4]; 4])> {
        views
            .iter()
            .skip(parity)
            .step_by(2)
            .map(|v| {
                let name = scene2nerf::converters::nerf::frame_name(v["name"].as_str().unwrap());
                (format!("{folder}/{name}.png"), matrix(&v["transform_matrix"]))
            })
            .collect()
    };
    for component in ["direct", "indirect"] {
        let data = tmp.path().join("ns").join(component);
        let parsed = parse_with_nerfstudio(&python, &data, false);
        check_split(&parsed, "train", &expected(0, "train"));
        // nerfstudio evaluates on `val` while training and on `test` in ns-eval: both are our
        // test views, the odd ones.
        check_split(&parsed, "val", &expected(1, "test"));
        check_split(&parsed, "test", &expected(1, "test"));
    }
}

#[test]
fn converted_split_loads_in_nerfstudio_as_given() {
    let Some(python) = nerfstudio_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let poses = ring_poses(tmp.path());
    run_ok(scene2nerf(tmp.path()).arg("convert").arg(&poses).args([
        "--to",
        "nerfstudio",
        "--split-every",
        "3",
        "-o",
        "ds",
    ]));
    let data = tmp.path().join("ds");
    assert!(!data.join("transforms_train.json").exists());
    let cameras = scene2nerf::converters::formats::read(
        &poses,
        scene2nerf::converters::formats::Format::MitsubaVec,
        &Default::default(),
    )
    .unwrap();
    let expected = |pick: &dyn Fn(usize) -> bool, folder: &str| -> Vec<(String, [[f64; 4]; 4])> {
        cameras
            .iter()
            .enumerate()
            .filter(|(i, _)| pick(*i))
            .map(|(_, c)| {
                let name = scene2nerf::converters::nerf::frame_name(&c.name);
                let m = c.world_from_camera;
                let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|col| m.col(col)[r]));
                (format!("{folder}/{name}.png"), rows)
            })
            .collect()
    };
    let parsed = parse_with_nerfstudio(&python, &data, true);
    check_split(&parsed, "train", &expected(&|i| i % 3 == 0, "train"));
    check_split(&parsed, "val", &expected(&|i| i % 3 != 0, "test"));
    check_split(&parsed, "test", &expected(&|i| i % 3 != 0, "test"));
}

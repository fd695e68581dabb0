//! `scene2nerf run` end to end, its resumption, and `scene2nerf export` against the schemas
//! of the tools it writes for.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::util::{run_err, run_ok, scene2nerf};

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A small run: 12 views of 24×24, short training. Small enough to run twice in a test.
fn small_run(dir: &Path, out: &str) -> Command {
    let mut cmd = scene2nerf(dir);
    cmd.args([
        "run", "--quick", "-o", out, "--views", "12", "--width", "24", "--height", "24", "--spp", "16", "--steps",
        "120", "--quiet",
    ]);
    cmd
}

/// The Fig. 5 row of the run's own method for a component.
fn row<'a>(metrics: &'a Value, name: &str) -> &'a Value {
    metrics["components"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["component"] == name && r["method"] == metrics["method"])
        .unwrap_or_else(|| panic!("no {name} row"))
}

/// (PSNR, SSIM) against the renderer's exact split.
fn component(metrics: &Value, name: &str) -> (f64, f64) {
    let row = row(metrics, name);
    (row["psnr_exact"].as_f64().unwrap(), row["ssim_exact"].as_f64().unwrap())
}

#[test]
fn run_quick_end_to_end_on_the_bundled_scene() {
    let dir = tempfile::tempdir().unwrap();
    let out = run_ok(scene2nerf(dir.path()).args(["run", "--quick", "-o", "quick", "--quiet"]));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("direct"), "{stdout}");
    let run = dir.path().join("quick");
    let metrics = read_json(&run.join("metrics.json"));
    let (direct_psnr, direct_ssim) = component(&metrics, "direct");
    let (indirect_psnr, indirect_ssim) = component(&metrics, "indirect");
    for v in [direct_psnr, direct_ssim, indirect_psnr, indirect_ssim] {
        assert!(v.is_finite(), "{metrics:#}");
    }
    // The paper's finding: the direct field is reconstructed better than the indirect one.
    assert!(direct_psnr > indirect_psnr, "direct {direct_psnr} dB vs indirect {indirect_psnr} dB");
    // Thresholds: a field that learned nothing renders black, which scores the "black
    // baseline" PSNR of each test set; the quick preset's short training must beat it clearly
    // (by 3 dB, a factor of two in MSE) on both components, against its training images.
    for name in ["direct", "indirect"] {
        let psnr = row(&metrics, name)["psnr_separated"].as_f64().unwrap();
        let baseline = black_baseline_psnr(&run.join("datasets").join(name));
        assert!(psnr >= baseline + 3.0, "{name}: {psnr:.2} dB vs black baseline {baseline:.2} dB");
    }
    // The run's method and the paper's, both separations scored against the exact split.
    let sep = metrics["separation"].as_array().unwrap();
    assert_eq!(sep[0]["method"], metrics["method"]);
    assert_eq!(sep[1]["method"], "peak-window");
    assert!(sep.iter().all(|s| s["direct_psnr"].as_f64().unwrap().is_finite()));
    for file in [
        "report.md",
        "report.html",
        "mesh_direct.ply",
        "figures/histogram.svg",
        "figures/nerf_psnr_vs_time.svg",
        "figures/render_error_vs_time.svg",
    ] {
        assert!(run.join(file).exists(), "{file} missing");
    }
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("data:image/png;base64,"), "figures embedded");
    assert!(html.contains("<svg xmlns="), "charts inline");
    assert!(!html.contains("src=\"figures/"), "report.html is self-contained");

    // A second run changes nothing and is quick: every stage is skipped.
    let started = Instant::now();
    run_ok(scene2nerf(dir.path()).args(["run", "--quick", "-o", "quick", "--quiet"]));
    assert!(started.elapsed() < Duration::from_secs(30));
    let again = read_json(&run.join("metrics.json"));
    assert_eq!(again["components"], metrics["components"], "skipped stages report their recorded numbers");
    assert!(
        again["stages"].as_array().unwrap().iter().filter(|s| s["name"] != "report").all(|s| s["skipped"] == true),
        "{again:#}"
    );

    // Export for each tool: the files each tool's loader needs, with paths that resolve.
    for format in ["nerf-synthetic", "instant-ngp", "nerfstudio"] {
        let target = format!("export-{format}");
        run_ok(scene2nerf(dir.path()).args(["export", "quick", "--format", format, "-o", &target]));
        for component in ["direct", "indirect"] {
            let root = dir.path().join(&target).join(component);
            if format == "nerfstudio" {
                // One transforms.json (what `ns-train --data DIR` opens) with our split in it.
                let json = read_json(&root.join("transforms.json"));
                check_transforms_schema(format, &json, &root);
                assert!(!root.join("transforms_train.json").exists());
                let listed = |key: &str| json[key].as_array().map_or(0, Vec::len);
                assert_eq!(
                    listed("train_filenames") + listed("val_filenames"),
                    json["frames"].as_array().unwrap().len()
                );
                assert_eq!(json["val_filenames"], json["test_filenames"]);
                continue;
            }
            for split in ["train", "test"] {
                let json = read_json(&root.join(format!("transforms_{split}.json")));
                check_transforms_schema(format, &json, &root);
            }
        }
    }
}

/// The mean PSNR over a dataset's test views of a black image, on the dataset's white level.
fn black_baseline_psnr(dataset: &Path) -> f64 {
    let json = read_json(&dataset.join("transforms_test.json"));
    let white = json["white_level"].as_f64().unwrap() as f32;
    let frames = json["frames"].as_array().unwrap();
    let mut total = 0.0;
    for frame in frames {
        let image = scene2nerf::io::read_exr(&dataset.join(frame["file_path"].as_str().unwrap())).unwrap().to_rgb();
        let scaled: Vec<f32> = image.data.iter().map(|v| v / white).collect();
        let mse = scene2nerf::metrics::mse_clipped(&scaled, &vec![0.0; scaled.len()]);
        total += scene2nerf::metrics::psnr_from_mse(mse);
    }
    total / frames.len() as f64
}

/// Checks a transforms.json against what `format`'s loader requires: the fields it reads, 4×4
/// matrices with a last row (0, 0, 0, 1) and an orthonormal rotation, and images that exist.
fn check_transforms_schema(format: &str, json: &Value, root: &Path) {
    let frames = json["frames"].as_array().expect("frames");
    assert!(!frames.is_empty());
    match format {
        "nerf-synthetic" => assert!(json["camera_angle_x"].as_f64().unwrap() > 0.0),
        "instant-ngp" => {
            for key in ["fl_x", "fl_y", "cx", "cy", "w", "h", "aabb_scale"] {
                assert!(json[key].is_number(), "instant-ngp needs {key}");
            }
        }
        "nerfstudio" => {
            assert!(json["camera_model"].is_string());
            for key in ["fl_x", "fl_y", "cx", "cy", "w", "h"] {
                assert!(json[key].is_number(), "nerfstudio needs {key}");
            }
        }
        _ => unreachable!(),
    }
    for frame in frames {
        let m = frame["transform_matrix"].as_array().expect("transform_matrix");
        assert_eq!(m.len(), 4);
        let rows: Vec<Vec<f64>> =
            m.iter().map(|r| r.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()).collect();
        assert!(rows.iter().all(|r| r.len() == 4));
        assert_eq!(rows[3], vec![0.0, 0.0, 0.0, 1.0]);
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| rows[k][i] * rows[k][j]).sum();
                assert!((dot - if i == j { 1.0 } else { 0.0 }).abs() < 1e-9, "rotation not orthonormal");
            }
        }
        let file = frame["file_path"].as_str().unwrap();
        // NeRF-synthetic loaders append ".png"; the others name the file.
        let file = if format == "nerf-synthetic" { format!("{file}.png") } else { file.to_string() };
        assert!(root.join(&file).exists(), "{format}: {file} does not resolve under {}", root.display());
    }
}

#[test]
fn a_killed_run_resumes_and_finishes_with_the_same_numbers() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(&mut small_run(dir.path(), "whole"));
    let whole = read_json(&dir.path().join("whole/metrics.json"));

    // Start the same run elsewhere and kill it once training has begun.
    let mut child = small_run(dir.path(), "killed").stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let started = Instant::now();
    let marker = dir.path().join("killed/stages/datasets.json");
    while !marker.exists() && started.elapsed() < Duration::from_secs(120) {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    let _ = child.kill();
    let _ = child.wait();
    run_ok(&mut small_run(dir.path(), "killed"));
    let resumed = read_json(&dir.path().join("killed/metrics.json"));
    // Everything but the wall-clock training time is identical.
    let numbers = |m: &Value| -> Vec<(f64, f64, u64)> {
        m["components"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["psnr_exact"].as_f64().unwrap(),
                    r["ssim_exact"].as_f64().unwrap(),
                    r["train_steps"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(numbers(&resumed), numbers(&whole), "resumed numbers differ");
    for key in ["direct_psnr", "indirect_psnr", "direct_ssim", "indirect_ssim"] {
        assert_eq!(resumed["separation"][0][key], whole["separation"][0][key], "separation {key}");
    }

    // Fig. 5 against the exact split is the fields' test renders scored against the renders'
    // direct_gt.exr / indirect_gt.exr, recomputed here from the files.
    let run = dir.path().join("whole");
    let cameras = read_json(&run.join("cameras.json"));
    let count = cameras["frames"].as_array().unwrap().len();
    for name in ["direct", "indirect"] {
        let test = read_json(&run.join("datasets").join(name).join("transforms_test.json"));
        let white = test["white_level"].as_f64().unwrap() as f32;
        let load = |path: &Path| {
            let mut image = scene2nerf::io::read_exr(path).unwrap().to_rgb();
            image.data.iter_mut().for_each(|v| *v /= white);
            image
        };
        let mut sum = 0.0;
        let frames = test["frames"].as_array().unwrap();
        for (k, frame) in frames.iter().enumerate() {
            // The test split is the odd views, in order.
            let view = 2 * k + 1;
            let file = frame["file_path"].as_str().unwrap();
            let stem = Path::new(file).file_stem().unwrap().to_str().unwrap();
            let field = load(&run.join("eval").join(name).join(format!("{stem}.exr")));
            let view_dir = run.join("render").join(scene2nerf::render::view_dir_name(view, count));
            let exact = load(&view_dir.join(format!("{name}_gt.exr")));
            sum += scene2nerf::metrics::psnr(&field, &exact);
        }
        let recomputed = sum / frames.len() as f64;
        let row = row(&whole, name);
        let reported = row["psnr_exact"].as_f64().unwrap();
        // The same arithmetic on the same files: equal to rounding of the sum's order.
        assert!((reported - recomputed).abs() < 1e-9, "{name}: reported {reported} vs recomputed {recomputed}");
        // The separation is not exact at 16 spp, so scoring against the separated images would
        // give another number.
        assert_ne!(reported, row["psnr_separated"].as_f64().unwrap(), "{name}: scored against the separated images");
    }
}

#[test]
fn bad_run_inputs_fail_clearly_and_leave_no_report() {
    let dir = tempfile::tempdir().unwrap();
    let err = run_err(scene2nerf(dir.path()).args(["run", "no_such_scene", "-o", "out"]));
    assert!(err.contains("no_such_scene") && err.contains("toy_loader"), "{err}");
    std::fs::write(dir.path().join("broken.xml"), "<scene version=\"3.0.0\"><shape type=\"obj\">\n</scene>").unwrap();
    let err = run_err(scene2nerf(dir.path()).args(["run", "broken.xml", "-o", "out2"]));
    assert!(err.contains("broken.xml"), "{err}");
    assert!(!dir.path().join("out2/report.html").exists());
    let err = run_err(scene2nerf(dir.path()).args(["run", "--quick", "-o", "out3", "--object", "nope"]));
    assert!(err.contains("nope") && err.contains("shapes:"), "{err}");
    let err = run_err(scene2nerf(dir.path()).args(["export", "out3", "--format", "colmap", "-o", "x"]));
    assert!(err.contains("colmap"), "{err}");
}

/// The report's command for the render stage, run as printed (into a fresh folder), renders
/// exactly what the stage rendered: the same bytes in every view's cube and steady image. The
/// bundled scene's film carries its own time window, which the command must not fall back to,
/// and a `-D` the scene references travels with it.
#[test]
fn printed_render_command_reproduces_the_render_stage() {
    let dir = tempfile::tempdir().unwrap();
    let base = [
        "run",
        "--quick",
        "-o",
        "r",
        "--views",
        "2",
        "--width",
        "8",
        "--height",
        "8",
        "--spp",
        "4",
        "--steps",
        "5",
        "--bounces",
        "2",
        "--quiet",
        "-D",
    ];
    run_ok(scene2nerf(dir.path()).args(base).arg("res=16"));
    let metrics = read_json(&dir.path().join("r/metrics.json"));
    let command = metrics["commands"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .find(|c| c.starts_with("scene2nerf render "))
        .expect("a render command")
        .to_string();
    assert!(command.contains("--max-depth 3") && command.contains("-D res=16"), "{command}");
    let mut words: Vec<String> = command.split_whitespace().skip(1).map(str::to_string).collect();
    let o = words.iter().position(|w| w == "-o").unwrap();
    words[o + 1] = "again".into();
    words.push("--no-progress".into());
    run_ok(scene2nerf(dir.path()).args(&words));
    let (stage, again) = (dir.path().join("r/render"), dir.path().join("again"));
    let (a, b) = (read_json(&stage.join("render.json")), read_json(&again.join("render.json")));
    for key in ["temporal_bins", "start_opl", "bin_width_opl", "max_depth", "bounces", "spp", "seed", "defines"] {
        assert_eq!(a[key], b[key], "{key}");
    }
    assert_eq!((a["max_depth"].as_i64(), a["bounces"].as_i64()), (Some(3), Some(2)));
    for view in ["view_0000", "view_0001"] {
        for file in ["transient.cube", "steady.exr"] {
            let (x, y) = (
                std::fs::read(stage.join(view).join(file)).unwrap(),
                std::fs::read(again.join(view).join(file)).unwrap(),
            );
            assert!(x == y, "{view}/{file} differs between the stage and its printed command");
        }
    }

    // A changed -D is part of the stage keys: the render stage runs again instead of being
    // skipped.
    run_ok(scene2nerf(dir.path()).args(base).arg("res=32"));
    let metrics = read_json(&dir.path().join("r/metrics.json"));
    let render = metrics["stages"].as_array().unwrap().iter().find(|s| s["name"] == "render").unwrap().clone();
    assert_eq!(render["skipped"], false, "{metrics:#}");
    // A -D the scene never references is refused, as Mitsuba refuses it.
    let err = run_err(scene2nerf(dir.path()).args(base).arg("nothing_uses_this=1"));
    assert!(err.contains("unused parameter"), "{err}");
}

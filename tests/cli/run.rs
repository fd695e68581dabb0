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
        let (mut sum, mut sum_separated) = (0.0, 0.0);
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
            let separated = load(&run.join("datasets").join(name).join(file));
            sum_separated += scene2nerf::metrics::psnr(&separated, &exact);
        }
        let recomputed = sum / frames.len() as f64;
        let separated_recomputed = sum_separated / frames.len() as f64;
        let row = row(&whole, name);
        let reported = row["psnr_exact"].as_f64().unwrap();
        // The same arithmetic on the same files: equal to rounding of the sum's order.
        assert!((reported - recomputed).abs() < 1e-9, "{name}: reported {reported} vs recomputed {recomputed}");
        // The separation is not exact at 16 spp, so scoring against the separated images would
        // give another number.
        assert_ne!(reported, row["psnr_separated"].as_f64().unwrap(), "{name}: scored against the separated images");
        // The separated test images themselves, scored the same way: the same arithmetic again.
        let separated = row["separated_psnr_exact"].as_f64().unwrap();
        assert!((separated - separated_recomputed).abs() < 1e-9, "{name}: {separated} vs {separated_recomputed}");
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

/// The Fig. 5 row of one approach (`field`) for a component.
fn field_row<'a>(metrics: &'a Value, field: &str, component: &str) -> &'a Value {
    metrics["components"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["field"] == field && r["component"] == component)
        .unwrap_or_else(|| panic!("no {field} {component} row in {metrics:#}"))
}

/// `--field both`: the time-resolved field's rows beside the per-component fields' on the same
/// test views, its histogram metrics, a mesh of each field scored against the scene, the pixel
/// figure; and the per-component rows are the ones a `--field components` run has (the stages
/// are shared, so that run skips every one of them).
#[test]
fn run_field_both_scores_both_approaches_side_by_side() {
    let dir = tempfile::tempdir().unwrap();
    // `small_run`'s settings at half its steps: both approaches in about 20 CPU s.
    let run_with = |fields: &str| {
        let mut cmd = scene2nerf(dir.path());
        cmd.args(["run", "--quick", "-o", "both", "--views", "12", "--width", "24", "--height", "24", "--spp", "16"])
            .args(["--steps", "60", "--quiet", "--field", fields]);
        cmd
    };
    run_ok(&mut run_with("both"));
    let run = dir.path().join("both");
    let metrics = read_json(&run.join("metrics.json"));
    for component in ["direct", "indirect"] {
        let (steady, transient) =
            (field_row(&metrics, "per component", component), field_row(&metrics, "time-resolved", component));
        // The same 6 test views (odd views of 12) for both.
        assert_eq!(steady["test_views"], 6);
        assert_eq!(transient["test_views"], 6);
        assert_eq!(transient["method"], "none (cubes)");
        assert!(transient["psnr_separated"].is_null(), "{transient}");
        assert_eq!(transient["train_steps"], 60);
        for key in ["psnr_exact", "ssim_exact"] {
            assert!(transient[key].as_f64().unwrap().is_finite(), "{transient}");
        }
        // Scored as the steady field's: its per-view scores against the exact split are on disk.
        let exact = read_json(&run.join("eval/transient").join(component).join("exact.json"));
        assert_eq!(exact["views"].as_array().unwrap().len(), 6);
        // One f32 white level, written once as f32 and once widened to f64.
        let white = |v: &Value| v["white_level"].as_f64().unwrap() as f32;
        let dataset = read_json(&run.join("datasets").join(component).join("transforms_test.json"));
        assert_eq!(white(&exact), white(&dataset));
    }
    let t = &metrics["transient"];
    // A correlation is in [-1, 1]; the rest are finite and non-negative.
    let corr = t["median_correlation"].as_f64().unwrap();
    assert!((-1.0..=1.0).contains(&corr), "{t}");
    for key in ["relative_l1", "arrival_error_bins"] {
        assert!(t[key].as_f64().unwrap() >= 0.0, "{t}");
    }
    let meshes = metrics["meshes"].as_array().unwrap();
    assert_eq!(meshes.iter().map(|m| m["field"].as_str().unwrap()).collect::<Vec<_>>(), ["direct", "time-resolved"]);
    for m in meshes {
        let f = m["f_score"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&f), "{m}");
        // The threshold is 1 % of the object's box diagonal.
        let (tau, diagonal) = (m["threshold"].as_f64().unwrap(), m["object_diagonal"].as_f64().unwrap());
        assert!((tau - 0.01 * diagonal).abs() <= 1e-12 * diagonal, "{m}");
        assert!(run.join(m["file"].as_str().unwrap()).exists());
    }
    let md = std::fs::read_to_string(run.join("report.md")).unwrap();
    for wanted in [
        "| toy_loader | time-resolved | none (cubes) | direct |",
        "## The time-resolved field's histograms on the test views",
        "## Meshes against the scene's triangles",
        "figures/transient_pixel.svg",
    ] {
        assert!(md.contains(wanted), "{wanted:?} missing:\n{md}");
    }
    let commands: Vec<&str> = metrics["commands"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
    assert!(commands.iter().any(|c| c.starts_with("scene2nerf train ") && c.contains("--transient")), "{commands:?}");
    let svg = std::fs::read_to_string(run.join("figures/transient_pixel.svg")).unwrap();
    for series in ["rendered (truth)", "field", "field: direct", "field: indirect"] {
        assert!(svg.contains(&format!(">{series}</text>")), "{series} missing from the pixel figure");
    }

    // The mesh command as printed reproduces the stage's score (into another file).
    let command =
        commands.iter().find(|c| c.starts_with("scene2nerf mesh ") && c.contains("transient.tmodel")).unwrap();
    let mut words: Vec<String> = command.split_whitespace().skip(1).map(str::to_string).collect();
    let o = words.iter().position(|w| w == "-o").unwrap();
    words[o + 1] = "again.ply".into();
    words.extend(["--score-json".into(), "again.json".into()]);
    run_ok(scene2nerf(dir.path()).args(&words));
    let again = read_json(&dir.path().join("again.json"));
    assert_eq!(again["chamfer"], meshes[1]["chamfer"]);
    assert_eq!(again["f_score"], meshes[1]["f_score"]);

    // The per-component approach alone: every stage it needs finished in the `both` run.
    run_ok(&mut run_with("components"));
    let alone = read_json(&run.join("metrics.json"));
    for component in ["direct", "indirect"] {
        assert_eq!(field_row(&alone, "per component", component), field_row(&metrics, "per component", component));
    }
    assert!(alone["transient"].is_null() && alone["components"].as_array().unwrap().len() == 2, "{alone:#}");
    assert!(
        alone["stages"].as_array().unwrap().iter().filter(|s| s["name"] != "report").all(|s| s["skipped"] == true),
        "{alone:#}"
    );
}

/// A render folder broken after its stage finished (a view's cube gone, another view's window
/// changed) stops the time-resolved field's training with `train --transient`'s error naming
/// the view, exit 1, and no model, stage record or new report.
#[test]
fn run_field_transient_surfaces_a_broken_render_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let small = |field: &str| {
        let mut cmd = scene2nerf(dir.path());
        cmd.args(["run", "--quick", "-o", "r", "--views", "6", "--width", "12", "--height", "12", "--spp", "4"])
            .args(["--steps", "10", "--quiet", "--field", field]);
        cmd
    };
    run_ok(&mut small("components"));
    let run = dir.path().join("r");
    let report = std::fs::read(run.join("report.md")).unwrap();
    let views = read_json(&run.join("render/render.json"))["views"].clone();
    let name = |i: usize| views[i]["name"].as_str().unwrap().to_string();
    let view_json = run.join("render/view_0003/view.json");
    let mut v = read_json(&view_json);
    v["settings"]["window"]["start_opl"] = Value::from(-1.0);
    std::fs::write(&view_json, serde_json::to_string(&v).unwrap()).unwrap();
    let err = run_err(&mut small("transient"));
    assert!(err.contains("stage `train-transient`") && err.contains(&name(3)) && err.contains("time window"), "{err}");
    let cube = std::fs::read_dir(run.join("render/view_0001"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.file_name().unwrap().to_string_lossy().starts_with("transient."))
        .unwrap();
    std::fs::remove_file(&cube).unwrap();
    let err = run_err(&mut small("transient"));
    assert!(err.contains(&name(1)), "{err}");
    assert!(!run.join("models/transient.tmodel").exists() && !run.join("stages/train-transient.json").exists());
    assert!(!run.join("eval/transient").exists());
    assert_eq!(std::fs::read(run.join("report.md")).unwrap(), report, "the earlier report is left as it was");
}

/// `mesh --score` with a scene it cannot use fails before writing the mesh.
#[test]
fn mesh_score_rejects_a_bad_scene_and_writes_no_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    run_ok(
        scene2nerf(d)
            .args(["train"])
            .arg(crate::util::fixture("nerf/suzanne/transforms_train.json"))
            .args(["-o", "m.model", "--steps", "2", "--quiet"]),
    );
    let err = run_err(scene2nerf(d).args(["mesh", "m.model", "-o", "m.ply", "--score", "missing.xml"]));
    assert!(err.contains("missing.xml"), "{err}");
    std::fs::write(d.join("empty.obj"), "# nothing\n").unwrap();
    let err = run_err(scene2nerf(d).args(["mesh", "m.model", "-o", "m.ply", "--score", "empty.obj"]));
    assert!(err.contains("empty.obj"), "{err}");
    let err = run_err(scene2nerf(d).args([
        "mesh",
        "m.model",
        "-o",
        "m.ply",
        "--score",
        "empty.obj",
        "--region",
        "1,1,1,0,0,0",
    ]));
    assert!(err.contains("--region"), "{err}");
    assert!(!d.join("m.ply").exists());
}

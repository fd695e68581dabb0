//! `scene2nerf train`, `eval`, `render-nerf`, `mesh` on the real Blender dataset
//! (fixtures/nerf/suzanne) and on small synthetic datasets built here for the stiff cases.

use std::path::Path;

use scene2nerf::io::{self, Image};

use crate::util::{fixture, run_err, run_ok, scene2nerf};

/// A transforms json of `n` cameras on a ring of radius 3 around the origin at 30° elevation,
/// looking at it, 16×16 px, with images written by `image(view)` as EXR (or as named files when
/// `ext` is "png"). Extra top-level JSON goes in `extra`.
fn synthetic(dir: &Path, n: usize, extra: &str, image: impl Fn(usize) -> Image) -> std::path::PathBuf {
    let mut frames = Vec::new();
    for v in 0..n {
        let a = v as f64 / n as f64 * std::f64::consts::TAU;
        let (e, r) = (30f64.to_radians(), 3.0);
        let o = glam::DVec3::new(r * e.cos() * a.cos(), r * e.cos() * a.sin(), r * e.sin());
        let back = o.normalize();
        let right = glam::DVec3::Z.cross(back).normalize();
        let up = back.cross(right);
        let m = [
            [right.x, up.x, back.x, o.x],
            [right.y, up.y, back.y, o.y],
            [right.z, up.z, back.z, o.z],
            [0.0, 0.0, 0.0, 1.0],
        ];
        io::write_exr(&dir.join(format!("v_{v}.exr")), &image(v)).unwrap();
        frames.push(format!("{{\"file_path\": \"v_{v}\", \"transform_matrix\": {m:?}}}"));
    }
    let json = dir.join("transforms.json");
    std::fs::write(&json, format!("{{\"camera_angle_x\": 0.8{extra}, \"frames\": [{}]}}", frames.join(","))).unwrap();
    json
}

fn constant(value: f32) -> Image {
    Image { width: 16, height: 16, channels: 3, data: vec![value; 16 * 16 * 3] }
}

fn metrics(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap()
}

fn log_rows(model: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(format!("{}.log.csv", model.display())).unwrap();
    assert!(text.starts_with("step,seconds,loss,psnr,rays,occupied\n"), "{text}");
    text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect()
}

/// Mean PSNR over the suzanne test views `every` apart of the best constant predictor a
/// model could learn without geometry: the per-pixel mean of the training images.
fn mean_image_baseline(every: usize) -> f64 {
    let root = fixture("nerf/suzanne");
    let load = |split: &str| -> Vec<Image> {
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(root.join(format!("transforms_{split}.json"))).unwrap())
                .unwrap();
        json["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| io::read_png(&root.join(format!("{}.png", f["file_path"].as_str().unwrap()))).unwrap())
            .collect()
    };
    let train = load("train");
    let mut mean = Image::new(100, 100, 3);
    for im in &train {
        for (m, v) in mean.data.iter_mut().zip(&im.data) {
            *m += v / train.len() as f32;
        }
    }
    let test: Vec<Image> = load("test").into_iter().step_by(every).collect();
    test.iter().map(|t| scene2nerf::metrics::psnr(&mean, t)).sum::<f64>() / test.len() as f64
}

#[test]
fn suzanne_held_out_psnr_render_and_mesh() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let train = fixture("nerf/suzanne/transforms_train.json");
    let test = fixture("nerf/suzanne/transforms_test.json");
    // 250 steps of 2^14 samples (~4M samples): about a minute on a busy 2-core machine.
    run_ok(scene2nerf(dir).args(["train"]).arg(&train).args([
        "-o",
        "m.nerf",
        "--steps",
        "250",
        "--batch-samples",
        "16384",
        "--log-every",
        "50",
        "--quiet",
    ]));
    let rows = log_rows(&dir.join("m.nerf"));
    assert_eq!(rows.iter().map(|r| r[0] as u64).collect::<Vec<_>>(), [50, 100, 150, 200, 250]);
    // Training-subset PSNR rises as training goes on.
    assert!(rows[4][3] > rows[0][3] + 2.0, "{rows:?}");

    run_ok(scene2nerf(dir).arg("eval").arg("m.nerf").arg(&test).args(["-o", "eval", "--every", "10"]));
    let m = metrics(&dir.join("eval"));
    let views = m["views"].as_array().unwrap();
    assert_eq!(views.len(), 10);
    let psnr = m["mean_psnr"].as_f64().unwrap();
    let ssim = m["mean_ssim"].as_f64().unwrap();
    let baseline = mean_image_baseline(10);
    // The per-pixel mean of the training images — what a model without geometry could best
    // predict on a ring of cameras — scores 17.1 dB on these views. This short run reaches
    // ~21 dB (measured); the threshold keeps ~1.5 dB of margin for seed and instruction-set
    // differences and still demands 2.4 dB over the mean image, which only a field that has
    // placed Suzanne and the floor in 3D earns. (A full run passes 30 dB: see the bench.)
    assert!(psnr > 19.5 && psnr > baseline + 2.4, "held-out PSNR {psnr:.2} dB (baseline {baseline:.2} dB)");
    assert!(ssim > 0.6 && ssim <= 1.0, "SSIM {ssim}");
    for v in views {
        let name = v["name"].as_str().unwrap();
        let exr = io::read_exr(&dir.join("eval").join(format!("{name}.exr"))).unwrap();
        assert_eq!((exr.width, exr.height), (100, 100));
        assert!(dir.join("eval").join(format!("{name}.png")).exists());
    }

    run_ok(
        scene2nerf(dir)
            .args(["render-nerf", "m.nerf", "--poses"])
            .arg(&test)
            .args(["-o", "novel", "--width", "40", "--height", "30"]),
    );
    let img = io::read_exr(&dir.join("novel/r_1.exr")).unwrap();
    assert_eq!((img.width, img.height), (40, 30));
    assert!(img.data.iter().all(|v| v.is_finite()) && img.data.iter().any(|&v| v > 0.1));

    // Any pose format: one Mitsuba 15-vector camera (origin, target, up, fov, near, far, w, h,
    // fov axis) looking at Suzanne, 32×24.
    std::fs::write(dir.join("cam.txt"), "2.4 0.1 2.4  -0.16 0.08 0.95  0 0 1  45 0.01 100 32 24 0\n").unwrap();
    run_ok(scene2nerf(dir).args(["render-nerf", "m.nerf", "--poses", "cam.txt", "-o", "vec"]));
    let renders: Vec<_> = std::fs::read_dir(dir.join("vec"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "exr") && !p.to_string_lossy().ends_with("_depth.exr"))
        .collect();
    assert_eq!(renders.len(), 1, "{renders:?}");
    let img = io::read_exr(&renders[0]).unwrap();
    assert_eq!((img.width, img.height), (32, 24));

    // This short run's densities are still low (a full run's surface passes the default
    // threshold ln 2 / step ≈ 25): mesh at σ = 2, where Suzanne and the floor already are.
    run_ok(scene2nerf(dir).args(["mesh", "m.nerf", "-o", "m.ply", "--resolution", "48", "--threshold", "2"]));
    let ply = std::fs::read(dir.join("m.ply")).unwrap();
    let header = String::from_utf8_lossy(&ply[..200]).to_string();
    let faces: usize = header.lines().find_map(|l| l.strip_prefix("element face ")).unwrap().parse().unwrap();
    let vertices: usize = header.lines().find_map(|l| l.strip_prefix("element vertex ")).unwrap().parse().unwrap();
    assert!(faces > 100, "{header}");
    let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    assert_eq!(ply.len(), end + vertices * 12 + faces * 13, "PLY body size");
    run_ok(scene2nerf(dir).args(["mesh", "m.nerf", "-o", "m.obj", "--resolution", "16"]));
    assert!(std::fs::read_to_string(dir.join("m.obj")).unwrap().contains("\nf "));

    // --region: the lattice spans the cube around Suzanne's box (the fixture's meta.json), not
    // the whole scene box, so the same resolution puts more, smaller triangles on her: at least
    // twice the whole box's inside the region (the cells' area shrinks by (box / cube side)²).
    let (lo, hi) = ([-0.86, -0.54, 0.46], [0.54, 0.70, 1.45]);
    let region = format!("{},{},{},{},{},{}", lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
    let inside = |obj: &str| -> (usize, usize) {
        let v: Vec<[f64; 3]> = obj
            .lines()
            .filter_map(|l| l.strip_prefix("v "))
            .map(|l| {
                let c: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
                [c[0], c[1], c[2]]
            })
            .collect();
        let within = |p: &[f64; 3]| (0..3).all(|i| p[i] >= lo[i] && p[i] <= hi[i]);
        let faces = obj.lines().filter_map(|l| l.strip_prefix("f ")).filter(|l| {
            let first: usize = l.split_whitespace().next().unwrap().split('/').next().unwrap().parse().unwrap();
            within(&v[first - 1])
        });
        (faces.count(), v.len())
    };
    for (out, extra) in [("whole.obj", None), ("near.obj", Some(region.as_str()))] {
        let mut cmd = scene2nerf(dir);
        cmd.args(["mesh", "m.nerf", "-o", out, "--resolution", "32", "--threshold", "2"]);
        if let Some(r) = extra {
            cmd.args(["--region", r]);
        }
        run_ok(&mut cmd);
    }
    let whole = inside(&std::fs::read_to_string(dir.join("whole.obj")).unwrap());
    let near = inside(&std::fs::read_to_string(dir.join("near.obj")).unwrap());
    assert!(whole.0 > 20 && near.0 > 2 * whole.0, "faces in Suzanne's box: whole box {whole:?}, region {near:?}");
    // A region the scene box does not reach is an error naming the model, and writes nothing.
    let err = run_err(scene2nerf(dir).args(["mesh", "m.nerf", "-o", "far.obj", "--region", "50,50,50,51,51,51"]));
    assert!(err.contains("m.nerf") && err.contains("does not overlap"), "{err}");
    assert!(!dir.join("far.obj").exists());
}

#[test]
fn resume_continues_and_training_is_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let json = synthetic(dir, 6, "", |v| {
        let mut im = constant(0.0);
        for (i, px) in im.data.chunks_exact_mut(3).enumerate() {
            px[0] = ((i + v) % 16) as f32 / 16.0;
        }
        im
    });
    let args = ["--batch-samples", "4096", "--log-every", "5", "--checkpoint-every", "0", "--quiet"];
    // An interrupted run: a time budget of 1 ms stops it after its first step (the schedule of
    // that step does not depend on the budget: progress is 0 before it).
    run_ok(
        scene2nerf(dir)
            .arg("train")
            .arg(&json)
            .args(["-o", "a.nerf", "--steps", "20", "--time-budget", "0.001"])
            .args(args),
    );
    let out = run_ok(scene2nerf(dir).arg("train").arg(&json).args(["-o", "a.nerf", "--steps", "20"]).args(args));
    assert!(String::from_utf8_lossy(&out.stdout).contains("resumed from step 1"), "{out:?}");
    run_ok(scene2nerf(dir).arg("train").arg(&json).args(["-o", "b.nerf", "--steps", "20"]).args(args));
    let (a, b) = (log_rows(&dir.join("a.nerf")), log_rows(&dir.join("b.nerf")));
    assert_eq!(a.iter().map(|r| r[0]).collect::<Vec<_>>(), [1.0, 5.0, 10.0, 15.0, 20.0]);
    // Same seed, same steps: identical losses, PSNRs and ray counts whether interrupted or not
    // (the resumed run restores parameters, Adam moments, occupancy grid and ray count).
    // (The loss column averages the steps since the previous row, and the interrupted run has
    // an extra row at step 1, so losses are compared from step 10 on.)
    for (ra, rb) in a[1..].iter().zip(&b) {
        assert_eq!((ra[0], ra[3], ra[4]), (rb[0], rb[3], rb[4]));
        if ra[0] >= 10.0 {
            assert_eq!(ra[2], rb[2]);
        }
    }
    // A finished run is left alone.
    let again = run_ok(scene2nerf(dir).arg("train").arg(&json).args(["-o", "b.nerf", "--steps", "20"]).args(args));
    assert!(String::from_utf8_lossy(&again.stdout).contains("already trained"));
    // Another dataset cannot resume this model.
    let other = tempfile::tempdir().unwrap();
    let json2 = synthetic(other.path(), 3, "", |_| constant(0.5));
    let err = run_err(scene2nerf(dir).arg("train").arg(&json2).args(["-o", "b.nerf", "--steps", "30"]).args(args));
    assert!(err.contains("was trained on"), "{err}");
}

#[test]
fn divergence_stops_with_a_clear_message_and_keeps_the_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let json = synthetic(dir, 4, "", |v| constant(0.2 + 0.1 * v as f32));
    // A learning rate of 1e30 overflows the parameters within a few steps.
    let err = run_err(scene2nerf(dir).arg("train").arg(&json).args([
        "-o",
        "d.nerf",
        "--steps",
        "50",
        "--lr",
        "1e30",
        "--batch-samples",
        "4096",
        "--checkpoint-every",
        "0",
        "--log-every",
        "1",
        "--quiet",
    ]));
    assert!(err.contains("training diverged at step"), "{err}");
    assert!(err.contains("keeps the last good checkpoint"), "{err}");
    // The kept checkpoint loads (its parameters are finite, checked on load) and renders.
    run_ok(scene2nerf(dir).args(["eval", "d.nerf"]).arg(&json).args(["-o", "e"]));
}

#[test]
fn all_black_and_very_dark_hdr_targets() {
    // All black: the white level falls back to 1 and the field learns an empty scene.
    let tmp = tempfile::tempdir().unwrap();
    let json = synthetic(tmp.path(), 4, "", |_| constant(0.0));
    let dir = tmp.path();
    run_ok(scene2nerf(dir).arg("train").arg(&json).args([
        "-o",
        "k.nerf",
        "--steps",
        "100",
        "--batch-samples",
        "4096",
        "--log-every",
        "20",
        "--quiet",
    ]));
    run_ok(scene2nerf(dir).args(["eval", "k.nerf"]).arg(&json).args(["-o", "e"]));
    let m = metrics(&dir.join("e"));
    assert_eq!(m["white_level"].as_f64(), Some(1.0));
    // Black predicted on black: training starts from a uniform fog (σ ≈ e^-1, about 0.5 of
    // white through the box) and 100 steps clear it to ~1e-2 (40 dB, measured); 35 dB (a 1.8 %
    // residual) leaves room for seed and instruction-set differences, and any NaN fails it.
    assert!(m["mean_psnr"].as_f64().unwrap() > 35.0, "{m}");

    // Very dark HDR: a gradient scaled to 1e-7; the 0.999 quantile normalises it to [0, 1].
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let json = synthetic(dir, 4, "", |_| {
        let mut im = constant(0.0);
        for (i, v) in im.data.iter_mut().enumerate() {
            *v = 1e-7 * ((i / 3) % 16) as f32 / 15.0;
        }
        im
    });
    run_ok(scene2nerf(dir).arg("train").arg(&json).args([
        "-o",
        "h.nerf",
        "--steps",
        "60",
        "--batch-samples",
        "4096",
        "--log-every",
        "20",
        "--quiet",
    ]));
    run_ok(scene2nerf(dir).args(["eval", "h.nerf"]).arg(&json).args(["-o", "e"]));
    let m = metrics(&dir.join("e"));
    let white = m["white_level"].as_f64().unwrap();
    assert!((white - 1e-7).abs() < 1e-9, "white level {white}");
    let rows = log_rows(&dir.join("h.nerf"));
    assert!(rows.iter().all(|r| r[2].is_finite() && r[3].is_finite()), "{rows:?}");
    // The EXR is written back in the dataset's units (~1e-7), not the normalised scale.
    let exr = io::read_exr(&dir.join("e/v_0.exr")).unwrap().to_rgb();
    let max = exr.data.iter().copied().fold(0.0f32, f32::max);
    assert!(max > 1e-8 && max < 1e-6, "{max}");
}

#[test]
fn rays_that_miss_and_a_scene_filling_the_box() {
    // The box is far behind the cameras: no ray ever enters it; training sees only background.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let json = synthetic(dir, 4, ", \"aabb\": [[50, 50, 50], [51, 51, 51]]", |_| constant(0.5));
    run_ok(scene2nerf(dir).arg("train").arg(&json).args([
        "-o",
        "x.nerf",
        "--steps",
        "20",
        "--batch-samples",
        "4096",
        "--log-every",
        "10",
        "--quiet",
    ]));
    run_ok(scene2nerf(dir).args(["eval", "x.nerf"]).arg(&json).args(["-o", "e"]));
    // The 0.5 grey images normalise to white (their 0.999 quantile is 0.5), and the black
    // background against white is exactly PSNR 10 log10(1/1) = 0 dB.
    let m = metrics(&dir.join("e"));
    assert_eq!(m["white_level"].as_f64(), Some(0.5));
    let psnr = m["mean_psnr"].as_f64().unwrap();
    assert!(psnr.abs() < 1e-9, "{psnr}");

    // Cameras inside a uniformly grey box that fills every view: density must fill the box.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let json = synthetic(dir, 4, ", \"aabb\": [[-5, -5, -5], [5, 5, 5]]", |_| constant(0.7));
    run_ok(scene2nerf(dir).arg("train").arg(&json).args([
        "-o",
        "f.nerf",
        "--steps",
        "120",
        "--batch-samples",
        "8192",
        "--log-every",
        "40",
        "--quiet",
    ]));
    run_ok(scene2nerf(dir).args(["eval", "f.nerf"]).arg(&json).args(["-o", "e"]));
    // Constant grey learnt to within 0.03 (PSNR 30 dB) in 120 steps.
    let psnr = metrics(&dir.join("e"))["mean_psnr"].as_f64().unwrap();
    assert!(psnr > 30.0, "{psnr}");
}

#[test]
fn bad_inputs_fail_with_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(
        dir.join("t.json"),
        concat!(
            r#"{"camera_angle_x": 0.8, "frames": [{"file_path": "missing", "#,
            r#""transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,3],[0,0,0,1]]}]}"#
        ),
    )
    .unwrap();
    let err = run_err(scene2nerf(dir).args(["train", "t.json", "-o", "m.nerf", "--steps", "5"]));
    assert!(err.contains("frame 0") && err.contains("missing.png") && err.contains("not found"), "{err}");
    std::fs::write(
        dir.join("u.json"),
        concat!(
            r#"{"camera_angle_x": 0.8, "frames": [{"file_path": "a", "#,
            r#""transform_matrix": [[1,0,0],[0,1,0,0],[0,0,1,3],[0,0,0,1]]}]}"#
        ),
    )
    .unwrap();
    let err = run_err(scene2nerf(dir).args(["train", "u.json", "-o", "m.nerf", "--steps", "5"]));
    assert!(err.contains("frame 0") && err.contains("row 0"), "{err}");
    std::fs::write(dir.join("junk.nerf"), b"not a model").unwrap();
    let err = run_err(scene2nerf(dir).args(["mesh", "junk.nerf", "-o", "m.ply"]));
    assert!(err.contains("junk.nerf") && err.contains("bad magic"), "{err}");
    let err = run_err(scene2nerf(dir).args(["mesh", "junk.nerf", "-o", "m.stl"]));
    assert!(err.contains(".ply or .obj"), "{err}");
}

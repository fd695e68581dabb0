//! `train --transient`, `render-nerf` and `eval` on a transient model, end to end on small
//! renders the real renderer makes in the test: a plane facing an arc of cameras, where the
//! direct arrival of every lit pixel is known in closed form (OPL = 2 × the range to the plane
//! along the pixel's ray), and render folders broken on purpose.

use std::fs;
use std::path::Path;

use scene2nerf::io::{read_npy, write_npy};
use serde_json::Value;

use crate::util::{fixture, run_err, run_ok, scene2nerf};

/// 12 cameras 2 units from the plane's centre, ±30° around its normal, 24×24 pixels.
fn plane_render(dir: &Path) {
    run_ok(scene2nerf(dir).args([
        "sweep",
        "--center",
        "0,0,0",
        "--radius",
        "2",
        "--count",
        "12",
        "--pattern",
        "arc",
        "--start-angle",
        "-120",
        "--end-angle",
        "-60",
        "--elevation",
        "10",
        "--up",
        "y",
        "--fov",
        "40",
        "--width",
        "24",
        "--height",
        "24",
        "--to",
        "mitsuba-vec",
        "-o",
        "cams.txt",
    ]));
    // 100 bins of 0.02 from OPL 3.2: the plane's returns (ranges 1.9–2.5) all fit.
    run_ok(scene2nerf(dir).arg("render").arg(fixture("mitsuba/plane/plane.xml")).args([
        "--poses",
        "cams.txt",
        "-o",
        "r",
        "--spp",
        "32",
        "--bins",
        "100",
        "--bin-width",
        "0.02",
        "--start",
        "3.2",
        // Dense cubes, so the test can read and corrupt them with the plain .npy helpers.
        "--cube-format",
        "npy",
        "--no-error-vs-time",
        "--no-progress",
    ]));
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

/// The OPL of the plane z = 0 along the centre ray of pixel (row, col) of a render.json view,
/// or None when the ray misses the plane's [−1.5, 1.5]² square.
fn plane_opl(view: &Value, row: usize, col: usize) -> Option<f64> {
    let m = |r: usize, c: usize| view["transform_matrix"][r][c].as_f64().unwrap();
    let k = |key: &str| view[key].as_f64().unwrap();
    let x = (col as f64 + 0.5 - k("cx")) / k("fl_x");
    let y = -(row as f64 + 0.5 - k("cy")) / k("fl_y");
    // NeRF camera: looks along −z; world direction = R · (x, y, −1).
    let d: Vec<f64> = (0..3).map(|r| m(r, 0) * x + m(r, 1) * y - m(r, 2)).collect();
    let o = [m(0, 3), m(1, 3), m(2, 3)];
    let t = -o[2] / d[2];
    let hit = [o[0] + t * d[0], o[1] + t * d[1]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    (t > 0.0 && hit[0].abs() < 1.5 && hit[1].abs() < 1.5).then_some(2.0 * t * len)
}

/// Train, render the held-out poses, check the direct arrival against geometry, score with
/// `eval`, and run `separate` on the field's render folder.
#[test]
fn transient_field_on_a_plane_places_every_lit_pixel_at_its_range() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    plane_render(dir);
    // 300 steps of 8192 samples: about a minute on a loaded two-core machine.
    let out = run_ok(scene2nerf(dir).args([
        "train",
        "r",
        "--transient",
        "-o",
        "m.model",
        "--steps",
        "300",
        "--batch-samples",
        "8192",
        "--log-every",
        "100",
        "--quiet",
    ]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("trained 300 steps"));
    let log = fs::read_to_string(dir.join("m.model.log.csv")).unwrap();
    assert!(log.starts_with("step,seconds,loss,heldout_relative_l1"), "{log}");
    assert_eq!(log.lines().count(), 4, "{log}");

    run_ok(scene2nerf(dir).args(["render-nerf", "m.model", "--poses", "cams.txt", "-o", "nv"]));
    let rj = json(&dir.join("nv/render.json"));
    assert_eq!((rj["temporal_bins"].as_u64(), rj["start_opl"].as_f64()), (Some(100), Some(3.2)));
    let (start, width) = (3.2, 0.02);
    let (mut lit, mut within, mut worst) = (0, 0, 0.0f64);
    for v in (1..12).step_by(2) {
        let view = &rj["views"][v];
        let vd = dir.join("nv").join(view["dir"].as_str().unwrap());
        for f in ["steady.exr", "direct_gt.exr", "indirect_gt.exr", "view.json"] {
            assert!(vd.join(f).is_file(), "view {v}: no {f}");
        }
        let cube = read_npy(&vd.join("transient.npy")).unwrap();
        assert_eq!(cube.shape, vec![24, 24, 100]);
        let truth = read_npy(&dir.join(format!("r/view_{v:04}/transient.npy"))).unwrap();
        let totals: Vec<f32> = (0..576).map(|p| truth.data[p * 100..(p + 1) * 100].iter().sum()).collect();
        let max = totals.iter().copied().fold(0.0, f32::max);
        for (p, &total) in totals.iter().enumerate() {
            let (row, col) = (p / 24, p % 24);
            // Lit: the truth sees the plane well inside its square (a pixel straddling the edge
            // is half lit and its return is still where its centre says).
            let Some(opl) = plane_opl(view, row, col) else { continue };
            if total < 0.3 * max {
                continue;
            }
            let h = &cube.data[p * 100..(p + 1) * 100];
            let peak = (0..100).max_by(|&a, &b| h[a].total_cmp(&h[b])).unwrap();
            // A linear splat of a return at `opl` peaks in the bin holding it or its neighbour:
            // within one bin of the bin centre nearest to it.
            let want = (opl - start) / width - 0.5;
            let off = (peak as f64 - want).abs();
            within += (off <= 1.5) as usize;
            worst = worst.max(off);
            lit += 1;
        }
    }
    assert!(lit > 600, "only {lit} lit pixels checked");
    // After this brief run (300 steps) a few pixels at the image corners, seen at the most
    // oblique angles, still peak up to two bins early; longer runs bring them in.
    assert!(within as f64 >= 0.97 * lit as f64, "{within} of {lit} lit pixels within one bin (worst {worst:.2})");
    assert!(worst <= 3.0, "worst arrival {worst:.2} bins off");

    let out = run_ok(scene2nerf(dir).args(["eval", "m.model", "r", "-o", "ev"]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("median histogram correlation"));
    let m = json(&dir.join("ev/metrics.json"));
    assert_eq!(m["views"].as_array().unwrap().len(), 6);
    let corr = m["mean"]["median_correlation"].as_f64().unwrap();
    let arrival = m["mean"]["arrival_error_bins"].as_f64().unwrap();
    // A brief run on a plane: the histograms' shapes already agree and the mean arrival is
    // within a bin (the peak itself is checked pixel by pixel above).
    assert!(corr > 0.8, "median correlation {corr}");
    assert!(arrival < 1.5, "arrival error {arrival} bins");
    assert!(m["mean"]["direct_psnr"].as_f64().unwrap() > 15.0);

    // The field's folder is a render folder: `separate` reads it unchanged.
    run_ok(scene2nerf(dir).args(["separate", "nv", "-o", "sep"]));
    assert!(dir.join("sep/separation.json").is_file());
}

/// A render folder with a NaN bin, one with a cube of another window, one without cubes: each
/// is an error naming the view, with exit status 1 and no model written.
#[test]
fn transient_training_rejects_broken_render_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    plane_render(dir);
    let copy = |name: &str| {
        let dst = dir.join(name);
        fs::create_dir_all(&dst).unwrap();
        for entry in walk(&dir.join("r")) {
            let rel = entry.strip_prefix(dir.join("r")).unwrap();
            fs::create_dir_all(dst.join(rel).parent().unwrap()).unwrap();
            fs::copy(&entry, dst.join(rel)).unwrap();
        }
        dst
    };
    let train = |folder: &str| {
        run_err(scene2nerf(dir).args(["train", folder, "--transient", "-o", "bad.model", "--steps", "5", "--quiet"]))
    };

    let nan = copy("nan");
    let cube_path = nan.join("view_0002/transient.npy");
    let mut cube = read_npy(&cube_path).unwrap();
    cube.data[(3 * 24 + 4) * 100 + 7] = f32::NAN;
    write_npy(&cube_path, &cube.shape, &cube.data).unwrap();
    let err = train("nan");
    assert!(err.contains("view_002") && err.contains("row 3, col 4") && err.contains("bin 7"), "{err}");

    let window = copy("window");
    let vj = window.join("view_0004/view.json");
    let mut v = json(&vj);
    v["settings"]["window"]["start_opl"] = Value::from(3.0);
    fs::write(&vj, serde_json::to_string(&v).unwrap()).unwrap();
    let err = train("window");
    assert!(err.contains("view_004") && err.contains("time window"), "{err}");

    let empty = copy("empty");
    fs::remove_file(empty.join("view_0005/transient.npy")).unwrap();
    let err = train("empty");
    assert!(err.contains("view_005") && err.contains("transient.npy"), "{err}");

    assert!(!dir.join("bad.model").exists() && !dir.join("bad.model.log.csv").exists());
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

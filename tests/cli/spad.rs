//! `scene2nerf spad` on render folders built from the Mitsuba references, and `separate` on
//! its output.

use std::fs;

use serde_json::Value;

use scene2nerf::cubes::CubeReader;
use scene2nerf::io;

use crate::separate::mitsuba_render;
use crate::util::{run_err, run_ok, scene2nerf};

#[test]
fn spad_output_has_the_render_layout_and_separates_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "corner", 2, true);
    let noisy = tmp.path().join("noisy");
    run_ok(
        scene2nerf(tmp.path())
            .args(["spad", "--photons", "20000", "--jitter-ps", "30", "--dark-rate", "1000", "--seed", "3", "-q"])
            .arg(&render)
            .arg("-o")
            .arg(&noisy),
    );
    let json: Value = serde_json::from_str(&fs::read_to_string(noisy.join("render.json")).unwrap()).unwrap();
    assert_eq!(json["spad"]["options"]["photons"], 20000.0);
    assert_eq!(json["source"], "fixtures/mitsuba/corner", "other render.json keys are kept");
    for f in ["transient.cube", "direct_gt.exr", "indirect_gt.exr", "view.json"] {
        assert!(noisy.join("view_0001").join(f).is_file(), "{f}");
    }
    let counts = CubeReader::open(&noisy.join("view_0000/transient.cube"), "0").unwrap().read_all().unwrap();
    assert_eq!((counts.height, counts.width, counts.bins), (32, 32, 300));
    assert!(counts.data.iter().all(|v| v.fract() == 0.0 && *v >= 0.0), "counts are whole numbers");
    // The photon budget: signal + dark counts. 1 kHz over 300 bins of 0.1 ns and 1e5 cycles is
    // 1e3 · 300 · 1.0007e-10 · 1e5 = 3.0 dark counts a pixel. The mean over 1024 pixels of a
    // Poisson total of mean ≈ 20003 has a standard error of sqrt(20003/1024) ≈ 4.4; 5σ = 22, but
    // 0.2% of the light jittered past the window's ends may be lost, so allow 60.
    let mean: f64 = counts.data.iter().map(|&v| v as f64).sum::<f64>() / 1024.0;
    assert!((mean - 20_003.0).abs() < 60.0, "mean counts a pixel {mean}");

    let out = tmp.path().join("sep");
    run_ok(scene2nerf(tmp.path()).args(["separate", "--compare", "-q"]).arg(&noisy).arg("-o").arg(&out));
    let rows: Value = serde_json::from_str(&fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    let psnr = |m: &str| {
        rows["rows"].as_array().unwrap().iter().find(|r| r["method"] == m).unwrap()["mean"]["direct_psnr"]
            .as_f64()
            .unwrap()
    };
    // Scaled back to radiance, 20 000 photons a pixel still separate far better than the paper's
    // window (16.6 dB clean); measured 2026-12 at seed 3: see the report.
    eprintln!(
        "noisy corner: peak {} first {} spatial {}",
        psnr("peak-window"),
        psnr("first-return"),
        psnr("spatial-window")
    );
    assert!(psnr("spatial-window") > psnr("peak-window") + 5.0);
}

#[test]
fn the_same_seed_gives_the_same_counts_whatever_the_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "plane", 1, true);
    let run = |name: &str, seed: &str, threads: &str| {
        let out = tmp.path().join(name);
        run_ok(
            scene2nerf(tmp.path())
                .env("RAYON_NUM_THREADS", threads)
                .args(["spad", "-q", "--photons", "500", "--jitter-ps", "10", "--seed", seed])
                .arg(&render)
                .arg("-o")
                .arg(&out),
        );
        fs::read(out.join("view_0000/transient.cube")).unwrap()
    };
    let a = run("a", "7", "1");
    assert_eq!(a, run("b", "7", "2"));
    assert_ne!(a, run("c", "8", "2"));
}

#[test]
fn pile_up_with_coates_separates_and_bad_options_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "plane", 1, true);
    let noisy = tmp.path().join("piled");
    // 5000 photons over 2000 cycles is 2.5 photons a cycle: heavy pile-up.
    run_ok(
        scene2nerf(tmp.path())
            .args(["spad", "-q", "--pile-up", "--photons", "5000", "--cycles", "2000"])
            .arg(&render)
            .arg("-o")
            .arg(&noisy),
    );
    let counts = CubeReader::open(&noisy.join("view_0000/transient.cube"), "0").unwrap().read_all().unwrap();
    let max_total = counts.data.chunks(300).map(|c| c.iter().sum::<f32>()).fold(0.0, f32::max);
    assert!(max_total <= 2000.0, "at most one detection a cycle: {max_total}");
    let psnr = |coates: bool, name: &str| {
        let out = tmp.path().join(name);
        let mut cmd = scene2nerf(tmp.path());
        cmd.args(["separate", "-q", "--method", "spatial-window"]).arg(&noisy).arg("-o").arg(&out);
        if coates {
            cmd.arg("--coates");
        }
        run_ok(&mut cmd);
        let r: Value = serde_json::from_str(&fs::read_to_string(out.join("separation.json")).unwrap()).unwrap();
        r["mean"]["direct_psnr"].as_f64().unwrap()
    };
    let (raw, corrected) = (psnr(false, "raw"), psnr(true, "coates"));
    eprintln!("pile-up: raw {raw} dB, Coates {corrected} dB");
    // Without the correction the piled-up totals are far too low (≤ 2000 of 5000 photons).
    assert!(corrected > raw + 3.0, "raw {raw} coates {corrected}");

    for (args, want) in [
        (vec!["--photons", "0"], "--photons"),
        (vec!["--rep-rate", "1e9"], "laser period"),
        (vec!["--jitter-ps=-5"], "--jitter-ps"),
    ] {
        let out = tmp.path().join("bad");
        let err = run_err(scene2nerf(tmp.path()).arg("spad").args(&args).arg(&render).arg("-o").arg(&out));
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?}: partial output");
    }
    // A near-zero budget: almost every bin is empty; separation still gives finite images.
    let faint = tmp.path().join("faint");
    run_ok(
        scene2nerf(tmp.path())
            .args(["spad", "-q", "--photons", "0.001", "--dark-rate", "10"])
            .arg(&render)
            .arg("-o")
            .arg(&faint),
    );
    let out = tmp.path().join("faint_sep");
    run_ok(scene2nerf(tmp.path()).args(["separate", "-q", "--compare"]).arg(&faint).arg("-o").arg(&out));
    for m in ["peak-window", "first-return", "spatial-window"] {
        let d = io::read_exr(&out.join("compare").join(m).join("view_0000/direct.exr")).unwrap();
        assert!(d.data.iter().all(|v| v.is_finite()), "{m}");
    }

    // SPAD output is not simulated twice.
    let err = run_err(scene2nerf(tmp.path()).arg("spad").arg(&noisy).arg("-o").arg(tmp.path().join("twice")));
    assert!(err.contains("already SPAD output"), "{err}");
}

//! `scene2nerf render` end to end: the layout and the keys later stages rely on, resuming,
//! slices, the convergence CSV, OBJ scenes with pose files, and bad input.

use std::fs;
use std::path::Path;

use scene2nerf::cubes::{self, CubeReader, Precision};
use scene2nerf::io::{read_exr, read_npy};
use serde_json::Value;

use crate::util::{fixture, run_err, run_ok, scene2nerf};

fn render_json(dir: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(dir.join("render.json")).unwrap()).unwrap()
}

/// The plane fixture at 8×8 and 16 spp: every file of the layout, with consistent contents.
#[test]
fn render_writes_the_layout_and_the_keys_separation_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let scene = fixture("mitsuba/corner/corner.xml");
    run_ok(scene2nerf(tmp.path()).args(["render"]).arg(&scene).args([
        "-o",
        "out",
        "-D",
        "res=8",
        "--spp",
        "16",
        "--no-progress",
    ]));
    let json = render_json(&out);
    for key in [
        "width",
        "height",
        "temporal_bins",
        "start_opl",
        "bin_width_opl",
        "views",
        "spp",
        "paths_per_second",
        "timings",
    ] {
        assert!(json.get(key).is_some(), "render.json lacks {key}");
    }
    assert_eq!(
        (json["width"].as_u64(), json["height"].as_u64(), json["temporal_bins"].as_u64()),
        (Some(8), Some(8), Some(300))
    );
    assert_eq!(json["start_opl"].as_f64(), Some(6.0));
    assert_eq!(json["bin_width_opl"].as_f64(), Some(0.03));
    let view = &json["views"][0];
    for key in ["index", "name", "dir", "transform_matrix", "fl_x", "fl_y", "cx", "cy", "w", "h"] {
        assert!(view.get(key).is_some(), "views[0] lacks {key}");
    }
    assert_eq!(view["dir"], "view_0000");
    assert_eq!(view["complete"], true);
    // transform_matrix is the camera-to-world pose, rows: the last column is the camera at (3, 2.2, 3.4).
    let m = &view["transform_matrix"];
    assert_eq!((m[0][3].as_f64(), m[1][3].as_f64(), m[2][3].as_f64()), (Some(3.0), Some(2.2), Some(3.4)));

    let dir = out.join("view_0000");
    for f in [
        "transient.cube",
        "steady.exr",
        "direct_gt.exr",
        "indirect_gt.exr",
        "steady.png",
        "direct_gt.png",
        "indirect_gt.png",
        "view.json",
    ] {
        assert!(dir.join(f).is_file(), "missing {f}");
    }
    let reader = CubeReader::open(&dir.join("transient.cube"), "view_0000").unwrap();
    assert_eq!(reader.dims(), (8, 8, 300));
    let cube = reader.read_all().unwrap();
    let steady = read_exr(&dir.join("steady.exr")).unwrap();
    let direct = read_exr(&dir.join("direct_gt.exr")).unwrap();
    let indirect = read_exr(&dir.join("indirect_gt.exr")).unwrap();
    for p in 0..64 {
        let sum: f64 = cube.data[p * 300..(p + 1) * 300].iter().map(|&v| v as f64).sum();
        let s = steady.data[p * 4] as f64;
        // EXR stores f32: Σ_t is the steady image to float precision.
        assert!((sum - s).abs() <= 1e-6 * s.max(1e-30), "pixel {p}: Σ_t {sum} vs steady {s}");
        let split = (direct.data[p * 4] + indirect.data[p * 4]) as f64;
        assert!((split - s).abs() <= 1e-4 * s.max(1e-30), "pixel {p}: direct + indirect {split} vs {s}");
    }
    assert!(indirect.data.iter().any(|&v| v > 0.0), "the corner interreflects");
}

#[test]
fn rerun_skips_complete_views_and_changed_settings_re_render() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/plane/plane.xml");
    let args = ["-o", "out", "-D", "res=4", "--spp", "4", "--no-progress"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(args));
    let marker = tmp.path().join("out/view_0000/view.json");
    let first = fs::read_to_string(&marker).unwrap();
    let out = run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(args));
    assert!(String::from_utf8_lossy(&out.stdout).contains("0 views rendered, 1 already complete"));
    assert_eq!(fs::read_to_string(&marker).unwrap(), first, "a skipped view is not touched");
    let out = run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(args).args(["--seed", "3"]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 views rendered"), "another seed re-renders");
    // A view folder without its marker (a killed run) is rendered again.
    fs::remove_file(&marker).unwrap();
    let out = run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(args).args(["--seed", "3"]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 views rendered"));
}

/// Three cameras in Mitsuba's 15-number format around the OBJ fixture; `--views 1..3` renders
/// two of them, and render.json lists all three.
#[test]
fn obj_scene_with_a_pose_file_and_a_view_slice() {
    let tmp = tempfile::tempdir().unwrap();
    let poses = tmp.path().join("poses.txt");
    fs::write(
        &poses,
        "# origin target up fov near far w h axis\n\
         4 3 4  0 0.5 0  0 1 0  40 0.01 100 6 4 0\n\
         -4 3 4  0 0.5 0  0 1 0  40 0.01 100 6 4 0\n\
         0 3 -5  0 0.5 0  0 1 0  40 0.01 100 6 4 0\n",
    )
    .unwrap();
    let scene = fixture("bpy/scenes/suzanne_floor.obj");
    // Without poses an OBJ has no camera.
    let err = run_err(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "out", "--no-progress"]));
    assert!(err.contains("--poses"), "{err}");
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).arg("--poses").arg(&poses).args([
        "-o",
        "out",
        "--spp",
        "2",
        "--bins",
        "32",
        "--views",
        "1..3",
        "--max-depth",
        "3",
        "--no-progress",
    ]));
    let out = tmp.path().join("out");
    assert!(!out.join("view_0000").exists());
    assert!(out.join("view_0001/view.json").is_file() && out.join("view_0002/view.json").is_file());
    let json = render_json(&out);
    assert_eq!(json["views"].as_array().unwrap().len(), 3);
    assert_eq!(json["views"][0]["complete"], false);
    assert_eq!(json["views"][2]["complete"], true);
    // Mitsuba's max_depth 3 is two bounces; render.json records both countings.
    assert_eq!(json["max_depth"], 3);
    assert_eq!(json["bounces"], 2);
    assert_eq!(json["window_source"]["start_opl"], "derived");
    assert_eq!(CubeReader::open(&out.join("view_0001/transient.cube"), "1").unwrap().dims(), (4, 6, 32));

    // `--bounces 2` is the same limit: the same bytes. `--max-depth 2` is direct light only
    // (Mitsuba's counting), so its indirect image is exactly zero while max_depth 3's is not.
    let again = |dir: &str, flag: &str, value: &str| {
        run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).arg("--poses").arg(&poses).args([
            "-o",
            dir,
            "--spp",
            "2",
            "--bins",
            "32",
            "--views",
            "1..3",
            flag,
            value,
            "--no-error-vs-time",
            "--no-progress",
        ]));
        tmp.path().join(dir)
    };
    let bounces = again("bounces", "--bounces", "2");
    assert_eq!(render_json(&bounces)["max_depth"], 3);
    for view in ["view_0001", "view_0002"] {
        let a = fs::read(out.join(view).join("transient.cube")).unwrap();
        assert!(a == fs::read(bounces.join(view).join("transient.cube")).unwrap(), "{view}");
    }
    let direct = again("direct", "--max-depth", "2");
    assert_eq!(
        (render_json(&direct)["max_depth"].clone(), render_json(&direct)["bounces"].clone()),
        (2.into(), 1.into())
    );
    let indirect = |dir: &Path| read_exr(&dir.join("view_0001/indirect_gt.exr")).unwrap().to_rgb().data;
    assert!(indirect(&direct).iter().all(|v| *v == 0.0));
    assert!(indirect(&out).iter().any(|v| *v > 0.0));
}

#[test]
fn error_vs_time_csv_is_written_by_default_and_has_falling_error() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    // The study is the default: no flag asks for it.
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args([
        "-o",
        "out",
        "-D",
        "res=8",
        "--spp",
        "256",
        "--no-progress",
    ]));
    let csv = fs::read_to_string(tmp.path().join("out/error_vs_time.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("spp,seconds,rmse,relative_l1,relative_rmse,steady_relative_l1"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.iter().map(|r| r[0] as u32).collect::<Vec<_>>(), vec![4, 16, 64, 256]);
    // Monte Carlo error falls as 1/√spp: 4× spp halves it; "falls" is the robust claim.
    for w in rows.windows(2) {
        assert!(w[1][2] < w[0][2] && w[1][3] < w[0][3], "error does not fall: {rows:?}");
    }
    // A second run finds every view complete and keeps the study rather than redoing it.
    let again = run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args([
        "-o",
        "out",
        "-D",
        "res=8",
        "--spp",
        "256",
        "--no-progress",
    ]));
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("error_vs_time.csv is kept"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert_eq!(fs::read_to_string(tmp.path().join("out/error_vs_time.csv")).unwrap(), csv);
    // No scratch file is left behind.
    let names: Vec<String> = fs::read_dir(tmp.path().join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");

    // --no-error-vs-time skips it; --error-vs-time (the old opt-in) is accepted and writes it.
    let small = ["-D", "res=4", "--spp", "4", "--no-progress"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "skipped", "--no-error-vs-time"]).args(small));
    assert!(tmp.path().join("skipped/view_0000/view.json").is_file());
    assert!(!tmp.path().join("skipped/error_vs_time.csv").exists(), "--no-error-vs-time still wrote the study");
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "alias", "--error-vs-time"]).args(small));
    assert!(tmp.path().join("alias/error_vs_time.csv").is_file());
    // Asking for both is a usage error (clap's exit status 2), not a silent choice.
    let out = scene2nerf(tmp.path())
        .arg("render")
        .arg(&scene)
        .args(["-o", "both", "--error-vs-time", "--no-error-vs-time"])
        .args(small)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--no-error-vs-time"), "{err}");
    assert!(!tmp.path().join("both").exists());

    // Against the Mitsuba reference cube itself (shape (H, W, T, 1)).
    run_ok(
        scene2nerf(tmp.path())
            .arg("render")
            .arg(&scene)
            .args(["-o", "full", "--spp", "64", "--no-progress", "--reference"])
            .arg(fixture("mitsuba/corner/transient_all.npy")),
    );
    let csv = fs::read_to_string(tmp.path().join("full/error_vs_time.csv")).unwrap();
    let last: Vec<f64> = csv.lines().last().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    // At 64 spp Mitsuba's own relative RMSE is 0.28 (fixtures/mitsuba/README.md); ours is lower.
    assert!(last[4] < 0.28, "relative RMSE {} at 64 spp", last[4]);
}

#[test]
fn bad_input_fails_clearly_and_leaves_no_view_marked_done() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/plane/plane.xml");
    let empty = tmp.path().join("empty.txt");
    fs::write(&empty, "# no cameras here\n").unwrap();
    let err = run_err(scene2nerf(tmp.path()).arg("render").arg(&scene).arg("--poses").arg(&empty).args([
        "-o",
        "out",
        "--no-progress",
    ]));
    assert!(err.contains("empty.txt") && err.contains("no cameras"), "{err}");
    assert!(!tmp.path().join("out/view_0000/view.json").exists());

    let err = run_err(scene2nerf(tmp.path()).args(["render", "missing.xml", "-o", "out"]));
    assert!(err.contains("missing.xml"), "{err}");

    let broken = tmp.path().join("broken.xml");
    fs::write(
        &broken,
        "<scene version=\"3.0.0\"><shape type=\"obj\"><string name=\"filename\" value=\"nope.obj\"/></shape></scene>",
    )
    .unwrap();
    let err = run_err(scene2nerf(tmp.path()).arg("render").arg(&broken).args(["-o", "out", "--no-progress"]));
    assert!(err.contains("nope.obj"), "{err}");

    for (flag, value, needle) in [
        ("--views", "3..5", "views"),
        ("--max-depth", "-2", "--max-depth"),
        ("--bounces", "-3", "--bounces"),
        ("-D", "nothing_uses_this=1", "unused parameter"),
        ("-D", "res", "NAME=VALUE"),
        ("--bin-width", "0", "bin width"),
        ("--spp", "0", "spp"),
    ] {
        let err = run_err(scene2nerf(tmp.path()).arg("render").arg(&scene).args([
            "-o",
            "out",
            "-D",
            "res=4",
            "--no-progress",
            flag,
            value,
        ]));
        assert!(err.contains(needle), "{flag} {value}: {err}");
    }
    assert!(!tmp.path().join("out/view_0000/view.json").exists(), "no view is marked done by a failed run");
}

/// The compact cube (the default) and `--cube-format npy` hold the same values bit for bit, and
/// `separate` streams either to byte-identical images (spatial-window reads neighbour rows across
/// its bands, so a wrong halo would change them).
#[test]
fn compact_and_npy_cubes_agree_bit_for_bit_through_separation() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    let common = ["-D", "res=40", "--spp", "8", "--tile-size", "8", "--no-progress", "--no-error-vs-time"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "c"]).args(common));
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "n", "--cube-format", "npy"]).args(common));
    let (c, n) = (tmp.path().join("c/view_0000"), tmp.path().join("n/view_0000"));
    assert!(!c.join("transient.npy").exists() && !n.join("transient.cube").exists());
    let compact = CubeReader::open(&c.join("transient.cube"), "c").unwrap().read_all().unwrap();
    let dense = read_npy(&n.join("transient.npy")).unwrap();
    assert_eq!(dense.shape, vec![40, 40, 300]);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&compact.data), bits(&dense.data));
    let (c_size, n_size) =
        (fs::metadata(c.join("transient.cube")).unwrap().len(), fs::metadata(n.join("transient.npy")).unwrap().len());
    // At 8 spp a pixel's span of ~90 bins holds ~8 non-zero values: those values alone, 4 bytes
    // each with the 8-byte span header, are 3.3 % of the dense 4 · 300 bytes a pixel, and the
    // spans uncompressed 31 %. Measured 3.6 % (the default layout, README "Benchmarks"); 6 %
    // fails when compression stops removing the zeros inside spans or the spans stop dropping
    // the bins outside them.
    assert!(c_size * 100 < n_size * 6, "compact {c_size} bytes against dense {n_size}");
    for (render, out) in [("c", "cs"), ("n", "ns")] {
        run_ok(scene2nerf(tmp.path()).args(["separate", "-q", "--method", "spatial-window", render, "-o", out]));
    }
    for f in ["direct.exr", "indirect.exr"] {
        let a = fs::read(tmp.path().join("cs/view_0000").join(f)).unwrap();
        assert_eq!(a, fs::read(tmp.path().join("ns/view_0000").join(f)).unwrap(), "{f}");
    }
    // Re-rendering in the other format replaces the cube instead of leaving two.
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "c", "--cube-format", "npy"]).args(common));
    assert!(c.join("transient.npy").is_file() && !c.join("transient.cube").exists());
}

/// `--cube-precision float16`: the header says the cube is lossy and the reader returns the
/// float32 render's values (the same seed draws the same samples) rounded to float16, within
/// `cubes::float16_tolerance` (2^-11 relative for every bin at least 2^-28 of its pixel's
/// largest); render.json records it; a dense float16 cube is refused; and a float32 render into
/// the folder re-renders the view instead of taking it as complete.
#[test]
fn float16_cubes_are_the_float32_render_rounded_and_say_so() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    let common = ["-D", "res=24", "--spp", "8", "--no-progress", "--no-error-vs-time"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "single"]).args(common));
    let half = ["-o", "half", "--cube-precision", "float16"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(half).args(common));
    let (single, half_dir) = (tmp.path().join("single/view_0000"), tmp.path().join("half/view_0000"));
    let exact = CubeReader::open(&single.join("transient.cube"), "single").unwrap().read_all().unwrap();
    let reader = CubeReader::open(&half_dir.join("transient.cube"), "half").unwrap();
    assert_eq!(reader.precision(), Precision::Float16);
    let rounded = reader.read_all().unwrap();
    let mut lit = 0;
    for (h, r) in exact.data.chunks_exact(exact.bins).zip(rounded.data.chunks_exact(exact.bins)) {
        let max = h.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (&x, &y) in h.iter().zip(r) {
            assert!((y as f64 - x as f64).abs() <= cubes::float16_tolerance(x, max), "{x} read back as {y}");
            lit += usize::from(x != 0.0);
        }
    }
    assert!(lit > 1000, "the corner lights many bins: {lit}");
    let size = |d: &Path| fs::metadata(d.join("transient.cube")).unwrap().len();
    assert!(size(&half_dir) < size(&single), "float16 {} bytes, float32 {}", size(&half_dir), size(&single));
    assert_eq!(render_json(&tmp.path().join("half"))["cube_precision"], "float16");
    let dense = ["-o", "dense", "--cube-format", "npy", "--cube-precision", "float16"];
    let err = run_err(scene2nerf(tmp.path()).arg("render").arg(&scene).args(dense).args(common));
    assert!(err.contains("--cube-precision float16 needs --cube-format compact"), "{err}");
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "half"]).args(common));
    let back = CubeReader::open(&half_dir.join("transient.cube"), "half").unwrap();
    assert_eq!(back.precision(), Precision::Float32, "a float32 render replaces the float16 view");
}

/// A render that cannot fit on its disk is refused before anything is written: a 1 MB tmpfs
/// against 64 views of 300 bins (dense 64 × 16 × 16 × 300 × 4 = 19.7 MB; compact far more than
/// 1 MB with the images). Needs root to mount; skips with the reason otherwise.
#[test]
fn a_render_that_will_not_fit_is_refused_before_it_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let disk = tmp.path().join("disk");
    fs::create_dir_all(&disk).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"])
        .arg(&disk)
        .output()
        .is_ok_and(|o| o.status.success());
    if !mounted {
        eprintln!("SKIPPED: cannot mount a 1 MB tmpfs here (needs root and mount rights)");
        return;
    }
    let poses = tmp.path().join("poses.txt");
    let line = "2 1 2  0 0 0  0 1 0  40 0.01 100 16 16 0\n";
    fs::write(&poses, line.repeat(64)).unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    let out = disk.join("out");
    let args = ["--spp", "4", "--bins", "300", "--no-progress", "--no-error-vs-time"];
    let err = run_err(
        scene2nerf(tmp.path()).arg("render").arg(&scene).arg("--poses").arg(&poses).arg("-o").arg(&out).args(args),
    );
    let listing: Vec<_> = fs::read_dir(&disk).unwrap().map(|e| e.unwrap().file_name()).collect();
    let _ = std::process::Command::new("umount").arg(&disk).status();
    assert!(err.contains("not enough disk space") && err.contains("64 views") && err.contains("MB are free"), "{err}");
    assert!(listing.is_empty(), "nothing may be written: {listing:?}");
}

/// `SCENE2NERF_ISA` picks the instruction set of the path loop: the baseline renders the same
/// bytes as the default (the widest this CPU has), and a name the CPU cannot run is refused
/// with the variable, the value and the choices, before anything is written.
#[test]
fn every_instruction_set_writes_the_same_cube_and_a_bad_one_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    let common = ["-D", "res=12", "--spp", "4", "--no-progress", "--no-error-vs-time", "--cube-format", "npy"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "widest"]).args(common));
    run_ok(
        scene2nerf(tmp.path())
            .env("SCENE2NERF_ISA", "baseline")
            .arg("render")
            .arg(&scene)
            .args(["-o", "base"])
            .args(common),
    );
    for f in ["transient.npy", "steady.exr", "direct_gt.exr", "indirect_gt.exr"] {
        let a = fs::read(tmp.path().join("widest/view_0000").join(f)).unwrap();
        assert!(a == fs::read(tmp.path().join("base/view_0000").join(f)).unwrap(), "{f} differs");
    }
    let err = run_err(
        scene2nerf(tmp.path()).env("SCENE2NERF_ISA", "mmx").arg("render").arg(&scene).args(["-o", "bad"]).args(common),
    );
    assert!(err.contains("SCENE2NERF_ISA=mmx") && err.contains("baseline"), "{err}");
    assert!(!tmp.path().join("bad/view_0000/view.json").exists());
}

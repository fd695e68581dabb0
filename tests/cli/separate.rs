//! `scene2nerf separate` on small render folders built from the real Mitsuba references
//! (fixtures/mitsuba/{plane,corner}): transient = transient_all.npy, exact direct =
//! Σ_t transient_direct.npy, exact indirect = Σ_t (all − direct).

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use scene2nerf::io::{self, Image};

use crate::util::{fixture, run_err, run_ok, scene2nerf};

/// Writes a render folder of `views` copies of the Mitsuba reference `scene` under `root`,
/// with the film of its meta.json; `gt` adds the exact split.
pub fn mitsuba_render(root: &Path, scene: &str, views: usize, gt: bool) -> PathBuf {
    let src = fixture(&format!("mitsuba/{scene}"));
    let meta: Value = serde_json::from_str(&fs::read_to_string(src.join("meta.json")).unwrap()).unwrap();
    let film = &meta["film"];
    let all = io::read_npy(&src.join("transient_all.npy")).unwrap();
    let direct = io::read_npy(&src.join("transient_direct.npy")).unwrap();
    let (h, w, t) = (all.shape[0], all.shape[1], all.shape[2]);
    let sums = |a: &[f32]| -> Vec<f32> {
        a.chunks_exact(t).map(|c| c.iter().map(|&v| v as f64).sum::<f64>() as f32).collect()
    };
    let d = sums(&direct.data);
    let i: Vec<f32> = sums(&all.data).iter().zip(&d).map(|(a, d)| a - d).collect();
    let dir = root.join(format!("render_{scene}"));
    let mut list = vec![];
    for v in 0..views {
        let name = format!("view_{v:04}");
        let vd = dir.join(&name);
        fs::create_dir_all(&vd).unwrap();
        // mitransient's H×W×T×1 layout, as the renderer may also write it.
        fs::copy(src.join("transient_all.npy"), vd.join("transient.npy")).unwrap();
        if gt {
            io::write_exr(&vd.join("direct_gt.exr"), &Image { width: w, height: h, channels: 1, data: d.clone() })
                .unwrap();
            io::write_exr(&vd.join("indirect_gt.exr"), &Image { width: w, height: h, channels: 1, data: i.clone() })
                .unwrap();
        }
        fs::write(vd.join("view.json"), json!({"index": v, "seconds": 1.0}).to_string()).unwrap();
        let identity = json!([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]);
        list.push(json!({"index": v, "name": name, "dir": name, "transform_matrix": identity}));
    }
    let render = json!({
        "width": w, "height": h, "temporal_bins": t,
        "start_opl": film["start_opl"], "bin_width_opl": film["bin_width_opl"],
        "views": list, "source": format!("fixtures/mitsuba/{scene}")
    });
    fs::write(dir.join("render.json"), serde_json::to_string_pretty(&render).unwrap()).unwrap();
    dir
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

#[test]
fn paper_window_reproduces_the_issue_figure_and_writes_the_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "corner", 1, true);
    let out = tmp.path().join("sep");
    run_ok(
        scene2nerf(tmp.path())
            .args(["separate", "--method", "peak-window"])
            .arg(&render)
            .arg("-o")
            .arg(&out)
            .arg("--quiet"),
    );
    let report = read_json(&out.join("separation.json"));
    assert_eq!(report["method"], "peak-window");
    // The issue measured ≈ 16.6 dB for K = 5 on corner; our white level (q99 of the exact steady
    // image) reproduces it to the second decimal. Direct and indirect errors are equal and
    // opposite per pixel (they sum to the same total) and share the white level, so the PSNRs
    // coincide.
    let d = report["mean"]["direct_psnr"].as_f64().unwrap();
    let i = report["mean"]["indirect_psnr"].as_f64().unwrap();
    assert!((d - 16.60).abs() < 0.05, "direct {d}");
    assert!((i - d).abs() < 1e-6, "indirect {i}");
    for f in ["direct.exr", "indirect.exr", "direct.png", "indirect.png", "view.json"] {
        assert!(out.join("view_0000").join(f).is_file(), "{f}");
    }
    // direct + indirect is the whole histogram.
    let (de, ie) = (
        io::read_exr(&out.join("view_0000/direct.exr")).unwrap(),
        io::read_exr(&out.join("view_0000/indirect.exr")).unwrap(),
    );
    let steady = io::read_npy(&fixture("mitsuba/corner/steady_all.npy")).unwrap();
    let total: f64 = de.data.chunks(4).zip(ie.data.chunks(4)).map(|(a, b)| (a[0] + b[0]) as f64).sum();
    let want: f64 = steady.data.iter().map(|&v| v as f64).sum::<f64>() * 0.998_526_6;
    // steady_all includes the 0.147% of light beyond the time window (meta.json).
    assert!((total - want).abs() < 1e-3 * want, "{total} vs {want}");
}

#[test]
fn compare_ranks_the_methods_on_both_fixture_scenes() {
    let tmp = tempfile::tempdir().unwrap();
    let mut best = vec![];
    let (mut footprint, mut neighbours) = (vec![], vec![]);
    for scene in ["plane", "corner"] {
        let render = mitsuba_render(tmp.path(), scene, 1, true);
        let out = tmp.path().join(format!("cmp_{scene}"));
        let stdout =
            run_ok(scene2nerf(tmp.path()).args(["separate", "--compare", "--quiet"]).arg(&render).arg("-o").arg(&out))
                .stdout;
        let table = String::from_utf8(stdout).unwrap();
        eprintln!("{scene}:\n{table}");
        for m in scene2nerf::transient::separation::Method::NAMES {
            assert!(table.contains(m), "{table}");
            assert!(out.join("compare").join(m).join("separation.json").is_file());
        }
        let rows = read_json(&out.join("compare.json"))["rows"].as_array().unwrap().clone();
        let mean = |m: &str| rows.iter().find(|r| r["method"] == m).unwrap()["mean"].clone();
        let psnr = |m: &str| {
            let (d, i) = (mean(m)["direct_psnr"].as_f64().unwrap(), mean(m)["indirect_psnr"].as_f64().unwrap());
            d.min(i)
        };
        best.push((scene, psnr("peak-window"), psnr("first-return"), psnr("spatial-window")));
        footprint.push(psnr("footprint"));
        neighbours.push(psnr("footprint-neighbours"));
    }
    // The footprint window, measured 98.7 dB on plane (its windows hold every pulse whole and
    // there is no indirect light: only float rounding is left) and 29.95 dB on corner, where
    // indirect light from the adjacent walls arrives inside the direct bins at the creases.
    assert!(footprint[0] > 90.0 && footprint[1] > 29.8, "footprint {footprint:?}");
    // Taking the indirect light under each window from the neighbours at the same time instead
    // of a ramp: measured 98.7 dB on plane (no indirect light, nothing changes) and 35.82 dB on
    // corner, the issue's 35 dB with 0.8 dB to spare (deterministic: only a change of method
    // moves it).
    assert!(neighbours[0] > 90.0 && neighbours[1] > 35.5, "footprint-neighbours {neighbours:?}");
    // Measured (clean Mitsuba references, 32×32): plane 7.53 / 42.32 / 51.12 dB, corner
    // 16.60 / 28.23 / 30.38 dB for peak-window K=5 / first-return / spatial-window. The methods
    // are deterministic, so only a change of method moves these; the bounds are the issue's
    // (≥ 30 dB for the best method, direct and indirect) and 0.1–0.3 dB under the others.
    let (_, pw, fr, sw) = best[0];
    assert!(pw < 8.0 && fr > 42.0 && sw > 50.8, "plane {best:?}");
    let (_, pw, fr, sw) = best[1];
    assert!((pw - 16.6).abs() < 0.05 && fr > 28.1 && sw >= 30.0, "corner {best:?}");
    assert!(sw > fr && fr > pw);
}

#[test]
fn the_default_method_is_the_footprint_window_with_neighbour_indirect() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "plane", 1, true);
    let out = tmp.path().join("sep");
    run_ok(scene2nerf(tmp.path()).args(["separate", "-q"]).arg(&render).arg("-o").arg(&out));
    let report = read_json(&out.join("separation.json"));
    assert_eq!(report["method"], "footprint-neighbours");
    assert_eq!(report["options"]["method"]["name"], "footprint-neighbours");
    let help = String::from_utf8(run_ok(scene2nerf(tmp.path()).args(["separate", "--help"])).stdout).unwrap();
    assert!(help.contains("[default: footprint-neighbours]"), "{help}");
}

/// The corner through the SPAD model at the issue's 10^4 photons a pixel (50 ps jitter, 1 kHz
/// dark counts, seed 1): the default method, which reads the sensor's jitter and noise from
/// render.json, keeps both components above the issue's 30 dB.
#[test]
fn the_default_method_holds_30_db_on_the_corner_through_the_spad() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "corner", 1, true);
    let counts = tmp.path().join("spad");
    run_ok(scene2nerf(tmp.path()).arg("spad").arg(&render).arg("-o").arg(&counts).args([
        "--photons",
        "1e4",
        "--jitter-ps",
        "50",
        "--dark-rate",
        "1000",
        "--seed",
        "1",
        "-q",
    ]));
    let out = tmp.path().join("sep");
    run_ok(scene2nerf(tmp.path()).args(["separate", "-q"]).arg(&counts).arg("-o").arg(&out));
    let mean = read_json(&out.join("separation.json"))["mean"].clone();
    let (d, i) = (mean["direct_psnr"].as_f64().unwrap(), mean["indirect_psnr"].as_f64().unwrap());
    // Measured 33.5 / 33.8 dB (the footprint window with its ramp: 27.5 / 27.7). The photon
    // counts are seeded, so the margin covers only a change of the noise model's draws.
    assert!(d > 32.5 && i > 32.5, "direct {d}, indirect {i}");
}

/// `separate` streams a cube in bands of tile rows with the method's support radius of halo
/// rows; the neighbour estimate reads two rows around a pixel, so a band's images must equal
/// the split of the whole cube in memory, bit for bit, on a render with 8-row tiles.
#[test]
fn the_default_method_streams_bands_like_the_whole_cube() {
    use scene2nerf::cubes::CubeReader;
    use scene2nerf::transient::separation::{self, Method, Noise};
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("mitsuba/corner/corner.xml");
    let args = ["-D", "res=40", "--spp", "16", "--tile-size", "8", "--no-progress", "--no-error-vs-time"];
    run_ok(scene2nerf(tmp.path()).arg("render").arg(&scene).args(["-o", "r"]).args(args));
    run_ok(scene2nerf(tmp.path()).args(["separate", "-q", "r", "-o", "s"]));
    let cube = CubeReader::open(&tmp.path().join("r/view_0000/transient.cube"), "r").unwrap().read_all().unwrap();
    let (direct, indirect) = separation::split_cube(&Method::DEFAULT, &cube, &Noise::CLEAN);
    for (name, want) in [("direct.exr", direct), ("indirect.exr", indirect)] {
        let got = io::read_exr(&tmp.path().join("s/view_0000").join(name)).unwrap();
        let got: Vec<u32> = got.data.chunks(got.channels).map(|p| p[0].to_bits()).collect();
        assert_eq!(got, want.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), "{name}");
    }
}

#[test]
fn views_are_resumed_and_redone_when_the_options_change() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "plane", 2, true);
    let out = tmp.path().join("sep");
    run_ok(scene2nerf(tmp.path()).args(["separate", "--method", "first-return"]).arg(&render).arg("-o").arg(&out));
    let first = read_json(&out.join("separation.json"));
    let again =
        run_ok(scene2nerf(tmp.path()).args(["separate", "--method", "first-return"]).arg(&render).arg("-o").arg(&out));
    let log = String::from_utf8_lossy(&again.stderr);
    assert_eq!(log.matches("already separated").count(), 2, "{log}");
    assert_eq!(read_json(&out.join("separation.json"))["views"], first["views"]);
    // A finished view's record is what is reused: delete one view's record and only it is redone.
    fs::remove_file(out.join("view_0001/view.json")).unwrap();
    let third =
        run_ok(scene2nerf(tmp.path()).args(["separate", "--method", "first-return"]).arg(&render).arg("-o").arg(&out));
    assert_eq!(String::from_utf8_lossy(&third.stderr).matches("already separated").count(), 1);
    // Other options: redone.
    let other =
        run_ok(scene2nerf(tmp.path()).args(["separate", "--method", "peak-window"]).arg(&render).arg("-o").arg(&out));
    assert!(!String::from_utf8_lossy(&other.stderr).contains("already separated"));
    assert_eq!(read_json(&out.join("separation.json"))["method"], "peak-window");
}

#[test]
fn complete_only_separates_the_finished_part_of_a_running_render() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "corner", 3, true);
    fs::remove_file(render.join("view_0001/view.json")).unwrap();
    let out = tmp.path().join("sep");
    run_ok(
        scene2nerf(tmp.path())
            .args(["separate", "-q", "--complete-only", "--method", "spatial-window"])
            .arg(&render)
            .arg("-o")
            .arg(&out),
    );
    let report = read_json(&out.join("separation.json"));
    assert_eq!(report["views_incomplete"], json!(["view_0001"]));
    assert_eq!(report["views"].as_array().unwrap().len(), 2);
    assert!(!out.join("view_0001").exists());
    assert!(out.join("view_0002/direct.exr").is_file());
}

#[test]
fn without_the_exact_split_there_are_images_but_no_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let render = mitsuba_render(tmp.path(), "plane", 1, false);
    let out = tmp.path().join("sep");
    run_ok(scene2nerf(tmp.path()).args(["separate", "-q"]).arg(&render).arg("-o").arg(&out));
    let report = read_json(&out.join("separation.json"));
    assert!(report["white_level"].is_null() && report["mean"]["direct_psnr"].is_null(), "{report}");
    assert_eq!(report["mean"]["views_scored"], 0);
    assert!(out.join("view_0000/direct.exr").is_file());
}

#[test]
fn bad_input_fails_clearly_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sep");

    // No render.json.
    fs::create_dir_all(tmp.path().join("empty")).unwrap();
    let err = run_err(scene2nerf(tmp.path()).args(["separate", "empty", "-o"]).arg(&out));
    assert!(err.contains("render.json"), "{err}");
    assert!(!out.exists());

    // A cube of the wrong shape in the second view.
    let render = mitsuba_render(tmp.path(), "plane", 2, true);
    io::write_npy(&render.join("view_0001/transient.npy"), &[32, 32, 299], &vec![0.0; 32 * 32 * 299]).unwrap();
    let err = run_err(scene2nerf(tmp.path()).args(["separate"]).arg(&render).arg("-o").arg(&out));
    assert!(err.contains("view view_0001") && err.contains("32×32×299") && err.contains("300"), "{err}");
    assert!(!out.exists(), "partial output after a shape error");

    // NaN in a histogram: the view and the pixel are named.
    let render = mitsuba_render(tmp.path(), "corner", 1, true);
    let path = render.join("view_0000/transient.npy");
    let mut cube = io::read_npy(&path).unwrap();
    cube.data[(5 * 32 + 7) * 300 + 42] = f32::NAN;
    io::write_npy(&path, &cube.shape, &cube.data).unwrap();
    let err = run_err(scene2nerf(tmp.path()).args(["separate"]).arg(&render).arg("-o").arg(&out));
    assert!(err.contains("view view_0000") && err.contains("row 5, col 7") && err.contains("bin 42"), "{err}");
    assert!(!out.exists(), "partial output after a NaN");

    // An incomplete view (no view.json).
    let render = mitsuba_render(tmp.path(), "plane", 1, true);
    fs::remove_file(render.join("view_0000/view.json")).unwrap();
    let err = run_err(scene2nerf(tmp.path()).args(["separate"]).arg(&render).arg("-o").arg(&out));
    assert!(err.contains("incomplete"), "{err}");
    let err = run_err(scene2nerf(tmp.path()).args(["separate", "--complete-only"]).arg(&render).arg("-o").arg(&out));
    assert!(err.contains("no view") && err.contains("complete"), "{err}");
    assert!(!out.exists());

    // Writing into the render folder itself would overwrite the renderer's view.json files.
    let render = mitsuba_render(tmp.path(), "plane", 1, true);
    let err = run_err(scene2nerf(tmp.path()).args(["separate"]).arg(&render).arg("-o").arg(&render));
    assert!(err.contains("must differ"), "{err}");

    // --coates on a clean render.
    let render = mitsuba_render(tmp.path(), "corner", 1, false);
    let err = run_err(scene2nerf(tmp.path()).args(["separate", "--coates"]).arg(&render).arg("-o").arg(&out));
    assert!(err.contains("--coates") && err.contains("spad"), "{err}");
    assert!(!out.exists());
}

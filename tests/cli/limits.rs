//! The size policy (`limits`) at the command line: flags and files that ask for more than a
//! machine can hold fail with exit status 1 and a message naming the number, the limit and the
//! environment variable that changes it; no panic, no abort, nothing marked done.

use crate::util::{fixture, run_err, run_ok, scene2nerf};

/// `render` of the plane fixture at 4×4 pixels with `extra` flags; its stderr (it must fail).
fn render_err(extra: &[&str]) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let mut cmd = scene2nerf(tmp.path());
    cmd.arg("render").arg(fixture("mitsuba/plane/plane.xml")).args(["-o", "out", "--no-progress", "-D", "res=4"]);
    let err = run_err(cmd.args(["--no-error-vs-time"]).args(extra));
    assert!(!tmp.path().join("out/view_0000/view.json").exists(), "{extra:?} marked a view done");
    err
}

#[test]
fn render_bins_spp_and_film_beyond_the_limits_are_errors() {
    // 4·10^9 bins asked for 4 TB a tile; now the window is refused before anything is built.
    let err = render_err(&["--bins", "4000000000"]);
    assert!(err.contains("4000000000") && err.contains("SCENE2NERF_MAX_BINS"), "{err}");
    // Within the bin limit, but 16×16 pixels × 10^6 bins × threads is beyond the memory limit.
    let err = render_err(&["--bins", "1000000", "--tile-size", "256"]);
    assert!(err.contains("memory limit") && err.contains("SCENE2NERF_MAX_MEMORY"), "{err}");
    let err = render_err(&["--spp", "4000000000"]);
    assert!(err.contains("samples per pixel") && err.contains("SCENE2NERF_MAX_SPP"), "{err}");
    let err = render_err(&["--width", "100000"]);
    assert!(err.contains("100000") && err.contains("SCENE2NERF_MAX_IMAGE_SIDE"), "{err}");
}

#[test]
fn render_views_of_usize_max_is_an_error_not_an_overflow() {
    for views in ["18446744073709551615", "0..=18446744073709551615", "18446744073709551615.."] {
        let err = render_err(&["--views", views]);
        assert!(err.contains("--views"), "{views}: {err}");
    }
}

#[test]
fn xml_film_beyond_the_limits_names_the_line() {
    // plane.xml: `<integer name="width" value="$res"/>` on line 31, temporal_bins on line 33.
    let tmp = tempfile::tempdir().unwrap();
    for (define, needle, line) in
        [("temporal_bins=4000000000", "SCENE2NERF_MAX_BINS", 33), ("res=1000000", "SCENE2NERF_MAX_IMAGE_SIDE", 31)]
    {
        let err = run_err(scene2nerf(tmp.path()).arg("render").arg(fixture("mitsuba/plane/plane.xml")).args([
            "-o",
            "out",
            "--no-progress",
            "-D",
            define,
        ]));
        assert!(err.contains(needle) && err.contains(&format!("plane.xml:{line}")), "{define}: {err}");
    }
}

#[test]
fn spad_jitter_of_a_terasecond_is_capped_to_the_window() {
    let tmp = tempfile::tempdir().unwrap();
    run_ok(scene2nerf(tmp.path()).arg("render").arg(fixture("mitsuba/plane/plane.xml")).args([
        "-o",
        "clean",
        "--no-progress",
        "--no-error-vs-time",
        "-D",
        "res=4",
        "--spp",
        "4",
        "--bins",
        "40",
    ]));
    // 10^12 ps is σ ≈ 10^10 bins: the kernel used to take terabytes; now it stops at the window.
    run_ok(scene2nerf(tmp.path()).args(["spad", "clean", "-o", "noisy", "-q", "--jitter-ps", "1e12"]));
    assert!(tmp.path().join("noisy/render.json").is_file());
}

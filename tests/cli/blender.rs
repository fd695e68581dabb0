//! The Blender add-on (`blender_addon/`), tested in real Blender: each test runs one module of
//! `blender_addon/tests/` with the Python that has `bpy` (`util::python_with("bpy")`), handing it
//! this build's `scene2nerf` binary, so the add-on's Sweep and Build dataset call the real CLI.
//! Blender gets a fresh HOME and BLENDER_USER_RESOURCES in a temporary folder, so it never
//! reads or writes the user's own settings. Skips (with the reason) when `bpy` is missing.

use std::path::Path;
use std::process::Command;

use crate::util;

/// Runs the add-on's Python test modules, installed as `install` ("legacy" add-on folder or
/// "extension" zip), and fails with their output unless every test passed.
fn addon_tests(modules: &[&str], install: &str) {
    let Some(python) = util::python_with("bpy") else { return };
    let home = tempfile::tempdir().expect("temporary HOME");
    let runner = Path::new(env!("CARGO_MANIFEST_DIR")).join("blender_addon/tests/run.py");
    let out = Command::new(&python)
        .arg(&runner)
        .arg("--bin")
        .arg(env!("CARGO_BIN_EXE_scene2nerf"))
        .args(modules)
        .env("HOME", home.path())
        .env("BLENDER_USER_RESOURCES", home.path().join("blender"))
        .env("SCENE2NERF_TEST_INSTALL", install)
        .env("TMPDIR", home.path())
        .env_remove("SCENE2NERF_BIN")
        .output()
        .expect("spawning Python");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "add-on tests {modules:?} ({install}) failed with {}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        out.status
    );
    // The runner exits 0 only when tests ran; say how many, for the log.
    let summary = stderr.lines().rev().find(|l| l.starts_with("Ran ")).unwrap_or("no summary");
    eprintln!("{modules:?} ({install}): {summary}");
}

#[test]
fn addon_registers_with_panel_and_preferences() {
    addon_tests(&["test_register"], "legacy");
}

#[test]
fn addon_installs_as_an_extension_zip() {
    addon_tests(&["test_register", "test_sweep"], "extension");
}

#[test]
fn addon_import_poses_through_convert_reproduce_the_views() {
    addon_tests(&["test_import_poses"], "legacy");
}

#[test]
fn addon_sweep_cameras_frame_the_object() {
    addon_tests(&["test_sweep"], "legacy");
}

#[test]
fn addon_export_poses_equal_blenders_matrices_and_projection() {
    addon_tests(&["test_export_poses"], "legacy");
}

#[test]
fn addon_cli_bridge_runs_the_real_binary() {
    addon_tests(&["test_cli_bridge"], "legacy");
}

#[test]
fn addon_build_dataset_exports_and_runs_the_cli() {
    addon_tests(&["test_build_dataset"], "legacy");
}

#[test]
fn addon_build_dataset_ui_polls_the_job_and_cancels() {
    addon_tests(&["test_modal"], "legacy");
}

//! Helpers for running the real executable.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository's `fixtures/` folder.
pub fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(rel)
}

/// A command running the built `scene2nerf` binary in `dir`.
pub fn scene2nerf(dir: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_scene2nerf"));
    cmd.current_dir(dir);
    cmd
}

/// Runs `cmd` and panics with its output unless it succeeded.
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("spawning scene2nerf");
    assert!(
        out.status.success(),
        "{cmd:?} failed with {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `cmd`, asserts it failed with a non-zero exit and no panic, and returns its stderr.
pub fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().expect("spawning scene2nerf");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{cmd:?} should have failed; stderr:\n{stderr}");
    assert_eq!(out.status.code(), Some(1), "{cmd:?}: expected exit 1; stderr:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{cmd:?} panicked:\n{stderr}");
    stderr
}

/// The Python interpreter for tests that need real Mitsuba or Blender: `SCENE2NERF_PYTHON`, else
/// `python3`. Returns None (and the test prints why it skips) when `module` cannot be imported.
pub fn python_with(module: &str) -> Option<PathBuf> {
    let python = std::env::var_os("SCENE2NERF_PYTHON").map(PathBuf::from).unwrap_or_else(|| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", &format!("import {module}")])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        Some(python)
    } else {
        eprintln!(
            "SKIPPED: Python module `{module}` is not importable by {} (set SCENE2NERF_PYTHON; .ci/run installs it)",
            python.display()
        );
        None
    }
}

//! Resumable pipeline stages.
//!
//! A stage is skipped when it finished before with the same key: the key is a JSON value holding
//! every parameter of the stage and the fingerprints of its inputs (file contents, or the key of
//! the stage before). Each finished stage leaves `DIR/stages/<name>.json` (written atomically,
//! last): its key, fingerprint, seconds and what it reported. A stage that was interrupted has
//! no record, so it runs again — and the work it had finished survives when the stage itself
//! resumes (the renderer skips complete views, training resumes from its checkpoint).
//!
//! Fingerprints are FNV-1a 64-bit hashes: stable across builds, platforms and Rust versions
//! (`std`'s hasher is not), and plenty for detecting changed inputs (this is not security).

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::io;

/// The record a finished stage leaves behind.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub fingerprint: String,
    pub key: Value,
    pub seconds: f64,
    /// CPU seconds of the process while the stage worked (all threads; `crate::clock`): on a
    /// shared machine, what the stage costs whatever the load. Absent in older records.
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    /// Whatever the stage reported (numbers for the report).
    pub summary: Value,
}

/// Whether a stage ran or was skipped, and its record.
#[derive(Clone, Debug)]
pub struct StageOutcome {
    pub record: StageRecord,
    pub skipped: bool,
}

/// The stages of one run directory.
#[derive(Clone, Debug)]
pub struct Stages {
    dir: PathBuf,
}

impl Stages {
    pub fn new(run_dir: &Path) -> Stages {
        Stages { dir: run_dir.join("stages") }
    }

    fn record_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    /// The record of `name` if it finished with exactly `key`.
    pub fn finished(&self, name: &str, key: &Value) -> Option<StageRecord> {
        let text = fs::read_to_string(self.record_path(name)).ok()?;
        let record: StageRecord = serde_json::from_str(&text).ok()?;
        (record.fingerprint == fingerprint_value(key)).then_some(record)
    }

    /// Runs `work` unless `name` already finished with `key`; records it when it succeeds.
    /// `work` returns a summary for the report. A failed stage leaves no record.
    pub fn run(&self, name: &str, key: Value, work: impl FnOnce() -> Result<Value>) -> Result<StageOutcome> {
        if let Some(record) = self.finished(name, &key) {
            return Ok(StageOutcome { record, skipped: true });
        }
        // An outdated record must not survive a failed re-run.
        let path = self.record_path(name);
        if path.exists() {
            fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
        }
        let start = Instant::now();
        let cpu_start = crate::clock::process_cpu_seconds();
        let summary = work().with_context(|| format!("stage `{name}`"))?;
        let record = StageRecord {
            name: name.to_string(),
            fingerprint: fingerprint_value(&key),
            key,
            seconds: start.elapsed().as_secs_f64(),
            cpu_seconds: Some(crate::clock::process_cpu_seconds() - cpu_start),
            summary,
        };
        io::write_json_atomic(&path, &record)?;
        Ok(StageOutcome { record, skipped: false })
    }
}

pub use crate::converters::hash::{fnv1a, FNV_OFFSET};

/// The fingerprint of a JSON value (its compact serialisation, keys in insertion order).
pub fn fingerprint_value(value: &Value) -> String {
    format!("{:016x}", fnv1a(value.to_string().as_bytes(), FNV_OFFSET))
}

/// The fingerprint of files' contents and names, in the order given.
pub fn fingerprint_files(paths: &[PathBuf]) -> Result<String> {
    let mut hash = FNV_OFFSET;
    for path in paths {
        let bytes = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        hash = fnv1a(path.to_string_lossy().as_bytes(), hash);
        hash = fnv1a(&(bytes.len() as u64).to_le_bytes(), hash);
        hash = fnv1a(&bytes, hash);
    }
    Ok(format!("{hash:016x}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        // From the FNV reference (Fowler, Noll, Vo): "" → cbf29ce484222325, "a" → af63dc4c8601ec8c.
        assert_eq!(fnv1a(b"", FNV_OFFSET), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a", FNV_OFFSET), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar", FNV_OFFSET), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn a_stage_runs_once_per_key_and_a_failure_leaves_no_record() {
        let dir = tempfile::tempdir().unwrap();
        let stages = Stages::new(dir.path());
        let mut runs = 0;
        let first = stages
            .run("render", json!({"spp": 4}), || {
                runs += 1;
                Ok(json!({"n": 1}))
            })
            .unwrap();
        assert!(!first.skipped);
        let again = stages
            .run("render", json!({"spp": 4}), || {
                runs += 1;
                Ok(json!({}))
            })
            .unwrap();
        assert!(again.skipped);
        assert_eq!(again.record.summary, json!({"n": 1}));
        assert_eq!(runs, 1);
        // A changed key runs again; if it fails, the old record is gone too.
        let failed = stages.run("render", json!({"spp": 8}), || anyhow::bail!("interrupted"));
        assert!(format!("{:#}", failed.unwrap_err()).contains("stage `render`: interrupted"));
        assert!(stages.finished("render", &json!({"spp": 4})).is_none());
    }
}

//! Property and regression tests for every parser of user bytes (the targets of
//! `fuzz/targets.rs`, shared with the fuzzer `examples/fuzz.rs`): arbitrary bytes, truncations
//! of the real fixtures at every length class, and random mutations of them (bit flips, nasty
//! numbers such as NaN, Inf and 2^64 − 1 as text, repeated ranges for deep nesting, splices)
//! must give `Ok` or an error with a message, never a panic. Every input the fuzzer found and
//! that was kept in `fuzz/regressions/TARGET/` is replayed.
//!
//! Case counts keep the whole file to a few seconds in CI; the fuzzer runs far more.

#[path = "../fuzz/targets.rs"]
mod targets;

use proptest::prelude::*;
use targets::{mutate, seeds, Rng, Target, TARGETS};

/// Targets with a known defect whose property cases are not run yet (none today).
const KNOWN_DEFECTS: &[&str] = &[];

fn target(name: &str) -> &'static Target {
    TARGETS.iter().find(|t| t.name == name).unwrap_or_else(|| panic!("no target {name}"))
}

/// Runs `target` on `bytes` in a fresh scratch folder; fails on a panic or an empty message.
fn check(target: &Target, bytes: &[u8]) -> Result<(), TestCaseError> {
    let scratch = tempfile::tempdir().unwrap();
    let result = std::panic::catch_unwind(|| (target.run)(bytes, scratch.path()));
    match result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(m)) => {
            prop_assert!(
                !m.trim().is_empty() && !m.starts_with("<an error with an empty"),
                "{}: empty message",
                target.name
            );
            Ok(())
        }
        Err(_) => Err(TestCaseError::fail(format!(
            "{} panicked on {} bytes: {:?}",
            target.name,
            bytes.len(),
            String::from_utf8_lossy(&bytes[..bytes.len().min(200)])
        ))),
    }
}

/// Lengths at which a seed is cut: the first bytes one by one, every power of two and its
/// neighbours, halves, and the last bytes.
fn cut_lengths(len: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (0..len.min(24)).collect();
    let mut p = 1usize;
    while p < len {
        out.extend([p - 1, p, p + 1]);
        p *= 2;
    }
    out.extend([len / 2, len / 3, len.saturating_sub(3), len.saturating_sub(2), len.saturating_sub(1)]);
    out.retain(|&n| n < len);
    out.sort_unstable();
    out.dedup();
    out
}

fn truncations(name: &str) {
    let t = target(name);
    let dir = tempfile::tempdir().unwrap();
    for (s, seed) in seeds(t, dir.path()).iter().enumerate() {
        for n in cut_lengths(seed.len()) {
            if let Err(e) = check(t, &seed[..n]) {
                panic!("seed {s} cut at {n} bytes: {e}");
            }
        }
    }
}

fn mutations(name: &str, cases: u32) {
    let t = target(name);
    let dir = tempfile::tempdir().unwrap();
    let corpus = seeds(t, dir.path());
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig { cases, ..ProptestConfig::default() });
    runner
        .run(&(any::<u64>(), proptest::collection::vec(any::<u8>(), 0..256)), |(seed, noise)| {
            check(t, &noise)?;
            if corpus.is_empty() {
                return Ok(());
            }
            let mut rng = Rng(seed);
            let a = &corpus[rng.below(corpus.len())];
            let b = &corpus[rng.below(corpus.len())];
            check(t, &mutate(a, b, &mut rng))
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
}

/// Replays `fuzz/regressions/TARGET/*` (every file but the `.txt` notes).
fn regressions(name: &str) {
    let t = target(name);
    let dir = targets::repo().join("fuzz/regressions").join(name);
    let Ok(entries) = std::fs::read_dir(&dir) else { return };
    for entry in entries {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "txt") {
            continue;
        }
        let bytes = std::fs::read(&path).unwrap();
        if let Err(e) = check(t, &bytes) {
            panic!("{}: {e}", path.display());
        }
    }
}

macro_rules! parser_properties {
    ($($name:ident: $cases:expr;)*) => {
        $(
            mod $name {
                #[test]
                fn truncated_fixtures_are_clean_errors_or_valid() {
                    super::truncations(stringify!($name));
                }

                #[test]
                fn arbitrary_and_mutated_bytes_never_panic() {
                    super::mutations(stringify!($name), $cases);
                }

                #[test]
                fn regressions_found_by_the_fuzzer_stay_fixed() {
                    super::regressions(stringify!($name));
                }
            }
        )*
    };
}

parser_properties! {
    ply: 96;
    obj: 64;
    gltf: 48;
    mitsuba_scene: 48;
    mitsuba_sensors: 96;
    blender_poses: 96;
    mitsuba_vectors: 128;
    transforms: 96;
    nerf_dataset: 64;
    exr: 64;
    png: 48;
    checkpoint: 64;
    transient_checkpoint: 48;
    manifest: 48;
    render_json: 96;
    cube: 96;
}

mod npy {
    #[test]
    fn truncated_fixtures_are_clean_errors_or_valid() {
        super::truncations("npy");
    }

    #[test]
    fn arbitrary_and_mutated_bytes_never_panic() {
        super::mutations("npy", 128);
    }

    /// Arrays that NumPy writes parse back.
    #[test]
    fn valid_arrays_parse_back() {
        for shape in [vec![3usize], vec![2, 3], vec![4, 4, 5, 1]] {
            let count: usize = shape.iter().product();
            let mut bytes = scene2nerf::io::npy_header(&shape);
            for i in 0..count {
                bytes.extend_from_slice(&(i as f32).to_le_bytes());
            }
            assert_eq!(scene2nerf::io::parse_npy(&bytes).unwrap().shape, shape);
        }
    }
}

#[test]
fn every_target_has_properties_and_seeds() {
    // A target added to fuzz/targets.rs must get a line in `parser_properties!` (or be a known
    // defect) and at least one seed to mutate.
    let covered = [
        "ply",
        "obj",
        "gltf",
        "mitsuba_scene",
        "mitsuba_sensors",
        "blender_poses",
        "mitsuba_vectors",
        "transforms",
        "nerf_dataset",
        "exr",
        "png",
        "checkpoint",
        "transient_checkpoint",
        "manifest",
        "render_json",
        "cube",
        "npy",
    ];
    let dir = tempfile::tempdir().unwrap();
    for t in TARGETS {
        assert!(covered.contains(&t.name) || KNOWN_DEFECTS.contains(&t.name), "{} has no property tests", t.name);
        assert!(!seeds(t, dir.path()).is_empty(), "{} has no seeds", t.name);
    }
}

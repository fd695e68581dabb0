//! Benchmark: N poses (default 1,000,000; `SCENE2NERF_BENCH_POSES` to change) converted between
//! every pair of pose formats, end to end through files: read file A, write file B. Prints a
//! table of seconds (rows: from, columns: to) and the per-format read and write times.
//!
//! Run with `cargo bench --bench convert`. Each cell shows CPU seconds of this (single-threaded)
//! process, from Linux's `/proc/self/schedstat`, which stays meaningful on a shared machine, and
//! the wall-clock seconds after a slash. The poses are a seeded random sweep (`random` pattern),
//! the same on every run.

use std::path::{Path, PathBuf};
use std::time::Instant;

/// CPU time of this process's main thread in seconds (Linux), or NaN where unavailable.
fn cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|t| t.parse::<f64>().ok()))
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

/// (CPU, wall) seconds of `f`.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let (c, t) = (cpu_seconds(), Instant::now());
    let out = f();
    (out, cpu_seconds() - c, t.elapsed().as_secs_f64())
}

use scene2nerf::converters::formats::{self, Format, ReadOptions};
use scene2nerf::converters::sweep::{self, Pattern};
use scene2nerf::converters::Camera;

fn write(format: Format, cams: &[Camera], path: &Path) {
    let text = formats::write_string(format, cams, "images").expect("writable poses");
    std::fs::write(path, text).expect("writing the bench file");
}

fn read(format: Format, path: &Path, size: (u32, u32)) -> Vec<Camera> {
    formats::read(path, format, &ReadOptions { image_size: Some(size), ..Default::default() }).expect("readable")
}

fn main() {
    let n: usize = std::env::var("SCENE2NERF_BENCH_POSES").ok().and_then(|s| s.parse().ok()).unwrap_or(1_000_000);
    let opts =
        sweep::Options { count: n, pattern: Pattern::Random, seed: 1, width: 800, height: 600, ..Default::default() };
    let cams = sweep::sweep(&opts).expect("a valid sweep");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = |f: Format, tag: &str| -> PathBuf { dir.path().join(format!("{tag}_{}.{}", f.name(), f.extension())) };

    println!("{n} poses, end to end through files: CPU s / wall s (single thread, shared machine)\n");
    println!("{:<16} {:>15} {:>15} {:>9}", "format", "write", "read", "MB");
    for f in Format::ALL {
        let ((), wc, ww) = timed(|| write(f, &cams, &file(f, "src")));
        let (got, rc, rw) = timed(|| read(f, &file(f, "src"), (800, 600)));
        assert_eq!(got.len(), n);
        let bytes = std::fs::metadata(file(f, "src")).map(|m| m.len()).unwrap_or(0);
        println!(
            "{:<16} {:>15} {:>15} {:>9.1}",
            f.name(),
            format!("{wc:.2} / {ww:.2}"),
            format!("{rc:.2} / {rw:.2}"),
            bytes as f64 / 1e6
        );
    }
    println!("\nconvert A → B (read file A, write file B): CPU s / wall s");
    print!("{:<16}", "from \\ to");
    for t in Format::ALL {
        print!(" {:>15}", t.name());
    }
    println!();
    for a in Format::ALL {
        print!("{:<16}", a.name());
        for b in Format::ALL {
            let (got, c, w) = timed(|| {
                let got = read(a, &file(a, "src"), (800, 600));
                write(b, &got, &file(b, "dst"));
                got
            });
            assert_eq!(got.len(), n);
            print!(" {:>15}", format!("{c:.2} / {w:.2}"));
        }
        println!();
    }
}

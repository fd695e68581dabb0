//! Benchmark: N poses (default 1,000,000; `SCENE2NERF_BENCH_POSES` to change) converted between
//! every pair of pose formats, end to end through files: read file A, write file B. Prints a
//! table of seconds (rows: from, columns: to) and the per-format read and write times.
//!
//! Run with `cargo bench --bench convert`. Times are wall clock on whatever else the machine is
//! doing; the poses are a seeded random sweep (`random` pattern), the same on every run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use scene2nerf::converters::formats::{self, Format, ReadOptions};
use scene2nerf::converters::sweep::{self, Pattern};
use scene2nerf::converters::Camera;

fn write(format: Format, cams: &[Camera], path: &Path) -> f64 {
    let t = Instant::now();
    let text = formats::write_string(format, cams, "images").expect("writable poses");
    std::fs::write(path, text).expect("writing the bench file");
    t.elapsed().as_secs_f64()
}

fn read(format: Format, path: &Path, size: (u32, u32)) -> (Vec<Camera>, f64) {
    let t = Instant::now();
    let cams = formats::read(path, format, &ReadOptions { image_size: Some(size), ..Default::default() }).expect("readable");
    (cams, t.elapsed().as_secs_f64())
}

fn main() {
    let n: usize = std::env::var("SCENE2NERF_BENCH_POSES").ok().and_then(|s| s.parse().ok()).unwrap_or(1_000_000);
    let opts = sweep::Options { count: n, pattern: Pattern::Random, seed: 1, width: 800, height: 600, ..Default::default() };
    let cams = sweep::sweep(&opts).expect("a valid sweep");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = |f: Format, tag: &str| -> PathBuf { dir.path().join(format!("{tag}_{}.{}", f.name(), f.extension())) };

    println!("{n} poses, end to end through files (seconds; shared CPU, wall clock)\n");
    let mut sizes = Vec::new();
    for f in Format::ALL {
        let secs = write(f, &cams, &file(f, "src"));
        let (_, rsecs) = read(f, &file(f, "src"), (800, 600));
        let bytes = std::fs::metadata(file(f, "src")).map(|m| m.len()).unwrap_or(0);
        sizes.push((f, secs, rsecs, bytes));
    }
    println!("{:<16} {:>9} {:>9} {:>10}", "format", "write s", "read s", "MB");
    for (f, w, r, b) in &sizes {
        println!("{:<16} {:>9.2} {:>9.2} {:>10.1}", f.name(), w, r, *b as f64 / 1e6);
    }
    println!("\nconvert A → B (read A + write B), seconds");
    print!("{:<16}", "from \\ to");
    for t in Format::ALL {
        print!(" {:>14}", t.name());
    }
    println!();
    for a in Format::ALL {
        print!("{:<16}", a.name());
        for b in Format::ALL {
            let t = Instant::now();
            let (got, _) = read(a, &file(a, "src"), (800, 600));
            write(b, &got, &file(b, "dst"));
            assert_eq!(got.len(), n);
            print!(" {:>14.2}", t.elapsed().as_secs_f64());
        }
        println!();
    }
}

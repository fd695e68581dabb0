//! A coverage-less mutation fuzzer for every parser of user bytes (`fuzz/targets.rs`), on stable
//! Rust: seeds from the real fixtures, mutations from `fuzz/targets.rs::mutate`, each target for
//! a fixed time.
//!
//! ```sh
//! cargo run --release --example fuzz -- --seconds 60            # every target, 60 s each
//! cargo run --release --example fuzz -- --target ply --seconds 300
//! ```
//!
//! Each target runs in a child process (this program with `--worker`), under `ulimit -v` (8 GiB
//! of address space, `--memory-mb`), so that an abort, a stack overflow or a runaway allocation
//! kills only the child: the supervisor saves the input the child was on (it writes each input
//! to `fuzz/out/TARGET/current` before running it) and starts a new child. A panic is caught in
//! the child and saved the same way; an input that runs longer than `--hang-seconds` is a hang.
//! Findings go to `fuzz/out/crashes/TARGET/<fnv hash>` with a `.txt` saying what happened; copy
//! them to `fuzz/regressions/TARGET/` and `tests/fuzz.rs` replays them in every test run.
//! The last line of each target is `TARGET: N inputs, P panics, C crashes, H hangs`.

#[path = "../fuzz/targets.rs"]
mod targets;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scene2nerf::converters::hash::{fnv1a, FNV_OFFSET};
use targets::{mutate, seeds, Rng, Target, TARGETS};

struct Options {
    seconds: f64,
    target: Option<String>,
    out: PathBuf,
    seed: u64,
    memory_mb: u64,
    hang_seconds: f64,
    worker: bool,
}

fn options() -> Result<Options, String> {
    let mut o = Options {
        seconds: 60.0,
        target: None,
        out: targets::repo().join("fuzz/out"),
        seed: 1,
        memory_mb: 8192,
        hang_seconds: 20.0,
        worker: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seconds" => o.seconds = value()?.parse().map_err(|e| format!("--seconds: {e}"))?,
            "--target" => o.target = Some(value()?),
            "--out" => o.out = PathBuf::from(value()?),
            "--seed" => o.seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--memory-mb" => o.memory_mb = value()?.parse().map_err(|e| format!("--memory-mb: {e}"))?,
            "--hang-seconds" => o.hang_seconds = value()?.parse().map_err(|e| format!("--hang-seconds: {e}"))?,
            "--worker" => o.worker = true,
            "--bench" => {} // `cargo bench` passes it to every bench-like binary.
            other => return Err(format!("unknown argument {other:?} (see the doc comment of examples/fuzz.rs)")),
        }
    }
    Ok(o)
}

fn main() {
    let o = match options() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("fuzz: {e}");
            std::process::exit(2);
        }
    };
    let chosen: Vec<&Target> = TARGETS.iter().filter(|t| o.target.as_deref().is_none_or(|n| n == t.name)).collect();
    if chosen.is_empty() {
        let names: Vec<&str> = TARGETS.iter().map(|t| t.name).collect();
        eprintln!("fuzz: no target {:?}; targets: {}", o.target, names.join(", "));
        std::process::exit(2);
    }
    if o.worker {
        worker(chosen[0], &o);
    } else {
        for t in chosen {
            supervise(t, &o);
        }
    }
}

/// The child: mutates and runs inputs until the time is up, printing a count line a second.
fn worker(target: &Target, o: &Options) {
    let dir = o.out.join(target.name);
    let scratch = dir.join("scratch");
    std::fs::create_dir_all(&scratch).expect("creating the scratch folder");
    let corpus = seeds(target, &scratch);
    // Quiet panics: they are counted and saved, not printed by the default hook.
    std::panic::set_hook(Box::new(|_| {}));
    let mut rng = Rng(o.seed ^ fnv1a(target.name.as_bytes(), FNV_OFFSET));
    let started = Instant::now();
    let mut last = Instant::now();
    let (mut inputs, mut panics) = (0u64, 0u64);
    let current = dir.join("current");
    while started.elapsed().as_secs_f64() < o.seconds {
        let input = if corpus.is_empty() || rng.below(16) == 0 {
            (0..rng.below(512)).map(|_| rng.next() as u8).collect()
        } else {
            let a = &corpus[rng.below(corpus.len())];
            let b = &corpus[rng.below(corpus.len())];
            mutate(a, b, &mut rng)
        };
        std::fs::write(&current, &input).expect("recording the current input");
        let _ = std::fs::remove_dir_all(&scratch);
        std::fs::create_dir_all(&scratch).expect("creating the scratch folder");
        let result = std::panic::catch_unwind(|| (target.run)(&input, &scratch));
        inputs += 1;
        match result {
            Ok(Err(m)) if m.trim().is_empty() => save(o, target, &input, "an error with an empty message"),
            Ok(_) => {}
            Err(p) => {
                panics += 1;
                let what = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                save(o, target, &input, &format!("panic: {what}"));
            }
        }
        if last.elapsed() >= Duration::from_secs(1) {
            println!("{inputs} {panics}");
            let _ = std::io::stdout().flush();
            last = Instant::now();
        }
    }
    println!("{inputs} {panics}");
}

/// Saves a finding as `crashes/TARGET/<hash>` and its `.txt` description.
fn save(o: &Options, target: &Target, input: &[u8], what: &str) {
    let dir = o.out.join("crashes").join(target.name);
    let _ = std::fs::create_dir_all(&dir);
    let name = format!("{:016x}", fnv1a(input, FNV_OFFSET));
    let _ = std::fs::write(dir.join(&name), input);
    let _ = std::fs::write(dir.join(format!("{name}.txt")), format!("{what}\n"));
}

/// Runs workers for `target` for `o.seconds` in total, restarting after crashes and hangs.
fn supervise(target: &Target, o: &Options) {
    let started = Instant::now();
    let (mut inputs, mut panics, mut crashes, mut hangs) = (0u64, 0u64, 0u64, 0u64);
    let exe = std::env::current_exe().expect("the fuzzer's own path");
    let current = o.out.join(target.name).join("current");
    let mut round = 0u64;
    while started.elapsed().as_secs_f64() < o.seconds {
        let left = o.seconds - started.elapsed().as_secs_f64();
        // `ulimit -v` caps the child's address space, so a huge allocation fails (and aborts
        // the child) instead of taking the machine's memory.
        let script = format!("ulimit -v {} && exec \"$0\" \"$@\"", o.memory_mb * 1024);
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(script)
            .arg(&exe)
            .args(["--worker", "--target", target.name, "--seconds", &format!("{left:.3}")])
            .arg("--out")
            .arg(&o.out)
            .args(["--seed", &(o.seed.wrapping_add(round)).to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting a fuzz worker");
        round += 1;
        let stdout = child.stdout.take().expect("the worker's stdout");
        let counts = std::sync::Arc::new(std::sync::Mutex::new((0u64, 0u64)));
        let reader = {
            let counts = counts.clone();
            std::thread::spawn(move || {
                use std::io::BufRead;
                for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                    let v: Vec<u64> = line.split_whitespace().filter_map(|w| w.parse().ok()).collect();
                    if let [i, p] = v[..] {
                        *counts.lock().unwrap() = (i, p);
                    }
                }
            })
        };
        let status = loop {
            if let Some(status) = child.try_wait().expect("waiting for the worker") {
                break Some(status);
            }
            let stale = modified_ago(&current).is_some_and(|a| a.as_secs_f64() > o.hang_seconds);
            if stale {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let _ = reader.join();
        let (i, p) = *counts.lock().unwrap();
        inputs += i;
        panics += p;
        match status {
            Some(s) if s.success() => {}
            Some(s) => {
                crashes += 1;
                inputs += 1;
                if let Ok(input) = std::fs::read(&current) {
                    save(o, target, &input, &format!("the worker died: {s}"));
                }
            }
            None => {
                hangs += 1;
                inputs += 1;
                if let Ok(input) = std::fs::read(&current) {
                    save(o, target, &input, &format!("hang: no result after {} s", o.hang_seconds));
                }
            }
        }
    }
    println!("{}: {inputs} inputs, {panics} panics, {crashes} crashes, {hangs} hangs", target.name);
}

fn modified_ago(path: &Path) -> Option<Duration> {
    std::fs::metadata(path).ok()?.modified().ok()?.elapsed().ok()
}

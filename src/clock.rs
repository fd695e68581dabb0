//! CPU time: what the pipeline's stages record besides wall-clock seconds, and how training
//! time is counted (CPU seconds of the process divided by the threads it trains on).
//!
//! A time budget (`train --time-budget`, `run --train-seconds`) is meant to buy a fixed amount of
//! training. Wall-clock seconds do not: on the shared 2-core machine this repository is built on,
//! a field trained at load 25 got 45 steps in a budget that buys 1000 on idle cores, and nothing
//! said so. The process's CPU time counts only the work the process was given the cores for, so a
//! budget buys about the same number of steps at any load; dividing it by the worker threads
//! (rayon's pool) makes a second of budget one second of wall time on idle cores, where every
//! thread has a core (serial parts of a step use one core, so an idle run takes a little longer
//! than its budget in wall time; the pipeline's stage timings say how much).

/// CPU seconds used by every thread of this process so far (Linux's
/// `CLOCK_PROCESS_CPUTIME_ID`); wall-clock seconds since the first call where the clock is
/// missing.
pub fn process_cpu_seconds() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes only the timespec it is given, which lives for the call.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc == 0 {
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    } else {
        static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64()
    }
}

/// The training clock: [`process_cpu_seconds`] divided by the threads of rayon's pool, read
/// around each step.
#[derive(Clone, Copy, Debug)]
pub struct TrainClock {
    threads: f64,
}

impl TrainClock {
    pub fn new() -> TrainClock {
        TrainClock { threads: rayon::current_num_threads().max(1) as f64 }
    }

    /// The clock's reading, training seconds (only differences mean anything).
    pub fn now(&self) -> f64 {
        process_cpu_seconds() / self.threads
    }
}

impl Default for TrainClock {
    fn default() -> TrainClock {
        TrainClock::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_work_not_waiting() {
        let clock = TrainClock { threads: 1.0 };
        // Sleeping uses no CPU: 200 ms of sleep must cost well under the 200 ms a wall clock
        // would count (a few ms of scheduling noise allowed).
        let t0 = clock.now();
        std::thread::sleep(std::time::Duration::from_millis(200));
        let slept = clock.now() - t0;
        assert!(slept < 0.05, "sleeping counted {slept} s");
        // Work is counted: a fixed amount of arithmetic advances the clock, monotonically.
        let t1 = clock.now();
        let mut x = 0u64;
        for _ in 0..20_000_000 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        assert!(clock.now() > t1);
    }
}

//! The size policy: every count read from a file or a flag is checked here before anything is
//! allocated for it, against two kinds of bound.
//!
//! - What the input can hold ([`check_claim`]): a header that promises N records of at least b
//!   bytes each is wrong when fewer than N·b bytes follow it, whatever N is. This needs no
//!   configuration: it is a fact about the file.
//! - A [`Limit`] on a count (film side, time bins, samples per pixel, cameras, XML nesting) and
//!   the memory limit on one allocation ([`check_memory`]: W × H × T × 4 bytes of a cube, a tile's
//!   histograms on every thread, an occupancy grid, a jitter kernel). These are policy: generous
//!   enough that every real workload runs (a 4096 × 4096 film, 10^4 bins, 10^6 poses), small
//!   enough that a typo or a hostile file gets a clear error instead of an abort or a machine
//!   that swaps for an hour.
//!
//! Each limit is raised (or lowered) by its environment variable, read when checked: a whole
//! number, for byte sizes optionally with a binary suffix `K`, `M`, `G` or `T`
//! (`SCENE2NERF_MAX_MEMORY=64G`). The README lists them. Errors say the number, the limit and
//! the variable to change.

use std::fmt;

/// A bound on one kind of count, with the environment variable that overrides it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limit {
    /// What is counted, for messages ("temporal bins").
    pub what: &'static str,
    /// The environment variable that overrides [`Limit::default`].
    pub env: &'static str,
    /// The bound when the variable is not set.
    pub default: u64,
}

/// Bytes one allocation may take (a cube, a tile's histograms on all threads, an image).
/// 16 GiB: two thirds of the 24 GiB machines this project runs on.
pub const MEMORY: Limit = Limit { what: "bytes in one allocation", env: "SCENE2NERF_MAX_MEMORY", default: 16 << 30 };

/// Pixels along either side of an image (a film, a camera, an EXR or PNG file).
pub const IMAGE_SIDE: Limit =
    Limit { what: "pixels along an image side", env: "SCENE2NERF_MAX_IMAGE_SIDE", default: 1 << 16 };

/// Temporal bins of a transient histogram.
pub const TEMPORAL_BINS: Limit = Limit { what: "temporal bins", env: "SCENE2NERF_MAX_BINS", default: 1 << 20 };

/// Samples per pixel of a render.
pub const SPP: Limit = Limit { what: "samples per pixel", env: "SCENE2NERF_MAX_SPP", default: 1 << 24 };

/// Cameras in one pose file, sweep or render.
pub const CAMERAS: Limit = Limit { what: "cameras", env: "SCENE2NERF_MAX_CAMERAS", default: 1 << 24 };

/// Nesting depth of XML elements (Mitsuba scenes nest about 6 deep). The passes over the tree
/// are recursive, so this also bounds their stack use.
pub const XML_DEPTH: Limit =
    Limit { what: "levels of nested XML elements", env: "SCENE2NERF_MAX_XML_DEPTH", default: 256 };

/// Bytes of XML a scene expands to: every included file's text (an include may be read many
/// times) plus every attribute after `$parameter` substitution.
pub const XML_BYTES: Limit =
    Limit { what: "bytes of XML after includes and substitution", env: "SCENE2NERF_MAX_XML_BYTES", default: 1 << 30 };

/// Cells along each side of a NeRF occupancy grid.
pub const OCCUPANCY_RESOLUTION: Limit =
    Limit { what: "occupancy grid cells a side", env: "SCENE2NERF_MAX_OCCUPANCY_RESOLUTION", default: 1024 };

/// A count or size beyond the policy, or a header that claims more than its file holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LimitError {
    message: String,
}

impl LimitError {
    fn new(message: String) -> LimitError {
        LimitError { message }
    }

    /// The whole message (number, limit, how to change it).
    pub fn message(&self) -> &str {
        &self.message
    }
}

impl fmt::Display for LimitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for LimitError {}

impl Limit {
    /// The bound in force: the environment variable when set, else the default.
    pub fn value(&self) -> Result<u64, LimitError> {
        match std::env::var(self.env) {
            Err(_) => Ok(self.default),
            Ok(text) => parse_size(&text).ok_or_else(|| {
                LimitError::new(format!("{}={text:?} is not a whole number (a size may end in K, M, G or T)", self.env))
            }),
        }
    }

    /// `n` if it is within the bound; else an error: "`context`: n what is above the limit of
    /// L (set ENV to change it)".
    pub fn check(&self, n: u64, context: impl fmt::Display) -> Result<u64, LimitError> {
        self.check_with(n, self.value()?, context)
    }

    /// [`Limit::check`] against a bound already read with [`Limit::value`] (for loops that
    /// check often, and for tests that need a small bound).
    pub fn check_with(&self, n: u64, limit: u64, context: impl fmt::Display) -> Result<u64, LimitError> {
        if n > limit {
            return Err(LimitError::new(format!(
                "{context}: {n} {} is above the limit of {limit} (set the environment variable {} to change it)",
                self.what, self.env
            )));
        }
        Ok(n)
    }

    /// Like [`Limit::check`] for a floating-point count from a file or flag: NaN, negative and
    /// fractional values are errors too. Returns the count as an integer.
    pub fn check_f64(&self, n: f64, context: impl fmt::Display) -> Result<u64, LimitError> {
        if !(n >= 0.0) || n.fract() != 0.0 {
            return Err(LimitError::new(format!("{context}: {n} is not a whole number of {}", self.what)));
        }
        let limit = self.value()?;
        if n > limit as f64 {
            // Shown as written: beyond 2^64 an integer conversion would print u64::MAX instead.
            return Err(LimitError::new(format!(
                "{context}: {n} {} is above the limit of {limit} (set the environment variable {} to change it)",
                self.what, self.env
            )));
        }
        self.check_with(n as u64, limit, context)
    }
}

/// The bytes `factors` × `bytes_each` would take, checked against [`MEMORY`] before anything
/// is allocated. `what` names the allocation ("the transient cube of view 3"); the error shows
/// the product, the limit and how to change it.
pub fn check_memory(what: impl fmt::Display, factors: &[u64], bytes_each: u64) -> Result<u64, LimitError> {
    let shown = || {
        let mut parts: Vec<String> = factors.iter().map(|f| f.to_string()).collect();
        parts.push(format!("{bytes_each} bytes"));
        parts.join(" × ")
    };
    let limit = MEMORY.value()?;
    let total = factors.iter().try_fold(bytes_each, |acc, &f| acc.checked_mul(f));
    match total {
        Some(total) if total <= limit => Ok(total),
        Some(total) => Err(LimitError::new(format!(
            "{what}: {} = {} is more than the memory limit of {} (set the environment variable {} to change it, \
             e.g. {}=64G)",
            shown(),
            human_bytes(total),
            human_bytes(limit),
            MEMORY.env,
            MEMORY.env
        ))),
        None => Err(LimitError::new(format!(
            "{what}: {} is more than 2^64 bytes (the memory limit is {}, set by {})",
            shown(),
            human_bytes(limit),
            MEMORY.env
        ))),
    }
}

/// Checks that `count` records of at least `min_bytes_each` bytes fit in the `available` bytes
/// that follow a header, before the records are allocated or read: "`what`: the header claims
/// N records of at least b bytes, but only A bytes follow".
pub fn check_claim(what: impl fmt::Display, count: u64, min_bytes_each: u64, available: u64) -> Result<(), LimitError> {
    match count.checked_mul(min_bytes_each) {
        Some(need) if need <= available => Ok(()),
        _ => Err(LimitError::new(format!(
            "{what}: the header claims {count} of at least {min_bytes_each} bytes each, \
             but only {available} bytes follow"
        ))),
    }
}

/// A whole number with an optional binary suffix K, M, G or T (case-insensitive, an optional
/// trailing `B` or `iB`).
fn parse_size(text: &str) -> Option<u64> {
    let t = text.trim().to_ascii_uppercase();
    let t = t.strip_suffix("IB").or_else(|| t.strip_suffix('B')).unwrap_or(&t);
    let (digits, shift) = match t.chars().last()? {
        'K' => (&t[..t.len() - 1], 10),
        'M' => (&t[..t.len() - 1], 20),
        'G' => (&t[..t.len() - 1], 30),
        'T' => (&t[..t.len() - 1], 40),
        _ => (t, 0),
    };
    let n: u64 = digits.trim().parse().ok()?;
    n.checked_mul(1u64 << shift)
}

/// `bytes` in the largest binary unit that keeps the number at least 1 ("12.0 TiB").
fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["bytes", "KiB", "MiB", "GiB", "TiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} bytes")
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_suffixes() {
        assert_eq!(parse_size("4096"), Some(4096));
        assert_eq!(parse_size("64G"), Some(64 << 30));
        assert_eq!(parse_size("2 MiB"), Some(2 << 20));
        assert_eq!(parse_size("1t"), Some(1 << 40));
        assert_eq!(parse_size("lots"), None);
        assert_eq!(parse_size("-1"), None);
        assert_eq!(parse_size("99999999999T"), None);
    }

    #[test]
    fn real_workloads_pass_the_default_limits() {
        // A 4096 × 4096 film, 10^4 bins, 10^6 poses, a 16-pixel tile of 10^4 bins on 64 threads.
        assert!(IMAGE_SIDE.check(4096, "film").is_ok());
        assert!(TEMPORAL_BINS.check(10_000, "film").is_ok());
        // A float beyond 2^64 is shown as written, not as the u64 it would saturate to.
        let e = TEMPORAL_BINS.check_f64(1e20, "\"w\"").unwrap_err().to_string();
        assert!(e.contains("100000000000000000000 temporal bins") && !e.contains("18446744073709551615"), "{e}");
        assert_eq!(TEMPORAL_BINS.check_f64(1024.0, "x").unwrap(), 1024);
        assert!(CAMERAS.check(1_000_000, "poses").is_ok());
        assert!(check_memory("tiles", &[16, 16, 10_000, 64], 4).is_ok());
        assert!(check_memory("image", &[4096, 4096, 4], 4).is_ok());
    }

    #[test]
    fn errors_say_the_number_the_limit_and_the_variable() {
        let e = TEMPORAL_BINS.check(4_000_000_000, "--bins").unwrap_err().to_string();
        assert!(e.contains("4000000000") && e.contains("1048576") && e.contains("SCENE2NERF_MAX_BINS"), "{e}");
        let e = check_memory("a tile", &[16, 16, 4_000_000_000], 4).unwrap_err().to_string();
        assert!(e.contains("3.7 TiB") && e.contains("16.0 GiB") && e.contains("SCENE2NERF_MAX_MEMORY"), "{e}");
        let e = check_memory("a cube", &[u64::MAX, 2], 4).unwrap_err().to_string();
        assert!(e.contains("2^64"), "{e}");
        let e = check_claim("element vertex", 1_000_000_000_000, 12, 300).unwrap_err().to_string();
        assert!(e.contains("1000000000000") && e.contains("300 bytes"), "{e}");
        let e = SPP.check_f64(f64::NAN, "spp").unwrap_err().to_string();
        assert!(e.contains("NaN"), "{e}");
        assert!(SPP.check_f64(1e30, "spp").unwrap_err().to_string().contains("above the limit"));
    }
}

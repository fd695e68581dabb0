//! The multiresolution hash encoding of Instant-NGP (Müller et al. 2022, "Instant neural graphics
//! primitives with a multiresolution hash encoding", §3).
//!
//! Input: positions normalised to the unit cube [0, 1]³ (the scene box, see `field`). Output:
//! `levels × features_per_level` values a position, laid out feature-major over a batch: row
//! `level · F + k` holds feature k of that level for every sample (the layout the MLP kernels
//! read). Level l has resolution N_l = N_min · b^l with b = (N_max / N_min)^(1/(L−1)); the
//! position scaled by N_l is trilinearly interpolated between the 8 surrounding grid vertices.
//! A level whose (⌊N_l⌋ + 2)³ vertices fit in the table is indexed densely (no collisions);
//! finer levels hash vertex (x, y, z) as (x·1 ⊕ y·2654435761 ⊕ z·805459861) mod T, T = 2^log2_T.
//!
//! The parameters of all levels are one flat f32 slice: level l's table starts at
//! `level_offset(l)` and stores entry e's F features at `offset + e·F ..`.
//!
//! The work is done 16 samples side by side (`LANES`: corners, hashes and weights in SIMD,
//! the gathers as vector gathers), level by level, with the table entries of a tile of samples
//! prefetched before they are read. Training encodes the whole batch one level at a time
//! ([`HashGrid::encode_batch`], threads splitting the samples), so that the level's table stays
//! in each core's L2 for the batch; inference encodes block by block ([`HashGrid::encode`]).
//! The backward pass runs one level a task (rayon): each level's gradient table is touched by
//! one thread only, so the scatter needs no atomics and sums in a fixed order (deterministic
//! for any thread count).

use rayon::prelude::*;

use super::mlp::{Gemm, CHUNK};
use serde::{Deserialize, Serialize};

/// Hash-encoding hyperparameters (paper Table 1 names in brackets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HashGridConfig {
    /// Number of levels [L].
    pub levels: usize,
    /// Features stored a table entry [F].
    pub features_per_level: usize,
    /// log2 of the per-level table size [log2 T].
    pub log2_table_size: u32,
    /// Coarsest resolution [N_min], vertices a unit length.
    pub base_resolution: f32,
    /// Finest resolution [N_max].
    pub finest_resolution: f32,
}

impl Default for HashGridConfig {
    /// The paper's full-size NeRF configuration: 16 levels × 2 features, 2^19 entries, 16 → 2048.
    fn default() -> HashGridConfig {
        HashGridConfig {
            levels: 16,
            features_per_level: 2,
            log2_table_size: 19,
            base_resolution: 16.0,
            finest_resolution: 2048.0,
        }
    }
}

/// One level's geometry.
#[derive(Clone, Debug)]
struct Level {
    /// Positions in [0,1] are multiplied by this before flooring.
    scale: f32,
    /// Vertices a side when dense (0 when hashed).
    dense_side: u32,
    /// Entries in this level's table.
    entries: u32,
    /// Offset of the table in the flat parameter slice (in f32 values).
    offset: usize,
}

/// The encoding's geometry (no parameters: those live in the model's flat parameter vector).
#[derive(Clone, Debug)]
pub struct HashGrid {
    pub config: HashGridConfig,
    levels: Vec<Level>,
    n_params: usize,
}

const PRIME_Y: u32 = 2_654_435_761;
/// Samples a prefetch tile: 256 samples × 8 corners keep ~2000 loads in flight, well within
/// what the memory system can track, and their corners (16 KB) stay in L1/L2.
const TILE: usize = 256;

/// Asks the cache for the table entries of a group's lanes (a hint: no effect on results).
#[inline(always)]
fn prefetch(table: &[f32], idx: &[u32; LANES], f: usize) {
    #[cfg(target_arch = "x86_64")]
    for &e in idx {
        let at = (e as usize * f).min(table.len().saturating_sub(1));
        // SAFETY: `at` is within `table`; a prefetch never faults and changes no state visible
        // to the program.
        unsafe { std::arch::x86_64::_mm_prefetch(table.as_ptr().add(at) as *const i8, std::arch::x86_64::_MM_HINT_T0) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (table, idx, f);
}
const PRIME_Z: u32 = 805_459_861;

/// Tables (f32 values) at most this large stay in L1/L2 and are gathered without prefetches.
const PREFETCH_FROM: usize = 32 << 10;

/// Samples processed side by side (one AVX-512 register of f32, two AVX2 registers).
const LANES: usize = 16;

/// The positions of up to LANES samples, coordinate-major (x of every lane, then y, then z);
/// lanes past the end of the batch hold the origin and are never written out.
type Group = [[f32; LANES]; 3];

/// Table entries and weights of a group's 8 corners at one level: `idx[c][j]` for lane j.
#[derive(Clone, Copy)]
struct GroupCorners {
    idx: [[u32; LANES]; 8],
    w: [[f32; LANES]; 8],
}

impl Default for GroupCorners {
    fn default() -> GroupCorners {
        GroupCorners { idx: [[0; LANES]; 8], w: [[0.0; LANES]; 8] }
    }
}

/// `positions` as groups of LANES (see [`Group`]).
fn to_groups(positions: &[[f32; 3]]) -> Vec<Group> {
    positions
        .chunks(LANES)
        .map(|chunk| {
            let mut g = [[0f32; LANES]; 3];
            for (j, p) in chunk.iter().enumerate() {
                for a in 0..3 {
                    g[a][j] = p[a];
                }
            }
            g
        })
        .collect()
}

/// Prefetches the table entries of a group's corners. Corners c and c + 1 differ only in x,
/// which the hash (x · 1) and the dense index keep in the same cache line 7 times in 8, so the
/// even corners suffice.
#[inline(always)]
fn prefetch_group(table: &[f32], gc: &GroupCorners, f: usize) {
    for c in (0..8).step_by(2) {
        prefetch(table, &gc.idx[c], f);
    }
}

/// Prefetches the cache lines at `at`, `at + CHUNK`, … (`rows` of them) of `data` when they exist.
#[inline(always)]
fn prefetch_rows(data: &[f32], at: usize, rows: usize) {
    #[cfg(target_arch = "x86_64")]
    for k in 0..rows {
        let i = at + k * CHUNK;
        if i < data.len() {
            // SAFETY: `i` is within `data`; a prefetch never faults and changes no visible state.
            unsafe {
                std::arch::x86_64::_mm_prefetch(data.as_ptr().add(i) as *const i8, std::arch::x86_64::_MM_HINT_T0)
            };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (data, at, rows);
}

/// One level of the batch encoding (see [`HashGrid::encode_batch`]). `G` only picks the
/// instruction set the caller made by `per_isa!` is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
#[inline(always)]
fn encode_level_generic<G: Gemm>(
    grid: &HashGrid,
    params: &[f32],
    level: usize,
    groups: &[Group],
    n: usize,
    out: &mut [f32],
    rows: usize,
) {
    grid.encode_level_any(params, level, groups, n, out, rows)
}

per_isa! {
    /// [`encode_level_generic`] compiled for the detected instruction set (the rayon closure
    /// that calls it is not itself compiled with the wider features).
    fn encode_level_isa(
        grid: &HashGrid,
        params: &[f32],
        level: usize,
        groups: &[Group],
        n: usize,
        out: &mut [f32],
        rows: usize
    ) -> () = encode_level_generic
}

/// One level of the backward pass; `G` as for [`encode_level_generic`].
#[allow(clippy::extra_unused_type_parameters)]
#[inline(always)]
fn backward_level_g<G: Gemm>(
    grid: &HashGrid,
    level: usize,
    groups: &[Group],
    n: usize,
    d_enc: &[f32],
    rows: usize,
    d_table: &mut [f32],
) {
    grid.backward_level_generic(level, groups, n, d_enc, rows, d_table)
}

per_isa! {
    /// `grid.backward_level_generic` compiled for the detected instruction set.
    fn backward_level(
        grid: &HashGrid,
        level: usize,
        groups: &[Group],
        n: usize,
        d_enc: &[f32],
        rows: usize,
        d_table: &mut [f32]
    ) -> () = backward_level_g
}

impl HashGrid {
    pub fn new(config: &HashGridConfig) -> HashGrid {
        let l = config.levels;
        let growth =
            if l > 1 { ((config.finest_resolution / config.base_resolution).ln() / (l - 1) as f32).exp() } else { 1.0 };
        let table = 1u64 << config.log2_table_size;
        let mut offset = 0;
        let levels = (0..l)
            .map(|i| {
                let scale = config.base_resolution * growth.powi(i as i32);
                let side = scale.floor() as u64 + 2;
                let dense = side.pow(3) <= table;
                let entries = if dense { side.pow(3) } else { table } as u32;
                let level = Level { scale, dense_side: if dense { side as u32 } else { 0 }, entries, offset };
                offset += entries as usize * config.features_per_level;
                level
            })
            .collect();
        HashGrid { config: config.clone(), levels, n_params: offset }
    }

    /// Number of f32 parameters of all tables together.
    pub fn n_params(&self) -> usize {
        self.n_params
    }

    /// Values a position: levels × features.
    pub fn output_dim(&self) -> usize {
        self.config.levels * self.config.features_per_level
    }

    /// The resolution (scale) of each level.
    pub fn level_scales(&self) -> Vec<f32> {
        self.levels.iter().map(|l| l.scale).collect()
    }

    /// Table entries and trilinear weights of the 8 vertices around each of a group's
    /// positions at level `lv` (lane j: position j of the group). Corner c is vertex
    /// (base + (c & 1, c >> 1 & 1, c >> 2 & 1)); its weight is the product of the three 1-D
    /// weights in x, y, z order. Written lane-parallel so that it compiles to SIMD.
    #[inline(always)]
    fn group_corners(lv: &Level, xs: &Group, out: &mut GroupCorners) {
        // One loop over lanes with straight-line code inside: LLVM turns it into one SIMD lane a
        // sample. `max`/`min` (not `clamp`) map NaN to 0, so the cell index below is the floor of
        // a finite value in [0, scale] and converts without saturation checks.
        let dense = lv.dense_side;
        let mask = lv.entries.wrapping_sub(1);
        for j in 0..LANES {
            let mut base = [0u32; 3];
            let mut frac = [0f32; 3];
            for a in 0..3 {
                #[allow(clippy::manual_clamp)] // clamp keeps NaN, which the unchecked conversion must not see
                let p = xs[a][j].max(0.0).min(1.0) * lv.scale;
                let f = p.floor();
                // SAFETY: f is finite, in [0, scale] ⊂ [0, 65536] (FieldConfig::validate).
                base[a] = unsafe { f.to_int_unchecked::<i32>() } as u32;
                frac[a] = p - f;
            }
            for c in 0..8 {
                let (dx, dy, dz) = ((c & 1) as u32, ((c >> 1) & 1) as u32, ((c >> 2) & 1) as u32);
                let (vx, vy, vz) = (base[0] + dx, base[1] + dy, base[2] + dz);
                out.idx[c][j] = if dense > 0 {
                    vx + dense * (vy + dense * vz)
                } else {
                    (vx ^ vy.wrapping_mul(PRIME_Y) ^ vz.wrapping_mul(PRIME_Z)) & mask
                };
                let wx = if dx == 1 { frac[0] } else { 1.0 - frac[0] };
                let wy = if dy == 1 { frac[1] } else { 1.0 - frac[1] };
                let wz = if dz == 1 { frac[2] } else { 1.0 - frac[2] };
                out.w[c][j] = wx * wy * wz;
            }
        }
    }

    /// Encodes `positions` (unit cube) into `out`, chunk-major: chunk c (samples c·CHUNK ..) is
    /// the `rows × CHUNK` matrix at `out[c · rows · CHUNK ..]`, row `level · F + k` holding
    /// feature k of that level (`rows ≥ output_dim()`; extra rows are left alone). Serial: the
    /// callers parallelise over chunks.
    #[inline(always)]
    pub fn encode(&self, params: &[f32], positions: &[[f32; 3]], out: &mut [f32], rows: usize) {
        debug_assert!(params.len() == self.n_params && rows >= self.output_dim());
        let groups = to_groups(positions);
        // Level by level: consecutive samples (along a ray) then reuse the cache lines of the
        // same table, where sample by sample would cycle through all tables.
        for level in 0..self.levels.len() {
            self.encode_level_any(params, level, &groups, positions.len(), out, rows);
        }
    }

    /// [`HashGrid::encode_level`] specialised for the usual 2 features (a constant after
    /// inlining), any F otherwise.
    #[inline(always)]
    fn encode_level_any(&self, params: &[f32], level: usize, groups: &[Group], n: usize, out: &mut [f32], rows: usize) {
        let f = self.config.features_per_level;
        if f == 2 {
            self.encode_level(params, level, groups, n, out, rows, 2)
        } else {
            self.encode_level(params, level, groups, n, out, rows, f)
        }
    }

    /// One level of [`HashGrid::encode`] for `n` samples given as groups. Two passes over each
    /// tile of samples: the first computes the corners and prefetches their table entries, the
    /// second gathers, so that the (mostly cache-missing) loads overlap instead of stalling one
    /// sample at a time.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn encode_level(
        &self,
        params: &[f32],
        level: usize,
        groups: &[Group],
        n: usize,
        out: &mut [f32],
        rows: usize,
        f: usize,
    ) {
        assert!(out.len() >= n.div_ceil(CHUNK) * rows * CHUNK || n == 0);
        let lv = &self.levels[level];
        let table = &params[lv.offset..][..lv.entries as usize * f];
        let tile_groups = TILE / LANES;
        let mut corners = [GroupCorners::default(); TILE / LANES];
        for g0 in (0..groups.len()).step_by(tile_groups) {
            let tile = &groups[g0..(g0 + tile_groups).min(groups.len())];
            for (k, xs) in tile.iter().enumerate() {
                Self::group_corners(lv, xs, &mut corners[k]);
                if table.len() > PREFETCH_FROM {
                    prefetch_group(table, &corners[k], f);
                }
            }
            for (k, gc) in corners[..tile.len()].iter().enumerate() {
                let first = (g0 + k) * LANES;
                let lanes = LANES.min(n - first);
                let at = (first / CHUNK) * rows * CHUNK + first % CHUNK;
                for kf in 0..f {
                    let mut acc = [0f32; LANES];
                    for c in 0..8 {
                        for j in 0..LANES {
                            // SAFETY: corner indices are < entries by construction (masked
                            // hash, or a dense index of a vertex inside the level's grid).
                            let v = unsafe { *table.get_unchecked(gc.idx[c][j] as usize * f + kf) };
                            acc[j] += gc.w[c][j] * v;
                        }
                    }
                    out[at + (level * f + kf) * CHUNK..][..lanes].copy_from_slice(&acc[..lanes]);
                }
            }
        }
    }

    /// [`HashGrid::encode`] of a whole training batch, in parallel: one level at a time over
    /// all samples (split between threads by runs of chunks), so that the level's table — a
    /// few megabytes — stays in each core's L2 cache for the whole batch, where encoding block
    /// by block would fetch every table afresh from memory for every block. The result is the
    /// same as `encode`, except that rows past `output_dim()` are zeroed.
    pub fn encode_batch(&self, params: &[f32], positions: &[[f32; 3]], out: &mut [f32], rows: usize) {
        const TASK: usize = 64 * CHUNK;
        assert!(positions.len().is_multiple_of(CHUNK) && out.len() >= positions.len() * rows);
        let groups = to_groups(positions);
        let used = self.output_dim();
        if rows > used {
            for chunk in out[..positions.len() * rows].chunks_mut(rows * CHUNK) {
                chunk[used * CHUNK..].fill(0.0);
            }
        }
        for level in 0..self.levels.len() {
            out[..positions.len() * rows].par_chunks_mut(TASK * rows).enumerate().for_each(|(t, o)| {
                let n = TASK.min(positions.len() - t * TASK);
                let gs = &groups[t * TASK / LANES..][..n / LANES];
                encode_level_isa(self, params, level, gs, n, o, rows);
            });
        }
    }

    /// Accumulates into `d_params` the gradient of a loss whose gradient with respect to the
    /// encoding is `d_enc` (the chunk-major layout of [`HashGrid::encode`]). Parallel over
    /// levels (see the module documentation).
    pub fn backward(&self, positions: &[[f32; 3]], d_enc: &[f32], rows: usize, d_params: &mut [f32]) {
        debug_assert!(d_params.len() == self.n_params);
        let f = self.config.features_per_level;
        let mut rest = d_params;
        let mut slices = Vec::with_capacity(self.levels.len());
        for lv in &self.levels {
            let (head, tail) = rest.split_at_mut(lv.entries as usize * f);
            slices.push(head);
            rest = tail;
        }
        let groups = to_groups(positions);
        slices
            .into_par_iter()
            .enumerate()
            .for_each(|(level, d_table)| backward_level(self, level, &groups, positions.len(), d_enc, rows, d_table));
    }

    /// The scatter of one level (see [`HashGrid::backward`]); samples are visited in order and
    /// each one's corners in order, so sums are the same for every instruction set.
    #[inline(always)]
    fn backward_level_generic(
        &self,
        level: usize,
        groups: &[Group],
        n: usize,
        d_enc: &[f32],
        rows: usize,
        d_table: &mut [f32],
    ) {
        let f = self.config.features_per_level;
        assert!(f <= 8 && d_enc.len() >= n.div_ceil(CHUNK) * rows * CHUNK || n == 0);
        let lv = &self.levels[level];
        let tile_groups = TILE / LANES;
        // Per group of the tile: the corners, the gradient of each feature, the lanes.
        let mut corners = vec![GroupCorners::default(); tile_groups];
        let mut grads = vec![[[0f32; LANES]; 8]; tile_groups];
        let mut lanes_of = vec![0usize; tile_groups];
        for g0 in (0..groups.len()).step_by(tile_groups) {
            // Two passes a tile as in `encode`: corners and prefetches, then the scatter.
            let mut used = 0;
            for (gi, xs) in groups.iter().enumerate().skip(g0).take(tile_groups) {
                let first = gi * LANES;
                let lanes = LANES.min(n - first);
                let at = (first / CHUNK) * rows * CHUNK + first % CHUNK + level * f * CHUNK;
                // The same rows one tile ahead: this level's rows of d_enc are a strided stream
                // (one 64-byte line a feature a group) that the hardware prefetcher misses.
                prefetch_rows(d_enc, at + TILE / CHUNK * rows * CHUNK, f);
                let g = &mut grads[used];
                for (k, gk) in g.iter_mut().enumerate().take(f) {
                    if lanes == LANES {
                        gk.copy_from_slice(&d_enc[at + k * CHUNK..][..LANES]);
                    } else {
                        gk[..lanes].copy_from_slice(&d_enc[at + k * CHUNK..][..lanes]);
                        gk[lanes..].fill(0.0);
                    }
                }
                if g[..f].iter().all(|gk| gk.iter().all(|&v| v == 0.0)) {
                    continue;
                }
                Self::group_corners(lv, xs, &mut corners[used]);
                prefetch_group(d_table, &corners[used], f);
                lanes_of[used] = lanes;
                used += 1;
            }
            for t in 0..used {
                let (gc, g) = (&corners[t], &grads[t]);
                for j in 0..lanes_of[t] {
                    if (0..f).all(|k| g[k][j] == 0.0) {
                        continue;
                    }
                    for c in 0..8 {
                        let e = gc.idx[c][j] as usize * f;
                        for k in 0..f {
                            d_table[e + k] += gc.w[c][j] * g[k][j];
                        }
                    }
                }
            }
        }
    }

    /// Uniform initialisation in [−1e-4, 1e-4] (the paper's choice: small enough that the
    /// initial field is smooth, non-zero so that the MLP's gradients are not all equal).
    pub fn init_params(&self, rng: &mut super::rng::Rng) -> Vec<f32> {
        (0..self.n_params).map(|_| (rng.uniform() * 2.0 - 1.0) * 1e-4).collect()
    }
}

/// The f64 reference encoding of one position (tests): the same vertices and weights, computed
/// in double precision straight from the definition.
#[cfg(test)]
pub fn encode_reference(grid: &HashGrid, params: &[f64], x: [f64; 3]) -> Vec<f64> {
    let f = grid.config.features_per_level;
    let mut out = Vec::new();
    for lv in &grid.levels {
        let p: Vec<f64> = x.iter().map(|&v| v.clamp(0.0, 1.0) * lv.scale as f64).collect();
        for k in 0..f {
            let mut acc = 0.0;
            for c in 0..8u32 {
                let d = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
                let mut w = 1.0;
                let mut v = [0u32; 3];
                for a in 0..3 {
                    let fl = p[a].floor();
                    v[a] = fl as u32 + d[a];
                    w *= if d[a] == 1 { p[a] - fl } else { 1.0 - (p[a] - fl) };
                }
                let e = if lv.dense_side > 0 {
                    let s = lv.dense_side as u64;
                    (v[0] as u64 + s * (v[1] as u64 + s * v[2] as u64)) as usize
                } else {
                    let h = (v[0] as u64) ^ (v[1] as u64 * PRIME_Y as u64) ^ (v[2] as u64 * PRIME_Z as u64);
                    (h % lv.entries as u64) as usize
                };
                acc += w * params[lv.offset + e * f + k];
            }
            out.push(acc);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::rng::Rng;

    fn small() -> HashGrid {
        // 4 levels, 2 features, 2^8 entries: levels 0–1 dense, 2–3 hashed (8³ > 256).
        HashGrid::new(&HashGridConfig {
            levels: 4,
            features_per_level: 2,
            log2_table_size: 8,
            base_resolution: 2.0,
            finest_resolution: 16.0,
        })
    }

    #[test]
    fn forward_matches_f64_reference() {
        let grid = small();
        assert!(grid.levels[0].dense_side > 0 && grid.levels[3].dense_side == 0);
        let mut rng = Rng::new(3);
        let params: Vec<f32> = (0..grid.n_params()).map(|_| rng.uniform() - 0.5).collect();
        let p64: Vec<f64> = params.iter().map(|&v| v as f64).collect();
        // 100 positions: one full chunk and a partial one; 10 rows (2 padding rows).
        let xs: Vec<[f32; 3]> = (0..100).map(|_| [rng.uniform(), rng.uniform(), rng.uniform()]).collect();
        let mut out = vec![0.0; 10 * CHUNK * 2];
        grid.encode(&params, &xs, &mut out, 10);
        for (i, x) in xs.iter().enumerate() {
            let r = encode_reference(&grid, &p64, x.map(|v| v as f64));
            for (row, want) in r.iter().enumerate() {
                // Eight products of values ≤ 0.5 in f32: error ≲ 8 · 2^-24 ≈ 5e-7.
                let got = out[(i / CHUNK) * 10 * CHUNK + row * CHUNK + i % CHUNK];
                assert!((got as f64 - want).abs() < 2e-6, "{row} {i}");
            }
        }
    }

    #[test]
    fn gradient_matches_f64_finite_differences() {
        // Loss = Σ_i Σ_row g[row][i] · enc[row][i] for random g; its gradient with respect to a
        // parameter is checked by central differences of the f64 reference (h = 1e-6: the
        // encoding is linear in the parameters, so only rounding, ~1e-10, remains).
        let grid = small();
        let mut rng = Rng::new(5);
        let params: Vec<f32> = (0..grid.n_params()).map(|_| rng.uniform() - 0.5).collect();
        let n = 20;
        let rows = grid.output_dim();
        let xs: Vec<[f32; 3]> = (0..n).map(|_| [rng.uniform(), rng.uniform(), rng.uniform()]).collect();
        let g: Vec<f32> = (0..rows * CHUNK).map(|_| rng.uniform() - 0.5).collect();
        let mut d = vec![0.0; grid.n_params()];
        grid.backward(&xs, &g, rows, &mut d);
        let loss = |p: &[f64]| -> f64 {
            xs.iter()
                .enumerate()
                .map(|(i, x)| {
                    let e = encode_reference(&grid, p, x.map(|v| v as f64));
                    e.iter().enumerate().map(|(row, v)| v * g[row * CHUNK + i] as f64).sum::<f64>()
                })
                .sum()
        };
        let mut p64: Vec<f64> = params.iter().map(|&v| v as f64).collect();
        let mut checked = 0;
        for j in (0..grid.n_params()).step_by(7) {
            let h = 1e-6;
            p64[j] += h;
            let up = loss(&p64);
            p64[j] -= 2.0 * h;
            let down = loss(&p64);
            p64[j] += h;
            let fd = (up - down) / (2.0 * h);
            // The f32 backward sums ≤ 20·8 products of magnitude ≤ 0.5: absolute error ≲ 1e-5.
            assert!((d[j] as f64 - fd).abs() < 1e-5, "param {j}: backward {} vs fd {fd}", d[j]);
            checked += (fd != 0.0) as usize;
        }
        assert!(checked > 20, "too few parameters were touched: {checked}");
    }

    #[test]
    fn batch_encoding_equals_block_encoding() {
        let grid = small();
        let mut rng = Rng::new(4);
        let params: Vec<f32> = (0..grid.n_params()).map(|_| rng.uniform() - 0.5).collect();
        // Five tasks' worth of chunks and a last partial task; 10 rows (2 padding rows).
        let n = 5 * 64 * CHUNK + 3 * CHUNK;
        let xs: Vec<[f32; 3]> = (0..n).map(|_| [rng.uniform(), rng.uniform(), rng.uniform()]).collect();
        let mut by_block = vec![0.0; n * 10];
        grid.encode(&params, &xs, &mut by_block, 10);
        let mut by_batch = vec![f32::NAN; n * 10];
        grid.encode_batch(&params, &xs, &mut by_batch, 10);
        for (c, chunk) in by_block.chunks_mut(10 * CHUNK).enumerate() {
            chunk[8 * CHUNK..].fill(0.0);
            assert_eq!(chunk, &by_batch[c * 10 * CHUNK..][..10 * CHUNK], "chunk {c}");
        }
    }

    #[test]
    fn default_config_sizes() {
        let grid = HashGrid::new(&HashGridConfig::default());
        // Coarse levels are dense and smaller than the table; no level exceeds 2^19 entries.
        assert!(grid.n_params() <= 16 * 2 * (1 << 19));
        assert_eq!(grid.levels[0].entries, 18u32.pow(3));
        assert!((grid.levels[15].scale - 2048.0).abs() < 0.5);
    }
}

//! The occupancy grid that lets ray marching skip empty space (Instant-NGP §4; nerfacc's
//! `OccGridEstimator` with one level).
//!
//! A `resolution³` grid over the unit cube (the normalised scene box). Each cell keeps a running
//! estimate of the largest opacity σ·Δt of the field in it (Δt = Instant-NGP's step, see
//! `trainer::occupancy_dt`, so values are comparable to α); a cell is occupied when its value
//! exceeds min(mean of all cells, `threshold`). Updated every `update_every` steps during training: during the first
//! `warmup_steps` every cell is probed, later a quarter of the cells at random plus a quarter of
//! the occupied ones, or every occupied cell once when fewer than a quarter are (nerfacc and
//! Instant-NGP draw a quarter of the grid's count from the occupied cells with replacement, which
//! on a grid 1 % occupied probes each of them 25 times an update); each probe evaluates the
//! density at a random point of its cell and the cell keeps max(value · decay, probe).
//!
//! Cells marked free (known empty, or unseen, from measurements: `transient::carve`) are never
//! probed or occupied, and the mean is over the other cells (a free cell's 0 is no estimate of
//! the field; counted, the 97 % of a grid that the bunny's cubes free would put the threshold
//! under every other cell's fog for thousands of steps).

use serde::{Deserialize, Serialize};

use super::rng::Rng;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OccupancyConfig {
    /// Cells a side.
    pub resolution: usize,
    /// Opacity (σ·Δt) above which a cell is always occupied.
    pub threshold: f32,
    /// Exponential decay of a cell's value at each probe.
    pub decay: f32,
    pub update_every: u64,
    pub warmup_steps: u64,
}

impl Default for OccupancyConfig {
    /// nerfacc's NeRF-synthetic settings except the resolution: 64³ rather than 128³, which at
    /// 64–128 px images and a CPU budget probes 8× fewer cells for the same empty-space skipping
    /// (a cell then spans ~2–3 pixels at the object's distance).
    fn default() -> OccupancyConfig {
        OccupancyConfig { resolution: 64, threshold: 0.01, decay: 0.95, update_every: 16, warmup_steps: 256 }
    }
}

/// The index (x fastest) of the cell of a `resolution³` grid holding unit-cube point `p`
/// (clamped into the cube).
#[inline(always)]
pub fn cell_index(resolution: usize, p: [f32; 3]) -> usize {
    let r = resolution;
    let c = |v: f32| ((v * r as f32) as isize).clamp(0, r as isize - 1) as usize;
    c(p[0]) + r * (c(p[1]) + r * c(p[2]))
}

#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    pub resolution: usize,
    /// Per cell, x fastest: the running opacity estimate.
    pub values: Vec<f32>,
    /// Per cell: occupied or not.
    pub occupied: Vec<bool>,
    /// Per cell whether it is known to be empty ([`OccupancyGrid::mark_free`]; empty: none is):
    /// never probed, never occupied, its value 0.
    pub free: Vec<bool>,
}

impl OccupancyGrid {
    /// A grid with every cell occupied (before the first update nothing is known to be empty).
    pub fn new(resolution: usize) -> OccupancyGrid {
        let n = resolution.pow(3);
        OccupancyGrid { resolution, values: vec![0.0; n], occupied: vec![true; n], free: Vec::new() }
    }

    /// Marks the cells where `free` holds as known to be empty (for the transient field, the
    /// space its cubes show empty or hide from every view, `transient::carve`): their values
    /// become 0 and they are neither probed nor occupied again. Marking the same cells twice
    /// changes nothing.
    pub fn mark_free(&mut self, free: Vec<bool>) {
        assert_eq!(free.len(), self.values.len(), "one flag a cell");
        for (c, _) in free.iter().enumerate().filter(|(_, &f)| f) {
            self.values[c] = 0.0;
            self.occupied[c] = false;
        }
        self.free = free;
    }

    /// The fraction of cells marked free.
    pub fn free_fraction(&self) -> f64 {
        self.free.iter().filter(|&&f| f).count() as f64 / self.values.len() as f64
    }

    #[inline(always)]
    fn is_free(&self, c: usize) -> bool {
        self.free.get(c).copied().unwrap_or(false)
    }

    /// The cell holding unit-cube point `p` (clamped into the cube).
    #[inline(always)]
    pub fn cell_of(&self, p: [f32; 3]) -> usize {
        cell_index(self.resolution, p)
    }

    #[inline(always)]
    pub fn is_occupied(&self, p: [f32; 3]) -> bool {
        self.occupied[self.cell_of(p)]
    }

    /// The fraction of occupied cells.
    pub fn occupied_fraction(&self) -> f64 {
        self.occupied.iter().filter(|&&o| o).count() as f64 / self.occupied.len() as f64
    }

    /// The cells to probe at training `step` and a random point in each (unit cube).
    pub fn probes(&self, config: &OccupancyConfig, step: u64, seed: u64) -> (Vec<usize>, Vec<[f32; 3]>) {
        let n = self.values.len();
        let mut rng = Rng::stream(seed, 0x0CC, step);
        let cells: Vec<usize> = if step < config.warmup_steps {
            (0..n).filter(|&c| !self.is_free(c)).collect()
        } else {
            let occupied: Vec<usize> = (0..n).filter(|&c| self.occupied[c]).collect();
            let mut cells: Vec<usize> =
                (0..n / 4).map(|_| rng.below(n as u64) as usize).filter(|&c| !self.is_free(c)).collect();
            if occupied.len() <= n / 4 {
                // Drawn with replacement, n/4 probes of a few occupied cells would probe each
                // many times over (25 times on a 1 % grid): each is probed once instead.
                cells.extend_from_slice(&occupied);
            } else {
                cells.extend((0..n / 4).map(|_| occupied[rng.below(occupied.len() as u64) as usize]));
            }
            cells
        };
        let r = self.resolution;
        let points = cells
            .iter()
            .map(|&c| {
                let (x, y, z) = (c % r, (c / r) % r, c / (r * r));
                [x, y, z].map(|v| (v as f32 + rng.uniform()) / r as f32)
            })
            .collect();
        (cells, points)
    }

    /// Folds probe results (opacity σ·Δt at each probed cell) in and re-thresholds the grid.
    pub fn apply(&mut self, config: &OccupancyConfig, cells: &[usize], opacity: &[f32]) {
        for (&c, &o) in cells.iter().zip(opacity) {
            // A non-finite probe (overflowing density) counts as opaque, never as NaN.
            let o = if o.is_nan() { f32::MAX } else { o.min(f32::MAX) };
            self.values[c] = (self.values[c] * config.decay).max(o);
        }
        // The mean over the cells the field may occupy: a free cell's 0 is no estimate.
        let live = self.values.len() - self.free.iter().filter(|&&f| f).count();
        let mean = self.values.iter().map(|&v| v as f64).sum::<f64>() / live.max(1) as f64;
        let threshold = (mean as f32).min(config.threshold);
        for (occ, &v) in self.occupied.iter_mut().zip(&self.values) {
            *occ = v > threshold;
        }
    }

    /// The distance along unit-cube direction `d` from `p` to the boundary of `p`'s cell,
    /// in the units of `d` (infinite if `d` is zero).
    #[inline(always)]
    pub fn distance_to_cell_exit(&self, p: [f32; 3], d: [f32; 3]) -> f32 {
        let r = self.resolution as f32;
        let mut t = f32::INFINITY;
        for a in 0..3 {
            if d[a] != 0.0 {
                let cell = (p[a] * r).floor();
                let boundary = if d[a] > 0.0 { cell + 1.0 } else { cell } / r;
                t = t.min((boundary - p[a]) / d[a]);
            }
        }
        t.max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn apply_thresholds_against_the_mean_and_the_cap() {
        let config = OccupancyConfig { resolution: 2, ..OccupancyConfig::default() };
        let mut grid = OccupancyGrid::new(2);
        // Values 0 … 0, 0.5 at cell 3: mean 0.0625 > cap 0.01, so the threshold is 0.01.
        grid.apply(&config, &[3], &[0.5]);
        assert_eq!(grid.occupied.iter().filter(|&&o| o).count(), 1);
        assert!(grid.occupied[3]);
        // A NaN probe is treated as opaque.
        grid.apply(&config, &[0], &[f32::NAN]);
        assert!(grid.occupied[0] && grid.values.iter().all(|v| !v.is_nan()));
        // Decay: the value at cell 3 after a zero probe is 0.5 · 0.95.
        grid.apply(&config, &[3], &[0.0]);
        assert!((grid.values[3] - 0.475).abs() < 1e-7);
    }

    #[test]
    fn probes_every_cell_in_warm_up_then_a_quarter_plus_the_occupied() {
        let config = OccupancyConfig { resolution: 8, warmup_steps: 4, ..OccupancyConfig::default() };
        let n = 512;
        let mut grid = OccupancyGrid::new(8);
        let (cells, points) = grid.probes(&config, 0, 7);
        assert_eq!(cells, (0..n).collect::<Vec<_>>());
        // Every point lies in its own cell.
        assert!(cells.iter().zip(&points).all(|(&c, &p)| grid.cell_of(p) == c));
        // Few occupied cells (5 of 512, under a quarter): each is probed exactly once, after
        // the n/4 uniform probes.
        let lit = [3, 77, 200, 201, 511];
        grid.occupied.iter_mut().enumerate().for_each(|(c, o)| *o = lit.contains(&c));
        let (cells, points) = grid.probes(&config, 16, 7);
        assert_eq!(cells.len(), n / 4 + lit.len());
        assert_eq!(&cells[n / 4..], &lit);
        assert!(cells.iter().zip(&points).all(|(&c, &p)| grid.cell_of(p) == c));
        // Most cells occupied: n/4 draws among them, with replacement.
        grid.occupied.iter_mut().enumerate().for_each(|(c, o)| *o = c % 4 != 0);
        let (cells, _) = grid.probes(&config, 32, 7);
        assert_eq!(cells.len(), n / 2);
        assert!(cells[n / 4..].iter().all(|&c| c % 4 != 0));
        // No cell occupied: the uniform quarter only.
        grid.occupied.iter_mut().for_each(|o| *o = false);
        assert_eq!(grid.probes(&config, 48, 7).0.len(), n / 4);
    }

    #[test]
    fn free_cells_are_never_probed_nor_occupied_and_leave_the_mean() {
        let config = OccupancyConfig { resolution: 2, warmup_steps: 4, ..OccupancyConfig::default() };
        let mut grid = OccupancyGrid::new(2);
        grid.apply(&config, &[0, 1, 2, 3, 4, 5, 6, 7], &[0.5; 8]);
        let mut free = vec![false; 8];
        free[..6].fill(true);
        grid.mark_free(free.clone());
        assert_eq!(grid.values, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5]);
        assert_eq!(grid.occupied, [false, false, false, false, false, false, true, true]);
        grid.values[6..].fill(0.0);
        assert!((grid.free_fraction() - 0.75).abs() < 1e-12);
        assert_eq!(grid.probes(&config, 0, 1).0, [6, 7]);
        assert!(grid.probes(&config, 16, 1).0.iter().all(|&c| c >= 6));
        // The mean is over the two live cells, (0.003 + 0.001) / 2: cell 6 is above it, cell 7
        // below; counting the free cells' zeros it would be 0.0005, under both.
        grid.apply(&config, &[6, 7], &[0.003, 0.001]);
        assert!(grid.occupied[6] && !grid.occupied[7]);
        assert!(grid.occupied[..6].iter().all(|&o| !o) && grid.values[..6].iter().all(|&v| v == 0.0));
        // Marking again changes nothing.
        let before = grid.clone();
        grid.mark_free(free);
        assert_eq!(grid, before);
    }

    #[test]
    fn cell_exit_distance() {
        let grid = OccupancyGrid::new(4);
        // From x = 0.3 (cell [0.25, 0.5)) moving +x at unit speed: 0.2 to the boundary.
        assert!((grid.distance_to_cell_exit([0.3, 0.1, 0.1], [1.0, 0.0, 0.0]) - 0.2).abs() < 1e-6);
        assert!((grid.distance_to_cell_exit([0.3, 0.1, 0.1], [-1.0, 0.0, 0.0]) - 0.05).abs() < 1e-6);
        assert_eq!(grid.cell_of([1.0, 1.0, 1.0]), 63);
    }
}

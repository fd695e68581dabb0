//! Ray marching through the scene box with empty-space skipping (nerfacc's
//! `OccGridEstimator.sampling` with a fixed step and no cone angle).
//!
//! A ray (world origin, unit direction) is clipped to the scene box; samples sit at the middle
//! of steps of `step` scene units from the entry point (plus a per-ray random offset in
//! training, so that every depth is seen), and a sample is kept only when its occupancy cell is
//! occupied. An empty cell is jumped over to the first step boundary past its exit, so marching
//! costs no field evaluations in empty space. At most `max_samples` samples a ray.

use serde::{Deserialize, Serialize};

use super::occupancy::OccupancyGrid;

/// The scene box: an axis-aligned cube in world units. Unit-cube coordinates are
/// (p − min) / size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneBox {
    pub min: [f32; 3],
    pub size: f32,
}

impl SceneBox {
    #[inline(always)]
    pub fn to_unit(&self, p: [f32; 3]) -> [f32; 3] {
        let s = 1.0 / self.size;
        [(p[0] - self.min[0]) * s, (p[1] - self.min[1]) * s, (p[2] - self.min[2]) * s]
    }

    /// World position of unit-cube point `u`.
    pub fn to_world(&self, u: [f32; 3]) -> [f32; 3] {
        [self.min[0] + u[0] * self.size, self.min[1] + u[1] * self.size, self.min[2] + u[2] * self.size]
    }

    /// The interval [t_near, t_far] of the ray inside the box (slab method), or None if the
    /// ray misses it or the box is behind the origin.
    pub fn intersect(&self, origin: [f32; 3], dir: [f32; 3]) -> Option<(f32, f32)> {
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            let (lo, hi) = (self.min[a], self.min[a] + self.size);
            if dir[a] == 0.0 {
                if origin[a] < lo || origin[a] > hi {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / dir[a];
            let (mut ta, mut tb) = ((lo - origin[a]) * inv, (hi - origin[a]) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
        (t0 < t1).then_some((t0, t1))
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarchConfig {
    /// Step length in scene units.
    pub step: f32,
    /// Samples a ray at most.
    pub max_samples: usize,
    /// Nothing closer than this to the camera is sampled (scene units).
    pub near: f32,
}

/// Samples of a batch of rays, appended ray after ray.
#[derive(Clone, Debug, Default)]
pub struct Samples {
    /// Unit-cube positions.
    pub positions: Vec<[f32; 3]>,
    /// Distance along the ray (scene units) of each sample's midpoint.
    pub t: Vec<f32>,
    /// Length of each sample's interval (scene units).
    pub delta: Vec<f32>,
}

impl Samples {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn clear(&mut self) {
        self.positions.clear();
        self.t.clear();
        self.delta.clear();
    }
}

/// Marches one ray, appending its samples to `out`; returns how many. `jitter` ∈ [0, 1) shifts
/// the step grid (0 for rendering, random for training).
pub fn march(
    origin: [f32; 3],
    dir: [f32; 3],
    scene: &SceneBox,
    grid: &OccupancyGrid,
    config: &MarchConfig,
    jitter: f32,
    out: &mut Samples,
) -> usize {
    let Some((t_in, t_out)) = scene.intersect(origin, dir) else {
        return 0;
    };
    let step = config.step;
    let t_start = t_in.max(config.near) + jitter * step;
    let o_unit = scene.to_unit(origin);
    let d_unit = dir.map(|v| v / scene.size);
    let mut count = 0;
    let mut i = 0u32;
    loop {
        let t0 = t_start + i as f32 * step;
        let mid = t0 + 0.5 * step;
        if mid >= t_out || count >= config.max_samples {
            break;
        }
        let p = [o_unit[0] + d_unit[0] * mid, o_unit[1] + d_unit[1] * mid, o_unit[2] + d_unit[2] * mid];
        if grid.is_occupied(p) {
            out.positions.push(p.map(|v| v.clamp(0.0, 1.0)));
            out.t.push(mid);
            out.delta.push(step);
            count += 1;
            i += 1;
        } else {
            // Jump to the first step whose midpoint lies past this cell's exit.
            let exit = mid + grid.distance_to_cell_exit(p, d_unit) + 1e-5 * step;
            let next = ((exit - t_start) / step - 0.5).ceil().max(i as f32 + 1.0);
            i = next as u32;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> SceneBox {
        SceneBox { min: [-1.0; 3], size: 2.0 }
    }

    #[test]
    fn full_grid_gives_evenly_spaced_samples() {
        let grid = OccupancyGrid::new(8);
        let config = MarchConfig { step: 0.1, max_samples: 1000, near: 0.0 };
        let mut s = Samples::default();
        // From x = −3 along +x: the box spans t ∈ [2, 4]: 20 steps, midpoints 2.05 … 3.95.
        let n = march([-3.0, 0.0, 0.0], [1.0, 0.0, 0.0], &unit_box(), &grid, &config, 0.0, &mut s);
        assert_eq!(n, 20);
        assert!((s.t[0] - 2.05).abs() < 1e-5 && (s.t[19] - 3.95).abs() < 1e-4);
    }

    #[test]
    fn skips_empty_cells_and_keeps_the_step_grid() {
        let mut grid = OccupancyGrid::new(4);
        grid.occupied.fill(false);
        // Only the cell x ∈ [0.5, 0.75) (world [0, 0.5)) of the row y = z = 0.5 is occupied.
        let c = grid.cell_of([0.6, 0.5, 0.5]);
        grid.occupied[c] = true;
        let config = MarchConfig { step: 0.1, max_samples: 1000, near: 0.0 };
        let mut s = Samples::default();
        let n = march([-3.0, 0.1, 0.1], [1.0, 0.0, 0.0], &unit_box(), &grid, &config, 0.0, &mut s);
        // World x of midpoints in [0, 0.5): 0.05 … 0.45 (t = 3.05 … 3.45): 5 samples.
        assert_eq!(n, 5, "{:?}", s.t);
        assert!((s.t[0] - 3.05).abs() < 1e-4);
    }

    #[test]
    fn rays_that_miss_give_no_samples() {
        let grid = OccupancyGrid::new(4);
        let config = MarchConfig { step: 0.1, max_samples: 1000, near: 0.0 };
        let mut s = Samples::default();
        assert_eq!(march([-3.0, 5.0, 0.0], [1.0, 0.0, 0.0], &unit_box(), &grid, &config, 0.0, &mut s), 0);
        assert_eq!(march([3.0, 0.0, 0.0], [1.0, 0.0, 0.0], &unit_box(), &grid, &config, 0.0, &mut s), 0);
        // Inside the box looking out: sampled from the origin.
        assert!(march([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], &unit_box(), &grid, &config, 0.0, &mut s) == 10);
    }
}

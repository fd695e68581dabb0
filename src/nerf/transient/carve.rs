//! Free space read off the training cubes: the occupancy grid's cells that the measurements
//! leave nothing in, marked before the first step so that training never marches them.
//!
//! A coaxial (or confocal) pixel records no light before the first return of the surfaces in
//! its footprint: a surface at distance t sends its light back at OPL 2t, and no path is
//! shorter than the nearest one. So along a pixel's ray every point nearer than half its first
//! non-empty bin's OPL is empty space (a lidar's depth says as much), and a pixel that records
//! nothing at all sees nothing out to half the window's end. The space behind every ray's first
//! return, and outside every view, no training pixel constrains: density there only makes the
//! training rays that cross a still translucent surface march on behind it. Both are marked
//! free (`occupancy::OccupancyGrid::mark_free`). Without this a field starts as a faint fog
//! everywhere, the grid's threshold is the cells' mean while nothing is dense, and until some
//! cells rise above the fog rays march the whole box and a step holds a few dozen of them. (It
//! does not save a seed whose field stays a fog: README, "A time-resolved field", sessions 13
//! and 14.)
//!
//! Conservative by construction: the first bin with any light ends a ray's empty stretch, a
//! cell diagonal short of it (noise, dark counts and the instrument response only move it
//! earlier); the cells around every pixel's first return, and their neighbours, are never free,
//! whatever a ray crossing a corner of them says (a silhouette's cell can be crossed by a ray
//! that misses its surface). A ray whose cube cannot say where its surface is only marks what
//! it looked into, never frees it: a pixel with light in its first bin (its return may begin
//! before the window), and every pixel of a view whose window may start past a surface (one
//! `render` did not derive, starting farther than half the distance to the scene's bounds).

use rayon::prelude::*;

use super::time::TimeAxis;
use crate::converters::Camera;
use crate::nerf::dataset::pixel_ray;
use crate::nerf::march::SceneBox;
use crate::nerf::occupancy::cell_index;
use crate::transient::cube::Cube;

/// A view to carve with: its camera, its cube, and whether its window can be trusted to start
/// no later than its nearest surface's return ([`window_starts_before_every_return`]).
pub struct CarveView<'a> {
    pub camera: &'a Camera,
    pub cube: &'a Cube,
    pub trusted: bool,
}

/// Whether a view's window starts no later than the return of any surface it can see: `render`
/// derived the start (it is twice the nearest triangle's distance, over all views), or half of
/// it is no farther than the scene's bounding box from the camera (`bounds`, when known).
pub fn window_starts_before_every_return(
    derived: bool,
    start_opl: f64,
    camera: &Camera,
    bounds: Option<(glam::DVec3, glam::DVec3)>,
) -> bool {
    if derived {
        return true;
    }
    let Some((lo, hi)) = bounds else {
        return false;
    };
    let o = camera.origin();
    let nearest = o.clamp(lo, hi);
    0.5 * start_opl <= (nearest - o).length()
}

/// A ray passed the cell before its first return: empty.
const CARVED: u8 = 1;
/// A first return lies in the cell, or just past one.
const PROTECTED: u8 = 2;
/// Some ray looked into the cell: up to its first return, or anywhere along a ray whose cube
/// cannot say where that is.
const SEEN: u8 = 4;

/// The cells of a `resolution³` grid over `scene` that the views' cubes leave nothing in (x
/// fastest, as `occupancy::OccupancyGrid`), counting every pixel's ray through its centre: the
/// cells some ray crossed before its first return (less a cell diagonal), and the cells no ray
/// looked into (behind the first return of every ray that reaches them, or outside every
/// view), whose density no training pixel constrains and which only make the training rays
/// that cross a still translucent surface march on behind it. Never the cells holding a first
/// return or next to one.
pub fn free_cells(scene: &SceneBox, resolution: usize, axis: &TimeAxis, views: &[CarveView]) -> Vec<bool> {
    let n = resolution.pow(3);
    let flags = views
        .par_iter()
        .fold(
            || vec![0u8; n],
            |mut flags, view| {
                carve_view(scene, resolution, axis, view, &mut flags);
                flags
            },
        )
        .reduce(
            || vec![0u8; n],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(a, b)| *a |= b);
                a
            },
        );
    let protected = dilate(&flags, resolution);
    flags.iter().zip(&protected).map(|(&f, &p)| !p && (f & CARVED != 0 || f & SEEN == 0)).collect()
}

/// Flags the cells along `view`'s pixels' rays.
fn carve_view(scene: &SceneBox, resolution: usize, axis: &TimeAxis, view: &CarveView, flags: &mut [u8]) {
    let cube = view.cube;
    let cell = scene.size / resolution as f32;
    let margin = 3f32.sqrt() * cell;
    let step = 0.5 * cell;
    for p in 0..cube.pixels() {
        let (o, d) = pixel_ray(view.camera, (p / cube.width) as u32, (p % cube.width) as u32);
        let Some((t_in, t_out)) = scene.intersect(o, d) else {
            continue;
        };
        let o_unit = scene.to_unit(o);
        let d_unit = d.map(|v| v / scene.size);
        let mut mark = |from: f32, to: f32, flag: u8| {
            let mut t = from;
            while t < to {
                let u = [0, 1, 2].map(|a| o_unit[a] + d_unit[a] * t);
                if u.iter().all(|&v| (0.0..1.0).contains(&v)) {
                    flags[cell_index(resolution, u)] |= flag;
                }
                t += step;
            }
        };
        let first = cube.histogram(p).iter().position(|&x| x > 0.0);
        let reach = match first {
            // Light in the first bin: the return may have begun before the window. An untrusted
            // window may start past a surface. Either way the ray says nothing about where its
            // surface is: it only looked.
            Some(0) => None,
            _ if !view.trusted => None,
            Some(b) => Some(0.5 * (axis.start_opl + b as f64 * axis.bin_width_opl) as f32),
            // No light in the window: nothing out to the window's reach (a farther surface's
            // return would end after it).
            None => Some(0.5 * axis.end_opl() as f32),
        };
        let Some(reach) = reach else {
            mark(t_in, t_out + step, SEEN);
            continue;
        };
        mark(t_in, (reach - margin).min(t_out), CARVED | SEEN);
        mark((reach - margin).max(t_in), reach.min(t_out + step), SEEN);
        if first.is_some() {
            mark(reach, reach + 2.0 * cell + step, PROTECTED | SEEN);
        }
    }
}

/// Per cell whether it or one of its 26 neighbours is `PROTECTED`.
fn dilate(flags: &[u8], r: usize) -> Vec<bool> {
    let mut out = vec![false; flags.len()];
    for z in 0..r {
        for y in 0..r {
            for x in 0..r {
                if flags[x + r * (y + r * z)] & PROTECTED == 0 {
                    continue;
                }
                for zz in z.saturating_sub(1)..(z + 2).min(r) {
                    for yy in y.saturating_sub(1)..(y + 2).min(r) {
                        for xx in x.saturating_sub(1)..(x + 2).min(r) {
                            out[xx + r * (yy + r * zz)] = true;
                        }
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::converters::Intrinsics;
    use glam::{DMat4, DVec3};

    /// A camera at `origin` looking down −z (NeRF convention: −Z forward, +Y up).
    fn camera(origin: DVec3, size: u32) -> Camera {
        let world_from_camera =
            DMat4::from_cols(DVec3::X.extend(0.0), DVec3::Y.extend(0.0), DVec3::Z.extend(0.0), origin.extend(1.0));
        Camera {
            name: "test".into(),
            world_from_camera,
            intrinsics: Intrinsics::from_fov_x(size, size, 40f64.to_radians()),
            near_clip: 0.0,
            far_clip: f64::INFINITY,
        }
    }

    /// The cube a camera records of the plane z = `z_plane` facing it: each pixel's return in
    /// the bin of twice its ray's distance to the plane, a tail of later light after it.
    fn plane_cube(cam: &Camera, axis: &TimeAxis, z_plane: f32) -> Cube {
        let n = cam.intrinsics.width as usize;
        let mut cube = Cube::zeros(n, n, axis.bins);
        for p in 0..n * n {
            let (o, d) = pixel_ray(cam, (p / n) as u32, (p % n) as u32);
            let t = (o[2] - z_plane) / -d[2];
            let b = ((2.0 * t as f64 - axis.start_opl) / axis.bin_width_opl) as usize;
            cube.data[p * axis.bins + b] = 1.0;
            for v in &mut cube.data[p * axis.bins + b + 1..p * axis.bins + b + 20] {
                *v = 0.01;
            }
        }
        cube
    }

    fn cell_at(scene: &SceneBox, r: usize, p: [f32; 3]) -> usize {
        cell_index(r, scene.to_unit(p))
    }

    #[test]
    fn a_plane_frees_the_space_before_and_behind_it_and_keeps_its_own_cells() {
        let scene = SceneBox { min: [-1.0; 3], size: 2.0 };
        let r = 16;
        // The window starting before the nearest return (at OPL 5.9: the plane is 2.95 away).
        let axis = TimeAxis { bins: 300, start_opl: 5.8, bin_width_opl: 0.02 };
        let cam = camera(DVec3::new(0.0, 0.0, 3.0), 16);
        let cube = plane_cube(&cam, &axis, 0.05);
        let free = free_cells(&scene, r, &axis, &[CarveView { camera: &cam, cube: &cube, trusted: true }]);
        let at = |p: [f32; 3]| free[cell_at(&scene, r, p)];
        // In front of the plane (a cell diagonal is 0.22), behind it, and outside the view.
        for p in [[0.0, 0.0, 0.6], [0.2, -0.1, 0.4], [0.0, 0.0, -0.7], [0.1, 0.1, -0.9], [0.95, 0.0, 0.9]] {
            assert!(at(p), "{p:?} should be free");
        }
        // The plane's own cells and their neighbours.
        for p in [[0.0, 0.0, 0.06], [0.3, 0.2, 0.06], [0.0, 0.0, 0.15], [0.0, 0.0, -0.05]] {
            assert!(!at(p), "{p:?} holds the plane or is next to it");
        }

        // A window that may start past a surface carves nothing in the view: the cells it looked
        // into stay, only those outside it are free.
        let free = free_cells(&scene, r, &axis, &[CarveView { camera: &cam, cube: &cube, trusted: false }]);
        let at = |p: [f32; 3]| free[cell_at(&scene, r, p)];
        assert!(!at([0.0, 0.0, 0.6]) && !at([0.0, 0.0, -0.7]));
        assert!(at([0.95, 0.0, 0.9]), "outside the view");

        // Light in every pixel's first bin: the same.
        let mut early = cube.clone();
        for p in 0..early.pixels() {
            early.data[p * axis.bins] = 0.5;
        }
        let free = free_cells(&scene, r, &axis, &[CarveView { camera: &cam, cube: &early, trusted: true }]);
        assert!(!free[cell_at(&scene, r, [0.0, 0.0, 0.6])]);
    }

    #[test]
    fn an_empty_pixel_is_free_out_to_the_window_s_reach() {
        // Nothing recorded: free out to a cell diagonal (0.22) short of half the window's end
        // (2.5 from the camera at z = 3: z > 0.72 on the axis), and past that end no ray looked,
        // so free as well; the cells in between were looked into and stay. A second view's
        // plane keeps its cells whatever the first view says.
        let scene = SceneBox { min: [-1.0; 3], size: 2.0 };
        let r = 16;
        let axis = TimeAxis { bins: 100, start_opl: 1.0, bin_width_opl: 0.04 };
        let cam = camera(DVec3::new(0.0, 0.0, 3.0), 8);
        let empty = Cube::zeros(8, 8, axis.bins);
        let free = free_cells(&scene, r, &axis, &[CarveView { camera: &cam, cube: &empty, trusted: true }]);
        let at = |p: [f32; 3]| free[cell_at(&scene, r, p)];
        assert!(at([0.0, 0.0, 0.9]) && at([0.1, 0.0, 0.8]) && at([0.0, 0.0, 0.3]) && at([0.0, 0.0, -0.8]));
        assert!(!at([0.0, 0.0, 0.6]));
        let other = camera(DVec3::new(0.0, 0.0, 2.0), 8);
        let axis_far = TimeAxis { bins: 300, start_opl: 3.9, bin_width_opl: 0.02 };
        let seen = plane_cube(&other, &axis_far, 0.05);
        let free = free_cells(
            &scene,
            r,
            &axis_far,
            &[
                CarveView { camera: &cam, cube: &Cube::zeros(8, 8, axis_far.bins), trusted: true },
                CarveView { camera: &other, cube: &seen, trusted: true },
            ],
        );
        assert!(!free[cell_at(&scene, r, [0.0, 0.0, 0.06])], "the plane's cell");
        assert!(free[cell_at(&scene, r, [0.0, 0.0, 0.6])]);
    }

    #[test]
    fn a_window_is_trusted_when_derived_or_starting_before_the_bounds() {
        let cam = camera(DVec3::new(0.0, 0.0, 3.0), 8);
        let bounds = Some((DVec3::splat(-1.0), DVec3::splat(1.0)));
        assert!(window_starts_before_every_return(true, 100.0, &cam, None));
        assert!(window_starts_before_every_return(false, 4.0, &cam, bounds));
        assert!(!window_starts_before_every_return(false, 4.1, &cam, bounds));
        assert!(!window_starts_before_every_return(false, 0.0, &cam, None));
    }

    #[test]
    fn dilation_reaches_the_26_neighbours_and_no_farther() {
        let r = 5;
        let mut flags = vec![0u8; r * r * r];
        flags[2 + r * (2 + r * 2)] = PROTECTED;
        let out = dilate(&flags, r);
        for z in 0..r {
            for y in 0..r {
                for x in 0..r {
                    let near = [x, y, z].iter().all(|&v| (1..=3).contains(&v));
                    assert_eq!(out[x + r * (y + r * z)], near, "cell {x} {y} {z}");
                }
            }
        }
    }
}

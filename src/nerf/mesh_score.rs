//! Scoring an extracted mesh (`nerf::mesh`) against reference triangles, the scene's own: the
//! Chamfer distance and the F-score at a distance threshold (Knapitsch et al. 2017, "Tanks and
//! Temples"; the threshold as a fraction of the object's box diagonal, as there).
//!
//! Both surfaces are first clipped to a region (an axis-aligned box: what the field could
//! reconstruct), then each is sampled uniformly by area with a seeded stream, and every sample's
//! distance to the other surface is exact: the nearest point of a triangle in closed form
//! (Ericson, "Real-Time Collision Detection", 5.1.5), found through a bounding-volume hierarchy
//! over the triangles and pruned by box distance; [`nearest_distance_reference`] is the brute-force
//! twin the hierarchy is tested against.
//!
//! Definitions (`accuracy`: mesh → reference; `completeness`: reference → mesh; both means over
//! the samples, scene units):
//! - Chamfer distance = (accuracy + completeness) / 2, the symmetric mean;
//! - precision = the fraction of mesh samples within τ of the reference, recall = the fraction of
//!   reference samples within τ of the mesh, F = 2PR / (P + R) (0 when both are 0).
//!
//! Geometry in f64 (the positions are f32 scene units; the sums over 10⁵ samples need more).

use anyhow::{ensure, Result};
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::rng::Rng;

/// Samples a surface by default: at 10⁵ the sampling error of a mean distance is a fraction of a
/// percent for any distribution of distances whose spread is about its mean.
pub const DEFAULT_POINTS: usize = 100_000;

/// The F-score's threshold as a fraction of the object's bounding-box diagonal.
pub const DEFAULT_THRESHOLD_OF_DIAGONAL: f64 = 0.01;

/// How far the scored region reaches beyond the object's box, as a fraction of its diagonal.
pub const REGION_MARGIN_OF_DIAGONAL: f64 = 0.1;

pub type Triangle = [DVec3; 3];

/// The region a mesh of an object is scored in: the object's box [lo, hi] grown by
/// [`REGION_MARGIN_OF_DIAGONAL`] of its diagonal on every side. The F-score's scale is the
/// object's, so is its region: the floor around the object and the space just under it are in
/// (floaters there count against precision), the rest of a large floor, which would outweigh the
/// object, is not.
pub fn object_region(lo: DVec3, hi: DVec3) -> (DVec3, DVec3) {
    let margin = DVec3::splat(REGION_MARGIN_OF_DIAGONAL * (hi - lo).length());
    (lo - margin, hi + margin)
}

/// How to score.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScoreOptions {
    /// Samples on each surface.
    pub points: usize,
    pub seed: u64,
    /// The F-score's distance threshold τ, scene units.
    pub threshold: f64,
}

/// The scores of one mesh against a reference (see the module documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeshScore {
    /// None when the mesh has no surface inside the region (nothing to measure a distance from).
    pub chamfer: Option<f64>,
    pub accuracy: Option<f64>,
    pub completeness: Option<f64>,
    pub precision: f64,
    pub recall: f64,
    pub f_score: f64,
    pub threshold: f64,
    pub points: usize,
    pub seed: u64,
    /// Triangles and area (scene units²) of each surface inside the region.
    pub mesh_triangles: usize,
    pub mesh_area: f64,
    pub reference_triangles: usize,
    pub reference_area: f64,
}

/// Scores `mesh` against `reference`, both clipped to `region` first (None: no clipping).
/// Fails when the reference has no surface inside the region; a mesh without one scores
/// precision, recall and F of 0 and no Chamfer distance.
pub fn score(
    mesh: &[Triangle],
    reference: &[Triangle],
    region: Option<(DVec3, DVec3)>,
    options: &ScoreOptions,
) -> Result<MeshScore> {
    ensure!(options.points >= 1, "a mesh score needs at least one sample point");
    ensure!(
        options.threshold.is_finite() && options.threshold > 0.0,
        "the F-score threshold must be a positive distance, got {}",
        options.threshold
    );
    let clip = |tris: &[Triangle]| -> Vec<Triangle> {
        let kept = tris.iter().filter(|t| area(t) > 0.0 && t.iter().all(|v| v.is_finite()));
        match region {
            Some((lo, hi)) => kept.flat_map(|t| clip_to_box(t, lo, hi)).collect(),
            None => kept.copied().collect(),
        }
    };
    let given = reference.len();
    let (mesh, reference) = (clip(mesh), clip(reference));
    let reference_area: f64 = reference.iter().map(area).sum();
    ensure!(
        !reference.is_empty() && reference_area > 0.0,
        "the reference has no surface inside the region scored ({given} triangles before clipping)"
    );
    let mesh_area: f64 = mesh.iter().map(area).sum();
    let mut result = MeshScore {
        chamfer: None,
        accuracy: None,
        completeness: None,
        precision: 0.0,
        recall: 0.0,
        f_score: 0.0,
        threshold: options.threshold,
        points: options.points,
        seed: options.seed,
        mesh_triangles: mesh.len(),
        mesh_area,
        reference_triangles: reference.len(),
        reference_area,
    };
    if mesh.is_empty() || mesh_area <= 0.0 {
        return Ok(result);
    }
    // Two streams of one seed: the samples of one surface do not depend on the other's size.
    let on_mesh = sample_surface(&mesh, options.points, &mut Rng::stream(options.seed, 0x4D45_5348, 0));
    let on_reference = sample_surface(&reference, options.points, &mut Rng::stream(options.seed, 0x4D45_5348, 1));
    let (to_reference, to_mesh) = (TriangleTree::build(reference), TriangleTree::build(mesh));
    let d_mesh: Vec<f64> = on_mesh.par_iter().map(|p| to_reference.nearest_distance(*p)).collect();
    let d_reference: Vec<f64> = on_reference.par_iter().map(|p| to_mesh.nearest_distance(*p)).collect();
    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
    let within = |d: &[f64]| d.iter().filter(|&&x| x <= options.threshold).count() as f64 / d.len() as f64;
    let (accuracy, completeness) = (mean(&d_mesh), mean(&d_reference));
    let (precision, recall) = (within(&d_mesh), within(&d_reference));
    result.accuracy = Some(accuracy);
    result.completeness = Some(completeness);
    result.chamfer = Some(0.5 * (accuracy + completeness));
    result.precision = precision;
    result.recall = recall;
    result.f_score = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    Ok(result)
}

/// The triangles of an extracted mesh.
pub fn mesh_triangles(mesh: &super::mesh::Mesh) -> Vec<Triangle> {
    let at = |i: u32| DVec3::from(mesh.vertices[i as usize].map(f64::from));
    mesh.triangles.iter().map(|t| t.map(at)).collect()
}

/// Every triangle of a loaded scene, in world space (what the renderer intersects).
pub fn scene_triangles(scene: &crate::scene::Scene) -> Vec<Triangle> {
    scene
        .meshes
        .iter()
        .flat_map(|m| m.triangles.iter().map(move |t| t.map(|i| m.positions[i as usize].as_dvec3())))
        .collect()
}

/// The area of a triangle (scene units²).
pub fn area([a, b, c]: &Triangle) -> f64 {
    0.5 * (*b - *a).cross(*c - *a).length()
}

/// `n` points uniformly distributed by area over `triangles` (which must have positive total
/// area): a triangle chosen with probability proportional to its area (binary search of the
/// cumulative areas), then a uniform point in it (√u₁ barycentric warp).
pub fn sample_surface(triangles: &[Triangle], n: usize, rng: &mut Rng) -> Vec<DVec3> {
    let mut cumulative = Vec::with_capacity(triangles.len());
    let mut total = 0.0;
    for t in triangles {
        total += area(t);
        cumulative.push(total);
    }
    debug_assert!(total > 0.0);
    let mut uniform = || (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    (0..n)
        .map(|_| {
            let at = (uniform() * total).min(total);
            let i = cumulative.partition_point(|&c| c <= at).min(triangles.len() - 1);
            let [a, b, c] = triangles[i];
            let (su, v) = (uniform().sqrt(), uniform());
            a * (1.0 - su) + b * (su * (1.0 - v)) + c * (su * v)
        })
        .collect()
}

/// The part of triangle `t` inside the box [lo, hi], as triangles (Sutherland–Hodgman against
/// the six planes, then a fan): empty when it lies outside, `t` itself when inside.
pub fn clip_to_box(t: &Triangle, lo: DVec3, hi: DVec3) -> Vec<Triangle> {
    let inside = |p: &DVec3| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
    if t.iter().all(inside) {
        return vec![*t];
    }
    let mut polygon: Vec<DVec3> = t.to_vec();
    for axis in 0..3 {
        for (bound, keep_below) in [(lo[axis], false), (hi[axis], true)] {
            // Signed distance to the plane, positive on the kept side.
            let side = |p: &DVec3| if keep_below { bound - p[axis] } else { p[axis] - bound };
            let mut next = Vec::with_capacity(polygon.len() + 1);
            for k in 0..polygon.len() {
                let (p, q) = (polygon[k], polygon[(k + 1) % polygon.len()]);
                let (sp, sq) = (side(&p), side(&q));
                if sp >= 0.0 {
                    next.push(p);
                }
                if (sp >= 0.0) != (sq >= 0.0) {
                    let mut x = p + (q - p) * (sp / (sp - sq));
                    // The crossing lies on the plane exactly, whatever the rounding says.
                    x[axis] = bound;
                    next.push(x);
                }
            }
            polygon = next;
            if polygon.len() < 3 {
                return Vec::new();
            }
        }
    }
    (1..polygon.len() - 1).map(|k| [polygon[0], polygon[k], polygon[k + 1]]).filter(|t| area(t) > 0.0).collect()
}

/// The nearest point of triangle [a, b, c] to `p` (Ericson 5.1.5: by the Voronoi region of `p`
/// among the triangle's vertices, edges and face).
pub fn closest_point_on_triangle(p: DVec3, [a, b, c]: &Triangle) -> DVec3 {
    let (ab, ac, ap) = (*b - *a, *c - *a, p - *a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - *b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return *a + ab * (d1 / (d1 - d3));
    }
    let cp = p - *c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return *a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return *b + (*c - *b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    *a + ab * (vb * denom) + ac * (vc * denom)
}

/// The distance from `p` to the nearest of `triangles` by trying every one (the reference twin
/// of [`TriangleTree::nearest_distance`]); infinite for no triangles.
pub fn nearest_distance_reference(p: DVec3, triangles: &[Triangle]) -> f64 {
    triangles
        .iter()
        .map(|t| (closest_point_on_triangle(p, t) - p).length_squared())
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

/// A binary bounding-volume hierarchy over triangles for nearest-point queries (the renderer's
/// BVH, `render::accel`, answers ray queries only): median splits on the longest axis of the
/// centroids, leaves of at most [`LEAF_SIZE`] triangles.
pub struct TriangleTree {
    triangles: Vec<Triangle>,
    nodes: Vec<Node>,
}

const LEAF_SIZE: usize = 4;

struct Node {
    lo: DVec3,
    hi: DVec3,
    /// Leaf: the range of `triangles`; inner: the two children's indices.
    first: usize,
    count: usize,
    leaf: bool,
}

impl TriangleTree {
    pub fn build(mut triangles: Vec<Triangle>) -> TriangleTree {
        let mut nodes = Vec::with_capacity(2 * triangles.len() / LEAF_SIZE + 1);
        if !triangles.is_empty() {
            let n = triangles.len();
            build_node(&mut triangles, 0, n, &mut nodes);
        }
        TriangleTree { triangles, nodes }
    }

    /// The distance from `p` to the nearest triangle (infinite for an empty tree): children
    /// visited nearer box first, a box skipped when it is no nearer than the best so far.
    pub fn nearest_distance(&self, p: DVec3) -> f64 {
        let mut best = f64::INFINITY;
        if self.nodes.is_empty() {
            return best;
        }
        let mut stack = vec![(0usize, box_distance_squared(p, &self.nodes[0]))];
        while let Some((i, d)) = stack.pop() {
            if d >= best {
                continue;
            }
            let node = &self.nodes[i];
            if node.leaf {
                for t in &self.triangles[node.first..node.first + node.count] {
                    best = best.min((closest_point_on_triangle(p, t) - p).length_squared());
                }
                continue;
            }
            let (a, b) = (node.first, node.count);
            let (da, db) = (box_distance_squared(p, &self.nodes[a]), box_distance_squared(p, &self.nodes[b]));
            // The nearer child is pushed last, so it is visited first.
            if da <= db {
                stack.push((b, db));
                stack.push((a, da));
            } else {
                stack.push((a, da));
                stack.push((b, db));
            }
        }
        best.sqrt()
    }
}

fn box_distance_squared(p: DVec3, node: &Node) -> f64 {
    let d = (node.lo - p).max(DVec3::ZERO).max(p - node.hi);
    d.length_squared()
}

fn build_node(triangles: &mut [Triangle], first: usize, count: usize, nodes: &mut Vec<Node>) -> usize {
    let slice = &mut triangles[first..first + count];
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    let (mut clo, mut chi) = (lo, hi);
    for t in slice.iter() {
        for v in t {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        let c = (t[0] + t[1] + t[2]) / 3.0;
        clo = clo.min(c);
        chi = chi.max(c);
    }
    let index = nodes.len();
    nodes.push(Node { lo, hi, first, count, leaf: true });
    if count <= LEAF_SIZE {
        return index;
    }
    let extent = chi - clo;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let centroid = |t: &Triangle| t[0][axis] + t[1][axis] + t[2][axis];
    let half = count / 2;
    slice.select_nth_unstable_by(half, |a, b| centroid(a).total_cmp(&centroid(b)));
    let left = build_node(triangles, first, half, nodes);
    let right = build_node(triangles, first + half, count - half, nodes);
    nodes[index] = Node { lo, hi, first: left, count: right, leaf: false };
    index
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tri(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> Triangle {
        [DVec3::from(a), DVec3::from(b), DVec3::from(c)]
    }

    #[test]
    fn the_closest_point_is_found_in_every_voronoi_region() {
        let t = tri([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]);
        let cases = [
            // Above the face: straight down, distance 3.
            ([0.5, 0.5, 3.0], [0.5, 0.5, 0.0]),
            // Beyond vertex a, b, c.
            ([-1.0, -1.0, 0.0], [0.0, 0.0, 0.0]),
            ([3.0, -1.0, 1.0], [2.0, 0.0, 0.0]),
            ([-0.5, 4.0, 0.0], [0.0, 2.0, 0.0]),
            // Beside edge ab (y < 0), edge ac (x < 0), and the hypotenuse bc: (2, 2, 0) projects to
            // its midpoint (1, 1, 0).
            ([1.0, -2.0, 0.0], [1.0, 0.0, 0.0]),
            ([-3.0, 1.5, 2.0], [0.0, 1.5, 0.0]),
            ([2.0, 2.0, 0.0], [1.0, 1.0, 0.0]),
        ];
        for (p, want) in cases {
            let got = closest_point_on_triangle(DVec3::from(p), &t);
            assert!((got - DVec3::from(want)).length() < 1e-12, "{p:?}: {got:?} vs {want:?}");
        }
    }

    /// Random triangles in the unit cube and random points around it.
    fn soup(n: usize, seed: u64) -> Vec<Triangle> {
        let mut rng = Rng::stream(seed, 1, 0);
        let mut point = || DVec3::new(rng.uniform() as f64, rng.uniform() as f64, rng.uniform() as f64);
        (0..n)
            .map(|_| {
                let a = point();
                [a, a + 0.1 * (point() - 0.5), a + 0.1 * (point() - 0.5)]
            })
            .collect()
    }

    #[test]
    fn the_tree_finds_the_same_nearest_distance_as_brute_force() {
        let triangles = soup(500, 7);
        let tree = TriangleTree::build(triangles.clone());
        let mut rng = Rng::stream(3, 2, 0);
        for _ in 0..500 {
            let p = DVec3::new(rng.uniform() as f64, rng.uniform() as f64, rng.uniform() as f64) * 1.6 - 0.3;
            // The same function over the same triangles: the minimum is the same number, bit for
            // bit, whichever order the tree visits them in.
            assert_eq!(tree.nearest_distance(p), nearest_distance_reference(p, &triangles));
        }
        // Degenerate inputs: no triangles, and one.
        assert_eq!(TriangleTree::build(Vec::new()).nearest_distance(DVec3::ZERO), f64::INFINITY);
        let one = TriangleTree::build(vec![triangles[0]]);
        assert_eq!(one.nearest_distance(triangles[0][1]), 0.0);
    }

    #[test]
    fn clipping_keeps_the_part_inside_the_box() {
        // The right triangle (0,0)-(2,0)-(0,2) in z = 0 against the box x ≤ 1: the part left is the
        // trapezoid of area 2 − ½·1·1 = 1.5 (the corner beyond x = 1 is a triangle of legs 1, 1).
        let t = tri([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]);
        let (lo, hi) = (DVec3::splat(-5.0), DVec3::new(1.0, 5.0, 5.0));
        let parts = clip_to_box(&t, lo, hi);
        let total: f64 = parts.iter().map(area).sum();
        assert!((total - 1.5).abs() < 1e-12, "{total}");
        assert!(parts.iter().flatten().all(|v| v.x <= 1.0));
        // Wholly inside: itself; wholly outside: nothing.
        assert_eq!(clip_to_box(&t, DVec3::splat(-1.0), DVec3::splat(3.0)), vec![t]);
        assert!(clip_to_box(&t, DVec3::splat(5.0), DVec3::splat(6.0)).is_empty());
    }

    #[test]
    fn samples_are_spread_by_area() {
        // Triangles of area 1 and 3: a quarter of the samples on the first. With 40 000 samples
        // the fraction's standard deviation is √(¼·¾/40 000) = 0.0022; 0.01 is 4.6σ.
        let small = tri([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let large = tri([0.0, 0.0, 5.0], [3.0, 0.0, 5.0], [0.0, 2.0, 5.0]);
        let points = sample_surface(&[small, large], 40_000, &mut Rng::new(11));
        let on_small = points.iter().filter(|p| p.z < 2.5).count() as f64 / points.len() as f64;
        assert!((on_small - 0.25).abs() < 0.01, "{on_small}");
        // Every sample lies on its triangle.
        for p in &points {
            let t = if p.z < 2.5 { &small } else { &large };
            assert!((closest_point_on_triangle(*p, t) - *p).length() < 1e-12);
        }
    }

    /// An icosphere of radius `r` about the origin: the icosahedron, each face split in four
    /// `levels` times, vertices pushed onto the sphere.
    fn icosphere(r: f64, levels: usize) -> Vec<Triangle> {
        let g = (1.0 + 5f64.sqrt()) / 2.0;
        let v: Vec<DVec3> = [
            [-1.0, g, 0.0],
            [1.0, g, 0.0],
            [-1.0, -g, 0.0],
            [1.0, -g, 0.0],
            [0.0, -1.0, g],
            [0.0, 1.0, g],
            [0.0, -1.0, -g],
            [0.0, 1.0, -g],
            [g, 0.0, -1.0],
            [g, 0.0, 1.0],
            [-g, 0.0, -1.0],
            [-g, 0.0, 1.0],
        ]
        .iter()
        .map(|p| DVec3::from(*p).normalize())
        .collect();
        let faces = [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        let mut tris: Vec<Triangle> = faces.iter().map(|f| f.map(|i| v[i])).collect();
        for _ in 0..levels {
            tris = tris
                .iter()
                .flat_map(|&[a, b, c]| {
                    let (ab, bc, ca) = ((a + b).normalize(), (b + c).normalize(), (c + a).normalize());
                    [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]
                })
                .collect();
        }
        tris.iter().map(|t| t.map(|p| p * r)).collect()
    }

    /// The largest gap between an inscribed faceted sphere and its sphere: r − √(r² − ρ²) for the
    /// widest face, ρ its circumradius (the face's plane is that far inside at its centre).
    fn facet_gap(tris: &[Triangle], r: f64) -> f64 {
        tris.iter()
            .map(|[a, b, c]| {
                let (x, y, z) = ((*b - *c).length(), (*c - *a).length(), (*a - *b).length());
                let rho = x * y * z / (4.0 * area(&[*a, *b, *c]));
                r - (r * r - rho * rho).sqrt()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_mesh_against_itself_scores_chamfer_zero_and_f_one() {
        let sphere = icosphere(1.0, 3);
        let options = ScoreOptions { points: 5000, seed: 1, threshold: 0.02 };
        let s = score(&sphere, &sphere, None, &options).unwrap();
        // Every sample lies on a triangle of the other copy: its distance is rounding, ~1e-16.
        assert!(s.chamfer.unwrap() < 1e-12, "{s:?}");
        assert_eq!((s.precision, s.recall, s.f_score), (1.0, 1.0, 1.0));
        assert!((s.mesh_area - s.reference_area).abs() < 1e-12);
    }

    #[test]
    fn spheres_of_radius_r_and_r_plus_epsilon_are_epsilon_apart() {
        // Every point of the faceted sphere of radius r lies between radii r − g₁ and r (g₁ its
        // facet gap), and the other surface between r + ε − g₂ and r + ε; both are convex, so
        // each sample's distance to the other surface is within [ε − g, ε + g], g = max(g₁, g₂):
        // so are the means. At 4 subdivisions (5120 faces) g ≈ 1.2e-3 r.
        let (r, eps) = (1.0, 0.05);
        let (inner, outer) = (icosphere(r, 4), icosphere(r + eps, 4));
        let gap = facet_gap(&inner, r).max(facet_gap(&outer, r + eps));
        assert!(gap < 0.1 * eps, "the bound is only useful when the facets are fine: {gap}");
        let options = ScoreOptions { points: 20_000, seed: 2, threshold: eps + 2.0 * gap };
        let s = score(&inner, &outer, None, &options).unwrap();
        for d in [s.chamfer.unwrap(), s.accuracy.unwrap(), s.completeness.unwrap()] {
            assert!((d - eps).abs() <= gap, "{d} vs ε {eps} ± {gap}");
        }
        // A threshold beyond ε + g takes every sample; one below ε − g none.
        assert_eq!(s.f_score, 1.0);
        let tight = score(&inner, &outer, None, &ScoreOptions { threshold: eps - 2.0 * gap, ..options }).unwrap();
        assert_eq!((tight.precision, tight.recall, tight.f_score), (0.0, 0.0, 0.0));
        // The same seed gives the same numbers.
        assert_eq!(score(&inner, &outer, None, &options).unwrap(), s);
    }

    #[test]
    fn the_region_clips_both_surfaces_and_an_empty_mesh_scores_zero() {
        // A unit square in z = 0 (two triangles) and a copy lifted by 0.1 that reaches twice as
        // far in x: clipped to x ≤ 1, both are the unit square, 0.1 apart everywhere.
        let square = vec![
            tri([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]),
            tri([0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]),
        ];
        let wide = vec![
            tri([0.0, 0.0, 0.1], [2.0, 0.0, 0.1], [2.0, 1.0, 0.1]),
            tri([0.0, 0.0, 0.1], [2.0, 1.0, 0.1], [0.0, 1.0, 0.1]),
        ];
        let region = Some((DVec3::new(-1.0, -1.0, -1.0), DVec3::new(1.0, 2.0, 1.0)));
        let options = ScoreOptions { points: 2000, seed: 0, threshold: 0.05 };
        let s = score(&wide, &square, region, &options).unwrap();
        assert!((s.mesh_area - 1.0).abs() < 1e-12 && (s.reference_area - 1.0).abs() < 1e-12, "{s:?}");
        assert!((s.chamfer.unwrap() - 0.1).abs() < 1e-12, "{s:?}");
        assert_eq!(s.f_score, 0.0);
        let empty = score(&[], &square, region, &options).unwrap();
        assert_eq!((empty.chamfer, empty.f_score, empty.mesh_triangles), (None, 0.0, 0));
        // A reference with nothing in the region is an error, not a score.
        let far = Some((DVec3::splat(10.0), DVec3::splat(11.0)));
        let err = score(&square, &square, far, &options).unwrap_err();
        assert!(format!("{err:#}").contains("no surface inside the region"), "{err:#}");
    }
}

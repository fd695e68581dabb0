//! Ray casting over every triangle of a [`Scene`]: an `obvhs` compressed wide BVH (CWBVH), the
//! per-triangle shading data in BVH order, closest-hit and occlusion queries, and the offset
//! that keeps a ray leaving a surface from hitting that surface again.
//!
//! The stage before is `scene` (world-space triangle meshes); the stage after is the
//! integrator. Everything here is f32 in world space and scene units.
//!
//! Robustness:
//! - Degenerate triangles (non-finite vertices, zero area, or so thin that their normal is
//!   numerically meaningless) are skipped and counted; the count goes into the log.
//! - The triangle test is Möller–Trumbore with barycentric coordinates accepted within
//!   [`EDGE_TOLERANCE`] outside the triangle, so that a ray through a shared edge or vertex
//!   hits one of the triangles instead of slipping between them (f32 rounding of u and v is
//!   ~1e-7; the tolerance is ten times that, enlarging each triangle by a negligible rim).
//! - Hit points are interpolated from the vertices (more accurate than o + t·d) and pushed off
//!   the surface by an error bound proportional to the vertex magnitudes, as pbrt-v4 does
//!   (Pharr et al., "Physically Based Rendering", 4th ed., §6.8.6), then rounded away from
//!   the surface by one ULP; so offsets scale with the scene (1e-3 or 1e4 alike).

use std::time::{Duration, Instant};

use anyhow::{ensure, Result};
use glam::{Vec2, Vec3, Vec3A};
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::{Ray, RayHit};
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;

use crate::scene::Scene;

/// How far outside [0, 1] a barycentric coordinate may be and still count as a hit.
pub const EDGE_TOLERANCE: f32 = 1e-6;

/// One triangle prepared for the intersection test: a vertex and two edges.
#[derive(Clone, Copy, Debug)]
struct RtTri {
    v0: Vec3A,
    e1: Vec3A,
    e2: Vec3A,
}

impl RtTri {
    /// Möller–Trumbore: (t, u, v) of the hit inside (tmin, tmax), or None.
    #[inline(always)]
    fn intersect(&self, origin: Vec3A, dir: Vec3A, tmin: f32, tmax: f32) -> Option<(f32, f32, f32)> {
        let p = dir.cross(self.e2);
        let det = self.e1.dot(p);
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let inv = 1.0 / det;
        let s = origin - self.v0;
        let u = s.dot(p) * inv;
        if !(-EDGE_TOLERANCE..=1.0 + EDGE_TOLERANCE).contains(&u) {
            return None;
        }
        let q = s.cross(self.e1);
        let v = dir.dot(q) * inv;
        if v < -EDGE_TOLERANCE || u + v > 1.0 + EDGE_TOLERANCE {
            return None;
        }
        let t = self.e2.dot(q) * inv;
        (t > tmin && t < tmax).then_some((t, u, v))
    }
}

/// What the integrator needs about a triangle once it is hit, in BVH order.
#[derive(Clone, Debug)]
struct ShadeTri {
    /// Unit geometric normal from the winding: (v1 − v0) × (v2 − v0).
    ng: Vec3,
    /// Per-vertex shading normals, when the mesh has them.
    normals: Option<[Vec3; 3]>,
    uvs: Option<[Vec2; 3]>,
    material: u32,
    /// Index into the scene's meshes (for messages).
    mesh: u32,
}

/// A surface point found by [`Accel::intersect`].
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    /// The hit point, interpolated from the triangle's vertices.
    pub position: Vec3,
    /// The unit geometric normal (from the winding; not flipped toward the ray).
    pub ng: Vec3,
    /// The unit shading normal (interpolated vertex normals, else `ng`), on the side of `ng`.
    pub ns: Vec3,
    pub uv: Vec2,
    pub material: u32,
    /// The absolute floating-point error bound of `position` along `ng` (for offsetting).
    pub error: f32,
}

/// Build statistics, for the log and `render.json`.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct AccelStats {
    pub triangles: usize,
    pub degenerate_skipped: usize,
    pub build_seconds: f64,
}

/// The BVH and the triangles it indexes.
pub struct Accel {
    /// None when the scene has no usable triangle (every ray misses).
    bvh: Option<CwBvh>,
    tris: Vec<RtTri>,
    shade: Vec<ShadeTri>,
    pub stats: AccelStats,
    /// The bounds of all usable triangles (min, max), or None for an empty scene.
    pub bounds: Option<(Vec3, Vec3)>,
}

impl Accel {
    /// Builds the BVH over every non-degenerate triangle of every mesh. Errors name the mesh
    /// and triangle when an index is out of range or an attribute array has the wrong length.
    pub fn build(scene: &Scene) -> Result<Accel> {
        let started = Instant::now();
        let mut tris = Vec::new();
        let mut shade = Vec::new();
        let mut bvh_tris = Vec::new();
        let mut degenerate = 0usize;
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for (mesh_index, mesh) in scene.meshes.iter().enumerate() {
            let n = mesh.positions.len();
            if let Some(normals) = &mesh.normals {
                ensure!(
                    normals.len() == n,
                    "{}: mesh {:?} has {} vertices but {} normals",
                    scene.source.display(),
                    mesh.name,
                    n,
                    normals.len()
                );
            }
            if let Some(uvs) = &mesh.uvs {
                ensure!(
                    uvs.len() == n,
                    "{}: mesh {:?} has {} vertices but {} texture coordinates",
                    scene.source.display(),
                    mesh.name,
                    n,
                    uvs.len()
                );
            }
            ensure!(
                mesh.material < scene.materials.len(),
                "{}: mesh {:?} refers to material {} but the scene has {}",
                scene.source.display(),
                mesh.name,
                mesh.material,
                scene.materials.len()
            );
            for (tri_index, tri) in mesh.triangles.iter().enumerate() {
                ensure!(
                    tri.iter().all(|&i| (i as usize) < n),
                    "{}: mesh {:?} triangle {} refers to vertex {:?} but the mesh has {} vertices",
                    scene.source.display(),
                    mesh.name,
                    tri_index,
                    tri,
                    n
                );
                let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
                let Some(ng) = triangle_normal(a, b, c) else {
                    degenerate += 1;
                    continue;
                };
                lo = lo.min(a).min(b).min(c);
                hi = hi.max(a).max(b).max(c);
                tris.push(RtTri { v0: a.into(), e1: (b - a).into(), e2: (c - a).into() });
                bvh_tris.push(Triangle { v0: a.into(), v1: b.into(), v2: c.into() });
                let normals = mesh.normals.as_ref().map(|ns| tri.map(|i| ns[i as usize]));
                // Shading normals that are zero or non-finite fall back to the geometric one.
                let normals = normals.filter(|ns| ns.iter().all(|v| v.is_finite() && v.length_squared() > 0.0));
                shade.push(ShadeTri {
                    ng,
                    normals,
                    uvs: mesh.uvs.as_ref().map(|uv| tri.map(|i| uv[i as usize])),
                    material: mesh.material as u32,
                    mesh: mesh_index as u32,
                });
            }
        }
        let triangles = tris.len();
        let (bvh, tris, shade) = if tris.is_empty() {
            (None, tris, shade)
        } else {
            let bvh = build_cwbvh_from_tris(&bvh_tris, BvhBuildParams::medium_build(), &mut Duration::default());
            // Reorder the triangles into the BVH's primitive order so that leaves index them directly.
            let order = &bvh.primitive_indices;
            let tris = order.iter().map(|&i| tris[i as usize]).collect();
            let shade = order.iter().map(|&i| shade[i as usize].clone()).collect();
            (Some(bvh), tris, shade)
        };
        Ok(Accel {
            bvh,
            tris,
            shade,
            stats: AccelStats {
                triangles,
                degenerate_skipped: degenerate,
                build_seconds: started.elapsed().as_secs_f64(),
            },
            bounds: (triangles > 0).then_some((lo, hi)),
        })
    }

    /// The closest hit along `origin + t·dir`, t in (tmin, tmax); `dir` need not be unit
    /// (t is then in units of |dir|).
    #[inline]
    pub fn intersect(&self, origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        let o: Vec3A = origin.into();
        let d: Vec3A = dir.into();
        let ray = Ray::new(o, d, tmin, tmax);
        let mut hit = RayHit::none();
        let mut best_uv = (0.0f32, 0.0f32);
        let found = bvh.ray_traverse(ray, &mut hit, |ray, id| match self.tris[id].intersect(o, d, ray.tmin, ray.tmax) {
            Some((t, u, v)) => {
                best_uv = (u, v);
                t
            }
            None => f32::INFINITY,
        });
        if !found {
            return None;
        }
        // The closure records (u, v) at every accepted candidate; the last accepted one is the
        // closest because the traversal shrinks tmax to each accepted t.
        let id = hit.primitive_id as usize;
        let tri = &self.tris[id];
        let sh = &self.shade[id];
        let (u, v) = (best_uv.0.clamp(0.0, 1.0), best_uv.1.clamp(0.0, 1.0));
        let (u, v) = if u + v > 1.0 { (u / (u + v), v / (u + v)) } else { (u, v) };
        let w = 1.0 - u - v;
        let v0: Vec3 = tri.v0.into();
        let v1: Vec3 = (tri.v0 + tri.e1).into();
        let v2: Vec3 = (tri.v0 + tri.e2).into();
        let position = v0 * w + v1 * u + v2 * v;
        // pbrt-v4's bound for a barycentric interpolation: γ7·Σ|b_i·p_i|, projected on the normal.
        let abs_sum = (v0 * w).abs() + (v1 * u).abs() + (v2 * v).abs();
        let error = 7.0 * f32::EPSILON * 0.5 / (1.0 - 7.0 * f32::EPSILON * 0.5) * abs_sum.dot(sh.ng.abs());
        let ns = match &sh.normals {
            Some(ns) => {
                let n = (ns[0] * w + ns[1] * u + ns[2] * v).normalize_or_zero();
                let n = if n == Vec3::ZERO { sh.ng } else { n };
                // Keep the shading normal on the geometric normal's side: the winding decides
                // which side is the front, as Mitsuba's one-sided BSDFs see it.
                if n.dot(sh.ng) < 0.0 { -n } else { n }
            }
            None => sh.ng,
        };
        let uv = match &sh.uvs {
            Some(t) => t[0] * w + t[1] * u + t[2] * v,
            None => Vec2::new(u, v),
        };
        Some(Hit { t: hit.t, position, ng: sh.ng, ns, uv, material: sh.material, error })
    }

    /// True when nothing blocks the segment `origin + t·dir`, t in (0, tmax).
    #[inline]
    pub fn unoccluded(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        let Some(bvh) = self.bvh.as_ref() else {
            return true;
        };
        let o: Vec3A = origin.into();
        let d: Vec3A = dir.into();
        let ray = Ray::new(o, d, 0.0, tmax);
        bvh.ray_traverse_miss(ray, |ray, id| match self.tris[id].intersect(o, d, ray.tmin, ray.tmax) {
            Some((t, _, _)) => t,
            None => f32::INFINITY,
        })
    }

    /// The scene mesh a BVH-ordered triangle came from (for messages and tests).
    pub fn mesh_of(&self, prim: usize) -> usize {
        self.shade[prim].mesh as usize
    }

    /// Every usable triangle's vertices (BVH order), for exact distance bounds.
    pub fn triangles(&self) -> impl Iterator<Item = [Vec3; 3]> + '_ {
        self.tris.iter().map(|t| {
            let v0: Vec3 = t.v0.into();
            [v0, v0 + Vec3::from(t.e1), v0 + Vec3::from(t.e2)]
        })
    }
}

/// The unit normal of a triangle, or None when it is degenerate: non-finite vertices, zero
/// area, or an angle so small (|e1 × e2| ≤ 1e-6·|e1|·|e2|) that f32 cannot say where it faces.
pub fn triangle_normal(a: Vec3, b: Vec3, c: Vec3) -> Option<Vec3> {
    if !(a.is_finite() && b.is_finite() && c.is_finite()) {
        return None;
    }
    let e1 = b - a;
    let e2 = c - a;
    let n = e1.cross(e2);
    let len = n.length();
    let scale = e1.length() * e2.length();
    (len > 0.0 && len.is_finite() && len > 1e-6 * scale).then(|| n / len)
}

/// The origin of a ray leaving `hit` in direction `dir`: the hit point pushed along the
/// geometric normal, to the side `dir` goes, by its error bound, then one ULP further away in
/// each coordinate (pbrt-v4's `OffsetRayOrigin`), so the new ray cannot hit the same surface.
#[inline]
pub fn offset_origin(hit: &Hit, dir: Vec3) -> Vec3 {
    let n = if hit.ng.dot(dir) < 0.0 { -hit.ng } else { hit.ng };
    // Twice the bound, and at least a few ULPs of the coordinates, keeps a margin for the
    // rounding of the next ray's own intersection arithmetic.
    let mut p = hit.position + n * (2.0 * hit.error);
    for i in 0..3 {
        if n[i] > 0.0 {
            p[i] = next_float_up(p[i]);
        } else if n[i] < 0.0 {
            p[i] = next_float_down(p[i]);
        }
    }
    p
}

/// The smallest f32 greater than `x` (x finite).
pub fn next_float_up(x: f32) -> f32 {
    if x.is_infinite() && x > 0.0 {
        return x;
    }
    let x = if x == -0.0 { 0.0 } else { x };
    let bits = x.to_bits();
    f32::from_bits(if x >= 0.0 { bits + 1 } else { bits - 1 })
}

/// The largest f32 less than `x` (x finite).
pub fn next_float_down(x: f32) -> f32 {
    -next_float_up(-x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Material, Mesh, Texture};

    fn scene_of(meshes: Vec<Mesh>) -> Scene {
        Scene {
            meshes,
            materials: vec![Material::Diffuse { reflectance: Texture::Constant([0.5; 3]), twosided: false }],
            ..Scene::default()
        }
    }

    /// A deterministic "random" triangle soup: n triangles inside [-1, 1]^3.
    fn soup(n: usize, seed: u64) -> Mesh {
        let mut rng = crate::render::sampling::Pcg32::new(seed, 1);
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for i in 0..n {
            let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
            for _ in 0..3 {
                positions.push(c + (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5) * 0.4);
            }
            triangles.push([3 * i as u32, 3 * i as u32 + 1, 3 * i as u32 + 2]);
        }
        Mesh { name: "soup".into(), positions, triangles, material: 0, ..Mesh::default() }
    }

    /// The brute-force reference: test every triangle.
    fn intersect_reference(accel: &Accel, o: Vec3, d: Vec3) -> Option<f32> {
        accel
            .tris
            .iter()
            .filter_map(|t| t.intersect(o.into(), d.into(), 0.0, f32::INFINITY).map(|h| h.0))
            .min_by(f32::total_cmp)
    }

    #[test]
    fn bvh_agrees_with_brute_force_on_a_triangle_soup() {
        let accel = Accel::build(&scene_of(vec![soup(500, 3)])).unwrap();
        assert_eq!(accel.stats.triangles, 500);
        let mut rng = crate::render::sampling::Pcg32::new(9, 2);
        let mut hits = 0;
        for _ in 0..2000 {
            let o = (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0) * 2.5;
            let target = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
            let d = (target - o).normalize();
            let fast = accel.intersect(o, d, 0.0, f32::INFINITY).map(|h| h.t);
            let slow = intersect_reference(&accel, o, d);
            assert_eq!(fast, slow, "ray {o} {d}");
            assert_eq!(accel.unoccluded(o, d, f32::INFINITY), slow.is_none());
            hits += fast.is_some() as usize;
        }
        assert!(hits > 500, "the test should exercise hits, got {hits}");
    }

    #[test]
    fn degenerate_triangles_are_skipped_and_counted_and_an_empty_scene_misses() {
        let mesh = Mesh {
            name: "bad".into(),
            positions: vec![
                Vec3::ZERO,
                Vec3::X,
                Vec3::Y,
                Vec3::new(2.0, 0.0, 0.0),
                Vec3::new(f32::NAN, 0.0, 0.0),
            ],
            // A good one, a zero-area one (collinear), a repeated-vertex one, a NaN one.
            triangles: vec![[0, 1, 2], [0, 1, 3], [0, 0, 2], [4, 1, 2]],
            material: 0,
            ..Mesh::default()
        };
        let accel = Accel::build(&scene_of(vec![mesh])).unwrap();
        assert_eq!((accel.stats.triangles, accel.stats.degenerate_skipped), (1, 3));

        let empty = Accel::build(&scene_of(vec![])).unwrap();
        assert!(empty.intersect(Vec3::ZERO, Vec3::Z, 0.0, f32::INFINITY).is_none());
        assert!(empty.unoccluded(Vec3::ZERO, Vec3::Z, 1.0));
        assert!(empty.bounds.is_none());
    }

    #[test]
    fn out_of_range_indices_are_errors_naming_the_mesh() {
        let mesh = Mesh { name: "wall".into(), positions: vec![Vec3::ZERO; 3], triangles: vec![[0, 1, 7]], ..Mesh::default() };
        let err = Accel::build(&scene_of(vec![mesh])).err().unwrap().to_string();
        assert!(err.contains("\"wall\"") && err.contains("triangle 0") && err.contains('7'), "{err}");
    }

    /// A unit square in z = 0 as a fan of four triangles around its centre: rays exactly
    /// through the shared diagonals and the shared centre vertex must hit (no leak between
    /// triangles), at every scale and from grazing directions.
    #[test]
    fn rays_through_shared_edges_and_vertices_hit() {
        for scale in [1e-3f32, 1.0, 1e4] {
            let positions = [Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y, Vec3::new(0.5, 0.5, 0.0)]
                .map(|p| p * scale)
                .to_vec();
            let triangles = vec![[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]];
            let mesh = Mesh { name: "quad".into(), positions, triangles, ..Mesh::default() };
            let accel = Accel::build(&scene_of(vec![mesh])).unwrap();
            for k in 1..64 {
                let s = k as f32 / 64.0;
                for target in [Vec3::new(s, s, 0.0), Vec3::new(s, 1.0 - s, 0.0), Vec3::new(0.5, 0.5, 0.0)] {
                    for from in [Vec3::new(0.3, -0.2, 1.0), Vec3::new(-3.0, 2.0, 0.01), Vec3::new(0.5, 0.5, -1.0)] {
                        let o = from * scale;
                        let d = (target * scale - o).normalize();
                        assert!(
                            accel.intersect(o, d, 0.0, f32::INFINITY).is_some(),
                            "scale {scale}: ray from {o} to {} leaked",
                            target * scale
                        );
                    }
                }
            }
        }
    }

    /// Rays leaving a hit point by the offset never re-hit their own surface, at any scale and
    /// at grazing angles.
    #[test]
    fn offset_origins_do_not_self_intersect() {
        for scale in [1e-3f32, 1.0, 1e4] {
            let centre = Vec3::new(3.0, -2.0, 5.0) * scale;
            let positions = [Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, -1.0, 0.0), Vec3::new(0.0, 1.2, 0.1)]
                .map(|p| p * scale + centre)
                .to_vec();
            let mesh = Mesh { name: "tri".into(), positions, triangles: vec![[0, 1, 2]], ..Mesh::default() };
            let accel = Accel::build(&scene_of(vec![mesh])).unwrap();
            let mut rng = crate::render::sampling::Pcg32::new(5, 5);
            for _ in 0..2000 {
                let target = centre + Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.7, 0.0) * scale;
                let o = target + Vec3::new(rng.next_f32() - 0.5, rng.next_f32() - 0.5, 1.0) * 3.0 * scale;
                let Some(hit) = accel.intersect(o, (target - o).normalize(), 0.0, f32::INFINITY) else { continue };
                // Leave on the same side (reflection), grazing included.
                let n = if hit.ng.dot(o - hit.position) > 0.0 { hit.ng } else { -hit.ng };
                let (t, _) = crate::render::sampling::frame(n);
                for dir in [crate::render::sampling::cosine_hemisphere(n, rng.next_2d()), (t + n * 1e-4).normalize()] {
                    let p = offset_origin(&hit, dir);
                    assert!(accel.intersect(p, dir, 0.0, f32::INFINITY).is_none(), "scale {scale}: self-hit");
                }
            }
        }
    }

    #[test]
    fn next_float_steps_one_ulp() {
        assert!(next_float_up(1.0) > 1.0 && next_float_up(1.0) - 1.0 == f32::EPSILON);
        assert!(next_float_up(0.0) > 0.0 && next_float_up(-0.0) > 0.0);
        assert!(next_float_down(0.0) < 0.0);
        assert_eq!(next_float_down(next_float_up(-3.5)), -3.5);
    }
}

//! Ray casting over every triangle of a [`Scene`]: an 8-wide BVH (BVH8) collapsed from the
//! binary BVH that `obvhs` builds, traversed here with eight-lane slab tests and four-triangle
//! leaf blocks; the per-triangle shading data in leaf order; closest-hit and occlusion queries;
//! and the offset that keeps a ray leaving a surface from hitting that surface again.
//!
//! The stage before is `scene` (world-space triangle meshes); the stage after is the
//! integrator. Everything here is f32 in world space and scene units.
//!
//! Why our own traversal over obvhs's build: obvhs traverses its compressed wide BVH (CWBVH,
//! quantised child boxes made for GPUs), whose node decoding costs more than it saves on a CPU.
//! Here a node keeps its eight children's boxes uncompressed in SoA, so one AVX slab test (or
//! two SSE ones on a CPU without AVX, with the same bits) tests all eight; children are visited
//! nearest first, shadow rays stop at the first hit, and a leaf's triangles are tested four at
//! a time. A BVH4 traversal of this kind measured 1.3× the camera paths/s of obvhs's own on the
//! Mitsuba corner and 1.6× fewer instructions per path on small OBJ fixtures; eight children a
//! node halve the depth of the tree and with it the dependent node loads of a ray, which
//! dominate on meshes whose tree outgrows the caches (measurements in `benches/render.rs` and
//! the README). The tree itself is obvhs's (PLOC, reinsertion, SAH leaf collapse), opened three
//! levels at a time: each BVH8 node takes the children of a BVH2 node and repeatedly replaces
//! the inner child of largest surface area by its two. (obvhs's slower presets, with spatial
//! splits and more reinsertion, cut traversal instructions by under 7 % on a 92k-triangle scan
//! for 3× the build time; larger leaves did not help either.)
//!
//! Where a path's time went before the last changes here (the bench's 3,676-triangle bunny,
//! callgrind and `perf` sampling, one core): traversal 52 % (3.2 nodes and 3.1 four-triangle
//! blocks a ray, ~300 instructions), the path loop itself 24 % (camera ray, NEE, splatting,
//! RNG), turning a traversal's answer into a [`Hit`] 12 %, BSDF sampling 9 %. On the 940k
//! tessellation the time is cache misses: the node and block loads of the traversal, and for
//! each hit the loads of its vertices and shading record (half of the hit's cost). So a hit now
//! takes its vertices from the leaf block just tested (in cache) and reads one 16-byte shading
//! record; every line of a pushed child is prefetched; and the integrator's per-[`Isa`] path
//! loop inlines the traversal ([`Accel::intersect_with`]) instead of calling a dispatcher per
//! ray. Together +8 % camera paths per CPU-second on the bunny, +16 % on the corner, +11 % on
//! the 940k bunny (pinned medians of five, load 27; the README has the Mitsuba comparison).
//!
//! The traversal, and the integrator's path loop through [`isa_dispatch!`], are compiled once per
//! instruction set ([`Isa`]: the SSE2 baseline, AVX, AVX2, AVX-512) and the widest the CPU runs is
//! chosen when the BVH is built (`SCENE2NERF_ISA` picks a narrower one). All give the same bits;
//! measured on the bench's bunny (pinned, load 27 on 2 cores, medians of six), AVX-512 gave 3 %
//! more camera paths per CPU-second than AVX and 7 % more than the baseline, within the noise on
//! the 16-triangle corner; under valgrind (no AVX-512) AVX2 ran 1 % fewer instructions than AVX.
//!
//! Robustness:
//! - Degenerate triangles (non-finite vertices, zero area, or so thin that their normal is
//!   numerically meaningless) are skipped and counted; the count goes into the log.
//! - The triangle test is Möller–Trumbore with barycentric coordinates accepted within
//!   [`EDGE_TOLERANCE`] outside the triangle, so that a ray through a shared edge or vertex
//!   hits one of the triangles instead of slipping between them (f32 rounding of u and v is
//!   ~1e-7; the tolerance is ten times that, enlarging each triangle by a negligible rim). The
//!   four-lane test does exactly the scalar test's operations in the same order (no fused
//!   multiply-add), so both give the same bits; the scalar one is the brute-force reference.
//! - The slab test is conservative: the far distance is scaled by 1 + 2γ₃ (T. Ize, "Robust BVH
//!   Ray Traversal", JCGT 2013), so rounding never culls a box a ray touches (flat boxes of
//!   planar meshes included), and a slab the ray lies in exactly (0·∞ = NaN) constrains nothing.
//! - Hit points are interpolated from the vertices (more accurate than o + t·d) and pushed off
//!   the surface by an error bound proportional to the vertex magnitudes, as pbrt-v4 does
//!   (Pharr et al., "Physically Based Rendering", 4th ed., §6.8.6), at least a few ULPs of the
//!   point's magnitude (never a subnormal coordinate; see [`offset_origin`]), then rounded
//!   away from the surface by one ULP; so offsets scale with the scene (1e-3 or 1e4 alike).

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use anyhow::{ensure, Result};
use glam::{Vec2, Vec3, Vec3A};
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::bvh2::Bvh2;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;

use lanes::F4;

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
    /// Möller–Trumbore: (t, u, v) of the hit inside (tmin, tmax), or None. The scalar
    /// reference that [`Tri4::intersect`] is tested against, bit for bit.
    #[cfg(test)]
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

/// What the integrator needs about a triangle once it is hit, one per leaf-block lane (see
/// [`Found::slot`]): 16 bytes, so that a hit reads one cache line of it (the vertices come from
/// the leaf block the traversal has just tested, which is in cache). On meshes larger than the
/// caches that line is a miss per hit; the 88-byte record this replaced, with the attributes
/// inline and the vertices in another array, made two or three.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
struct ShadeTri {
    /// Unit geometric normal from the winding: (v1 − v0) × (v2 − v0).
    ng: Vec3,
    /// Index into [`Accel::attributes`] (its material, and its shading normals and texture
    /// coordinates when the mesh has them).
    attributes: u32,
}

impl ShadeTri {
    /// The record of a padding lane, which no ray hits (its edges are zero).
    const PADDING: ShadeTri = ShadeTri { ng: Vec3::ZERO, attributes: 0 };
}

/// A triangle's material and per-vertex shading attributes. Triangles without per-vertex
/// attributes share one record per material.
#[derive(Clone, Copy, Debug)]
struct ShadeAttributes {
    material: u32,
    /// Per-vertex shading normals, when the mesh has them.
    normals: Option<[Vec3; 3]>,
    uvs: Option<[Vec2; 3]>,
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
    bvh: Option<Bvh8>,
    /// Triangles in leaf order (the order of [`Tri4`] lanes, padding lanes left out).
    tris: Vec<RtTri>,
    /// One record per leaf-block lane, indexed by [`Found::slot`].
    shade: Vec<ShadeTri>,
    /// The attributes [`ShadeTri::attributes`] indexes.
    attributes: Vec<ShadeAttributes>,
    pub stats: AccelStats,
    /// The bounds of all usable triangles (min, max), or None for an empty scene.
    pub bounds: Option<(Vec3, Vec3)>,
    /// The instruction set of the traversal, which the integrator's path loop uses too.
    isa: Isa,
}

impl Accel {
    /// Builds the BVH over every non-degenerate triangle of every mesh. Errors name the mesh
    /// and triangle when an index is out of range or an attribute array has the wrong length.
    pub fn build(scene: &Scene) -> Result<Accel> {
        let isa = Isa::detect()?;
        let started = Instant::now();
        let mut tris = Vec::new();
        let mut shade = Vec::new();
        let mut attributes = Vec::new();
        // The shared attribute record of each material's triangles without vertex attributes.
        let mut plain = vec![None; scene.materials.len()];
        let mut bvh_tris = Vec::new();
        let mut degenerate = 0usize;
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for mesh in &scene.meshes {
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
                let uvs = mesh.uvs.as_ref().map(|uv| tri.map(|i| uv[i as usize]));
                let record = ShadeAttributes { material: mesh.material as u32, normals, uvs };
                let shared = normals.is_none() && uvs.is_none();
                let index = match plain[mesh.material] {
                    Some(index) if shared => index,
                    _ => {
                        ensure!(
                            attributes.len() < u32::MAX as usize,
                            "{}: mesh {:?}: more than 2^32 triangles with normals or texture coordinates",
                            scene.source.display(),
                            mesh.name
                        );
                        attributes.push(record);
                        let index = attributes.len() as u32 - 1;
                        if shared {
                            plain[mesh.material] = Some(index);
                        }
                        index
                    }
                };
                shade.push(ShadeTri { ng, attributes: index });
            }
        }
        let triangles = tris.len();
        let (bvh, tris, shade) = if tris.is_empty() {
            (None, tris, shade)
        } else {
            // Leaves of up to four triangles: one four-lane block each.
            let params = BvhBuildParams { max_prims_per_leaf: 4, ..BvhBuildParams::medium_build() };
            let bvh2 = build_bvh2_from_tris(&bvh_tris, params, &mut Duration::default());
            let (bvh, slots) = Bvh8::from_bvh2(&bvh2, &tris, isa);
            // The shading records by slot, so that a hit's slot indexes them directly, and the
            // triangles in the same order.
            let shade =
                slots.iter().map(|&i| if i == PADDING { ShadeTri::PADDING } else { shade[i as usize] }).collect();
            let tris = slots.iter().filter(|&&i| i != PADDING).map(|&i| tris[i as usize]).collect();
            (Some(bvh), tris, shade)
        };
        Ok(Accel {
            bvh,
            tris,
            shade,
            attributes,
            stats: AccelStats {
                triangles,
                degenerate_skipped: degenerate,
                build_seconds: started.elapsed().as_secs_f64(),
            },
            bounds: (triangles > 0).then_some((lo, hi)),
            isa,
        })
    }

    /// The closest hit along `origin + t·dir`, t in (tmin, tmax); `dir` need not be unit
    /// (t is then in units of |dir|).
    #[inline]
    pub fn intersect(&self, origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        let found = bvh.traverse::<false>(origin.into(), dir.into(), tmin, tmax)?;
        Some(self.hit(bvh, found))
    }

    /// [`Accel::intersect`] with the traversal of slab test `S` inlined, for callers compiled
    /// once per [`Isa`] (the integrator's path loop) that know theirs: no dispatch and no call
    /// per ray. `S` must be the one [`isa_dispatch!`] gives that caller's copy.
    #[inline(always)]
    pub(crate) fn intersect_with<S: Slab>(&self, origin: Vec3, dir: Vec3, tmin: f32, tmax: f32) -> Option<Hit> {
        let bvh = self.bvh.as_ref()?;
        let found = bvh.traverse_on::<false, S>(origin.into(), dir.into(), tmin, tmax)?;
        Some(self.hit(bvh, found))
    }

    /// [`Accel::unoccluded`] with the traversal of slab test `S` inlined (see
    /// [`Accel::intersect_with`]).
    #[inline(always)]
    pub(crate) fn unoccluded_with<S: Slab>(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        match self.bvh.as_ref() {
            Some(bvh) => bvh.traverse_on::<true, S>(origin.into(), dir.into(), 0.0, tmax).is_none(),
            None => true,
        }
    }

    /// The surface point of a traversal's hit.
    #[inline(always)]
    fn hit(&self, bvh: &Bvh8, found: Found) -> Hit {
        let sh = &self.shade[found.slot as usize];
        let attributes = &self.attributes[sh.attributes as usize];
        let (u, v) = (found.u.clamp(0.0, 1.0), found.v.clamp(0.0, 1.0));
        let (u, v) = if u + v > 1.0 { (u / (u + v), v / (u + v)) } else { (u, v) };
        let w = 1.0 - u - v;
        // The vertices from the block the hit came from (the same floats as `tris`, in cache).
        let [v0, e1, e2] = bvh.blocks[found.slot as usize / LANES].triangle(found.slot as usize % LANES);
        let (v1, v2) = (v0 + e1, v0 + e2);
        let position = v0 * w + v1 * u + v2 * v;
        // pbrt-v4's bound for a barycentric interpolation: γ7·Σ|b_i·p_i|, projected on the normal.
        let abs_sum = (v0 * w).abs() + (v1 * u).abs() + (v2 * v).abs();
        let error = 7.0 * f32::EPSILON * 0.5 / (1.0 - 7.0 * f32::EPSILON * 0.5) * abs_sum.dot(sh.ng.abs());
        let ns = match &attributes.normals {
            Some(ns) => {
                let n = (ns[0] * w + ns[1] * u + ns[2] * v).normalize_or_zero();
                let n = if n == Vec3::ZERO { sh.ng } else { n };
                // Keep the shading normal on the geometric normal's side: the winding decides
                // which side is the front, as Mitsuba's one-sided BSDFs see it.
                if n.dot(sh.ng) < 0.0 {
                    -n
                } else {
                    n
                }
            }
            None => sh.ng,
        };
        let uv = match &attributes.uvs {
            Some(t) => t[0] * w + t[1] * u + t[2] * v,
            None => Vec2::new(u, v),
        };
        Hit { t: found.t, position, ng: sh.ng, ns, uv, material: attributes.material, error }
    }

    /// True when nothing blocks the segment `origin + t·dir`, t in (0, tmax).
    #[inline]
    pub fn unoccluded(&self, origin: Vec3, dir: Vec3, tmax: f32) -> bool {
        match self.bvh.as_ref() {
            Some(bvh) => bvh.traverse::<true>(origin.into(), dir.into(), 0.0, tmax).is_none(),
            None => true,
        }
    }

    /// The instruction set traversals (and the path loop over them) are compiled for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Makes traversals use `isa`, one of [`Isa::available`] (tests compare them bit for bit).
    #[cfg(test)]
    pub(crate) fn set_isa(&mut self, isa: Isa) {
        assert!(Isa::available().contains(&isa), "{isa:?} is not available on this CPU");
        self.isa = isa;
        if let Some(bvh) = &mut self.bvh {
            bvh.isa = isa;
        }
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
/// geometric normal, to the side `dir` goes, by twice its error bound but at least
/// [`MIN_OFFSET_ULPS`] ULPs of its largest coordinate, then one ULP further away in each
/// coordinate (pbrt-v4's `OffsetRayOrigin`), so the new ray cannot hit the same surface.
///
/// Why the floor: on an axis-aligned plane through 0 (the floors and walls of synthetic scenes)
/// interpolation is exact, the bound is 0, and pbrt's rule alone would leave that coordinate
/// at ±1.4e-45, a subnormal; every slab and triangle test of the next ray then computes with
/// subnormals, which x86 handles in microcode at ~100× the cost (it was most of a render's
/// time on the fixture corner). A few ULPs of the point's magnitude is still far below any
/// geometry a scene can resolve in f32.
#[inline]
pub fn offset_origin(hit: &Hit, dir: Vec3) -> Vec3 {
    let n = if hit.ng.dot(dir) < 0.0 { -hit.ng } else { hit.ng };
    // Twice the bound keeps a margin for the rounding of the next ray's own intersection
    // arithmetic.
    let floor = MIN_OFFSET_ULPS * f32::EPSILON * hit.position.abs().max_element();
    let mut p = hit.position + n * (2.0 * hit.error).max(floor);
    for i in 0..3 {
        if n[i] > 0.0 {
            p[i] = next_float_up(p[i]);
        } else if n[i] < 0.0 {
            p[i] = next_float_down(p[i]);
        }
    }
    p
}

/// The least offset of [`offset_origin`], in ULPs (units of f32::EPSILON·|p|∞) of the hit point.
pub const MIN_OFFSET_ULPS: f32 = 4.0;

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

/// Children of a BVH node.
const WIDTH: usize = 8;

/// Triangles of a leaf block (the lanes of one SSE triangle test).
const LANES: usize = 4;

/// The slot entry of a padding lane in [`Bvh8::from_bvh2`]'s slot list.
const PADDING: u32 = u32::MAX;

/// A child reference with this bit set is a leaf: bits 27..31 hold its block count − 1 and
/// bits 0..27 its first block; otherwise the reference is a node index.
const LEAF: u32 = 1 << 31;
const LEAF_COUNT_SHIFT: u32 = 27;
const LEAF_FIRST_MASK: u32 = (1 << LEAF_COUNT_SHIFT) - 1;
/// The most blocks one leaf reference can hold (its count − 1 has 4 bits).
const MAX_LEAF_BLOCKS: usize = 16;

/// Traversal stack entries kept on the machine stack; a deeper tree gets a heap stack.
const STACK: usize = 96;

/// γ₃ of Higham's error analysis (pbrt's `gamma(3)`) for f32.
const GAMMA3: f32 = 3.0 * f32::EPSILON * 0.5 / (1.0 - 3.0 * f32::EPSILON * 0.5);

/// Ize's factor: far slab distances scaled by it make the f32 slab test conservative.
const FAR_SCALE: f32 = 1.0 + 2.0 * GAMMA3;

/// A BVH8 node: its eight children's boxes as SoA lanes, and their references. An absent
/// child has an empty box (lower +∞, upper −∞) that every ray misses. Aligned to 128 bytes so
/// that a node's 224 bytes are two of the 128-byte line pairs the hardware fetches together.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(128))]
pub(crate) struct Node8 {
    /// [lower x, upper x, lower y, upper y, lower z, upper z], one lane per child, as two halves
    /// of four (one SSE register each, or together one AVX register).
    bounds: [[[f32; 4]; 2]; 6],
    child: [u32; WIDTH],
}

/// Four triangles of a leaf as SoA lanes (vertex, edges). Padding lanes have zero edges
/// (determinant 0), which the test rejects. 144 bytes at 16-byte alignment always span three
/// cache lines. A lane's triangle is known by its slot, 4·block + lane ([`Found::slot`]).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(16))]
struct Tri4 {
    v0: [[f32; LANES]; 3],
    e1: [[f32; LANES]; 3],
    e2: [[f32; LANES]; 3],
}

/// A ray prepared for the lane tests: origin, direction and 1/direction (splatted for the
/// four-lane tests, scalar for the eight-lane AVX slab test), and per axis which bound is met
/// first (the lower one unless the direction is negative).
pub(crate) struct Ray4 {
    o: [F4; 3],
    d: [F4; 3],
    inv: [F4; 3],
    o_scalar: [f32; 3],
    inv_scalar: [f32; 3],
    near: [usize; 3],
    far: [usize; 3],
}

impl Ray4 {
    #[inline(always)]
    fn new(o: Vec3A, d: Vec3A) -> Ray4 {
        let inv = Vec3A::ONE / d;
        // The sign of 1/d is the sign of d, −0 included (1/−0 = −∞), so a ray with d = −0
        // meets the upper bound "first" and the slab arithmetic stays consistent. Taken from d,
        // not 1/d, so that the first node's loads need not wait for the division. (Written out
        // rather than with `array::map`, which the optimiser does not always see through.)
        let near =
            [d.x.is_sign_negative() as usize, 2 + d.y.is_sign_negative() as usize, 4 + d.z.is_sign_negative() as usize];
        Ray4 {
            o: [F4::splat(o.x), F4::splat(o.y), F4::splat(o.z)],
            d: [F4::splat(d.x), F4::splat(d.y), F4::splat(d.z)],
            inv: [F4::splat(inv.x), F4::splat(inv.y), F4::splat(inv.z)],
            o_scalar: o.to_array(),
            inv_scalar: inv.to_array(),
            near,
            far: [near[0] ^ 1, near[1] ^ 1, near[2] ^ 1],
        }
    }
}

/// The closest (or, for occlusion, any) hit of a traversal: the triangle's slot and the
/// Möller–Trumbore (t, u, v).
#[derive(Clone, Copy, Debug)]
struct Found {
    /// 4·(leaf block index) + lane: the triangle's place among the blocks' lanes (padding lanes
    /// included), which indexes the shading records.
    slot: u32,
    t: f32,
    u: f32,
    v: f32,
}

impl Node8 {
    const EMPTY: Node8 = Node8 {
        bounds: [
            [[f32::INFINITY; 4]; 2],
            [[f32::NEG_INFINITY; 4]; 2],
            [[f32::INFINITY; 4]; 2],
            [[f32::NEG_INFINITY; 4]; 2],
            [[f32::INFINITY; 4]; 2],
            [[f32::NEG_INFINITY; 4]; 2],
        ],
        child: [u32::MAX; WIDTH],
    };
}

/// The slab test of a node's eight children against (tmin, tmax): the mask of boxes the ray
/// enters (bit i for child i) and the distance at which it enters each. Two implementations
/// with the same operations in the same order, so the same bits: SSE on two halves (every
/// x86-64 CPU; the arrays elsewhere), and AVX on all eight at once where the CPU has it.
pub(crate) trait Slab {
    fn slab(node: &Node8, r: &Ray4, tmin: f32, tmax: f32) -> (u32, [f32; WIDTH]);
}

/// [`Slab`] on four lanes at a time.
pub(crate) struct SlabHalves;

impl Slab for SlabHalves {
    #[inline(always)]
    fn slab(node: &Node8, r: &Ray4, tmin: f32, tmax: f32) -> (u32, [f32; WIDTH]) {
        let mut mask = 0;
        let mut out = [0.0; WIDTH];
        for half in 0..2 {
            let mut tnear = F4::splat(tmin);
            let mut tfar = F4::splat(f32::INFINITY);
            for a in 0..3 {
                let t0 = (F4::load(&node.bounds[r.near[a]][half]) - r.o[a]) * r.inv[a];
                let t1 = (F4::load(&node.bounds[r.far[a]][half]) - r.o[a]) * r.inv[a];
                // A NaN (the ray lies exactly in a slab plane: 0·∞) leaves the accumulator.
                tnear = t0.max_or(tnear);
                tfar = t1.min_or(tfar);
            }
            let tfar = (tfar * F4::splat(FAR_SCALE)).min_or(F4::splat(tmax));
            mask |= tnear.le(tfar) << (4 * half);
            out[4 * half..4 * half + 4].copy_from_slice(&tnear.to_array());
        }
        (mask, out)
    }
}

/// [`Slab`] on eight AVX lanes. Only reached through the copies of [`Bvh8::traverse`] compiled
/// with AVX or wider (see [`Isa`]), which run only where the CPU has it; inlined there, these
/// intrinsics are AVX code.
#[cfg(target_arch = "x86_64")]
pub(crate) struct SlabAvx;

#[cfg(target_arch = "x86_64")]
impl Slab for SlabAvx {
    #[inline(always)]
    fn slab(node: &Node8, r: &Ray4, tmin: f32, tmax: f32) -> (u32, [f32; WIDTH]) {
        use std::arch::x86_64::*;
        // SAFETY: this runs inside the AVX-or-wider copies of `Bvh8::traverse` only, on a CPU
        // found to have AVX; the loads read the 8 f32 of one bounds row (two adjacent [f32; 4]) unaligned,
        // and the store writes the 8 f32 of `out`.
        unsafe {
            let mut tnear = _mm256_set1_ps(tmin);
            let mut tfar = _mm256_set1_ps(f32::INFINITY);
            for a in 0..3 {
                let o = _mm256_set1_ps(r.o_scalar[a]);
                let inv = _mm256_set1_ps(r.inv_scalar[a]);
                let lo = _mm256_loadu_ps(node.bounds[r.near[a]].as_ptr().cast());
                let hi = _mm256_loadu_ps(node.bounds[r.far[a]].as_ptr().cast());
                let t0 = _mm256_mul_ps(_mm256_sub_ps(lo, o), inv);
                let t1 = _mm256_mul_ps(_mm256_sub_ps(hi, o), inv);
                // max/min return their second operand when either is NaN, as SSE's do.
                tnear = _mm256_max_ps(t0, tnear);
                tfar = _mm256_min_ps(t1, tfar);
            }
            let tfar = _mm256_min_ps(_mm256_mul_ps(tfar, _mm256_set1_ps(FAR_SCALE)), _mm256_set1_ps(tmax));
            // Ordered ≤ (false on NaN), as SSE's cmpleps.
            let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(tnear, tfar)) as u32;
            let mut out = [0.0f32; WIDTH];
            _mm256_storeu_ps(out.as_mut_ptr(), tnear);
            (mask, out)
        }
    }
}

impl Tri4 {
    /// The vertex and the two edges of the triangle in `lane`.
    #[inline(always)]
    fn triangle(&self, lane: usize) -> [Vec3; 3] {
        let at = |a: &[[f32; LANES]; 3]| Vec3::new(a[0][lane], a[1][lane], a[2][lane]);
        [at(&self.v0), at(&self.e1), at(&self.e2)]
    }

    /// Möller–Trumbore on four triangles, the scalar [`RtTri::intersect`]'s operations lane by
    /// lane: the lane of the closest hit in (tmin, tmax) (the first of equals) and its (t, u, v).
    #[inline(always)]
    fn intersect(&self, r: &Ray4, tmin: F4, tmax: f32) -> Option<(usize, f32, f32, f32)> {
        let (e1x, e1y, e1z) = (F4::load(&self.e1[0]), F4::load(&self.e1[1]), F4::load(&self.e1[2]));
        let (e2x, e2y, e2z) = (F4::load(&self.e2[0]), F4::load(&self.e2[1]), F4::load(&self.e2[2]));
        let [dx, dy, dz] = r.d;
        // p = d × e2, det = e1·p.
        let px = dy * e2z - dz * e2y;
        let py = dz * e2x - dx * e2z;
        let pz = dx * e2y - dy * e2x;
        let det = e1x * px + e1y * py + e1z * pz;
        let inv = F4::splat(1.0) / det;
        let sx = r.o[0] - F4::load(&self.v0[0]);
        let sy = r.o[1] - F4::load(&self.v0[1]);
        let sz = r.o[2] - F4::load(&self.v0[2]);
        let u = (sx * px + sy * py + sz * pz) * inv;
        // q = s × e1.
        let qx = sy * e1z - sz * e1y;
        let qy = sz * e1x - sx * e1z;
        let qz = sx * e1y - sy * e1x;
        let v = (dx * qx + dy * qy + dz * qz) * inv;
        let t = (e2x * qx + e2y * qy + e2z * qz) * inv;
        let abs_det = det.abs();
        let lo = F4::splat(-EDGE_TOLERANCE);
        let hi = F4::splat(1.0 + EDGE_TOLERANCE);
        // The scalar test's conditions, NaN behaviour included: det ≠ 0 and finite; u in
        // [−tol, 1 + tol]; not v < −tol; not u + v > 1 + tol; t in (tmin, tmax).
        let mut mask = abs_det.gt(F4::splat(0.0))
            & abs_det.lt(F4::splat(f32::INFINITY))
            & u.ge(lo)
            & u.le(hi)
            & v.not_lt(lo)
            & (u + v).not_gt(hi)
            & t.gt(tmin)
            & t.lt(F4::splat(tmax));
        if mask == 0 {
            return None;
        }
        let t = t.to_array();
        let mut best = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        while mask != 0 {
            let lane = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            if t[lane] < t[best] {
                best = lane;
            }
        }
        Some((best, t[best], u.to_array()[best], v.to_array()[best]))
    }
}

/// The BVH8: nodes (the root first when it is a node), leaf blocks, and the root reference.
struct Bvh8 {
    nodes: Vec<Node8>,
    blocks: Vec<Tri4>,
    root: u32,
    /// The most stack entries a traversal can need (pushes along the worst root-to-leaf path).
    stack_need: usize,
    /// The instruction set traversals are compiled for (at most what the CPU has).
    isa: Isa,
}

/// A traversal stack entry: a child reference and the distance at which the ray enters it.
type Entry = (u32, f32);

/// The instruction sets the hot loops (this traversal, the integrator's path loop) are compiled
/// for, chosen once from what the CPU has. Every variant does the same IEEE operations in the
/// same order, so all give the same bits: Rust never contracts a·b + c into a fused
/// multiply-add, whatever the target features, and the lane tests are written operation by
/// operation. The wider sets only encode the same work better: the eight-lane slab test (AVX),
/// three-operand instructions without register copies, `tzcnt` for the child masks (AVX2 with
/// BMI), and 32 vector registers instead of 16 (AVX-512VL), so that the ray's splatted lanes
/// stay in registers across the triangle tests instead of being spilled and reloaded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// SSE2, the x86-64 baseline (and plain arrays on other architectures).
    Baseline,
    /// AVX: the slab test on eight lanes at once.
    Avx,
    /// AVX2 with BMI1/BMI2, LZCNT and POPCNT (x86-64-v3 without relying on FMA).
    Avx2,
    /// AVX-512 F, VL, BW, DQ and CD on top of AVX2 (x86-64-v4).
    Avx512,
}

/// The environment variable that picks a narrower [`Isa`] than the CPU's widest (to compare
/// them; results are the same bits with any): `baseline`, `avx`, `avx2` or `avx512`.
pub const ISA_VARIABLE: &str = "SCENE2NERF_ISA";

impl Isa {
    /// The widest set this CPU runs, or the one [`ISA_VARIABLE`] names; an error when it names
    /// none or one this CPU lacks.
    pub fn detect() -> Result<Isa> {
        let available = Isa::available();
        let Some(asked) = std::env::var_os(ISA_VARIABLE) else {
            return Ok(*available.last().expect("the baseline is always available"));
        };
        let names: Vec<&str> = available.iter().map(|i| i.name()).collect();
        let found = available.iter().copied().find(|i| asked.to_str() == Some(i.name()));
        found.ok_or_else(|| {
            anyhow::anyhow!(
                "{ISA_VARIABLE}={}: expected one of the instruction sets this CPU runs: {}",
                asked.to_string_lossy(),
                names.join(", ")
            )
        })
    }

    /// The name [`ISA_VARIABLE`] takes.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx => "avx",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Every set this CPU runs, narrowest first (the baseline always).
    pub fn available() -> Vec<Isa> {
        let mut out = vec![Isa::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx") {
                out.push(Isa::Avx);
                if has!("avx2") && has!("bmi1") && has!("bmi2") && has!("lzcnt") && has!("popcnt") {
                    out.push(Isa::Avx2);
                    let avx512 = has!("avx512f") && has!("avx512vl") && has!("avx512bw") && has!("avx512dq");
                    if avx512 && has!("avx512cd") && has!("fma") {
                        out.push(Isa::Avx512);
                    }
                }
            }
        }
        out
    }
}

/// Defines, for one `#[inline(always)]` method `$on`, a copy per [`Isa`] compiled with its
/// target features and a dispatcher calling the copy `isa` names. With `slab: BASE, WIDE`, `$on`
/// takes the slab test as its last type parameter: BASE in the baseline copy, WIDE (AVX) in the
/// others. The dispatcher is safe because an `Isa` is only ever one that [`Isa::available`]
/// reported for this CPU.
macro_rules! isa_dispatch {
    (
        $(#[$doc:meta])*
        $vis:vis fn $name:ident<$($g:ident: $gt:ty),*>(&self $(, $arg:ident: $ty:ty)*) -> $ret:ty = $on:ident;
        isa: $isa:ident;
        variants: $avx:ident, $avx2:ident, $avx512:ident;
        $(slab: $base:ty, $wide:ty;)?
    ) => {
        $(#[$doc])*
        #[inline]
        $vis fn $name<$(const $g: $gt),*>(&self $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                // SAFETY: the `Isa` is one `Isa::available` found on this CPU (see the macro).
                match self.$isa {
                    Isa::Avx512 => return unsafe { self.$avx512::<$($g),*>($($arg),*) },
                    Isa::Avx2 => return unsafe { self.$avx2::<$($g),*>($($arg),*) },
                    Isa::Avx => return unsafe { self.$avx::<$($g),*>($($arg),*) },
                    Isa::Baseline => {}
                }
            }
            self.$on::<$($g,)* $($base)?>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx")]
        fn $avx<$(const $g: $gt),*>(&self $(, $arg: $ty)*) -> $ret {
            self.$on::<$($g,)* $($wide)?>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx,avx2,bmi1,bmi2,lzcnt,popcnt")]
        fn $avx2<$(const $g: $gt),*>(&self $(, $arg: $ty)*) -> $ret {
            self.$on::<$($g,)* $($wide)?>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx,avx2,bmi1,bmi2,lzcnt,popcnt,fma")]
        #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx512cd")]
        fn $avx512<$(const $g: $gt),*>(&self $(, $arg: $ty)*) -> $ret {
            self.$on::<$($g,)* $($wide)?>($($arg),*)
        }
    };
}
pub(crate) use isa_dispatch;

impl Bvh8 {
    /// Collapses `bvh2` (over `tris`, in input order) into a BVH8; also returns the triangle of
    /// each slot ([`Found::slot`]): its input index, or [`PADDING`] for a padding lane.
    fn from_bvh2(bvh2: &Bvh2, tris: &[RtTri], isa: Isa) -> (Bvh8, Vec<u32>) {
        let mut builder = Builder { bvh2, tris, nodes: Vec::new(), blocks: Vec::new(), order: Vec::new() };
        let (root, stack_need) = builder.node(0);
        let bvh = Bvh8 { nodes: builder.nodes, blocks: builder.blocks, root, stack_need, isa };
        (bvh, builder.order)
    }

    isa_dispatch! {
        /// The closest hit in (tmin, tmax), or with `ANY` the first hit found (occlusion), by
        /// the traversal compiled for this BVH's [`Isa`].
        fn traverse<ANY: bool>(&self, o: Vec3A, d: Vec3A, tmin: f32, tmax: f32) -> Option<Found> = traverse_on;
        isa: isa;
        variants: traverse_avx, traverse_avx2, traverse_avx512;
        slab: SlabHalves, SlabAvx;
    }

    /// The traversal with slab test `S`, on the machine stack or, for a deeper tree, the heap.
    #[inline(always)]
    fn traverse_on<const ANY: bool, S: Slab>(&self, o: Vec3A, d: Vec3A, tmin: f32, tmax: f32) -> Option<Found> {
        if self.stack_need <= STACK {
            let mut stack = [const { MaybeUninit::<Entry>::uninit() }; STACK];
            self.traverse_with::<ANY, S>(&mut stack, o, d, tmin, tmax)
        } else {
            let mut stack = vec![MaybeUninit::<Entry>::uninit(); self.stack_need];
            self.traverse_with::<ANY, S>(&mut stack, o, d, tmin, tmax)
        }
    }

    /// Asks the CPU to start loading the node or first leaf block that `child` refers to: a
    /// pushed child is visited later (unless the ray's hit culls it), by which time its lines
    /// can have arrived, instead of one dependent cache miss after another on trees larger
    /// than the caches. Every line of it: a node's four (its child references are in the
    /// last), a block's three; not every CPU fetches a line's 128-byte neighbour by itself.
    #[inline(always)]
    fn prefetch(&self, child: u32) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            // SAFETY (both arms): a prefetch is a hint that never faults, whatever the address.
            if child & LEAF == 0 {
                let p: *const i8 = self.nodes.as_ptr().wrapping_add(child as usize).cast();
                unsafe {
                    _mm_prefetch::<_MM_HINT_T0>(p);
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64));
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(128));
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(192));
                }
            } else {
                let p: *const i8 = self.blocks.as_ptr().wrapping_add((child & LEAF_FIRST_MASK) as usize).cast();
                unsafe {
                    _mm_prefetch::<_MM_HINT_T0>(p);
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64));
                    _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(128));
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = child;
    }

    /// [`Bvh8::traverse`] with a stack of at least `stack_need` entries.
    #[inline(always)]
    fn traverse_with<const ANY: bool, S: Slab>(
        &self,
        stack: &mut [MaybeUninit<Entry>],
        o: Vec3A,
        d: Vec3A,
        tmin: f32,
        mut tmax: f32,
    ) -> Option<Found> {
        debug_assert!(stack.len() >= self.stack_need);
        let r = Ray4::new(o, d);
        let tmin4 = F4::splat(tmin);
        let mut best = None;
        let mut sp = 0usize;
        let mut cur = self.root;
        loop {
            if cur & LEAF == 0 {
                let node = &self.nodes[cur as usize];
                let (mut mask, tnear) = S::slab(node, &r, tmin, tmax);
                if mask != 0 {
                    let first = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    if mask == 0 {
                        cur = node.child[first];
                        continue;
                    }
                    if ANY {
                        // Any hit ends an occlusion query: order does not matter.
                        while mask != 0 {
                            let i = mask.trailing_zeros() as usize;
                            mask &= mask - 1;
                            self.prefetch(node.child[i]);
                            stack[sp].write((node.child[i], tnear[i]));
                            sp += 1;
                        }
                        cur = node.child[first];
                        continue;
                    }
                    // Nearest child first; the others are pushed farthest first.
                    let mut hit: [Entry; WIDTH] = [(node.child[first], tnear[first]); WIDTH];
                    let mut n = 1;
                    while mask != 0 {
                        let i = mask.trailing_zeros() as usize;
                        mask &= mask - 1;
                        let entry = (node.child[i], tnear[i]);
                        let mut j = n;
                        while j > 0 && hit[j - 1].1 > entry.1 {
                            hit[j] = hit[j - 1];
                            j -= 1;
                        }
                        hit[j] = entry;
                        n += 1;
                    }
                    for &entry in hit[1..n].iter().rev() {
                        self.prefetch(entry.0);
                        stack[sp].write(entry);
                        sp += 1;
                    }
                    cur = hit[0].0;
                    continue;
                }
            } else {
                let first = (cur & LEAF_FIRST_MASK) as usize;
                let count = ((cur & !LEAF) >> LEAF_COUNT_SHIFT) as usize + 1;
                for (k, block) in self.blocks[first..first + count].iter().enumerate() {
                    if let Some((lane, t, u, v)) = block.intersect(&r, tmin4, tmax) {
                        let found = Found { slot: ((first + k) * LANES + lane) as u32, t, u, v };
                        if ANY {
                            return Some(found);
                        }
                        tmax = t;
                        best = Some(found);
                    }
                }
            }
            // The next entry the ray still reaches before its current tmax.
            loop {
                if sp == 0 {
                    return best;
                }
                sp -= 1;
                // SAFETY: entries below `sp` were all written by the pushes above (`sp` only
                // grows by writing one), and `sp` never exceeds `stack.len()` (index checked).
                let (child, tnear) = unsafe { stack[sp].assume_init() };
                if tnear <= tmax {
                    cur = child;
                    break;
                }
            }
        }
    }
}

/// Collapses an obvhs BVH2 into a [`Bvh8`], depth first (a node's first child follows it).
struct Builder<'a> {
    bvh2: &'a Bvh2,
    tris: &'a [RtTri],
    nodes: Vec<Node8>,
    blocks: Vec<Tri4>,
    /// The input index of the triangle in each slot so far ([`PADDING`] in padding lanes).
    order: Vec<u32>,
}

impl Builder<'_> {
    /// The reference of BVH2 node `index` as a BVH8 child, and the stack its subtree needs.
    fn node(&mut self, index: usize) -> (u32, usize) {
        let bvh2 = self.bvh2;
        let node = &bvh2.nodes[index];
        if node.is_leaf() {
            let first = node.first_index as usize;
            let prims = &bvh2.primitive_indices[first..first + node.prim_count as usize];
            return self.leaf(prims);
        }
        // Open the inner child of largest surface area until there are eight children: the
        // SAH's choice, which keeps the boxes a ray is likely to enter in one node.
        let mut children = vec![node.first_index as usize, node.first_index as usize + 1];
        while children.len() < WIDTH {
            let widest = children
                .iter()
                .enumerate()
                .filter(|(_, &c)| !bvh2.nodes[c].is_leaf())
                .max_by(|a, b| bvh2.nodes[*a.1].aabb.half_area().total_cmp(&bvh2.nodes[*b.1].aabb.half_area()))
                .map(|(i, _)| i);
            let Some(i) = widest else { break };
            let c = bvh2.nodes[children[i]].first_index as usize;
            children.splice(i..=i, [c, c + 1]);
        }
        let boxes: Vec<(Vec3, Vec3)> =
            children.iter().map(|&c| (bvh2.nodes[c].aabb.min.into(), bvh2.nodes[c].aabb.max.into())).collect();
        self.inner(|b, i| b.node(children[i]), &boxes)
    }

    /// A node of `boxes.len()` ≤ 8 children with these boxes, whose references `child` builds.
    fn inner(
        &mut self,
        mut child: impl FnMut(&mut Self, usize) -> (u32, usize),
        boxes: &[(Vec3, Vec3)],
    ) -> (u32, usize) {
        debug_assert!((1..=WIDTH).contains(&boxes.len()));
        let slot = self.nodes.len();
        self.nodes.push(Node8::EMPTY);
        let mut out = Node8::EMPTY;
        let mut deepest = 0;
        for (i, &(lo, hi)) in boxes.iter().enumerate() {
            let (reference, need) = child(self, i);
            for a in 0..3 {
                out.bounds[2 * a][i / 4][i % 4] = lo[a];
                out.bounds[2 * a + 1][i / 4][i % 4] = hi[a];
            }
            out.child[i] = reference;
            deepest = deepest.max(need);
        }
        self.nodes[slot] = out;
        (slot as u32, boxes.len() - 1 + deepest)
    }

    /// A leaf over `prims` (input indices): blocks of four, or a node of smaller leaves when
    /// there are more than one reference holds.
    fn leaf(&mut self, prims: &[u32]) -> (u32, usize) {
        if prims.len() > MAX_LEAF_BLOCKS * LANES {
            let chunk = prims.len().div_ceil(WIDTH);
            let parts: Vec<&[u32]> = prims.chunks(chunk).collect();
            let boxes: Vec<(Vec3, Vec3)> = parts.iter().map(|p| self.bounds_of(p)).collect();
            return self.inner(|b, i| b.leaf(parts[i]), &boxes);
        }
        let first = self.blocks.len();
        for chunk in prims.chunks(LANES) {
            let mut block = Tri4 { v0: [[0.0; LANES]; 3], e1: [[0.0; LANES]; 3], e2: [[0.0; LANES]; 3] };
            for (lane, &p) in chunk.iter().enumerate() {
                let t = &self.tris[p as usize];
                for a in 0..3 {
                    block.v0[a][lane] = t.v0[a];
                    block.e1[a][lane] = t.e1[a];
                    block.e2[a][lane] = t.e2[a];
                }
                self.order.push(p);
            }
            self.order.resize(self.order.len().next_multiple_of(LANES), PADDING);
            self.blocks.push(block);
        }
        let count = self.blocks.len() - first;
        assert!(first <= LEAF_FIRST_MASK as usize, "more than 2^27 leaf blocks");
        (LEAF | ((count as u32 - 1) << LEAF_COUNT_SHIFT) | first as u32, 0)
    }

    fn bounds_of(&self, prims: &[u32]) -> (Vec3, Vec3) {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for &p in prims {
            let t = &self.tris[p as usize];
            for v in [t.v0, t.v0 + t.e1, t.v0 + t.e2] {
                lo = lo.min(v.into());
                hi = hi.max(v.into());
            }
        }
        (lo, hi)
    }
}

/// Four f32 lanes: SSE on x86-64 (always present there), plain arrays elsewhere, with the same
/// results bit for bit (IEEE operations; `max_or`/`min_or` follow x86's NaN rule everywhere).
mod lanes {
    #[cfg(target_arch = "x86_64")]
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Sub};

    #[cfg(target_arch = "x86_64")]
    #[derive(Clone, Copy, Debug)]
    pub struct F4(__m128);

    /// An SSE intrinsic call.
    #[cfg(target_arch = "x86_64")]
    macro_rules! sse {
        ($e:expr) => {
            // SAFETY: SSE and SSE2 are part of the x86-64 baseline: every x86-64 CPU has them,
            // and these intrinsics take no pointers.
            unsafe { $e }
        };
    }

    #[cfg(not(target_arch = "x86_64"))]
    #[derive(Clone, Copy, Debug)]
    pub struct F4([f32; 4]);

    #[cfg(target_arch = "x86_64")]
    impl F4 {
        #[inline(always)]
        pub fn splat(v: f32) -> F4 {
            F4(sse!(_mm_set1_ps(v)))
        }
        #[inline(always)]
        pub fn load(a: &[f32; 4]) -> F4 {
            // SAFETY: `a` is four readable f32s; the unaligned load accepts any address.
            F4(unsafe { _mm_loadu_ps(a.as_ptr()) })
        }
        #[inline(always)]
        pub fn to_array(self) -> [f32; 4] {
            let mut a = [0.0f32; 4];
            // SAFETY: `a` is four writable f32s; the unaligned store accepts any address.
            unsafe { _mm_storeu_ps(a.as_mut_ptr(), self.0) };
            a
        }
        /// Lane-wise max(self, acc), or `acc` where either is NaN.
        #[inline(always)]
        pub fn max_or(self, acc: F4) -> F4 {
            F4(sse!(_mm_max_ps(self.0, acc.0)))
        }
        /// Lane-wise min(self, acc), or `acc` where either is NaN.
        #[inline(always)]
        pub fn min_or(self, acc: F4) -> F4 {
            F4(sse!(_mm_min_ps(self.0, acc.0)))
        }
        #[inline(always)]
        pub fn abs(self) -> F4 {
            F4(sse!(_mm_andnot_ps(_mm_set1_ps(-0.0), self.0)))
        }
        #[inline(always)]
        fn mask(m: __m128) -> u32 {
            sse!(_mm_movemask_ps(m)) as u32
        }
        /// Bit i set where lane i is ≤ `o` (false on NaN); likewise below.
        #[inline(always)]
        pub fn le(self, o: F4) -> u32 {
            Self::mask(sse!(_mm_cmple_ps(self.0, o.0)))
        }
        #[inline(always)]
        pub fn lt(self, o: F4) -> u32 {
            Self::mask(sse!(_mm_cmplt_ps(self.0, o.0)))
        }
        #[inline(always)]
        pub fn ge(self, o: F4) -> u32 {
            Self::mask(sse!(_mm_cmpge_ps(self.0, o.0)))
        }
        #[inline(always)]
        pub fn gt(self, o: F4) -> u32 {
            Self::mask(sse!(_mm_cmpgt_ps(self.0, o.0)))
        }
        /// Bit i set where lane i is not < `o` (true on NaN).
        #[inline(always)]
        pub fn not_lt(self, o: F4) -> u32 {
            Self::mask(sse!(_mm_cmpnlt_ps(self.0, o.0)))
        }
        /// Bit i set where lane i is not > `o` (true on NaN).
        #[inline(always)]
        pub fn not_gt(self, o: F4) -> u32 {
            Self::mask(sse!(_mm_cmpngt_ps(self.0, o.0)))
        }
    }

    #[cfg(target_arch = "x86_64")]
    macro_rules! binary {
        ($trait:ident, $method:ident, $intrinsic:ident) => {
            impl $trait for F4 {
                type Output = F4;
                #[inline(always)]
                fn $method(self, o: F4) -> F4 {
                    F4(sse!($intrinsic(self.0, o.0)))
                }
            }
        };
    }
    #[cfg(target_arch = "x86_64")]
    binary!(Add, add, _mm_add_ps);
    #[cfg(target_arch = "x86_64")]
    binary!(Sub, sub, _mm_sub_ps);
    #[cfg(target_arch = "x86_64")]
    binary!(Mul, mul, _mm_mul_ps);
    #[cfg(target_arch = "x86_64")]
    binary!(Div, div, _mm_div_ps);

    #[cfg(not(target_arch = "x86_64"))]
    impl F4 {
        #[inline(always)]
        pub fn splat(v: f32) -> F4 {
            F4([v; 4])
        }
        #[inline(always)]
        pub fn load(a: &[f32; 4]) -> F4 {
            F4(*a)
        }
        #[inline(always)]
        pub fn to_array(self) -> [f32; 4] {
            self.0
        }
        #[inline(always)]
        fn zip(self, o: F4, f: impl Fn(f32, f32) -> f32) -> F4 {
            F4([0, 1, 2, 3].map(|i| f(self.0[i], o.0[i])))
        }
        #[inline(always)]
        fn bits(self, o: F4, f: impl Fn(f32, f32) -> bool) -> u32 {
            (0..4).map(|i| (f(self.0[i], o.0[i]) as u32) << i).sum()
        }
        #[inline(always)]
        pub fn max_or(self, acc: F4) -> F4 {
            self.zip(acc, |a, b| if a > b { a } else { b })
        }
        #[inline(always)]
        pub fn min_or(self, acc: F4) -> F4 {
            self.zip(acc, |a, b| if a < b { a } else { b })
        }
        #[inline(always)]
        pub fn abs(self) -> F4 {
            F4(self.0.map(f32::abs))
        }
        #[inline(always)]
        pub fn le(self, o: F4) -> u32 {
            self.bits(o, |a, b| a <= b)
        }
        #[inline(always)]
        pub fn lt(self, o: F4) -> u32 {
            self.bits(o, |a, b| a < b)
        }
        #[inline(always)]
        pub fn ge(self, o: F4) -> u32 {
            self.bits(o, |a, b| a >= b)
        }
        #[inline(always)]
        pub fn gt(self, o: F4) -> u32 {
            self.bits(o, |a, b| a > b)
        }
        #[inline(always)]
        pub fn not_lt(self, o: F4) -> u32 {
            self.bits(o, |a, b| !(a < b))
        }
        #[inline(always)]
        pub fn not_gt(self, o: F4) -> u32 {
            self.bits(o, |a, b| !(a > b))
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    macro_rules! binary {
        ($trait:ident, $method:ident, $op:tt) => {
            impl $trait for F4 {
                type Output = F4;
                #[inline(always)]
                fn $method(self, o: F4) -> F4 {
                    self.zip(o, |a, b| a $op b)
                }
            }
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    binary!(Add, add, +);
    #[cfg(not(target_arch = "x86_64"))]
    binary!(Sub, sub, -);
    #[cfg(not(target_arch = "x86_64"))]
    binary!(Mul, mul, *);
    #[cfg(not(target_arch = "x86_64"))]
    binary!(Div, div, /);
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
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(2.0, 0.0, 0.0), Vec3::new(f32::NAN, 0.0, 0.0)],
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
        let mesh =
            Mesh { name: "wall".into(), positions: vec![Vec3::ZERO; 3], triangles: vec![[0, 1, 7]], ..Mesh::default() };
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

    /// A larger soup gives a tree several BVH8 levels deep; the heap stack (used when a tree
    /// needs more than [`STACK`] entries) and the traversal of every instruction set this CPU
    /// runs (the SSE slab test of the baseline included) give the same answers as the machine
    /// stack and the widest set.
    #[test]
    fn deep_trees_and_the_heap_stack_agree_with_brute_force() {
        let mut accel = Accel::build(&scene_of(vec![soup(5000, 4)])).unwrap();
        let bvh = accel.bvh.as_ref().unwrap();
        assert!(bvh.nodes.len() > 50 && bvh.stack_need > 6, "{} nodes, stack {}", bvh.nodes.len(), bvh.stack_need);
        let mut rng = crate::render::sampling::Pcg32::new(10, 2);
        let rays: Vec<(Vec3, Vec3)> = (0..1000)
            .map(|_| {
                let o = (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0) * 2.5;
                let target = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0;
                (o, (target - o).normalize())
            })
            .collect();
        let answers = |accel: &Accel| -> Vec<(Option<f32>, bool)> {
            rays.iter()
                .map(|&(o, d)| (accel.intersect(o, d, 0.0, f32::INFINITY).map(|h| h.t), accel.unoccluded(o, d, 1.5)))
                .collect()
        };
        let on_stack = answers(&accel);
        for (&(o, d), &(t, _)) in rays.iter().zip(&on_stack) {
            assert_eq!(t, intersect_reference(&accel, o, d), "ray {o} {d}");
        }
        accel.bvh.as_mut().unwrap().stack_need = STACK + 1;
        assert_eq!(answers(&accel), on_stack);
        for isa in Isa::available() {
            accel.set_isa(isa);
            assert_eq!(answers(&accel), on_stack, "{isa:?}");
        }
    }

    /// A leaf of more triangles than one reference holds (obvhs keeps leaves to 4, so only a
    /// broken contract reaches this) becomes a node of smaller leaves that still finds every hit.
    #[test]
    fn oversized_leaves_split_into_a_node_of_leaves() {
        let accel = Accel::build(&scene_of(vec![soup(300, 6)])).unwrap();
        let bvh_tris: Vec<Triangle> =
            accel.triangles().map(|[a, b, c]| Triangle { v0: a.into(), v1: b.into(), v2: c.into() }).collect();
        let bvh2 = build_bvh2_from_tris(&bvh_tris, BvhBuildParams::fastest_build(), &mut Duration::default());
        let mut builder =
            Builder { bvh2: &bvh2, tris: &accel.tris, nodes: Vec::new(), blocks: Vec::new(), order: Vec::new() };
        let all: Vec<u32> = (0..300).collect();
        let (root, stack_need) = builder.leaf(&all);
        assert_eq!(root & LEAF, 0, "300 triangles need more than one leaf reference");
        assert_eq!(builder.order.iter().filter(|&&i| i != PADDING).count(), 300);
        let bvh = Bvh8 { nodes: builder.nodes, blocks: builder.blocks, root, stack_need, isa: accel.isa() };
        let mut rng = crate::render::sampling::Pcg32::new(12, 2);
        for _ in 0..500 {
            let o = (Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0) * 2.5;
            let d = ((Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - 1.0) - o).normalize();
            assert_eq!(
                bvh.traverse::<false>(o.into(), d.into(), 0.0, f32::INFINITY).map(|f| f.t),
                intersect_reference(&accel, o, d)
            );
        }
    }

    /// Axis-aligned boxes met by axis-aligned rays: direction components of ±0 (1/d = ±∞) and
    /// origins exactly on slab planes (0·∞ = NaN in the slab test) must neither lose hits nor
    /// invent them. A staircase of unit squares at z = 0, 1, 2 (flat boxes) and walls whose edges
    /// lie in the slab planes of the rays along x (this test fails if the NaN rule is reversed).
    #[test]
    fn axis_aligned_rays_on_slab_planes_agree_with_brute_force() {
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for i in 0..6 {
            for j in 0..6 {
                let base = positions.len() as u32;
                let (x, y) = (i as f32, j as f32);
                let z = ((i + j) % 3) as f32;
                positions.extend([
                    Vec3::new(x, y, z),
                    Vec3::new(x + 1.0, y, z),
                    Vec3::new(x + 1.0, y + 1.0, z),
                    Vec3::new(x, y + 1.0, z),
                ]);
                triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
            }
        }
        // Walls x = 0.5, 2.5, 4.5 over y in [0, 6], z in [0, 3]: rays along x at z = 0 or 3 lie
        // in the walls' boxes' z planes and meet the walls' bottom or top edges.
        for i in 0..3 {
            let base = positions.len() as u32;
            let x = 2.0 * i as f32 + 0.5;
            positions.extend([
                Vec3::new(x, 0.0, 0.0),
                Vec3::new(x, 6.0, 0.0),
                Vec3::new(x, 6.0, 3.0),
                Vec3::new(x, 0.0, 3.0),
            ]);
            triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
        }
        let mesh = Mesh { name: "steps".into(), positions, triangles, ..Mesh::default() };
        let accel = Accel::build(&scene_of(vec![mesh])).unwrap();
        let mut checked = 0;
        for k in 0..=24 {
            for l in 0..=24 {
                let (x, y) = (k as f32 * 0.25, l as f32 * 0.25);
                for (o, d) in [
                    (Vec3::new(x, y, 5.0), Vec3::new(0.0, 0.0, -1.0)),
                    (Vec3::new(x, y, -5.0), Vec3::new(-0.0, 0.0, 1.0)),
                    (Vec3::new(-1.0, y, x * 0.5), Vec3::new(1.0, -0.0, 0.0)),
                    (Vec3::new(x, 7.0, y * 0.5), Vec3::new(0.0, -1.0, -0.0)),
                    (Vec3::new(-1.0, y, 0.0), Vec3::new(1.0, 0.0, 0.0)),
                    (Vec3::new(7.0, y, 3.0), Vec3::new(-1.0, -0.0, 0.0)),
                ] {
                    let fast = accel.intersect(o, d, 0.0, f32::INFINITY).map(|h| h.t);
                    assert_eq!(fast, intersect_reference(&accel, o, d), "ray {o} {d}");
                    assert_eq!(accel.unoccluded(o, d, f32::INFINITY), fast.is_none(), "ray {o} {d}");
                    checked += fast.is_some() as usize;
                }
            }
        }
        assert!(checked > 1000, "the test should exercise hits, got {checked}");
    }

    /// A hit on an axis-aligned plane through 0 has an exact position and a zero error bound;
    /// the offset origin must still be a normal float off the plane (a subnormal one made
    /// every later test of the ray ~100× slower), on the side the ray leaves to.
    #[test]
    fn offsets_from_planes_through_zero_are_not_subnormal() {
        let positions = vec![Vec3::new(-1.0, 0.0, -1.0), Vec3::new(1.0, 0.0, -1.0), Vec3::new(0.0, 0.0, 1.0)];
        // Winding with the normal up (+y).
        let mesh = Mesh { name: "floor".into(), positions, triangles: vec![[0, 2, 1]], ..Mesh::default() };
        let accel = Accel::build(&scene_of(vec![mesh])).unwrap();
        let hit = accel.intersect(Vec3::new(0.25, 2.0, 0.1), Vec3::new(0.0, -1.0, 0.0), 0.0, f32::INFINITY).unwrap();
        assert_eq!((hit.position.y, hit.error), (0.0, 0.0));
        for (dir, side) in [(Vec3::Y, 1.0f32), (-Vec3::Y, -1.0)] {
            let p = offset_origin(&hit, dir);
            assert!(p.y.is_normal() && p.y * side > 0.0, "offset y {:e}", p.y);
            // At most a few ULPs of the point's magnitude (0.25): the geometry does not move.
            assert!(p.y.abs() <= 8.0 * f32::EPSILON * 0.25, "offset y {:e}", p.y);
            assert!(accel.intersect(p, dir, 0.0, f32::INFINITY).is_none(), "self-hit");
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

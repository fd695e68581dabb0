//! Mitsuba 3's analytic shapes as triangle meshes, in their object space, matching Mitsuba's own
//! definitions (src/shapes/{rectangle,cube,sphere,disk}.cpp of Mitsuba 3):
//!
//! - `rectangle`: [-1, 1]² in the plane z = 0, normal +Z; Mitsuba's uv = ((x+1)/2, (y+1)/2).
//! - `cube`: [-1, 1]³, normals outward, each face mapped onto [0, 1]² in uv.
//! - `sphere`: the unit sphere (the loader folds `center`/`radius` into the transform as
//!   Mitsuba does: to_world · translate(center) · scale(radius)); uv = (φ/2π, θ/π) with θ
//!   measured from +Z and φ = atan2(y, x) in [0, 2π).
//! - `disk`: the unit disk in z = 0, normal +Z; uv = (r, φ/2π).
//!
//! The stage before is the Mitsuba loader, which owns the `to_world` transform; after is
//! [`super::Mesh`] in world space ([`transform_mesh`]).
//!
//! Winding is counter-clockwise seen from the side the normal points to, so the geometric
//! normal (p1 − p0) × (p2 − p0) is the shape's normal. Our uv convention is v up (v = 1 is an
//! image's top row) while Mitsuba's is v down, so every v below is 1 − v_mitsuba: the texel a
//! point sees is the same in both.
//!
//! Curved shapes are inscribed polyhedra (every vertex on the true surface). The sphere has
//! [`SPHERE_SEGMENTS`] × [`SPHERE_RINGS`] quads: its worst point, the centre of an equatorial
//! facet, lies inside the true sphere by 1 − cos(π/S)·cos(π/2R) of the radius ≈ 6.0·10⁻⁴ for
//! S = 128, R = 64, so a 1 m sphere is at most 0.6 mm short — below the 2 mm OPL bins of the
//! finest fixture (and an OPL error of twice that at normal incidence). The disk's rim is a
//! 128-gon: its edge midpoints are short of the unit circle by 1 − cos(π/128) ≈ 3.0·10⁻⁴.
//! Both bounds are tested against points sampled on the facets.

use glam::{DMat3, DMat4, DVec3, Vec2, Vec3};

use super::Mesh;

/// Facets around the sphere's axis (in φ).
pub const SPHERE_SEGMENTS: u32 = 128;
/// Facet rows from pole to pole (in θ).
pub const SPHERE_RINGS: u32 = 64;
/// Rim vertices of the disk.
pub const DISK_SEGMENTS: u32 = 128;

/// Worst relative radial shortfall of the tessellated sphere (see the module documentation).
pub fn sphere_max_relative_error() -> f64 {
    let pi = std::f64::consts::PI;
    1.0 - (pi / SPHERE_SEGMENTS as f64).cos() * (pi / (2.0 * SPHERE_RINGS as f64)).cos()
}

/// Worst relative shortfall of the disk's rim polygon.
pub fn disk_max_relative_error() -> f64 {
    1.0 - (std::f64::consts::PI / DISK_SEGMENTS as f64).cos()
}

/// The rectangle [-1, 1]² at z = 0, normal +Z: four vertices, two triangles.
pub fn rectangle() -> Mesh {
    let corners = [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
    Mesh {
        positions: corners.iter().map(|&(x, y)| Vec3::new(x, y, 0.0)).collect(),
        // Mitsuba's uv is ((x+1)/2, (y+1)/2) with v down; ours has v up.
        uvs: Some(corners.iter().map(|&(x, y)| Vec2::new(0.5 * x + 0.5, 0.5 - 0.5 * y)).collect()),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        ..Mesh::default()
    }
}

/// The cube [-1, 1]³: 24 vertices (4 per face, so that each face has its own uv square and
/// flat normal), 12 triangles, wound so that normals point outward.
pub fn cube() -> Mesh {
    let mut mesh = Mesh::default();
    let mut positions = Vec::with_capacity(24);
    let mut uvs = Vec::with_capacity(24);
    // For each outward axis n, two tangents (s, t) with s × t = n make a CCW quad seen from
    // outside: corners n + (±s ± t) in the order (−,−), (+,−), (+,+), (−,+).
    for axis in 0..3 {
        for sign in [1.0f32, -1.0] {
            let mut n = Vec3::ZERO;
            n[axis] = sign;
            let mut s = Vec3::ZERO;
            s[(axis + 1) % 3] = 1.0;
            let t = n.cross(s);
            let base = positions.len() as u32;
            for (a, b) in [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                positions.push(n + a * s + b * t);
                uvs.push(Vec2::new(0.5 * a + 0.5, 0.5 * b + 0.5));
            }
            mesh.triangles.push([base, base + 1, base + 2]);
            mesh.triangles.push([base, base + 2, base + 3]);
        }
    }
    mesh.positions = positions;
    mesh.uvs = Some(uvs);
    mesh
}

/// The unit sphere as a latitude/longitude mesh with smooth (exact) normals. The seam at φ = 0
/// and the poles have duplicated vertices so that uv is continuous on every facet.
pub fn sphere() -> Mesh {
    let (segments, rings) = (SPHERE_SEGMENTS, SPHERE_RINGS);
    let pi = std::f64::consts::PI;
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for ring in 0..=rings {
        let theta = pi * ring as f64 / rings as f64;
        for segment in 0..=segments {
            let phi = 2.0 * pi * segment as f64 / segments as f64;
            let p = DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            positions.push(p.as_vec3());
            uvs.push(Vec2::new((phi / (2.0 * pi)) as f32, 1.0 - (theta / pi) as f32));
        }
    }
    let row = segments + 1;
    let mut triangles = Vec::new();
    for ring in 0..rings {
        for segment in 0..segments {
            // Quad corners: a (θ0, φ0), b (θ0, φ1), c (θ1, φ1), d (θ1, φ0). Seen from outside,
            // going +φ then +θ (toward −Z) is clockwise, so the outward order is a, d, c, b.
            let a = ring * row + segment;
            let b = a + 1;
            let d = a + row;
            let c = d + 1;
            if ring != 0 {
                triangles.push([a, d, b]);
            }
            if ring != rings - 1 {
                triangles.push([b, d, c]);
            }
        }
    }
    let normals = positions.clone();
    Mesh { positions, triangles, normals: Some(normals), uvs: Some(uvs), ..Mesh::default() }
}

/// The unit disk at z = 0, normal +Z: a triangle fan around the centre.
pub fn disk() -> Mesh {
    let pi = std::f64::consts::PI;
    let mut positions = vec![Vec3::ZERO];
    let mut uvs = vec![Vec2::new(0.0, 1.0)];
    for segment in 0..=DISK_SEGMENTS {
        let phi = 2.0 * pi * segment as f64 / DISK_SEGMENTS as f64;
        positions.push(Vec3::new(phi.cos() as f32, phi.sin() as f32, 0.0));
        uvs.push(Vec2::new(1.0, 1.0 - (phi / (2.0 * pi)) as f32));
    }
    let triangles = (1..=DISK_SEGMENTS).map(|i| [0, i, i + 1]).collect();
    Mesh { positions, triangles, uvs: Some(uvs), ..Mesh::default() }
}

/// Smooth vertex normals for a mesh whose file has none, as Mitsuba computes them
/// (`Mesh::recompute_vertex_normals`): each triangle adds its unit normal weighted by its angle
/// at the vertex (Thürmer and Wüthrich, "Computing vertex normals from polygonal facets", JGT
/// 1998); degenerate triangles add nothing; a vertex of degenerate triangles only gets +Z.
pub fn vertex_normals(mesh: &Mesh) -> Vec<Vec3> {
    let mut sums = vec![DVec3::ZERO; mesh.positions.len()];
    for t in &mesh.triangles {
        let p = t.map(|i| mesh.positions[i as usize].as_dvec3());
        let n = (p[1] - p[0]).cross(p[2] - p[0]);
        let length = n.length();
        if !(length > 0.0) {
            continue;
        }
        let n = n / length;
        for corner in 0..3 {
            let a = p[(corner + 1) % 3] - p[corner];
            let b = p[(corner + 2) % 3] - p[corner];
            let angle = a.angle_between(b);
            if angle.is_finite() {
                sums[t[corner] as usize] += angle * n;
            }
        }
    }
    sums.iter().map(|s| s.try_normalize().unwrap_or(DVec3::Z).as_vec3()).collect()
}

/// Moves a mesh from object to world space: positions by `world_from_object`, shading normals
/// by its inverse transpose (renormalised). Triangle order is kept as it is, as Mitsuba does
/// for meshes; see [`fix_winding`] for analytic shapes.
pub fn transform_mesh(mesh: &mut Mesh, world_from_object: &DMat4) {
    if *world_from_object == DMat4::IDENTITY {
        return;
    }
    for p in &mut mesh.positions {
        *p = world_from_object.transform_point3(p.as_dvec3()).as_vec3();
    }
    if let Some(normals) = &mut mesh.normals {
        let normal_matrix = DMat3::from_mat4(*world_from_object).inverse().transpose();
        for n in normals.iter_mut() {
            *n = (normal_matrix * n.as_dvec3()).normalize_or_zero().as_vec3();
        }
    }
}

/// For analytic shapes under a mirroring transform (negative determinant): Mitsuba computes
/// their normal with the inverse transpose, which keeps pointing to the same (outer) side, while
/// transformed triangles would flip their winding. Reversing the triangles restores a winding
/// that agrees with Mitsuba's normal.
pub fn fix_winding(mesh: &mut Mesh, world_from_object: &DMat4) {
    if DMat3::from_mat4(*world_from_object).determinant() < 0.0 {
        flip(mesh, false);
    }
}

/// Mitsuba's `flip_normals`: reverse every triangle and, when `normals_too`, negate the shading
/// normals, so that the front side changes.
pub fn flip(mesh: &mut Mesh, normals_too: bool) {
    for t in &mut mesh.triangles {
        t.swap(1, 2);
    }
    if normals_too {
        if let Some(normals) = &mut mesh.normals {
            for n in normals.iter_mut() {
                *n = -*n;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometric_normal(mesh: &Mesh, t: [u32; 3]) -> Vec3 {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        (b - a).cross(c - a)
    }

    fn area(mesh: &Mesh) -> f64 {
        mesh.triangles.iter().map(|&t| 0.5 * geometric_normal(mesh, t).length() as f64).sum()
    }

    #[test]
    fn rectangle_is_the_square_facing_plus_z() {
        let mesh = rectangle();
        assert_eq!(mesh.triangles.len(), 2);
        for &t in &mesh.triangles {
            assert!(geometric_normal(&mesh, t).normalize().abs_diff_eq(Vec3::Z, 1e-6));
        }
        // Area 4 exactly (two triangles of area 2).
        assert!((area(&mesh) - 4.0).abs() < 1e-6);
        // Corner (x, y) = (−1, −1) is Mitsuba's uv (0, 0): the image's top-left texel, our v = 1.
        assert_eq!(mesh.uvs.as_ref().unwrap()[0], Vec2::new(0.0, 1.0));
    }

    #[test]
    fn cube_faces_point_outward_and_cover_the_box() {
        let mesh = cube();
        assert_eq!(mesh.triangles.len(), 12);
        for &t in &mesh.triangles {
            let centroid = t.iter().map(|&i| mesh.positions[i as usize]).sum::<Vec3>() / 3.0;
            // A face's centroid and its outward normal point the same way.
            assert!(geometric_normal(&mesh, t).dot(centroid) > 0.0);
        }
        // Surface area of [-1,1]³ is 6 · 4 = 24.
        assert!((area(&mesh) - 24.0).abs() < 1e-5);
        for p in &mesh.positions {
            assert!(p.abs().max_element() == 1.0 && p.abs().min_element() == 1.0);
        }
    }

    #[test]
    fn sphere_error_is_within_the_documented_bound() {
        let mesh = sphere();
        let bound = sphere_max_relative_error();
        assert!(bound < 6.1e-4, "{bound}");
        let mut worst = 0.0f64;
        for &t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize].as_dvec3());
            // Outward winding: the normal agrees with the position.
            assert!((b - a).cross(c - a).dot(a + b + c) > 0.0);
            for (u, v) in [(1.0 / 3.0, 1.0 / 3.0), (0.5, 0.0), (0.0, 0.5), (0.5, 0.5)] {
                let p = a + u * (b - a) + v * (c - a);
                worst = worst.max(1.0 - p.length());
            }
        }
        // Points on facets are inside the sphere by at most the bound (f32 vertices: 1e-6 slack),
        // and the bound is not loose by more than a factor of 2.
        assert!(worst <= bound + 1e-6, "worst {worst} > bound {bound}");
        assert!(worst > 0.5 * bound, "worst {worst} much below bound {bound}");
        // The area approaches 4π from below within twice the radial error.
        let relative_area = area(&mesh) / (4.0 * std::f64::consts::PI);
        assert!(relative_area < 1.0 && relative_area > 1.0 - 2.0 * bound, "{relative_area}");
    }

    #[test]
    fn disk_is_the_unit_disk_facing_plus_z() {
        let mesh = disk();
        assert_eq!(mesh.triangles.len(), DISK_SEGMENTS as usize);
        for &t in &mesh.triangles {
            assert!(geometric_normal(&mesh, t).z > 0.0);
        }
        let relative_area = area(&mesh) / std::f64::consts::PI;
        // Inscribed 128-gon: area ratio sin(2π/n)·n/(2π) ≈ 1 − 4.0e-4.
        assert!(relative_area < 1.0 && relative_area > 1.0 - 2.0 * disk_max_relative_error());
    }

    #[test]
    fn vertex_normals_of_the_cube_corner_are_the_diagonal() {
        // A cube with shared corners (8 vertices): each corner meets three faces at right
        // angles, weighted equally, so its normal is the normalised diagonal.
        let cube = cube();
        let mut shared = Mesh::default();
        let mut index = std::collections::HashMap::new();
        for t in &cube.triangles {
            let t = t.map(|i| {
                let p = cube.positions[i as usize];
                let key = (p.x as i32, p.y as i32, p.z as i32);
                let next = index.len() as u32;
                *index.entry(key).or_insert_with(|| {
                    shared.positions.push(p);
                    next
                })
            });
            shared.triangles.push(t);
        }
        assert_eq!(shared.positions.len(), 8);
        for (p, n) in shared.positions.iter().zip(vertex_normals(&shared)) {
            assert!(n.abs_diff_eq(p.normalize(), 1e-6), "{p} {n}");
        }
    }

    #[test]
    fn mirroring_transforms_keep_the_normal_side() {
        let mirror = DMat4::from_scale(DVec3::new(-1.0, 1.0, 1.0));
        let mut mesh = rectangle();
        transform_mesh(&mut mesh, &mirror);
        fix_winding(&mut mesh, &mirror);
        for &t in &mesh.triangles {
            assert!(geometric_normal(&mesh, t).z > 0.0);
        }
        flip(&mut mesh, true);
        for &t in &mesh.triangles {
            assert!(geometric_normal(&mesh, t).z < 0.0);
        }
    }
}

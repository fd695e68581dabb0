//! Isosurface extraction from the trained density: the field's σ sampled on a (R+1)³ lattice
//! over the scene box, then marching cubes with each cube split into six tetrahedra (Kuhn's
//! triangulation along the main diagonal; "marching tetrahedra", Doi & Koide 1991), which needs
//! no 256-case table, has no ambiguous cases, and gives a watertight mesh with shared vertices.
//! Vertices sit on lattice edges where σ crosses the threshold (linear interpolation), in world
//! coordinates (scene units); triangles face away from the dense side.
//!
//! Output: binary little-endian PLY or Wavefront OBJ, chosen by the file's extension.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};

use super::field::query_density;
use super::model::Model;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// The tetrahedra of a cube, as corner indices (corner c = x + 2y + 4z): every path from corner
/// 0 to corner 7 along the three axes in some order.
const TETS: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];

/// The default threshold: the density at which one march step is half opaque, σ = ln 2 / Δt.
pub fn default_threshold(model: &Model) -> f32 {
    std::f32::consts::LN_2 / model.config.render.march.step
}

/// Samples the model's density on a (resolution+1)³ lattice over its scene box.
pub fn sample_density(model: &Model, resolution: usize) -> Vec<f32> {
    let n = resolution + 1;
    let points: Vec<[f32; 3]> =
        (0..n * n * n).map(|i| [i % n, (i / n) % n, i / (n * n)].map(|v| v as f32 / resolution as f32)).collect();
    query_density(&model.field, &model.params, &points)
}

/// Extracts the surface σ = threshold from lattice values `density` ((r+1)³, x fastest) of the
/// unit cube, mapped to world by `to_world`.
pub fn extract(density: &[f32], resolution: usize, threshold: f32, to_world: impl Fn([f32; 3]) -> [f32; 3]) -> Mesh {
    let n = resolution + 1;
    assert_eq!(density.len(), n * n * n);
    let id = |x: usize, y: usize, z: usize| x + n * (y + n * z);
    let unit = |v: usize| [v % n, (v / n) % n, v / (n * n)].map(|c| c as f32 / resolution as f32);
    let mut mesh = Mesh::default();
    let mut edge_vertex: HashMap<(usize, usize), u32> = HashMap::new();
    let mut vertex_on = |a: usize, b: usize, mesh: &mut Mesh| -> u32 {
        let key = (a.min(b), a.max(b));
        *edge_vertex.entry(key).or_insert_with(|| {
            let (va, vb) = (density[key.0], density[key.1]);
            let t = if vb != va { ((threshold - va) / (vb - va)).clamp(0.0, 1.0) } else { 0.5 };
            let (pa, pb) = (unit(key.0), unit(key.1));
            mesh.vertices.push(to_world(std::array::from_fn(|i| pa[i] + t * (pb[i] - pa[i]))));
            (mesh.vertices.len() - 1) as u32
        })
    };
    for z in 0..resolution {
        for y in 0..resolution {
            for x in 0..resolution {
                let corner: [usize; 8] = std::array::from_fn(|c| id(x + (c & 1), y + ((c >> 1) & 1), z + (c >> 2)));
                let inside: [bool; 8] = std::array::from_fn(|c| density[corner[c]] > threshold);
                if inside.iter().all(|&i| i) || inside.iter().all(|&i| !i) {
                    continue;
                }
                for tet in TETS {
                    let v = tet.map(|c| corner[c]);
                    let ins: Vec<usize> = (0..4).filter(|&k| inside[tet[k]]).collect();
                    let outs: Vec<usize> = (0..4).filter(|&k| !inside[tet[k]]).collect();
                    let mut tris: Vec<[u32; 3]> = Vec::new();
                    match ins.len() {
                        1 | 3 => {
                            let (lone, others) = if ins.len() == 1 { (ins[0], &outs) } else { (outs[0], &ins) };
                            tris.push([0, 1, 2].map(|k| vertex_on(v[lone], v[others[k]], &mut mesh)));
                        }
                        2 => {
                            let (a, b, c, d) = (ins[0], ins[1], outs[0], outs[1]);
                            let ac = vertex_on(v[a], v[c], &mut mesh);
                            let ad = vertex_on(v[a], v[d], &mut mesh);
                            let bc = vertex_on(v[b], v[c], &mut mesh);
                            let bd = vertex_on(v[b], v[d], &mut mesh);
                            tris.push([ac, ad, bd]);
                            tris.push([ac, bd, bc]);
                        }
                        _ => {}
                    }
                    // Face away from the dense side: the normal must point from the inside
                    // corners' centroid towards the outside corners'.
                    let centroid = |ks: &[usize]| -> [f32; 3] {
                        let mut c = [0.0; 3];
                        for &k in ks {
                            let p = unit(v[k]);
                            for i in 0..3 {
                                c[i] += p[i] / ks.len() as f32;
                            }
                        }
                        c
                    };
                    let (ci, co) = (centroid(&ins), centroid(&outs));
                    let out_dir = [co[0] - ci[0], co[1] - ci[1], co[2] - ci[2]];
                    for mut t in tris {
                        let [p0, p1, p2] = t.map(|i| mesh.vertices[i as usize]);
                        let e1 = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]];
                        let e2 = [p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]];
                        let nrm = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
                        if nrm[0] * out_dir[0] + nrm[1] * out_dir[1] + nrm[2] * out_dir[2] < 0.0 {
                            t.swap(1, 2);
                        }
                        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                            mesh.triangles.push(t);
                        }
                    }
                }
            }
        }
    }
    mesh
}

/// Writes `mesh` as PLY (binary) or OBJ by `path`'s extension, atomically.
pub fn write(path: &Path, mesh: &Mesh) -> Result<()> {
    let ext = crate::io::extension(path);
    let mut bytes = Vec::new();
    match ext.as_str() {
        "ply" => {
            write!(
                bytes,
                "ply\nformat binary_little_endian 1.0\ncomment scene2nerf mesh\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
                mesh.vertices.len(),
                mesh.triangles.len()
            )?;
            for v in &mesh.vertices {
                for c in v {
                    bytes.extend_from_slice(&c.to_le_bytes());
                }
            }
            for t in &mesh.triangles {
                bytes.push(3);
                for i in t {
                    bytes.extend_from_slice(&(*i as i32).to_le_bytes());
                }
            }
        }
        "obj" => {
            writeln!(bytes, "# scene2nerf mesh: {} vertices, {} triangles", mesh.vertices.len(), mesh.triangles.len())?;
            for v in &mesh.vertices {
                writeln!(bytes, "v {} {} {}", v[0], v[1], v[2])?;
            }
            for t in &mesh.triangles {
                writeln!(bytes, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
        }
        _ => bail!("{}: unsupported mesh extension {ext:?} (expected .ply or .obj)", path.display()),
    }
    crate::io::write_bytes_atomic(path, &bytes).with_context(|| format!("writing mesh {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_is_closed_and_has_the_right_radius() {
        // σ = 1 − |p − c|/0.3 on a 32³ lattice, threshold 0: the sphere of radius 0.3. The
        // density is linear along radial lines, so vertices lie within the lattice's chord error
        // (≲ h²/(2r) with h = 1/32: 2e-3) of the radius.
        let r = 32;
        let n = r + 1;
        let dens: Vec<f32> = (0..n * n * n)
            .map(|i| {
                let p = [i % n, (i / n) % n, i / (n * n)].map(|v| v as f32 / r as f32 - 0.5);
                1.0 - (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() / 0.3
            })
            .collect();
        let mesh = extract(&dens, r, 0.0, |p| p);
        assert!(mesh.triangles.len() > 1000);
        for v in &mesh.vertices {
            let d = ((v[0] - 0.5).powi(2) + (v[1] - 0.5).powi(2) + (v[2] - 0.5).powi(2)).sqrt();
            assert!((d - 0.3).abs() < 3e-3, "{d}");
        }
        // Closed: every edge is shared by exactly two triangles with opposite directions.
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &count) in &edges {
            assert_eq!(count, 1, "edge {a}-{b} used twice in one direction");
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}-{b} has no twin");
        }
        // Outward: the signed volume (divergence theorem) is positive, ≈ 4/3 π 0.3³ = 0.1131.
        let vol: f32 = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| mesh.vertices[i as usize].map(|x| x - 0.5));
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0])) / 6.0
            })
            .sum();
        assert!((vol - 0.1131).abs() < 0.003, "{vol}");
    }

    #[test]
    fn empty_and_full_fields_give_no_triangles() {
        assert!(extract(&vec![0.0; 27], 2, 1.0, |p| p).triangles.is_empty());
        assert!(extract(&vec![5.0; 27], 2, 1.0, |p| p).triangles.is_empty());
    }
}

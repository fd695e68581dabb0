//! Isosurface extraction from the trained density: the field's σ sampled on a (R+1)³ lattice
//! over the scene box, or over the cube of it that holds a region of interest ([`LatticeCube`]:
//! the resolution spent where the mesh is looked at), then marching cubes (Lorensen & Cline 1987). Vertices sit on lattice
//! edges where σ crosses the threshold (linear interpolation), shared between the cubes of an
//! edge, in world coordinates (scene units); triangles face away from the dense side.
//!
//! The 256-case table is derived, not typed in ([`case_table`]): on each cube face the
//! crossing edges are joined into segments — on an ambiguous face (two diagonal corners
//! inside) each inside corner is cut off on its own, a rule that depends only on the face's
//! four corners, so the two cubes sharing a face always agree and the mesh is watertight (the
//! classic table's holes on ambiguous faces cannot happen). Segments are directed with the
//! inside corners on their left as seen from outside the cube, chain into closed loops, and
//! each loop is triangulated as a fan.
//!
//! Output: binary little-endian PLY or Wavefront OBJ, chosen by the file's extension.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};

use super::field::{query_density, Field};
use super::march::SceneBox;
use super::model::Model;

/// The cube of the unit scene box a lattice spans: its lower corner and side, in the box's unit
/// coordinates ([`SceneBox::to_unit`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatticeCube {
    pub min: [f32; 3],
    pub side: f32,
}

impl LatticeCube {
    /// The whole scene box.
    pub const WHOLE: LatticeCube = LatticeCube { min: [0.0; 3], side: 1.0 };

    /// The smallest cube that holds the part of the world box `lo`–`hi` inside `scene`, centred
    /// on that part and moved (not shrunk) to lie inside the scene box; None when the region
    /// and the scene box do not overlap.
    pub fn around(scene: &SceneBox, lo: [f64; 3], hi: [f64; 3]) -> Option<LatticeCube> {
        let unit = |p: [f64; 3]| scene.to_unit(p.map(|v| v as f32)).map(|u| u.clamp(0.0, 1.0));
        let (a, b) = (unit(lo), unit(hi));
        let extent: [f32; 3] = std::array::from_fn(|i| b[i] - a[i]);
        let side = extent.iter().copied().fold(0.0f32, f32::max).min(1.0);
        if extent.iter().any(|&e| e.is_nan() || e <= 0.0) {
            return None;
        }
        let min = std::array::from_fn(|i| (0.5 * (a[i] + b[i]) - 0.5 * side).clamp(0.0, 1.0 - side));
        Some(LatticeCube { min, side })
    }

    /// The unit-box point of lattice coordinate `u` ∈ [0, 1]³.
    pub fn to_unit(&self, u: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|i| self.min[i] + u[i] * self.side)
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// The 12 edges of a cube as corner pairs (corner c = (c & 1, c >> 1 & 1, c >> 2 & 1)).
const EDGES: [(usize, usize); 12] =
    [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];

/// The 6 faces of a cube as cycles of 4 corners (orientation fixed by [`case_table`]).
const FACES: [[usize; 4]; 6] = [[0, 2, 6, 4], [1, 3, 7, 5], [0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6]];

fn corner_position(c: usize) -> [f32; 3] {
    [(c & 1) as f32, ((c >> 1) & 1) as f32, ((c >> 2) & 1) as f32]
}

fn edge_index(a: usize, b: usize) -> usize {
    EDGES.iter().position(|&e| e == (a.min(b), a.max(b))).expect("corners of one cube edge")
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The triangles (as cube-edge indices) of every one of the 256 inside/outside patterns of a
/// cube's corners (bit c set: corner c is inside), built once (see the module documentation).
pub fn case_table() -> &'static [Vec<[u8; 3]>; 256] {
    static TABLE: std::sync::OnceLock<[Vec<[u8; 3]>; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        // Faces counter-clockwise as seen from outside the cube.
        let faces = FACES.map(|f| {
            let p = f.map(corner_position);
            let normal = cross(sub(p[1], p[0]), sub(p[2], p[1]));
            let centre = [0, 1, 2].map(|i| p.iter().map(|q| q[i]).sum::<f32>() / 4.0 - 0.5);
            if dot(normal, centre) > 0.0 {
                f
            } else {
                [f[0], f[3], f[2], f[1]]
            }
        });
        let mut table: [Vec<[u8; 3]>; 256] = std::array::from_fn(|_| Vec::new());
        for (case, tris) in table.iter_mut().enumerate() {
            let inside = |c: usize| (case >> c) & 1 == 1;
            // Directed segments: walking a face's cycle, from the edge where it enters the
            // inside corners to the edge where it leaves them. An ambiguous face (enter, leave,
            // enter, leave) gives two segments, one cutting off each inside corner.
            let mut next = [usize::MAX; 12];
            for f in &faces {
                let edge = |i: usize| edge_index(f[i % 4], f[(i + 1) % 4]);
                for i in 0..4 {
                    if inside(f[i]) && !inside(f[(i + 3) % 4]) {
                        // Corner i starts a run of inside corners; find where it ends.
                        let mut j = i;
                        while inside(f[(j + 1) % 4]) {
                            j += 1;
                        }
                        next[edge(i + 3)] = edge(j);
                    }
                }
            }
            // Chain into loops (every crossing edge starts exactly one segment and ends one).
            let mut seen = [false; 12];
            for start in 0..12 {
                if next[start] == usize::MAX || seen[start] {
                    continue;
                }
                let mut lp = Vec::new();
                let mut e = start;
                while !seen[e] {
                    seen[e] = true;
                    lp.push(e as u8);
                    e = next[e];
                }
                // Fan from a vertex whose two faces the loop crosses once each: then no fan
                // diagonal lies in a cube face, where the neighbouring cube could put the same
                // diagonal (a loop through an ambiguous face crosses that face twice). Every
                // pattern has such a vertex (tested).
                let faces_of = |e: u8| -> [usize; 2] {
                    let (a, b) = EDGES[e as usize];
                    let mut both = (0..6).filter(|&f| FACES[f].contains(&a) && FACES[f].contains(&b));
                    [both.next().unwrap(), both.next().unwrap()]
                };
                let crossings = |f: usize| lp.iter().filter(|&&e| faces_of(e).contains(&f)).count();
                let start = (0..lp.len()).find(|&k| faces_of(lp[k]).iter().all(|&f| crossings(f) == 2)).unwrap_or(0);
                lp.rotate_left(start);
                for k in 1..lp.len() - 1 {
                    tris.push([lp[0], lp[k], lp[k + 1]]);
                }
            }
        }
        // The segments' direction fixes every triangle's orientation up to one global sign:
        // make the lone-corner case face away from its inside corner, and the rest follow.
        let t = table[1][0].map(|e| {
            let (a, b) = EDGES[e as usize];
            let (pa, pb) = (corner_position(a), corner_position(b));
            [0, 1, 2].map(|i| 0.5 * (pa[i] + pb[i]))
        });
        if dot(cross(sub(t[1], t[0]), sub(t[2], t[0])), [1.0, 1.0, 1.0]) < 0.0 {
            for tris in table.iter_mut() {
                for tri in tris.iter_mut() {
                    tri.swap(1, 2);
                }
            }
        }
        table
    })
}

/// The default threshold for lattice densities `density`: the density at which one march step
/// is half opaque, σ = ln 2 / Δt. A field trained only briefly may nowhere reach it (its surfaces
/// are still soft); then the 99.5th percentile of the lattice's densities is used, so that the
/// mesh outlines the densest 0.5 % of the box instead of being empty. The second value says
/// which rule was taken.
pub fn default_threshold(model: &Model, density: &[f32]) -> (f32, &'static str) {
    default_threshold_for_step(model.config.render.march.step, density)
}

/// [`default_threshold`] for a field marched with steps of `step` scene units (the transient
/// field's shared density is meshed the same way).
pub fn default_threshold_for_step(step: f32, density: &[f32]) -> (f32, &'static str) {
    let opaque = std::f32::consts::LN_2 / step;
    let finite: Vec<f32> = density.iter().copied().filter(|v| v.is_finite()).collect();
    let max = finite.iter().copied().fold(0.0f32, f32::max);
    if max > opaque || finite.is_empty() {
        return (opaque, "half-opaque step");
    }
    let q = crate::io::quantile(&finite, 0.995);
    if q > 0.0 && q < max {
        (q, "99.5th percentile: the field is nowhere half opaque a step")
    } else {
        (opaque, "half-opaque step")
    }
}

/// Samples the density of a field built on the steady one's (`Field::with_outputs`: a
/// transient model's too) on a (resolution+1)³ lattice over `cube` of its scene box
/// ([`extract`] then maps lattice coordinates through `cube.to_unit`).
pub fn sample_field_density(field: &Field, params: &[f32], resolution: usize, cube: LatticeCube) -> Vec<f32> {
    let n = resolution + 1;
    let points: Vec<[f32; 3]> = (0..n * n * n)
        .map(|i| cube.to_unit([i % n, (i / n) % n, i / (n * n)].map(|v| v as f32 / resolution as f32)))
        .collect();
    query_density(field, params, &points)
}

/// Extracts the surface σ = threshold from lattice values `density` ((r+1)³, x fastest) of the
/// unit cube, mapped to world by `to_world`.
pub fn extract(density: &[f32], resolution: usize, threshold: f32, to_world: impl Fn([f32; 3]) -> [f32; 3]) -> Mesh {
    let n = resolution + 1;
    assert_eq!(density.len(), n * n * n);
    let id = |x: usize, y: usize, z: usize| x + n * (y + n * z);
    let unit = |v: usize| [v % n, (v / n) % n, v / (n * n)].map(|c| c as f32 / resolution as f32);
    let table = case_table();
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
                let case = (0..8).fold(0usize, |acc, c| acc | ((inside[c] as usize) << c));
                for tri in &table[case] {
                    let t = tri.map(|e| {
                        let (a, b) = EDGES[e as usize];
                        vertex_on(corner[a], corner[b], &mut mesh)
                    });
                    mesh.triangles.push(t);
                }
            }
        }
    }
    mesh
}

/// Marching cubes on the density of a steady or time-resolved model file (what `scene2nerf
/// mesh` and `run`'s mesh stage write): the mesh, the density threshold (`threshold`, else the
/// default rule) and the rule that chose it. The lattice spans the cube of the scene box that holds `region` (world `[lo, hi]`,
/// [`LatticeCube`]), or the whole box without one.
pub fn extract_model(
    model_path: &Path,
    resolution: usize,
    region: Option<[[f64; 3]; 2]>,
    threshold: Option<f32>,
) -> Result<(Mesh, f32, &'static str)> {
    let (model, steady);
    let (field, params, step, scene_box) = if super::transient::checkpoint::is_transient_model(model_path) {
        model = super::transient::checkpoint::load(model_path)?.0;
        let base = &model.config.base;
        (&model.field, &model.params, base.render.march.step, base.scene)
    } else {
        steady = super::checkpoint::load(model_path)?.0;
        (&steady.field, &steady.params, steady.config.render.march.step, steady.config.scene)
    };
    let cube = match region {
        None => LatticeCube::WHOLE,
        Some([lo, hi]) => LatticeCube::around(&scene_box, lo, hi).with_context(|| {
            format!(
                "{}: the region {lo:?}–{hi:?} does not overlap the model's scene box ({:?} + {})",
                model_path.display(),
                scene_box.min,
                scene_box.size
            )
        })?,
    };
    let density = sample_field_density(field, params, resolution, cube);
    let (threshold, rule) = match threshold {
        Some(t) => (t, "--threshold"),
        None => default_threshold_for_step(step, &density),
    };
    let mesh = extract(&density, resolution, threshold, |u| scene_box.to_world(cube.to_unit(u)));
    Ok((mesh, threshold, rule))
}

/// Writes `mesh` as PLY (binary) or OBJ by `path`'s extension, atomically.
pub fn write(path: &Path, mesh: &Mesh) -> Result<()> {
    let ext = crate::io::extension(path);
    let mut bytes = Vec::new();
    match ext.as_str() {
        "ply" => {
            write!(
                bytes,
                "ply\nformat binary_little_endian 1.0\ncomment scene2nerf mesh\nelement vertex {}\nproperty float x\n\
                    property float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\n\
                    end_header\n",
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
        assert_closed(&mesh);
        // Outward: the signed volume (divergence theorem) is positive, ≈ 4/3 π 0.3³ = 0.1131.
        let vol: f32 = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| mesh.vertices[i as usize].map(|x| x - 0.5));
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum();
        assert!((vol - 0.1131).abs() < 0.003, "{vol}");
    }

    #[test]
    fn a_lattice_cube_holds_its_region_inside_the_scene_box() {
        let scene = SceneBox { min: [-2.0, -2.0, -2.0], size: 4.0 };
        // A region well inside: a cube of its largest side (0.4 of the world's 4 → 0.1), centred.
        let c = LatticeCube::around(&scene, [0.0, 0.0, 0.0], [0.4, 0.2, 0.1]).unwrap();
        assert!((c.side - 0.1).abs() < 1e-6, "{c:?}");
        let expect = [0.55, 0.525, 0.5125].map(|m: f32| m - 0.05);
        assert!(c.min.iter().zip(expect).all(|(a, b)| (a - b).abs() < 1e-6), "{c:?}");
        // Past a face: the part inside (x from 0.925 to 1), its cube moved inside, not shrunk.
        let c = LatticeCube::around(&scene, [1.7, 0.0, 0.0], [2.5, 0.4, 0.4]).unwrap();
        assert!((c.side - 0.1).abs() < 1e-6 && (c.min[0] - 0.9).abs() < 1e-6, "{c:?}");
        // Larger than the box: the whole box. Outside it, or flat: none.
        assert_eq!(LatticeCube::around(&scene, [-9.0; 3], [9.0; 3]), Some(LatticeCube::WHOLE));
        assert_eq!(LatticeCube::around(&scene, [3.0; 3], [4.0; 3]), None);
        assert_eq!(LatticeCube::around(&scene, [0.0; 3], [1.0, 1.0, 0.0]), None);
        assert_eq!(LatticeCube::around(&scene, [0.0; 3], [f64::NAN; 3]), None);
    }

    #[test]
    fn a_lattice_over_a_sub_cube_meshes_at_its_own_resolution() {
        // The radius-0.3 sphere again, at world scale 1 in the scene box [0, 1]³, but on a 16³
        // lattice over the cube [0.15, 0.85]³ around it: cells of 0.7/16 instead of 1/16, so
        // the chord error (h²/(2r)) is 2.4× smaller than 16³ over the whole box would give.
        let scene = SceneBox { min: [0.0; 3], size: 1.0 };
        let cube = LatticeCube::around(&scene, [0.15; 3], [0.85; 3]).unwrap();
        let r = 16;
        let n = r + 1;
        let dens: Vec<f32> = (0..n * n * n)
            .map(|i| {
                let p = cube.to_unit([i % n, (i / n) % n, i / (n * n)].map(|v| v as f32 / r as f32));
                1.0 - ((p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.5).powi(2)).sqrt() / 0.3
            })
            .collect();
        let mesh = extract(&dens, r, 0.0, |u| scene.to_world(cube.to_unit(u)));
        assert_closed(&mesh);
        let h = cube.side / r as f32;
        for v in &mesh.vertices {
            let d = ((v[0] - 0.5).powi(2) + (v[1] - 0.5).powi(2) + (v[2] - 0.5).powi(2)).sqrt();
            assert!((d - 0.3).abs() < h * h / 0.6 + 1e-4, "{d}");
        }
    }

    /// Every undirected edge of `mesh` is shared by exactly two triangles, in opposite
    /// directions (closed and consistently oriented).
    fn assert_closed(mesh: &Mesh) {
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
    }

    #[test]
    fn case_table_covers_every_pattern() {
        let table = case_table();
        assert!(table[0].is_empty() && table[255].is_empty());
        // A lone corner (inside or outside) is one triangle; a face of four corners two.
        for c in 0..8 {
            assert_eq!(table[1 << c].len(), 1);
            assert_eq!(table[255 ^ (1 << c)].len(), 1);
        }
        assert_eq!(table[0b0000_1111].len(), 2);
        for (case, tris) in table.iter().enumerate() {
            // Triangles use exactly the crossing edges, at most 5 of them (the classic bound;
            // this table cuts off the corners of ambiguous faces, which can need 6).
            let crossing: Vec<usize> =
                (0..12).filter(|&e| ((case >> EDGES[e].0) & 1) != ((case >> EDGES[e].1) & 1)).collect();
            let mut used: Vec<usize> = tris.iter().flatten().map(|&e| e as usize).collect();
            used.sort();
            used.dedup();
            assert_eq!(used, crossing, "case {case:#010b}");
            assert!(tris.len() <= 6, "case {case:#010b}: {} triangles", tris.len());
            // Edges used by two triangles of the case are fan diagonals inside the cube: their
            // ends must not share a cube face (see `case_table`).
            let mut count: HashMap<(u8, u8), usize> = HashMap::new();
            for t in tris {
                for k in 0..3 {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    *count.entry((a.min(b), a.max(b))).or_default() += 1;
                }
            }
            for (&(a, b), &c) in &count {
                if c == 2 {
                    let on_face =
                        |f: &[usize; 4], e: u8| f.contains(&EDGES[e as usize].0) && f.contains(&EDGES[e as usize].1);
                    assert!(
                        !FACES.iter().any(|f| on_face(f, a) && on_face(f, b)),
                        "case {case:#010b}: diagonal {a}-{b} in a face"
                    );
                }
            }
        }
    }

    #[test]
    fn every_single_cube_pattern_is_closed_inside_a_padded_lattice() {
        // Each pattern on the middle cube of a 3×3×3-cube lattice whose other corners are out:
        // the surface must close around the inside corners, facing away from them.
        for case in 1..255usize {
            let (r, n) = (3, 4);
            let mut dens = vec![0.0f32; n * n * n];
            for c in 0..8 {
                if (case >> c) & 1 == 1 {
                    let (x, y, z) = (1 + (c & 1), 1 + ((c >> 1) & 1), 1 + (c >> 2));
                    dens[x + n * (y + n * z)] = 1.0;
                }
            }
            let mesh = extract(&dens, r, 0.5, |p| p);
            assert_closed(&mesh);
            let vol: f32 = mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
                    dot(a, cross(b, c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "case {case:#010b}: volume {vol}");
        }
    }

    #[test]
    fn random_fields_give_closed_meshes() {
        // Noise (many ambiguous faces) inside a lattice whose border is out.
        let mut rng = crate::nerf::rng::Rng::new(9);
        let (r, n) = (12, 13);
        let dens: Vec<f32> = (0..n * n * n)
            .map(|i| {
                let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
                let border = [x, y, z].iter().any(|&v| v == 0 || v == n - 1);
                if border {
                    0.0
                } else {
                    rng.uniform()
                }
            })
            .collect();
        let mesh = extract(&dens, r, 0.5, |p| p);
        assert!(mesh.triangles.len() > 500);
        assert_closed(&mesh);
    }

    #[test]
    fn default_threshold_falls_back_for_soft_fields() {
        use crate::nerf::model::{Model, ModelConfig, RenderConfig};
        let config = ModelConfig {
            field: crate::nerf::field::FieldConfig::default(),
            render: RenderConfig {
                march: crate::nerf::march::MarchConfig { step: 0.01, max_samples: 10, near: 0.0 },
                background: [0.0; 3],
                stop_transmittance: 1e-4,
            },
            occupancy: crate::nerf::occupancy::OccupancyConfig::default(),
            scene: crate::nerf::march::SceneBox { min: [0.0; 3], size: 1.0 },
        };
        let model = Model {
            field: crate::nerf::field::Field::new(&config.field),
            params: Vec::new(),
            occupancy: crate::nerf::occupancy::OccupancyGrid::new(4),
            config,
            white_level: 1.0,
            hdr: false,
        };
        // ln 2 / 0.01 ≈ 69.3: a field reaching 100 keeps it.
        let dense: Vec<f32> = (0..1000).map(|i| i as f32 / 10.0).collect();
        let (t, _) = default_threshold(&model, &dense);
        assert!((t - 69.31).abs() < 0.01, "{t}");
        // A soft field (max 1.0) gets its 99.5th percentile, which leaves 0.5 % of points inside.
        let soft: Vec<f32> = (0..1000).map(|i| i as f32 / 1000.0).chain([f32::NAN]).collect();
        let (t, rule) = default_threshold(&model, &soft);
        assert!(rule.starts_with("99.5th") && (t - 0.995).abs() < 0.002, "{t} {rule}");
        // An empty field keeps the physical rule (and gives no surface).
        assert!((default_threshold(&model, &vec![0.0; 100]).0 - 69.31).abs() < 0.01);
    }

    #[test]
    fn empty_and_full_fields_give_no_triangles() {
        assert!(extract(&[0.0; 27], 2, 1.0, |p| p).triangles.is_empty());
        assert!(extract(&[5.0; 27], 2, 1.0, |p| p).triangles.is_empty());
    }
}

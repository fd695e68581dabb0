//! Stanford PLY meshes (`ascii`, `binary_little_endian`, `binary_big_endian`), read by hand.
//!
//! Reads the `vertex` element's `x y z` (and `nx ny nz`, `u v` / `s t` / `texture_u
//! texture_v` when present) and the `face` element's vertex index list (`vertex_indices` or
//! `vertex_index`), splitting polygons into triangle fans — what Mitsuba's `ply` shape and the
//! Stanford scanning repository's originals (ASCII, quads and triangles, extra per-vertex
//! properties such as `confidence` and `intensity`) need. Other elements and properties are
//! skipped with their declared types. Values are in the file's own units and axes; uv is kept as
//! stored (v up, as Mitsuba's `flip_tex_coords` default expects).
//!
//! The stage before is the file; after is [`super::Mesh`] (object space; the caller transforms).
//! Errors name the file and, for ASCII bodies, the line.

use std::path::Path;

use anyhow::{bail, Context, Result};
use glam::{Vec2, Vec3};

use super::Mesh;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    BinaryLittle,
    BinaryBig,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { name: String, count: Scalar, item: Scalar },
}

impl Property {
    fn name(&self) -> &str {
        match self {
            Property::Scalar { name, .. } | Property::List { name, .. } => name,
        }
    }

    /// The fewest bytes one value of this property takes in the body: its binary size (an
    /// empty list is its count alone), or in ASCII one character and a separator.
    fn min_bytes(&self, format: Format) -> u64 {
        match (format, self) {
            (Format::Ascii, _) => 2,
            (_, Property::Scalar { ty, .. }) => ty.size() as u64,
            (_, Property::List { count, .. }) => count.size() as u64,
        }
    }
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// Reads a PLY file into an object-space mesh named after the file stem.
pub fn load(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).with_context(|| format!("reading PLY {}", path.display()))?;
    parse(&bytes).with_context(|| format!("{}: invalid PLY", path.display()))
}

/// Parses PLY bytes (see the module documentation for what is read).
pub fn parse(bytes: &[u8]) -> Result<Mesh> {
    let (format, elements, body_start, header_lines) = parse_header(bytes)?;
    let body = &bytes[body_start..];
    check_counts(&elements, format, body.len())?;
    let mut reader: Box<dyn ValueReader> = match format {
        Format::Ascii => Box::new(AsciiReader::new(body, header_lines)),
        Format::BinaryLittle => Box::new(BinaryReader { bytes: body, at: 0, big_endian: false }),
        Format::BinaryBig => Box::new(BinaryReader { bytes: body, at: 0, big_endian: true }),
    };

    let mut mesh = Mesh::default();
    let mut normals = Vec::new();
    let mut uvs = Vec::new();
    let mut saw_vertices = false;
    for element in &elements {
        match element.name.as_str() {
            "vertex" => {
                saw_vertices = true;
                read_vertices(element, reader.as_mut(), &mut mesh.positions, &mut normals, &mut uvs)?
            }
            "face" => read_faces(element, reader.as_mut(), &mut mesh.triangles)?,
            // An element without properties has nothing to read, however many it claims.
            _ if element.properties.is_empty() => {}
            _ => {
                for _ in 0..element.count {
                    for property in &element.properties {
                        skip_property(property, reader.as_mut())?;
                    }
                }
            }
        }
    }
    if !saw_vertices {
        bail!("the header declares no `vertex` element");
    }
    let vertex_count = mesh.positions.len();
    if let Some(bad) = mesh.triangles.iter().flatten().find(|&&i| i as usize >= vertex_count) {
        bail!("face refers to vertex {bad}, but there are only {vertex_count} vertices");
    }
    if !normals.is_empty() {
        mesh.normals = Some(normals);
    }
    if !uvs.is_empty() {
        mesh.uvs = Some(uvs);
    }
    Ok(mesh)
}

/// Checks every element's count against the bytes of the body before anything is reserved
/// for it: a header claiming `element vertex 1000000000000` over a short body is an error, not
/// a 12 TB reservation. In ASCII the last value may lack its separator, hence the one byte.
fn check_counts(elements: &[Element], format: Format, body_len: usize) -> Result<()> {
    let mut need = 0u64;
    for element in elements {
        let record: u64 = element.properties.iter().map(|p| p.min_bytes(format)).sum();
        let available = (body_len as u64 + 1).saturating_sub(need);
        scene2nerf_converters::limits::check_claim(
            format!("element {} {}", element.name, element.count),
            element.count as u64,
            record,
            available,
        )?;
        need = need.saturating_add(element.count as u64 * record);
    }
    Ok(())
}

fn parse_header(bytes: &[u8]) -> Result<(Format, Vec<Element>, usize, usize)> {
    let mut at = 0;
    let mut line_number = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let end = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|p| at + p)
            .context("the header has no `end_header` line")?;
        let line = std::str::from_utf8(&bytes[at..end])
            .with_context(|| format!("line {}: the header is not text", line_number + 1))?
            .trim_end_matches('\r');
        line_number += 1;
        at = end + 1;
        let words: Vec<&str> = line.split_whitespace().collect();
        let here = || format!("line {line_number}: {line:?}");
        if line_number == 1 {
            if line.trim() != "ply" {
                bail!("line 1: expected the magic word `ply`, found {line:?}");
            }
            continue;
        }
        match words.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                format = Some(match words.get(1).copied() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::BinaryLittle,
                    Some("binary_big_endian") => Format::BinaryBig,
                    _ => bail!("{}: unknown format", here()),
                });
            }
            Some("element") => {
                let (Some(name), Some(count)) = (words.get(1), words.get(2)) else {
                    bail!("{}: expected `element NAME COUNT`", here());
                };
                let count = count.parse().with_context(|| format!("{}: bad element count", here()))?;
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            Some("property") => {
                let element =
                    elements.last_mut().with_context(|| format!("{}: a property before any element", here()))?;
                let property = match words.as_slice() {
                    ["property", "list", count, item, name] => Property::List {
                        name: name.to_string(),
                        count: Scalar::parse(count).with_context(|| format!("{}: unknown type", here()))?,
                        item: Scalar::parse(item).with_context(|| format!("{}: unknown type", here()))?,
                    },
                    ["property", ty, name] => Property::Scalar {
                        name: name.to_string(),
                        ty: Scalar::parse(ty).with_context(|| format!("{}: unknown type", here()))?,
                    },
                    _ => bail!("{}: expected `property TYPE NAME` or `property list T T NAME`", here()),
                };
                element.properties.push(property);
            }
            Some("end_header") => break,
            Some(_) => bail!("{}: unknown header keyword", here()),
        }
    }
    let format = format.context("the header has no `format` line")?;
    Ok((format, elements, at, line_number))
}

/// Reads scalars one after the other, whatever the encoding.
trait ValueReader {
    fn read(&mut self, ty: Scalar) -> Result<f64>;
}

struct BinaryReader<'a> {
    bytes: &'a [u8],
    at: usize,
    big_endian: bool,
}

impl ValueReader for BinaryReader<'_> {
    fn read(&mut self, ty: Scalar) -> Result<f64> {
        let size = ty.size();
        let Some(raw) = self.bytes.get(self.at..self.at + size) else {
            bail!("the binary body ends early (at byte {} of {})", self.at, self.bytes.len());
        };
        self.at += size;
        let mut b = [0u8; 8];
        b[..size].copy_from_slice(raw);
        if self.big_endian {
            b[..size].reverse();
        }
        Ok(match ty {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(b),
        })
    }
}

/// ASCII bodies: whitespace-separated numbers; element records normally one per line, but
/// only the order of the numbers matters (as in the reference `ply` library).
struct AsciiReader<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    words: std::vec::IntoIter<&'a str>,
    line: usize,
    first_line: usize,
    text_error: bool,
}

impl<'a> AsciiReader<'a> {
    fn new(body: &'a [u8], header_lines: usize) -> AsciiReader<'a> {
        let (text, text_error) = match std::str::from_utf8(body) {
            Ok(text) => (text, false),
            Err(_) => ("", true),
        };
        AsciiReader {
            lines: text.lines().enumerate(),
            words: Vec::new().into_iter(),
            line: header_lines,
            first_line: header_lines,
            text_error,
        }
    }
}

impl ValueReader for AsciiReader<'_> {
    fn read(&mut self, ty: Scalar) -> Result<f64> {
        if self.text_error {
            bail!("the ASCII body is not text");
        }
        loop {
            if let Some(word) = self.words.next() {
                let value: f64 =
                    word.parse().with_context(|| format!("line {}: {word:?} is not a number", self.line))?;
                if !matches!(ty, Scalar::F32 | Scalar::F64) && value.fract() != 0.0 {
                    bail!("line {}: {word:?} is not an integer", self.line);
                }
                return Ok(value);
            }
            let Some((index, line)) = self.lines.next() else {
                bail!("the ASCII body ends early (after line {})", self.line);
            };
            self.line = self.first_line + index + 1;
            self.words = line.split_whitespace().collect::<Vec<_>>().into_iter();
        }
    }
}

fn skip_property(property: &Property, reader: &mut dyn ValueReader) -> Result<()> {
    match property {
        Property::Scalar { ty, .. } => {
            reader.read(*ty)?;
        }
        Property::List { count, item, .. } => {
            let n = reader.read(*count)?;
            for _ in 0..list_length(n)? {
                reader.read(*item)?;
            }
        }
    }
    Ok(())
}

fn list_length(n: f64) -> Result<usize> {
    if !(0.0..=1e9).contains(&n) {
        bail!("invalid list length {n}");
    }
    Ok(n as usize)
}

fn read_vertices(
    element: &Element,
    reader: &mut dyn ValueReader,
    positions: &mut Vec<Vec3>,
    normals: &mut Vec<Vec3>,
    uvs: &mut Vec<Vec2>,
) -> Result<()> {
    let slot = |names: &[&str]| element.properties.iter().position(|p| names.contains(&p.name()));
    let xyz = [slot(&["x"]), slot(&["y"]), slot(&["z"])];
    let [Some(x), Some(y), Some(z)] = xyz else {
        bail!("the `vertex` element lacks one of the properties x, y, z");
    };
    let n = match [slot(&["nx"]), slot(&["ny"]), slot(&["nz"])] {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        _ => None,
    };
    let uv = match [slot(&["u", "s", "texture_u", "texture_s"]), slot(&["v", "t", "texture_v", "texture_t"])] {
        [Some(a), Some(b)] => Some([a, b]),
        _ => None,
    };
    positions.reserve(element.count);
    let mut values = vec![0.0f64; element.properties.len()];
    for vertex in 0..element.count {
        for (value, property) in values.iter_mut().zip(&element.properties) {
            match property {
                Property::Scalar { ty, .. } => *value = reader.read(*ty)?,
                list => skip_property(list, reader)?,
            }
        }
        let p = Vec3::new(values[x] as f32, values[y] as f32, values[z] as f32);
        if !p.is_finite() {
            bail!("vertex {vertex} has a non-finite position {p}");
        }
        positions.push(p);
        if let Some([a, b, c]) = n {
            normals.push(Vec3::new(values[a] as f32, values[b] as f32, values[c] as f32));
        }
        if let Some([a, b]) = uv {
            uvs.push(Vec2::new(values[a] as f32, values[b] as f32));
        }
    }
    Ok(())
}

fn read_faces(element: &Element, reader: &mut dyn ValueReader, triangles: &mut Vec<[u32; 3]>) -> Result<()> {
    let indices = element
        .properties
        .iter()
        .position(|p| matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index"))
        .context("the `face` element has no `vertex_indices` list")?;
    triangles.reserve(element.count);
    let mut polygon = Vec::new();
    for face in 0..element.count {
        for (slot, property) in element.properties.iter().enumerate() {
            match property {
                Property::List { count, item, .. } if slot == indices => {
                    let n = list_length(reader.read(*count)?)?;
                    polygon.clear();
                    for _ in 0..n {
                        let index = reader.read(*item)?;
                        if !(0.0..=u32::MAX as f64).contains(&index) {
                            bail!("face {face} has an invalid vertex index {index}");
                        }
                        polygon.push(index as u32);
                    }
                    // A polygon becomes a fan around its first vertex; fewer than 3 vertices
                    // make no surface.
                    for k in 1..polygon.len().saturating_sub(1) {
                        triangles.push([polygon[0], polygon[k], polygon[k + 1]]);
                    }
                }
                other => skip_property(other, reader)?,
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit square (a quad) and a triangle above it, with an extra per-vertex property and an
    /// extra element, as in Stanford's originals.
    const ASCII: &str = "ply\nformat ascii 1.0\ncomment by hand\nelement vertex 5\n\
property float x\nproperty float y\nproperty float z\nproperty float confidence\n\
element face 2\nproperty list uchar int vertex_indices\nelement edge 1\nproperty int vertex1\n\
property int vertex2\nend_header\n0 0 0 1\n1 0 0 1\n1 1 0 0.5\n0 1 0 1\n0.5 0.5 1 1\n4 0 1 2 3\n3 0 1 4\n0 1\n";

    fn binary(big_endian: bool) -> Vec<u8> {
        let format = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
        let mut out = format!(
            "ply\nformat {format} 1.0\nelement vertex 5\nproperty float x\nproperty float y\n\
property float z\nproperty float confidence\nelement face 2\nproperty list uchar int vertex_indices\n\
element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
        )
        .into_bytes();
        let f = |out: &mut Vec<u8>, v: f32| out.extend(if big_endian { v.to_be_bytes() } else { v.to_le_bytes() });
        let i = |out: &mut Vec<u8>, v: i32| out.extend(if big_endian { v.to_be_bytes() } else { v.to_le_bytes() });
        for v in [
            [0.0, 0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0, 1.0],
            [1.0, 1.0, 0.0, 0.5],
            [0.0, 1.0, 0.0, 1.0],
            [0.5, 0.5, 1.0, 1.0],
        ] {
            for c in v {
                f(&mut out, c);
            }
        }
        out.push(4);
        for k in [0, 1, 2, 3] {
            i(&mut out, k);
        }
        out.push(3);
        for k in [0, 1, 4] {
            i(&mut out, k);
        }
        i(&mut out, 0);
        i(&mut out, 1);
        out
    }

    #[test]
    fn ascii_and_binary_give_the_same_mesh() {
        let ascii = parse(ASCII.as_bytes()).unwrap();
        assert_eq!(ascii.positions.len(), 5);
        // The quad is a fan of two triangles, then the triangle.
        assert_eq!(ascii.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
        assert_eq!(ascii.positions[4], Vec3::new(0.5, 0.5, 1.0));
        for big_endian in [false, true] {
            let mesh = parse(&binary(big_endian)).unwrap();
            assert_eq!(mesh.positions, ascii.positions, "big endian {big_endian}");
            assert_eq!(mesh.triangles, ascii.triangles, "big endian {big_endian}");
        }
    }

    #[test]
    fn huge_element_counts_are_errors_before_any_reservation() {
        // The header claims 10^12 vertices (12 TB of positions) over a body of 4 vertices.
        for body in [ASCII.as_bytes().to_vec(), binary(false)] {
            let text = String::from_utf8_lossy(&body).replacen("element vertex 5", "element vertex 1000000000000", 1);
            let bytes: Vec<u8> = if body.starts_with(b"ply\nformat ascii") {
                text.into_bytes()
            } else {
                let at = body.windows(16).position(|w| w == b"element vertex 5").unwrap();
                [&body[..at], b"element vertex 1000000000000".as_slice(), &body[at + 16..]].concat()
            };
            let m = format!("{:#}", parse(&bytes).unwrap_err());
            assert!(m.contains("1000000000000") && m.contains("bytes follow"), "{m}");
        }
        let faces = ASCII.replace("element face 2", "element face 18446744073709551615");
        let m = format!("{:#}", parse(faces.as_bytes()).unwrap_err());
        assert!(m.contains("element face") && m.contains("bytes follow"), "{m}");
    }

    #[test]
    fn elements_without_properties_cost_nothing_however_many() {
        // 2^64 − 1 records of nothing: the loop over them used never to end.
        let text = ASCII.replace("element edge 1", "element nothing 18446744073709551615\nelement edge 1");
        let mesh = parse(text.as_bytes()).unwrap();
        assert_eq!(mesh.triangles.len(), 3);
    }

    #[test]
    fn normals_and_uvs_are_read() {
        let text = "ply\r\nformat ascii 1.0\r\nelement vertex 3\r\nproperty double x\r\nproperty double y\r\n\
property double z\r\nproperty float nx\r\nproperty float ny\r\nproperty float nz\r\nproperty float s\r\n\
property float t\r\nelement face 1\r\nproperty list uint8 uint32 vertex_index\r\nend_header\r\n\
0 0 0 0 0 1 0 0\r\n1 0 0 0 0 1 1 0\r\n0 1 0 0 0 1 0 1\r\n3 0 1 2\r\n";
        let mesh = parse(text.as_bytes()).unwrap();
        assert_eq!(mesh.normals.unwrap(), vec![Vec3::Z; 3]);
        assert_eq!(mesh.uvs.unwrap()[2], Vec2::new(0.0, 1.0));
    }

    #[test]
    fn bad_files_name_what_is_wrong() {
        let message = |text: &str| format!("{:#}", parse(text.as_bytes()).unwrap_err());
        assert!(message("plx\n").contains("magic"));
        assert!(message("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n").contains("end_header"));
        let bad_number = ASCII.replace("1 1 0 0.5", "1 one 0 0.5");
        let m = message(&bad_number);
        // Line 17 of the file: 14 header lines, then the third vertex.
        assert!(m.contains("line 17") && m.contains("\"one\""), "{m}");
        let bad_index = ASCII.replace("3 0 1 4", "3 0 1 9");
        assert!(message(&bad_index).contains("vertex 9"), "{}", message(&bad_index));
        let short = &binary(false)[..binary(false).len() - 6];
        // The claims fit (a face's list may be empty), so the body is found short while reading.
        assert!(format!("{:#}", parse(short).unwrap_err()).contains("ends early"));
        let truncated = ASCII.replace("0 1\n", "");
        assert!(message(&truncated).contains("ends early"));
    }
}

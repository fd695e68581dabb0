//! Typed property getters on an object element, and `<transform>` chains.
//!
//! The stage before is [`super::xml`] (the resolved element tree); the stage after is whatever
//! builds objects from properties (sensors here, shapes/BSDFs/emitters in the scene loader).
//!
//! A property is a child element with a property tag (`<float name="fov" value="45"/>`). Every
//! getter returns `Ok(None)` when the property is absent, and an error naming `file:line` when
//! it is present but malformed, of the wrong tag, non-finite, or given twice.
//!
//! Transforms follow Mitsuba's `xml.cpp` exactly: the operations of a `<transform>` are
//! applied in document order, each new one multiplied on the LEFT (`M = op · M`), so
//! `<scale/><translate/>` scales first, then translates. Angles are degrees. `<lookat>` builds
//! the columns `[normalize(up × dir), dir × left, dir, origin]` with `dir = normalize(target −
//! origin)`; a missing `up` is taken from Mitsuba's `coordinate_system(dir)`; an `up` parallel to
//! `dir` is an error ("invalid lookat transformation"), as it is in Mitsuba.

use glam::{DMat3, DMat4, DVec3, DVec4};

use super::xml::{Element, PROPERTY_TAGS};
use crate::error::{invalid, Error, ErrorKind, Result};

/// A colour or spectrum property value.
#[derive(Clone, Debug, PartialEq)]
pub enum Color {
    /// `<rgb value="r, g, b"/>` (one value means grey).
    Rgb([f64; 3]),
    /// `<spectrum value="v"/>`: the same value at every wavelength.
    Constant(f64),
    /// `<spectrum value="400:0.1, 700:0.5"/>`: wavelength (nm) : value pairs, increasing.
    Sampled { wavelengths_nm: Vec<f64>, values: Vec<f64> },
    /// `<spectrum filename="…"/>`: a spectrum file (path as written, relative to the scene).
    File(String),
}

/// Parses one number the way Mitsuba's `stof` does (surrounding white space allowed),
/// rejecting NaN and infinities.
pub fn parse_f64(text: &str) -> std::result::Result<f64, Error> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| Error::new(ErrorKind::Invalid, format!("could not parse floating point value \"{text}\"")))?;
    if !v.is_finite() {
        return Err(Error::new(ErrorKind::NonFinite, format!("value \"{text}\" is not finite")));
    }
    Ok(v)
}

/// Splits a list attribute on commas and white space, as Mitsuba's `tokenize` does.
pub fn tokens(text: &str) -> impl Iterator<Item = &str> {
    text.split(|c: char| c == ',' || c.is_whitespace()).filter(|t| !t.is_empty())
}

/// Parses a list of numbers.
pub fn parse_list(text: &str) -> std::result::Result<Vec<f64>, Error> {
    tokens(text).map(parse_f64).collect()
}

impl Element {
    /// The property child named `name` (any property tag), or an error if there are two.
    pub fn property(&self, name: &str) -> Result<Option<&Element>> {
        let mut found: Option<&Element> = None;
        for c in &self.children {
            // The name test first: it rules out almost every child without comparing tags.
            if c.name() == Some(name) && PROPERTY_TAGS.contains(&c.tag.as_str()) {
                if let Some(first) = found {
                    return Err(
                        c.error(invalid(format!("property \"{name}\" is given twice (first at line {})", first.line)))
                    );
                }
                found = Some(c);
            }
        }
        Ok(found)
    }

    fn typed(&self, name: &str, tags: &[&str]) -> Result<Option<&Element>> {
        match self.property(name)? {
            None => Ok(None),
            Some(p) if tags.contains(&p.tag.as_str()) => Ok(Some(p)),
            Some(p) => Err(p.error(invalid(format!(
                "property \"{name}\" must be <{}>, found <{}>",
                tags.join("> or <"),
                p.tag
            )))),
        }
    }

    /// A `<float>` (or `<integer>`, which Mitsuba converts) property.
    pub fn float(&self, name: &str) -> Result<Option<f64>> {
        let Some(p) = self.typed(name, &["float", "integer"])? else { return Ok(None) };
        parse_f64(p.require_attr("value")?).map(Some).map_err(|e| p.error(e))
    }

    /// A `<float>` property with a default.
    pub fn float_or(&self, name: &str, default: f64) -> Result<f64> {
        Ok(self.float(name)?.unwrap_or(default))
    }

    /// An `<integer>` property (a whole number; trailing white space allowed, as in Mitsuba).
    pub fn integer(&self, name: &str) -> Result<Option<i64>> {
        let Some(p) = self.typed(name, &["integer"])? else { return Ok(None) };
        let v = p.require_attr("value")?;
        v.trim().parse().map(Some).map_err(|_| p.error(invalid(format!("could not parse integer value \"{v}\""))))
    }

    /// A `<boolean>` property: `true` or `false`, any case.
    pub fn boolean(&self, name: &str) -> Result<Option<bool>> {
        let Some(p) = self.typed(name, &["boolean"])? else { return Ok(None) };
        let v = p.require_attr("value")?;
        match v.to_ascii_lowercase().as_str() {
            "true" => Ok(Some(true)),
            "false" => Ok(Some(false)),
            _ => {
                Err(p.error(invalid(format!("could not parse boolean value \"{v}\" -- must be \"true\" or \"false\""))))
            }
        }
    }

    /// A `<string>` property.
    pub fn string(&self, name: &str) -> Result<Option<&str>> {
        let Some(p) = self.typed(name, &["string"])? else { return Ok(None) };
        p.require_attr("value").map(Some)
    }

    /// An `<rgb>` or `<spectrum>` property.
    pub fn color(&self, name: &str) -> Result<Option<Color>> {
        let Some(p) = self.typed(name, &["rgb", "spectrum"])? else { return Ok(None) };
        if p.tag == "rgb" {
            let v = p.require_attr("value")?;
            let n = parse_list(v).map_err(|e| p.error(e))?;
            return match n.as_slice() {
                [g] => Ok(Some(Color::Rgb([*g; 3]))),
                [r, g, b] => Ok(Some(Color::Rgb([*r, *g, *b]))),
                _ => Err(p.error(invalid(format!("'rgb' tag requires one or three values (got \"{v}\")")))),
            };
        }
        match (p.attr("value"), p.attr("filename")) {
            (Some(v), None) => {
                let toks: Vec<&str> = tokens(v).collect();
                if toks.len() == 1 && !toks[0].contains(':') {
                    return parse_f64(toks[0]).map(|c| Some(Color::Constant(c))).map_err(|e| p.error(e));
                }
                let (mut wavelengths_nm, mut values) = (Vec::new(), Vec::new());
                for t in toks {
                    let (w, x) = t
                        .split_once(':')
                        .ok_or_else(|| p.error(invalid("invalid spectrum (expected wavelength:value pairs)")))?;
                    wavelengths_nm.push(parse_f64(w).map_err(|e| p.error(e))?);
                    values.push(parse_f64(x).map_err(|e| p.error(e))?);
                }
                Ok(Some(Color::Sampled { wavelengths_nm, values }))
            }
            (None, Some(f)) => Ok(Some(Color::File(f.to_string()))),
            _ => Err(p.error(invalid("'spectrum' tag requires one of \"value\" or \"filename\" attributes"))),
        }
    }

    /// A `<point>` property (x/y/z attributes, default 0, or `value` with 1 or 3 numbers).
    pub fn point(&self, name: &str) -> Result<Option<DVec3>> {
        let Some(p) = self.typed(name, &["point"])? else { return Ok(None) };
        xyz(p, 0.0).map(Some)
    }

    /// A `<vector>` property (as [`Element::point`]).
    pub fn vector(&self, name: &str) -> Result<Option<DVec3>> {
        let Some(p) = self.typed(name, &["vector"])? else { return Ok(None) };
        xyz(p, 0.0).map(Some)
    }

    /// A `<transform>` property composed into one matrix (see the module documentation).
    pub fn transform(&self, name: &str) -> Result<Option<DMat4>> {
        let Some(p) = self.typed(name, &["transform"])? else { return Ok(None) };
        transform_chain(p).map(Some)
    }
}

/// Reads `x`, `y`, `z` (each defaulting to `default`) or `value` (1 or 3 numbers).
fn xyz(e: &Element, default: f64) -> Result<DVec3> {
    if let Some(v) = e.attr("value") {
        if e.attr("x").is_some() || e.attr("y").is_some() || e.attr("z").is_some() {
            return Err(e.error(invalid("can't mix and match \"value\" and \"x\"/\"y\"/\"z\" attributes")));
        }
        let n = parse_list(v).map_err(|x| e.error(x))?;
        return match n.as_slice() {
            [a] => Ok(DVec3::splat(*a)),
            [a, b, c] => Ok(DVec3::new(*a, *b, *c)),
            _ => Err(e.error(invalid(format!("\"value\" attribute must have exactly 1 or 3 elements (got \"{v}\")")))),
        };
    }
    let get = |k: &str| -> Result<f64> {
        match e.attr(k) {
            Some(s) if !s.trim().is_empty() => parse_f64(s).map_err(|x| e.error(x)),
            _ => Ok(default),
        }
    };
    Ok(DVec3::new(get("x")?, get("y")?, get("z")?))
}

/// A named 3-vector attribute (`origin="0, 0, 2"`): exactly three numbers.
fn named_vector(e: &Element, attr: &str) -> Result<DVec3> {
    let v = e.require_attr(attr)?;
    let n = parse_list(v).map_err(|x| e.error(x))?;
    match n.as_slice() {
        [a, b, c] => Ok(DVec3::new(*a, *b, *c)),
        _ => Err(e.error(invalid(format!("\"{attr}\" attribute must have exactly 3 elements (got \"{v}\")")))),
    }
}

/// Composes the operations inside a `<transform>` element: `M = op · M` in document order.
pub fn transform_chain(t: &Element) -> Result<DMat4> {
    let mut m = DMat4::IDENTITY;
    for op in &t.children {
        m = transform_op(op)? * m;
    }
    Ok(m)
}

/// The matrix of one transform operation element.
pub fn transform_op(op: &Element) -> Result<DMat4> {
    let allow = |allowed: &[&str]| -> Result<()> {
        for (k, _) in &op.attributes {
            if !allowed.contains(&k.as_str()) {
                return Err(op.error(invalid(format!("unexpected attribute \"{k}\" in element \"{}\"", op.tag))));
            }
        }
        Ok(())
    };
    match op.tag.as_str() {
        "translate" => {
            allow(&["x", "y", "z", "value"])?;
            Ok(DMat4::from_translation(xyz(op, 0.0)?))
        }
        "scale" => {
            allow(&["x", "y", "z", "value"])?;
            Ok(DMat4::from_scale(xyz(op, 1.0)?))
        }
        "rotate" => {
            allow(&["x", "y", "z", "value", "angle"])?;
            let axis = xyz(op, 0.0)?;
            let angle_deg = parse_f64(op.require_attr("angle")?).map_err(|e| op.error(e))?;
            if axis.length_squared() == 0.0 {
                return Err(op.error(invalid("<rotate> needs a non-zero axis (x, y, z or value)")));
            }
            Ok(rotate(axis, angle_deg))
        }
        "matrix" => {
            allow(&["value"])?;
            let v = op.require_attr("value")?;
            let n = parse_list(v).map_err(|e| op.error(e))?;
            match n.len() {
                // Row-major in the file; glam is column-major, hence the transpose.
                16 => Ok(DMat4::from_cols_slice(&n).transpose()),
                9 => Ok(DMat4::from_mat3(DMat3::from_cols_slice(&n).transpose())),
                k => Err(op.error(invalid(format!("<matrix> expects 16 or 9 values, got {k}")))),
            }
        }
        "lookat" => {
            allow(&["origin", "target", "up"])?;
            let origin = named_vector(op, "origin")?;
            let target = named_vector(op, "target")?;
            let up = if op.attr("up").is_some() { named_vector(op, "up")? } else { DVec3::ZERO };
            look_at(origin, target, up).ok_or_else(|| {
                op.error(invalid(
                    "invalid lookat transformation: target equals origin, or up is parallel to the view direction",
                ))
            })
        }
        other => Err(op.error(invalid(format!(
            "<{other}> cannot occur in a <transform> (expected translate, rotate, scale, matrix or lookat)"
        )))),
    }
}

/// Mitsuba's `Transform4f::rotate(axis, angle)`: a right-handed rotation by `angle_deg` degrees
/// about the normalised `axis`.
pub fn rotate(axis: DVec3, angle_deg: f64) -> DMat4 {
    let a = axis.normalize();
    let (s, c) = angle_deg.to_radians().sin_cos();
    let k = 1.0 - c;
    // Rodrigues' formula, written out row by row as Mitsuba's transform.h does.
    let rows = [
        [a.x * a.x + (1.0 - a.x * a.x) * c, a.x * a.y * k - a.z * s, a.x * a.z * k + a.y * s],
        [a.x * a.y * k + a.z * s, a.y * a.y + (1.0 - a.y * a.y) * c, a.y * a.z * k - a.x * s],
        [a.x * a.z * k - a.y * s, a.y * a.z * k + a.x * s, a.z * a.z + (1.0 - a.z * a.z) * c],
    ];
    DMat4::from_cols(
        DVec4::new(rows[0][0], rows[1][0], rows[2][0], 0.0),
        DVec4::new(rows[0][1], rows[1][1], rows[2][1], 0.0),
        DVec4::new(rows[0][2], rows[1][2], rows[2][2], 0.0),
        DVec4::W,
    )
}

/// Mitsuba's `coordinate_system(n)` (Duff et al. 2017): two unit vectors completing the unit
/// `n` to an orthonormal frame. The first is what `<lookat>` uses when `up` is omitted.
pub fn coordinate_system(n: DVec3) -> (DVec3, DVec3) {
    // dr::sign is +1 for n.z ≥ 0 (including −0), −1 otherwise; mulsign(x, n.z) = x · sign.
    // (Mitsuba's drjit code: s = (mulsign(x²a, z) + 1, mulsign(b, z), mulsign_neg(x, z)),
    // t = (b, sign + y²a, −y).)
    let sign = if n.z >= 0.0 { 1.0 } else { -1.0 };
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (DVec3::new(n.x * n.x * a * sign + 1.0, b * sign, -n.x * sign), DVec3::new(b, sign + n.y * n.y * a, -n.y))
}

/// Mitsuba's `Transform4f::look_at`: columns `[left, new_up, dir, origin]` with `dir =
/// normalize(target − origin)`, `left = normalize(up × dir)`, `new_up = dir × left`. A zero
/// `up` means "any": `coordinate_system(dir).0`. `None` when the frame is degenerate (the
/// case Mitsuba reports as an invalid lookat transformation).
pub fn look_at(origin: DVec3, target: DVec3, up: DVec3) -> Option<DMat4> {
    let dir = (target - origin).normalize();
    if !dir.is_finite() {
        return None;
    }
    let up = if up.length_squared() == 0.0 { coordinate_system(dir).0 } else { up };
    let left = up.cross(dir).normalize();
    if !left.is_finite() {
        return None;
    }
    let new_up = dir.cross(left);
    Some(DMat4::from_cols(left.extend(0.0), new_up.extend(0.0), dir.extend(0.0), origin.extend(1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mitsuba::xml::parse_str;
    use std::path::Path;

    fn sensor(body: &str) -> Element {
        let text = format!("<scene version=\"3.0.0\">\n<sensor type=\"perspective\">\n{body}\n</sensor>\n</scene>");
        parse_str(&text, Path::new("t.xml"), &[]).unwrap().root.children.remove(0)
    }

    fn close(a: DMat4, b: DMat4, tol: f64) -> bool {
        a.to_cols_array().iter().zip(b.to_cols_array()).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn ops_compose_left_in_document_order() {
        // scale then translate: p ↦ T·S·p, so (1,0,0) ↦ (2,0,0) + (0,5,0).
        let s = sensor("<transform name=\"to_world\"><scale value=\"2\"/><translate y=\"5\"/></transform>");
        let m = s.transform("to_world").unwrap().unwrap();
        assert_eq!(m.transform_point3(DVec3::X), DVec3::new(2.0, 5.0, 0.0));
    }

    #[test]
    fn rotate_is_right_handed_degrees() {
        // +90° about z takes +x to +y.
        let m = rotate(DVec3::Z, 90.0);
        assert!((m.transform_vector3(DVec3::X) - DVec3::Y).length() < 1e-15);
        let m2 = rotate(DVec3::new(0.0, 0.0, 7.0), 90.0);
        assert!(close(m, m2, 1e-15));
    }

    #[test]
    fn matrix_is_row_major() {
        let s =
            sensor("<transform name=\"to_world\"><matrix value=\"1 0 0 7  0 1 0 8  0 0 1 9  0 0 0 1\"/></transform>");
        let m = s.transform("to_world").unwrap().unwrap();
        assert_eq!(m.w_axis, DVec4::new(7.0, 8.0, 9.0, 1.0));
    }

    #[test]
    fn lookat_matches_the_measured_convention() {
        // README of fixtures/mitsuba: columns [normalize(up × fwd), fwd × left, fwd, o].
        let m = look_at(DVec3::new(0.0, 0.0, 2.0), DVec3::ZERO, DVec3::Y).unwrap();
        assert!((m.z_axis.truncate() - DVec3::NEG_Z).length() < 1e-15);
        assert!((m.x_axis.truncate() - DVec3::NEG_X).length() < 1e-15, "left = up × fwd = y × −z = −x");
        assert!((m.y_axis.truncate() - DVec3::Y).length() < 1e-15);
        assert!(look_at(DVec3::ZERO, DVec3::Y, DVec3::Y).is_none());
        let free = look_at(DVec3::ZERO, DVec3::new(0.3, -0.2, 0.9), DVec3::ZERO).unwrap();
        assert!((free.x_axis.truncate().dot(free.z_axis.truncate())).abs() < 1e-15);
    }

    #[test]
    fn coordinate_system_is_orthonormal_at_the_poles() {
        for n in [DVec3::Z, DVec3::NEG_Z, DVec3::new(1.0, 2.0, -3.0).normalize()] {
            let (s, t) = coordinate_system(n);
            for (a, b) in [(s, t), (s, n), (t, n)] {
                assert!(a.dot(b).abs() < 1e-15);
            }
            assert!((s.length() - 1.0).abs() < 1e-15 && (t.length() - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn getters_and_their_errors() {
        let s = sensor(
            "<float name=\"fov\" value=\"45\"/>\n<integer name=\"n\" value=\"3 \"/>\n\
             <boolean name=\"b\" value=\"TRUE\"/>\n\
             <rgb name=\"c\" value=\"0.5\"/>\n<spectrum name=\"k\" value=\"400:1, 700:2\"/>\n\
             <point name=\"p\" x=\"1\" z=\"3\"/>\n\
             <string name=\"fov_axis\" value=\"x\"/>\n<float name=\"bad\" value=\"abc\"/>\n\
             <float name=\"nan\" value=\"nan\"/>",
        );
        assert_eq!(s.float("fov").unwrap(), Some(45.0));
        assert_eq!(s.float("n").unwrap(), Some(3.0));
        assert_eq!(s.integer("n").unwrap(), Some(3));
        assert_eq!(s.boolean("b").unwrap(), Some(true));
        assert_eq!(s.color("c").unwrap(), Some(Color::Rgb([0.5; 3])));
        assert_eq!(
            s.color("k").unwrap(),
            Some(Color::Sampled { wavelengths_nm: vec![400.0, 700.0], values: vec![1.0, 2.0] })
        );
        assert_eq!(s.point("p").unwrap(), Some(DVec3::new(1.0, 0.0, 3.0)));
        assert_eq!(s.string("fov_axis").unwrap(), Some("x"));
        assert_eq!(s.float("absent").unwrap(), None);
        let e = s.float("bad").unwrap_err();
        assert_eq!((e.line(), e.file()), (Some(10), Some(Path::new("t.xml"))));
        assert_eq!(s.float("nan").unwrap_err().kind(), ErrorKind::NonFinite);
        let e = s.integer("fov").unwrap_err();
        assert!(e.to_string().contains("must be <integer>"), "{e}");
    }
}

//! JSON text the way pose files are read by people: objects one key a line, arrays of numbers
//! (matrix rows, vectors) on one line. `serde_json`'s pretty printer puts every number on its
//! own line, which makes a million-camera file several times larger and slower to write.

use std::fmt::Write as _;

use serde_json::Value;

/// `v` as indented JSON text with numeric arrays inline, ending in a newline.
pub fn to_string(v: &Value) -> String {
    let mut out = String::new();
    write_value(v, 0, &mut out);
    out.push('\n');
    out
}

fn write_value(v: &Value, depth: usize, out: &mut String) {
    match v {
        Value::Object(map) if !map.is_empty() => {
            out.push_str("{\n");
            for (i, (k, x)) in map.iter().enumerate() {
                indent(depth + 1, out);
                // Keys and strings go through serde_json for correct escaping.
                out.push_str(&serde_json::to_string(k).expect("strings serialise"));
                out.push_str(": ");
                write_value(x, depth + 1, out);
                if i + 1 < map.len() {
                    out.push(',');
                }
                out.push('\n');
            }
            indent(depth, out);
            out.push('}');
        }
        Value::Array(items) if !items.is_empty() && !items.iter().all(Value::is_number) => {
            out.push_str("[\n");
            for (i, x) in items.iter().enumerate() {
                indent(depth + 1, out);
                write_value(x, depth + 1, out);
                if i + 1 < items.len() {
                    out.push(',');
                }
                out.push('\n');
            }
            indent(depth, out);
            out.push(']');
        }
        Value::Array(items) => {
            out.push('[');
            for (i, x) in items.iter().enumerate() {
                if i > 0 {
                    out.push_str(", ");
                }
                let _ = write!(out, "{x}");
            }
            out.push(']');
        }
        other => {
            let _ = write!(out, "{other}");
        }
    }
}

/// Appends a JSON string literal.
pub fn push_str_literal(out: &mut String, s: &str) {
    out.push_str(&serde_json::to_string(s).expect("strings serialise"));
}

/// Appends a row-major 4×4 matrix as four inline rows (`[[..], [..], [..], [..]]`). Rust's
/// `{}` prints the shortest text that reads back as the same f64, never an exponent, so it
/// is valid JSON for the finite values poses hold.
pub fn push_matrix(out: &mut String, m: &glam::DMat4) {
    out.push('[');
    for r in 0..4 {
        let row = m.row(r);
        let _ = write!(out, "{}[{}, {}, {}, {}]", if r > 0 { ", " } else { "" }, row.x, row.y, row.z, row.w);
    }
    out.push(']');
}

fn indent(depth: usize, out: &mut String) {
    for _ in 0..depth {
        out.push_str("  ");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_inlines_numeric_arrays() {
        let v = serde_json::json!({"a": [[1.0, 2.5], [3, -4e-300]], "b\"": "x\ny", "c": [], "d": {}, "e": [{"f": 1}]});
        let s = to_string(&v);
        assert!(s.contains("[1.0, 2.5]"), "{s}");
        assert_eq!(serde_json::from_str::<Value>(&s).unwrap(), v);
    }
}

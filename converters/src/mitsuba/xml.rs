//! Mitsuba XML → an element tree that remembers where every element came from.
//!
//! This is the first stage of reading a Mitsuba scene: well-formed XML in, a plain tree of
//! [`Element`]s out, with Mitsuba's document-level rules already applied, as its own loader
//! (`src/core/xml.cpp`) applies them:
//! - the root element must carry `version="major.minor.patch"`;
//! - files older than 2.0.0 are upgraded in memory: `name` attributes go from camelCase to
//!   snake_case with Mitsuba's exact rule (`toWorld` → `to_world`, `intIOR` → `int_ior`),
//!   `<lookAt>` becomes `<lookat>`, ids with a leading underscore are renamed, and a diffuse
//!   BSDF's `diffuse_reflectance` becomes `reflectance`; files of version ≥ 2.0.0 that still use
//!   camelCase property names are rejected, as Mitsuba rejects them (with a hint);
//! - `$name` parameters follow Mitsuba 3's parser (`src/core/parser.cpp`, checked against the
//!   real Mitsuba 3.9.1 in `tests/cli/scene.rs`): the caller's overrides (`-D name=value`) come
//!   first; a `<default name value>` adds `$name` only when no override or earlier default
//!   defined it, and only for the elements after it; every attribute is substituted in
//!   document order, longest names first (so `$res` does not eat the start of `$resx`); `\$`
//!   escapes a dollar sign; a `$name` left over is an error naming it; and an override the file
//!   never references is an error too ("unused parameter", as Mitsuba reports it), unless the
//!   caller asks for [`parse_file_allowing_unused`] because it hands the same overrides to
//!   several files;
//! - `<include filename>` is resolved relative to the including file; an included `<scene>`
//!   has its children spliced in place of the `<include>`.
//!
//! The stage after is [`super::props`] (typed property getters and transform chains) and
//! [`super::sensor`]; the scene loader of the `scene2nerf` crate builds shapes, BSDFs and
//! emitters from the same tree.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;

use crate::error::{invalid, missing, Error, ErrorKind, Result};

/// Mitsuba's limit on nested `<include>`s.
const MAX_INCLUDE_DEPTH: usize = 15;

/// The tags that hold one property value (Mitsuba's property tags); `name` identifies them.
pub const PROPERTY_TAGS: [&str; 9] =
    ["boolean", "integer", "float", "string", "point", "vector", "rgb", "spectrum", "transform"];

/// One XML element after substitution, upgrade and include splicing.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    /// The tag name (`scene`, `sensor`, `float`, `lookat`, …), after upgrading.
    pub tag: String,
    /// The attributes in document order, values unescaped and `$parameters` substituted.
    pub attributes: Vec<(String, String)>,
    /// Child elements in document order (comments and whitespace dropped).
    pub children: Vec<Element>,
    /// The file this element was read from (an included file for spliced elements).
    pub file: Arc<PathBuf>,
    /// The 1-based line of the element's `<`.
    pub line: usize,
    /// The element's bytes in its file: from `<` to the end of `/>` or of its closing tag.
    pub span: Range<usize>,
}

/// A parsed Mitsuba scene file.
#[derive(Clone, Debug)]
pub struct Document {
    /// The root element (normally `<scene>`), includes spliced in.
    pub root: Element,
    /// The version the root declared (before upgrading).
    pub version: Version,
    /// The file's text, for writers that copy unchanged parts of it (see [`Element::span`]).
    pub text: Arc<str>,
    /// The file the document was read from.
    pub path: Arc<PathBuf>,
    /// The caller's overrides the file never referenced (empty unless parsed with
    /// [`parse_file_allowing_unused`]).
    pub unused_overrides: Vec<String>,
}

/// A scene file's `version` attribute.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Version {
    pub major: u32,
    pub minor: u32,
    pub patch: u32,
}

impl Version {
    /// Parses `major.minor.patch` (three parts, as Mitsuba requires).
    pub fn parse(text: &str) -> Option<Version> {
        let parts: Vec<&str> = text.split(|c: char| c == '.' || c.is_whitespace()).filter(|p| !p.is_empty()).collect();
        if parts.len() != 3 {
            return None;
        }
        Some(Version { major: parts[0].parse().ok()?, minor: parts[1].parse().ok()?, patch: parts[2].parse().ok()? })
    }
}

impl std::fmt::Display for Version {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

impl Element {
    /// The value of attribute `name`, if present.
    pub fn attr(&self, name: &str) -> Option<&str> {
        self.attributes.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }

    /// The value of attribute `name`, or an error naming this element.
    pub fn require_attr(&self, name: &str) -> Result<&str> {
        self.attr(name).ok_or_else(|| self.error(missing(format!("<{}> needs a \"{name}\" attribute", self.tag))))
    }

    /// The `name` attribute (property name, or an object's slot name).
    pub fn name(&self) -> Option<&str> {
        self.attr("name")
    }

    /// The `id` attribute.
    pub fn id(&self) -> Option<&str> {
        self.attr("id")
    }

    /// The `type` attribute (the plugin of an object element).
    pub fn kind(&self) -> Option<&str> {
        self.attr("type")
    }

    /// `file:line`, for messages.
    pub fn location(&self) -> String {
        format!("{}:{}", self.file.display(), self.line)
    }

    /// Attaches this element's file and line to `err` (unless it already has a location).
    pub fn error(&self, err: Error) -> Error {
        err.in_file(self.file.as_path()).at_line(self.line)
    }

    /// Child elements with tag `tag`, in document order.
    pub fn children_tagged<'a>(&'a self, tag: &'a str) -> impl Iterator<Item = &'a Element> + 'a {
        self.children.iter().filter(move |c| c.tag == tag)
    }

    /// The first child with tag `tag`.
    pub fn child_tagged(&self, tag: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.tag == tag)
    }

    /// Every element of the subtree (self first), depth first in document order.
    pub fn descendants(&self) -> Vec<&Element> {
        fn walk<'a>(e: &'a Element, out: &mut Vec<&'a Element>) {
            out.push(e);
            for c in &e.children {
                walk(c, out);
            }
        }
        let mut out = Vec::new();
        walk(self, &mut out);
        out
    }
}

/// Reads and resolves the Mitsuba scene at `path`.
///
/// `overrides` are `$name` values from the caller (Mitsuba's `-D name=value`); they take
/// precedence over the file's `<default>`s, and each must be referenced by the file.
pub fn parse_file(path: &Path, overrides: &[(String, String)]) -> Result<Document> {
    let doc = parse_file_allowing_unused(path, overrides)?;
    check_all_used(&doc, overrides)?;
    Ok(doc)
}

/// Like [`parse_file`], but an override the file does not reference is only recorded in
/// [`Document::unused_overrides`]: for a caller that gives the same overrides to several files
/// (a scene and a pose file) and requires each to be used by one of them.
pub fn parse_file_allowing_unused(path: &Path, overrides: &[(String, String)]) -> Result<Document> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e, "reading Mitsuba scene"))?;
    parse_str_allowing_unused(&text, path, overrides)
}

/// Like [`parse_file`] on text already in memory; `path` names it in messages and is the base
/// for relative `<include>`s.
pub fn parse_str(text: &str, path: &Path, overrides: &[(String, String)]) -> Result<Document> {
    let doc = parse_str_allowing_unused(text, path, overrides)?;
    check_all_used(&doc, overrides)?;
    Ok(doc)
}

/// Mitsuba's `-D NAME=VALUE` arguments as `(name, value)` pairs: split at the first `=`, the
/// name taken as written (Mitsuba does not trim it) and non-empty. A name given twice is an
/// error: Mitsuba would substitute the first and reject the second as unused.
pub fn parse_defines(defines: &[String]) -> Result<Vec<(String, String)>> {
    let mut out: Vec<(String, String)> = Vec::with_capacity(defines.len());
    for d in defines {
        let Some((name, value)) = d.split_once('=') else {
            return Err(invalid(format!("-D {d:?}: expected NAME=VALUE (as mitsuba -D key=value)")));
        };
        if name.is_empty() {
            return Err(invalid(format!("-D {d:?}: the parameter name before '=' is empty")));
        }
        if out.iter().any(|(n, _)| n == name) {
            return Err(invalid(format!("-D {name}=…: the parameter is given twice")));
        }
        out.push((name.to_string(), value.to_string()));
    }
    Ok(out)
}

/// The error for overrides `doc` never referenced, as Mitsuba's "unused parameters".
fn check_all_used(doc: &Document, overrides: &[(String, String)]) -> Result<()> {
    if doc.unused_overrides.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = overrides
        .iter()
        .filter(|(n, _)| doc.unused_overrides.contains(n))
        .map(|(n, v)| format!("-D {n}={v}"))
        .collect();
    Err(invalid(format!(
        "unused parameter{} {}: the file never references {} (Mitsuba rejects unused parameters)",
        if list.len() == 1 { "" } else { "s" },
        list.join(", "),
        doc.unused_overrides.iter().map(|n| format!("${n}")).collect::<Vec<_>>().join(", ")
    ))
    .in_file(doc.path.as_path()))
}

/// One `$name` the substitution knows: an override or a `<default>`.
#[derive(Clone, Debug)]
struct Param {
    name: String,
    value: String,
    /// Referenced at least once; defaults count as used, as in Mitsuba.
    used: bool,
}

fn parse_str_allowing_unused(text: &str, path: &Path, overrides: &[(String, String)]) -> Result<Document> {
    parse_str_within(text, path, overrides, crate::limits::XML_BYTES.value()?)
}

/// [`parse_str_allowing_unused`] with a given bound on the bytes the document expands to.
fn parse_str_within(text: &str, path: &Path, overrides: &[(String, String)], max_bytes: u64) -> Result<Document> {
    let file = Arc::new(path.to_path_buf());
    let mut root = parse_tree(text, &file)?;
    let version_text = root.attr("version").ok_or_else(|| {
        root.error(missing(format!(
            "missing version attribute in root element <{}> (Mitsuba requires e.g. version=\"3.0.0\")",
            root.tag
        )))
    })?;
    let version = Version::parse(version_text)
        .ok_or_else(|| root.error(invalid(format!("could not parse version number \"{version_text}\""))))?;
    upgrade_tree(&mut root, version)?;
    let mut params: Vec<Param> =
        overrides.iter().map(|(n, v)| Param { name: n.clone(), value: v.clone(), used: false }).collect();
    let mut budget = Budget::new(text.len(), max_bytes)?;
    let (root_tag, root_line) = (root.tag.clone(), root.line);
    let mut resolved = Vec::with_capacity(1);
    resolve(root, &mut params, 0, 1, &mut budget, &mut resolved)?;
    // A root `<include>` is replaced by what its file holds: the children of an included
    // `<scene>` (possibly none, or several) or that file's own root element.
    if resolved.len() != 1 {
        return Err(Error::new(
            ErrorKind::Invalid,
            format!(
                "the root element <{root_tag}> resolves to {} elements, but a scene file needs exactly one root \
                 (a root <include> must name a file whose root is a single element other than <scene>)",
                resolved.len()
            ),
        )
        .in_file(file.as_path())
        .at_line(root_line));
    }
    let unused_overrides = params.iter().filter(|p| !p.used).map(|p| p.name.clone()).collect();
    let root = resolved.remove(0);
    Ok(Document { root, version, text: Arc::from(text), path: file, unused_overrides })
}

/// What one document may expand to ([`crate::limits::XML_DEPTH`] and
/// [`crate::limits::XML_BYTES`]): includes can be read many times over (a file that includes
/// another twice, 15 levels deep, reads it 2^15 times) and `$parameters` can multiply text, so
/// both are counted as the tree is resolved.
struct Budget {
    bytes: u64,
    max_bytes: u64,
    max_depth: u64,
}

impl Budget {
    fn new(first_file_bytes: usize, max_bytes: u64) -> Result<Budget> {
        let mut budget = Budget { bytes: 0, max_bytes, max_depth: crate::limits::XML_DEPTH.value()? };
        budget.spend(first_file_bytes as u64)?;
        Ok(budget)
    }

    /// Bytes still allowed.
    fn left(&self) -> u64 {
        self.max_bytes.saturating_sub(self.bytes)
    }

    fn spend(&mut self, bytes: u64) -> Result<()> {
        self.bytes = self.bytes.saturating_add(bytes);
        crate::limits::XML_BYTES.check_with(
            self.bytes,
            self.max_bytes,
            "the scene with its includes and parameters",
        )?;
        Ok(())
    }
}

/// Well-formed XML → raw element tree (no substitution yet).
fn parse_tree(text: &str, file: &Arc<PathBuf>) -> Result<Element> {
    let lines = LineIndex::new(text);
    let mut reader = Reader::from_str(text);
    reader.config_mut().check_end_names = true;
    let at = |pos: u64| lines.line(pos as usize);
    let syntax = |msg: String, pos: u64| Error::new(ErrorKind::Syntax, msg).in_file(file.as_path()).at_line(at(pos));

    let mut stack: Vec<Element> = Vec::new();
    let mut root: Option<Element> = None;
    loop {
        let start = reader.buffer_position();
        let event = reader.read_event().map_err(|e| syntax(format!("malformed XML: {e}"), reader.error_position()))?;
        match event {
            Event::Start(e) | Event::Empty(e) if root.is_some() => {
                let _ = e;
                return Err(syntax("more than one root element".into(), start));
            }
            Event::Start(e) => {
                let elem = start_element(&e, &reader, file, at(start), start as usize)?;
                // The passes over the tree recurse, so its depth is bounded where it is built.
                crate::limits::XML_DEPTH
                    .check(stack.len() as u64 + 1, format!("<{}>", elem.tag))
                    .map_err(|err| elem.error(err.into()))?;
                stack.push(elem);
            }
            Event::Empty(e) => {
                let mut elem = start_element(&e, &reader, file, at(start), start as usize)?;
                elem.span.end = reader.buffer_position() as usize;
                match stack.last_mut() {
                    Some(parent) => parent.children.push(elem),
                    None => root = Some(elem),
                }
            }
            Event::End(_) => {
                let mut elem = stack.pop().expect("quick-xml checks end names");
                elem.span.end = reader.buffer_position() as usize;
                match stack.last_mut() {
                    Some(parent) => parent.children.push(elem),
                    None => root = Some(elem),
                }
            }
            Event::Text(t) => {
                let raw = t.decode().map_err(|e| syntax(format!("text is not UTF-8: {e}"), start))?;
                if !raw.trim().is_empty() {
                    let shown: String = raw.trim().chars().take(40).collect();
                    return Err(syntax(
                        format!("unexpected text content \"{shown}\" (Mitsuba XML holds values in attributes)"),
                        start,
                    ));
                }
            }
            Event::CData(_) | Event::GeneralRef(_) => {
                return Err(syntax(
                    "unexpected content (CDATA or an entity reference outside an attribute)".into(),
                    start,
                ));
            }
            Event::Comment(_) | Event::Decl(_) | Event::PI(_) | Event::DocType(_) => {}
            Event::Eof => break,
        }
    }
    if let Some(open) = stack.last() {
        return Err(open.error(Error::new(ErrorKind::Syntax, format!("malformed XML: <{}> is never closed", open.tag))));
    }
    root.ok_or_else(|| Error::new(ErrorKind::Syntax, "no root element (empty file?)").in_file(file.as_path()))
}

fn start_element(
    e: &BytesStart,
    reader: &Reader<&[u8]>,
    file: &Arc<PathBuf>,
    line: usize,
    start: usize,
) -> Result<Element> {
    let err = |msg: String| Error::new(ErrorKind::Syntax, msg).in_file(file.as_path()).at_line(line);
    let tag = std::str::from_utf8(e.name().as_ref()).map_err(|_| err("tag name is not UTF-8".into()))?.to_string();
    let mut attributes = Vec::new();
    for attr in e.attributes() {
        let attr = attr.map_err(|a| err(format!("malformed attribute in <{tag}>: {a}")))?;
        let key =
            std::str::from_utf8(attr.key.as_ref()).map_err(|_| err("attribute name is not UTF-8".into()))?.to_string();
        let value = attr
            .decode_and_unescape_value(reader.decoder())
            .map_err(|x| err(format!("malformed value of attribute \"{key}\" in <{tag}>: {x}")))?
            .into_owned();
        attributes.push((key, value));
    }
    Ok(Element { tag, attributes, children: Vec::new(), file: file.clone(), line, span: start..start })
}

/// Byte offset → 1-based line number.
struct LineIndex {
    newlines: Vec<usize>,
}

impl LineIndex {
    fn new(text: &str) -> LineIndex {
        LineIndex { newlines: text.bytes().enumerate().filter(|(_, b)| *b == b'\n').map(|(i, _)| i).collect() }
    }

    fn line(&self, offset: usize) -> usize {
        // Number of newlines strictly before `offset`, plus one.
        self.newlines.partition_point(|&n| n < offset) + 1
    }
}

/// Mitsuba's camelCase → snake_case rule for pre-2.0 files, reproduced exactly (including its
/// quirk of not inspecting the character right after a run of capitals: `aBcD` → `a_bcD`).
pub fn upgrade_name(name: &str) -> String {
    let mut s: Vec<u8> = name.bytes().collect();
    let mut i = 0;
    while i + 1 < s.len() {
        if s[i].is_ascii_lowercase() && s[i + 1].is_ascii_uppercase() {
            s.insert(i + 1, b'_');
            i += 2;
            while i < s.len() && s[i].is_ascii_uppercase() {
                s[i] = s[i].to_ascii_lowercase();
                i += 1;
            }
        }
        i += 1;
    }
    String::from_utf8(s).expect("ASCII edits keep UTF-8 valid")
}

/// True when `name` would be changed by the pre-2.0 upgrade (a lowercase letter followed by an
/// uppercase one).
fn is_camel_case(name: &str) -> bool {
    name.as_bytes().windows(2).any(|w| w[0].is_ascii_lowercase() && w[1].is_ascii_uppercase())
}

/// Applies the in-memory version upgrade to a whole subtree (the root and everything in it),
/// or, for files of version ≥ 2.0.0, rejects the old spellings Mitsuba 3 rejects.
fn upgrade_tree(root: &mut Element, version: Version) -> Result<()> {
    let old = version < Version { major: 2, minor: 0, patch: 0 };
    fn walk(e: &mut Element, old: bool, parent_is_diffuse: bool) -> Result<()> {
        if old {
            if e.tag == "lookAt" {
                e.tag = "lookat".into();
            }
            if e.tag != "default" {
                for (k, v) in e.attributes.iter_mut() {
                    if k == "name" {
                        *v = upgrade_name(v);
                    }
                }
            }
            for (k, v) in e.attributes.iter_mut() {
                if k == "id" && v.starts_with('_') {
                    *v = format!("ID{v}__UPGR");
                }
            }
            if parent_is_diffuse && e.name() == Some("diffuse_reflectance") {
                for (k, v) in e.attributes.iter_mut() {
                    if k == "name" {
                        *v = "reflectance".into();
                    }
                }
            }
        } else {
            if e.tag == "lookAt" {
                return Err(e.error(invalid(
                    "unexpected tag <lookAt>: version ≥ 2.0.0 files spell it <lookat> (declare version=\"0.6.0\" to \
                        have old files upgraded)",
                )));
            }
            if PROPERTY_TAGS.contains(&e.tag.as_str()) {
                if let Some(name) = e.name().filter(|n| is_camel_case(n) && !n.starts_with('$')) {
                    return Err(e.error(invalid(format!(
                        "property name \"{name}\" is camelCase, which Mitsuba 3 rejects in a version ≥ 2.0.0 file; \
                         write \"{}\" (or declare version=\"0.6.0\" to have the file upgraded)",
                        upgrade_name(name)
                    ))));
                }
            }
        }
        let diffuse = e.tag == "bsdf" && e.kind() == Some("diffuse");
        for c in e.children.iter_mut() {
            walk(c, old, diffuse)?;
        }
        Ok(())
    }
    walk(root, old, false)
}

/// Substitutes `$parameters`, records `<default>`s and splices `<include>`s, in document order.
///
/// `depth` counts nested includes; `nesting` is the element's depth in the resolved tree (the
/// root is 1), which includes can deepen beyond what one file's parse allowed.
fn resolve(
    mut e: Element,
    params: &mut Vec<Param>,
    depth: usize,
    nesting: u64,
    budget: &mut Budget,
    out: &mut Vec<Element>,
) -> Result<()> {
    if nesting > budget.max_depth {
        let err = crate::limits::XML_DEPTH.check(nesting, format!("<{}> with its includes spliced in", e.tag));
        return Err(e.error(err.err().map_or_else(|| invalid("nesting too deep"), Error::from)));
    }
    let grown = substitute(&mut e, params, budget.bytes, budget.left())?;
    budget.spend(grown).map_err(|err| e.error(err))?;
    match e.tag.as_str() {
        "default" => {
            let name = e.require_attr("name")?.to_string();
            let value = e.require_attr("value")?.to_string();
            if name.is_empty() {
                return Err(e.error(invalid("<default>: name must be non-empty")));
            }
            if !params.iter().any(|p| p.name == name) {
                params.push(Param { name, value, used: true });
            }
            out.push(e);
        }
        "include" => {
            if depth >= MAX_INCLUDE_DEPTH {
                return Err(e.error(invalid(format!("exceeded the <include> recursion limit of {MAX_INCLUDE_DEPTH}"))));
            }
            let filename = e.require_attr("filename")?;
            let base = e.file.parent().unwrap_or(Path::new(""));
            let path = if Path::new(filename).is_absolute() { PathBuf::from(filename) } else { base.join(filename) };
            let text = std::fs::read_to_string(&path).map_err(|err| {
                e.error(Error::new(ErrorKind::Io, format!("included file \"{}\": {err}", path.display())))
            })?;
            budget.spend(text.len() as u64).map_err(|err| e.error(err))?;
            let file = Arc::new(path);
            let mut inc = parse_tree(&text, &file)?;
            if inc.tag == "scene" {
                if let Some(v) = inc.attr("version") {
                    let version = Version::parse(v)
                        .ok_or_else(|| inc.error(invalid(format!("could not parse version number \"{v}\""))))?;
                    upgrade_tree(&mut inc, version)?;
                }
                for c in inc.children {
                    resolve(c, params, depth + 1, nesting, budget, out)?;
                }
            } else {
                let v = inc.attr("version").ok_or_else(|| {
                    inc.error(missing(format!(
                        "missing version attribute in root element <{}> of an included file",
                        inc.tag
                    )))
                })?;
                let version = Version::parse(v)
                    .ok_or_else(|| inc.error(invalid(format!("could not parse version number \"{v}\""))))?;
                upgrade_tree(&mut inc, version)?;
                resolve(inc, params, depth + 1, nesting, budget, out)?;
            }
        }
        _ => {
            let children = std::mem::take(&mut e.children);
            let mut resolved = Vec::with_capacity(children.len());
            for c in children {
                resolve(c, params, depth, nesting + 1, budget, &mut resolved)?;
            }
            e.children = resolved;
            out.push(e);
        }
    }
    Ok(())
}

/// Replaces `$name` in every attribute value as Mitsuba does: longest names first (so `$res`
/// does not eat the start of `$resx`), each occurrence once, scanning on after the inserted
/// value; `\$` is an escaped dollar sign, kept as `$`; any other `$` left over is an
/// undefined parameter. Returns the bytes of the substituted values; a value that would take
/// the document's bytes (`used` so far) beyond [`crate::limits::XML_BYTES`] is an error before it
/// is built (parameters whose values repeat other parameters multiply text).
fn substitute(e: &mut Element, params: &mut [Param], used: u64, max_bytes: u64) -> Result<u64> {
    if !e.attributes.iter().any(|(_, v)| v.contains('$')) {
        return Ok(0);
    }
    let mut grown = 0u64;
    // A stable sort: among names of one length, overrides (in the order given) come before
    // defaults (in document order), which is where Mitsuba inserts them.
    let mut order: Vec<usize> = (0..params.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(params[i].name.len()));
    let (file, line) = (e.file.clone(), e.line);
    for (key, value) in e.attributes.iter_mut() {
        if !value.contains('$') {
            continue;
        }
        let mut v = value.clone();
        for &i in &order {
            let needle = format!("${}", params[i].name);
            if !v.contains(&needle) {
                continue;
            }
            // Built in one pass (not replaced in place), so many occurrences cost linear time.
            let mut out = String::with_capacity(v.len());
            let mut rest = v.as_str();
            while let Some(found) = rest.find(&needle) {
                let before =
                    if found > 0 { rest.as_bytes()[found - 1] } else { out.as_bytes().last().copied().unwrap_or(0) };
                out.push_str(&rest[..found]);
                rest = &rest[found + needle.len()..];
                if before == b'\\' {
                    out.push_str(&needle);
                    continue;
                }
                let after = (out.len() + params[i].value.len() + rest.len()) as u64;
                if grown.saturating_add(after) > max_bytes {
                    let total = used.saturating_add(grown).saturating_add(after);
                    let context = format!("attribute {key} after substituting ${}", params[i].name);
                    if let Err(err) =
                        crate::limits::XML_BYTES.check_with(total, used.saturating_add(max_bytes), context)
                    {
                        return Err(Error::from(err).in_file(file.as_path()).at_line(line));
                    }
                }
                out.push_str(&params[i].value);
                params[i].used = true;
            }
            out.push_str(rest);
            v = out;
        }
        let bytes = v.as_bytes();
        if let Some(at) = (0..bytes.len()).find(|&i| bytes[i] == b'$' && (i == 0 || bytes[i - 1] != b'\\')) {
            let name: String = v[at + 1..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
            return Err(invalid(format!(
                "undefined parameter ${name} in attribute {key}=\"{value}\" (define it with \
                 <default name=\"{name}\" value=\"..\"/> or pass -D {name}=VALUE)"
            ))
            .in_file(file.as_path())
            .at_line(line));
        }
        let v = v.replace("\\$", "$");
        grown = grown.saturating_add(v.len() as u64);
        *value = v;
    }
    Ok(grown)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Document> {
        parse_str(text, Path::new("mem.xml"), &[])
    }

    #[test]
    fn upgrade_names_follow_mitsuba() {
        assert_eq!(upgrade_name("toWorld"), "to_world");
        assert_eq!(upgrade_name("fovAxis"), "fov_axis");
        assert_eq!(upgrade_name("sampleCount"), "sample_count");
        assert_eq!(upgrade_name("intIOR"), "int_ior");
        assert_eq!(upgrade_name("already_snake"), "already_snake");
        // Mitsuba's loop skips the character after a run of capitals.
        assert_eq!(upgrade_name("aBcD"), "a_bcD");
    }

    #[test]
    fn lines_spans_and_attributes() {
        let text = "<scene version=\"3.0.0\">\n  <!-- c -->\n  <float name=\"a\" value=\"1&amp;\"/>\n  <shape \
            type=\"obj\">\n  </shape>\n</scene>\n";
        let doc = parse(text).unwrap();
        let f = &doc.root.children[0];
        assert_eq!((f.tag.as_str(), f.line), ("float", 3));
        assert_eq!(f.attr("value"), Some("1&"));
        assert_eq!(&text[f.span.clone()], "<float name=\"a\" value=\"1&amp;\"/>");
        let s = &doc.root.children[1];
        assert_eq!(&text[s.span.clone()], "<shape type=\"obj\">\n  </shape>");
        assert_eq!(s.line, 4);
    }

    #[test]
    fn defaults_overrides_and_longest_name_first() {
        let text = r#"<scene version="3.0.0">
            <default name="res" value="32"/>
            <default name="resx" value="64"/>
            <integer name="w" value="$resx"/>
            <integer name="h" value="$res"/>
        </scene>"#;
        let doc = parse(text).unwrap();
        assert_eq!(doc.root.children[2].attr("value"), Some("64"));
        assert_eq!(doc.root.children[3].attr("value"), Some("32"));
        let doc = parse_str(text, Path::new("m.xml"), &[("res".into(), "8".into())]).unwrap();
        assert_eq!(doc.root.children[3].attr("value"), Some("8"));
    }

    /// Each case was run through the real Mitsuba 3.9.1 (`mi.load_file(path, **params)` and
    /// `mitsuba -D`); the expected outcomes are what it did.
    #[test]
    fn parameter_rules_follow_mitsuba() {
        let o = |pairs: &[(&str, &str)]| pairs.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect::<Vec<_>>();
        let value = |text: &str, overrides: &[(String, String)]| {
            parse_str(text, Path::new("m.xml"), overrides)
                .map(|d| d.root.children.last().unwrap().attr("value").unwrap().to_string())
        };
        // An override nothing references is an error naming it.
        let plain = r#"<scene version="3.0.0"><integer name="d" value="4"/></scene>"#;
        let err = value(plain, &o(&[("foo", "1")])).unwrap_err();
        assert!(err.to_string().contains("-D foo=1") && err.to_string().contains("unused"), "{err}");
        // So is one that only names a <default> the file never references.
        let default_only =
            r#"<scene version="3.0.0"><default name="d" value="2"/><integer name="x" value="4"/></scene>"#;
        assert!(value(default_only, &o(&[("d", "5")])).is_err());
        assert_eq!(value(default_only, &[]).unwrap(), "4", "an unreferenced default is fine");
        // The first <default> wins over a later one; an override over both.
        let two = concat!(
            r#"<scene version="3.0.0"><default name="d" value="3"/><default name="d" value="6"/>"#,
            r#"<integer name="x" value="$d"/></scene>"#
        );
        assert_eq!(value(two, &[]).unwrap(), "3");
        assert_eq!(value(two, &o(&[("d", "7")])).unwrap(), "7");
        // A default applies only after it.
        let late = r#"<scene version="3.0.0"><integer name="x" value="$d"/><default name="d" value="3"/></scene>"#;
        let err = value(late, &[]).unwrap_err();
        assert!(err.to_string().contains("undefined parameter $d"), "{err}");
        // A default's value may use an earlier parameter; \$ is an escaped dollar sign.
        let chained = concat!(
            r#"<scene version="3.0.0"><default name="e" value="9"/><default name="d" value="$e"/>"#,
            r#"<string name="x" value="$d \$d"/></scene>"#
        );
        assert_eq!(value(chained, &[]).unwrap(), "9 $d");
        // Not a prefix match: $dd with only $d defined substitutes "$d" + "d".
        let prefix = r#"<scene version="3.0.0"><default name="d" value="3"/><string name="x" value="$dd"/></scene>"#;
        assert_eq!(value(prefix, &[]).unwrap(), "3d");
        // An empty value is substituted as empty.
        let one = r#"<scene version="3.0.0"><default name="d" value="3"/><string name="x" value="a$d"/></scene>"#;
        assert_eq!(value(one, &o(&[("d", "")])).unwrap(), "a");
        // The lenient parse records instead of failing.
        let doc = parse_str_allowing_unused(plain, Path::new("m.xml"), &o(&[("foo", "1")])).unwrap();
        assert_eq!(doc.unused_overrides, vec!["foo".to_string()]);
    }

    #[test]
    fn defines_parse_as_mitsuba_splits_them() {
        let d = |args: &[&str]| parse_defines(&args.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(
            d(&["a=1", "b=x=y", "c="]).unwrap(),
            vec![("a".into(), "1".into()), ("b".into(), "x=y".into()), ("c".into(), "".into())]
        );
        assert!(d(&["a"]).unwrap_err().to_string().contains("NAME=VALUE"));
        assert!(d(&["=1"]).is_err());
        assert!(d(&["a=1", "a=2"]).unwrap_err().to_string().contains("twice"));
    }

    #[test]
    fn undefined_parameter_names_line() {
        let err = parse("<scene version=\"3.0.0\">\n<integer name=\"w\" value=\"$nope\"/>\n</scene>").unwrap_err();
        assert_eq!(err.line(), Some(2));
        assert!(err.to_string().contains("$nope"), "{err}");
    }

    #[test]
    fn version_rules() {
        let err = parse("<scene>\n</scene>").unwrap_err();
        assert!(err.to_string().contains("missing version"), "{err}");
        let err = parse("<scene version=\"3.0\"/>").unwrap_err();
        assert!(err.to_string().contains("version number"), "{err}");
        let old = parse(
            "<scene version=\"0.6.0\"><sensor type=\"perspective\"><transform name=\"toWorld\"><lookAt \
            origin=\"0,0,0\" target=\"0,0,1\" up=\"0,1,0\"/></transform></sensor></scene>",
        )
        .unwrap();
        let t = &old.root.children[0].children[0];
        assert_eq!(t.name(), Some("to_world"));
        assert_eq!(t.children[0].tag, "lookat");
        let err = parse(
            "<scene version=\"3.0.0\">\n<sensor type=\"perspective\">\n<float name=\"nearClip\" \
            value=\"1\"/></sensor></scene>",
        )
        .unwrap_err();
        assert_eq!(err.line(), Some(3));
        assert!(err.to_string().contains("near_clip"), "{err}");
    }

    #[test]
    fn malformed_xml_names_line() {
        let err = parse("<scene version=\"3.0.0\">\n<float name=\"a\" value=\"1\">\n</scene>").unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Syntax);
        assert!(err.line().is_some(), "{err}");
        let err = parse("<scene version=\"3.0.0\">\n  junk\n</scene>").unwrap_err();
        assert_eq!(err.line(), Some(1), "{err}");
    }

    #[test]
    fn include_is_relative_and_spliced() {
        let dir = std::env::temp_dir().join(format!("s2n_incl_{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(
            dir.join("sub/part.xml"),
            "<scene version=\"0.6.0\">\n<float name=\"nearClip\" value=\"$v\"/>\n</scene>",
        )
        .unwrap();
        std::fs::write(
            dir.join("main.xml"),
            "<scene version=\"3.0.0\"><default name=\"v\" value=\"2\"/><include filename=\"sub/part.xml\"/></scene>",
        )
        .unwrap();
        let doc = parse_file(&dir.join("main.xml"), &[]).unwrap();
        let f = &doc.root.children[1];
        assert_eq!(f.name(), Some("near_clip"));
        assert_eq!(f.attr("value"), Some("2"));
        assert_eq!(f.line, 2);
        assert!(f.file.ends_with("sub/part.xml"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn root_include_of_an_empty_scene_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("empty.xml"), "<scene version=\"3.0.0\"/>").unwrap();
        std::fs::write(
            dir.path().join("two.xml"),
            "<scene version=\"3.0.0\"><integer name=\"a\" value=\"1\"/>\
             <integer name=\"b\" value=\"2\"/></scene>",
        )
        .unwrap();
        for (name, count) in [("empty.xml", 0), ("two.xml", 2)] {
            let main = dir.path().join("main.xml");
            std::fs::write(&main, format!("<include version=\"3.0.0\" filename=\"{name}\"/>")).unwrap();
            let err = parse_file(&main, &[]).unwrap_err();
            assert_eq!(err.line(), Some(1), "{err}");
            assert!(err.to_string().contains(&format!("resolves to {count} elements")), "{err}");
        }
        // A root include of one element is that element.
        std::fs::write(dir.path().join("one.xml"), "<shape version=\"3.0.0\" type=\"sphere\"/>").unwrap();
        let main = dir.path().join("main.xml");
        std::fs::write(&main, "<include version=\"3.0.0\" filename=\"one.xml\"/>").unwrap();
        assert_eq!(parse_file(&main, &[]).unwrap().root.tag, "shape");
    }

    #[test]
    fn deep_nesting_is_an_error_naming_the_limit() {
        // 10^5 nested elements would overflow the stack of the recursive passes (and of the
        // tree's own drop); the parse stops at the limit instead.
        let n = 100_000;
        let text = format!("<scene version=\"3.0.0\">{}{}</scene>", "<a>".repeat(n), "</a>".repeat(n));
        let err = parse(&text).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::TooLarge);
        assert!(
            err.to_string().contains("257 levels") && err.to_string().contains("SCENE2NERF_MAX_XML_DEPTH"),
            "{err}"
        );
        // Just under the limit parses.
        let ok = format!("<scene version=\"3.0.0\">{}{}</scene>", "<a>".repeat(255), "</a>".repeat(255));
        assert!(parse(&ok).is_ok());
    }

    #[test]
    fn nesting_through_includes_is_bounded_too() {
        let dir = tempfile::tempdir().unwrap();
        let deep = |n: usize| format!("{}{}", "<a>".repeat(n), "</a>".repeat(n));
        std::fs::write(dir.path().join("part.xml"), format!("<scene version=\"3.0.0\">{}</scene>", deep(200))).unwrap();
        let main = dir.path().join("main.xml");
        std::fs::write(
            &main,
            format!(
                "<scene version=\"3.0.0\">{}<include filename=\"part.xml\"/>{}</scene>",
                "<b>".repeat(200),
                "</b>".repeat(200)
            ),
        )
        .unwrap();
        let err = parse_file(&main, &[]).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::TooLarge, "{err}");
        assert!(err.to_string().contains("includes spliced in"), "{err}");
    }

    #[test]
    fn includes_and_parameters_that_multiply_text_are_bounded() {
        // Each level includes the next ten times: 10^14 reads of the leaf. The byte budget
        // (1 GiB by default, 1 MiB here so that the test is quick) stops it.
        let dir = tempfile::tempdir().unwrap();
        let pad = format!("<!-- {} -->", "x".repeat(1 << 12));
        for level in 0..15 {
            let body = if level == 14 {
                String::new()
            } else {
                format!("<include filename=\"l{}.xml\"/>", level + 1).repeat(10)
            };
            std::fs::write(
                dir.path().join(format!("l{level}.xml")),
                format!("<scene version=\"3.0.0\">{pad}{body}</scene>"),
            )
            .unwrap();
        }
        let path = dir.path().join("l0.xml");
        let err = parse_str_within(&std::fs::read_to_string(&path).unwrap(), &path, &[], 1 << 20).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::TooLarge, "{err}");
        assert!(err.to_string().contains("SCENE2NERF_MAX_XML_BYTES"), "{err}");

        // Parameters that repeat parameters: 2^40 bytes after five levels of 256 copies.
        let mut text = String::from("<scene version=\"3.0.0\"><default name=\"p0\" value=\"xxxx\"/>");
        for k in 1..6 {
            text.push_str(&format!("<default name=\"p{k}\" value=\"{}\"/>", format!("$p{}", k - 1).repeat(256)));
        }
        text.push_str("<string name=\"s\" value=\"$p5\"/></scene>");
        let err = parse(&text).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::TooLarge, "{err}");
        assert!(err.to_string().contains("$p"), "{err}");
    }
}

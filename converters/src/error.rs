//! The one error type of the converters crate (ripgrep style: `Error { kind, .. }` with a
//! non-exhaustive [`ErrorKind`]).
//!
//! Every error knows where it happened as precisely as the input allows: the file, the line
//! (XML elements, vector lines, JSON syntax errors) and the camera (index and name) at fault.
//! `Display` prints `file:line: camera 3 "name": message`, with the parts that are known.

use std::fmt;
use std::path::{Path, PathBuf};

/// What went wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// Reading or writing a file failed.
    Io,
    /// The file is not well-formed JSON or XML, or a line of numbers does not parse.
    Syntax,
    /// A field, attribute or element the format requires is absent.
    Missing,
    /// A value is present but not what the format allows (unknown `fov_axis`, 14 numbers where
    /// 15 are needed, a negative width, …).
    Invalid,
    /// A number is NaN or infinite.
    NonFinite,
    /// The input is valid but cannot be represented in the requested output format (an
    /// off-centre principal point for the 15-number vector, an orthographic camera, …).
    Unsupported,
    /// A count or size is beyond the size policy ([`crate::limits`]), or a header claims more
    /// than its file holds.
    TooLarge,
}

/// An error with the place it happened.
#[derive(Clone, Debug, PartialEq)]
pub struct Error {
    kind: ErrorKind,
    message: String,
    file: Option<PathBuf>,
    line: Option<usize>,
    camera: Option<(usize, String)>,
}

/// The converters crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A new error of `kind` with `message` and no location yet.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Error {
        Error { kind, message: message.into(), file: None, line: None, camera: None }
    }

    /// What went wrong.
    pub fn kind(&self) -> ErrorKind {
        self.kind
    }

    /// The message without the location.
    pub fn message(&self) -> &str {
        &self.message
    }

    /// The file at fault, when known.
    pub fn file(&self) -> Option<&Path> {
        self.file.as_deref()
    }

    /// The 1-based line at fault, when known.
    pub fn line(&self) -> Option<usize> {
        self.line
    }

    /// The camera at fault (0-based index in its file, name), when known.
    pub fn camera(&self) -> Option<(usize, &str)> {
        self.camera.as_ref().map(|(i, n)| (*i, n.as_str()))
    }

    /// Sets the file unless one is already set (the innermost file wins: an included file).
    pub fn in_file(mut self, file: impl AsRef<Path>) -> Error {
        if self.file.is_none() {
            self.file = Some(file.as_ref().to_path_buf());
        }
        self
    }

    /// Sets the line unless one is already set.
    pub fn at_line(mut self, line: usize) -> Error {
        if self.line.is_none() {
            self.line = Some(line);
        }
        self
    }

    /// Sets the camera unless one is already set.
    pub fn for_camera(mut self, index: usize, name: impl Into<String>) -> Error {
        if self.camera.is_none() {
            self.camera = Some((index, name.into()));
        }
        self
    }

    pub(crate) fn io(path: &Path, err: std::io::Error, doing: &str) -> Error {
        Error::new(ErrorKind::Io, format!("{doing}: {err}")).in_file(path)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.file, self.line) {
            (Some(file), Some(line)) => write!(f, "{}:{line}: ", file.display())?,
            (Some(file), None) => write!(f, "{}: ", file.display())?,
            (None, Some(line)) => write!(f, "line {line}: ",)?,
            (None, None) => {}
        }
        if let Some((index, name)) = &self.camera {
            write!(f, "camera {index} \"{name}\": ")?;
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for Error {}

impl From<crate::limits::LimitError> for Error {
    fn from(err: crate::limits::LimitError) -> Error {
        Error::new(ErrorKind::TooLarge, err.message())
    }
}

/// Shorthand constructors used throughout the crate.
pub(crate) fn invalid(message: impl Into<String>) -> Error {
    Error::new(ErrorKind::Invalid, message)
}

pub(crate) fn missing(message: impl Into<String>) -> Error {
    Error::new(ErrorKind::Missing, message)
}

pub(crate) fn unsupported(message: impl Into<String>) -> Error {
    Error::new(ErrorKind::Unsupported, message)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_names_file_line_and_camera() {
        let e = invalid("unknown fov_axis \"w\"").at_line(12).in_file("a/b.xml").for_camera(3, "cam");
        assert_eq!(e.to_string(), "a/b.xml:12: camera 3 \"cam\": unknown fov_axis \"w\"");
        // The innermost location wins: a later, outer context does not overwrite it.
        let e = e.in_file("outer.xml").at_line(1);
        assert_eq!(e.file(), Some(Path::new("a/b.xml")));
        assert_eq!(e.line(), Some(12));
    }
}

//! Scene loading errors: each names the file, the line where it is known, and the field.

use std::fmt;
use std::path::PathBuf;

/// Why a scene could not be loaded.
#[derive(Debug)]
#[non_exhaustive]
pub enum SceneError {
    /// The scene file (or a file it names) could not be read.
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is not UTF-8 text (a binary file given as a scene).
    NotText { path: PathBuf },
    /// The file is not valid TOML, or a field has the wrong type or is unknown.
    Syntax {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// A field has a value outside its range or contradicts another field.
    Invalid {
        path: PathBuf,
        line: Option<usize>,
        field: String,
        message: String,
    },
    /// A mesh file is missing, unreadable or malformed.
    Mesh {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// An image (a texture or an environment map, as `what` says) could not be read.
    Image {
        path: PathBuf,
        what: &'static str,
        message: String,
    },
    /// Nothing to render: no shapes and no lights.
    Empty { path: PathBuf },
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let loc = |f: &mut fmt::Formatter<'_>, path: &PathBuf, line: &Option<usize>| match line {
            Some(l) => write!(f, "{}:{}", path.display(), l),
            None => write!(f, "{}", path.display()),
        };
        match self {
            SceneError::Io { path, source } => {
                write!(f, "{}: cannot read file: {}", path.display(), source)
            }
            SceneError::NotText { path } => write!(
                f,
                "{}: not a text file (a scene is UTF-8 TOML or a .pbrt file)",
                path.display()
            ),
            SceneError::Syntax {
                path,
                line,
                message,
            } => {
                loc(f, path, line)?;
                write!(f, ": {message}")
            }
            SceneError::Invalid {
                path,
                line,
                field,
                message,
            } => {
                loc(f, path, line)?;
                write!(f, ": field `{field}`: {message}")
            }
            SceneError::Mesh {
                path,
                line,
                message,
            } => {
                loc(f, path, line)?;
                write!(f, ": {message}")
            }
            SceneError::Image {
                path,
                what,
                message,
            } => write!(f, "{}: cannot read {what}: {message}", path.display()),
            SceneError::Empty { path } => write!(
                f,
                "{}: the scene has nothing to see: no shapes and no lights",
                path.display()
            ),
        }
    }
}

impl std::error::Error for SceneError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SceneError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

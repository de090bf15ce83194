//! The errors of the OBJ, MTL and glTF readers: [`ImportError`], each
//! starting with a [`Place`] (the file and line of a text format, or the
//! file and the JSON path of a glTF object, `meshes[2].primitives[0]`)
//! and saying what is wrong there. They reach callers inside
//! [`SceneError::Import`](crate::scene::SceneError::Import), so that every
//! scene error, whatever the format, has one type and the input's kind.

use crate::scene::error::{cut_to, path_shown, shown, SHOWN_DETAIL_CHARS};
use std::fmt;
use std::path::PathBuf;

/// A reader's detail as a message shows it: whole up to
/// [`SHOWN_DETAIL_CHARS`] characters, else cut (a detail that quotes the
/// file, such as a JSON parser's, once printed a megabyte).
fn detail_shown(detail: &str) -> String {
    cut_to(detail, SHOWN_DETAIL_CHARS)
}

/// Where in an imported file a problem is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Place {
    /// A line of a text file (OBJ, MTL), from 1.
    Line {
        /// The file.
        path: PathBuf,
        /// The line, from 1.
        line: usize,
    },
    /// An object of a glTF document, by its JSON path.
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON path (`meshes[2].primitives[0]`, `buffers[0]`).
        pointer: String,
    },
    /// The file as a whole (a binary header, an empty scene).
    File {
        /// The file.
        path: PathBuf,
    },
}

impl fmt::Display for Place {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Place::Line { path, line } => write!(f, "{}:{line}", path.display()),
            Place::Json { path, pointer } => write!(f, "{}: {pointer}", path.display()),
            Place::File { path } => write!(f, "{}", path.display()),
        }
    }
}

/// Everything an OBJ, MTL or glTF reader refuses. Each message starts with
/// its [`Place`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportError {
    /// A statement or value that is not what the format allows there.
    #[error("{at}: {}", detail_shown(detail))]
    Malformed {
        /// Where.
        at: Place,
        /// What is wrong.
        detail: String,
    },
    /// A face or primitive naming a vertex that does not exist.
    #[error("{at}: vertex index {index} is out of range (the file has {count} vertices {scope})")]
    IndexOutOfRange {
        /// Where.
        at: Place,
        /// The index as written (OBJ: 1-based or negative; glTF: 0-based).
        index: i64,
        /// How many vertices there are.
        count: usize,
        /// Which vertices count ("so far", "in this primitive").
        scope: &'static str,
    },
    /// A coordinate that is NaN or infinite.
    #[error("{at}: {} is not finite: {}", shown(what), shown(value))]
    NotFinite {
        /// Where.
        at: Place,
        /// What holds it ("vertex coordinate", "POSITION of vertex 7").
        what: String,
        /// The value as written or read.
        value: String,
    },
    /// A material library (`mtllib`) or buffer file that cannot be read.
    #[error("{at}: {what} {} cannot be read", path_shown(file))]
    MissingFile {
        /// Where it is named.
        at: Place,
        /// "material library", "buffer".
        what: &'static str,
        /// The file looked for.
        file: PathBuf,
        /// Why it cannot be read.
        source: std::io::Error,
    },
    /// A file the scene names that the rules of
    /// [`crate::scene::files`] refuse: outside the scene's folder, not a
    /// regular file, too large, or a URI with a scheme. Nothing of the
    /// file is quoted.
    #[error("{at}: {what} \"{}\" is not read: {source}", shown(reference))]
    Refused {
        /// Where it is named.
        at: Place,
        /// "material library", "texture", "buffer", "image".
        what: &'static str,
        /// The name or URI as written.
        reference: String,
        /// The rule it breaks.
        source: Box<crate::scene::files::FileError>,
    },
    /// A material whose reflectivity is above 1.
    #[error("{at}: reflectivity of material \"{}\" is above 1: {value} (the surface would reflect more light than it receives)", shown(material))]
    ReflectivityAboveOne {
        /// Where the value is.
        at: Place,
        /// The material's name.
        material: String,
        /// The colour, "r,g,b".
        value: String,
    },
    /// A colour with a negative channel.
    #[error(
        "{at}: {what} of material \"{}\" must not be negative: {value}",
        shown(material)
    )]
    NegativeColour {
        /// Where the value is.
        at: Place,
        /// "reflectivity", "emission".
        what: &'static str,
        /// The material's name.
        material: String,
        /// The colour, "r,g,b".
        value: String,
    },
    /// A `.glb` container whose header or chunks are wrong.
    #[error("{at}: not a valid binary glTF (.glb): {}", detail_shown(detail))]
    BadGlb {
        /// The file.
        at: Place,
        /// What is wrong with the header or which chunk.
        detail: String,
    },
    /// Something valid that rrv does not read (a line primitive, a sparse
    /// accessor, a required extension).
    #[error("{at}: {} is not supported", detail_shown(detail))]
    Unsupported {
        /// Where.
        at: Place,
        /// What.
        detail: String,
    },
    /// A buffer declaring more bytes than its source holds, refused before
    /// anything of that size is allocated.
    #[error(
        "{at}: declares {declared} bytes, but its {} holds only {available}",
        detail_shown(source_name)
    )]
    BufferTooShort {
        /// The buffer (`buffers[0]`) or buffer view.
        at: Place,
        /// The declared length.
        declared: u64,
        /// The bytes there are.
        available: u64,
        /// "BIN chunk", "data URI", "file x.bin".
        source_name: String,
    },
    /// A scene whose instances would make more triangles than rrv takes.
    #[error(
        "{at}: the scene would have more than {limit} triangles (node instancing multiplies them)"
    )]
    TooManyTriangles {
        /// The file.
        at: Place,
        /// The limit.
        limit: usize,
    },
}

//! The scene's error types: [`SceneError`], everything that can be wrong
//! with a scene file (or a scene built in code), and [`Location`], the
//! file, line and column each message starts with. They live apart from
//! the reader, the builder and the XML tree so that those three import
//! them from here instead of from each other; the helpers that cut long
//! values for messages live here too.

use std::fmt;
use std::path::PathBuf;

/// A place in a scene file: the file, 1-based line and column (in
/// characters). Line 0 means "no line" (scenes made in code).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// The file.
    pub path: PathBuf,
    /// Line, from 1; 0 when unknown.
    pub line: usize,
    /// Column in characters, from 1; 0 when unknown.
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.path.display())
        } else {
            write!(f, "{}:{}:{}", self.path.display(), self.line, self.column)
        }
    }
}

/// Everything that can be wrong with a scene file (or a scene built in
/// code). Each message starts with `file:line:column:` where known.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// The file could not be read.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A computed file could not be written (the environment's failure:
    /// a full disk, a folder without write permission).
    #[error("cannot write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not UTF-8 text.
    #[error("{at}: not UTF-8 text: byte {byte} of the file (0x{value:02x}) is not part of a valid UTF-8 sequence")]
    NotUtf8 {
        /// Where (line and column of the first bad byte).
        at: Location,
        /// Its offset in the file, from 0.
        byte: usize,
        /// Its value.
        value: u8,
    },
    /// The text is not well-formed XML.
    #[error("{at}: not an XML scene: {detail}")]
    NotXml {
        /// Where.
        at: Location,
        /// What quick-xml or the reader found.
        detail: String,
    },
    /// The file ends in the middle of the document.
    #[error("{at}: the file is truncated: {detail}")]
    Truncated {
        /// Where (the end of the file, or the unclosed markup).
        at: Location,
        /// What was left open.
        detail: String,
    },
    /// An element the format does not have, or one in the wrong place.
    #[error("{at}: unknown element <{element}> in {parent}")]
    UnknownElement {
        /// Where.
        at: Location,
        /// The element's name.
        element: String,
        /// Where it appeared (`<body>`, `the document`...).
        parent: String,
    },
    /// A required attribute is missing.
    #[error("{at}: {element} has no attribute {attribute}")]
    MissingAttribute {
        /// Where.
        at: Location,
        /// The element.
        element: String,
        /// The attribute it lacks.
        attribute: String,
    },
    /// A number attribute (or colour component) is not a number.
    #[error("{at}: {attribute} of {element} is not a number: \"{value}\"")]
    NotANumber {
        /// Where.
        at: Location,
        /// The element.
        element: String,
        /// The attribute.
        attribute: String,
        /// The offending text.
        value: String,
    },
    /// A number is NaN or infinite.
    #[error("{at}: {attribute} of {element} is not finite: \"{value}\"")]
    NotFinite {
        /// Where.
        at: Location,
        /// The element.
        element: String,
        /// The attribute.
        attribute: String,
        /// The offending text.
        value: String,
    },
    /// A colour or vector without exactly three components.
    #[error(
        "{at}: {attribute}=\"{value}\" of {element} has {count} components, expected 3 ({})",
        components_of(attribute)
    )]
    ComponentCount {
        /// Where.
        at: Location,
        /// The element.
        element: String,
        /// The attribute.
        attribute: String,
        /// The offending text.
        value: String,
        /// How many components it has.
        count: usize,
    },
    /// A negative colour channel.
    #[error("{at}: {attribute} of {element} must not be negative: \"{value}\"")]
    NegativeColour {
        /// Where.
        at: Location,
        /// The element.
        element: String,
        /// The attribute.
        attribute: String,
        /// The colour text.
        value: String,
    },
    /// A reflectivity channel above 1.
    #[error("{at}: reflectivity of {element} is above 1: \"{value}\" (the surface would reflect more light than it receives)")]
    ReflectivityAboveOne {
        /// Where.
        at: Location,
        /// The element.
        element: String,
        /// The colour text.
        value: String,
    },
    /// An `object` naming no `objectdef`.
    #[error("{at}: object \"{name}\" names no objectdef")]
    UnknownObject {
        /// Where.
        at: Location,
        /// The name used.
        name: String,
    },
    /// Two `objectdef`s of one name.
    #[error("{at}: objectdef \"{name}\" is defined twice")]
    DuplicateObject {
        /// Where the second one is.
        at: Location,
        /// The name.
        name: String,
    },
    /// `file=` references that lead back to a file being read.
    #[error("{at}: file= cycle: {chain}")]
    FileCycle {
        /// Where the reference closing the cycle is.
        at: Location,
        /// The files of the cycle, `a.xml -> b.xml -> a.xml`.
        chain: String,
    },
    /// A `file=` target that cannot be read.
    #[error("{at}: file= target {} cannot be read", path_shown(target))]
    MissingFile {
        /// Where the reference is.
        at: Location,
        /// The file looked for.
        target: PathBuf,
        /// Why it could not be read.
        source: std::io::Error,
    },
    /// A file a scene names that the rules of [`super::files`] refuse:
    /// outside the scene's folder, not a regular file, too large, or a
    /// URI with a scheme. Nothing of the file is quoted.
    #[error("{at}: {what} \"{}\" is not read: {source}", shown(reference))]
    Refused {
        /// Where the reference is.
        at: Location,
        /// What the reference is ("file= target").
        what: &'static str,
        /// The name as written in the file.
        reference: String,
        /// The rule it breaks.
        source: Box<super::files::FileError>,
    },
    /// The scene file itself is not a regular file or is too large.
    #[error(transparent)]
    File(Box<super::files::FileError>),
    /// A scene whose objects, instanced, would make more triangles than
    /// rrv takes: counted before any is made.
    #[error(
        "{at}: the scene would make {count} triangles, more than the limit of {limit} \
         (each instance of an object copies its triangles, and a file instancing a file \
         multiplies them again)"
    )]
    TooManyTriangles {
        /// Where the count passes the limit (an `object`, an `objectdef`).
        at: Location,
        /// The triangles counted so far.
        count: u64,
        /// The limit, [`super::MAX_TRIANGLES`].
        limit: usize,
    },
    /// A `trianglenext` with no `triangle` before it in its set.
    #[error("{at}: trianglenext has no triangle before it to continue")]
    StripWithoutTriangle {
        /// Where.
        at: Location,
    },
    /// A `triangle` without three vertices or a `trianglenext` without one.
    #[error("{at}: {element} needs {expected} vertex elements, has {found}")]
    VertexCount {
        /// Where.
        at: Location,
        /// `triangle` or `trianglenext`.
        element: String,
        /// How many it needs.
        expected: usize,
        /// How many it has.
        found: usize,
    },
    /// A `rotate` about no axis (dx, dy, dz all 0, or too large to scale).
    #[error("{at}: rotate has no axis to turn about: dx,dy,dz = {direction} (give a direction that is not zero)")]
    NoRotationAxis {
        /// Where.
        at: Location,
        /// The direction given.
        direction: String,
    },
    /// A builder `pop` without a `push`.
    #[error("{at}: pop without a pushed transform")]
    TransformStack {
        /// Where.
        at: Location,
    },
    /// An OBJ, MTL or glTF file the importer refuses (the error says the
    /// file, the line or JSON path, and the problem).
    #[error(transparent)]
    Import(#[from] super::import::ImportError),
    /// A scene with no (non-degenerate) triangle.
    #[error("{}: the scene has no triangles{}", path.display(), dropped_note(*degenerate_dropped))]
    EmptyScene {
        /// The file.
        path: PathBuf,
        /// Degenerate triangles that were dropped.
        degenerate_dropped: usize,
    },
}

/// What the three components of an attribute are.
fn components_of(attribute: &str) -> &'static str {
    match attribute {
        "emission" | "reflectivity" | "radiosity" => "r,g,b",
        _ => "x,y,z",
    }
}

fn dropped_note(dropped: usize) -> String {
    if dropped == 0 {
        String::new()
    } else {
        format!(" ({dropped} degenerate triangles dropped)")
    }
}

/// The longest attribute value or name an error message repeats whole.
const SHOWN_CHARS: usize = 80;

/// The longest detail (a parser's own message, which may quote the file)
/// an error message repeats whole.
pub(crate) const SHOWN_DETAIL_CHARS: usize = 240;

/// `text` as an error message shows it: whole up to [`SHOWN_CHARS`]
/// characters, else cut there with its length said (a 50 MB value once
/// went whole into the message).
pub(crate) fn shown(text: &str) -> String {
    cut_to(text, SHOWN_CHARS)
}

/// A path as an error message shows it: whole up to
/// [`SHOWN_DETAIL_CHARS`] characters, else cut (a path made from a name in
/// a scene file is as long as that name).
pub(crate) fn path_shown(path: &std::path::Path) -> String {
    cut_to(&path.display().to_string(), SHOWN_DETAIL_CHARS)
}

/// `text` whole up to `chars` characters, else cut there with its length said.
pub(crate) fn cut_to(text: &str, chars: usize) -> String {
    match text.char_indices().nth(chars) {
        None => text.to_owned(),
        Some((cut, _)) => format!("{}... ({} bytes in all)", &text[..cut], text.len()),
    }
}

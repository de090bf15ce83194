//! Which files a scene may make rrv read, and how they are read: the one
//! place every scene reader (RRV XML, OBJ with its MTL libraries and
//! textures, glTF with its buffers and images, PLY) opens a file through.
//!
//! A scene is input that someone else may have written, and the files it
//! names (`objectdef file=`, `mtllib`, `map_Kd`, glTF buffer and image
//! URIs) are chosen by that someone. Left to themselves the readers once
//! opened `../../../../etc/passwd`, `/etc/shadow` and `/proc/self/environ`
//! and quoted them in their errors, read `/dev/zero` until memory ran out
//! and blocked for ever on a FIFO. The rules here:
//!
//! - The scene file named on the command line may be anywhere, but it must
//!   be a regular file of at most [`MAX_FILE_BYTES`] ([`read_scene_file`]).
//! - A file a scene names is looked for relative to the file that names it
//!   and must lie, after `..` and symbolic links are resolved, under the
//!   folder of the scene file or under a folder the user admits
//!   ([`FileAccess::allow`], the `--allow-path DIR` option). The check is
//!   made on the name first (a name outside is refused without asking the
//!   file system whether it exists) and then on the resolved path.
//! - A URI with a scheme (`http:`, `file:`, `C:`) is refused by name;
//!   `data:` URIs are decoded by the glTF reader and never reach here.
//!   Percent escapes of a relative URI are decoded.
//! - Only regular files are read: the type is checked before opening (a
//!   FIFO, a device, a socket or a folder is never opened), the file is
//!   opened non-blocking and checked again on the open handle, and never
//!   more than [`MAX_FILE_BYTES`] are read from it, however it grows.
//! - A refusal is a [`FileError`] that names the file and the rule (and
//!   the limit), never anything read from the file; the readers wrap it
//!   with the reference and the line or JSON path that made it.

use super::error::path_shown;
use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// The largest file a scene reader reads (the scene file, and every file
/// it names): 2 GiB.
pub const MAX_FILE_BYTES: u64 = 2 << 30;

/// Why a file was not read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FileError {
    /// The file could not be opened or read (it does not exist, no
    /// permission).
    #[error("{}: {source}", path_shown(file))]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A URI with a scheme other than `data:`.
    #[error("the URI scheme \"{scheme}:\" is not read (only data: URIs and file names relative to the scene are)")]
    Scheme {
        /// The scheme, as written (cut when long).
        scheme: String,
    },
    /// A file outside the scene's folder and every admitted folder.
    #[error(
        "{} lies outside the scene's folder {}{} (scenes may only name files under it; \
         --allow-path DIR admits another folder)",
        path_shown(file),
        path_shown(&folders[0]),
        others(folders)
    )]
    Outside {
        /// The file, as resolved (`..` and, where it exists, links).
        file: PathBuf,
        /// The folders files may come from, the scene's first.
        folders: Vec<PathBuf>,
    },
    /// A FIFO, device, socket or folder.
    #[error(
        "{} is {kind}, not a regular file (it was not opened)",
        path_shown(file)
    )]
    NotRegular {
        /// The file.
        file: PathBuf,
        /// "a FIFO", "a character device", "a folder"...
        kind: &'static str,
    },
    /// A file larger than [`MAX_FILE_BYTES`].
    #[error(
        "{} is larger than the limit of {limit} bytes a scene reader reads",
        path_shown(file)
    )]
    TooLarge {
        /// The file.
        file: PathBuf,
        /// The limit, bytes.
        limit: u64,
    },
}

fn others(folders: &[PathBuf]) -> String {
    if folders.len() <= 1 {
        return String::new();
    }
    let rest: Vec<String> = folders[1..].iter().map(|f| path_shown(f)).collect();
    format!(" and the admitted folders {}", rest.join(", "))
}

/// The folders, besides each scene's own, that files named by a scene may
/// come from (`--allow-path`). The default admits none.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FileAccess {
    /// Admitted folders, resolved.
    folders: Vec<PathBuf>,
}

impl FileAccess {
    /// Admits no folder but each scene's own.
    pub fn new() -> FileAccess {
        FileAccess::default()
    }

    /// Also admits the files under `folder` (resolved now: it must exist
    /// and be a folder).
    pub fn allow(&mut self, folder: &Path) -> Result<(), FileError> {
        let resolved = std::fs::canonicalize(folder).map_err(|source| FileError::Io {
            file: folder.to_owned(),
            source,
        })?;
        if !resolved.is_dir() {
            return Err(FileError::Io {
                file: folder.to_owned(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a folder"),
            });
        }
        if !self.folders.contains(&resolved) {
            self.folders.push(resolved);
        }
        Ok(())
    }

    /// [`FileAccess::allow`], by value.
    pub fn allowing(mut self, folder: &Path) -> Result<FileAccess, FileError> {
        self.allow(folder)?;
        Ok(self)
    }

    /// The admitted folders, resolved.
    pub fn folders(&self) -> &[PathBuf] {
        &self.folders
    }

    /// The rules for the files the scene file `scene` names: under its
    /// folder or an admitted one.
    pub(crate) fn scope(&self, scene: &Path) -> Scope {
        let mut folders = vec![absolute_folder(parent_of(scene))];
        for folder in &self.folders {
            if !folders.contains(folder) {
                folders.push(folder.clone());
            }
        }
        Scope { folders }
    }
}

/// The folder a file is in (empty, the current folder, for a bare name).
pub(crate) fn parent_of(file: &Path) -> &Path {
    file.parent().unwrap_or(Path::new(""))
}

/// `folder` resolved, or made absolute by name when it cannot be.
fn absolute_folder(folder: &Path) -> PathBuf {
    let folder = if folder.as_os_str().is_empty() {
        Path::new(".")
    } else {
        folder
    };
    std::fs::canonicalize(folder).unwrap_or_else(|_| {
        let absolute = if folder.is_absolute() {
            folder.to_owned()
        } else {
            std::env::current_dir()
                .unwrap_or_else(|_| PathBuf::from("/"))
                .join(folder)
        };
        normalized(&absolute)
    })
}

/// `path` with `.` dropped and each `..` taking away the name before it,
/// by name alone (no link is followed).
fn normalized(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for component in path.components() {
        match component {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

/// A file a scene names, found and admitted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Resolved {
    /// The folder of the naming file joined with the name, as messages
    /// show it and as the next reference from this file is resolved.
    pub path: PathBuf,
    /// The file itself, every link and `..` resolved: what is opened.
    pub real: PathBuf,
}

/// The folders the files of one scene may come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Scope {
    /// Resolved; the scene's own first.
    folders: Vec<PathBuf>,
}

impl Scope {
    fn admits(&self, path: &Path) -> bool {
        self.folders.iter().any(|f| path.starts_with(f))
    }

    fn outside(&self, file: PathBuf) -> FileError {
        FileError::Outside {
            file,
            folders: self.folders.clone(),
        }
    }

    /// Finds file `name` (a file name written in a scene) relative to
    /// `base`, the folder of the file naming it, and checks that it lies
    /// in this scope. It is not opened.
    pub fn resolve(&self, base: &Path, name: &str) -> Result<Resolved, FileError> {
        let path = base.join(name);
        let by_name = normalized(&absolute_folder(base).join(name));
        if !self.admits(&by_name) {
            return Err(self.outside(by_name));
        }
        let real = std::fs::canonicalize(&by_name).map_err(|source| FileError::Io {
            file: path.clone(),
            source,
        })?;
        if !self.admits(&real) {
            return Err(self.outside(real));
        }
        Ok(Resolved { path, real })
    }

    /// [`Scope::resolve`] for a URI reference (glTF): a scheme is refused,
    /// percent escapes are decoded.
    pub fn resolve_uri(&self, base: &Path, uri: &str) -> Result<Resolved, FileError> {
        if let Some(scheme) = uri_scheme(uri) {
            return Err(FileError::Scheme {
                scheme: super::error::shown(scheme),
            });
        }
        let name = percent_decoded(uri).ok_or_else(|| FileError::Io {
            file: PathBuf::from(super::error::shown(uri)),
            source: std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "its percent escapes do not decode to UTF-8",
            ),
        })?;
        self.resolve(base, &name)
    }

    /// True when `name` (relative to `base`) is a regular file in this
    /// scope (for readers that try a name whole before splitting it).
    pub fn is_file(&self, base: &Path, name: &str) -> bool {
        self.resolve(base, name)
            .is_ok_and(|r| std::fs::metadata(&r.real).is_ok_and(|m| m.is_file()))
    }

    /// The length of a file found by [`Scope::resolve`], once it is known
    /// to be a regular file within the limit (nothing is opened).
    pub fn file_len(&self, file: &Resolved) -> Result<u64, FileError> {
        let metadata = std::fs::metadata(&file.real).map_err(|source| FileError::Io {
            file: file.path.clone(),
            source,
        })?;
        check(&metadata, &file.path)?;
        Ok(metadata.len())
    }

    /// The bytes of a file found by [`Scope::resolve`].
    pub fn read(&self, file: &Resolved) -> Result<Vec<u8>, FileError> {
        read_regular(&file.real, &file.path)
    }
}

/// The bytes of the scene file at `path` (anywhere; a regular file of at
/// most [`MAX_FILE_BYTES`]).
pub fn read_scene_file(path: &Path) -> Result<Vec<u8>, FileError> {
    read_regular(path, path)
}

/// The scheme of a URI (`http` of `http://...`), if it has one: letters,
/// digits, `+`, `-`, `.` after a first letter, then `:`, before any `/`.
fn uri_scheme(uri: &str) -> Option<&str> {
    let (scheme, _) = uri.split_once(':')?;
    let mut chars = scheme.chars();
    let first = chars.next()?;
    (first.is_ascii_alphabetic()
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.')))
    .then_some(scheme)
}

/// `uri` with its `%XX` escapes decoded; `None` when the result is not
/// UTF-8. A `%` not followed by two hex digits stays as written.
fn percent_decoded(uri: &str) -> Option<String> {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        if bytes[i] == b'%' && i + 2 < bytes.len() {
            if let (Some(h), Some(l)) = (hex(bytes[i + 1]), hex(bytes[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(bytes[i]);
        i += 1;
    }
    String::from_utf8(out).ok()
}

/// What a file that is not regular is, for messages.
fn kind_of(file_type: std::fs::FileType) -> Option<&'static str> {
    if file_type.is_dir() {
        return Some("a folder");
    }
    crate::atomic_file::special_file_kind(&file_type).map(|k| k.with_article)
}

/// Refuses what is not a regular file of at most [`MAX_FILE_BYTES`]
/// (`shown` names it).
fn check(metadata: &std::fs::Metadata, shown: &Path) -> Result<(), FileError> {
    if let Some(kind) = kind_of(metadata.file_type()) {
        return Err(FileError::NotRegular {
            file: shown.to_owned(),
            kind,
        });
    }
    if metadata.len() > MAX_FILE_BYTES {
        return Err(FileError::TooLarge {
            file: shown.to_owned(),
            limit: MAX_FILE_BYTES,
        });
    }
    Ok(())
}

/// Reads `real` (named `shown` in messages): a regular file, at most
/// [`MAX_FILE_BYTES`], opened without blocking.
fn read_regular(real: &Path, shown: &Path) -> Result<Vec<u8>, FileError> {
    let io = |source| FileError::Io {
        file: shown.to_owned(),
        source,
    };
    // The type first, so that a FIFO or a device is never opened.
    check(&std::fs::metadata(real).map_err(io)?, shown)?;
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // Should the name have become a FIFO since, opening returns at
        // once instead of waiting for a writer.
        options.custom_flags(libc::O_NONBLOCK);
    }
    let file = options.open(real).map_err(io)?;
    let metadata = file.metadata().map_err(io)?;
    check(&metadata, shown)?;
    let mut bytes = Vec::with_capacity(metadata.len() as usize);
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(FileError::TooLarge {
            file: shown.to_owned(),
            limit: MAX_FILE_BYTES,
        });
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_normalized_without_the_file_system() {
        assert_eq!(normalized(Path::new("/a/b/../c/./d")), Path::new("/a/c/d"));
        assert_eq!(normalized(Path::new("/a/../../..")), Path::new("/"));
    }

    #[test]
    fn schemes_are_found_and_escapes_decoded() {
        assert_eq!(uri_scheme("http://example.com/a.bin"), Some("http"));
        assert_eq!(uri_scheme("file:///etc/passwd"), Some("file"));
        assert_eq!(uri_scheme("C:\\x.bin"), Some("C"));
        assert_eq!(uri_scheme("a.bin"), None);
        assert_eq!(uri_scheme("dir/a:b.bin"), None);
        assert_eq!(uri_scheme("1a:b"), None);
        assert_eq!(percent_decoded("a%20b%2Fc").as_deref(), Some("a b/c"));
        assert_eq!(percent_decoded("100%").as_deref(), Some("100%"));
        assert_eq!(percent_decoded("%zz%4").as_deref(), Some("%zz%4"));
        assert_eq!(percent_decoded("%ff"), None);
    }

    #[test]
    fn names_outside_are_refused_before_they_are_looked_for() {
        let dir = tempfile::tempdir().unwrap();
        let scope = FileAccess::new().scope(&dir.path().join("s.obj"));
        let e = scope
            .resolve(dir.path(), "../../../../no/such/file")
            .unwrap_err();
        assert!(matches!(e, FileError::Outside { .. }), "{e}");
        assert!(e.to_string().contains("/no/such/file lies outside"), "{e}");
        let e = scope.resolve(dir.path(), "missing.mtl").unwrap_err();
        assert!(matches!(e, FileError::Io { .. }), "{e}");
    }
}

//! Writing a file so that it appears whole or not at all: the content goes
//! to a temporary file in the destination's folder, is flushed to disk, and
//! is renamed over the destination. A failure, or a kill at any moment,
//! leaves the destination as it was (a killed process may leave its
//! temporary, `.NAME.XXXXXX.tmp`, behind; a later run removes its own stale
//! ones, see [`mark_run_start`]). Every writer in rrv (computed scenes,
//! snapshots, matrices, exports, pictures) goes through here.
//!
//! What the destination is decides how it is written ([`Destination`]):
//! a symbolic link is followed to its final target, which is replaced (the
//! link stays a link); a device, a FIFO or a socket is written through,
//! never replaced by a rename (`-o /dev/null` stays the null device), and
//! so is one reached through a link to a name that does not exist (the
//! kernel's `/dev/stdout -> /proc/self/fd/1 -> pipe:[N]`).
//! [`same_file`] tells the CLI whether an output is one of its inputs.

use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::SystemTime;

/// Random characters in a temporary file's name (`.NAME.XXXXXX.tmp`).
const TEMPORARY_RANDOM_CHARS: usize = 6;

/// Symbolic links followed at most before a path is taken as a loop.
const MAX_LINKS: usize = 40;

/// What is at an output path, and so how it is written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Destination {
    /// The file actually written: the path itself, or the final target of
    /// the symbolic link it names.
    pub file: PathBuf,
    /// True when the path is a symbolic link (followed to `file`).
    pub through_link: bool,
    /// What `file` is when it is not a regular file (nor missing): it is
    /// then written through, not replaced.
    pub special: Option<&'static str>,
}

impl Destination {
    /// Finds what `path` names.
    pub fn of(path: &Path) -> io::Result<Destination> {
        let mut file = path.to_path_buf();
        // The last link followed, if any.
        let mut last_link = None;
        for _ in 0..MAX_LINKS {
            let through_link = last_link.is_some();
            match std::fs::symlink_metadata(&file) {
                Ok(meta) if meta.file_type().is_symlink() => {
                    let target = std::fs::read_link(&file)?;
                    let next = match file.parent() {
                        Some(folder) => folder.join(target),
                        None => target,
                    };
                    last_link = Some(std::mem::replace(&mut file, next));
                }
                Ok(meta) => {
                    return Ok(Destination {
                        file,
                        through_link,
                        special: special_kind(&meta.file_type()),
                    })
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => {
                    // A link to a name that does not exist may be one of
                    // the kernel's magic links (`/proc/self/fd/1 ->
                    // pipe:[51177]`), which opens what its name does not
                    // say: the kernel, asked about the path (`metadata`
                    // follows such links), tells. A device, FIFO or socket
                    // is written through that last link; anything else is
                    // a dangling link, whose target is created.
                    let opened = match last_link {
                        Some(_) => std::fs::metadata(path)
                            .ok()
                            .and_then(|meta| special_kind(&meta.file_type())),
                        None => None,
                    };
                    return Ok(match (last_link, opened) {
                        (Some(link), Some(kind)) => Destination {
                            file: link,
                            through_link,
                            special: Some(kind),
                        },
                        _ => Destination {
                            file,
                            through_link,
                            special: None,
                        },
                    });
                }
                Err(e) => return Err(e),
            }
        }
        Err(io::Error::other(format!(
            "more than {MAX_LINKS} symbolic links (a loop?)"
        )))
    }

    /// How the write went, for a "written" line: empty for a plain file.
    pub fn describe(&self) -> String {
        match (self.through_link, self.special) {
            (false, None) => String::new(),
            (false, Some(kind)) => format!(" (a {kind}: written through, not replaced)"),
            (true, None) => format!(
                " (a symbolic link: its target {} replaced)",
                self.file.display()
            ),
            (true, Some(kind)) => format!(
                " (a symbolic link to the {kind} {}: written through)",
                self.file.display()
            ),
        }
    }
}

/// The name of a file type that is neither a regular file nor a folder.
fn special_kind(file_type: &std::fs::FileType) -> Option<&'static str> {
    if file_type.is_file() || file_type.is_dir() {
        return None;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if file_type.is_char_device() {
            return Some("character device");
        }
        if file_type.is_block_device() {
            return Some("block device");
        }
        if file_type.is_fifo() {
            return Some("FIFO");
        }
        if file_type.is_socket() {
            return Some("socket");
        }
    }
    Some("special file")
}

/// Writes `path` atomically with the bytes `write` produces (see the
/// module notes for links and special files). The new file gets the
/// permissions of any new file (0666 less the umask), not the private ones
/// of a temporary file.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let destination = Destination::of(path)?;
    let file = destination.file.as_path();
    if destination.special.is_some() {
        // No rename: the device or FIFO itself receives the bytes.
        let target = std::fs::OpenOptions::new().write(true).open(file)?;
        let mut out = BufWriter::new(target);
        write(&mut out)?;
        return out.flush();
    }
    let folder = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if let Some(&started) = RUN_START.get() {
        // Best effort: a temporary that cannot be removed stays.
        let _ = remove_stale_temporaries(file, started);
    }
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut builder = tempfile::Builder::new();
    let prefix = format!(".{name}.");
    builder
        .prefix(&prefix)
        .suffix(".tmp")
        .rand_bytes(TEMPORARY_RANDOM_CHARS);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let temporary = builder.tempfile_in(folder)?;
    let mut out = BufWriter::new(temporary);
    write(&mut out)?;
    let temporary = out.into_inner().map_err(|e| e.into_error())?;
    temporary.as_file().sync_all()?;
    temporary.persist(file).map_err(|e| e.error)?;
    Ok(())
}

/// When this run started, once [`mark_run_start`] was called.
static RUN_START: OnceLock<SystemTime> = OnceLock::new();

/// Marks the start of a run (the `rrv` binary calls it first thing): from
/// then on every write first removes the temporaries of its destination
/// that a killed earlier run left, those older than this moment. Library
/// users that never call it get no removal, so a write never touches the
/// temporary of a concurrent writer it does not know about.
pub fn mark_run_start() {
    RUN_START.get_or_init(SystemTime::now);
}

/// True when `name` is a temporary this module makes for `file_name`:
/// `.FILE_NAME.` then [`TEMPORARY_RANDOM_CHARS`] letters or digits, then `.tmp`.
fn is_temporary_of(name: &str, file_name: &str) -> bool {
    name.strip_prefix('.')
        .and_then(|rest| rest.strip_prefix(file_name))
        .and_then(|rest| rest.strip_prefix('.'))
        .and_then(|rest| rest.strip_suffix(".tmp"))
        .is_some_and(|random| {
            random.len() == TEMPORARY_RANDOM_CHARS
                && random.bytes().all(|b| b.is_ascii_alphanumeric())
        })
}

/// Removes the temporaries of `file` (see [`is_temporary_of`]) in its
/// folder last modified before `older_than`; returns those removed. Only
/// regular files of exactly that pattern are touched.
fn remove_stale_temporaries(file: &Path, older_than: SystemTime) -> io::Result<Vec<PathBuf>> {
    let Some(file_name) = file.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Ok(Vec::new());
    };
    let folder = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut removed = Vec::new();
    for entry in std::fs::read_dir(folder)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !is_temporary_of(&name, &file_name) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        let stale = meta.file_type().is_file()
            && meta.modified().is_ok_and(|modified| modified < older_than);
        if stale && std::fs::remove_file(entry.path()).is_ok() {
            removed.push(entry.path());
        }
    }
    Ok(removed)
}

/// True when `a` and `b` name the same existing file, through any path or
/// link (same device and inode on Unix; same canonical path elsewhere).
pub fn same_file(a: &Path, b: &Path) -> bool {
    let (Ok(ma), Ok(mb)) = (std::fs::metadata(a), std::fs::metadata(b)) else {
        return false;
    };
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        ma.dev() == mb.dev() && ma.ino() == mb.ino()
    }
    #[cfg(not(unix))]
    {
        let _ = (ma, mb);
        matches!(
            (std::fs::canonicalize(a), std::fs::canonicalize(b)),
            (Ok(x), Ok(y)) if x == y
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        write_atomically(&path, |w| w.write_all(b"first")).unwrap();
        let failed = write_atomically(&path, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("disk full"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn a_symbolic_link_is_followed_and_its_target_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target.xml");
        std::fs::write(&target, b"old").unwrap();
        let link = dir.path().join("link.xml");
        std::os::unix::fs::symlink("target.xml", &link).unwrap();
        write_atomically(&link, |w| w.write_all(b"new")).unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        let destination = Destination::of(&link).unwrap();
        assert!(destination.through_link && destination.file == target);
        assert!(destination.describe().contains("target.xml replaced"));
        // A dangling link creates its target.
        let dangling = dir.path().join("dangling.xml");
        std::os::unix::fs::symlink("made.xml", &dangling).unwrap();
        write_atomically(&dangling, |w| w.write_all(b"made")).unwrap();
        assert_eq!(std::fs::read(dir.path().join("made.xml")).unwrap(), b"made");
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_written_through_and_stays_a_device() {
        let null = Path::new("/dev/null");
        write_atomically(null, |w| w.write_all(b"nothing")).unwrap();
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::metadata(null)
            .unwrap()
            .file_type()
            .is_char_device());
        let destination = Destination::of(null).unwrap();
        assert_eq!(destination.special, Some("character device"));
        assert!(destination.describe().contains("written through"));
        // /dev/full refuses every write: the error comes back.
        if Path::new("/dev/full").exists() {
            assert!(write_atomically(Path::new("/dev/full"), |w| w.write_all(b"x")).is_err());
        }
    }

    #[test]
    fn only_stale_temporaries_of_the_same_output_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.xml");
        let old = SystemTime::now() - std::time::Duration::from_secs(3600);
        let make = |name: &str, modified: SystemTime| {
            let path = dir.path().join(name);
            let file = std::fs::File::create(&path).unwrap();
            file.set_modified(modified).unwrap();
            path
        };
        let stale = make(".out.xml.Ab3xYz.tmp", old);
        let fresh = make(".out.xml.Qw9rTy.tmp", SystemTime::now());
        let other_output = make(".other.xml.Ab3xYz.tmp", old);
        let other_pattern = make(".out.xml.keep.tmp", old);
        let cutoff = SystemTime::now() - std::time::Duration::from_secs(60);
        let removed = remove_stale_temporaries(&out, cutoff).unwrap();
        assert_eq!(removed, vec![stale.clone()]);
        assert!(!stale.exists());
        for kept in [fresh, other_output, other_pattern] {
            assert!(kept.exists(), "{}", kept.display());
        }
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_magic_link_to_a_pipe_is_written_through() {
        use std::io::Read;
        use std::os::fd::AsRawFd;
        let (mut reader, writer) = io::pipe().unwrap();
        // /proc/self/fd/N -> "pipe:[INODE]", a name that does not exist.
        let path = PathBuf::from(format!("/proc/self/fd/{}", writer.as_raw_fd()));
        let destination = Destination::of(&path).unwrap();
        assert_eq!(destination.special, Some("FIFO"));
        assert_eq!(destination.file, path);
        assert!(destination.describe().contains("written through"));
        let reading = std::thread::spawn(move || {
            let mut got = Vec::new();
            reader.read_to_end(&mut got).unwrap();
            got
        });
        write_atomically(&path, |w| w.write_all(b"through the pipe")).unwrap();
        drop(writer);
        assert_eq!(reading.join().unwrap(), b"through the pipe");
        // A dangling link of the ordinary kind still creates its target.
        let dir = tempfile::tempdir().unwrap();
        let dangling = dir.path().join("dangling.xml");
        std::os::unix::fs::symlink("pipe:[12345]", &dangling).unwrap();
        assert_eq!(Destination::of(&dangling).unwrap().special, None);
    }

    #[test]
    fn the_same_file_is_recognized_through_another_path() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.xml");
        std::fs::write(&a, b"x").unwrap();
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let roundabout = sub.join("..").join(".").join("a.xml");
        assert!(same_file(&a, &roundabout));
        let b = dir.path().join("b.xml");
        std::fs::write(&b, b"x").unwrap();
        assert!(!same_file(&a, &b));
        assert!(!same_file(&a, &dir.path().join("missing.xml")));
    }
}

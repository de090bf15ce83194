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
//! kernel's `/dev/stdout -> /proc/self/fd/1 -> pipe:[N]`). A file that is
//! replaced keeps its permission bits and, where the process may set
//! them, its owner and group; a read-only one (no write bit for anyone)
//! is refused, not replaced ([`Destination::ensure_replaceable`]).
//!
//! The temporaries being written are kept in a registry, so that a
//! process interrupted by a signal can remove them before it exits
//! ([`abandon_temporaries`], which the `rrv` binary calls on SIGINT and
//! SIGTERM). [`same_file`] tells the CLI whether an output is one of its
//! inputs.

use std::collections::BTreeSet;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};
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

    /// Refuses a destination that exists and is read-only: a regular file
    /// with no write bit for anyone (decided by the mode, not by an access
    /// check, which always passes for root). A missing file, a device, a
    /// FIFO or a socket passes. The error says why and names a link's
    /// target; the caller names the path.
    pub fn ensure_replaceable(&self) -> io::Result<()> {
        if self.special.is_some() {
            return Ok(());
        }
        let meta = match std::fs::metadata(&self.file) {
            Ok(meta) if meta.is_file() => meta,
            _ => return Ok(()),
        };
        #[cfg(unix)]
        let (read_only, mode) = {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o7777;
            (mode & 0o222 == 0, format!("mode {mode:04o}, "))
        };
        #[cfg(not(unix))]
        let (read_only, mode) = (meta.permissions().readonly(), String::new());
        if !read_only {
            return Ok(());
        }
        // The caller names the path; a link's target is named here.
        let what = if self.through_link {
            format!("its link target {}", self.file.display())
        } else {
            "the file".to_owned()
        };
        Err(io::Error::new(
            io::ErrorKind::PermissionDenied,
            format!(
                "{what} is read-only ({mode}no write bit for anyone) and is not replaced; \
                 give it a write bit (chmod u+w) or name another output"
            ),
        ))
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

/// A file type that is neither a regular file nor a folder, named for
/// messages: alone ("FIFO", as [`Destination::special`] holds it) and with
/// its article ("a FIFO", as the scene readers' refusals say it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct SpecialKind {
    pub(crate) name: &'static str,
    pub(crate) with_article: &'static str,
}

/// The [`SpecialKind`] of `file_type`; `None` for a regular file or a
/// folder. The one table of special files both writers and readers use.
pub(crate) fn special_file_kind(file_type: &std::fs::FileType) -> Option<SpecialKind> {
    let kind = |name, with_article| Some(SpecialKind { name, with_article });
    if file_type.is_file() || file_type.is_dir() {
        return None;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if file_type.is_char_device() {
            return kind("character device", "a character device");
        }
        if file_type.is_block_device() {
            return kind("block device", "a block device");
        }
        if file_type.is_fifo() {
            return kind("FIFO", "a FIFO");
        }
        if file_type.is_socket() {
            return kind("socket", "a socket");
        }
    }
    kind("special file", "a special file")
}

/// The name of a file type that is neither a regular file nor a folder.
fn special_kind(file_type: &std::fs::FileType) -> Option<&'static str> {
    special_file_kind(file_type).map(|k| k.name)
}

/// Writes `path` atomically with the bytes `write` produces (see the
/// module notes for links and special files). A file that is replaced
/// keeps its permission bits and, as far as the process may set them, its
/// owner and group (the owner with the group, else the group alone); a
/// read-only one is refused ([`Destination::ensure_replaceable`]). A new
/// file gets the permissions of any new file (0666 less the umask), not
/// the private ones of a temporary file.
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
    destination.ensure_replaceable()?;
    let replaced = std::fs::metadata(file).ok().filter(|meta| meta.is_file());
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
    let mut temporary = Registered::create(&builder, folder)?;
    let mut out = BufWriter::new(temporary.file());
    write(&mut out)?;
    out.into_inner().map_err(|e| e.into_error())?;
    if let Some(meta) = &replaced {
        keep_owner_and_mode(temporary.file(), meta)?;
    }
    temporary.file().sync_all()?;
    temporary.persist(file)
}

/// Gives the temporary `file` the owner, group and permission bits of
/// the file it replaces (`meta`). The owner and group are best effort
/// (only root may give a file away; an owner may give it a group it is
/// in): first both, else the group alone, else neither. The permission
/// bits are set after, since a change of owner clears the set-id bits;
/// those are not carried over (the content is new).
#[cfg(unix)]
fn keep_owner_and_mode(file: &std::fs::File, meta: &std::fs::Metadata) -> io::Result<()> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let mine = file.metadata()?;
    if (mine.uid(), mine.gid()) != (meta.uid(), meta.gid())
        && std::os::unix::fs::fchown(file, Some(meta.uid()), Some(meta.gid())).is_err()
        && mine.gid() != meta.gid()
    {
        let _ = std::os::unix::fs::fchown(file, None, Some(meta.gid()));
    }
    file.set_permissions(std::fs::Permissions::from_mode(meta.mode() & 0o777))
}

/// Off Unix only the read-only flag exists, and a read-only file is
/// refused before: nothing to carry over.
#[cfg(not(unix))]
fn keep_owner_and_mode(_file: &std::fs::File, _meta: &std::fs::Metadata) -> io::Result<()> {
    Ok(())
}

/// The temporaries being written now, by path: made and registered, or
/// renamed or removed and unregistered, under this lock, so that
/// [`abandon_temporaries`] sees every one that exists.
static OPEN_TEMPORARIES: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());

fn open_temporaries() -> MutexGuard<'static, BTreeSet<PathBuf>> {
    // A panic elsewhere while holding the lock leaves a usable set.
    OPEN_TEMPORARIES.lock().unwrap_or_else(|e| e.into_inner())
}

/// A temporary file in the registry: made, renamed into place or removed
/// (when dropped) under its lock.
struct Registered {
    temporary: Option<tempfile::NamedTempFile>,
    path: PathBuf,
}

impl Registered {
    /// Makes a temporary in `folder` as `builder` says and registers it.
    fn create(builder: &tempfile::Builder, folder: &Path) -> io::Result<Registered> {
        let mut open = open_temporaries();
        let temporary = builder.tempfile_in(folder)?;
        let path = temporary.path().to_path_buf();
        open.insert(path.clone());
        Ok(Registered {
            temporary: Some(temporary),
            path,
        })
    }

    fn file(&mut self) -> &mut std::fs::File {
        self.temporary
            .as_mut()
            .expect("a registered temporary is there until persisted")
            .as_file_mut()
    }

    /// Renames the temporary to `file` and unregisters it; on failure it
    /// is removed.
    fn persist(mut self, file: &Path) -> io::Result<()> {
        let mut open = open_temporaries();
        let temporary = self.temporary.take().expect("persisted once");
        let result = temporary.persist(file).map(|_| ()).map_err(|e| {
            // Dropping the returned temporary removes it, under the lock.
            let tempfile::PersistError { error, file } = e;
            drop(file);
            error
        });
        open.remove(&self.path);
        result
    }
}

impl Drop for Registered {
    fn drop(&mut self) {
        if let Some(temporary) = self.temporary.take() {
            let mut open = open_temporaries();
            drop(temporary);
            open.remove(&self.path);
        }
    }
}

/// What [`abandon_temporaries`] did, holding the registry's lock for as
/// long as it lives.
pub struct Abandoned {
    /// The temporaries removed: writes that had not finished.
    pub removed: Vec<PathBuf>,
    _lock: MutexGuard<'static, BTreeSet<PathBuf>>,
}

/// Removes every temporary being written now, for a process that is about
/// to exit on a signal (the `rrv` binary calls it on SIGINT and SIGTERM):
/// its outputs then stay as they were or are complete, and no temporary is
/// left. While the returned [`Abandoned`] lives no write makes or renames
/// a temporary (they wait for the lock), so it is held until the process
/// exits. Programs that never call it keep the writes as they are.
pub fn abandon_temporaries() -> Abandoned {
    abandon_where(|_| true)
}

/// [`abandon_temporaries`] for the temporaries `which` accepts (a test
/// abandons only its own, beside other tests writing).
fn abandon_where(which: impl Fn(&Path) -> bool) -> Abandoned {
    let mut open = open_temporaries();
    let chosen: Vec<PathBuf> = open.iter().filter(|path| which(path)).cloned().collect();
    let removed = chosen
        .into_iter()
        .filter(|path| {
            open.remove(path);
            std::fs::remove_file(path).is_ok()
        })
        .collect();
    Abandoned {
        removed,
        _lock: open,
    }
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

/// The name of the file `name` is a temporary of, when it is one this
/// module makes: `.FILE_NAME.` then [`TEMPORARY_RANDOM_CHARS`] letters or
/// digits, then `.tmp`.
fn temporary_of(name: &str) -> Option<&str> {
    let rest = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (file_name, random) = rest.rsplit_once('.')?;
    let random_ok =
        random.len() == TEMPORARY_RANDOM_CHARS && random.bytes().all(|b| b.is_ascii_alphanumeric());
    (random_ok && !file_name.is_empty()).then_some(file_name)
}

/// Removes the temporaries of `file` (see [`temporary_of`]) in its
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
    remove_stale_in(folder, &|name| name == file_name, older_than)
}

/// Once the run's start is marked ([`mark_run_start`]; nothing before),
/// removes the stale temporaries in `folder` of every file whose name
/// `is_output` accepts, as a write removes those of its own destination:
/// for the files of a family a run may not write again, such as the
/// snapshots of a killed run (`rrv compute` removes those of its output's
/// snapshots). Returns those removed.
pub fn remove_stale_temporaries_of(
    folder: &Path,
    is_output: impl Fn(&str) -> bool,
) -> io::Result<Vec<PathBuf>> {
    match RUN_START.get() {
        Some(&started) => remove_stale_in(folder, &is_output, started),
        None => Ok(Vec::new()),
    }
}

/// Removes the temporaries in `folder` of the files `is_output` accepts,
/// last modified before `older_than`: regular files of exactly the
/// pattern of [`temporary_of`], nothing else.
fn remove_stale_in(
    folder: &Path,
    is_output: &dyn Fn(&str) -> bool,
    older_than: SystemTime,
) -> io::Result<Vec<PathBuf>> {
    let folder = if folder.as_os_str().is_empty() {
        Path::new(".")
    } else {
        folder
    };
    let mut removed = Vec::new();
    for entry in std::fs::read_dir(folder)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !temporary_of(&name).is_some_and(is_output) {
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

    #[cfg(unix)]
    fn mode_of(path: &Path) -> u32 {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(path).unwrap().permissions().mode() & 0o7777
    }

    #[cfg(unix)]
    fn set_mode(path: &Path, mode: u32) {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_replaced_file_keeps_its_mode_and_a_new_one_gets_the_usual_mode() {
        let dir = tempfile::tempdir().unwrap();
        for mode in [0o600, 0o640, 0o755, 0o200] {
            let path = dir.path().join(format!("out-{mode:o}.xml"));
            std::fs::write(&path, b"old").unwrap();
            set_mode(&path, mode);
            write_atomically(&path, |w| w.write_all(b"new")).unwrap();
            assert_eq!(mode_of(&path), mode, "{}", path.display());
            set_mode(&path, 0o600);
            assert_eq!(std::fs::read(&path).unwrap(), b"new");
        }
        // A new file: 0666 less the umask, which no test can know, but
        // never the 0600 of a temporary unless the umask says so: the
        // same mode as a file made the ordinary way beside it.
        let ordinary = dir.path().join("ordinary");
        std::fs::write(&ordinary, b"").unwrap();
        let made = dir.path().join("made.xml");
        write_atomically(&made, |w| w.write_all(b"x")).unwrap();
        assert_eq!(mode_of(&made), mode_of(&ordinary));
    }

    #[cfg(unix)]
    #[test]
    fn a_replaced_file_keeps_its_owner_and_group_where_the_runner_may() {
        use std::os::unix::fs::MetadataExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("theirs.xml");
        std::fs::write(&path, b"old").unwrap();
        set_mode(&path, 0o600);
        // Only root may give a file away; anyone else checks that the
        // owner and group of their own file are kept (a new temporary is
        // theirs anyway), and says what was not checked.
        let given = std::os::unix::fs::chown(&path, Some(65534), Some(65534)).is_ok();
        if !given {
            eprintln!(
                "not root: a file of another owner cannot be made, owner kept as the runner's"
            );
        }
        let before = std::fs::metadata(&path).unwrap();
        write_atomically(&path, |w| w.write_all(b"new")).unwrap();
        let after = std::fs::metadata(&path).unwrap();
        assert_eq!((after.uid(), after.gid()), (before.uid(), before.gid()));
        if given {
            assert_eq!((after.uid(), after.gid()), (65534, 65534));
        }
        assert_eq!(mode_of(&path), 0o600);
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }

    #[cfg(unix)]
    #[test]
    fn a_read_only_file_is_refused_directly_or_through_a_link() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frozen.xml");
        std::fs::write(&path, b"old").unwrap();
        set_mode(&path, 0o444);
        let e = write_atomically(&path, |w| w.write_all(b"new")).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::PermissionDenied);
        let said = e.to_string();
        assert!(
            said.contains("read-only") && said.contains("0444"),
            "{said}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(mode_of(&path), 0o444);
        // Through a link into another folder: the target is named.
        let elsewhere = tempfile::tempdir().unwrap();
        let link = elsewhere.path().join("link.xml");
        std::os::unix::fs::symlink(&path, &link).unwrap();
        let e = write_atomically(&link, |w| w.write_all(b"new")).unwrap_err();
        assert!(e.to_string().contains(&path.display().to_string()), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        // No temporary left in either folder.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        assert_eq!(std::fs::read_dir(elsewhere.path()).unwrap().count(), 1);
        // A link to a writable target keeps that target's mode.
        set_mode(&path, 0o640);
        write_atomically(&link, |w| w.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert_eq!(mode_of(&path), 0o640);
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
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
    fn abandoned_temporaries_are_removed_and_the_output_left_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.xml");
        write_atomically(&path, |w| w.write_all(b"first")).unwrap();
        let mine = |p: &Path| p.starts_with(dir.path());
        let result = write_atomically(&path, |w| {
            w.write_all(b"half")?;
            w.flush()?;
            // A signal comes in the middle of the write.
            let abandoned = abandon_where(mine);
            assert_eq!(abandoned.removed.len(), 1, "{:?}", abandoned.removed);
            let name = abandoned.removed[0].file_name().unwrap().to_string_lossy();
            assert_eq!(temporary_of(&name), Some("out.xml"));
            assert!(!abandoned.removed[0].exists());
            Ok(())
        });
        // Here the process would have exited; going on, the rename fails.
        assert!(result.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        // Nothing of this folder is registered any more.
        assert!(abandon_where(mine).removed.is_empty());
    }

    #[test]
    fn the_temporaries_of_a_family_of_files_are_found_by_name() {
        assert_eq!(temporary_of(".out.xml.Ab3xYz.tmp"), Some("out.xml"));
        assert_eq!(
            temporary_of(".lit.snapshot-000031.xml.k3Jd9Q.tmp"),
            Some("lit.snapshot-000031.xml")
        );
        for not_one in [
            "out.xml.Ab3xYz.tmp",
            ".out.xml.keep.tmp",
            ".out.xml.Ab3x-z.tmp",
            "..Ab3xYz.tmp",
            ".out.xml.Ab3xYz",
        ] {
            assert_eq!(temporary_of(not_one), None, "{not_one}");
        }
        let dir = tempfile::tempdir().unwrap();
        let old = SystemTime::now() - std::time::Duration::from_secs(3600);
        let make = |name: &str| {
            let path = dir.path().join(name);
            std::fs::File::create(&path)
                .unwrap()
                .set_modified(old)
                .unwrap();
            path
        };
        let snapshot = make(".lit.snapshot-000031.xml.k3Jd9Q.tmp");
        let other = make(".other.snapshot-000031.xml.k3Jd9Q.tmp");
        let cutoff = SystemTime::now() - std::time::Duration::from_secs(60);
        let removed = remove_stale_in(
            dir.path(),
            &|name| name.starts_with("lit.snapshot-"),
            cutoff,
        )
        .unwrap();
        assert_eq!(removed, vec![snapshot.clone()]);
        assert!(!snapshot.exists() && other.exists());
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

//! The patch cache's disk tier: encoded rows that do not fit the memory
//! budget, appended to one spill file and read back by offset. The file is
//! created without a name (`tempfile::tempfile_in`: unlinked as soon as it
//! is open), so no exit, a kill included, leaves it behind. Rows are never
//! rewritten: a block is written once and read any number of times.
//!
//! Each block carries its row, its length and a 64-bit checksum of its
//! bytes; a read that comes back short, from another row or with another
//! checksum (the file truncated or overwritten under the run) is refused,
//! and the cache recomputes the row instead of solving with a wrong one.
//! A write that fails (the size limit, a full disk, any I/O error) turns
//! the tier off for the rest of the run; what is already written stays
//! readable.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Where a block lies in the spill file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SpillSlot {
    offset: u64,
    len: u32,
}

impl SpillSlot {
    /// Bytes of the block's payload (the encoded row).
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// Whether the payload is empty (never, for an encoded row).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Why a spill file could not be made.
#[derive(Debug, thiserror::Error)]
#[error(
    "cannot create a spill file in {} (the disk tier of the cache: name a writable \
     directory with --spill-dir DIR, or recompute rows instead with --no-spill)",
    dir.display()
)]
pub struct SpillCreateError {
    /// The directory asked for.
    pub dir: PathBuf,
    /// What the system said.
    #[source]
    pub source: std::io::Error,
}

/// Why a block could not be read back.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpillReadError {
    /// Reading failed, or came back short (the file was truncated).
    #[error("spill file read failed")]
    Io(#[from] std::io::Error),
    /// The block's header or checksum does not match what was written.
    #[error("spill block of row {row} is corrupt ({what})")]
    Corrupt {
        /// The row asked for.
        row: u32,
        /// What did not match.
        what: &'static str,
    },
}

const MAGIC: u32 = 0x5352_5652; // "RVRS"
const HEADER: usize = 20; // magic, row, len (u32 each), checksum (u64)

/// A 64-bit checksum of `bytes`, eight bytes at a time.
pub fn checksum(bytes: &[u8]) -> u64 {
    const K: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut h = K ^ bytes.len() as u64;
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let w = u64::from_le_bytes(c.try_into().expect("8 bytes"));
        h = (h.rotate_left(23) ^ w).wrapping_mul(K);
    }
    let mut tail = [0u8; 8];
    tail[..chunks.remainder().len()].copy_from_slice(chunks.remainder());
    h = (h.rotate_left(23) ^ u64::from_le_bytes(tail)).wrapping_mul(K);
    h ^ (h >> 32)
}

/// An append-only file of encoded rows, gone when dropped or killed.
pub struct SpillFile {
    file: File,
    dir: PathBuf,
    end: u64,
    limit: u64,
    failure: Option<String>,
    header: Vec<u8>,
}

impl SpillFile {
    /// A new, already unlinked spill file in `dir` that takes at most
    /// `limit` bytes.
    pub fn create(dir: &Path, limit: u64) -> Result<SpillFile, SpillCreateError> {
        let file = tempfile::tempfile_in(dir).map_err(|source| SpillCreateError {
            dir: dir.to_owned(),
            source,
        })?;
        Ok(SpillFile {
            file,
            dir: dir.to_owned(),
            end: 0,
            limit,
            failure: None,
            header: Vec::with_capacity(HEADER),
        })
    }

    /// The directory it lives in.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Bytes written so far (headers included).
    pub fn bytes(&self) -> u64 {
        self.end
    }

    /// The size limit.
    pub fn limit(&self) -> u64 {
        self.limit
    }

    /// Why the tier stopped taking rows, once it has.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// Appends the block of row `row`. Returns `None`, and takes no more
    /// blocks, when the limit is reached or the write fails.
    pub fn append(&mut self, row: u32, block: &[u8]) -> Option<SpillSlot> {
        if self.failure.is_some() {
            return None;
        }
        let total = (HEADER + block.len()) as u64;
        if self.end + total > self.limit || block.len() > u32::MAX as usize {
            self.failure = Some(format!(
                "the spill file reached its limit of {} bytes",
                self.limit
            ));
            return None;
        }
        self.header.clear();
        self.header.extend_from_slice(&MAGIC.to_le_bytes());
        self.header.extend_from_slice(&row.to_le_bytes());
        self.header
            .extend_from_slice(&(block.len() as u32).to_le_bytes());
        self.header
            .extend_from_slice(&checksum(block).to_le_bytes());
        let written = self
            .file
            .write_all_at(&self.header, self.end)
            .and_then(|_| self.file.write_all_at(block, self.end + HEADER as u64));
        if let Err(e) = written {
            self.failure = Some(format!("writing the spill file failed: {e}"));
            return None;
        }
        let slot = SpillSlot {
            offset: self.end,
            len: block.len() as u32,
        };
        self.end += total;
        Some(slot)
    }

    /// Reads the block of row `row` at `slot` into `out` and checks it.
    pub fn read(&self, row: u32, slot: SpillSlot, out: &mut Vec<u8>) -> Result<(), SpillReadError> {
        out.resize(HEADER + slot.len(), 0);
        self.file.read_exact_at(out, slot.offset)?;
        let word = |k: usize| u32::from_le_bytes(out[k..k + 4].try_into().expect("4 bytes"));
        if word(0) != MAGIC {
            return Err(SpillReadError::Corrupt { row, what: "magic" });
        }
        if word(4) != row {
            return Err(SpillReadError::Corrupt { row, what: "row" });
        }
        if word(8) as usize != slot.len() {
            return Err(SpillReadError::Corrupt {
                row,
                what: "length",
            });
        }
        let sum = u64::from_le_bytes(out[12..20].try_into().expect("8 bytes"));
        if checksum(&out[HEADER..]) != sum {
            return Err(SpillReadError::Corrupt {
                row,
                what: "checksum",
            });
        }
        out.drain(..HEADER);
        Ok(())
    }

    /// Truncates the file to `len` bytes, as a fault would (tests).
    #[cfg(test)]
    pub(crate) fn truncate_for_test(&self, len: u64) {
        self.file.set_len(len).unwrap();
    }

    /// Overwrites one byte at `offset`, as a fault would (tests).
    #[cfg(test)]
    pub(crate) fn corrupt_for_test(&self, offset: u64) {
        let mut b = [0u8];
        self.file.read_exact_at(&mut b, offset).unwrap();
        self.file.write_all_at(&[b[0] ^ 0x55], offset).unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_read_back_and_the_file_has_no_name() {
        let dir = tempfile::tempdir().unwrap();
        let mut spill = SpillFile::create(dir.path(), 1 << 20).unwrap();
        let a = spill.append(3, b"hello").unwrap();
        let b = spill.append(9, &[7u8; 1000]).unwrap();
        let mut out = Vec::new();
        spill.read(9, b, &mut out).unwrap();
        assert_eq!(out, vec![7u8; 1000]);
        spill.read(3, a, &mut out).unwrap();
        assert_eq!(out, b"hello");
        assert_eq!(spill.bytes(), (2 * HEADER + 1005) as u64);
        // Nothing in the directory: the file was unlinked when opened.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        // Asking for another row at that place is refused.
        assert!(matches!(
            spill.read(4, a, &mut out),
            Err(SpillReadError::Corrupt { what: "row", .. })
        ));
    }

    #[test]
    fn a_truncated_or_overwritten_file_is_noticed() {
        let dir = tempfile::tempdir().unwrap();
        let mut spill = SpillFile::create(dir.path(), 1 << 20).unwrap();
        let a = spill.append(1, &[1u8; 100]).unwrap();
        let b = spill.append(2, &[2u8; 100]).unwrap();
        let mut out = Vec::new();
        spill.corrupt_for_test(a.offset + HEADER as u64 + 50);
        assert!(matches!(
            spill.read(1, a, &mut out),
            Err(SpillReadError::Corrupt {
                what: "checksum",
                ..
            })
        ));
        spill.truncate_for_test(b.offset + 30);
        assert!(matches!(
            spill.read(2, b, &mut out),
            Err(SpillReadError::Io(_))
        ));
    }

    #[test]
    fn the_limit_turns_the_tier_off_and_keeps_what_was_written() {
        let dir = tempfile::tempdir().unwrap();
        let mut spill = SpillFile::create(dir.path(), 300).unwrap();
        let a = spill.append(1, &[1u8; 200]).unwrap();
        assert!(spill.append(2, &[2u8; 200]).is_none());
        assert!(spill.failure().unwrap().contains("limit"));
        // Even a block that would fit is refused now: the tier is off.
        assert!(spill.append(3, &[3u8; 1]).is_none());
        let mut out = Vec::new();
        spill.read(1, a, &mut out).unwrap();
        assert_eq!(out.len(), 200);
    }

    #[test]
    fn a_missing_directory_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no-such-dir");
        let e = SpillFile::create(&missing, 1 << 20).err().unwrap();
        assert!(e.to_string().contains("no-such-dir"), "{e}");
    }
}

//! Memory: how much a run may take, and what happens when it takes more.
//! [`available_memory`] is the lower of what the machine has available
//! (`MemAvailable` in /proc/meminfo) and what the process's address-space
//! limit (`RLIMIT_AS`, `ulimit -v`) leaves, so that a guard that compares
//! an estimate with it refuses before the allocator would fail.
//! [`OutOfMemory`] is the error of an allocation that fails all the same
//! (an environment failure, exit 1), and [`try_vec`] / [`try_filled`]
//! make the vectors input sizes through `Vec::try_reserve_exact`, so that
//! such a failure is that error rather than an abort. It stands just above
//! the leaves (it writes byte counts through `units`): every layer may
//! use it.

use crate::units::human_bytes;

/// An allocation that failed: what it was for and how many bytes it asked.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("out of memory: {what} needs {} that could not be allocated", human_bytes(*bytes as f64))]
pub struct OutOfMemory {
    /// What the memory was for ("the patches", "the patch exposures").
    pub what: &'static str,
    /// The bytes asked for.
    pub bytes: u64,
}

/// An empty vector with room for exactly `n` elements, or [`OutOfMemory`]
/// naming `what` when the allocator (or the size) refuses.
pub fn try_vec<T>(n: usize, what: &'static str) -> Result<Vec<T>, OutOfMemory> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| OutOfMemory {
        what,
        bytes: (n as u64).saturating_mul(std::mem::size_of::<T>() as u64),
    })?;
    Ok(v)
}

/// `vec![value; n]`, or [`OutOfMemory`] naming `what`.
pub fn try_filled<T: Clone>(value: T, n: usize, what: &'static str) -> Result<Vec<T>, OutOfMemory> {
    let mut v = try_vec(n, what)?;
    v.resize(n, value);
    Ok(v)
}

/// The items of `items` (exactly `items.len()` of them) in a vector, or
/// [`OutOfMemory`] naming `what`.
pub fn try_collect<T>(
    items: impl ExactSizeIterator<Item = T>,
    what: &'static str,
) -> Result<Vec<T>, OutOfMemory> {
    let mut v = try_vec(items.len(), what)?;
    v.extend(items);
    Ok(v)
}

/// Which limit [`available_memory`] found lowest.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// The machine's available memory (`MemAvailable`).
    Machine,
    /// The process's address-space limit (`RLIMIT_AS`, `ulimit -v`), less
    /// the address space already in use.
    AddressSpace,
}

/// Bytes a run may still allocate, and which limit says so.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Available {
    /// The bytes.
    pub bytes: u64,
    /// The limit they come from.
    pub limit: Limit,
}

impl Available {
    /// "23.1 GiB available on this machine", "1.9 GiB left under the
    /// process's address-space limit (ulimit -v)".
    pub fn describe(&self) -> String {
        match self.limit {
            Limit::Machine => format!(
                "{} available on this machine",
                human_bytes(self.bytes as f64)
            ),
            Limit::AddressSpace => format!(
                "{} left under the process's address-space limit (ulimit -v)",
                human_bytes(self.bytes as f64)
            ),
        }
    }
}

/// The bytes this process may still allocate: the lower of the machine's
/// `MemAvailable` and the address-space limit's headroom (the soft
/// `RLIMIT_AS` less this process's `VmSize`); `None` where neither is
/// known (no /proc, no limit).
pub fn available_memory() -> Option<Available> {
    let machine = machine_available().map(|bytes| Available {
        bytes,
        limit: Limit::Machine,
    });
    let address = address_space_headroom().map(|bytes| Available {
        bytes,
        limit: Limit::AddressSpace,
    });
    match (machine, address) {
        (Some(m), Some(a)) => Some(if a.bytes < m.bytes { a } else { m }),
        (m, a) => m.or(a),
    }
}

/// `MemAvailable` from /proc/meminfo, in bytes.
fn machine_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    kib_field(&text, "MemAvailable:")
}

/// A "Name:   1234 kB" line of a /proc file, in bytes.
fn kib_field(text: &str, name: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with(name))?;
    let kib: u64 = line[name.len()..]
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib.saturating_mul(1024))
}

/// The soft address-space limit less the address space in use (`VmSize`
/// of /proc/self/status); `None` without a limit.
fn address_space_headroom() -> Option<u64> {
    let limit = address_space_limit()?;
    let used = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|text| kib_field(&text, "VmSize:"))
        .unwrap_or(0);
    Some(limit.saturating_sub(used))
}

/// The soft `RLIMIT_AS`, in bytes; `None` when unlimited or unknown.
#[cfg(unix)]
fn address_space_limit() -> Option<u64> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes one rlimit through a valid pointer.
    let status = unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut limit) };
    // rlim_t is u64 on Linux, not on every unix.
    #[allow(clippy::unnecessary_cast)]
    let bytes = limit.rlim_cur as u64;
    (status == 0 && limit.rlim_cur != libc::RLIM_INFINITY).then_some(bytes)
}

#[cfg(not(unix))]
fn address_space_limit() -> Option<u64> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_impossible_vector_is_an_error_not_an_abort() {
        let e = try_vec::<u64>(usize::MAX / 16, "the test's vector").unwrap_err();
        assert_eq!(e.what, "the test's vector");
        assert_eq!(e.bytes, (usize::MAX / 16) as u64 * 8);
        assert!(e
            .to_string()
            .starts_with("out of memory: the test's vector needs "));
        let v = try_filled(7u8, 5, "five").unwrap();
        assert_eq!(v, [7; 5]);
        assert_eq!(v.capacity(), 5);
        assert_eq!(try_collect(0..3u32, "three").unwrap(), [0, 1, 2]);
    }

    #[test]
    fn proc_fields_are_read_in_bytes() {
        let text = "MemTotal:       24683716 kB\nMemAvailable:   23095496 kB\n";
        assert_eq!(kib_field(text, "MemAvailable:"), Some(23095496 * 1024));
        assert_eq!(kib_field(text, "VmSize:"), None);
    }

    #[test]
    fn the_available_memory_is_positive_where_proc_says_it() {
        if let Some(available) = available_memory() {
            assert!(available.bytes > 0, "{available:?}");
            assert!(
                available.describe().contains("available") || available.describe().contains("left")
            );
        }
    }
}

//! The memory guard of `rrv compute` end to end: a patch count too large
//! for the memory the process may allocate is refused before anything is
//! allocated (exit 2, the scene, the patches and both figures in the
//! message), the address-space limit (`ulimit -v`) counts when it is
//! lower than the machine's memory, and the guard's figure for a moderate
//! run is at least the peak resident memory the run reaches (measured by
//! `wait4`, for this child alone).

use rrv::pipeline::{MemoryEstimate, Workload};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// What a finished child did: its exit code, its output, and its peak
/// resident memory in bytes.
struct Finished {
    code: Option<i32>,
    stdout: String,
    stderr: String,
    peak_bytes: u64,
}

/// Runs `sh -c 'ulimit -v KIB; exec rrv ARGS'` (no limit when `kib` is
/// `None`) and waits for it with `wait4`, which reports the child's own
/// peak resident memory (the shell execs rrv, so it is rrv's).
fn run_measured(kib: Option<u64>, args: &[&str], dir: &Path) -> Finished {
    let limit = kib.map_or(String::new(), |k| format!("ulimit -v {k} && "));
    let (out, err) = (dir.join("stdout"), dir.join("stderr"));
    let child = Command::new("sh")
        .arg("-c")
        .arg(format!("{limit}exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_rrv"))
        .args(args)
        .stdout(Stdio::from(std::fs::File::create(&out).unwrap()))
        .stderr(Stdio::from(std::fs::File::create(&err).unwrap()))
        .spawn()
        .expect("sh runs");
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: rusage is plain data; wait4 fills it for the child reaped.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waits for our own child, once; `child` is not waited for.
    let reaped = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(reaped, pid, "wait4: {}", std::io::Error::last_os_error());
    std::mem::forget(child);
    Finished {
        code: libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status)),
        stdout: std::fs::read_to_string(&out).unwrap(),
        stderr: std::fs::read_to_string(&err).unwrap(),
        // ru_maxrss is in KiB on Linux.
        peak_bytes: usage.ru_maxrss as u64 * 1024,
    }
}

/// Eighty million patches of the Cornell box need far more than 16 GiB
/// (the mesh alone is 18.8 GiB): refused at once, before the mesh, with
/// exit 2 and the figures; the process stays small.
#[test]
fn eighty_million_patches_are_refused_before_anything_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/cornell-box.xml");
    let out = dir.path().join("out.xml");
    let args = [
        "compute",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
        "--patches",
        "80000000",
    ];
    // 16 GiB of address space, so that the test means the same on any
    // machine (where the machine has less available, that is lower).
    let run = run_measured(Some(16 << 20), &args, dir.path());
    assert_eq!(run.code, Some(2), "{}{}", run.stdout, run.stderr);
    let e = &run.stderr;
    assert!(e.contains("cornell-box.xml"), "{e}");
    assert!(
        e.contains("would make 6") || e.contains("would make 7"),
        "{e}"
    );
    assert!(
        e.contains(" patches, and computing with them needs about "),
        "{e}"
    );
    assert!(e.contains("GiB of memory"), "{e}");
    assert!(
        e.contains("available on this machine") || e.contains("address-space limit"),
        "{e}"
    );
    assert!(e.contains("a smaller --patches makes fewer patches"), "{e}");
    assert!(!out.exists());
    assert!(
        run.peak_bytes < 512 << 20,
        "the refusal allocated {} bytes",
        run.peak_bytes
    );
}

/// Under an address-space limit lower than the machine's memory, the
/// limit is what the guard compares with, and it says so: five million
/// patches pass a 4 GiB limit's headroom by far.
#[test]
fn the_address_space_limit_counts_when_it_is_lower() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/cornell-box.xml");
    let out = dir.path().join("out.xml");
    let args = [
        "compute",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
        "--patches",
        "5000000",
    ];
    let run = run_measured(Some(4 << 20), &args, dir.path());
    assert_eq!(run.code, Some(2), "{}{}", run.stdout, run.stderr);
    assert!(
        run.stderr
            .contains("left under the process's address-space limit (ulimit -v)"),
        "{}",
        run.stderr
    );
}

/// The guard's figure for a run of 65,537 patches (two plates that
/// neither reflect nor, one of them, emit, and a speck that reflects: one
/// row) is at least the peak resident memory the run reaches.
#[test]
fn the_guard_figure_covers_the_peak_of_a_moderate_run() {
    let dir = tempfile::tempdir().unwrap();
    let scene_path = repo("tests/data/memory-plates.xml");
    let out = dir.path().join("out.xml");
    let args = [
        "compute",
        scene_path.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
        "--divide",
        "1e-4",
        "--cache",
        "1",
    ];
    let run = run_measured(None, &args, dir.path());
    assert_eq!(run.code, Some(0), "{}{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("patches      65537 "), "{}", run.stdout);
    let scene = rrv::scene::load_scene(&scene_path).unwrap();
    let subdivision = rrv::mesh::estimate_subdivision(&scene, 1e-4).unwrap();
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let estimate = MemoryEstimate::new(
        &subdivision,
        Workload::Matrix {
            cache_bytes: 1 << 20,
        },
        threads,
    );
    assert_eq!(estimate.patches, 65537);
    assert!(
        estimate.total >= run.peak_bytes,
        "the guard counts {} bytes ({}), the run peaked at {}",
        estimate.total,
        estimate.describe(),
        run.peak_bytes
    );
}

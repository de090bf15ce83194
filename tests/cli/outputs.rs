//! What becomes of outputs through the binary when they are not plain new
//! files, and of a run that does not end by itself: a replaced output
//! keeps its mode and owner, a read-only one is refused, `-o /dev/stdout`
//! into a pipe is written through, SIGINT and SIGTERM leave no temporary
//! and only whole outputs (exit 130 / 143), and a resumed run goes on
//! numbering its snapshots from the one it resumes.

use crate::common;
use rrv::scene::load_scene;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn rrv() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn run(args: &[&str]) -> Output {
    rrv().args(args).output().expect("rrv runs")
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// `rrv divide` of the furnace cube (48 patches) to `out`.
fn divide_to(out: &Path) -> Output {
    let scene = repo("scenes/furnace-cube.xml");
    run(&[
        "divide",
        scene.to_str().unwrap(),
        "--divide",
        "0.5",
        "-o",
        out.to_str().unwrap(),
    ])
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
fn a_replaced_output_keeps_its_mode_and_owner_and_a_read_only_one_is_refused() {
    use std::os::unix::fs::MetadataExt;
    let dir = tempfile::tempdir().unwrap();
    // A private output of another user (where the runner is root and may
    // make one) comes back private and theirs.
    let private = dir.path().join("private.xml");
    std::fs::write(&private, "old").unwrap();
    set_mode(&private, 0o600);
    let given = std::os::unix::fs::chown(&private, Some(65534), Some(65534)).is_ok();
    if !given {
        eprintln!("not root: the output of another user is not made; its mode still checked");
    }
    let before = std::fs::metadata(&private).unwrap();
    let result = divide_to(&private);
    assert!(result.status.success(), "{}", text(&result));
    assert_eq!(mode_of(&private), 0o600);
    let after = std::fs::metadata(&private).unwrap();
    assert_eq!((after.uid(), after.gid()), (before.uid(), before.gid()));
    assert_eq!(load_scene(&private).unwrap().triangle_count(), 48);

    // A read-only output is refused before any work, named, and kept:
    // exit 1, the environment's failure, as for any output not written.
    let frozen = dir.path().join("frozen.xml");
    std::fs::write(&frozen, "old").unwrap();
    set_mode(&frozen, 0o444);
    let result = divide_to(&frozen);
    assert_eq!(result.status.code(), Some(1), "{}", text(&result));
    assert!(text(&result).contains("frozen.xml"), "{}", text(&result));
    assert!(text(&result).contains("read-only"), "{}", text(&result));
    assert_eq!(std::fs::read_to_string(&frozen).unwrap(), "old");
    assert_eq!(mode_of(&frozen), 0o444);

    // Through a link, a read-only target in another folder is refused and
    // named; a writable one is replaced with its mode, the link kept.
    let elsewhere = tempfile::tempdir().unwrap();
    let target = elsewhere.path().join("target.xml");
    std::fs::write(&target, "old").unwrap();
    set_mode(&target, 0o444);
    let link = dir.path().join("link.xml");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let result = divide_to(&link);
    assert_eq!(result.status.code(), Some(1), "{}", text(&result));
    assert!(
        text(&result).contains(&target.display().to_string()),
        "{}",
        text(&result)
    );
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "old");
    set_mode(&target, 0o640);
    let result = divide_to(&link);
    assert!(result.status.success(), "{}", text(&result));
    assert!(text(&result).contains("its target"), "{}", text(&result));
    assert_eq!(mode_of(&target), 0o640);
    assert_eq!(load_scene(&target).unwrap().triangle_count(), 48);
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    // No temporary anywhere.
    for folder in [dir.path(), elsewhere.path()] {
        assert_eq!(temporaries(folder), Vec::<String>::new());
    }
}

#[cfg(target_os = "linux")]
#[test]
fn dev_stdout_into_a_pipe_is_written_through() {
    // Output pipes stdout: /dev/stdout -> /proc/self/fd/1 -> pipe:[N].
    let result = rrv()
        .args([
            "divide",
            repo("scenes/furnace-cube.xml").to_str().unwrap(),
            "--divide",
            "0.5",
            "-o",
            "/dev/stdout",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert_eq!(result.status.code(), Some(0), "{}", text(&result));
    let received = String::from_utf8(result.stdout.clone()).unwrap();
    let scene = rrv::scene::parse_scene(&received, Path::new("stdout.xml")).unwrap();
    assert_eq!(scene.triangle_count(), 48);
    let said = String::from_utf8_lossy(&result.stderr);
    assert!(
        said.contains("FIFO") && said.contains("written through"),
        "{said}"
    );
}

/// The names of the temporaries in `folder` (`*.tmp`).
fn temporaries(folder: &Path) -> Vec<String> {
    std::fs::read_dir(folder)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name.ends_with(".tmp"))
        .collect()
}

/// The complete snapshots beside `out.xml` in `folder`, sorted by name.
fn snapshots(folder: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(folder)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            name.starts_with("out.snapshot-") && name.ends_with(".xml")
        })
        .collect();
    found.sort();
    found
}

/// Starts `rrv compute` of the bright sphere writing `out.xml`, its
/// matrix and a snapshot after every iteration into `folder`, sends it
/// `signal` (by `kill`) once three snapshots are written, and checks that
/// it exits 128 + `number`, leaves no temporary and only whole outputs:
/// `out.xml` as it was (`old`) or complete.
#[cfg(unix)]
fn interrupted_with(signal: &str, number: i32, old: Option<&str>) {
    let dir = tempfile::tempdir().unwrap();
    let scene = common::bright_sphere(dir.path());
    let out = dir.path().join("out.xml");
    if let Some(old) = old {
        std::fs::write(&out, old).unwrap();
    }
    let matrix = dir.path().join("sphere.mtx");
    let mut child = rrv()
        .args([
            "compute",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ])
        .args(["--solver", "jacobi", "--tolerance", "1e-10", "--quiet"])
        .args(["--patches", "triangles", "--snapshot-every", "1"])
        .args(["--save-matrix", matrix.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while snapshots(dir.path()).len() < 3 {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the solve ended ({status}) before the signal: make it longer");
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no snapshot appeared"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let sent = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success(), "kill -{signal} failed");
    let result = child.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&result.stderr).into_owned();
    assert_eq!(
        result.status.code(),
        Some(128 + number),
        "{signal}: {:?} {said}",
        result.status
    );
    assert!(
        said.contains(&format!("interrupted by SIG{signal}")),
        "{said}"
    );
    assert_eq!(temporaries(dir.path()), Vec::<String>::new(), "{said}");
    // Every output is whole: the snapshots and the matrix were written
    // before the signal; the final output was not reached, or is complete.
    let taken = snapshots(dir.path());
    assert!(taken.len() >= 3);
    for snapshot in &taken {
        let scene = load_scene(snapshot).unwrap_or_else(|e| panic!("{}: {e}", snapshot.display()));
        assert_eq!(scene.triangle_count(), 360, "{}", snapshot.display());
    }
    rrv::matrix::market::load_matrix_market(&matrix, 360).unwrap();
    match old {
        Some(old) if std::fs::read_to_string(&out).is_ok_and(|now| now == old) => {}
        _ if !out.exists() => assert!(old.is_none(), "the old output was removed"),
        _ => assert_eq!(load_scene(&out).unwrap().triangle_count(), 360),
    }
}

#[cfg(unix)]
#[test]
fn sigint_removes_the_temporaries_and_exits_130() {
    interrupted_with("INT", 2, None);
}

#[cfg(unix)]
#[test]
fn sigterm_keeps_the_old_output_and_exits_143() {
    interrupted_with("TERM", 15, Some("<scene/>"));
}

/// The iteration a snapshot's comment says it was written after.
fn iteration_said(snapshot: &Path) -> usize {
    let text = std::fs::read_to_string(snapshot).unwrap();
    let (_, after) = text
        .split_once("snapshot after iteration ")
        .unwrap_or_else(|| panic!("{}: no iteration", snapshot.display()));
    after[..after.find(' ').unwrap()].parse().unwrap()
}

#[test]
fn a_resumed_run_goes_on_numbering_its_snapshots() {
    let dir = tempfile::tempdir().unwrap();
    let scene = common::bright_sphere(dir.path());
    let matrix = dir.path().join("sphere.mtx");
    let out = dir.path().join("out.xml");
    let compute = |iterations: &str, extra: &[&str]| {
        let mut args = vec![
            "compute",
            scene.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--solver",
            "jacobi",
            "--tolerance",
            "1e-10",
            "--quiet",
            "--patches",
            "triangles",
            "--snapshot-every",
            "10",
            "--max-iterations",
            iterations,
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    // The first run stops after 35 iterations (unconverged: exit 1), with
    // snapshots 10, 20 and 30, as a run killed after its third.
    let first = compute("35", &["--save-matrix", matrix.to_str().unwrap()]);
    assert_eq!(first.status.code(), Some(1), "{}", text(&first));
    let names = |folder: &Path| -> Vec<String> {
        snapshots(folder)
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect()
    };
    assert_eq!(
        names(dir.path()),
        [
            "out.snapshot-000010.xml",
            "out.snapshot-000020.xml",
            "out.snapshot-000030.xml"
        ]
    );
    // What a kill while writing a snapshot leaves, one the resumed run
    // does not write again, and a temporary of another output.
    let make = |name: &str| common::hour_old_file(dir.path(), name);
    let stale = make(".out.snapshot-000035.xml.k3Jd9Q.tmp");
    let other = make(".other.snapshot-000035.xml.k3Jd9Q.tmp");
    // Resumed as the guide says: from the last snapshot by name.
    let newest = snapshots(dir.path()).pop().unwrap();
    let resumed = compute(
        "25",
        &[
            "--matrix",
            matrix.to_str().unwrap(),
            "--resume",
            newest.to_str().unwrap(),
        ],
    );
    assert_eq!(resumed.status.code(), Some(1), "{}", text(&resumed));
    assert!(
        text(&resumed).contains("numbered on from the resumed iteration 30"),
        "{}",
        text(&resumed)
    );
    assert_eq!(
        names(dir.path()),
        [
            "out.snapshot-000010.xml",
            "out.snapshot-000020.xml",
            "out.snapshot-000030.xml",
            "out.snapshot-000040.xml",
            "out.snapshot-000050.xml"
        ]
    );
    // The last by name is the newest, and says so.
    let last = snapshots(dir.path()).pop().unwrap();
    assert_eq!(iteration_said(&last), 50);
    assert!(!stale.exists(), "the killed run's snapshot temporary stays");
    assert!(other.exists());
    // Snapshot 50 of the resumed run is iteration 50 of one run.
    let straight_dir = dir.path().join("straight");
    std::fs::create_dir(&straight_dir).unwrap();
    let straight_out = straight_dir.join("out.xml");
    let straight = run(&[
        "compute",
        scene.to_str().unwrap(),
        "-o",
        straight_out.to_str().unwrap(),
        "--solver",
        "jacobi",
        "--quiet",
        "--patches",
        "triangles",
        "--matrix",
        matrix.to_str().unwrap(),
        "--steps",
        "50",
    ]);
    assert!(straight.status.success(), "{}", text(&straight));
    let (a, b) = (common::radiosity(&last), common::radiosity(&straight_out));
    assert_eq!(a.len(), b.len());
    let scale = b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = a
        .iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs() / scale)
        .fold(0.0f64, f64::max);
    assert!(
        worst < 1e-9,
        "snapshot 50 differs from iteration 50 by {worst:e}"
    );
}

#[test]
fn quiet_divide_and_export_write_their_file_and_say_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    let cut = dir.path().join("cut.xml");
    let ply = dir.path().join("cut.ply");
    let said = |args: &[&str]| {
        let output = run(args);
        assert!(output.status.success(), "{}", text(&output));
        String::from_utf8_lossy(&output.stderr).into_owned()
    };
    let scene = scene.to_str().unwrap();
    let (cut_s, ply_s) = (cut.to_str().unwrap(), ply.to_str().unwrap());
    // Without -q each says what it wrote; with it, nothing.
    assert!(said(&["divide", scene, "-o", cut_s]).contains("rrv: wrote "));
    assert_eq!(said(&["divide", scene, "-o", cut_s, "-q"]), "");
    assert!(load_scene(&cut).is_ok());
    assert!(said(&["export", cut_s, "-o", ply_s]).contains("rrv: wrote "));
    assert_eq!(said(&["export", cut_s, "-o", ply_s, "--quiet"]), "");
    assert!(std::fs::metadata(&ply).unwrap().len() > 0);
}

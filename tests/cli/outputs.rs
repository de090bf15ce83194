//! What becomes of outputs through the binary when they are not plain new
//! files: a replaced output
//! keeps its mode and owner, a read-only one is refused, and `-o /dev/stdout`
//! into a pipe is written through.

use rrv::scene::load_scene;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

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

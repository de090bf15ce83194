//! What becomes of outputs through the binary when they are not plain new
//! files: `-o /dev/stdout` into a pipe is written through.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn rrv() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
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

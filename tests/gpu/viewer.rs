//! The window viewer in a real X server: Xvfb (through `xvfb-run` when
//! present, else an `Xvfb` started here), the `rrv view` binary with
//! `--screenshot-after`, and checks of the saved picture. Also `rrv view
//! --help` and bad input, which need no window.
//!
//! `RRV_TEST_XVFB=direct` makes the tests start `Xvfb` themselves even
//! where `xvfb-run` is installed. Without Xvfb the window tests are skipped when the environment variable
//! `CI` is unset and fail when it is set.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CORNELL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cornell-box.xml");
/// How long one viewer run may take before the test gives up on it.
const VIEWER_TIMEOUT: Duration = Duration::from_secs(120);

fn rrv() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
}

/// The executable `name` on PATH, if any.
fn on_path(name: &str) -> Option<PathBuf> {
    std::env::split_paths(&std::env::var_os("PATH")?)
        .map(|dir| dir.join(name))
        .find(|p| p.is_file())
}

/// How the viewer gets an X server.
enum XServer {
    /// `xvfb-run -a` starts and stops one around the command.
    XvfbRun(PathBuf),
    /// An `Xvfb` started here on `display`, stopped on drop.
    Started { child: Child, display: String },
}

impl Drop for XServer {
    fn drop(&mut self) {
        if let XServer::Started { child, .. } = self {
            // SIGTERM lets Xvfb remove its socket and lock file (a kill
            // would leave them behind); SIGKILL only if it does not stop.
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(10) {
                if let Ok(Some(_)) = child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// An X server for the viewer, or `None` (skip) when there is none and
/// `CI` is unset.
fn x_server() -> Option<XServer> {
    // RRV_TEST_XVFB=direct starts Xvfb here even where xvfb-run exists.
    let direct = std::env::var("RRV_TEST_XVFB").is_ok_and(|v| v == "direct");
    if let Some(path) = on_path("xvfb-run").filter(|_| !direct) {
        return Some(XServer::XvfbRun(path));
    }
    if let Some(xvfb) = on_path("Xvfb") {
        // Xvfb picks a free display itself and writes its number to the
        // descriptor given (here its stdout), once it accepts connections;
        // parallel tests cannot collide.
        let mut child = Command::new(xvfb)
            .args([
                "-displayfd",
                "1",
                "-screen",
                "0",
                "640x480x24",
                "-nolisten",
                "tcp",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("Xvfb starts");
        let mut line = String::new();
        use std::io::BufRead;
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .expect("Xvfb reports its display");
        let number: u32 = line.trim().parse().unwrap_or_else(|_| {
            let _ = child.kill();
            panic!("Xvfb did not report a display number: '{line}'")
        });
        return Some(XServer::Started {
            child,
            display: format!(":{number}"),
        });
    }
    if std::env::var_os("CI").is_some() {
        panic!("CI is set but neither xvfb-run nor Xvfb is installed (apt-get install xvfb)");
    }
    eprintln!(
        "SKIPPING viewer test: neither xvfb-run nor Xvfb is on PATH; set CI to make this fail"
    );
    None
}

/// Runs `rrv view ARGS` in the X server; returns (exit code, stderr).
fn run_viewer(server: &XServer, args: &[&str]) -> (i32, String) {
    let mut command = match server {
        XServer::XvfbRun(path) => {
            let mut c = Command::new(path);
            c.args(["-a", "-s", "-screen 0 640x480x24"])
                .arg(env!("CARGO_BIN_EXE_rrv"));
            c
        }
        XServer::Started { display, .. } => {
            let mut c = rrv();
            c.env("DISPLAY", display);
            c
        }
    };
    command
        .arg("view")
        .args(args)
        .env_remove("WAYLAND_DISPLAY")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut child = command.spawn().expect("the viewer starts");
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > VIEWER_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("rrv view {args:?} did not finish in {VIEWER_TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    (status.code().unwrap_or(-1), stderr)
}

/// RGB mean of the rectangle [x0, x1) x [y0, y1).
fn mean(img: &image::RgbImage, x0: u32, x1: u32, y0: u32, y1: u32) -> [f64; 3] {
    let mut sum = [0.0; 3];
    let mut n = 0.0;
    for y in y0..y1 {
        for x in x0..x1 {
            let p = img.get_pixel(x, y);
            for k in 0..3 {
                sum[k] += p[k] as f64;
            }
            n += 1.0;
        }
    }
    sum.map(|s| s / n)
}

#[test]
fn the_viewer_draws_the_cornell_box_in_a_window_and_saves_a_screenshot() {
    let Some(server) = x_server() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("shot.png");
    let (code, stderr) = run_viewer(
        &server,
        &[
            CORNELL,
            "--width",
            "160",
            "--height",
            "120",
            "--color",
            "both",
            "--screenshot-after",
            "3",
            shot.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("after 3 frames"), "{stderr}");
    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (160, 120), "the window's inner size");
    // Not blank: many distinct colours, most pixels drawn.
    let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    let lit = colours.iter().filter(|c| c.iter().any(|&v| v > 30)).count();
    colours.sort();
    colours.dedup();
    assert!(colours.len() >= 4, "{} colours", colours.len());
    assert!(lit > 160 * 120 / 2, "{lit} lit pixels");
    // The published camera: red wall on the left, green on the right, the
    // white back wall in the middle, the light above it.
    let left = mean(&img, 26, 42, 45, 75);
    let right = mean(&img, 118, 134, 45, 75);
    let centre = mean(&img, 70, 90, 50, 70);
    eprintln!("{stderr}\nleft {left:?} right {right:?} centre {centre:?}");
    assert!(
        left[0] > 1.5 * left[1] && left[0] > 1.5 * left[2],
        "{left:?}"
    );
    assert!(
        right[1] > 1.3 * right[0] && right[1] > 1.3 * right[2],
        "{right:?}"
    );
    assert!(centre.iter().all(|&v| v > 150.0), "{centre:?}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "only the screenshot"
    );
}

#[test]
fn the_viewer_draws_points_and_edges() {
    let Some(server) = x_server() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    for mode in ["points", "edges"] {
        let shot = dir.path().join(format!("{mode}.png"));
        let (code, stderr) = run_viewer(
            &server,
            &[
                CORNELL,
                "--divide",
                "20000",
                "--width",
                "96",
                "--height",
                "96",
                "--mode",
                mode,
                "--color",
                "reflectivity",
                "--screenshot-after",
                "2",
                shot.to_str().unwrap(),
            ],
        );
        assert_eq!(code, 0, "{mode}: {stderr}");
        let img = image::open(&shot).unwrap().to_rgb8();
        let total = 96 * 96;
        let lit = img.pixels().filter(|p| p.0.iter().any(|&v| v > 30)).count();
        // Lines and points cover some of the picture, never all of it.
        assert!(lit > total / 50 && lit < total * 9 / 10, "{mode}: {lit}");
    }
}

#[test]
fn view_help_lists_the_keys() {
    let out = rrv().args(["view", "--help"]).output().unwrap();
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "left drag",
        "right drag",
        "arrow keys",
        "1 2 3",
        "7 8",
        "Z X C",
        "V B N M",
        "screenshot",
        "Esc",
        "--screenshot-after <FRAMES> <OUT.png>",
    ] {
        assert!(help.contains(needle), "'{needle}' missing from:\n{help}");
    }
}

#[test]
fn bad_viewer_input_exits_2_before_opening_a_window() {
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("shot.png");
    let shot_s = shot.to_str().unwrap();
    let missing = dir.path().join("missing.xml");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec![missing.to_str().unwrap()], "missing.xml"),
        (vec![CORNELL, "--mode", "wire"], "wire"),
        (vec![CORNELL, "--width", "0"], "--width"),
        (vec![CORNELL, "--screenshot-after", "0", shot_s], "FRAMES"),
        (vec![CORNELL, "--screenshot-after", "x", shot_s], "FRAMES"),
        (
            vec![
                CORNELL,
                "--screenshot-after",
                "2",
                "/nonexistent-folder/x.png",
            ],
            "nonexistent-folder",
        ),
        (
            vec![CORNELL, "--eye", "0,0,0", "--target", "0,0,0"],
            "same point",
        ),
    ];
    for (args, word) in cases {
        // No DISPLAY: had the viewer got as far as a window, it would fail
        // with exit 1 instead.
        let out = rrv()
            .arg("view")
            .args(&args)
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(word), "{args:?}: '{word}' not in {stderr}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}

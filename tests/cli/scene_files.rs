//! The file rules of the scene readers through the binary: a FIFO or a
//! device as the scene or as a file it names exits 2 at once, a file
//! outside the scene's folder exits 2 until `--allow-path` admits its
//! folder, and the instancing bomb (ten small files nesting ten-fold) is
//! refused with exit 2 and the bound named, where it once aborted at 6 GB.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs rrv, killing it (and failing the test) after 60 s: the cases here
/// once blocked for ever or read until memory ran out.
fn rrv(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rrv runs");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("rrv {args:?} ran for a minute");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

const TRIANGLE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

#[test]
fn fifos_and_devices_exit_2_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let pipe = dir.path().join("pipe.xml");
    let made = Command::new("mkfifo").arg(&pipe).status().unwrap();
    assert!(made.success());
    let scene = dir.path().join("s.obj");
    std::fs::write(&scene, format!("mtllib pipe.xml\n{TRIANGLE_OBJ}")).unwrap();
    let output = rrv(&["info", s(&scene)]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    assert!(
        stderr(&output).contains("s.obj:1: material library \"pipe.xml\" is not read")
            && stderr(&output).contains("is a FIFO, not a regular file"),
        "{}",
        stderr(&output)
    );
    let output = rrv(&["info", s(&pipe)]);
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    assert!(stderr(&output).contains("is a FIFO"), "{}", stderr(&output));
    if Path::new("/dev/zero").exists() {
        let output = rrv(&["info", "/dev/zero"]);
        assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
        assert!(
            stderr(&output).contains("/dev/zero is a character device"),
            "{}",
            stderr(&output)
        );
        std::fs::write(&scene, format!("mtllib /dev/zero\n{TRIANGLE_OBJ}")).unwrap();
        let output = rrv(&["info", s(&scene)]);
        assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
        assert!(
            stderr(&output).contains("/dev/zero lies outside the scene's folder"),
            "{}",
            stderr(&output)
        );
    }
}

#[test]
fn allow_path_admits_a_folder_outside_the_scene() {
    let scenes = tempfile::tempdir().unwrap();
    let library = tempfile::tempdir().unwrap();
    std::fs::write(
        library.path().join("grey.mtl"),
        "newmtl grey\nKd 0.25 0.25 0.25\n",
    )
    .unwrap();
    let scene = scenes.path().join("s.obj");
    std::fs::write(
        &scene,
        format!(
            "mtllib {}\nusemtl grey\n{TRIANGLE_OBJ}",
            library.path().join("grey.mtl").display()
        ),
    )
    .unwrap();
    let refused = rrv(&["info", s(&scene)]);
    assert_eq!(refused.status.code(), Some(2), "{}", stderr(&refused));
    assert!(
        stderr(&refused).contains("lies outside the scene's folder")
            && stderr(&refused).contains("--allow-path DIR admits another folder"),
        "{}",
        stderr(&refused)
    );
    // The option goes before or after the command, on every command that
    // reads a scene.
    for args in [
        vec!["info", s(&scene), "--allow-path", s(library.path())],
        vec!["--allow-path", s(library.path()), "info", s(&scene)],
    ] {
        let admitted = rrv(&args);
        assert_eq!(admitted.status.code(), Some(0), "{}", stderr(&admitted));
        assert!(
            !stderr(&admitted).contains("not defined"),
            "{}",
            stderr(&admitted)
        );
    }
    let out = scenes.path().join("s.ply");
    let exported = rrv(&[
        "export",
        s(&scene),
        "-o",
        s(&out),
        "--allow-path",
        s(library.path()),
    ]);
    assert_eq!(exported.status.code(), Some(0), "{}", stderr(&exported));
    // A folder that does not exist is a usage error.
    let missing = library.path().join("missing");
    let bad = rrv(&["info", s(&scene), "--allow-path", s(&missing)]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    assert!(stderr(&bad).contains("--allow-path"), "{}", stderr(&bad));
}

#[test]
fn the_instancing_bomb_exits_2_naming_the_bound() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("level0.xml"),
        "<scene><head><objectdef name=\"p\"><cuboid/></objectdef></head>\
         <body><object name=\"p\"/></body></scene>",
    )
    .unwrap();
    for level in 1..10 {
        let body: String = (0..10)
            .map(|i| {
                format!(
                    "<translate dx=\"{}\"><object name=\"p\"/></translate>",
                    2 * i
                )
            })
            .collect();
        std::fs::write(
            dir.path().join(format!("level{level}.xml")),
            format!(
                "<scene><head><objectdef name=\"p\" file=\"level{}.xml\"/></head><body>{body}</body></scene>",
                level - 1
            ),
        )
        .unwrap();
    }
    let start = Instant::now();
    let output = rrv(&["info", s(&dir.path().join("level9.xml"))]);
    let elapsed = start.elapsed();
    assert_eq!(output.status.code(), Some(2), "{}", stderr(&output));
    let said = stderr(&output);
    // Level 7 is the first past 50 M: its instances of level 6 are 12 M
    // cuboid triangles each, and the fifth passes the limit.
    assert!(
        said.contains("level7.xml:1:")
            && said.contains("would make 60000000 triangles, more than the limit of 50000000"),
        "{said}"
    );
    assert!(elapsed < Duration::from_secs(20), "{elapsed:?}");
}

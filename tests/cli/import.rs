//! Scenes from other tools through the binary, and the patch size chosen
//! without `--divide`: `rrv info` and `rrv compute` on the shipped OBJ
//! example, the choice printed and recorded in the computed file, `--patches
//! triangles`, `--format`, `rrv export --materials` read back, and broken
//! files refused with exit status 2 and an error naming file and line.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn rrv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args(args)
        .output()
        .expect("rrv runs")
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

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn compute_without_divide_chooses_and_records_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lit.xml");
    let scene = repo("scenes/blender-room.obj");
    let output = rrv(&[
        "compute",
        s(&scene),
        "-o",
        s(&out),
        "--quiet",
        "--engine",
        "cpu",
        "--patches",
        "400",
        "--snapshot-every",
        "1",
    ]);
    let said = text(&output);
    assert!(output.status.success(), "{said}");
    let line = said.lines().find(|l| l.starts_with("patches")).unwrap();
    assert!(
        line.contains("(chosen: the finest cut with at most 400 patches)"),
        "{line}"
    );
    let patches: usize = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(patches <= 400 && patches > 100, "{line}");
    let written = std::fs::read_to_string(&out).unwrap();
    let divide = line
        .split("divide ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap();
    assert!(
        written.contains(&format!("<!-- rrv compute: divide {divide} (chosen: the finest cut with at most 400 patches) -->")),
        "{}",
        &written[..200]
    );
    let lit = rrv::scene::load_scene(&out).unwrap();
    assert_eq!(lit.triangle_count(), patches);
    // A snapshot records the same cut, and the iteration it was taken at.
    let snapshot = std::fs::read_to_string(dir.path().join("lit.snapshot-000001.xml")).unwrap();
    assert!(
        snapshot.contains(&format!(
            "<!-- rrv compute: divide {divide} (chosen: the finest cut with at most 400 \
             patches); snapshot after iteration 1 -->"
        )),
        "{}",
        &snapshot[..200]
    );
    // `rrv divide` and `rrv form-factors` take the same arguments and make
    // the same patches.
    let divided = dir.path().join("divided.xml");
    let output = rrv(&["divide", s(&scene), "--patches", "400", "-o", s(&divided)]);
    assert!(output.status.success(), "{}", text(&output));
    assert!(
        text(&output).contains(&format!("wrote {patches} patches")),
        "{}",
        text(&output)
    );
    let written_divided = std::fs::read_to_string(&divided).unwrap();
    assert!(
        written_divided.contains(&format!("<!-- rrv divide: divide {divide} (chosen")),
        "{}",
        &written_divided[..200]
    );
    let matrix = dir.path().join("f.mtx");
    let output = rrv(&[
        "form-factors",
        s(&scene),
        "--patches",
        "400",
        "--engine",
        "cpu",
        "--quiet",
        "-o",
        s(&matrix),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let table = rrv::scene::load_scene(&dir.path().join("f.patches.xml")).unwrap();
    assert_eq!(table.triangle_count(), patches);
    assert_eq!(
        table,
        rrv::scene::load_scene(&divided).unwrap(),
        "the patch table of form-factors is the patches of divide"
    );
    // `rrv info` predicts the same cut.
    let info = rrv(&["info", s(&scene), "--patches", "400"]);
    let info_text = text(&info);
    assert!(
        info_text.contains(&format!("patches    {patches}\n")),
        "{info_text}"
    );
    assert!(
        info_text.contains(&format!("divide {divide} (chosen")),
        "{info_text}"
    );
    // The exact 2007 meaning and one patch per triangle stay available.
    let explicit = rrv(&["info", s(&scene), "--divide", divide]);
    assert!(text(&explicit).contains(&format!("patches    {patches}\n")));
    let triangles = rrv(&["info", s(&scene), "--patches", "triangles"]);
    assert!(
        text(&triangles).contains("patches    24\n"),
        "{}",
        text(&triangles)
    );
    let both = rrv(&["info", s(&scene), "--patches", "9", "--divide", "1"]);
    assert_eq!(both.status.code(), Some(2));
}

#[test]
fn export_materials_reads_back_as_the_same_scene() {
    let dir = tempfile::tempdir().unwrap();
    let source = repo("scenes/cornell-box.xml");
    let original = rrv::scene::load_scene(&source).unwrap();
    for name in ["box.obj", "box.gltf"] {
        let path = dir.path().join(name);
        let output = rrv(&["export", s(&source), "-o", s(&path), "--materials"]);
        assert!(output.status.success(), "{}", text(&output));
        let back = rrv::scene::load(&path, None).unwrap().scene;
        assert_eq!(back.triangle_count(), original.triangle_count(), "{name}");
        for (a, b) in back.triangles().zip(original.triangles()) {
            for (x, y) in a.vertices.iter().zip(&b.vertices) {
                assert!(
                    (*x - *y).length() <= 1e-4 * y.length().max(1.0),
                    "{name}: {x} {y}"
                );
            }
            for c in 0..3 {
                assert!((a.material.reflectivity[c] - b.material.reflectivity[c]).abs() < 1e-6);
                let e = b.material.emission[c];
                assert!(
                    (a.material.emission[c] - e).abs() <= 1e-6 * e.max(1.0),
                    "{name}"
                );
            }
        }
    }
    assert!(dir.path().join("box.mtl").is_file());
}

#[test]
fn broken_files_exit_2_naming_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("broken.obj");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap();
    let out = dir.path().join("out.xml");
    let output = rrv(&["compute", s(&obj), "-o", s(&out), "--quiet"]);
    assert_eq!(output.status.code(), Some(2), "{}", text(&output));
    assert!(
        text(&output).contains(&format!(
            "{}:4: vertex index 4 is out of range",
            obj.display()
        )),
        "{}",
        text(&output)
    );
    assert!(!out.exists());
    let no_library = dir.path().join("lib.obj");
    std::fs::write(&no_library, "mtllib gone.mtl\n").unwrap();
    let output = rrv(&["info", s(&no_library)]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        text(&output).contains("lib.obj:1: material library"),
        "{}",
        text(&output)
    );
    let glb = dir.path().join("bad.glb");
    std::fs::write(&glb, b"glTF\x02\0\0\0\x08\0\0\0").unwrap();
    let output = rrv(&["info", s(&glb)]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        text(&output).contains("bad.glb: not a valid binary glTF"),
        "{}",
        text(&output)
    );
    // --format forces a reader whatever the extension.
    let disguised = dir.path().join("scene.dat");
    std::fs::write(&disguised, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let forced = rrv(&["info", s(&disguised), "--format", "obj"]);
    assert!(forced.status.success(), "{}", text(&forced));
    assert!(text(&forced).contains("no material"), "{}", text(&forced));
}

#[test]
fn ply_colours_out_of_range_exit_2_naming_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let header = "ply\nformat ascii 1.0\nelement vertex 3\n\
        property float x\nproperty float y\nproperty float z\n\
        property uchar red\nproperty uchar green\nproperty uchar blue\n\
        element face 1\nproperty list uchar int vertex_indices\nend_header\n";
    // Line 13 is the first vertex; its blue is the value tried.
    for value in ["300", "-5", "1e308"] {
        let path = dir.path().join(format!("colour{value}.ply"));
        std::fs::write(
            &path,
            format!("{header}0 0 0 0 0 {value}\n1 0 0 0 0 0\n0 1 0 0 0 0\n3 0 1 2\n"),
        )
        .unwrap();
        let out = dir.path().join("out.xml");
        for output in [
            rrv(&["info", s(&path)]),
            rrv(&["compute", s(&path), "-o", s(&out), "--quiet"]),
        ] {
            assert_eq!(output.status.code(), Some(2), "{value}: {}", text(&output));
            let expected = format!(
                "{}:13: \"{value}\" is out of range for uchar (0 to 255)",
                path.display()
            );
            assert!(text(&output).contains(&expected), "{}", text(&output));
            assert!(!text(&output).contains("panicked"), "{}", text(&output));
        }
        assert!(!out.exists());
    }
}

#[test]
fn info_drops_repeated_faces_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("twice.obj");
    // A unit square twice, the second time from another corner, and its
    // back once (kept: the other side of a two-sided panel).
    std::fs::write(
        &obj,
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\nf 2 3 4 1\nf 1 2 3 4\nf 4 3 2 1\n",
    )
    .unwrap();
    let out = rrv(&["info", s(&obj)]);
    assert!(out.status.success(), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!(
            "rrv: warning: {}: dropped 2 duplicate triangles (the same corners as an earlier one)",
            obj.display()
        )),
        "{stderr}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    // `f 2 3 4 1` cuts the square along the other diagonal: new triangles.
    assert!(stdout.contains("triangles  6\n"), "{stdout}");
    assert!(
        stdout.contains("duplicate  2 triangles dropped"),
        "{stdout}"
    );
}

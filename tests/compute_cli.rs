//! `rrv compute` end to end through the binary: the README's main command,
//! a run killed with SIGKILL mid-solve and resumed from its last snapshot
//! and saved matrix, saved-matrix mismatches, a tiny cache budget, and bad
//! input refused with exit status 2 before any output is written.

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

/// `rrv compute SCENE -o OUT --quiet` with `extra` arguments.
fn compute(scene: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "compute",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    run(&args)
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// Radiosity per patch of a computed file.
fn radiosity(path: &Path) -> Vec<[f64; 3]> {
    load_scene(path)
        .unwrap()
        .triangles()
        .map(|t| t.material.radiosity.0)
        .collect()
}

fn max_relative_difference(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs() / scale)
        .fold(0.0, f64::max)
}

#[test]
fn the_readme_main_command_lights_the_cornell_box() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cornell-lit.xml");
    let scene = repo("scenes/cornell-box.xml");
    let result = compute(&scene, &out, &["--divide", "5000"]);
    assert!(result.status.success(), "{}", text(&result));
    let summary = text(&result);
    assert!(summary.contains("converged"), "{summary}");
    assert!(summary.contains("engine not called again"), "{summary}");
    let lit = load_scene(&out).unwrap();
    let divided = rrv::mesh::divide(&load_scene(&scene).unwrap(), 5000.0).unwrap();
    assert_eq!(lit.triangle_count(), divided.patch_count());
    // The red wall reflects mostly red, the green wall mostly green.
    for (name, channel) in [("left-wall", 0), ("right-wall", 1)] {
        let wall = lit.entities.iter().find(|e| e.name == name).unwrap();
        let mean: Vec<f64> = (0..3)
            .map(|c| {
                wall.triangles
                    .iter()
                    .map(|t| t.material.radiosity[c])
                    .sum::<f64>()
            })
            .collect();
        let strongest = (0..3).max_by(|&a, &b| mean[a].total_cmp(&mean[b])).unwrap();
        assert_eq!(strongest, channel, "{name}: {mean:?}");
    }
}

#[test]
fn a_large_energy_imbalance_is_explained() {
    // The Cornell box undivided: 32 patches, each wall two triangles, so
    // hemicubes at their centroids give rows far from reciprocal.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("coarse.xml");
    let scene = repo("scenes/cornell-box.xml");
    let coarse = compute(&scene, &out, &[]);
    assert!(coarse.status.success(), "{}", text(&coarse));
    let summary = text(&coarse);
    assert!(
        summary.contains("note         the balance misses by"),
        "{summary}"
    );
    assert!(summary.contains("smaller --divide"), "{summary}");
    // Divided, the balance closes within a percent and nothing is noted.
    let fine = compute(&scene, &out, &["--divide", "5000"]);
    let summary = text(&fine);
    assert!(summary.contains("balance error"), "{summary}");
    assert!(!summary.contains("the balance misses"), "{summary}");
}

/// A closed inward sphere (the furnace-sphere geometry) with a bright
/// material, so that Jacobi needs a couple of thousand sweeps.
fn bright_sphere(dir: &Path) -> PathBuf {
    let path = dir.join("bright-sphere.xml");
    std::fs::write(
        &path,
        r#"<scene><head><objectdef name="ball">
             <globe emission="1,0.5,0.25" reflectivity=".99,.99,.99"/>
           </objectdef></head>
           <body><scale dx="-2" dy="2" dz="2"><object name="ball"/></scale></body></scene>"#,
    )
    .unwrap();
    path
}

fn snapshots(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            // Complete snapshots only: a run killed while writing leaves its
            // temporary file (a dot file), never a half-written snapshot.
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            !name.starts_with('.') && name.contains(".snapshot-") && name.ends_with(".xml")
        })
        .collect();
    found.sort();
    found
}

#[test]
fn a_run_killed_mid_solve_resumes_to_the_same_result() {
    let dir = tempfile::tempdir().unwrap();
    let scene = bright_sphere(dir.path());
    let matrix = dir.path().join("sphere.mtx");
    let reference = dir.path().join("reference.xml");
    let common = ["--solver", "jacobi", "--tolerance", "1e-10", "--quiet"];

    // The uninterrupted run, which also saves the form factors.
    let mut args = vec![
        "compute",
        scene.to_str().unwrap(),
        "-o",
        reference.to_str().unwrap(),
    ];
    args.extend(common);
    args.extend(["--save-matrix", matrix.to_str().unwrap()]);
    let first = run(&args);
    assert!(first.status.success(), "{}", text(&first));
    assert!(matrix.exists() && dir.path().join("sphere.patches.xml").exists());

    // The same solve from the saved matrix, killed once a snapshot exists.
    let killed_dir = dir.path().join("killed");
    std::fs::create_dir(&killed_dir).unwrap();
    let killed_out = killed_dir.join("lit.xml");
    let mut child = rrv()
        .args([
            "compute",
            scene.to_str().unwrap(),
            "-o",
            killed_out.to_str().unwrap(),
        ])
        .args(common)
        .args([
            "--matrix",
            matrix.to_str().unwrap(),
            "--snapshot-every",
            "20",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while snapshots(&killed_dir).len() < 2 {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the solve ended ({status}) before it could be killed: make it longer");
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no snapshot appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    assert!(
        !killed_out.exists(),
        "the killed run must not have written its output"
    );

    // Every snapshot is a whole file; resume from the newest.
    let taken = snapshots(&killed_dir);
    for snapshot in &taken {
        load_scene(snapshot).unwrap_or_else(|e| panic!("{}: {e}", snapshot.display()));
    }
    let newest = taken.last().unwrap();
    let resumed_out = killed_dir.join("resumed.xml");
    let resumed = rrv()
        .args([
            "compute",
            scene.to_str().unwrap(),
            "-o",
            resumed_out.to_str().unwrap(),
        ])
        .args(common)
        .args([
            "--matrix",
            matrix.to_str().unwrap(),
            "--resume",
            newest.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert!(text(&resumed).contains("engine not called") || text(&resumed).contains("loaded from"));

    // Both runs stop at a relative residual of 1e-10; with rho = 0.99 the
    // error is at most about 1e-10 / (1 - 0.99) = 1e-8 of the largest value.
    let difference = max_relative_difference(&radiosity(&reference), &radiosity(&resumed_out));
    assert!(difference < 1e-6, "resumed run differs by {difference:e}");
    // And the resumed run started where the snapshot left off: fewer iterations.
    let iterations = |o: &Output| -> usize {
        let t = text(o);
        let line = t
            .lines()
            .find(|l| l.starts_with("solve"))
            .unwrap()
            .to_owned();
        line.split(": ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(
        iterations(&resumed) < iterations(&first),
        "{}\n{}",
        text(&resumed),
        text(&first)
    );
}

#[test]
fn a_saved_matrix_of_other_patches_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    let matrix = dir.path().join("cube.mtx");
    let out = dir.path().join("out.xml");
    let saved = run(&[
        "compute",
        scene.to_str().unwrap(),
        "--divide",
        "0.1",
        "-o",
        out.to_str().unwrap(),
        "--save-matrix",
        matrix.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(saved.status.success(), "{}", text(&saved));
    let other = run(&[
        "compute",
        scene.to_str().unwrap(),
        "--divide",
        "0.01",
        "-o",
        out.to_str().unwrap(),
        "--matrix",
        matrix.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(other.status.code(), Some(2), "{}", text(&other));
    assert!(
        text(&other).contains("cube.patches.xml"),
        "{}",
        text(&other)
    );
    assert!(text(&other).contains("patches"), "{}", text(&other));
}

#[test]
fn a_tiny_cache_recomputes_rows_and_gives_the_same_answer() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    let full = dir.path().join("full.xml");
    let tiny = dir.path().join("tiny.xml");
    let base = [
        "--divide",
        "0.05",
        "--solver",
        "gauss-seidel",
        "--quiet",
        "--engine",
        "cpu",
    ];
    let a = rrv()
        .args([
            "compute",
            scene.to_str().unwrap(),
            "-o",
            full.to_str().unwrap(),
        ])
        .args(base)
        .output()
        .unwrap();
    assert!(a.status.success(), "{}", text(&a));
    let b = rrv()
        .args([
            "compute",
            scene.to_str().unwrap(),
            "-o",
            tiny.to_str().unwrap(),
            "--cache",
            "0",
        ])
        .args(base)
        .output()
        .unwrap();
    assert!(b.status.success(), "{}", text(&b));
    assert!(text(&b).contains("rows recomputed"), "{}", text(&b));
    let difference = max_relative_difference(&radiosity(&full), &radiosity(&tiny));
    assert!(difference < 1e-6, "{difference:e}");
    // The furnace answer itself: E = 1, rho = 0.5 everywhere gives B = 2.
    for b in radiosity(&full) {
        for c in b {
            assert!((c - 2.0).abs() < 2e-5, "{c}");
        }
    }
}

#[test]
fn bad_input_exits_2_before_writing_anything() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let too_bright = dir.path().join("too-bright.xml");
    std::fs::write(
        &too_bright,
        "<scene>\n<head><objectdef name=\"a\">\n<cuboid reflectivity=\"1.5,0.5,0.5\"/>\n</objectdef></head>\n<body><object name=\"a\"/></body></scene>\n",
    )
    .unwrap();
    let not_a_number = dir.path().join("nan.xml");
    std::fs::write(
        &not_a_number,
        "<scene><head><objectdef name=\"a\"><triangleset><triangle>\n<vertex x=\"0\" y=\"0\" z=\"NaN\"/><vertex x=\"1\" y=\"0\" z=\"0\"/><vertex x=\"0\" y=\"1\" z=\"0\"/></triangle></triangleset></objectdef></head><body><object name=\"a\"/></body></scene>",
    )
    .unwrap();
    let cornell = repo("scenes/cornell-box.xml");
    let o = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["compute", too_bright.to_str().unwrap(), "-o", o],
            "too-bright.xml:3",
        ),
        (
            vec!["compute", not_a_number.to_str().unwrap(), "-o", o],
            "nan.xml:2",
        ),
        (
            vec![
                "compute",
                cornell.to_str().unwrap(),
                "-o",
                o,
                "--divide",
                "0",
            ],
            "divide",
        ),
        (
            vec![
                "compute",
                cornell.to_str().unwrap(),
                "-o",
                o,
                "--divide",
                "abc",
            ],
            "not a number",
        ),
        (
            vec![
                "compute",
                cornell.to_str().unwrap(),
                "-o",
                o,
                "--solver",
                "magic",
            ],
            "magic",
        ),
        (
            vec![
                "compute",
                cornell.to_str().unwrap(),
                "-o",
                o,
                "--tolerance",
                "-1",
            ],
            "tolerance",
        ),
        (
            vec![
                "compute",
                cornell.to_str().unwrap(),
                "-o",
                "/no/such/folder/out.xml",
            ],
            "does not exist",
        ),
        (
            vec![
                "compute",
                cornell.to_str().unwrap(),
                "-o",
                o,
                "--steps",
                "4",
            ],
            "--steps",
        ),
        (vec!["compute", "/no/such/scene.xml", "-o", o], "scene.xml"),
    ];
    for (args, expected) in cases {
        let result = run(&args);
        assert_eq!(result.status.code(), Some(2), "{args:?}: {}", text(&result));
        assert!(
            text(&result).contains(expected),
            "{args:?}: {}",
            text(&result)
        );
        assert!(
            !text(&result).contains("panicked"),
            "{args:?}: {}",
            text(&result)
        );
        assert!(!out.exists(), "{args:?} left an output");
    }
}

#[test]
fn jacobi_with_steps_stops_after_exactly_that_many() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let scene = repo("scenes/cornell-box.xml");
    let result = run(&[
        "compute",
        scene.to_str().unwrap(),
        "--divide",
        "20000",
        "-o",
        out.to_str().unwrap(),
        "--solver",
        "jacobi",
        "--steps",
        "3",
        "--quiet",
    ]);
    assert!(result.status.success(), "{}", text(&result));
    assert!(
        text(&result).contains("jacobi : 3 iterations"),
        "{}",
        text(&result)
    );
}

//! `rrv compute` end to end through the binary: the README's main command,
//! a run killed with SIGKILL mid-solve and resumed from its last snapshot
//! and saved matrix, saved-matrix mismatches, a tiny cache budget, and bad
//! input refused with exit status 2 before any output is written.

use crate::common;

use common::NASTY_VALUES;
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
    // hemicubes at their centroids give rows far from reciprocal (22%)
    // without the near-field correction. With no room for the matrix and
    // no disk tier (--cache 0 --no-spill) the rows cannot be averaged and
    // are solved as computed, and the balance misses by far more than 5%.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("coarse.xml");
    let scene = repo("scenes/cornell-box.xml");
    let coarse = compute(
        &scene,
        &out,
        &[
            "--patches",
            "triangles",
            "--cache",
            "0",
            "--no-spill",
            "--near-field",
            "0",
        ],
    );
    assert!(coarse.status.success(), "{}", text(&coarse));
    let summary = text(&coarse);
    assert!(
        summary.contains("reciprocity  rows as computed, NOT averaged"),
        "{summary}"
    );
    assert!(
        summary.contains("note         the balance misses by"),
        "{summary}"
    );
    assert!(summary.contains("smaller --divide"), "{summary}");
    // Made reciprocal (the default), the same rows balance within a few
    // percent, and nothing is noted.
    let averaged = compute(&scene, &out, &["--patches", "triangles"]);
    let summary = text(&averaged);
    assert!(summary.contains("A_i F_ij averaged"), "{summary}");
    assert!(summary.contains("difference"), "{summary}");
    assert!(!summary.contains("the balance misses"), "{summary}");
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
    let scene = common::bright_sphere(dir.path());
    let matrix = dir.path().join("sphere.mtx");
    let reference = dir.path().join("reference.xml");
    let common = [
        "--solver",
        "jacobi",
        "--tolerance",
        "1e-10",
        "--quiet",
        "--patches",
        "triangles",
    ];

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
    let status = child.wait().unwrap();
    // The solve may end between the last look and the kill; then it was
    // not killed, wrote its output, and the resume below still checks the
    // snapshots it left. Killed, it must not have written the output.
    if !status.success() {
        assert!(
            !killed_out.exists(),
            "the killed run must not have written its output"
        );
    }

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
    let difference = max_relative_difference(
        &common::radiosity(&reference),
        &common::radiosity(&resumed_out),
    );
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

/// The furnace scene's answer in `path`: E = 1, rho = 0.5 everywhere
/// gives B = 2 in every channel of every patch.
fn assert_furnace_answer(path: &Path) {
    for b in common::radiosity(path) {
        for c in b {
            assert!((c - 2.0).abs() < 2e-5, "{}: {c}", path.display());
        }
    }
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
    let difference = max_relative_difference(&common::radiosity(&full), &common::radiosity(&tiny));
    assert!(difference < 1e-6, "{difference:e}");
    assert_furnace_answer(&full);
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
        text(&result).contains("jacobi: 3 iterations, NOT converged"),
        "{}",
        text(&result)
    );
}

/// Asserts that what `output` printed (stdout and stderr) contains `words`.
fn assert_says(output: &Output, words: &str) {
    assert!(
        text(output).contains(words),
        "{words:?} not in: {}",
        text(output)
    );
}

/// The furnace cube with reflectivity `rho` everywhere, written to `dir`.
fn furnace_cube_with(dir: &Path, rho: &str) -> PathBuf {
    let text = std::fs::read_to_string(repo("scenes/furnace-cube.xml"))
        .unwrap()
        .replace(
            "reflectivity=\".5,.5,.5\"",
            &format!("reflectivity=\"{rho}\""),
        );
    let path = dir.join("cube.xml");
    std::fs::write(&path, text).unwrap();
    path
}

#[cfg(unix)]
#[test]
fn outputs_that_are_devices_fifos_or_links_are_written_through_or_followed() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    // A device stays a device (as root the rename once replaced it).
    for args in [
        vec![
            "divide",
            scene.to_str().unwrap(),
            "--divide",
            "0.5",
            "-o",
            "/dev/null",
        ],
        vec![
            "compute",
            scene.to_str().unwrap(),
            "-o",
            "/dev/null",
            "--quiet",
        ],
    ] {
        let result = run(&args);
        assert!(result.status.success(), "{args:?}: {}", text(&result));
        assert!(
            text(&result).contains("/dev/null (a character device: written through, not replaced)"),
            "{args:?}: {}",
            text(&result)
        );
        let null = std::fs::metadata("/dev/null").unwrap();
        assert!(null.file_type().is_char_device());
    }
    // A device that refuses the write is a failure of the environment.
    if Path::new("/dev/full").exists() {
        let full = compute(&scene, Path::new("/dev/full"), &[]);
        assert_eq!(full.status.code(), Some(1), "{}", text(&full));
        assert_says(&full, "/dev/full");
    }
    // Snapshots are written beside the output, a patch table beside a
    // saved matrix: a device has no beside.
    let out = dir.path().join("out.xml");
    for (output, extra) in [
        (Path::new("/dev/null"), vec!["--snapshot-every", "1"]),
        (out.as_path(), vec!["--save-matrix", "/dev/null"]),
    ] {
        let beside = compute(&scene, output, &extra);
        assert_eq!(
            beside.status.code(),
            Some(2),
            "{extra:?}: {}",
            text(&beside)
        );
        assert_says(&beside, "it is a character device");
        assert!(!Path::new("/dev/null.patches.xml").exists());
    }
    // A FIFO receives the whole file and stays a FIFO.
    let fifo = dir.path().join("pipe.xml");
    let made = Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
        };
        let result = run(&[
            "divide",
            scene.to_str().unwrap(),
            "--divide",
            "0.5",
            "-o",
            fifo.to_str().unwrap(),
        ]);
        assert!(result.status.success(), "{}", text(&result));
        let received = reader.join().unwrap();
        let parsed = rrv::scene::parse_scene(&received, &fifo).unwrap();
        assert_eq!(parsed.triangle_count(), 48);
        assert!(std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo());
    }
    // A link is followed: its target is replaced, the link stays.
    let target = dir.path().join("target.xml");
    std::fs::write(&target, "old").unwrap();
    let link = dir.path().join("link.xml");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let result = compute(&scene, &link, &["--patches", "triangles"]);
    assert!(result.status.success(), "{}", text(&result));
    assert_says(&result, "its target");
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(common::radiosity(&target).len(), 12);
    // A link whose target's folder does not exist is refused before any work.
    let dangling = dir.path().join("dangling.xml");
    std::os::unix::fs::symlink("/no/such/folder/out.xml", &dangling).unwrap();
    let result = compute(&scene, &dangling, &[]);
    assert_eq!(result.status.code(), Some(2), "{}", text(&result));
    assert_says(&result, "the folder /no/such/folder does not exist");
    // compare --csv through a link too.
    let csv_target = dir.path().join("histories.csv");
    let csv_link = dir.path().join("csv-link.csv");
    std::os::unix::fs::symlink(&csv_target, &csv_link).unwrap();
    let result = run(&[
        "compare",
        scene.to_str().unwrap(),
        "--solvers",
        "jacobi",
        "--csv",
        csv_link.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(result.status.success(), "{}", text(&result));
    assert!(std::fs::read_to_string(&csv_target)
        .unwrap()
        .contains("jacobi"));
    assert!(std::fs::symlink_metadata(&csv_link)
        .unwrap()
        .file_type()
        .is_symlink());
}

#[test]
fn an_output_that_is_the_input_is_refused_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let same = dir.path().join("same.xml");
    std::fs::copy(repo("scenes/furnace-cube.xml"), &same).unwrap();
    let original = std::fs::read(&same).unwrap();
    let sub = dir.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    let roundabout = sub.join("..").join("same.xml");
    let hard_link = dir.path().join("hard.xml");
    std::fs::hard_link(&same, &hard_link).unwrap();
    let mut outs = vec![same.clone(), roundabout, hard_link];
    #[cfg(unix)]
    {
        let link = dir.path().join("link.xml");
        std::os::unix::fs::symlink(&same, &link).unwrap();
        outs.push(link);
    }
    for out in &outs {
        let result = compute(&same, out, &["--max-iterations", "1"]);
        assert_eq!(result.status.code(), Some(2), "{}", text(&result));
        assert_says(&result, "the output is the input");
        assert_says(&result, "--overwrite-input");
        assert_eq!(std::fs::read(&same).unwrap(), original);
    }
    let s = same.to_str().unwrap();
    for args in [
        vec!["divide", s, "--divide", "1", "-o", s],
        vec!["export", s, "-o", s],
        vec![
            "compute",
            s,
            "-o",
            dir.path().join("o.xml").to_str().unwrap(),
            "--save-matrix",
            s,
        ],
    ] {
        let result = run(&args);
        assert_eq!(result.status.code(), Some(2), "{args:?}: {}", text(&result));
        assert_eq!(std::fs::read(&same).unwrap(), original, "{args:?}");
    }
    // Asked for, the input is replaced (here by an unconverged result, exit 1).
    let allowed = compute(
        &same,
        &same,
        &["--max-iterations", "1", "--overwrite-input"],
    );
    assert_eq!(allowed.status.code(), Some(1), "{}", text(&allowed));
    assert_ne!(std::fs::read(&same).unwrap(), original);
}

#[test]
fn a_later_run_removes_only_its_own_stale_temporaries() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let make = |name: &str| common::hour_old_file(dir.path(), name);
    // What a kill during the final write leaves, and look-alikes.
    let stale = make(".out.xml.k3Jd9Q.tmp");
    let kept = [
        make(".out.xml.notmine.tmp"),
        make(".other.xml.k3Jd9Q.tmp"),
        make("out.xml.k3Jd9Q.tmp"),
    ];
    let scene = repo("scenes/furnace-cube.xml");
    let result = run(&[
        "divide",
        scene.to_str().unwrap(),
        "--divide",
        "1",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(result.status.success(), "{}", text(&result));
    assert!(!stale.exists());
    for path in kept {
        assert!(path.exists(), "{}", path.display());
    }
    assert!(out.exists());
}

#[test]
fn an_impossible_saved_matrix_is_refused_at_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    let out = dir.path().join("out.xml");
    let good = dir.path().join("good.mtx");
    let saved = compute(&scene, &out, &["--save-matrix", good.to_str().unwrap()]);
    assert!(saved.status.success(), "{}", text(&saved));
    std::fs::remove_file(&out).unwrap();
    let lines: Vec<String> = std::fs::read_to_string(&good)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect();
    // rrv writes the header, a comment and the size line, then entries.
    let entry = |k: usize| lines[3 + k].clone();
    let tripled: Vec<String> = lines[..3]
        .iter()
        .cloned()
        .chain(lines[3..].iter().map(|l| {
            let f: Vec<&str> = l.split(' ').collect();
            format!("{} {} {}", f[0], f[1], 3.0 * f[2].parse::<f64>().unwrap())
        }))
        .collect();
    let with_entry = |replace: usize, by: String| {
        let mut l = lines.clone();
        l[3 + replace] = by;
        l
    };
    let first: Vec<String> = entry(0).split(' ').map(str::to_owned).collect();
    let cases: Vec<(&str, Vec<String>, &str)> = vec![
        ("tripled", tripled, "sum to"),
        ("twice", with_entry(1, entry(0)), "line 5: entry"),
        (
            "diagonal",
            with_entry(0, format!("{} {} 0.1", first[0], first[0])),
            "line 4: entry",
        ),
        (
            "five",
            with_entry(0, format!("{} {} 5", first[0], first[1])),
            "line 4: factor 5",
        ),
    ];
    for (name, text_lines, expected) in cases {
        let matrix = dir.path().join(format!("{name}.mtx"));
        std::fs::write(&matrix, text_lines.join("\n") + "\n").unwrap();
        std::fs::copy(
            good.with_extension("patches.xml"),
            matrix.with_extension("patches.xml"),
        )
        .unwrap();
        for solver in ["gauss-seidel", "jacobi", "direct"] {
            let result = compute(
                &scene,
                &out,
                &["--matrix", matrix.to_str().unwrap(), "--solver", solver],
            );
            assert_eq!(
                result.status.code(),
                Some(2),
                "{name} {solver}: {}",
                text(&result)
            );
            let message = text(&result);
            assert!(
                message.contains(&format!("{name}.mtx:")),
                "{name}: {message}"
            );
            assert!(message.contains(expected), "{name}: {message}");
            assert!(
                !message.contains("NaN") && !message.contains("converged"),
                "{message}"
            );
            assert!(!out.exists(), "{name} {solver} wrote a result");
        }
    }
    // A missing matrix is named itself, not the patch table beside it.
    let nope = dir.path().join("nope.mtx");
    let result = compute(&scene, &out, &["--matrix", nope.to_str().unwrap()]);
    assert_eq!(result.status.code(), Some(2), "{}", text(&result));
    assert_says(&result, "nope.mtx");
    assert!(
        !text(&result).contains("nope.patches.xml"),
        "{}",
        text(&result)
    );
}

#[test]
fn reflectivity_one_in_a_closed_box_is_not_blamed_on_reciprocity() {
    let dir = tempfile::tempdir().unwrap();
    let scene = furnace_cube_with(dir.path(), "1,1,1");
    let out = dir.path().join("out.xml");
    let result = compute(&scene, &out, &["--max-iterations", "50"]);
    assert_eq!(result.status.code(), Some(1), "{}", text(&result));
    let summary = text(&result);
    assert!(summary.contains("reflectivity 1"), "{summary}");
    assert!(summary.contains("stopped before it converged"), "{summary}");
    assert!(!summary.contains("reciprocal (A_i F_ij"), "{summary}");
    assert!(!summary.contains("smaller --divide"), "{summary}");
}

#[test]
fn a_subdivision_too_large_is_refused_naming_the_file_and_the_memory() {
    let dir = tempfile::tempdir().unwrap();
    let triangle = |name: &str, size: f64| {
        let path = dir.path().join(name);
        std::fs::write(
            &path,
            format!(
                "<scene><head><objectdef name=\"t\"><triangleset><triangle>\
                 <vertex x=\"0\" y=\"0\" z=\"0\"/><vertex x=\"{size}\" y=\"0\" z=\"0\"/>\
                 <vertex x=\"0\" y=\"{size}\" z=\"0\"/></triangle></triangleset></objectdef>\
                 </head><body><object name=\"t\"/></body></scene>"
            ),
        )
        .unwrap();
        path
    };
    // 4^15 patches: under the id limit, over 200 GiB (once SIGABRT).
    let wide = triangle("wide.xml", 40_000.0);
    let result = run(&["info", wide.to_str().unwrap(), "--divide", "1"]);
    assert_eq!(result.status.code(), Some(2), "{}", text(&result));
    let message = text(&result);
    assert!(
        message.contains("wide.xml") && message.contains("1073741824 patches"),
        "{message}"
    );
    assert!(
        message.contains("GiB") && message.contains("available on this machine"),
        "{message}"
    );
    // Past the id limit the file is named too.
    let wider = triangle("wider.xml", 1e7);
    let result = run(&[
        "divide",
        wider.to_str().unwrap(),
        "--divide",
        "1",
        "-o",
        dir.path().join("o.xml").to_str().unwrap(),
    ]);
    assert_eq!(result.status.code(), Some(2), "{}", text(&result));
    assert_says(
        &result,
        "wider.xml: divide 1 would make more than 4294967295 patches",
    );
}

#[test]
fn info_samples_facing_pairs_on_a_large_mesh_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("big-cube.xml");
    std::fs::write(
        &scene,
        "<scene><head><objectdef name=\"c\"><cuboid/></objectdef></head>\
         <body><scale dx=\"60\" dy=\"60\" dz=\"60\"><object name=\"c\"/></scale></body></scene>",
    )
    .unwrap();
    let result = run(&["info", scene.to_str().unwrap(), "--divide", "1"]);
    assert!(result.status.success(), "{}", text(&result));
    assert_says(&result, "patches    49152");
    assert_says(&result, "estimated from 2000 x 2000 sampled pairs");
}

#[test]
fn snapshot_every_zero_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let result = compute(
        &repo("scenes/furnace-cube.xml"),
        &out,
        &["--snapshot-every", "0"],
    );
    assert_eq!(result.status.code(), Some(2), "{}", text(&result));
    assert_says(&result, "--snapshot-every");
    assert!(!out.exists());
}

/// A small seeded generator (xorshift64*), so every run mutates alike.
struct Mutator(u64);

impl Mutator {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }

    /// `bytes` with one to four edits: a byte replaced, inserted or
    /// removed, a line repeated or dropped, a number replaced by a nasty
    /// value, or the end cut off.
    fn mutate(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut out = bytes.to_vec();
        for _ in 0..1 + self.below(4) {
            if out.is_empty() {
                break;
            }
            let at = self.below(out.len());
            match self.below(7) {
                0 => out[at] = self.next() as u8,
                1 => out.insert(at, self.next() as u8),
                2 => {
                    out.remove(at);
                }
                3 | 4 => {
                    // A line repeated (4: dropped).
                    let start = out[..at]
                        .iter()
                        .rposition(|&b| b == b'\n')
                        .map_or(0, |p| p + 1);
                    let end = out[at..]
                        .iter()
                        .position(|&b| b == b'\n')
                        .map_or(out.len(), |p| at + p + 1);
                    let line: Vec<u8> = out[start..end].to_vec();
                    if self.below(2) == 0 {
                        out.splice(start..start, line);
                    } else {
                        out.drain(start..end);
                    }
                }
                5 => {
                    // The number (or word) under `at` replaced.
                    let is_word = |b: u8| b.is_ascii_alphanumeric() || b == b'.' || b == b'-';
                    let start = out[..at]
                        .iter()
                        .rposition(|&b| !is_word(b))
                        .map_or(0, |p| p + 1);
                    let end = out[at..]
                        .iter()
                        .position(|&b| !is_word(b))
                        .map_or(out.len(), |p| at + p);
                    let nasty = NASTY_VALUES[self.below(NASTY_VALUES.len())]
                        .as_bytes()
                        .to_vec();
                    out.splice(start..end.max(start), nasty);
                }
                _ => out.truncate(at),
            }
        }
        out
    }
}

/// Mutates `base` `cases` times into `file` and runs `args` (with FILE
/// standing for it) on each: no signal, no panic, exit 0, 1 or 2, and on
/// exit 2 a message naming the file. Returns how many were refused.
fn survives_mutations(seed: u64, base: &[u8], file: &Path, args: &[&str], cases: usize) -> usize {
    let mut mutator = Mutator(seed);
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    let mut refused = 0;
    for case in 0..cases {
        let mutated = mutator.mutate(base);
        std::fs::write(file, &mutated).unwrap();
        let args: Vec<&str> = args
            .iter()
            .map(|a| {
                if *a == "FILE" {
                    file.to_str().unwrap()
                } else {
                    a
                }
            })
            .collect();
        let result = run(&args);
        let said = text(&result);
        let keep = || {
            let kept = file.with_extension(format!("case{case}"));
            std::fs::write(&kept, &mutated).unwrap();
            kept.display().to_string()
        };
        match result.status.code() {
            Some(0 | 1) => {}
            Some(2) => {
                refused += 1;
                assert!(
                    said.contains(&name),
                    "seed {seed} case {case} ({}): {said}",
                    keep()
                );
            }
            other => panic!(
                "seed {seed} case {case} ({}): exit {other:?}: {said}",
                keep()
            ),
        }
        assert!(
            !said.contains("panicked"),
            "seed {seed} case {case} ({}): {said}",
            keep()
        );
    }
    refused
}

/// The seeded mutation fuzz of every reader the binary has (scenes,
/// snapshots given to --resume, matrices given to --matrix): 240 runs of
/// a small case, a few seconds.
#[test]
fn every_reader_survives_seeded_mutations_with_exit_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    let out = dir.path().join("out.xml");
    let matrix = dir.path().join("good.mtx");
    let saved = compute(
        &scene,
        &out,
        &[
            "--save-matrix",
            matrix.to_str().unwrap(),
            "--max-iterations",
            "3",
        ],
    );
    assert_eq!(saved.status.code(), Some(1), "{}", text(&saved));
    let o = out.to_str().unwrap();
    let m = matrix.to_str().unwrap();
    let s = scene.to_str().unwrap();

    let scenes = [repo("scenes/cornell-box.xml"), scene.clone()];
    let mut refused = 0;
    for (k, base) in scenes.iter().enumerate() {
        let file = dir.path().join(format!("mutated-{k}.xml"));
        refused += survives_mutations(
            11 + k as u64,
            &std::fs::read(base).unwrap(),
            &file,
            &["info", "FILE"],
            60,
        );
    }
    let snapshot = std::fs::read(&out).unwrap();
    let resumed = dir.path().join("mutated-snapshot.xml");
    refused += survives_mutations(
        23,
        &snapshot,
        &resumed,
        &[
            "compute",
            s,
            "-o",
            o,
            "--quiet",
            "--matrix",
            m,
            "--resume",
            "FILE",
            "--max-iterations",
            "3",
        ],
        60,
    );
    let mutated_matrix = dir.path().join("mutated.mtx");
    std::fs::copy(
        matrix.with_extension("patches.xml"),
        mutated_matrix.with_extension("patches.xml"),
    )
    .unwrap();
    refused += survives_mutations(
        37,
        &std::fs::read(&matrix).unwrap(),
        &mutated_matrix,
        &[
            "compute",
            s,
            "-o",
            o,
            "--quiet",
            "--matrix",
            "FILE",
            "--max-iterations",
            "3",
        ],
        60,
    );
    // Most mutations break the file: the property is not vacuous.
    assert!(
        refused > 120,
        "only {refused} of 240 mutated files were refused"
    );
}

/// The summary's `error est.` line and the rms percentage it starts with.
fn estimate_line(said: &str) -> (&str, f64) {
    let line = said
        .lines()
        .find(|l| l.starts_with("error est."))
        .unwrap_or_else(|| panic!("no estimate in {said}"));
    let rms = line
        .split_whitespace()
        .nth(2)
        .and_then(|v| v.trim_end_matches('%').parse().ok())
        .unwrap_or_else(|| panic!("no rms in {line}"));
    (line, rms)
}

/// `--estimate-error` on rows of the CPU engine estimates against the CPU
/// engine itself: its rows and the reference rows made reciprocal agree,
/// so what it prints must be close to nothing, with the sample size said;
/// the hierarchical method, which has no rows, refuses it.
#[test]
fn estimate_error_of_the_reference_engine_against_itself_is_near_zero() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lit.xml");
    let scene = repo("scenes/cornell-box.xml");
    // In memory, and past a budget of 0 MiB, where the rows are averaged
    // out of core (the reference must then be averaged too, or the CPU
    // engine's own non-reciprocity would read as a percent of error).
    for budget in [None, Some("0")] {
        let mut args = vec![
            "--engine",
            "cpu",
            "--patches",
            "200",
            "--estimate-error",
            "40",
        ];
        if let Some(mib) = budget {
            args.extend(["--cache", mib]);
        }
        let output = compute(&scene, &out, &args);
        let said = text(&output);
        assert!(output.status.success(), "{said}");
        let (line, rms) = estimate_line(&said);
        assert!(line.contains("from 40 CPU reference rows"), "{line}");
        assert!(rms < 0.05, "budget {budget:?}: {line}");
        assert!(load_scene(&out).is_ok());
    }

    let refused = compute(
        &scene,
        &out,
        &["--method", "hierarchical", "--estimate-error", "40"],
    );
    assert_eq!(refused.status.code(), Some(2), "{}", text(&refused));
    assert!(text(&refused).contains("--estimate-error"));
}

/// `--cpu-reference` runs the CPU engine at its reference settings: it
/// says so, the furnace answer stays exact, and `--estimate-error` then
/// samples reference rows (against themselves: near nothing).
#[test]
fn the_reference_settings_are_said_and_keep_the_furnace_exact() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lit.xml");
    let scene = repo("scenes/furnace-cube.xml");
    let output = compute(
        &scene,
        &out,
        &[
            "--engine",
            "cpu",
            "--cpu-reference",
            "--divide",
            "0.05",
            "--estimate-error",
            "20",
        ],
    );
    let said = text(&output);
    assert!(output.status.success(), "{said}");
    assert!(said.contains("reference settings"), "{said}");
    let (line, rms) = estimate_line(&said);
    assert!(rms < 0.01, "{line}");
    assert_furnace_answer(&out);
}

/// `rrv compute --method hierarchical` end to end: the Cornell box at
/// divide 5000 (824 patches) solves, balances its energy within 1% (0.27%
/// measured), writes every patch with a finite radiosity and the cut in a
/// comment, and writes snapshots that say their iteration.
#[test]
fn the_hierarchical_method_writes_a_balanced_answer_and_its_snapshots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lit.xml");
    let scene = repo("scenes/cornell-box.xml");
    let output = compute(
        &scene,
        &out,
        &[
            "--method",
            "hierarchical",
            "--divide",
            "5000",
            "--snapshot-every",
            "10",
        ],
    );
    let said = text(&output);
    assert!(output.status.success(), "{said}");
    assert!(said.contains("method       hierarchical"), "{said}");
    assert!(
        said.contains("patches      824 (8 entities, 32 source triangles); divide 5000 (given)"),
        "{said}"
    );
    let energy = said.lines().find(|l| l.starts_with("energy")).unwrap();
    let percent: f64 = energy
        .rsplit('(')
        .next()
        .and_then(|tail| tail.split('%').next())
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no balance in {energy}"));
    assert!(percent.abs() < 1.0, "{energy}");
    let written = std::fs::read_to_string(&out).unwrap();
    assert!(
        written.contains("<!-- rrv compute: divide 5000 (given) -->"),
        "{}",
        &written[..200]
    );
    let lit = common::radiosity(&out);
    assert_eq!(lit.len(), 824);
    assert!(lit.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
    assert!(lit.iter().any(|b| b[0] > 0.0));
    let snapshot = dir.path().join("lit.snapshot-000010.xml");
    let text_of_snapshot = std::fs::read_to_string(&snapshot).unwrap();
    assert!(
        text_of_snapshot.contains("snapshot after iteration 10"),
        "{}",
        &text_of_snapshot[..200]
    );
}

/// The hierarchical method's resume story, like the matrix method's: a run
/// resumed from one of its snapshots starts from that radiosity (its
/// refinement too, so its links may differ a little), needs fewer sweeps,
/// and ends at the same answer within the method's own error (0.045%
/// area-weighted measured on this scene; the bound asserted is 0.5%).
#[test]
fn a_hierarchical_run_resumes_from_its_snapshot_in_fewer_sweeps() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/cornell-box.xml");
    let (full, resumed) = (dir.path().join("full.xml"), dir.path().join("resumed.xml"));
    let common = ["--method", "hierarchical", "--divide", "5000"];
    let sweeps = |output: &Output| -> usize {
        let said = text(output);
        assert!(output.status.success(), "{said}");
        let line = said.lines().find(|l| l.starts_with("solve")).unwrap();
        line.split(" sweeps")
            .next()
            .unwrap()
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let mut first = common.to_vec();
    first.extend(["--snapshot-every", "20"]);
    let from_scratch = sweeps(&compute(&scene, &full, &first));
    let snapshot = dir.path().join("full.snapshot-000020.xml");
    assert!(snapshot.exists());
    let mut again = common.to_vec();
    again.extend(["--resume", snapshot.to_str().unwrap()]);
    let from_snapshot = sweeps(&compute(&scene, &resumed, &again));
    assert!(
        from_snapshot < from_scratch,
        "{from_snapshot} sweeps resumed, {from_scratch} from scratch"
    );
    let lit = |path: &Path| -> Vec<(f64, [f64; 3])> {
        load_scene(path)
            .unwrap()
            .triangles()
            .map(|t| {
                let [a, b, c] = t.vertices;
                (0.5 * (b - a).cross(c - a).length(), t.material.radiosity.0)
            })
            .collect()
    };
    let (a, b) = (lit(&resumed), lit(&full));
    assert_eq!(a.len(), b.len());
    let (mut diff, mut norm) = (0.0, 0.0);
    for ((area, x), (_, y)) in a.iter().zip(&b) {
        for c in 0..3 {
            diff += area * (x[c] - y[c]).powi(2);
            norm += area * y[c] * y[c];
        }
    }
    let rms = (diff / norm).sqrt();
    assert!(rms < 5e-3, "{rms}");
}

/// The hierarchical factor check's flags: `--no-factor-check` and
/// `--factor-tolerance` together, or a tolerance that is not positive, are
/// refused with exit 2 and the flag named; `--no-factor-check` makes fewer
/// links than the default check on the same scene.
#[test]
fn the_factor_check_flags_are_validated_and_change_the_links() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lit.xml");
    let scene = repo("scenes/furnace-cube.xml");
    let base = ["--method", "hierarchical", "--divide", "0.05"];
    let with = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        compute(&scene, &out, &args)
    };
    let both = with(&["--no-factor-check", "--factor-tolerance", "0.1"]);
    assert_eq!(both.status.code(), Some(2), "{}", text(&both));
    assert!(
        text(&both).contains("--factor-tolerance"),
        "{}",
        text(&both)
    );
    let zero = with(&["--factor-tolerance", "0"]);
    assert_eq!(zero.status.code(), Some(2), "{}", text(&zero));
    assert!(text(&zero).contains("factor tolerance"), "{}", text(&zero));
    // The hierarchical solve is Jacobi: another --solver is refused, not
    // ignored, and nothing is written.
    let gauss_seidel = with(&["--solver", "gauss-seidel"]);
    assert_eq!(
        gauss_seidel.status.code(),
        Some(2),
        "{}",
        text(&gauss_seidel)
    );
    assert!(
        text(&gauss_seidel).contains("--solver gauss-seidel applies to --method matrix"),
        "{}",
        text(&gauss_seidel)
    );
    assert!(!out.exists());
    let links = |output: &std::process::Output| -> u64 {
        let said = text(output);
        assert!(output.status.success(), "{said}");
        let line = said
            .lines()
            .find(|l| l.contains(" links"))
            .unwrap_or_else(|| panic!("no links line in {said}"));
        line.split_whitespace()
            .map(|w| w.replace(',', ""))
            .find_map(|w| w.parse().ok())
            .unwrap_or_else(|| panic!("no count in {line}"))
    };
    let checked = links(&with(&[]));
    let unchecked = links(&with(&["--no-factor-check", "--solver", "jacobi"]));
    assert!(
        unchecked < checked,
        "{unchecked} links unchecked, {checked} checked"
    );
}

#[test]
fn an_output_named_as_another_format_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    for (name, says) in [
        ("out.png", "rrv render writes PNG"),
        ("out.OBJ", "rrv export writes OBJ"),
        ("out.mtx", "form-factor matrix"),
    ] {
        let out = dir.path().join(name);
        for command in ["compute", "divide"] {
            let output = run(&[
                command,
                scene.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
            ]);
            let err = text(&output);
            assert_eq!(output.status.code(), Some(2), "{command} {name}: {err}");
            assert!(
                err.contains(name) && err.contains(says) && err.contains(".xml"),
                "{err}"
            );
            assert!(!out.exists(), "{command} wrote {name}");
        }
    }
    // A name rrv does not know is the user's choice.
    let out = dir.path().join("lit.rrv");
    let output = run(&[
        "divide",
        scene.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    assert!(out.exists());
}

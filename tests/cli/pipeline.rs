//! The pipeline through the binary and the example: `examples/compute.rs`
//! writes what `rrv compute` writes; one matrix format that
//! `form-factors -o`, `compute --matrix` and `compare --matrix` write and
//! read alike; the exit status decided from the error's kind (2 for wrong
//! input or arguments, 1 for a failing environment); options that would
//! be ignored refused or warned about.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn rrv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args(args)
        .output()
        .expect("rrv runs")
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

fn assert_status(output: &Output, code: i32, says: &str) {
    assert_eq!(output.status.code(), Some(code), "{}", text(output));
    assert!(
        text(output).contains(says),
        "expected {says:?} in:\n{}",
        text(output)
    );
}

/// The parallel plates: 2 entities, a few patches at divide 0.5, quick on
/// every engine.
fn plates() -> PathBuf {
    repo("scenes/parallel-plates.xml")
}

fn path_str(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The example binary, built by `cargo test` beside the test binaries
/// (target/PROFILE/examples/compute).
fn example_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let profile_dir = exe.parent()?.parent()?;
    let name = format!("compute{}", std::env::consts::EXE_SUFFIX);
    let path = profile_dir.join("examples").join(name);
    path.is_file().then_some(path)
}

#[test]
fn the_example_writes_what_rrv_compute_writes() {
    let Some(example) = example_binary() else {
        // `cargo test --test NAME` builds no examples; a whole `cargo test`
        // (as CI runs it) does.
        assert!(
            std::env::var_os("CI").is_none(),
            "the compute example was not built beside the tests"
        );
        eprintln!("skipped: the compute example is not built (run the whole `cargo test`)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let plates = plates();
    for divide in [None, Some("0.05")] {
        let by_cli = dir.path().join("cli.xml");
        let by_example = dir.path().join("example.xml");
        let mut args = vec!["compute", path_str(&plates), "-o", path_str(&by_cli)];
        let mut example_args = vec![path_str(&plates), path_str(&by_example)];
        if let Some(d) = divide {
            args.extend(["--divide", d]);
            example_args.extend(["--divide", d]);
        }
        let cli = rrv(&args);
        assert!(cli.status.success(), "{}", text(&cli));
        let ex = Command::new(&example).args(&example_args).output().unwrap();
        assert!(ex.status.success(), "{}", text(&ex));
        let a = std::fs::read_to_string(&by_cli).unwrap();
        let b = std::fs::read_to_string(&by_example).unwrap();
        assert!(a.contains("radiosity="), "{a}");
        assert!(
            a == b,
            "divide {divide:?}: the example's radiosities differ from rrv compute's"
        );
    }
}

#[test]
fn one_matrix_format_is_written_and_read_by_every_command() {
    let dir = tempfile::tempdir().unwrap();
    let scene = repo("scenes/furnace-cube.xml");
    let matrix = dir.path().join("F.mtx");
    let written = rrv(&[
        "form-factors",
        path_str(&scene),
        "--engine",
        "cpu",
        "-o",
        path_str(&matrix),
        "--quiet",
    ]);
    assert_status(&written, 0, "F.patches.xml");
    assert!(dir.path().join("F.patches.xml").is_file());

    // compute --matrix reads it, and solves what computing the rows solves.
    let direct = dir.path().join("direct.xml");
    let computed = rrv(&[
        "compute",
        path_str(&scene),
        "--engine",
        "cpu",
        "-o",
        path_str(&direct),
        "--quiet",
    ]);
    assert!(computed.status.success(), "{}", text(&computed));
    let loaded = dir.path().join("loaded.xml");
    let from_file = rrv(&[
        "compute",
        path_str(&scene),
        "--matrix",
        path_str(&matrix),
        "-o",
        path_str(&loaded),
        "--quiet",
    ]);
    assert_status(&from_file, 0, "loaded from");
    let radiosity = |p: &Path| -> Vec<f64> {
        rrv::scene::load_scene(p)
            .unwrap()
            .triangles()
            .flat_map(|t| t.material.radiosity.0)
            .collect()
    };
    let (a, b) = (radiosity(&direct), radiosity(&loaded));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "{x} against {y}");
    }

    // compare --matrix reads it too, and checks its patch table.
    let compared = rrv(&[
        "compare",
        path_str(&scene),
        "--matrix",
        path_str(&matrix),
        "--solvers",
        "jacobi,gauss-seidel",
        "--quiet",
    ]);
    assert_status(&compared, 0, "patch table");
    let other = rrv(&[
        "compare",
        path_str(&scene),
        "--divide",
        "0.05",
        "--matrix",
        path_str(&matrix),
        "--quiet",
    ]);
    assert_status(&other, 2, "F.patches.xml");

    // Without its table, the table is named, with what writes it.
    std::fs::remove_file(dir.path().join("F.patches.xml")).unwrap();
    let no_table = rrv(&[
        "compute",
        path_str(&scene),
        "--matrix",
        path_str(&matrix),
        "-o",
        path_str(&loaded),
    ]);
    assert_status(&no_table, 2, "rrv form-factors -o");
}

#[test]
fn wrong_input_exits_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let out = path_str(&out);
    // A scene that is not one.
    let bad_scene = dir.path().join("bad.xml");
    std::fs::write(
        &bad_scene,
        "<scene><body><object name=\"x\"/></body></scene>",
    )
    .unwrap();
    assert_status(
        &rrv(&["compute", path_str(&bad_scene), "-o", out]),
        2,
        "bad.xml:1:",
    );
    // A snapshot of other patches.
    let plates = plates();
    let resumed = rrv(&[
        "compute",
        path_str(&plates),
        "-o",
        out,
        "--resume",
        path_str(&repo("scenes/furnace-cube.xml")),
    ]);
    assert_status(&resumed, 2, "resumed file");
    // A matrix file that is not one (its patch table is right).
    let matrix = dir.path().join("bad.mtx");
    std::fs::write(&matrix, "not a matrix\n").unwrap();
    let table = rrv(&[
        "divide",
        path_str(&plates),
        "--divide",
        "1e9",
        "-o",
        path_str(&dir.path().join("bad.patches.xml")),
    ]);
    assert!(table.status.success(), "{}", text(&table));
    let garbage = rrv(&[
        "compute",
        path_str(&plates),
        "--divide",
        "1e9",
        "--matrix",
        path_str(&matrix),
        "-o",
        out,
    ]);
    assert_status(&garbage, 2, "bad.mtx");
    // Options out of range or that do not go together.
    assert_status(
        &rrv(&[
            "compute",
            path_str(&plates),
            "-o",
            out,
            "--solver",
            "sor",
            "--omega",
            "3",
        ]),
        2,
        "--omega",
    );
    assert_status(
        &rrv(&[
            "compute",
            path_str(&plates),
            "-o",
            out,
            "--matrix",
            path_str(&matrix),
            "--threshold",
            "0.01",
        ]),
        2,
        "--threshold",
    );
    assert_status(
        &rrv(&["compute", path_str(&plates), "-o", out, "--steps", "3"]),
        2,
        "--steps applies to --solver jacobi only",
    );
    assert!(!Path::new(out).exists(), "no output after refused input");
}

#[cfg(unix)]
#[test]
fn a_failing_environment_exits_1() {
    if !Path::new("/dev/full").exists() {
        eprintln!("skipped: no /dev/full on this machine");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let plates = plates();
    // Outputs that cannot be written: the lit scene, the patches, the
    // matrix, the CSV and the plot (through links to a full device).
    assert_status(
        &rrv(&["compute", path_str(&plates), "-o", "/dev/full", "--quiet"]),
        1,
        "/dev/full",
    );
    assert_status(
        &rrv(&[
            "divide",
            path_str(&plates),
            "--divide",
            "1",
            "-o",
            "/dev/full",
        ]),
        1,
        "/dev/full",
    );
    assert_status(
        &rrv(&[
            "form-factors",
            path_str(&plates),
            "--engine",
            "cpu",
            "-o",
            "/dev/full",
            "--quiet",
        ]),
        1,
        "/dev/full",
    );
    let csv = dir.path().join("h.csv");
    let plot = dir.path().join("h.svg");
    std::os::unix::fs::symlink("/dev/full", &csv).unwrap();
    std::os::unix::fs::symlink("/dev/full", &plot).unwrap();
    for (flag, path) in [("--csv", &csv), ("--plot", &plot)] {
        let failed = rrv(&[
            "compare",
            path_str(&plates),
            "--engine",
            "cpu",
            "--solvers",
            "jacobi",
            flag,
            path_str(path),
            "--quiet",
        ]);
        assert_status(&failed, 1, path_str(path));
    }
}

#[test]
fn options_the_engine_does_not_use_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let run = rrv(&[
        "compute",
        path_str(&plates()),
        "-o",
        path_str(&out),
        "--engine",
        "cpu",
        "--no-normalize",
        "--resolution",
        "32",
    ]);
    assert_status(
        &run,
        0,
        "--no-normalize applies to the GPU engine only; ignored",
    );
    assert!(text(&run).contains("--resolution applies to the GPU engine only; ignored"));
}

#[test]
fn the_summary_says_what_was_measured() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.xml");
    let matrix = dir.path().join("m.mtx");
    let run = rrv(&[
        "compute",
        path_str(&repo("scenes/furnace-cube.xml")),
        "-o",
        path_str(&out),
        "--engine",
        "cpu",
        "--save-matrix",
        path_str(&matrix),
        "--quiet",
    ]);
    assert!(run.status.success(), "{}", text(&run));
    let said = text(&run);
    let energy = said
        .lines()
        .find(|l| l.starts_with("energy"))
        .unwrap_or_else(|| panic!("no energy line in {said}"));
    // Emitted, absorbed + escaped = their sum, and the difference.
    assert!(
        energy.contains("emitted") && energy.contains("difference"),
        "{energy}"
    );
    assert!(!energy.contains(" = absorbed"), "{energy}");
    assert!(said.contains("measured again"), "{said}");
    assert!(said.contains("matrix       saved to"), "{said}");
    assert!(said.contains("m.patches.xml"), "{said}");
}

#[test]
fn help_shows_the_default_resolution() {
    let help = rrv(&["compute", "--help"]);
    let default = rrv::pipeline::default_resolution();
    assert_status(&help, 0, &format!("[default: {default}]"));
}

#[test]
fn no_driver_noise_without_a_desktop_session() {
    let run = Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args([
            "form-factors",
            path_str(&plates()),
            "--engine",
            "gpu",
            "--quiet",
        ])
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("WAYLAND_SOCKET")
        .env_remove("NODEVICE_SELECT")
        .output()
        .unwrap();
    if !run.status.success() && text(&run).contains("no GPU adapter") {
        assert!(
            std::env::var_os("CI").is_none(),
            "no GPU adapter in CI: {}",
            text(&run)
        );
        eprintln!("skipped: no GPU adapter on this machine (outside CI)");
        return;
    }
    assert!(run.status.success(), "{}", text(&run));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!stderr.contains("XDG_RUNTIME_DIR"), "{stderr}");
}

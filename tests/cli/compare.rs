//! `rrv compare` through the binary: the CSV's columns, Gauss-Seidel
//! reaching 1e-6 in fewer iterations than Jacobi, every solver's error
//! falling to the tolerance on the Cornell box and on the closed furnace
//! cube, valid SVG and PNG plots, reuse of a saved matrix, and the bad
//! arguments that exit 2 with a message naming the problem; and
//! `--methods`: the matrix and hierarchical methods agreeing on the furnace,
//! their histories, a reference file, and their bad arguments.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const TOLERANCE: f64 = 1e-6;

fn scene(name: &str) -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/").to_string() + name
}

fn rrv(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args(args)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .expect("run rrv")
}

/// One CSV row.
struct Row {
    iteration: usize,
    elapsed: f64,
    residual: f64,
    error_rms: f64,
    error_max: f64,
}

/// Runs compare, checks the header and returns the rows per solver.
fn compare(scene_file: &str, divide: &str, dir: &Path) -> BTreeMap<String, Vec<Row>> {
    let csv = dir.join("history.csv");
    let out = rrv(&[
        "compare",
        &scene(scene_file),
        "--divide",
        divide,
        "--tolerance",
        "1e-6",
        "--csv",
        csv.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("to 1e-6"), "{stdout}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "solver,iteration,elapsed_s,residual,error_rms,error_max"
    );
    let mut runs: BTreeMap<String, Vec<Row>> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 6, "{line}");
        let num = |k: usize| f[k].parse::<f64>().unwrap();
        runs.entry(f[0].to_owned()).or_default().push(Row {
            iteration: f[1].parse().unwrap(),
            elapsed: num(2),
            residual: num(3),
            error_rms: num(4),
            error_max: num(5),
        });
    }
    let names: Vec<&str> = runs.keys().map(|k| k.as_str()).collect();
    assert_eq!(
        names,
        ["cg", "gauss-seidel", "jacobi", "progressive", "sor"]
    );
    for (name, rows) in &runs {
        for (k, r) in rows.iter().enumerate() {
            assert_eq!(r.iteration, k + 1, "{name}: iterations numbered from 1");
            assert!(r.elapsed >= 0.0 && r.residual >= 0.0 && r.error_rms >= 0.0);
            if k > 0 {
                assert!(
                    r.elapsed >= rows[k - 1].elapsed,
                    "{name}: time goes forward"
                );
            }
        }
    }
    runs
}

fn first_below(rows: &[Row], threshold: f64) -> usize {
    rows.iter()
        .find(|r| r.residual <= threshold)
        .map(|r| r.iteration)
        .expect("reaches the threshold")
}

/// The orderings and bounds both scenes must show. `max_rho` is the
/// scene's largest reflectivity: with rows summing to at most about 1, the
/// error of an iterate is at most its residual / (1 - max_rho) (the
/// inverse of I - rho F has max-norm at most that), and the CSV's
/// error_max is relative to max B >= max E while the residual is relative
/// to max E, so error_max <= tolerance / (1 - max_rho) once converged. The
/// 5% margin covers row sums that reciprocal averaging lifts slightly
/// above 1 and the f32 storage of the factors.
fn check(runs: &BTreeMap<String, Vec<Row>>, max_rho: f64) {
    let gs = first_below(&runs["gauss-seidel"], TOLERANCE);
    let jacobi = first_below(&runs["jacobi"], TOLERANCE);
    assert!(gs < jacobi, "Gauss-Seidel {gs} iterations, Jacobi {jacobi}");
    let bound = 1.05 * TOLERANCE / (1.0 - max_rho);
    for (name, rows) in runs {
        let first = rows.first().unwrap();
        let last = rows.last().unwrap();
        assert!(
            last.residual <= TOLERANCE,
            "{name}: residual {}",
            last.residual
        );
        assert!(
            last.error_max <= bound,
            "{name}: error {} above {bound}",
            last.error_max
        );
        // The error falls, unless the first iteration already met the
        // bound (CG on the closed, reciprocal furnace is exact in one).
        assert!(
            first.error_max > 10.0 * last.error_max || first.error_max <= bound,
            "{name}: the error falls ({} to {})",
            first.error_max,
            last.error_max
        );
    }
}

#[test]
fn cornell_box_gauss_seidel_beats_jacobi_and_every_error_falls() {
    let dir = tempfile::tempdir().unwrap();
    // Divide 20000 mm^2: 206 patches.
    let runs = compare("cornell-box.xml", "20000", dir.path());
    check(&runs, 0.78);
}

#[test]
fn furnace_cube_gauss_seidel_beats_jacobi_and_every_error_falls() {
    let dir = tempfile::tempdir().unwrap();
    // Divide 0.05: 192 patches, rho 0.5 everywhere.
    let runs = compare("furnace-cube.xml", "0.05", dir.path());
    check(&runs, 0.5);
}

fn plot(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    let out = rrv(&[
        "compare",
        &scene("furnace-cube.xml"),
        "--solvers",
        "jacobi,gauss-seidel",
        "--plot",
        path.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    path
}

#[test]
fn svg_and_png_plots_are_valid_files_with_one_line_per_solver() {
    let dir = tempfile::tempdir().unwrap();
    let svg = std::fs::read_to_string(plot(dir.path(), "plot.svg")).unwrap();
    assert!(svg.trim_start().starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    for label in ["jacobi", "gauss-seidel", "time (s)", "relative rms error"] {
        assert!(svg.contains(label), "SVG lacks {label}");
    }
    // Two panels, each with one data line per solver (width 2, many
    // points) and a legend entry per solver.
    let data_lines = svg
        .lines()
        .filter(|l| l.contains("<polyline") && l.contains("stroke-width=\"2\""))
        .filter(|l| {
            l.split("points=\"")
                .nth(1)
                .map_or(0, |p| p.split(' ').count())
                > 4
        })
        .count();
    assert_eq!(data_lines, 4);
    for solver in ["jacobi", "gauss-seidel"] {
        assert_eq!(svg.lines().filter(|l| l.trim() == solver).count(), 2);
    }
    let png = image::open(plot(dir.path(), "plot.png")).unwrap();
    assert_eq!((png.width(), png.height()), (1280, 480));
    // No temporary file left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
}

#[test]
fn a_saved_matrix_is_reused_and_a_wrong_sized_one_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mtx = dir.path().join("f.mtx");
    let out = rrv(&[
        "form-factors",
        &scene("furnace-cube.xml"),
        "--divide",
        "0.2",
        "-o",
        mtx.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ok = rrv(&[
        "compare",
        &scene("furnace-cube.xml"),
        "--divide",
        "0.2",
        "--matrix",
        mtx.to_str().unwrap(),
        "--solvers",
        "gauss-seidel",
    ]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(stdout.contains("loaded from") && stdout.contains("gauss-seidel"));
    let wrong = rrv(&[
        "compare",
        &scene("furnace-cube.xml"),
        "--divide",
        "0.05",
        "--matrix",
        mtx.to_str().unwrap(),
    ]);
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("patches"));
}

/// `rrv compare SCENE EXTRA...` exits 2 with NEEDLE in its message, for
/// each (EXTRA, NEEDLE).
fn assert_refused(scene: &str, cases: &[(&[&str], &str)]) {
    for (extra, needle) in cases {
        let mut args = vec!["compare", scene];
        args.extend_from_slice(extra);
        let out = rrv(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(stderr.contains(needle), "{extra:?}: {stderr}");
    }
}

#[test]
fn bad_arguments_exit_2_naming_the_problem() {
    let cube = scene("furnace-cube.xml");
    let cases: [(&[&str], &str); 4] = [
        (&["--solvers", "jacobi,newton"], "newton"),
        (&["--plot", "out.jpg"], "out.jpg"),
        (
            &["--csv", "/nonexistent-rrv-dir/x.csv"],
            "nonexistent-rrv-dir",
        ),
        (&["--tolerance", "0"], "tolerance"),
    ];
    assert_refused(&cube, &cases);
}

/// One run's rows of a `compare --methods` CSV.
struct MethodRows {
    entries: u64,
    rows: Vec<Row>,
}

/// Runs `compare --methods` with `extra`, checks the CSV's header and
/// returns stdout and the rows per method.
fn compare_methods(extra: &[&str], dir: &Path) -> (String, BTreeMap<String, MethodRows>) {
    let csv = dir.join("methods.csv");
    let mut args = vec!["compare", "--csv", csv.to_str().unwrap(), "-q"];
    args.extend_from_slice(extra);
    let out = rrv(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "method,entries,memory_bytes,iteration,elapsed_s,residual,error_rms,error_max"
    );
    let mut runs: BTreeMap<String, MethodRows> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 8, "{line}");
        let run = runs.entry(f[0].to_owned()).or_insert(MethodRows {
            entries: f[1].parse().unwrap(),
            rows: Vec::new(),
        });
        run.rows.push(Row {
            iteration: f[3].parse().unwrap(),
            elapsed: f[4].parse().unwrap(),
            residual: f[5].parse().unwrap(),
            error_rms: f[6].parse().unwrap(),
            error_max: f[7].parse().unwrap(),
        });
    }
    (String::from_utf8_lossy(&out.stdout).into_owned(), runs)
}

/// The furnace cube (closed, E = 1, rho = 0.5 everywhere: B = 2 exactly):
/// the matrix method's rows are closed to sum 1 and the hierarchical
/// leaves' factor totals closed, so both methods give the exact answer and
/// agree with each other to far below the hierarchical error bound; every
/// history runs forward in time and ends at the answer.
#[test]
fn the_methods_agree_on_the_furnace_and_their_histories_run_forward() {
    let dir = tempfile::tempdir().unwrap();
    let cube = scene("furnace-cube.xml");
    let (stdout, runs) = compare_methods(
        &[
            &cube,
            "--divide",
            "0.2",
            "--engine",
            "cpu",
            "--methods",
            "matrix,hierarchical",
            "--epsilons",
            "1e-2,1e-3",
        ],
        dir.path(),
    );
    assert!(
        stdout.contains("reference   the matrix method's answer"),
        "{stdout}"
    );
    assert_eq!(
        runs.keys().cloned().collect::<Vec<_>>(),
        ["hierarchical 1e-2", "hierarchical 1e-3", "matrix"]
    );
    for (name, run) in &runs {
        assert!(!run.rows.is_empty(), "{name}");
        for pair in run.rows.windows(2) {
            assert!(pair[1].elapsed >= pair[0].elapsed, "{name}");
            assert!(pair[1].iteration >= pair[0].iteration, "{name}");
        }
        let last = run.rows.last().unwrap();
        assert!(last.residual.is_finite(), "{name}");
        if name == "matrix" {
            // Its answer is the reference.
            assert_eq!((last.error_rms, last.error_max), (0.0, 0.0));
        } else {
            assert!(last.error_rms < 1e-4, "{name}: {}", last.error_rms);
            assert!(last.error_max < 1e-4, "{name}: {}", last.error_max);
            // The first sweep starts from B = E, half the answer.
            assert!(
                run.rows[0].error_rms > 0.1,
                "{name}: {}",
                run.rows[0].error_rms
            );
        }
    }
    // The matrix's first iteration comes after its form factors, which
    // take longer than its sweeps.
    let matrix = &runs["matrix"].rows;
    assert!(matrix[0].elapsed > 0.0);
    assert!(stdout.contains("reference"), "{stdout}");
}

/// On the Cornell box the hierarchical method stores fewer links than the
/// matrix non-zeros, its error falls with epsilon, and a computed file as
/// the reference gives the same errors as the matrix run it holds; a
/// reference of other patches is refused, naming the file.
#[test]
fn the_methods_on_the_cornell_box_against_a_reference_file() {
    let dir = tempfile::tempdir().unwrap();
    let cornell = scene("cornell-box.xml");
    let reference = dir.path().join("matrix.xml");
    let out = rrv(&[
        "compute",
        &cornell,
        "--patches",
        "400",
        "--engine",
        "cpu",
        "-o",
        reference.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let common = [
        cornell.as_str(),
        "--patches",
        "400",
        "--engine",
        "cpu",
        "--epsilons",
        "1e-2,1e-4",
    ];
    let mut by_run = common.to_vec();
    by_run.extend(["--methods", "matrix,hierarchical"]);
    let (_, against_run) = compare_methods(&by_run, dir.path());
    let mut by_file = common.to_vec();
    by_file.extend([
        "--methods",
        "hierarchical",
        "--reference-file",
        reference.to_str().unwrap(),
    ]);
    let (stdout, against_file) = compare_methods(&by_file, dir.path());
    assert!(stdout.contains("matrix.xml (same patches)"), "{stdout}");
    assert!(!against_file.contains_key("matrix"));
    let matrix_entries = against_run["matrix"].entries;
    let coarse = against_run["hierarchical 1e-2"].rows.last().unwrap();
    let fine = against_run["hierarchical 1e-4"].rows.last().unwrap();
    assert!(
        fine.error_rms < coarse.error_rms,
        "{} {}",
        fine.error_rms,
        coarse.error_rms
    );
    assert!(
        fine.error_rms > 0.0 && fine.error_rms < 0.05,
        "{}",
        fine.error_rms
    );
    for name in ["hierarchical 1e-2", "hierarchical 1e-4"] {
        assert!(against_run[name].entries < matrix_entries, "{name}");
        let a = against_run[name].rows.last().unwrap().error_rms;
        let b = against_file[name].rows.last().unwrap().error_rms;
        // The file holds the matrix's answer to the written precision.
        assert!((a - b).abs() <= 1e-5 * a.max(1e-3), "{name}: {a} {b}");
    }
    let other = [
        "compare",
        cornell.as_str(),
        "--patches",
        "100",
        "--engine",
        "cpu",
        "--methods",
        "hierarchical",
        "--reference-file",
        reference.to_str().unwrap(),
    ];
    let refused = rrv(&other);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("matrix.xml") && stderr.contains("patches"),
        "{stderr}"
    );
}

#[test]
fn bad_method_arguments_exit_2_naming_the_problem() {
    let cube = scene("furnace-cube.xml");
    let cases: [(&[&str], &str); 8] = [
        (&["--methods", "hierarchical"], "reference"),
        (
            &["--methods", "matrix", "--csv", "/nonexistent-rrv-dir/x.csv"],
            "nonexistent-rrv-dir",
        ),
        (&["--methods", "matrix,radiosity"], "radiosity"),
        (&["--methods", "matrix,matrix"], "twice"),
        (
            &["--methods", "matrix", "--solvers", "jacobi,cg"],
            "one solver",
        ),
        (&["--methods", "matrix", "--epsilons", "0"], "epsilon"),
        (
            &["--methods", "matrix", "--reference", "tight"],
            "--reference",
        ),
        (&["--epsilons", "1e-3"], "--methods"),
    ];
    assert_refused(&cube, &cases);
}

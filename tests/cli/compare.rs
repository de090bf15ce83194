//! `rrv compare` through the binary: the CSV's columns, Gauss-Seidel
//! reaching 1e-6 in fewer iterations than Jacobi, every solver's error
//! falling to the tolerance on the Cornell box and on the closed furnace
//! cube, valid SVG and PNG plots, reuse of a saved matrix, and the bad
//! arguments that exit 2 with a message naming the problem.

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
    for (extra, needle) in cases {
        let mut args = vec!["compare", cube.as_str()];
        args.extend_from_slice(extra);
        let out = rrv(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(stderr.contains(needle), "{extra:?}: {stderr}");
    }
}

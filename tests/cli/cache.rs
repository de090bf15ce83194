//! `rrv compute` with a cache budget the matrix does not fit: the disk
//! tier's options, its faults (an unwritable spill directory is a clear
//! error with exit 1 and nothing written), budgets of 0 and 1 MiB, and
//! the answer against the matrix in memory. The CPU engine keeps these
//! tests off the GPU.

use crate::common;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-box.xml")
}

/// `rrv compute cornell-box.xml -o OUT --engine cpu` with `extra`.
fn compute(out: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args([
            "compute",
            scene().to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ])
        .args([
            "--engine",
            "cpu",
            "--tolerance",
            "1e-9",
            "--patches",
            "triangles",
        ])
        .args(extra)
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

fn max_relative_difference(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs() / y.abs().max(1e-12))
        .fold(0.0, f64::max)
}

#[test]
fn a_budget_of_nothing_spills_every_row_and_gives_the_same_answer() {
    let dir = tempfile::tempdir().unwrap();
    let spill = tempfile::tempdir().unwrap();
    let in_memory = dir.path().join("memory.xml");
    let out = compute(&in_memory, &["--quiet"]);
    assert!(out.status.success(), "{}", text(&out));
    for (name, extra, tolerance) in [
        ("compact", vec!["--cache", "0"], 2e-3),
        ("exact", vec!["--cache", "0", "--exact-rows"], 1e-6),
        ("recomputed", vec!["--cache", "1", "--no-spill"], 2e-3),
    ] {
        let path = dir.path().join(format!("{name}.xml"));
        let mut args = extra.clone();
        args.extend(["--spill-dir", spill.path().to_str().unwrap()]);
        if name == "recomputed" {
            args.truncate(3);
        }
        let out = compute(&path, &args);
        let said = text(&out);
        assert!(out.status.success(), "{name}: {said}");
        let diff =
            max_relative_difference(&common::radiosity(&path), &common::radiosity(&in_memory));
        assert!(diff < tolerance, "{name}: {diff:e}");
        if name == "recomputed" {
            assert!(!said.contains("disk tier"), "{said}");
        } else {
            assert!(said.contains("disk tier"), "{said}");
            assert!(said.contains("rows read back"), "{said}");
            // The same system as in memory: averaged with the columns.
            assert!(said.contains("A_j F_ji out of core"), "{said}");
            // Its scratch, said in bytes: compact records, well under the
            // 12 bytes an entry of three words would take.
            let scratch = said
                .split(" of scratch")
                .next()
                .and_then(|s| s.rsplit(", ").next())
                .unwrap_or_else(|| panic!("no scratch in {said}"));
            let nonzeros: f64 = said
                .lines()
                .find(|l| l.starts_with("non-zeros"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no non-zeros in {said}"));
            let (number, unit) = scratch.split_once(' ').expect("a size");
            let bytes = number.parse::<f64>().unwrap()
                * match unit {
                    "B" => 1.0,
                    "KiB" => 1024.0,
                    "MiB" => 1024.0 * 1024.0,
                    other => panic!("unit {other} in {scratch}"),
                };
            assert!(
                bytes > 4.0 * nonzeros && bytes < 8.0 * nonzeros,
                "{scratch} for {nonzeros} entries"
            );
        }
        // The spill file had no name: nothing is left behind.
        assert_eq!(std::fs::read_dir(spill.path()).unwrap().count(), 0);
    }
}

#[test]
fn an_unusable_spill_directory_is_a_clear_error_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.xml");
    let missing = dir.path().join("no-such-dir");
    let out = compute(
        &path,
        &[
            "--quiet",
            "--cache",
            "0",
            "--spill-dir",
            missing.to_str().unwrap(),
        ],
    );
    let said = text(&out);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(
        said.contains("no-such-dir") && said.contains("--no-spill"),
        "{said}"
    );
    assert!(!said.contains("panicked"), "{said}");
    assert!(!path.exists());
}

#[test]
fn without_a_terminal_the_cache_reports_its_work() {
    // The reporter writes its first line with the first row, then at most
    // one every 5 s; the Cornell box is done sooner, so the first is checked.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.xml");
    let out = compute(&path, &["--cache", "0"]);
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    assert!(said.contains("rrv: rows: "), "{said}");
    assert!(said.contains("on disk"), "{said}");
    assert!(said.contains("ETA"), "{said}");
}

//! `rrv compare --methods matrix,hierarchical`: the matrix method and the
//! hierarchical method (once per `--epsilons`) on one scene, through
//! [`rrv::pipeline::compare_methods`]: a table of time, entries (non-zeros
//! or links), memory, balance and area-weighted error against one
//! reference; a CSV of every run's history; and a plot of error against
//! time (each run's history, log-log) beside error against entries stored
//! (one point per run), the time-against-error curves of the two methods.

use super::compare::CompareArgs;
use super::form_factors::RowsWatch;
use super::{print_stdout, refuse, written, Failure};
use clap::ValueEnum;
use rrv::hierarchical::HierarchicalParams;
use rrv::pipeline::{
    compare_methods, human_bytes, Method, MethodComparison, MethodRun, MethodSpec, Options,
    ReferenceSource,
};
use rrv::study::{write_panels, Panel, Series};
use std::fmt::Write as _;

/// A discretization `--methods` names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MethodName {
    /// The form-factor matrix and a solver.
    Matrix,
    /// Links between nodes of a hierarchy, once per --epsilons.
    Hierarchical,
}

/// A hierarchical epsilon: positive and finite.
pub fn parse_epsilon(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("an epsilon must be a positive number, got {s}")),
    }
}

/// Runs `rrv compare --methods`.
pub fn run(args: &CompareArgs) -> Result<(), Failure> {
    // Every argument is checked before any work.
    if args.raw_rows {
        refuse!("--raw-rows applies to comparing solvers, not --methods");
    }
    let solver = match args.solvers.as_deref() {
        None => "gauss-seidel".to_owned(),
        Some([one]) => one.trim().to_owned(),
        Some(_) => refuse!(
            "with --methods, --solvers names the matrix method's one solver (got {})",
            args.solvers.as_deref().unwrap_or_default().join(",")
        ),
    };
    let mut options = Options::default();
    args.cut.apply(&mut options);
    options.scene_format = super::scene_format();
    options.file_access = super::file_access();
    options.engine = args.engine.options();
    options.matrix = args.matrix.clone();
    options.method = Method::from_name(&solver)?;
    options.method.solver()?;
    options.tolerance = args.tolerance;
    options.max_iterations = args.max_iterations as usize;
    let mut specs = Vec::new();
    let mut seen = Vec::new();
    for &name in &args.methods {
        if seen.contains(&name) {
            refuse!("--methods names {name:?} twice");
        }
        seen.push(name);
        match name {
            MethodName::Matrix => specs.push(MethodSpec::Matrix),
            MethodName::Hierarchical => {
                for &epsilon in &args.epsilons {
                    let params = HierarchicalParams::default().with_refine_epsilon(epsilon);
                    params
                        .validate()
                        .map_err(rrv::pipeline::PipelineError::Hierarchical)?;
                    specs.push(MethodSpec::Hierarchical(params));
                }
            }
        }
    }
    if args.matrix.is_some() && !seen.contains(&MethodName::Matrix) {
        refuse!("--matrix gives the matrix method's factors: name matrix in --methods");
    }
    if args.reference_file.is_none() && !seen.contains(&MethodName::Matrix) {
        refuse!(
            "the methods need a reference: name matrix in --methods (its answer is the \
             reference) or give --reference-file"
        );
    }
    args.check_outputs()?;

    let mut watch = RowsWatch::new(args.quiet);
    let comparison = compare_methods(
        &args.scene,
        &options,
        &specs,
        args.reference_file.as_deref(),
        &mut watch,
    )?;

    let mut out = String::new();
    let n = comparison.prepared.mesh.patch_count();
    let _ = writeln!(
        out,
        "scene       {} ({} patches; {})",
        args.scene.display(),
        n,
        comparison.prepared.cut.describe()
    );
    let _ = writeln!(out, "reference   {}", reference_said(&comparison, &solver));
    let _ = writeln!(
        out,
        "tolerance   {:e} (matrix: relative residual; hierarchical: max |B_new - B_old| / max E)",
        args.tolerance
    );
    let _ = writeln!(out);
    out.push_str(&table(&comparison));
    for run in &comparison.runs {
        if let Some(note) = &run.note {
            let _ = writeln!(out, "{}: {note}", run.label);
        }
    }
    if let Some(path) = &args.csv {
        super::compare::write_text(path, &csv_text(&comparison.runs))?;
        let _ = writeln!(out, "csv         {}", written(path));
    }
    if let Some(path) = &args.plot {
        write_panels(path, &panels(&comparison.runs))?;
        let _ = writeln!(out, "plot        {}", written(path));
    }
    print_stdout(&out)?;
    if let Some(run) = comparison.runs.iter().find(|r| !r.converged) {
        return Err(super::compute::NotConverged(format!(
            "{} did not reach tolerance {:e}; its row holds the unconverged answer",
            run.label, args.tolerance
        ))
        .into());
    }
    Ok(())
}

fn reference_said(comparison: &MethodComparison, solver: &str) -> String {
    match &comparison.reference {
        ReferenceSource::File(path) => format!("{} (same patches)", path.display()),
        ReferenceSource::Run(i) => format!(
            "the {} method's answer ({solver}), so its own error is its solve's alone",
            comparison.runs[*i].label
        ),
        _ => "unknown".to_owned(),
    }
}

/// One row per run.
fn table(comparison: &MethodComparison) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<20} {:>12} {:>10} {:>10} {:>9} {:>9} {:>6} {:>10} {:>10} {:>9} {:>16} {:>8}",
        "method",
        "entries",
        "kind",
        "memory",
        "setup s",
        "time s",
        "iters",
        "err rms",
        "err max",
        "patch rms",
        "worst patch",
        "balance"
    );
    for (i, run) in comparison.runs.iter().enumerate() {
        let is_reference = matches!(comparison.reference, ReferenceSource::Run(r) if r == i);
        let (rms, max, patch, worst) = match run.final_errors() {
            _ if is_reference => (
                "reference".to_owned(),
                String::new(),
                String::new(),
                String::new(),
            ),
            Some((rms, max)) => (
                format!("{rms:.3e}"),
                format!("{max:.3e}"),
                format!("{:.2}%", 100.0 * run.patch_error_rms),
                run.worst_patch.map_or("-".to_owned(), |(p, d)| {
                    format!("{:+.1}% (#{p})", 100.0 * d)
                }),
            ),
            None => (
                "-".to_owned(),
                "-".to_owned(),
                "-".to_owned(),
                "-".to_owned(),
            ),
        };
        let _ = writeln!(
            out,
            "{:<20} {:>12} {:>10} {:>10} {:>9.3} {:>9.3} {:>6} {:>10} {:>10} {:>9} {:>16} {:>8}",
            run.label,
            run.entries,
            run.entry_kind,
            human_bytes(run.memory_bytes as f64),
            run.setup_time.as_secs_f64(),
            run.time.as_secs_f64(),
            run.history.last().map_or(0, |r| r.iteration),
            rms,
            max,
            patch,
            worst,
            run.balance_error
                .map_or("-".to_owned(), |b| format!("{:.2}%", 100.0 * b))
        );
    }
    let _ = writeln!(
        out,
        "(setup: form factors or refinement; time: setup and solve, the scene's loading and \
         cutting left out. err rms: sqrt(sum A_i |B_i - R_i|^2 / sum A_i |R_i|^2), A the exposed \
         area; err max: max |B - R| / max R, per channel. patch rms: sqrt(sum A_i (B_i / R_i - 1)^2 / \
         sum A_i), B and R channel means, where dim patches count as much as bright ones; worst \
         patch: the largest B_i / R_i - 1 of a patch at least half exposed. balance: |emitted - absorbed - \
         escaped| / emitted)"
    );
    out
}

/// The CSV text of every run's history.
fn csv_text(runs: &[MethodRun]) -> String {
    let mut text = String::from(
        "method,entries,memory_bytes,iteration,elapsed_s,residual,error_rms,error_max\n",
    );
    for run in runs {
        for r in &run.history {
            let _ = writeln!(
                text,
                "{},{},{},{},{:.9},{:e},{:e},{:e}",
                run.label,
                run.entries,
                run.memory_bytes,
                r.iteration,
                r.elapsed.as_secs_f64(),
                r.residual,
                r.error_rms,
                r.error_max
            );
        }
    }
    text
}

/// Error against time (every run's history) and against entries stored
/// (the answers, one series per method).
fn panels(runs: &[MethodRun]) -> Vec<Panel> {
    let y_label = "area-weighted relative rms error".to_owned();
    let histories = runs
        .iter()
        .map(|run| Series {
            label: run.label.clone(),
            points: run
                .history
                .iter()
                .map(|r| (r.elapsed.as_secs_f64(), r.error_rms))
                .collect(),
        })
        .collect();
    let mut answers: Vec<Series> = Vec::new();
    for run in runs {
        // (The reference's own answer, error 0, cannot be drawn on a log axis.)
        let name = match run.spec {
            MethodSpec::Matrix => "matrix",
            _ => "hierarchical",
        };
        let point = run.final_errors().map(|(rms, _)| (run.entries as f64, rms));
        let series = match answers.iter_mut().find(|s| s.label == name) {
            Some(s) => s,
            None => {
                answers.push(Series {
                    label: name.to_owned(),
                    points: Vec::new(),
                });
                answers.last_mut().expect("just pushed")
            }
        };
        series.points.extend(point);
    }
    for s in &mut answers {
        s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    vec![
        Panel {
            title: "error against time (form factors or links, then sweeps)".into(),
            x_label: "time (s)".into(),
            y_label: y_label.clone(),
            log_x: true,
            log_y: true,
            series: histories,
        },
        Panel {
            title: "answers: error against entries stored".into(),
            x_label: "non-zeros or links".into(),
            y_label,
            log_x: true,
            log_y: true,
            series: answers,
        },
    ]
}

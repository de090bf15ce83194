//! Progress reporting for long phases: an indicatif bar on a terminal,
//! plain lines (at most one every few seconds) otherwise, nothing with
//! `--quiet`; and the patch cache's own lines (rows, re-encoding, each
//! pass of a solve over rows that do not fit) for runs without a terminal.

use indicatif::{ProgressBar, ProgressStyle};
use rrv::matrix::{CachePhase, CacheProgress};
use rrv::pipeline::human_bytes;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// A progress reporter for one phase of known length.
pub struct Progress {
    bar: Option<ProgressBar>,
    plain: bool,
    label: String,
    total: u64,
    last_line: Instant,
}

impl Progress {
    /// A reporter for `total` units of work labelled `label`.
    pub fn new(label: &str, total: u64, quiet: bool, template: &str) -> Progress {
        let terminal = std::io::stderr().is_terminal();
        let bar = (!quiet && terminal).then(|| {
            let bar = ProgressBar::new(total);
            let style = ProgressStyle::with_template(template)
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(label.to_owned());
            // The elapsed time moves even while one step takes long.
            bar.enable_steady_tick(Duration::from_millis(500));
            bar
        });
        Progress {
            bar,
            plain: !quiet && !terminal,
            label: label.to_owned(),
            total,
            last_line: Instant::now(),
        }
    }

    /// No plain lines without a terminal (another reporter writes them).
    pub fn without_plain_lines(&mut self) {
        self.plain = false;
    }

    /// Sets the position and a message (e.g. a residual).
    pub fn update(&mut self, position: u64, message: &str) {
        if let Some(bar) = &self.bar {
            bar.set_position(position);
            bar.set_message(message.to_owned());
        } else if self.plain && self.last_line.elapsed() >= Duration::from_secs(5) {
            eprintln!(
                "rrv: {} {}/{} {}",
                self.label, position, self.total, message
            );
            self.last_line = Instant::now();
        }
    }

    /// Ends the phase.
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// Seconds as "1h02m", "3m05s" or "12s".
fn human_duration(seconds: f64) -> String {
    if !seconds.is_finite() {
        return "?".into();
    }
    let s = seconds.round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{:02}s", s / 60, s % 60),
        _ => format!("{}h{:02}m", s / 3600, (s % 3600) / 60),
    }
}

/// How long a phase runs before its first progress line, unless 1% of it
/// is done sooner.
const FIRST_LINE_AFTER: Duration = Duration::from_secs(2);

/// A patch-cache reporter that writes a line at least every 5 s while the
/// cache works, when stderr is not a terminal (a terminal has the bars):
/// the phase, rows computed and their rate, the position in the current
/// pass over the rows, bytes in memory and on disk, and an ETA (of the
/// rows still to compute, then of the pass).
pub fn cache_reporter() -> Box<dyn FnMut(&CacheProgress) + Send> {
    let plain = !std::io::stderr().is_terminal();
    let mut last_line: Option<Duration> = None;
    let mut last = (Duration::ZERO, 0u64, 0u64); // elapsed, misses, requests
    Box::new(move |p: &CacheProgress| {
        if !plain || last_line.is_some_and(|t| p.elapsed < t + Duration::from_secs(5)) {
            return;
        }
        // The first line (and its ETA) only once there is a rate to tell:
        // 2 s in, or 1% of the rows done; one row's rate is no estimate.
        if last_line.is_none()
            && p.elapsed < FIRST_LINE_AFTER
            && p.stats.distinct_rows * 100 < p.needed_rows
        {
            return;
        }
        let s = &p.stats;
        let dt = (p.elapsed - last.0).as_secs_f64().max(1e-9);
        let row_rate = (s.misses - last.1) as f64 / dt;
        let request_rate = (s.requests - last.2) as f64 / dt;
        let memory = human_bytes(s.resident_bytes as f64);
        let disk = human_bytes(s.disk_bytes as f64);
        let line = match p.phase {
            CachePhase::Encoding => format!(
                "cache maintenance: {} rows re-encoded compact, {memory} in memory, {disk} on disk",
                p.position
            ),
            CachePhase::Rows => {
                let to_compute = p.needed_rows.saturating_sub(s.distinct_rows);
                let eta = if to_compute > 0 {
                    format!(
                        "{} to compute the rest",
                        human_duration(to_compute as f64 / row_rate)
                    )
                } else {
                    let left = p.needed_rows.saturating_sub(p.position) as f64;
                    format!(
                        "{} to the end of the pass",
                        human_duration(left / request_rate)
                    )
                };
                format!(
                    "rows: {}/{} computed ({}/s, {} recomputed), pass {} at row {}, \
                     {} rows/s served, {memory} in memory, {disk} on disk, ETA {eta}",
                    s.distinct_rows,
                    p.needed_rows,
                    rate(row_rate),
                    s.recomputed_rows,
                    s.passes,
                    p.position,
                    rate(request_rate)
                )
            }
        };
        eprintln!("rrv: {line}");
        last_line = Some(p.elapsed);
        last = (p.elapsed, s.misses, s.requests);
    })
}

/// A rate for a progress line or summary: two significant figures below
/// 10 (the CPU reference engine makes about one row a second, which
/// printed as "0 rows/s" and "1 rows per second"), whole numbers above.
pub(super) fn rate(per_second: f64) -> String {
    if per_second >= 10.0 || per_second == 0.0 {
        format!("{per_second:.0}")
    } else if per_second >= 1.0 {
        format!("{per_second:.1}")
    } else {
        format!("{per_second:.2}")
    }
}

#[cfg(test)]
mod rate_tests {
    use super::rate;

    #[test]
    fn slow_rates_keep_two_significant_figures() {
        assert_eq!(rate(0.0), "0");
        assert_eq!(rate(0.4237), "0.42");
        assert_eq!(rate(2.345), "2.3");
        assert_eq!(rate(725.4), "725");
    }
}

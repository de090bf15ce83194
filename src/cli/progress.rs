//! Progress reporting for long phases: an indicatif bar on a terminal,
//! plain lines (at most one every few seconds) otherwise, nothing with
//! `--quiet`; the patch cache's own lines (rows, re-encoding, each pass of
//! a solve over rows that do not fit) for runs without a terminal; and a
//! [`PhaseTicker`] that names the running phase when nothing else has
//! written a line for 5 s, so that no phase runs silent.

use indicatif::{ProgressBar, ProgressStyle};
use rrv::matrix::{CachePhase, CacheProgress};
use rrv::pipeline::{human_bytes, Phase};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The longest a run goes without a progress line (without a terminal).
pub const LINE_EVERY: Duration = Duration::from_secs(5);

/// When this process started counting, for [`LAST_LINE_MS`].
fn process_clock() -> Instant {
    static START: OnceLock<Instant> = OnceLock::new();
    *START.get_or_init(Instant::now)
}

/// When the last progress line was written, in ms of [`process_clock`]
/// (`u64::MAX`: none yet).
static LAST_LINE_MS: AtomicU64 = AtomicU64::new(u64::MAX);

/// Writes `rrv: {text}` to stderr as a progress line, noting when.
pub fn line(text: &str) {
    eprintln!("rrv: {text}");
    mark_line();
}

/// Notes that a progress line was written now.
fn mark_line() {
    let ms = process_clock().elapsed().as_millis() as u64;
    LAST_LINE_MS.store(ms, Ordering::Relaxed);
}

/// Whether a progress line is due: none written for [`LINE_EVERY`] (the
/// one throttle of the plain lines, so that two reporters never write
/// more than a line per interval between them).
pub fn line_due() -> bool {
    since_last_line() >= LINE_EVERY
}

/// How long since the last progress line (since the process started when
/// there was none).
fn since_last_line() -> Duration {
    let now = process_clock().elapsed();
    match LAST_LINE_MS.load(Ordering::Relaxed) {
        u64::MAX => now,
        ms => now.saturating_sub(Duration::from_millis(ms)),
    }
}

/// A progress reporter for one phase of known length.
pub struct Progress {
    bar: Option<ProgressBar>,
    plain: bool,
    label: String,
    total: u64,
    started: Instant,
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
            started: Instant::now(),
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
        } else if self.plain && self.started.elapsed() >= LINE_EVERY && line_due() {
            line(&format!(
                "{} {}/{} {}",
                self.label, position, self.total, message
            ));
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
        if !plain || last_line.is_some_and(|t| p.elapsed < t + LINE_EVERY) {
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
        self::line(&line);
        last_line = Some(p.elapsed);
        last = (p.elapsed, s.misses, s.requests);
    })
}

/// Says which phase is running: without a terminal, a line
/// `rrv: PHASE: 12s so far` whenever no progress line has been written
/// for [`LINE_EVERY`] (from a thread of its own, so that a phase with no
/// progress to report, such as the averaging, is not silent); on a
/// terminal a spinner for the phases that have no bar of their own.
pub struct PhaseTicker {
    quiet: bool,
    terminal: bool,
    every: Duration,
    current: Arc<Mutex<Option<RunningPhase>>>,
    worker: Option<(mpsc::Sender<()>, JoinHandle<()>)>,
    spinner: Option<ProgressBar>,
    write: Option<LineWriter>,
}

/// The running phase's label, when it began, and how long it may run
/// without a line before the ticker writes one.
type RunningPhase = (&'static str, Instant, Duration);

/// Where a ticker's lines go (stderr, or a test's collection).
type LineWriter = Box<dyn FnMut(&str) + Send>;

impl PhaseTicker {
    /// A ticker writing to stderr, silent with `quiet`.
    pub fn new(quiet: bool) -> PhaseTicker {
        PhaseTicker::writing_to(quiet, std::io::stderr().is_terminal(), LINE_EVERY, line)
    }

    /// A ticker that hands its lines (without the `rrv: `) to `write`
    /// once no line was written for `every`.
    fn writing_to(
        quiet: bool,
        terminal: bool,
        every: Duration,
        write: impl FnMut(&str) + Send + 'static,
    ) -> PhaseTicker {
        PhaseTicker {
            quiet,
            terminal,
            every,
            current: Arc::new(Mutex::new(None)),
            worker: None,
            spinner: None,
            write: Some(Box::new(write)),
        }
    }

    /// `phase` begins; the one before it has ended.
    pub fn begin(&mut self, phase: Phase) {
        if self.quiet {
            return;
        }
        let label = phase.describe();
        // Rows and the solve have bars and lines, the estimate lines: the
        // ticker only fills in when their own reporters fall silent.
        let has_own = matches!(phase, Phase::Rows | Phase::Solving | Phase::EstimatingError);
        let silence = if has_own { 2 * self.every } else { self.every };
        *self.current.lock().unwrap_or_else(|e| e.into_inner()) =
            label.map(|l| (l, Instant::now(), silence));
        if self.terminal {
            if let Some(spinner) = self.spinner.take() {
                spinner.finish_and_clear();
            }
            if let (Some(label), false) = (label, has_own) {
                let spinner = ProgressBar::new_spinner();
                spinner.set_style(
                    ProgressStyle::with_template("{spinner} {msg} [{elapsed_precise}]")
                        .unwrap_or_else(|_| ProgressStyle::default_spinner()),
                );
                spinner.set_message(label);
                spinner.enable_steady_tick(Duration::from_millis(200));
                self.spinner = Some(spinner);
            }
        } else if label.is_some() && self.worker.is_none() {
            self.start_worker();
        }
    }

    /// The thread that writes a line when the phase has run for its
    /// silence with no line written, checking five times in each `every`.
    fn start_worker(&mut self) {
        let Some(mut write) = self.write.take() else {
            return;
        };
        let (stop, stopped) = mpsc::channel::<()>();
        let current = Arc::clone(&self.current);
        let every = self.every;
        let handle = std::thread::spawn(move || loop {
            match stopped.recv_timeout(every / 5) {
                Err(RecvTimeoutError::Timeout) => {}
                _ => return,
            }
            // Held while the line is written: once `begin` has set the
            // next phase, no line of the one before can still appear.
            let phase = current.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((label, since, silence)) = *phase {
                let running = since.elapsed();
                if running >= silence && since_last_line() >= silence {
                    write(&format!(
                        "{label}: {} so far",
                        human_duration(running.as_secs_f64())
                    ));
                    mark_line();
                }
            }
        });
        self.worker = Some((stop, handle));
    }
}

impl Drop for PhaseTicker {
    fn drop(&mut self) {
        if let Some(spinner) = self.spinner.take() {
            spinner.finish_and_clear();
        }
        if let Some((stop, handle)) = self.worker.take() {
            drop(stop);
            let _ = handle.join();
        }
    }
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
mod ticker_tests {
    use super::{Phase, PhaseTicker};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};

    /// A ticker without a terminal that collects its lines.
    fn collecting(every: Duration) -> (PhaseTicker, Arc<Mutex<Vec<String>>>) {
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&lines);
        let ticker = PhaseTicker::writing_to(false, false, every, move |l| {
            sink.lock().unwrap().push(l.to_owned())
        });
        (ticker, lines)
    }

    /// Waits (up to 10 s) until `lines` holds at least `n` lines.
    fn wait_for(lines: &Mutex<Vec<String>>, n: usize) -> Vec<String> {
        let start = Instant::now();
        while lines.lock().unwrap().len() < n && start.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(5));
        }
        lines.lock().unwrap().clone()
    }

    #[test]
    fn a_silent_phase_is_named_while_it_runs_and_not_after() {
        let (mut ticker, lines) = collecting(Duration::from_millis(40));
        ticker.begin(Phase::Averaging);
        let seen = wait_for(&lines, 2);
        assert!(
            seen.len() >= 2,
            "two lines in 10 s at one per 40 ms: {seen:?}"
        );
        assert!(
            seen.iter()
                .all(|l| l.starts_with("averaging A_i F_ij with A_j F_ji: ")
                    && l.ends_with(" so far")),
            "{seen:?}"
        );
        ticker.begin(Phase::Writing);
        let seen = wait_for(&lines, seen.len() + 1);
        assert!(
            seen.last().unwrap().starts_with("writing the lit scene: "),
            "{seen:?}"
        );
        ticker.begin(Phase::Done);
        let at_done = lines.lock().unwrap().len();
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(lines.lock().unwrap().len(), at_done, "no line once done");
    }

    #[test]
    fn a_phase_with_its_own_lines_waits_twice_as_long() {
        let (mut ticker, lines) = collecting(Duration::from_millis(100));
        let start = Instant::now();
        ticker.begin(Phase::Rows);
        let seen = wait_for(&lines, 1);
        assert!(start.elapsed() >= Duration::from_millis(200), "{seen:?}");
        assert!(
            seen[0].starts_with("computing form-factor rows: "),
            "{seen:?}"
        );
    }

    #[test]
    fn a_quiet_ticker_writes_nothing() {
        let lines = Arc::new(Mutex::new(Vec::<String>::new()));
        let sink = Arc::clone(&lines);
        let mut ticker = PhaseTicker::writing_to(true, false, Duration::from_millis(5), move |l| {
            sink.lock().unwrap().push(l.to_owned())
        });
        ticker.begin(Phase::Averaging);
        std::thread::sleep(Duration::from_millis(100));
        assert!(lines.lock().unwrap().is_empty());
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

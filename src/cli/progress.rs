//! Progress reporting for long phases: an indicatif bar on a terminal,
//! plain lines (at most one every few seconds) otherwise, nothing with
//! `--quiet`.

use indicatif::{ProgressBar, ProgressStyle};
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

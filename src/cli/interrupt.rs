//! SIGINT and SIGTERM end a run cleanly: a thread waits for either, and
//! when one comes it removes the temporaries of the writes that have not
//! finished (holding the writer's lock, so that no write starts or
//! finishes meanwhile), says so on stderr in one line, and exits with
//! 128 + the signal's number (130, 143), as a shell reports a process
//! killed by it. The outputs are then as they were or complete, and no
//! `.NAME.XXXXXX.tmp` is left. Off Unix nothing is installed.

/// Installs the handler thread; a failure to install it (no thread, no
/// signal) leaves the default behaviour and is said once.
pub fn handle_interrupts() {
    #[cfg(unix)]
    {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let mut signals = match signal_hook::iterator::Signals::new([SIGINT, SIGTERM]) {
            Ok(signals) => signals,
            Err(e) => {
                eprintln!("rrv: warning: SIGINT and SIGTERM not handled ({e})");
                return;
            }
        };
        let spawned = std::thread::Builder::new()
            .name("rrv-signals".into())
            .spawn(move || {
                if let Some(signal) = signals.forever().next() {
                    exit_on(signal);
                }
            });
        if let Err(e) = spawned {
            eprintln!("rrv: warning: SIGINT and SIGTERM not handled ({e})");
        }
    }
}

/// Removes the unfinished temporaries, says so and exits with
/// 128 + `signal`, without running any exit hook (another thread may be in
/// the middle of a GPU driver's call).
#[cfg(unix)]
fn exit_on(signal: i32) -> ! {
    let name = match signal {
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGTERM => "SIGTERM",
        _ => "a signal",
    };
    // Held until the exit: no write starts or finishes after this.
    let abandoned = rrv::atomic_file::abandon_temporaries();
    let unfinished = match abandoned.removed.len() {
        0 => String::new(),
        1 => ", the unfinished write removed".to_owned(),
        n => format!(", {n} unfinished writes removed"),
    };
    // On a terminal, off the line a progress bar may be drawing.
    use std::io::IsTerminal;
    let fresh_line = if std::io::stderr().is_terminal() {
        "\n"
    } else {
        ""
    };
    eprintln!(
        "{fresh_line}rrv: interrupted by {name}{unfinished}; every output is as it was or \
         complete"
    );
    signal_hook::low_level::exit(128 + signal)
}

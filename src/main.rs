//! The `rrv` command: parses arguments, runs one command, prints an error
//! chain once and exits 0 on success, 2 on bad input or usage, 1 on other
//! failures. Everything it does is in [`cli`]; algorithms live in the
//! library.

mod cli;

fn main() {
    std::process::exit(cli::run());
}

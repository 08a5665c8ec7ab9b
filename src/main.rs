//! The `trainer` binary: parse, dispatch, print the error chain as one line,
//! exit 2 for bad input, 1 for failures while running, 130 when Ctrl-C
//! (143 when SIGTERM) stopped a training run (after it saved its state).

use std::process::ExitCode;

use clap::Parser;
use trainer::cli::{self, Cli};

fn main() -> ExitCode {
    // A panic (libtorch failing to allocate, a bug) still ends in one line
    // that says what happened, not a backtrace; exit code 101 as Rust's.
    std::panic::set_hook(Box::new(|info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("unknown cause");
        let first = message.lines().next().unwrap_or_default();
        eprintln!("error: internal failure: {first} (please report it with the command that led here)");
    }));
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("{}", one_line(&e.render().to_string()));
            return ExitCode::from(2);
        }
    };
    match cli::run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            // `{:#}`: the context and its cause on one line, ripgrep's way.
            eprintln!("error: {e:#}");
            ExitCode::from(cli::exit_code(&e))
        }
    }
}

/// clap's message without its usage block, folded onto one line.
fn one_line(message: &str) -> String {
    message
        .lines()
        .take_while(|l| !l.starts_with("Usage:"))
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

//! Progress while training: an indicatif bar on a terminal (steps, episodes,
//! ε, rolling mean, SPS, ETA), a plain line every 10 s when stderr is a file
//! or a CI log, nothing with `--quiet`.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// Which kind of progress to show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verbosity {
    Quiet,
    /// A bar on a terminal, occasional lines otherwise.
    Progress,
}

pub enum Progress {
    Quiet,
    Bar { bar: ProgressBar, last: Instant },
    Lines { last: Instant, total: u64 },
}

impl Progress {
    /// Progress over `total` steps, starting at `done`.
    pub fn new(verbosity: Verbosity, total: u64, done: u64) -> Self {
        match verbosity {
            Verbosity::Quiet => Progress::Quiet,
            Verbosity::Progress if std::io::stderr().is_terminal() => {
                let bar = ProgressBar::new(total);
                let style = ProgressStyle::with_template("{bar:30} {pos}/{len}  {msg}  ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar());
                bar.set_style(style);
                bar.set_position(done);
                bar.enable_steady_tick(Duration::from_millis(200));
                Progress::Bar {
                    bar,
                    last: Instant::now(),
                }
            }
            Verbosity::Progress => Progress::Lines {
                last: Instant::now(),
                total,
            },
        }
    }

    /// Called every step (or episode); draws at most ten times a second.
    pub fn update(&mut self, position: u64, status: impl FnOnce() -> String) {
        match self {
            Progress::Quiet => {}
            Progress::Bar { bar, last } => {
                if last.elapsed() >= Duration::from_millis(100) {
                    *last = Instant::now();
                    bar.set_position(position);
                    bar.set_message(status());
                }
            }
            Progress::Lines { last, total } => {
                if last.elapsed() >= Duration::from_secs(10) {
                    *last = Instant::now();
                    eprintln!("{position}/{total}  {}", status());
                }
            }
        }
    }

    /// A message that should stay on screen (above the bar).
    pub fn note(&self, message: &str) {
        match self {
            Progress::Quiet => {}
            Progress::Bar { bar, .. } => bar.println(message),
            Progress::Lines { .. } => eprintln!("{message}"),
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Progress::Bar { bar, .. } = self {
            bar.finish_and_clear();
        }
    }
}

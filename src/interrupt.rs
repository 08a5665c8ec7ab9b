//! Ctrl-C (SIGINT) and SIGTERM as a request, not a kill: the handler only
//! records which signal came, and the training loop stops at the next step
//! boundary, saves what it learnt and exits 128 + the signal (130 for
//! Ctrl-C, 143 for SIGTERM), as shells report a process those signals ended.
//!
//! `signal-hook` rather than `ctrlc`: it tells the two signals apart, so a
//! run stopped by a scheduler's SIGTERM says so in its exit code, and a
//! second signal ends a process that does not stop.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The signal received (0: none yet).
static RECEIVED: OnceLock<Arc<AtomicUsize>> = OnceLock::new();
static INSTALLED: OnceLock<bool> = OnceLock::new();

fn received() -> &'static Arc<AtomicUsize> {
    RECEIVED.get_or_init(|| Arc::new(AtomicUsize::new(0)))
}

/// Installs the handlers (once per process). Returns whether they are in place.
/// A second signal, while the first is still being acted on, ends the
/// process at once (with 128 + the signal), for a run that cannot stop.
pub fn install() -> bool {
    *INSTALLED.get_or_init(|| {
        let flag = Arc::new(std::sync::atomic::AtomicBool::new(false));
        [SIGINT, SIGTERM].iter().all(|&signal| {
            let second =
                signal_hook::flag::register_conditional_shutdown(signal, 128 + signal, Arc::clone(&flag));
            let first = signal_hook::flag::register(signal, Arc::clone(&flag));
            let which = signal_hook::flag::register_usize(signal, Arc::clone(received()), signal as usize);
            second.is_ok() && first.is_ok() && which.is_ok()
        })
    })
}

/// Whether Ctrl-C or SIGTERM came since the process started.
pub fn requested() -> bool {
    received().load(Ordering::SeqCst) != 0
}

/// The name of the signal that came: `Ctrl-C`, `SIGTERM`.
pub fn signal_name() -> &'static str {
    match received().load(Ordering::SeqCst) as i32 {
        SIGTERM => "SIGTERM",
        _ => "Ctrl-C",
    }
}

/// The exit code of a run a signal stopped: 128 + the signal.
pub fn exit_code() -> u8 {
    match received().load(Ordering::SeqCst) as i32 {
        0 => 0,
        signal => (128 + signal).clamp(0, 255) as u8,
    }
}

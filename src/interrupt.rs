//! Ctrl-C (SIGINT) as a request, not a kill: the handler only sets a flag,
//! and the training loop stops at the next step boundary, saves what it
//! learnt and exits 130.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);
static INSTALLED: OnceLock<bool> = OnceLock::new();

/// Installs the handler (once per process). Returns whether it is in place.
pub fn install() -> bool {
    *INSTALLED.get_or_init(|| ctrlc::set_handler(|| REQUESTED.store(true, Ordering::SeqCst)).is_ok())
}

/// Whether Ctrl-C was pressed since the process started.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

//! A sticky SIGINT / SIGTERM flag for the processes on the bus.
//!
//! iceoryx2's own handler records only the *last* signal it caught and counts SIGCONT among
//! them, so a SIGTERM followed by a SIGCONT (what a supervisor sends to be sure a stopped child
//! acts on its SIGTERM) arriving while the loop computes is forgotten, and the daemon runs on
//! until it is killed, without its report. Here the flag, once set, stays set.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Once;

static REQUESTED: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

extern "C" fn on_termination(_signal: libc::c_int) {
    // Async-signal-safe: one atomic store.
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Installs the SIGINT and SIGTERM handlers (once per process; later calls do nothing).
/// Without `SA_RESTART`, so that a blocking call sees EINTR and the loop notices at once.
pub fn install() {
    INSTALL.call_once(|| {
        for signal in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: a zeroed sigaction with a handler that only stores an atomic; the
            // pointer casts are what sigaction(2) expects.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_termination as *const () as libc::sighandler_t;
                libc::sigemptyset(&mut action.sa_mask);
                if libc::sigaction(signal, &action, std::ptr::null_mut()) != 0 {
                    log::warn!(
                        "cannot install the handler for signal {signal}: {}",
                        std::io::Error::last_os_error()
                    );
                }
            }
        }
    });
}

/// Whether SIGINT or SIGTERM arrived since [`install`].
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

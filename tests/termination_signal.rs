//! A SIGTERM is not forgotten when a SIGCONT follows it (see `geeco::shutdown`). Its own test
//! binary, because the flag it sets is process-wide.

use std::time::Duration;

use geeco::ipc::Bus;

#[test]
fn sigterm_then_sigcont_still_ends_the_loop() {
    let bus = Bus::new(&format!("geeco-sigtest-{}", std::process::id())).unwrap();
    assert!(bus.wait(Duration::from_micros(100)), "no signal yet");
    // SAFETY: raise(3) on this process; the handlers installed by Bus::new only store a flag.
    unsafe {
        libc::raise(libc::SIGTERM);
        libc::raise(libc::SIGCONT);
    }
    assert!(!bus.wait(Duration::from_micros(100)));
    assert!(
        !bus.wait(Duration::from_micros(100)),
        "the request stays set"
    );
}

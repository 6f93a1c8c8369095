//! Real-time resources for the control thread: locked memory, SCHED_FIFO, CPU affinity.
//!
//! Each is requested from the config; where the OS refuses (no privilege, no such CPU), the
//! daemon goes on without it, logs a warning, and reports what it got in its status message.

use crate::config::RtConfig;
use crate::msg::granted;

/// What the OS granted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Granted {
    pub mlockall: bool,
    /// SCHED_FIFO priority in force, 0 if none.
    pub priority: i32,
    /// CPU the thread is pinned to, -1 if none.
    pub cpu: i32,
}

impl Granted {
    /// The `msg::granted` bit set.
    pub fn bits(&self) -> u32 {
        let mut b = 0;
        if self.mlockall {
            b |= granted::MLOCKALL;
        }
        if self.priority > 0 {
            b |= granted::SCHED_FIFO;
        }
        if self.cpu >= 0 {
            b |= granted::AFFINITY;
        }
        b
    }
}

fn last_os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Makes the allocator keep freed memory in the process instead of handing it back to the
/// kernel; `false` where the C library has no such setting.
///
/// Why: tract allocates every intermediate tensor on every run (8 MB for one 32-channel
/// 256 x 256 feature map). By default glibc serves blocks above its mmap threshold with a
/// fresh `mmap` and unmaps them on free, so every tick page-faults through tens of MB again
/// (measured: the first convolution of a 256 px encoder took 4.2 ms instead of 1.6 ms). With
/// the threshold at its maximum (32 MiB) and trimming off, the blocks stay in the heap and the
/// next tick reuses the same, already-mapped (and, after `mlockall`, locked) pages.
pub fn retain_freed_memory() -> bool {
    #[cfg(target_env = "gnu")]
    {
        // SAFETY: mallopt only changes allocator parameters; -1 disables trimming.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, -1) == 1
        }
    }
    #[cfg(not(target_env = "gnu"))]
    false
}

/// Applies `cfg` to the calling thread (and `mlockall` and [`retain_freed_memory`] to the
/// process).
pub fn apply(cfg: &RtConfig) -> Granted {
    if !retain_freed_memory() {
        log::warn!("cannot make the allocator keep freed memory; large tensors may page-fault on every tick");
    }
    let mut g = Granted {
        mlockall: false,
        priority: 0,
        cpu: -1,
    };
    if cfg.mlockall {
        // SAFETY: plain syscall with flag arguments.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            g.mlockall = true;
        } else {
            log::warn!(
                "mlockall refused ({}); pages may fault on the tick",
                last_os_error()
            );
        }
    }
    if cfg.cpu >= 0 {
        // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes within it.
        let ok = unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            libc::CPU_SET(cfg.cpu as usize, &mut set);
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
        if ok {
            g.cpu = cfg.cpu;
        } else {
            log::warn!(
                "cannot pin the control thread to CPU {} ({})",
                cfg.cpu,
                last_os_error()
            );
        }
    }
    if cfg.priority > 0 {
        let param = libc::sched_param {
            sched_priority: cfg.priority,
        };
        // SAFETY: valid param for the calling thread.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc == 0 {
            g.priority = cfg.priority;
        } else {
            log::warn!(
                "SCHED_FIFO priority {} refused ({}); running with the default scheduler",
                cfg.priority,
                std::io::Error::from_raw_os_error(rc)
            );
        }
    }
    log::info!(
        "real-time resources: mlockall {}, SCHED_FIFO priority {}, CPU {}",
        if g.mlockall { "yes" } else { "no" },
        g.priority,
        if g.cpu >= 0 {
            g.cpu.to_string()
        } else {
            "unpinned".into()
        }
    );
    g
}

/// Returns the calling thread to the default scheduler (used by tests and after shutdown).
pub fn drop_priority() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid param for the calling thread.
    unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_nothing_granted() {
        let g = apply(&RtConfig {
            mlockall: false,
            priority: 0,
            cpu: -1,
            ..Default::default()
        });
        assert_eq!(
            g,
            Granted {
                mlockall: false,
                priority: 0,
                cpu: -1
            }
        );
        assert_eq!(g.bits(), 0);
    }

    #[test]
    fn an_impossible_cpu_falls_back_to_unpinned() {
        let g = apply(&RtConfig {
            mlockall: false,
            priority: 0,
            cpu: 1000,
            ..Default::default()
        });
        assert_eq!(g.cpu, -1);
    }
}

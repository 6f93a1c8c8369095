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

/// Whether the kernel's memory compaction may migrate mlocked pages
/// (`/proc/sys/vm/compact_unevictable_allowed`, 1 by default except on PREEMPT_RT). A page is
/// unmapped while it moves, so a locked page can still fault once. Read once at setup.
fn compaction_moves_locked_pages() -> bool {
    std::fs::read_to_string("/proc/sys/vm/compact_unevictable_allowed")
        .is_ok_and(|v| v.trim() == "1")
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
            if compaction_moves_locked_pages() {
                log::warn!(
                    "vm.compact_unevictable_allowed is 1: memory compaction may move locked pages, \
                     and a tick that touches one takes a minor page fault; set it to 0 for real-time \
                     runs (PREEMPT_RT kernels default to 0)"
                );
            }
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

/// The calling thread's resource use so far (`getrusage(RUSAGE_THREAD)`): page faults, CPU time
/// and context switches. Sampled around each tick: the faults prove the tick touches only
/// resident memory, and a missed tick's CPU time against its wall time says whether the
/// thread was running late or was not running (see `deadline::MissRecord`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadUsage {
    pub faults_minor: u64,
    pub faults_major: u64,
    /// CPU time, ns (`CLOCK_THREAD_CPUTIME_ID`: exact, where getrusage's times lag by up to a
    /// scheduler tick). With `CONFIG_PARAVIRT_TIME_ACCOUNTING` (as on this project's VMs) time
    /// the hypervisor stole from the vCPU is not counted.
    pub cpu_ns: u64,
    /// The thread gave up the CPU (blocked: a lock, I/O, a sleep).
    pub voluntary_switches: u64,
    /// The thread was preempted by another task.
    pub involuntary_switches: u64,
}

impl ThreadUsage {
    /// Minor and major page faults since `earlier`.
    pub fn faults_since(&self, earlier: &ThreadUsage) -> (u64, u64) {
        (
            self.faults_minor - earlier.faults_minor,
            self.faults_major - earlier.faults_major,
        )
    }
}

/// Samples [`ThreadUsage`] for the calling thread: two system calls, no allocation.
pub fn thread_usage() -> ThreadUsage {
    // SAFETY: getrusage and clock_gettime write into the zeroed structs we pass.
    let mut u: libc::rusage = unsafe { core::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) };
    let mut t: libc::timespec = unsafe { core::mem::zeroed() };
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    ThreadUsage {
        faults_minor: u.ru_minflt as u64,
        faults_major: u.ru_majflt as u64,
        cpu_ns: t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64,
        voluntary_switches: u.ru_nvcsw as u64,
        involuntary_switches: u.ru_nivcsw as u64,
    }
}

/// Reads the time the hypervisor has stolen from one CPU so far (`/proc/stat`, its `steal`
/// column): time the virtual CPU was not running at all. With
/// `CONFIG_PARAVIRT_TIME_ACCOUNTING` it is not counted as any thread's CPU time, so it explains
/// a tick that was off the CPU without a context switch. Opened at setup; each read is one
/// `pread` into a stack buffer, parsed in place (about 1 KB of text on 2 CPUs): no allocation.
/// The kernel counts in USER_HZ ticks (10 ms here), so the figure is that coarse.
pub struct StealClock {
    file: std::fs::File,
    /// `cpuN ` as it starts the CPU's line.
    prefix: [u8; 24],
    prefix_len: usize,
    ns_per_tick: u64,
}

impl StealClock {
    /// For `cpu` (the one the control thread is pinned to); `None` where /proc/stat cannot be
    /// read or has no such CPU.
    pub fn open(cpu: usize) -> Option<Self> {
        let mut prefix = [0u8; 24];
        let prefix_len = {
            let mut w = std::io::Cursor::new(&mut prefix[..]);
            std::io::Write::write_fmt(&mut w, format_args!("cpu{cpu} ")).ok()?;
            w.position() as usize
        };
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        let clock = Self {
            file: std::fs::File::open("/proc/stat").ok()?,
            prefix,
            prefix_len,
            ns_per_tick: 1_000_000_000 / hz.max(1) as u64,
        };
        clock.read_ns().map(|_| clock)
    }

    /// Stolen time so far, ns.
    pub fn read_ns(&self) -> Option<u64> {
        use std::os::unix::fs::FileExt;
        let mut buf = [0u8; 8192];
        let n = self.file.read_at(&mut buf, 0).ok()?;
        let ticks = steal_field(&buf[..n], &self.prefix[..self.prefix_len])?;
        Some(ticks * self.ns_per_tick)
    }
}

/// The steal field (USER_HZ ticks) of the line that starts with `prefix` (`cpuN `) in
/// /proc/stat's text.
fn steal_field(text: &[u8], prefix: &[u8]) -> Option<u64> {
    let line = text
        .split(|&b| b == b'\n')
        .find(|l| l.starts_with(prefix))?;
    // user nice system idle iowait irq softirq steal ...
    let steal = line[prefix.len()..]
        .split(|&b| b == b' ')
        .filter(|f| !f.is_empty())
        .nth(7)?;
    std::str::from_utf8(steal).ok()?.parse().ok()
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
    fn thread_usage_counts_this_threads_cpu_time_and_faults() {
        let before = thread_usage();
        // Fresh pages (faults) and a busy loop (CPU time), on this thread only.
        let mut v = vec![0u8; 8 << 20];
        for i in (0..v.len()).step_by(4096) {
            v[i] = 1;
        }
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed() < std::time::Duration::from_millis(30) {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let after = thread_usage();
        assert!(
            after.faults_minor + after.faults_major > before.faults_minor + before.faults_major
        );
        assert!(after.cpu_ns > before.cpu_ns, "{before:?} -> {after:?}");
        std::hint::black_box(&v);
    }

    #[test]
    fn a_cpus_steal_time_is_read_from_its_proc_stat_line() {
        let text = b"cpu  2247935 150879 152238 1436864 6524 0 1306 13468 0 0\n\
                     cpu0 1152176 136054 76702 672235 1602 0 159 7225 0 0\n\
                     cpu1 1095759 14825 75536 764629 4921 3 1146 6243 0 0\n\
                     intr 1 2 3\n";
        assert_eq!(steal_field(text, b"cpu0 "), Some(7225));
        assert_eq!(steal_field(text, b"cpu1 "), Some(6243));
        assert_eq!(steal_field(text, b"cpu2 "), None, "no such CPU");
        assert_eq!(
            steal_field(b"cpu1 1 2 3\n", b"cpu1 "),
            None,
            "too few fields"
        );
        // The running kernel's own file parses, for a CPU that exists, and never goes back.
        let clock = StealClock::open(0).expect("/proc/stat");
        let a = clock.read_ns().unwrap();
        assert!(clock.read_ns().unwrap() >= a);
        assert!(StealClock::open(4096).is_none());
    }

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

//! The machine under the benchmark: its f32 peak, its load, the CPU to pin to, and a stall
//! probe that shows how often the machine takes the core away.

use std::time::{Duration, Instant};

/// The core's f32 peak: measured and nominal.
#[derive(Debug, Clone, Copy)]
pub struct Peak {
    /// From an AVX-512 FMA loop on this core, GFLOP/s; `None` without AVX-512.
    pub measured: Option<f64>,
    /// 2 FMA units x 16 lanes x 2 flop x the clock of /proc/cpuinfo, GFLOP/s.
    pub nominal: Option<f64>,
    pub mhz: Option<f64>,
}

impl Peak {
    pub(crate) fn best(&self) -> f64 {
        self.measured.or(self.nominal).unwrap_or(f64::NAN)
    }
}

/// What the stall probe saw.
pub(crate) struct Stalls {
    pub over_1ms: usize,
    pub over_10ms: usize,
    pub max_ms: f64,
}

/// Spins for 60 % of each period (or 25 ms when unpaced) and sleeps the rest, for `total`,
/// recording every gap between two clock reads: time the core was taken away.
pub(crate) fn stall_probe(total: Duration, period_ms: f64) -> Stalls {
    let period = Duration::from_secs_f64(if period_ms > 0.0 { period_ms } else { 40.0 } / 1e3);
    let busy = period.mul_f64(0.6);
    let mut s = Stalls {
        over_1ms: 0,
        over_10ms: 0,
        max_ms: 0.0,
    };
    let start = Instant::now();
    while start.elapsed() < total {
        let t0 = Instant::now();
        let mut prev = t0;
        while prev - t0 < busy {
            let now = Instant::now();
            let gap = (now - prev).as_secs_f64() * 1e3;
            s.max_ms = s.max_ms.max(gap);
            s.over_1ms += usize::from(gap > 1.0);
            s.over_10ms += usize::from(gap > 10.0);
            prev = now;
        }
        std::thread::sleep(period - busy);
    }
    s
}

pub(crate) fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "n/a".into(), |x| format!("{x:.digits$}"))
}

pub(crate) fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "n/a".into())
}

/// The daemon's CPU 1 if this process may run there, else the first CPU it may run on.
pub(crate) fn default_cpu() -> usize {
    // SAFETY: a zeroed cpu_set_t is the empty set; the kernel fills it for this thread.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    let size = core::mem::size_of::<libc::cpu_set_t>();
    if unsafe { libc::sched_getaffinity(0, size, &mut set) } != 0 {
        return 0;
    }
    // SAFETY: CPU_ISSET reads within the set.
    let allowed = |c: usize| unsafe { libc::CPU_ISSET(c, &set) };
    if allowed(1) {
        1
    } else {
        (0..libc::CPU_SETSIZE as usize)
            .find(|&c| allowed(c))
            .unwrap_or(0)
    }
}

pub(crate) fn cpu_mhz() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    text.lines()
        .find(|l| l.starts_with("cpu MHz"))
        .and_then(|l| l.split(':').nth(1))
        .and_then(|v| v.trim().parse().ok())
}

/// f32 GFLOP/s of independent AVX-512 FMAs on this core: best of 7 runs of ~5 ms.
pub(crate) fn measure_peak_gflops() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::is_x86_feature_detected!("avx512f") {
            return None;
        }
        const ITERS: u64 = 200_000;
        // Warm up to the AVX-512 clock first, then keep the fastest run.
        // SAFETY: AVX-512F was detected above.
        unsafe { fma_loop(ITERS) };
        let best = (0..7)
            .map(|_| {
                let t = Instant::now();
                // SAFETY: as above.
                let sink = unsafe { fma_loop(ITERS) };
                std::hint::black_box(sink);
                t.elapsed()
            })
            .min()
            .unwrap_or(Duration::MAX);
        // 16 accumulators x 16 lanes x 2 flop per iteration.
        Some((ITERS * 16 * 16 * 2) as f64 / best.as_secs_f64() / 1e9)
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// 16 independent FMA chains on zmm registers: enough to cover 2 ports x 4 cycles latency.
/// The operands come through `black_box` so the compiler cannot fold or merge the chains.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_loop(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm512_set1_ps(std::hint::black_box(0.999_999));
    let b = _mm512_set1_ps(std::hint::black_box(1e-7));
    let mut acc: [__m512; 16] =
        core::array::from_fn(|i| _mm512_set1_ps(std::hint::black_box(i as f32)));
    for _ in 0..std::hint::black_box(iters) {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for x in acc {
        s = _mm512_add_ps(s, x);
    }
    _mm512_reduce_add_ps(s)
}

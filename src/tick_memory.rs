//! The tick's memory: a locked, pre-touched pool the control thread allocates from, and the
//! counts that show the tick never calls the system allocator or faults a page.
//!
//! tract allocates its intermediate tensors on every run (hundreds of blocks per tick), and
//! offers no arena for its CPU back end. Rather than patch tract, the process installs
//! [`TickAllocator`] as its global allocator: on the thread that has entered the tick
//! ([`enter_tick`]), every allocation is served by a TLSF allocator (`rlsf`: constant-time
//! allocate and free) over one pool that setup maps, locks and writes to once
//! ([`reserve_pool`]); every other thread, and the control thread before it enters the tick,
//! uses the system allocator. A free is routed by address, so a block may be freed on any
//! thread. If the pool cannot serve a request the system allocator does, and the fall-back is
//! counted ([`TickMemory::system_allocations`]): the report shows it, nothing fails mid-run.
//! Setup sizes the pool against a warm-up run and refuses to start when it is too small.
//!
//! Page faults on the tick are counted with `getrusage(RUSAGE_THREAD)` around each tick
//! (`rt::thread_usage`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, UnsafeCell};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::*};

use rlsf::Tlsf;

/// TLSF with first-level classes up to 2^(24 + 5) bytes = 512 MiB blocks.
type Pool = Tlsf<'static, u32, u32, 24, 16>;

/// The pool and its bookkeeping. One per process: the global allocator is a static.
struct PoolState {
    lock: AtomicBool,
    tlsf: UnsafeCell<Pool>,
    /// Address range of the pool; 0..0 until reserved.
    base: AtomicUsize,
    end: AtomicUsize,
    in_use: AtomicUsize,
    high_water: AtomicUsize,
    /// Allocations on the tick thread that the system allocator served.
    system_allocations: AtomicU64,
    /// Set by the first call into [`TickAllocator`]: it is the process's global allocator.
    installed: AtomicBool,
}

// SAFETY: `tlsf` is only touched with `lock` held.
unsafe impl Sync for PoolState {}

static POOL: PoolState = PoolState {
    lock: AtomicBool::new(false),
    tlsf: UnsafeCell::new(Tlsf::new()),
    base: AtomicUsize::new(0),
    end: AtomicUsize::new(0),
    in_use: AtomicUsize::new(0),
    high_water: AtomicUsize::new(0),
    system_allocations: AtomicU64::new(0),
    installed: AtomicBool::new(false),
};

thread_local! {
    /// Set on the control thread while it runs the loop; const-initialised, so reading it in
    /// the allocator never allocates.
    static ON_TICK: Cell<bool> = const { Cell::new(false) };
}

fn on_tick() -> bool {
    ON_TICK.try_with(Cell::get).unwrap_or(false)
}

/// Runs `f` on the pool with the lock held (uncontended in practice: one thread allocates).
fn with_pool<R>(f: impl FnOnce(&mut Pool) -> R) -> R {
    while POOL
        .lock
        .compare_exchange_weak(false, true, Acquire, Relaxed)
        .is_err()
    {
        std::hint::spin_loop();
    }
    // SAFETY: the lock is held, so this is the only reference.
    let r = f(unsafe { &mut *POOL.tlsf.get() });
    POOL.lock.store(false, Release);
    r
}

fn in_pool(p: *mut u8) -> bool {
    let a = p as usize;
    a >= POOL.base.load(Relaxed) && a < POOL.end.load(Relaxed)
}

/// The process's global allocator: the pool on the tick thread, the system's elsewhere.
pub struct TickAllocator;

unsafe impl GlobalAlloc for TickAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        POOL.installed.store(true, Relaxed);
        if on_tick() {
            if POOL.end.load(Relaxed) != 0 {
                if let Some(p) = with_pool(|t| t.allocate(layout)) {
                    let used = POOL.in_use.fetch_add(layout.size(), Relaxed) + layout.size();
                    POOL.high_water.fetch_max(used, Relaxed);
                    return p.as_ptr();
                }
            }
            POOL.system_allocations.fetch_add(1, Relaxed);
        }
        // SAFETY: forwarded as given.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if in_pool(ptr) {
            POOL.in_use.fetch_sub(layout.size(), Relaxed);
            // SAFETY: `ptr` came from this pool's `allocate` with this alignment.
            with_pool(|t| unsafe { t.deallocate(NonNull::new_unchecked(ptr), layout.align()) });
        } else {
            // SAFETY: not a pool block, so the system allocator gave it out.
            unsafe { System.dealloc(ptr, layout) }
        }
    }
}

/// Why the pool could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("cannot map the tick's memory pool of {bytes} bytes: {reason}")]
    Map { bytes: usize, reason: String },
    #[error("the tick's memory pool is already set up")]
    Twice,
    #[error(
        "the tick's memory pool needs geeco::tick_memory::TickAllocator as the global allocator \
         (#[global_allocator] in the binary)"
    )]
    NotInstalled,
    #[error(
        "the tick's memory pool of {pool} bytes is too small: the warm-up ticks used up to \
         {used} bytes (needs at most half the pool); raise rt.tick_pool_mb"
    )]
    TooSmall { pool: usize, used: usize },
}

/// Maps `bytes` of anonymous memory for the pool, writes every page (so it is resident, and
/// locked if `mlockall` is in force) and hands it to the allocator. Once per process.
pub fn reserve_pool(bytes: usize) -> Result<(), PoolError> {
    if POOL.end.load(Relaxed) != 0 {
        return Err(PoolError::Twice);
    }
    if !POOL.installed.load(Relaxed) {
        return Err(PoolError::NotInstalled);
    }
    // SAFETY: a fresh private anonymous mapping; no existing memory is touched.
    let p = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            bytes,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS | libc::MAP_POPULATE,
            -1,
            0,
        )
    };
    if p == libc::MAP_FAILED {
        return Err(PoolError::Map {
            bytes,
            reason: std::io::Error::last_os_error().to_string(),
        });
    }
    // SAFETY: the mapping is `bytes` long; locking it is advisory (mlockall may already).
    unsafe { libc::mlock(p, bytes) };
    let page = 4096;
    for off in (0..bytes).step_by(page) {
        // SAFETY: within the mapping.
        unsafe { std::ptr::write_volatile((p as *mut u8).add(off), 0) };
    }
    let block =
        NonNull::slice_from_raw_parts(NonNull::new(p as *mut u8).expect("mmap succeeded"), bytes);
    // SAFETY: the mapping is never unmapped, so it outlives the allocator.
    with_pool(|t| unsafe { t.insert_free_block_ptr(block) });
    POOL.base.store(p as usize, Relaxed);
    POOL.end.store(p as usize + bytes, Relaxed);
    Ok(())
}

/// Marks the calling thread as the tick's: from now on its allocations come from the pool.
pub fn enter_tick() {
    ON_TICK.with(|t| t.set(true));
}

/// Leaves the tick (shutdown: the report may allocate freely).
pub fn leave_tick() {
    ON_TICK.with(|t| t.set(false));
}

/// Checks, after warm-up ticks, that the pool has at least twice the room they used.
pub fn check_pool_size() -> Result<(), PoolError> {
    let pool = POOL.end.load(Relaxed) - POOL.base.load(Relaxed);
    let used = POOL.high_water.load(Relaxed);
    if used > pool / 2 {
        return Err(PoolError::TooSmall { pool, used });
    }
    Ok(())
}

/// Writes to `bytes` of the calling thread's stack, so that (with `mlockall`) the pages the
/// tick will use are resident before it starts.
#[inline(never)]
pub fn touch_stack(bytes: usize) {
    const CHUNK: usize = 64 * 1024;
    let mut buf = [0u8; CHUNK];
    std::hint::black_box(&mut buf);
    if bytes > CHUNK {
        touch_stack(bytes - CHUNK);
    }
    // Used after the call, so the recursion is not turned into a loop over one frame.
    std::hint::black_box(&buf);
}

/// What the report and the heartbeat log say about the tick's memory.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TickMemory {
    /// Allocations on the tick thread (after warm-up) that the system allocator served.
    pub system_allocations: u64,
    /// Page faults on the tick thread during ticks, after warm-up.
    pub page_faults_minor: u64,
    pub page_faults_major: u64,
    pub pool_bytes: u64,
    /// Most bytes in use in the pool at any time.
    pub pool_high_water_bytes: u64,
}

/// The pool's figures now, with the fault counts the caller accumulated.
pub fn snapshot(faults: (u64, u64), system_allocations_at_start: u64) -> TickMemory {
    TickMemory {
        system_allocations: system_allocations() - system_allocations_at_start,
        page_faults_minor: faults.0,
        page_faults_major: faults.1,
        pool_bytes: (POOL.end.load(Relaxed) - POOL.base.load(Relaxed)) as u64,
        pool_high_water_bytes: POOL.high_water.load(Relaxed) as u64,
    }
}

/// Allocations on the tick thread that fell through to the system allocator, since start.
pub fn system_allocations() -> u64 {
    POOL.system_allocations.load(Relaxed)
}

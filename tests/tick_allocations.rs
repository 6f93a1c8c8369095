//! The tick does not allocate: after warm-up, 1000 ticks of the loop body (frame validation and
//! buffer push, dynamic images, policy call, command encoding, telemetry push) are counted by a
//! global allocator. Everything outside the tract call must be allocation-free; the tract call's
//! own allocations are counted and printed (README, "Allocation on the tick").
//!
//! Only the test's own thread is counted: the harness's threads allocate too (the "has been
//! running for over 60 seconds" notice on a loaded machine, for one).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

use geeco::controller::{encode, Controller};
use geeco::msg::{Command, MsgHeader, Observation, Task, KIND_OBSERVATION, KIND_TASK};
use geeco::policy::Policy;
use geeco::telemetry::{queue, Event};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Set on the thread that runs the ticks; const-initialised, so reading it never allocates.
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn note(bytes: usize) {
    if COUNTED.try_with(Cell::get).unwrap_or(false) {
        ALLOCS.fetch_add(1, Relaxed);
        BYTES.fetch_add(bytes as u64, Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note(n);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count() -> (u64, u64) {
    (ALLOCS.load(Relaxed), BYTES.load(Relaxed))
}

fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the plain-data message types, for which all-zero is valid.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

#[test]
fn the_tick_allocates_only_inside_tract() {
    COUNTED.with(|c| c.set(true));
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny64_geeco-f.onnx");
    let policy = Policy::load(&model).expect("load model");
    let res = policy.res() as u16;
    let mut ctl = Controller::new(policy);
    let (mut telemetry, events) = queue(64);

    let mut task: Box<Task> = zeroed();
    task.header = MsgHeader::new(KIND_TASK, 1, 0);
    task.episode = 1;
    task.res = res;
    task.steps = 2000;
    task.target_pixels_mut().fill(90);
    ctl.start_task(&task).unwrap();

    let mut obs: Box<Observation> = zeroed();
    obs.episode = 1;
    obs.res = res;
    let mut cmd: Box<Command> = zeroed();
    let (mut outside, mut tract, mut tract_bytes) = (0u64, 0u64, 0u64);
    let (warmup, ticks) = (20u64, 1000u64);
    for i in 0..warmup + ticks {
        let a0 = count();
        obs.header = MsgHeader::new(KIND_OBSERVATION, i + 1, 0);
        obs.step = i as u32;
        obs.joints = [i as f32 * 1e-3; 7];
        obs.pixels_mut()
            .iter_mut()
            .enumerate()
            .for_each(|(k, p)| *p = (k as u64 + i) as u8);
        let frame = ctl.accept(&obs, i).expect("valid frame");
        ctl.preprocess();
        let a1 = count();
        let out = ctl.infer().expect("inference");
        let a2 = count();
        encode(&mut cmd, &frame, &out, 0, 1);
        telemetry.push(Event::Progress {
            ticks: i,
            deadline_misses: 0,
            last_latency_ns: 0,
        });
        let _ = events.try_recv();
        let a3 = count();
        if i >= warmup {
            outside += (a1.0 - a0.0) + (a3.0 - a2.0);
            tract += a2.0 - a1.0;
            tract_bytes += a2.1 - a1.1;
        }
    }
    println!(
        "tract call: {:.1} allocations and {:.1} KB per tick (model {}, {} px); outside tract: {outside}",
        tract as f64 / ticks as f64,
        tract_bytes as f64 / ticks as f64 / 1024.0,
        model.display(),
        res
    );
    assert_eq!(
        outside, 0,
        "the tick allocated {outside} times outside the tract call in {ticks} ticks"
    );
    assert!(cmd.dee.iter().all(|v| v.is_finite()));
}

//! The tick never calls the system allocator: after setup and warm-up, 1000 ticks of the loop
//! body (frame validation and buffer push, dynamic images, policy call, command encoding,
//! telemetry push) run on a thread that has entered the tick, with the daemon's global
//! allocator (`geeco::tick_memory::TickAllocator`). Every allocation must come from the pool,
//! tract's per-run tensors included, for every variant's test model and every engine this
//! machine runs.
//!
//! The figures (pool high water, tract's allocations per tick before the pool existed) are
//! printed with `cargo test --test tick_allocations -- --nocapture`.

use std::path::Path;

use geeco::controller::{encode, Controller};
use geeco::engine::Engine;
use geeco::msg::{Command, MsgHeader, Observation, Task, KIND_OBSERVATION, KIND_TASK};
use geeco::policy::Policy;
use geeco::telemetry::{queue, Event};
use geeco::tick_memory::{self, TickAllocator};

#[global_allocator]
static GLOBAL: TickAllocator = TickAllocator;

fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the plain-data message types, for which all-zero is valid.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

/// Runs `ticks` ticks of `model` on `engine` after warm-up inside the tick; returns the
/// system-allocator calls they made.
fn system_allocations_of(model: &str, engine: Engine, ticks: u64) -> u64 {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(model);
    let policy = Policy::load_with(&path, &engine).expect("load model");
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
    let warmup = 20u64;
    let mut counted_from = 0;
    tick_memory::enter_tick();
    for i in 0..warmup + ticks {
        if i == warmup {
            counted_from = tick_memory::system_allocations();
        }
        obs.header = MsgHeader::new(KIND_OBSERVATION, i + 1, 0);
        obs.step = i as u32;
        obs.joints = [i as f32 * 1e-3; 7];
        obs.pixels_mut()
            .iter_mut()
            .enumerate()
            .for_each(|(k, p)| *p = (k as u64 + i) as u8);
        let frame = ctl.accept(&obs, i).expect("valid frame");
        ctl.preprocess();
        let out = ctl.infer().expect("inference");
        encode(&mut cmd, &frame, &out, 0, 1);
        telemetry.push(Event::Progress {
            ticks: i,
            deadline_misses: 0,
            last_latency_ns: 0,
            memory: Default::default(),
        });
        let _ = events.try_recv();
    }
    let n = tick_memory::system_allocations() - counted_from;
    tick_memory::leave_tick();
    assert!(cmd.dee.iter().all(|v| v.is_finite()));
    n
}

#[test]
fn the_tick_never_calls_the_system_allocator() {
    tick_memory::reserve_pool(64 << 20).expect("pool");
    let engines: Vec<Engine> = Engine::ALL
        .into_iter()
        .filter(|e| *e == Engine::F32 || (*e == Engine::AmxBf16x3 && e.check_available().is_ok()))
        .collect();
    // Every test model (each variant, 16 and 64 px, the unshuffle stem), so a new fixture is
    // covered without editing this list.
    let mut models: Vec<String> =
        std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data"))
            .expect("tests/data")
            .map(|e| {
                e.expect("tests/data entry")
                    .file_name()
                    .into_string()
                    .expect("UTF-8 name")
            })
            .filter(|n| n.ends_with(".onnx"))
            .collect();
    models.sort();
    assert!(
        models.len() >= 6,
        "expected the six test models in tests/data, found {models:?}"
    );
    let mut failures = Vec::new();
    for engine in &engines {
        for model in &models {
            let n = system_allocations_of(model, *engine, 1000);
            println!("{model} on {engine}: {n} system allocations in 1000 ticks");
            if n != 0 {
                failures.push(format!("{model} on {engine}: {n}"));
            }
        }
    }
    let m = tick_memory::snapshot((0, 0), 0);
    println!(
        "pool: {} KiB at most of {} KiB; engines: {engines:?}",
        m.pool_high_water_bytes / 1024,
        m.pool_bytes / 1024
    );
    tick_memory::check_pool_size().expect("the pool has room to spare");
    assert!(
        failures.is_empty(),
        "system allocations on the tick: {failures:?}"
    );
}

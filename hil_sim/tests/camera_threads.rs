//! Cameras on several threads of one process, as the test harness runs this crate's tests and
//! as a Gym user may run environments: each renders exactly what it renders alone.
//!
//! Debian's Mesa 22.3 software rasterizer faulted with two test threads reading pixels at once
//! (`hil_sim/tests/recording.rs`, about one run in twenty), so `camera.rs` makes a process's
//! cameras take turns at GL. This test puts cameras on threads at once, created, rendering and
//! dropped side by side, and checks that the turns change no pixel. It did not reproduce the
//! fault without the turns (10 runs at 60 frames per camera); the recording tests did.

use std::thread;

use hil_sim::camera::Camera;
use hil_sim::layout::EpisodeSpec;
use hil_sim::scenario::Scenario;
use hil_sim::sim::Sim;

const THREADS: u64 = 4;
const ROUNDS: usize = 6;
const FRAMES: u64 = 12;

/// One camera's frames of `FRAMES` layouts drawn from `seed`.
fn frames(seed: u64) -> Vec<Vec<u8>> {
    let scenario = Scenario::Goal2Cube2Pick;
    let mut sim = Sim::new(scenario).unwrap();
    let mut cam = Camera::new(&sim, 64).unwrap();
    (0..FRAMES)
        .map(|i| {
            sim.reset(&EpisodeSpec::from_seed(scenario, seed * 1000 + i));
            cam.render(&mut sim).unwrap().to_vec()
        })
        .collect()
}

#[test]
fn cameras_on_several_threads_render_what_each_renders_alone() {
    let alone: Vec<_> = (0..THREADS).map(frames).collect();
    for round in 0..ROUNDS {
        let handles: Vec<_> = (0..THREADS)
            .map(|seed| thread::spawn(move || frames(seed)))
            .collect();
        for (seed, h) in handles.into_iter().enumerate() {
            let got = h.join().expect("a camera thread panicked");
            assert!(
                got == alone[seed],
                "round {round}: thread {seed}'s frames differ"
            );
        }
    }
}

//! The same seed gives the same episode bit for bit: identical frames, in separate simulations.

use hil_sim::camera::Camera;
use hil_sim::dataset::sha256_hex;
use hil_sim::expert::Expert;
use hil_sim::layout::EpisodeSpec;
use hil_sim::scenario::Scenario;
use hil_sim::sim::Sim;

fn frame_hashes(scenario: Scenario, seed: u64, steps: usize) -> Vec<String> {
    let mut sim = Sim::new(scenario).unwrap();
    let mut cam = Camera::new(&sim, 64).unwrap();
    sim.reset(&EpisodeSpec::from_seed(scenario, seed));
    let mut expert = Expert::new(sim.kit());
    let mut hashes = Vec::new();
    for _ in 0..steps {
        hashes.push(sha256_hex(cam.render(&mut sim).unwrap()));
        let action = expert.act(&sim.truth());
        sim.step(&action);
    }
    hashes
}

#[test]
fn same_seed_same_frames() {
    for scenario in [
        Scenario::Goal2Cube2Pick,
        Scenario::BgPrisma,
        Scenario::FgClutter,
    ] {
        let a = frame_hashes(scenario, 42, 40);
        let b = frame_hashes(scenario, 42, 40);
        assert_eq!(a, b, "{scenario}");
        let c = frame_hashes(scenario, 43, 40);
        assert_ne!(
            a[0], c[0],
            "{scenario}: different seeds gave the same first frame"
        );
    }
}

#[test]
fn reset_clears_the_previous_episode() {
    // The same simulation reused after another episode must give the same frames as a fresh one.
    let scenario = Scenario::Goal2Cube2Push;
    let fresh = frame_hashes(scenario, 5, 20);
    let mut sim = Sim::new(scenario).unwrap();
    let mut cam = Camera::new(&sim, 64).unwrap();
    hil_sim::episode::run_expert(
        &mut sim,
        &EpisodeSpec::from_seed(scenario, 99),
        50,
        |_, _, _| Ok(()),
    )
    .unwrap();
    sim.reset(&EpisodeSpec::from_seed(scenario, 5));
    let mut expert = Expert::new(sim.kit());
    for (step, want) in fresh.iter().enumerate() {
        assert_eq!(
            &sha256_hex(cam.render(&mut sim).unwrap()),
            want,
            "step {step}"
        );
        let action = expert.act(&sim.truth());
        sim.step(&action);
    }
}

//! The same seed gives the same episode bit for bit: identical frames, in separate simulations.

use hil_sim::camera::Camera;
use hil_sim::dataset::sha256_hex;
use hil_sim::episode::{run_expert, RECORD_STEPS};
use hil_sim::expert::{Expert, PushFinish};
use hil_sim::layout::EpisodeSpec;
use hil_sim::noise::ActionNoise;
use hil_sim::scenario::Scenario;
use hil_sim::sim::Sim;
use hil_sim::sim::SimError;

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
    run_expert(
        &mut sim,
        &EpisodeSpec::from_seed(scenario, 99),
        50,
        ActionNoise::NONE,
        PushFinish::Hold,
        |_, _, _, _| Ok::<(), SimError>(()),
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

/// The grip-site path and the recorded labels of one expert run.
fn expert_run(seed: u64, noise: ActionNoise) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, bool) {
    let scenario = Scenario::Goal2Cube2Pick;
    let mut sim = Sim::new(scenario).unwrap();
    let (mut path, mut labels) = (Vec::new(), Vec::new());
    let result = run_expert(
        &mut sim,
        &EpisodeSpec::from_seed(scenario, seed),
        RECORD_STEPS,
        noise,
        PushFinish::Hold,
        |sim, _, action, _| {
            path.push(sim.truth().ee);
            labels.push(action.delta);
            Ok::<(), SimError>(())
        },
    )
    .unwrap();
    (path, labels, result.goal)
}

#[test]
fn execution_noise_is_seeded_moves_the_arm_and_keeps_labels_clean() {
    let noise = ActionNoise::new(0.5, 0.3).unwrap();
    let (clean, clean_labels, clean_ok) = expert_run(3, ActionNoise::NONE);
    let (a, a_labels, a_ok) = expert_run(3, noise);
    let (b, _, _) = expert_run(3, noise);
    assert_eq!(a, b, "the same seed must give the same perturbations");
    assert!(
        clean_ok && a_ok,
        "the expert succeeds with and without noise on this seed"
    );
    let moved = clean
        .iter()
        .zip(&a)
        .map(|(p, q)| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    assert!(
        moved > 0.005,
        "noise must perturb the path (max deviation {moved} m)"
    );
    // The label is the clean expert's answer to the state it saw: the first step (same state in
    // both runs) has the same label; later labels differ because the states do.
    assert_eq!(clean_labels[0], a_labels[0]);
    assert_ne!(clean_labels, a_labels);
}

#[test]
fn contact_noise_perturbs_the_contact_phases_and_leaves_transit_noise_as_it_was() {
    let transit = ActionNoise::new(0.5, 0.3).unwrap();
    let zero_contact = transit.with_contact(0.0).unwrap();
    assert_eq!(
        expert_run(3, transit).0,
        expert_run(3, zero_contact).0,
        "no contact noise: the same draws as before it existed"
    );
    // Contact noise alone: the free-space moves run clean, so the path only departs from the
    // clean one once the expert lines up or grasps, and its labels stay clean commands.
    let contact = ActionNoise::new(0.0, 0.3)
        .unwrap()
        .with_contact(0.2)
        .unwrap();
    assert!(!contact.is_none());
    let (clean, clean_labels, _) = expert_run(3, ActionNoise::NONE);
    let (a, a_labels, _) = expert_run(3, contact);
    assert_eq!(a, expert_run(3, contact).0, "seeded");
    assert_eq!(
        clean[1], a[1],
        "the first move is in transit and unperturbed"
    );
    assert_ne!(clean, a, "contact noise must perturb the path");
    assert_eq!(clean_labels[0], a_labels[0]);
    let err = transit.with_contact(2.5).unwrap_err().to_string();
    assert!(
        err.contains("contact sigma") && err.contains("2.5"),
        "{err}"
    );
}

#[test]
fn bad_noise_settings_are_rejected_with_the_value() {
    for (sigma, rate) in [
        (-0.1, 0.3),
        (f64::NAN, 0.3),
        (0.5, 1.5),
        (0.5, f64::NAN),
        (3.0, 0.1),
    ] {
        let err = ActionNoise::new(sigma, rate).unwrap_err().to_string();
        assert!(err.starts_with("noise "), "{err}");
    }
    assert!(ActionNoise::new(0.0, 0.0).unwrap().is_none());
}

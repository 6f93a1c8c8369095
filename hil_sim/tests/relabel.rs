//! The relabelling expert (`Expert::relabel`, used for on-policy data as in DAgger) must give
//! the right command from states it did not drive into: mid-episode states reached by a poor
//! policy (the expert under heavy execution noise, or random commands), handed over at a
//! random step. From there it must still complete the task, wherever the task is still
//! possible: states with the object thrown off the table or out of the arm's reach (beyond
//! the spawn area) are counted apart, not handed over.

use hil_sim::control::{Action, Gripper};
use hil_sim::expert::{Expert, GRASP_DZ, GRASP_XY};
use hil_sim::geometry::{SPAWN_X, SPAWN_Y, TABLE_Z};
use hil_sim::layout::EpisodeSpec;
use hil_sim::metrics::MetricTracker;
use hil_sim::noise::ActionNoise;
use hil_sim::rng::{derive_seed, SplitMix64};
use hil_sim::scenario::Scenario;
use hil_sim::sim::{Sim, Truth};

/// Steps of an evaluation episode, as the controller gets them.
const STEPS: u32 = 200;

/// How a poor policy drives the first `hand_over` steps.
#[derive(Debug, Clone, Copy)]
enum Poor {
    /// The expert with large execution noise in every phase.
    NoisyExpert,
    /// Random moves and gripper commands.
    Random,
}

/// How far outside the spawn area an object still counts as within the task's reach.
const AREA_MARGIN: f64 = 0.03;

/// Drives `spec` with `poor` for `hand_over` steps, then with the relabelling expert to the
/// end; returns whether the task succeeded, or `None` if the poor policy left the object
/// where no task can go on (off the table, out of the area the arm works in).
fn handed_over(sim: &mut Sim, spec: &EpisodeSpec, poor: Poor, hand_over: u32) -> Option<bool> {
    sim.reset(spec);
    let mut rng = SplitMix64::new(derive_seed(spec.seed, &[0x9001]));
    let noise = ActionNoise::new(1.0, 0.7)
        .unwrap()
        .with_contact(0.5)
        .unwrap();
    let mut driver = Expert::new(sim.kit());
    let mut metrics = MetricTracker::default();
    for _ in 0..hand_over {
        let t = sim.truth();
        metrics.update(&t);
        let action = match poor {
            Poor::NoisyExpert => {
                let a = driver.act(&t);
                noise.perturb(a, driver.in_transit(), &mut rng)
            }
            Poor::Random => {
                let grip = [Gripper::Close, Gripper::NoOp, Gripper::Open][rng.below(3) as usize];
                Action::new([0; 3].map(|_| rng.uniform(-1.0, 1.0)), grip)
            }
        };
        sim.step(&action);
    }
    let obj = sim.truth().obj;
    let inside = |v: f64, [lo, hi]: [f64; 2]| v > lo - AREA_MARGIN && v < hi + AREA_MARGIN;
    if !(inside(obj[0], SPAWN_X) && inside(obj[1], SPAWN_Y) && obj[2] > TABLE_Z) {
        return None;
    }
    let mut expert = Expert::new(sim.kit());
    for _ in hand_over..STEPS {
        let t = sim.truth();
        metrics.update(&t);
        let a = expert.relabel(&t);
        sim.step(&a);
    }
    metrics.update(&sim.truth());
    Some(metrics.result().goal)
}

/// Hands `episodes` possible states over; returns the successes, the failures and how many
/// drawn states were impossible.
fn success_rate(scenario: Scenario, episodes: u64) -> (u64, Vec<String>, u64) {
    let mut sim = Sim::new(scenario).unwrap();
    let (mut ok, mut failed, mut impossible) = (0, Vec::new(), 0);
    let mut k = 0;
    while ok + (failed.len() as u64) < episodes {
        let spec = EpisodeSpec::from_seed(scenario, derive_seed(11, &[k]));
        let mut rng = SplitMix64::new(derive_seed(spec.seed, &[0x4a]));
        let poor = if k % 2 == 0 {
            Poor::NoisyExpert
        } else {
            Poor::Random
        };
        let hand_over = 5 + rng.below(55) as u32;
        match handed_over(&mut sim, &spec, poor, hand_over) {
            Some(true) => ok += 1,
            Some(false) => failed.push(format!(
                "episode {k} ({poor:?}, hand-over at step {hand_over})"
            )),
            None => impossible += 1,
        }
        k += 1;
    }
    (ok, failed, impossible)
}

fn check(scenario: Scenario) {
    let episodes = 100;
    let (ok, failed, impossible) = success_rate(scenario, episodes);
    eprintln!(
        "{scenario}: relabelling expert completed {ok} of {episodes} ({impossible} drawn states \
         left the object out of reach and were not handed over); failed: {failed:?}"
    );
    assert!(
        ok * 100 >= 99 * episodes,
        "{scenario}: {ok} of {episodes} completed (need >= 99 %); failed: {failed:?}"
    );
}

#[test]
fn relabelling_expert_completes_pick_and_place_from_poor_policy_states() {
    check(Scenario::Goal2Cube2Pick);
}

#[test]
fn relabelling_expert_completes_pushing_from_poor_policy_states() {
    check(Scenario::Goal2Cube2Push);
}

/// On the expert's own states the relabelling expert gives the expert's own commands, step
/// for step: relabelling changes nothing where the expert itself drove.
#[test]
fn relabelling_the_experts_own_states_gives_its_own_commands() {
    for scenario in [Scenario::Goal2Cube2Pick, Scenario::Goal2Cube2Push] {
        let mut sim = Sim::new(scenario).unwrap();
        for k in 0..10 {
            let spec = EpisodeSpec::from_seed(scenario, derive_seed(5, &[k]));
            sim.reset(&spec);
            let mut expert = Expert::new(sim.kit());
            let mut relabeller = Expert::new(sim.kit());
            let mut metrics = MetricTracker::default();
            for step in 0..100 {
                let t = sim.truth();
                metrics.update(&t);
                let a = expert.act(&t);
                let label = relabeller.relabel(&t);
                assert_eq!(
                    label,
                    a,
                    "{scenario} episode {k} step {step}: relabeller in {}, expert in {}",
                    relabeller.phase_name(),
                    expert.phase_name()
                );
                sim.step(&a);
            }
            metrics.update(&sim.truth());
            assert!(metrics.result().goal, "{scenario} episode {k}");
        }
    }
}

fn toward(target: [f64; 3], ee: [f64; 3], grip: Gripper) -> Action {
    Action::new([0, 1, 2].map(|i| 6.0 * (target[i] - ee[i])), grip)
}

/// The relabeller closes wherever closing grasps, not only where the expert itself closes
/// (within 2 mm of the grasp point): a policy's grasps land 1.5-3 cm off it and mostly succeed.
/// At the grasp region's corners (just inside `GRASP_XY` in a random direction, at both ends
/// of `GRASP_DZ`), reached with open fingers on 24 layouts (random cube yaw each), the
/// relabeller must label "close" and, driving on from there, pick the cube up every time.
#[test]
fn closing_anywhere_in_the_grasp_region_holds() {
    let mut sim = Sim::new(Scenario::Goal2Cube2Pick).unwrap();
    let mut rng = SplitMix64::new(3);
    let r = GRASP_XY - 0.001;
    for dz in [GRASP_DZ[0] + 0.001, GRASP_DZ[1] - 0.001] {
        for k in 0..24 {
            let spec = EpisodeSpec::from_seed(Scenario::Goal2Cube2Pick, derive_seed(77, &[k]));
            sim.reset(&spec);
            let obj = sim.truth().obj;
            let th = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            let grasp = [
                obj[0] + r * th.cos(),
                obj[1] + r * th.sin(),
                obj[2].max(TABLE_Z + 0.022) + dz,
            ];
            // Down onto the offset point from 5 cm above it, fingers open.
            for target in [[grasp[0], grasp[1], grasp[2] + 0.05], grasp] {
                for _ in 0..60 {
                    let t = sim.truth();
                    sim.step(&toward(target, t.ee, Gripper::Open));
                }
            }
            let mut expert = Expert::new(sim.kit());
            let mut metrics = MetricTracker::default();
            let first = expert.relabel(&sim.truth());
            assert_eq!(
                (expert.phase_name(), first.grip),
                ("close", Gripper::Close),
                "layout {k}, {:.1} cm off at dz {:+.1} cm",
                r * 100.0,
                dz * 100.0
            );
            sim.step(&first);
            for _ in 0..40 {
                let t = sim.truth();
                metrics.update(&t);
                let a = expert.relabel(&t);
                sim.step(&a);
            }
            assert!(
                metrics.result().pick,
                "layout {k}: closing {:.1} cm off at dz {:+.1} cm did not pick the cube",
                r * 100.0,
                dz * 100.0
            );
        }
    }
}

/// A state a policy reaches and the expert never does: the cube lifted 10 cm in closed
/// fingers, 2.5 cm off the grip site. The relabelling expert must carry it on (gripper
/// closed), not open and drop it; the same cube resting on the table is not held.
#[test]
fn relabelling_keeps_an_off_centre_grasp_closed() {
    let sim = Sim::new(Scenario::Goal2Cube2Pick).unwrap();
    let held = Truth {
        ee: [1.25, 0.75, TABLE_Z + 0.125],
        obj: [1.25, 0.775, TABLE_Z + 0.125],
        goal: [1.35, 0.45, TABLE_Z],
        finger: [0.0153, 0.0153],
        gripper: [1.25, 0.75, TABLE_Z + 0.25],
        other: None,
    };
    let mut expert = Expert::new(sim.kit());
    let a = expert.relabel(&held);
    assert_eq!(expert.phase_name(), "carry");
    assert_ne!(a.grip, Gripper::Open, "{a:?}");

    let resting = Truth {
        obj: [1.25, 0.775, TABLE_Z + 0.025],
        ee: [1.25, 0.75, TABLE_Z + 0.025],
        ..held
    };
    let mut expert = Expert::new(sim.kit());
    let a = expert.relabel(&resting);
    assert_eq!(expert.phase_name(), "approach");
    assert_eq!(a.grip, Gripper::Open);
}

/// Where a fine-tuned policy hovered (3 cm over the cube, 1.5 cm off, fingers open) the
/// relabelling expert must lead down onto the cube, not back up to its approach point: "up"
/// labels beside "down" ones a centimetre away are what taught the hovering.
#[test]
fn relabelling_descends_onto_a_cube_hovered_over() {
    let sim = Sim::new(Scenario::Goal2Cube2Pick).unwrap();
    let obj = [1.25, 0.75, TABLE_Z + 0.025];
    let hover = Truth {
        ee: [1.25 + 0.015, 0.75, TABLE_Z + 0.055],
        obj,
        goal: [1.35, 0.45, TABLE_Z],
        finger: [0.05, 0.05],
        gripper: [1.25, 0.75, TABLE_Z + 0.18],
        other: None,
    };
    let mut expert = Expert::new(sim.kit());
    let a = expert.relabel(&hover);
    assert_eq!(expert.phase_name(), "descend");
    assert!(a.delta[2] < 0.0 && a.delta[0] < 0.0, "{a:?}");
    assert_eq!(a.grip, Gripper::Open);
}

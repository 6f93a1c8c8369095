//! The control interface of docs/scene.md, Control interface.
//!
//! Tolerances: the mocap target moves by exactly 0.05 m per unit (1e-9 m). The grip site
//! follows through the soft weld and the arm's inertia, so, as in Gym's Fetch, it covers a
//! fixed fraction of each commanded step: 0.78 +- 0.06 of it (0.039 +- 0.003 m for a full
//! unit), drifting less than 2 mm off the commanded axis, with the gripper pointing down within
//! 4 degrees. (A stiffer weld tracks closer, but the accelerations then shake a 2 kg cube out
//! of the fingers; see `scene::robot`.)

use hil_sim::control::{Action, Gripper, ACTION_SCALE};
use hil_sim::geometry::FINGER_RANGE;
use hil_sim::layout::EpisodeSpec;
use hil_sim::scenario::Scenario;
use hil_sim::sim::Sim;

fn fresh() -> Sim {
    let mut sim = Sim::new(Scenario::Goal2Cube2Pick).unwrap();
    sim.reset(&EpisodeSpec::from_seed(Scenario::Goal2Cube2Pick, 3));
    sim
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn tilt_deg(axis: [f64; 3]) -> f64 {
    (-axis[2]).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn mocap_target_is_gripper_plus_scaled_clipped_command() {
    let mut sim = fresh();
    for delta in [[1.0, 0.0, 0.0], [0.0, -0.4, 0.2], [3.0, -7.0, 0.5]] {
        let before = sim.truth().gripper;
        let a = Action::new(delta, Gripper::NoOp);
        sim.step(&a);
        let moved = sub(sim.mocap_target(), before);
        for i in 0..3 {
            let want = delta[i].clamp(-1.0, 1.0) * ACTION_SCALE;
            assert!(
                (moved[i] - want).abs() < 1e-9,
                "{delta:?}: axis {i} target moved {} want {want}",
                moved[i]
            );
        }
    }
}

/// Fraction of a commanded step the grip site covers within one control step, and its tolerance.
const TRACKING: f64 = 0.78;
const TRACKING_TOL: f64 = 0.06;

#[test]
fn grip_site_follows_commanded_steps() {
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let mut sim = fresh();
            let mut delta = [0.0; 3];
            delta[axis] = sign;
            let start = sim.truth().ee;
            for step in 0..3 {
                let before = sim.truth().ee;
                sim.step(&Action::new(delta, Gripper::NoOp));
                let along = sign * sub(sim.truth().ee, before)[axis] / ACTION_SCALE;
                assert!(
                    (along - TRACKING).abs() < TRACKING_TOL,
                    "axis {axis} sign {sign} step {step}: covered {along:.3} of the step"
                );
                let total = sub(sim.truth().ee, start);
                for other in (0..3).filter(|&o| o != axis) {
                    assert!(
                        total[other].abs() < 0.002,
                        "axis {axis}: drifted {:.4} m on axis {other}",
                        total[other]
                    );
                }
                let tilt = tilt_deg(sim.gripper_axis());
                assert!(
                    tilt < 4.0,
                    "axis {axis} sign {sign} step {step}: gripper tilted {tilt:.2} deg"
                );
            }
        }
    }
}

#[test]
fn zero_command_holds_still() {
    let mut sim = fresh();
    let start = sim.truth().ee;
    for _ in 0..10 {
        sim.step(&Action::NOOP);
    }
    let d = sub(sim.truth().ee, start);
    assert!(d.iter().all(|v| v.abs() < 0.002), "drifted {d:?}");
}

#[test]
fn gripper_open_close_noop() {
    let mut sim = fresh();
    assert!(
        (sim.truth().finger[0] - FINGER_RANGE[1]).abs() < 1e-3,
        "episodes start open"
    );
    // Close: at most 5 mm per step.
    let mut last = sim.truth().finger[0];
    for _ in 0..4 {
        sim.step(&Action::new([0.0; 3], Gripper::Close));
        let f = sim.truth().finger;
        assert!(
            last - f[0] > 0.003 && last - f[0] < 0.0055,
            "closed by {}",
            last - f[0]
        );
        assert!((f[0] - f[1]).abs() < 1e-3, "fingers move together");
        last = f[0];
    }
    // No-op: the fingers stay where they are.
    sim.step(&Action::NOOP);
    assert!((sim.truth().finger[0] - last).abs() < 5e-4);
    // Open: back to the limit within one step, never beyond it.
    sim.step(&Action::new([0.0; 3], Gripper::Open));
    let f = sim.truth().finger[0];
    assert!(
        f > FINGER_RANGE[1] - 0.002 && f < FINGER_RANGE[1] + 0.001,
        "open finger at {f}"
    );
}

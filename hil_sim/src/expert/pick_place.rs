//! Pick-and-place: approach above, descend, close, lift, carry over the goal, drop, idle.

use super::{grip_height, horizontal, norm, sub, toward};
use crate::control::{Action, Gripper};
use crate::geometry::{CUBE_HALF, TABLE_Z};
use crate::sim::Truth;

const APPROACH_HEIGHT: f64 = 0.05;
const APPROACH_TOL: f64 = 0.005;
const DESCEND_TOL: f64 = 0.002;
const LIFT_HEIGHT: f64 = 0.05;
const LIFT_TOL: f64 = 0.01;
const CARRY_HEIGHT: f64 = 0.175;
const CARRY_TOL: f64 = 0.01;
const CLOSE_MIN_STEPS: u32 = 2;
const CLOSE_MAX_STEPS: u32 = 10;
/// Fingers count as stopped when their opening changed less than this in one step, m.
const CLOSE_STILL: f64 = 0.0005;
/// The fingers have let go once open this far, m.
const RELEASE_OPENING: f64 = 0.035;
const RELEASE_MAX_STEPS: u32 = 3;
const IDLE_STEPS: u32 = 10;
/// Relabelling: the object counts as held when the fingers are neither open nor shut on
/// nothing and its centre is this close to the grip site (horizontally, vertically), as in
/// the expert's own grasps...
const HELD_XY: f64 = 0.02;
const HELD_Z: f64 = 0.02;
const HELD_OPENING: [f64; 2] = [0.008, 0.03];
/// ...or lifted this much above the resting centre of the tallest object (a cube; nut and
/// ball rest lower), anywhere within this of the grip site: a policy's grasp often holds
/// the cube off-centre, 2-3 cm from the site, and a lifted object near closed fingers is in
/// them. Without this the relabelling expert commanded "open" on 61 %
/// of the carrying steps a GEECO-D policy collected (the demonstrations: 0.1 %).
const HELD_LIFTED: f64 = 0.01;
const HELD_REACH: f64 = 0.04;
/// Relabelling: an object not held this close to the goal (horizontally) counts as placed,
/// falling or resting (inside the metric's 5 cm, so that a marginal placement is redone).
const PLACED_DIST: f64 = 0.04;
/// Relabelling: fingers open this far (each) clear the cube's sides, so closing can grasp it.
const GRASP_OPENING: f64 = 0.02;
/// Relabelling: where closing grasps the object, though the expert itself closes only within
/// 2 mm of the grasp point: up to 2 cm off it horizontally, from 5 mm below to 2 cm
/// above it. Closing and lifting from the region's corners picks the cube on each of 24
/// random layouts (`tests/relabel.rs::closing_anywhere_in_the_grasp_region_holds`). A
/// policy closes there and lifts the cube (a GEECO-D policy: 91.5 % of its closes near the
/// cube, `models/scripts/label_audit.py`); the expert's own 2 mm labelled 79 % of those
/// closes "open" and re-approach, and a fine-tune on such labels picked nothing.
pub const GRASP_XY: f64 = HELD_XY;
pub const GRASP_DZ: [f64; 2] = [-0.005, 0.02];
/// Relabelling: a close in progress goes on while the grip site stays this near the region.
const GRASP_SLACK: f64 = 0.005;
/// Relabelling: below where the expert's approach ends and this close horizontally, the grip
/// site goes down onto the grasp point (a straight line, which also centres it) rather than
/// back up to the approach point. The expert's own descents start within 5 mm of it; a policy
/// arrives 1-3 cm off, below it. With "back up" labels there (from 1 cm off) against
/// "descend" ones (within 1 cm), an offset 64 px frames can hardly show, a GEECO-D fine-tune
/// on beta-0 data learned to hover 2.5-4 cm over the cube, gripper open (1.8 closing steps
/// an episode, against 40 for the policy it started from). Open fingers descending 1.9 cm
/// off still clear the cube and grasp it (`closing_anywhere_in_the_grasp_region_holds`).
const DESCEND_XY: f64 = 0.02;

/// Phases, in order.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Phase {
    /// 5 cm above the object, gripper open, until within 5 mm.
    #[default]
    Approach,
    /// Down onto the object until within 2 mm.
    Descend,
    /// Close until the fingers stop moving.
    Close { steps: u32, last_opening: f64 },
    /// Up by 5 cm from where the grasp was made, until within 1 cm.
    Lift { target: [f64; 3] },
    /// Over the goal at its height + 17.5 cm, until within 1 cm.
    Carry,
    /// Open until the fingers have let go.
    Release { steps: u32 },
    /// Stay still for ten steps.
    Idle { steps: u32 },
    /// No-ops to the end of the episode.
    Done,
}

#[derive(Debug, Clone, Default)]
pub struct PickPlace {
    phase: Phase,
}

fn opening(t: &Truth) -> f64 {
    (t.finger[0] + t.finger[1]) / 2.0
}

impl PickPlace {
    pub fn phase_name(&self) -> &'static str {
        match self.phase {
            Phase::Approach => "approach",
            Phase::Descend => "descend",
            Phase::Close { .. } => "close",
            Phase::Lift { .. } => "lift",
            Phase::Carry => "carry",
            Phase::Release { .. } => "release",
            Phase::Idle { .. } => "idle",
            Phase::Done => "done",
        }
    }

    /// Approach and carry move through free space.
    pub fn in_transit(&self) -> bool {
        matches!(self.phase, Phase::Approach | Phase::Carry)
    }

    /// Re-derives the phase from ground truth alone, for states the expert did not drive
    /// into (a policy's, when relabelling): the current phase stays where the state agrees
    /// with it (so the counted phases, close and release, run their course), else the expert
    /// jumps to the phase that state belongs to.
    pub fn resync(&mut self, t: &Truth) {
        let d = sub(t.obj, t.ee);
        let o = opening(t);
        let centred = horizontal(d) < HELD_XY && d[2].abs() < HELD_Z;
        let lifted = t.obj[2] > TABLE_Z + CUBE_HALF + HELD_LIFTED && norm(d) < HELD_REACH;
        let held = (centred || lifted) && (HELD_OPENING[0]..HELD_OPENING[1]).contains(&o);
        let placed = !held && horizontal(sub(t.obj, t.goal)) < PLACED_DIST;
        let grasp = [t.obj[0], t.obj[1], grip_height(t.obj)];
        let off = sub(t.ee, grasp);
        let over = horizontal(off) < DESCEND_XY;
        let near_grasp = |slack: f64| {
            horizontal(off) < GRASP_XY + slack
                && off[2] > GRASP_DZ[0] - slack
                && off[2] < GRASP_DZ[1] + slack
        };
        let graspable = !held && !placed && o > GRASP_OPENING && near_grasp(0.0);
        // Straight above the object, below where the expert's own approach ends.
        let above = over && off[2] > 0.0 && off[2] < APPROACH_HEIGHT - APPROACH_TOL;
        let consistent = match self.phase {
            Phase::Approach => !held && !placed && !graspable && !above,
            // Off the line the expert's own descents keep to (within 5 mm of the approach
            // point's vertical), a graspable state closes at once; on it, the descent goes on
            // to 2 mm as the expert's does, so relabelling leaves the demonstrations' labels.
            Phase::Descend => {
                !held && !placed && over && !(graspable && horizontal(off) >= APPROACH_TOL)
            }
            Phase::Close { .. } => !placed && near_grasp(GRASP_SLACK),
            Phase::Lift { .. } | Phase::Carry => held,
            // Letting go over the goal: the object is held, then falls.
            Phase::Release { .. } => horizontal(sub(t.ee, t.goal)) < 2.0 * CARRY_TOL,
            Phase::Idle { .. } | Phase::Done => placed,
        };
        if consistent {
            return;
        }
        self.phase = if placed {
            Phase::Done
        } else if held && t.obj[2] < TABLE_Z + LIFT_HEIGHT {
            Phase::Lift {
                target: [t.ee[0], t.ee[1], t.ee[2] + LIFT_HEIGHT],
            }
        } else if held {
            Phase::Carry
        } else if graspable {
            Phase::Close {
                steps: 0,
                last_opening: o,
            }
        } else if above {
            Phase::Descend
        } else {
            Phase::Approach
        };
    }

    pub fn act(&mut self, t: &Truth) -> Action {
        loop {
            let grasp = [t.obj[0], t.obj[1], grip_height(t.obj)];
            match self.phase {
                Phase::Approach => {
                    let target = [grasp[0], grasp[1], grasp[2] + APPROACH_HEIGHT];
                    if norm(sub(target, t.ee)) < APPROACH_TOL {
                        self.phase = Phase::Descend;
                        continue;
                    }
                    return toward(target, t.ee, Gripper::Open);
                }
                Phase::Descend => {
                    if norm(sub(grasp, t.ee)) < DESCEND_TOL {
                        self.phase = Phase::Close {
                            steps: 0,
                            last_opening: opening(t),
                        };
                        continue;
                    }
                    return toward(grasp, t.ee, Gripper::Open);
                }
                Phase::Close {
                    steps,
                    last_opening,
                } => {
                    let still = (last_opening - opening(t)).abs() < CLOSE_STILL;
                    if steps >= CLOSE_MAX_STEPS || (steps >= CLOSE_MIN_STEPS && still) {
                        self.phase = Phase::Lift {
                            target: [t.ee[0], t.ee[1], t.ee[2] + LIFT_HEIGHT],
                        };
                        continue;
                    }
                    self.phase = Phase::Close {
                        steps: steps + 1,
                        last_opening: opening(t),
                    };
                    return toward(grasp, t.ee, Gripper::Close);
                }
                Phase::Lift { target } => {
                    if norm(sub(target, t.ee)) < LIFT_TOL {
                        self.phase = Phase::Carry;
                        continue;
                    }
                    return toward(target, t.ee, Gripper::Close);
                }
                Phase::Carry => {
                    let target = [t.goal[0], t.goal[1], t.goal[2] + CARRY_HEIGHT];
                    if norm(sub(target, t.ee)) < CARRY_TOL {
                        self.phase = Phase::Release { steps: 0 };
                        continue;
                    }
                    return toward(target, t.ee, Gripper::Close);
                }
                Phase::Release { steps } => {
                    if steps >= RELEASE_MAX_STEPS || (steps > 0 && opening(t) > RELEASE_OPENING) {
                        self.phase = Phase::Idle { steps: 0 };
                        continue;
                    }
                    self.phase = Phase::Release { steps: steps + 1 };
                    return Action::new([0.0; 3], Gripper::Open);
                }
                Phase::Idle { steps } => {
                    if steps >= IDLE_STEPS {
                        self.phase = Phase::Done;
                        continue;
                    }
                    self.phase = Phase::Idle { steps: steps + 1 };
                    return Action::NOOP;
                }
                Phase::Done => return Action::NOOP,
            }
        }
    }
}

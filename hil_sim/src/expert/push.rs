//! Pushing: line up 10 cm behind the object on the far side from the goal, fingers closed, push
//! along one axis, then along the other if still needed (docs/expert_and_metrics.md, Pushing).
//!
//! The order of the two legs is planned once at the start: x first, unless the other object
//! sits where the gripper would land or in the swept path, then y first. The push itself is
//! slowed to half speed, since at full speed the fingers bat the cube away.
//! With `PushFinish::RedoLegs` a finished expert takes a leg up again if its axis has come more
//! than `REDO_TOL` off.

use super::{grip_height, horizontal, norm, sub, toward, PushFinish};
use crate::control::{Action, Gripper};
use crate::geometry::{CUBE_HALF, FINGER_HALF, FINGER_OFFSET};
use crate::sim::Truth;

const BEHIND: f64 = 0.10;
/// Height above pushing height for moves between legs: the fingertips clear the cube's top.
const CLEARANCE: f64 = 0.06;
/// Waypoints above the object only need to be roughly reached: the next phase corrects.
const WAYPOINT_TOL: f64 = 0.02;
const POSE_TOL: f64 = 0.01;
/// An axis needs no push when the object is this close to the goal along it.
const AXIS_TOL: f64 = 0.015;
/// Largest command (units per axis) while pushing.
const PUSH_SPEED: f64 = 0.5;
/// How far the gripper backs off along the finished leg before rising.
const RETREAT: f64 = 0.03;
/// Half-extents of the closed fingers' contact block along x and y (world, gripper down).
const CLOSED_HALF: [f64; 2] = [FINGER_HALF[2], FINGER_OFFSET + FINGER_HALF[1]];
/// Clearance an obstacle needs from a leg's swept corridor (object + gripper + margin).
const CORRIDOR_HALF: f64 = CUBE_HALF + CUBE_HALF + 0.015;
const CORRIDOR_END: f64 = 0.045;
/// Relabelling: the gripper is lined up for a push when it is this close to the object's line
/// across the push, this close to pushing height, and behind the object by at most
/// `BEHIND + LINE_TOL`.
const LINE_TOL: f64 = 0.015;
/// Relabelling: a push already under way goes on while the gripper is within this of the
/// object's line (the push steers back onto it; the fingers still meet the cube, whose half
/// width is 2.5 cm). Stricter, a slightly off-line policy state would be labelled "rise and
/// line up again" where the expert itself keeps pushing: measured on on-policy push data
/// with 1.5 cm, 8.4 % of the labels at pushing height said rise, against 3.2 % in the
/// expert's own demonstrations.
const PUSH_ACROSS_TOL: f64 = 0.03;
/// Relabelling: from a state the expert did not drive into, an axis is pushed again only when
/// the object is this far from the goal along it (the expert's own legs start at 1.5 cm and
/// end at 7.5 mm). A policy often ends a leg at 1.5-2.5 cm: with the expert's 1.5 cm the
/// relabeller sent it back to redo that leg while it pushed the other one to success (on 200
/// GEECO-F pushing episodes, 51 % of the labels at pushing height near the cube said "rise"
/// where the policy rose on 0.8 %; the expert's own: 2.8 %; success needs 5 cm).
const REDO_TOL: f64 = 0.025;

/// Phases of one leg, in order. `dir` is the sign of the push along the leg's axis, fixed when
/// the leg starts, so the gripper never crosses to the far side of an object that overshot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Phase {
    /// Choose the leg order.
    #[default]
    Plan,
    /// Above the point behind the object.
    Above { leg: usize },
    /// Down to pushing height there.
    Down { leg: usize, dir: f64 },
    /// Push until the object is level with the goal along the axis.
    Push { leg: usize, dir: f64 },
    /// Back off (by `dir` along leg `leg`'s axis; 0: straight up) and up, clear of the object,
    /// then line up for leg `next`.
    Retreat {
        leg: usize,
        dir: f64,
        from: [f64; 3],
        next: usize,
    },
    /// Hold still, fingers closed.
    Done,
}

#[derive(Debug, Clone, Default)]
pub struct Push {
    phase: Phase,
    /// Axes in the order they are pushed.
    order: [usize; 2],
    finish: PushFinish,
}

/// Sign of the push along `axis` that brings the object towards the goal.
fn push_dir(obj: [f64; 3], goal: [f64; 3], axis: usize) -> f64 {
    if goal[axis] >= obj[axis] {
        1.0
    } else {
        -1.0
    }
}

/// Whether pushing along `order` keeps clear of `other` (landing points and swept corridors).
fn clear_plan(t: &Truth, other: [f64; 3], order: [usize; 2]) -> bool {
    let mut obj = t.obj;
    for axis in order {
        if (t.goal[axis] - obj[axis]).abs() <= AXIS_TOL {
            continue;
        }
        let across = 1 - axis;
        let dir = push_dir(obj, t.goal, axis);
        let start = obj[axis] - dir * BEHIND;
        let end = t.goal[axis] + dir * CUBE_HALF;
        let (lo, hi) = (start.min(end) - CORRIDOR_END, start.max(end) + CORRIDOR_END);
        if (other[across] - obj[across]).abs() < CORRIDOR_HALF && (lo..=hi).contains(&other[axis]) {
            return false;
        }
        obj[axis] = t.goal[axis];
    }
    true
}

/// The order of the two legs: x first, unless the other object is in the way of that and not
/// of the other order.
fn plan(t: &Truth) -> [usize; 2] {
    match t.other {
        Some(other) if !clear_plan(t, other, [0, 1]) && clear_plan(t, other, [1, 0]) => [1, 0],
        _ => [0, 1],
    }
}

/// Whether the gripper is behind the object for a push along `axis` in direction `dir`, at
/// pushing height `z`, within `across` of the object's line.
fn lined_up(t: &Truth, axis: usize, dir: f64, z: f64, across: f64) -> bool {
    let behind = dir * (t.obj[axis] - t.ee[axis]);
    (t.ee[1 - axis] - t.obj[1 - axis]).abs() < across
        && (t.ee[2] - z).abs() < LINE_TOL
        && behind > 0.0
        && behind < BEHIND + LINE_TOL
}

impl Push {
    pub fn finishing(self, finish: PushFinish) -> Self {
        Self { finish, ..self }
    }

    /// Re-derives the phase from ground truth alone, for states the expert did not drive
    /// into (a policy's, when relabelling). The leg order stays the one planned at the start,
    /// as in the expert's own demonstrations (planning again whenever the object moved made
    /// the labels jump between legs). The current phase stays where the state agrees with it,
    /// else the expert goes to the phase that state belongs to: pushing if lined up, lining up
    /// from above if the gripper is high, otherwise up first (a sideways move at pushing
    /// height could sweep the object or the other one).
    ///
    /// Relabelling takes a leg up again past `REDO_TOL` (below), so from here on `act` does
    /// too (`RedoLegs`): with `Hold`, the step that ends the last leg with the other axis
    /// still off would be labelled "hold still" once before the next step took that leg up.
    pub fn resync(&mut self, t: &Truth) {
        self.finish = PushFinish::RedoLegs;
        if self.phase == Phase::Plan {
            return;
        }
        let z = grip_height(t.obj);
        let (want, redo) = (self.leg_off(t, 0, AXIS_TOL), self.leg_off(t, 0, REDO_TOL));
        // The leg the expert would push next, or the one a relabelled state is sent to.
        let wanted = |leg: usize| want == Some(leg) || redo == Some(leg);
        let consistent = match self.phase {
            Phase::Plan => true,
            // A finished leg is left to `act`, which backs off along it before rising, as
            // in the expert's own episodes (re-deriving here would rise straight up).
            Phase::Push { leg, dir } => lined_up(t, self.order[leg], dir, z, PUSH_ACROSS_TOL),
            Phase::Down { leg, dir } => {
                let axis = self.order[leg];
                wanted(leg)
                    && dir == push_dir(t.obj, t.goal, axis)
                    && (t.ee[1 - axis] - t.obj[1 - axis]).abs() < LINE_TOL
                    && (dir * (t.obj[axis] - t.ee[axis]) - BEHIND).abs() < WAYPOINT_TOL + LINE_TOL
            }
            Phase::Above { leg } => wanted(leg) && t.ee[2] > z + CLEARANCE / 2.0,
            // A retreat is left once the gripper is further from where it backs off to than
            // the back-off itself: it is on its way elsewhere (a policy rises and moves on at
            // once; pulling it back to the retreat's start would label the wrong way).
            Phase::Retreat { leg, dir, from, .. } => {
                let target = self.retreat_point(leg, dir, from, z);
                want.is_some() && horizontal(sub(target, t.ee)) < RETREAT + WAYPOINT_TOL
            }
            Phase::Done => redo.is_none(),
        };
        if consistent {
            return;
        }
        self.phase = match redo {
            None => Phase::Done,
            Some(leg) => self.resume(t, leg),
        };
    }

    /// The phase that takes up leg `leg` from the state `t`: pushing if lined up, lining up
    /// from above if the gripper is high, otherwise up first (a sideways move at pushing
    /// height could sweep the object or the other one).
    fn resume(&self, t: &Truth, leg: usize) -> Phase {
        let z = grip_height(t.obj);
        let axis = self.order[leg];
        let dir = push_dir(t.obj, t.goal, axis);
        if lined_up(t, axis, dir, z, PUSH_ACROSS_TOL) {
            Phase::Push { leg, dir }
        } else if t.ee[2] > z + CLEARANCE / 2.0 {
            Phase::Above { leg }
        } else {
            Phase::Retreat {
                leg,
                dir: 0.0,
                from: t.ee,
                next: leg,
            }
        }
    }

    pub fn phase_name(&self) -> &'static str {
        match self.phase {
            Phase::Plan => "plan",
            Phase::Above { .. } => "above",
            Phase::Down { .. } => "down",
            Phase::Push { .. } => "push",
            Phase::Retreat { .. } => "retreat",
            Phase::Done => "done",
        }
    }

    /// The first leg at or after `from` whose axis still needs pushing.
    fn next_leg(&self, t: &Truth, from: usize) -> Option<usize> {
        self.leg_off(t, from, AXIS_TOL)
    }

    /// The first leg at or after `from` whose axis has the object more than `tol` off the goal.
    fn leg_off(&self, t: &Truth, from: usize, tol: f64) -> Option<usize> {
        (from..2).find(|&leg| (t.goal[self.order[leg]] - t.obj[self.order[leg]]).abs() > tol)
    }

    /// Where a retreat from `from` after leg `leg` (pushed in direction `dir`) goes: backed
    /// off along the leg's axis and up, clear of the object.
    fn retreat_point(&self, leg: usize, dir: f64, from: [f64; 3], z: f64) -> [f64; 3] {
        let mut p = [from[0], from[1], z + CLEARANCE];
        p[self.order[leg]] -= dir * RETREAT;
        p
    }

    /// Where the gripper lines up for a push along `axis` in direction `dir`, at height `z`.
    fn behind(t: &Truth, axis: usize, dir: f64, z: f64) -> [f64; 3] {
        let mut p = [t.obj[0], t.obj[1], z];
        p[axis] -= dir * BEHIND;
        p
    }

    /// Moving above the next start point and retreating from the object are in free space.
    pub fn in_transit(&self) -> bool {
        matches!(self.phase, Phase::Above { .. } | Phase::Retreat { .. })
    }

    pub fn act(&mut self, t: &Truth) -> Action {
        loop {
            let z = grip_height(t.obj);
            match self.phase {
                Phase::Plan => {
                    self.order = plan(t);
                    self.phase = Phase::Above { leg: 0 };
                }
                Phase::Above { leg } => {
                    let Some(leg) = self.next_leg(t, leg) else {
                        self.phase = Phase::Done;
                        continue;
                    };
                    let axis = self.order[leg];
                    let dir = push_dir(t.obj, t.goal, axis);
                    let target = Self::behind(t, axis, dir, z + CLEARANCE);
                    if norm(sub(target, t.ee)) < WAYPOINT_TOL {
                        self.phase = Phase::Down { leg, dir };
                        continue;
                    }
                    self.phase = Phase::Above { leg };
                    return toward(target, t.ee, Gripper::Close);
                }
                Phase::Down { leg, dir } => {
                    let target = Self::behind(t, self.order[leg], dir, z);
                    if norm(sub(target, t.ee)) < POSE_TOL {
                        self.phase = Phase::Push { leg, dir };
                        continue;
                    }
                    return toward(target, t.ee, Gripper::Close);
                }
                Phase::Push { leg, dir } => {
                    let axis = self.order[leg];
                    if dir * (t.goal[axis] - t.obj[axis]) < AXIS_TOL / 2.0 {
                        self.phase = match self.next_leg(t, leg + 1) {
                            Some(_) => Phase::Retreat {
                                leg,
                                dir,
                                from: t.ee,
                                next: leg + 1,
                            },
                            None => Phase::Done,
                        };
                        continue;
                    }
                    // Stop the fingers where the object's centre meets the goal; stay centred
                    // on the object across the push so it does not slip sideways.
                    let mut target = [t.obj[0], t.obj[1], z];
                    target[axis] = t.goal[axis] - dir * (CUBE_HALF + CLOSED_HALF[axis]);
                    return capped(toward(target, t.ee, Gripper::Close), PUSH_SPEED);
                }
                Phase::Retreat {
                    leg,
                    dir,
                    from,
                    next,
                } => {
                    let target = self.retreat_point(leg, dir, from, z);
                    if norm(sub(target, t.ee)) < WAYPOINT_TOL {
                        self.phase = Phase::Above { leg: next };
                        continue;
                    }
                    return toward(target, t.ee, Gripper::Close);
                }
                // With `RedoLegs`, a leg the later one pushed off again (or one that
                // overshot) is pushed once more, by the rule the relabelling expert uses, so
                // that no demonstration shows stopping with the cube 2.5-5 cm off
                // (docs/experiments.md, "Demonstrations that never stop short").
                Phase::Done => match self.leg_off(t, 0, REDO_TOL) {
                    Some(leg) if self.finish == PushFinish::RedoLegs => {
                        self.phase = self.resume(t, leg)
                    }
                    _ => return Action::new([0.0; 3], Gripper::Close),
                },
            }
        }
    }
}

/// Scales a command down so that no axis exceeds `max` units.
fn capped(mut a: Action, max: f64) -> Action {
    let peak = a.delta.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
    if peak > max {
        a.delta = a.delta.map(|d| d * max / peak);
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::TABLE_Z;

    /// A finished expert with its cube `off` m from the goal along x, the gripper at rest at
    /// pushing height beside it (where the last leg along y left it).
    fn done_with_cube_off(off: f64, finish: PushFinish) -> (Push, Truth) {
        let goal = [0.8, 0.1, TABLE_Z + CUBE_HALF];
        let obj = [goal[0] - off, goal[1], goal[2]];
        let z = grip_height(obj);
        let t = Truth {
            ee: [obj[0], obj[1] - 0.06, z],
            obj,
            goal,
            finger: [0.0; 2],
            gripper: [obj[0], obj[1] - 0.06, z + 0.1],
            other: None,
        };
        let push = Push {
            phase: Phase::Done,
            order: [0, 1],
            finish,
        };
        (push, t)
    }

    #[test]
    fn done_holds_still_with_the_cube_on_its_goal() {
        for finish in [PushFinish::Hold, PushFinish::RedoLegs] {
            let (mut push, t) = done_with_cube_off(0.02, finish);
            assert_eq!(push.act(&t).delta, [0.0; 3]);
            assert_eq!(push.phase_name(), "done");
        }
    }

    #[test]
    fn hold_holds_still_wherever_the_cube_ended() {
        let (mut push, t) = done_with_cube_off(0.04, PushFinish::Hold);
        assert_eq!(push.act(&t).delta, [0.0; 3]);
    }

    #[test]
    fn the_last_leg_ending_with_the_first_axis_off_is_taken_up_at_once_when_relabelling() {
        // Pushing along y (the second leg), the cube level with the goal along y and 4 cm off
        // along x: this step ends the leg.
        let (_, mut t) = done_with_cube_off(0.04, PushFinish::Hold);
        t.ee = [t.obj[0], t.obj[1] - CUBE_HALF - CLOSED_HALF[1], t.ee[2]];
        let pushing = |finish| Push {
            phase: Phase::Push { leg: 1, dir: 1.0 },
            order: [0, 1],
            finish,
        };
        let mut hold = pushing(PushFinish::Hold);
        assert_eq!(hold.act(&t).delta, [0.0; 3]);
        assert_eq!(hold.phase_name(), "done");
        // Relabelling (resync, then act) an expert built to hold: no "hold still" label.
        let mut relabelled = pushing(PushFinish::Hold);
        relabelled.resync(&t);
        assert_eq!(
            relabelled.phase_name(),
            "push",
            "the push was under way: kept"
        );
        let a = relabelled.act(&t);
        assert_ne!(a.delta, [0.0; 3], "{a:?}");
        assert_eq!(relabelled.phase_name(), "retreat");
    }

    #[test]
    fn done_pushes_a_leg_again_that_the_later_one_pushed_off() {
        // 4 cm off along the first leg's axis: still inside a success (5 cm), but the expert
        // does not stop there, so its demonstrations never show stopping there.
        let (mut push, t) = done_with_cube_off(0.04, PushFinish::RedoLegs);
        let a = push.act(&t);
        assert_eq!(push.phase_name(), "retreat", "{a:?}");
        assert!(a.delta[2] > 0.0, "rises first, clear of the cube: {a:?}");
    }
}

//! The scripted expert (docs/expert_and_metrics.md, Scripted expert): proportional control
//! towards a phase target, `(dx, dy, dz) = 6 (target - grip site)`, sent unclipped (the control
//! interface clips); the recorder stores it as sent.
//!
//! The expert reads ground truth ([`Truth`]); it is the demonstrator, never the controller.

mod pick_place;
mod push;

pub use pick_place::{GRASP_DZ, GRASP_XY};

use crate::control::{Action, Gripper};
use crate::geometry::TABLE_Z;
use crate::scenario::{kit, Kit, Scenario, Skill};
use crate::sim::Truth;

/// Proportional gain from position error (m) to command units.
pub const GAIN: f64 = 6.0;
/// Lowest grip-site height over the table at which the fingertips stay clear of it.
const MIN_GRASP_HEIGHT: f64 = 0.022;

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Length of the horizontal (x, y) part of `v`.
fn horizontal(v: [f64; 3]) -> f64 {
    v[0].hypot(v[1])
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn toward(target: [f64; 3], ee: [f64; 3], grip: Gripper) -> Action {
    Action::new(sub(target, ee).map(|e| GAIN * e), grip)
}

/// Height of the grip site that holds an object at `obj`: its centre, but never so low that
/// the fingertips (1.85 cm below the grip site) touch the table.
fn grip_height(obj: [f64; 3]) -> f64 {
    obj[2].max(TABLE_Z + MIN_GRASP_HEIGHT)
}

/// What the pushing expert does once its legs are pushed (pick-and-place has no such choice).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum PushFinish {
    /// Hold still wherever the cube ended (every recording before the choice existed).
    #[default]
    Hold,
    /// Push a leg again whose axis has come more than 2.5 cm off the goal, by the relabelling
    /// expert's rule (docs/expert_and_metrics.md, Pushing).
    RedoLegs,
}

impl PushFinish {
    /// Refuses `redo-legs` for a scenario that is not pushing: it would be stored in the
    /// dataset and mean nothing.
    pub fn check(self, scenario: Scenario) -> Result<(), PushFinishError> {
        if self != PushFinish::Hold && kit(scenario).skill != Skill::Push {
            return Err(PushFinishError { scenario });
        }
        Ok(())
    }
}

/// `--push-finish redo-legs` given for a scenario without pushing.
#[derive(Debug, thiserror::Error)]
#[error("--push-finish redo-legs applies to pushing scenarios only; {scenario} is not one")]
pub struct PushFinishError {
    pub scenario: Scenario,
}

/// A scripted expert for one episode.
#[derive(Debug, Clone)]
pub enum Expert {
    PickPlace(pick_place::PickPlace),
    Push(push::Push),
}

impl Expert {
    pub fn new(kit: &Kit) -> Self {
        match kit.skill {
            Skill::PickPlace => Expert::PickPlace(pick_place::PickPlace::default()),
            Skill::Push => Expert::Push(push::Push::default()),
        }
    }

    /// The same expert, finishing a push as `finish` says.
    pub fn finishing(self, finish: PushFinish) -> Self {
        match self {
            Expert::Push(e) => Expert::Push(e.finishing(finish)),
            other => other,
        }
    }

    /// The command for the current state; advances the phase first when its goal is met.
    pub fn act(&mut self, t: &Truth) -> Action {
        match self {
            Expert::PickPlace(e) => e.act(t),
            Expert::Push(e) => e.act(t),
        }
    }

    /// The command for the current state when that state may be anyone's (a learned
    /// policy's, in on-policy relabelling as in DAgger, Ross et al. 2011): the phase is first
    /// re-derived from ground truth, then the expert acts as usual. From the expert's own
    /// states this gives the same commands as [`Expert::act`].
    pub fn relabel(&mut self, t: &Truth) -> Action {
        match self {
            Expert::PickPlace(e) => e.resync(t),
            Expert::Push(e) => e.resync(t),
        }
        self.act(t)
    }

    /// Whether the arm is moving through free space (no contact, no tolerance to meet
    /// closely): the phases where recording may perturb the executed command (see
    /// [`crate::episode::ActionNoise`]) without spoiling the grasp or the push.
    pub fn in_transit(&self) -> bool {
        match self {
            Expert::PickPlace(e) => e.in_transit(),
            Expert::Push(e) => e.in_transit(),
        }
    }

    /// Short name of the current phase, for logs.
    pub fn phase_name(&self) -> &'static str {
        match self {
            Expert::PickPlace(e) => e.phase_name(),
            Expert::Push(e) => e.phase_name(),
        }
    }
}

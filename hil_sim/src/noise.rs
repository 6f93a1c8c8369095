//! Execution noise for recording demonstrations: a leaf module, so the dataset format can
//! record it without depending on the episode runner.

use serde::{Deserialize, Serialize};

use crate::control::Action;
use crate::rng::SplitMix64;

/// A noise setting out of range; names the setting and the accepted range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("noise {what} must be in {expected}, got {value}")]
pub struct NoiseError {
    pub what: &'static str,
    pub expected: &'static str,
    pub value: f64,
}

/// Perturbation of the *executed* expert command while recording (noise injection as in DART,
/// Laskey et al. 2017): a learned policy drifts off the expert's path in closed loop, and
/// demonstrations that only ever show the path teach it nothing about coming back. With
/// probability `rate` per step, each axis of the executed move gets N(0, s^2) command units
/// added, s = `sigma` while the expert is in transit through free space
/// (`Expert::in_transit`) and s = `contact_sigma` in the other phases (lining up, pushing,
/// grasping), where a policy's small errors decide success; the recorded label stays the
/// expert's clean command for the state it saw, so the data shows how to recover. Drawn from
/// the episode seed: the same seed gives the same noise.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ActionNoise {
    /// Standard deviation per axis in transit, command units (1 unit = 0.05 m of mocap target).
    pub sigma: f64,
    /// Probability that a step is perturbed.
    pub rate: f64,
    /// Standard deviation per axis outside transit (absent in datasets recorded before it
    /// existed: none).
    #[serde(default)]
    pub contact_sigma: f64,
}

/// Largest accepted standard deviation, command units.
const MAX_SIGMA: f64 = 2.0;

impl ActionNoise {
    /// No perturbation: the expert's commands are executed as sent.
    pub const NONE: ActionNoise = ActionNoise {
        sigma: 0.0,
        rate: 0.0,
        contact_sigma: 0.0,
    };

    /// Noise in transit only. Checks the ranges; names the bad value.
    pub fn new(sigma: f64, rate: f64) -> Result<Self, NoiseError> {
        check_sigma("sigma", sigma)?;
        if !(0.0..=1.0).contains(&rate) {
            return Err(NoiseError {
                what: "rate",
                expected: "[0, 1] (a probability)",
                value: rate,
            });
        }
        Ok(Self {
            sigma,
            rate,
            contact_sigma: 0.0,
        })
    }

    /// The same, with `contact_sigma` outside transit as well.
    pub fn with_contact(self, contact_sigma: f64) -> Result<Self, NoiseError> {
        check_sigma("contact sigma", contact_sigma)?;
        Ok(Self {
            contact_sigma,
            ..self
        })
    }

    pub fn is_none(&self) -> bool {
        (self.sigma == 0.0 && self.contact_sigma == 0.0) || self.rate == 0.0
    }

    /// The command to execute for the expert's `action` in a phase in (`in_transit`) or out of
    /// transit. The draw happens only where that phase's sigma is non-zero, so a dataset
    /// recorded before contact noise existed replays with the same perturbations.
    pub fn perturb(&self, action: Action, in_transit: bool, rng: &mut SplitMix64) -> Action {
        let sigma = if in_transit {
            self.sigma
        } else {
            self.contact_sigma
        };
        let mut executed = action;
        if sigma > 0.0 && rng.next_f64() < self.rate {
            for d in &mut executed.delta {
                *d += sigma * rng.normal();
            }
        }
        executed
    }
}

fn check_sigma(what: &'static str, sigma: f64) -> Result<(), NoiseError> {
    if (0.0..=MAX_SIGMA).contains(&sigma) {
        Ok(())
    } else {
        Err(NoiseError {
            what,
            expected: "[0, 2] command units",
            value: sigma,
        })
    }
}

//! Runs one episode: reset, then for each step observe, decide, apply; metrics on every state.

use serde::{Deserialize, Serialize};

use crate::control::Action;
use crate::error::{Result, SimError};
use crate::expert::Expert;
use crate::layout::EpisodeSpec;
use crate::metrics::{EpisodeResult, MetricTracker};
use crate::rng::{derive_seed, SplitMix64};
use crate::sim::Sim;

/// Episode length when recording demonstrations (4 s at 25 Hz).
pub const RECORD_STEPS: u32 = 100;
/// Episode length when evaluating a controller (8 s).
pub const EVAL_STEPS: u32 = 200;

/// Perturbation of the *executed* expert command while recording (noise injection as in DART,
/// Laskey et al. 2017): a learned policy drifts off the expert's path in closed loop, and
/// demonstrations that only ever show the path teach it nothing about coming back. With
/// probability `rate` per step, each axis of the executed move gets N(0, s^2) command units
/// added, s = `sigma` while the expert is in transit through free space
/// ([`Expert::in_transit`]) and s = `contact_sigma` in the other phases (lining up, pushing,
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
    pub fn new(sigma: f64, rate: f64) -> Result<Self> {
        check_sigma("sigma", sigma)?;
        if !(0.0..=1.0).contains(&rate) {
            return Err(SimError::Noise {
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
    pub fn with_contact(self, contact_sigma: f64) -> Result<Self> {
        check_sigma("contact sigma", contact_sigma)?;
        Ok(Self {
            contact_sigma,
            ..self
        })
    }

    pub fn is_none(&self) -> bool {
        (self.sigma == 0.0 && self.contact_sigma == 0.0) || self.rate == 0.0
    }

    /// The standard deviation for a step in (`in_transit`) or out of transit.
    fn sigma_for(&self, in_transit: bool) -> f64 {
        if in_transit {
            self.sigma
        } else {
            self.contact_sigma
        }
    }
}

fn check_sigma(what: &'static str, sigma: f64) -> Result<()> {
    if (0.0..=MAX_SIGMA).contains(&sigma) {
        Ok(())
    } else {
        Err(SimError::Noise {
            what,
            expected: "[0, 2] command units",
            value: sigma,
        })
    }
}

/// Runs the scripted expert on `spec` for `steps` commands. `on_step(sim, step, action)` sees
/// each state before its command is applied (what a recorder stores), with the expert's clean
/// command; the simulation executes it perturbed by `noise`. Metrics cover the `steps + 1`
/// states from the reset to after the last command.
pub fn run_expert(
    sim: &mut Sim,
    spec: &EpisodeSpec,
    steps: u32,
    noise: ActionNoise,
    mut on_step: impl FnMut(&mut Sim, u32, &Action) -> Result<()>,
) -> Result<EpisodeResult> {
    sim.reset(spec);
    let mut expert = Expert::new(sim.kit());
    let mut metrics = MetricTracker::default();
    let mut rng = SplitMix64::new(derive_seed(spec.seed, &[0x4e01_5e]));
    for step in 0..steps {
        let truth = sim.truth();
        metrics.update(&truth);
        let action = expert.act(&truth);
        on_step(sim, step, &action)?;
        let mut executed = action;
        // The draw happens only where the phase's sigma is non-zero, so a dataset recorded
        // before contact noise existed replays with the same perturbations.
        let sigma = noise.sigma_for(expert.in_transit());
        if sigma > 0.0 && rng.next_f64() < noise.rate {
            for d in &mut executed.delta {
                *d += sigma * rng.normal();
            }
        }
        sim.step(&executed);
    }
    metrics.update(&sim.truth());
    Ok(metrics.result())
}

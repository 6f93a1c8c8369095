//! Runs one episode: reset, then for each step observe, decide, apply; metrics on every state.

use crate::control::Action;
use crate::expert::{Expert, PushFinish};
use crate::layout::EpisodeSpec;
use crate::metrics::{EpisodeResult, MetricTracker};
use crate::noise::ActionNoise;
use crate::rng::{derive_seed, SplitMix64};
use crate::sim::Sim;

/// Episode length when recording demonstrations (4 s at 25 Hz).
pub const RECORD_STEPS: u32 = 100;
/// Episode length when evaluating a controller (8 s).
pub const EVAL_STEPS: u32 = 200;

/// Runs the scripted expert on `spec` for `steps` commands. `on_step(sim, step, label,
/// executed)` sees each state before its command is applied (what a recorder stores), with the
/// expert's clean command (the label) and the command the simulation then executes: the label
/// perturbed by `noise`, equal to it without noise; a push ends as `finish` says. Metrics
/// cover the `steps + 1` states from the reset to after the last command.
pub fn run_expert<E>(
    sim: &mut Sim,
    spec: &EpisodeSpec,
    steps: u32,
    noise: ActionNoise,
    finish: PushFinish,
    mut on_step: impl FnMut(&mut Sim, u32, &Action, &Action) -> Result<(), E>,
) -> Result<EpisodeResult, E> {
    sim.reset(spec);
    let mut expert = Expert::new(sim.kit()).finishing(finish);
    let mut metrics = MetricTracker::default();
    let mut rng = SplitMix64::new(derive_seed(spec.seed, &[0x004e_015e]));
    for step in 0..steps {
        let truth = sim.truth();
        metrics.update(&truth);
        let action = expert.act(&truth);
        let executed = noise.perturb(action, expert.in_transit(), &mut rng);
        on_step(sim, step, &action, &executed)?;
        sim.step(&executed);
    }
    metrics.update(&sim.truth());
    Ok(metrics.result())
}

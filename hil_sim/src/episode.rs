//! Runs one episode: reset, then for each step observe, decide, apply; metrics on every state.

use crate::control::Action;
use crate::error::Result;
use crate::expert::Expert;
use crate::layout::EpisodeSpec;
use crate::metrics::{EpisodeResult, MetricTracker};
use crate::sim::Sim;

/// Episode length when recording demonstrations (4 s at 25 Hz).
pub const RECORD_STEPS: u32 = 100;
/// Episode length when evaluating a controller (8 s).
pub const EVAL_STEPS: u32 = 200;

/// Runs the scripted expert on `spec` for `steps` commands. `on_step(sim, step, action)` sees
/// each state before its command is applied (what a recorder stores). Metrics cover the
/// `steps + 1` states from the reset to after the last command.
pub fn run_expert(
    sim: &mut Sim,
    spec: &EpisodeSpec,
    steps: u32,
    mut on_step: impl FnMut(&mut Sim, u32, &Action) -> Result<()>,
) -> Result<EpisodeResult> {
    sim.reset(spec);
    let mut expert = Expert::new(sim.kit());
    let mut metrics = MetricTracker::default();
    for step in 0..steps {
        let truth = sim.truth();
        metrics.update(&truth);
        let action = expert.act(&truth);
        on_step(sim, step, &action)?;
        sim.step(&action);
    }
    metrics.update(&sim.truth());
    Ok(metrics.result())
}

//! `hil_sim bench`: render time per frame and physics time per step at 64, 128 and 256 px,
//! and the recorder's throughput. Timings are a report, never a test assertion.

use std::time::{Duration, Instant};

use crate::camera::Camera;
use crate::dataset::io_err;
use crate::expert::Expert;
use crate::layout::EpisodeSpec;
use crate::noise::ActionNoise;
use crate::recorder::{record, RecordConfig, RecordError};
use crate::scenario::Scenario;
use crate::sim::{Sim, SimError};

pub const BENCH_RES: [usize; 3] = [64, 128, 256];

/// Timings at one resolution.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    pub res: usize,
    pub frames: u32,
    /// Mean offscreen render + read-back time per frame.
    pub render: Duration,
    /// Mean time of one control step (20 physics substeps + forward).
    pub physics_step: Duration,
}

/// Renders and steps `frames` times along expert episodes of `scenario`.
pub fn time_resolution(scenario: Scenario, res: usize, frames: u32) -> Result<Timing, SimError> {
    let mut sim = Sim::new(scenario)?;
    let mut cam = Camera::new(&sim, res)?;
    let (mut render, mut physics) = (Duration::ZERO, Duration::ZERO);
    let mut episode = 0;
    let mut done = 0;
    // The first frame uploads textures and warms caches: not counted.
    sim.reset(&EpisodeSpec::from_seed(scenario, 0));
    cam.render(&mut sim)?;
    while done < frames {
        sim.reset(&EpisodeSpec::from_seed(scenario, episode));
        let mut expert = Expert::new(sim.kit());
        for _ in 0..crate::episode::RECORD_STEPS.min(frames - done) {
            let t0 = Instant::now();
            cam.render(&mut sim)?;
            let t1 = Instant::now();
            let action = expert.act(&sim.truth());
            sim.step(&action);
            physics += t1.elapsed();
            render += t1 - t0;
            done += 1;
        }
        episode += 1;
    }
    Ok(Timing {
        res,
        frames,
        render: render / frames,
        physics_step: physics / frames,
    })
}

/// Records `episodes` demonstrations at `res` into a temporary folder; returns episodes/s.
pub fn recorder_throughput(
    scenario: Scenario,
    res: usize,
    episodes: u64,
) -> Result<f64, RecordError> {
    let out = std::env::temp_dir().join(format!("hil_sim_bench_{}", std::process::id()));
    let cfg = RecordConfig {
        scenario,
        episodes,
        res,
        steps: crate::episode::RECORD_STEPS,
        seed: 1,
        noise: ActionNoise::NONE,
        backdrop: None,
        push_finish: crate::expert::PushFinish::Hold,
        view: crate::scenario::View::Paper,
        out: out.clone(),
        progress: false,
    };
    let summary = record(&cfg);
    std::fs::remove_dir_all(&out).map_err(io_err(&out))?;
    let summary = summary?;
    Ok(summary.recorded as f64 / summary.elapsed.as_secs_f64())
}

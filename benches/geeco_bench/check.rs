//! `--check`: the action error of each optional engine against the f32 engine on recorded
//! episodes (read with the simulator's verifying dataset reader).

use geeco::controller::Controller;
use geeco::engine::Engine;
use geeco::msg::{MsgHeader, Observation, Scenario, Task, KIND_OBSERVATION, KIND_TASK};
use geeco::policy::{Policy, PolicyOutput};
use hil_sim::dataset::{read_episode, EpisodeData, Meta};

use crate::timing::zeroed;
use crate::{configs, BenchArgs, BenchError};

/// Action error of one engine against the f32 engine on recorded episodes.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CheckResult {
    pub variant: &'static str,
    pub res: usize,
    pub engine: String,
    pub dataset: String,
    pub episodes: usize,
    pub frames: usize,
    /// Max |dee_engine - dee_f32| over the frames, per axis (the commanded, clipped values).
    pub max_abs_dee: [f32; 3],
    /// Range of the f32 engine's dee over the frames, per axis: how much the command actually
    /// depends on the images (a check on an image-blind model would prove nothing).
    pub ref_dee_range: [[f32; 2]; 3],
    /// Max |logit difference| of the gripper head.
    pub max_abs_grip_logit: f32,
    /// Frames whose gripper class differs.
    pub grip_differ: usize,
    pub grip_agreement_pct: f64,
    pub pass: bool,
}

/// Runs one episode through `ctl` and returns each step's output.
fn replay(
    ctl: &mut Controller,
    ep: &EpisodeData,
    episode: u64,
) -> Result<Vec<PolicyOutput>, BenchError> {
    let frame = ep.res * ep.res * 3;
    let mut task: Box<Task> = zeroed();
    task.header = MsgHeader::new(KIND_TASK, episode, 0);
    task.episode = episode;
    task.scenario = Scenario::Goal2Cube2Pick as u32;
    task.steps = ep.steps as u32;
    task.res = ep.res as u16;
    // The target image I_T is the last frame of the demonstration (docs/contracts.md §1).
    task.target_pixels_mut()
        .copy_from_slice(&ep.rgb[(ep.steps - 1) * frame..]);
    ctl.start_task(&task).map_err(BenchError::Rejected)?;
    let mut obs: Box<Observation> = zeroed();
    obs.episode = episode;
    obs.res = ep.res as u16;
    let mut out = Vec::with_capacity(ep.steps);
    for t in 0..ep.steps {
        obs.header = MsgHeader::new(KIND_OBSERVATION, t as u64 + 1, 0);
        obs.step = t as u32;
        obs.joints = ep.joints[t];
        obs.pixels_mut()
            .copy_from_slice(&ep.rgb[t * frame..(t + 1) * frame]);
        ctl.accept(&obs, 0).map_err(BenchError::Rejected)?;
        ctl.preprocess();
        out.push(ctl.infer().map_err(BenchError::Infer)?);
    }
    Ok(out)
}

/// `--check`: replays every dataset through the f32 engine and each other engine, per variant.
pub(crate) fn check(args: &BenchArgs, engines: &[Engine]) -> Result<Vec<CheckResult>, BenchError> {
    let mut results = Vec::new();
    for dir in &args.check {
        let meta = Meta::load(dir)?;
        if meta.episodes.is_empty() {
            return Err(BenchError::EmptyDataset(dir.clone()));
        }
        let sub = BenchArgs {
            res: vec![meta.res],
            model: None,
            ..args.clone()
        };
        for ((path, _), engine) in configs(&sub)?.into_iter().flat_map(|c| {
            engines
                .iter()
                .filter(|e| **e != Engine::F32)
                .map(move |e| (c.clone(), e))
        }) {
            let mut reference = Controller::new(Policy::load(&path)?);
            let mut tested = Controller::new(Policy::load_with(&path, engine)?);
            let variant = reference.policy().variant().name();
            let (mut dee, mut logit, mut differ, mut frames) = ([0f32; 3], 0f32, 0usize, 0usize);
            let mut range = [[f32::INFINITY, f32::NEG_INFINITY]; 3];
            for (i, entry) in meta.episodes.iter().enumerate() {
                let ep = read_episode(dir, &meta, entry)?;
                let a = replay(&mut reference, &ep, i as u64 + 1)?;
                let b = replay(&mut tested, &ep, i as u64 + 1)?;
                for (x, y) in a.iter().zip(&b) {
                    for k in 0..3 {
                        dee[k] = dee[k].max((x.dee[k] - y.dee[k]).abs());
                        range[k] = [range[k][0].min(x.dee[k]), range[k][1].max(x.dee[k])];
                        logit = logit.max((x.grip_logits[k] - y.grip_logits[k]).abs());
                    }
                    differ += usize::from(x.gripper != y.gripper);
                }
                frames += a.len();
            }
            let agreement = 100.0 * (frames - differ) as f64 / frames as f64;
            let r = CheckResult {
                variant,
                res: meta.res,
                engine: engine.to_string(),
                dataset: dir.display().to_string(),
                episodes: meta.episodes.len(),
                frames,
                max_abs_dee: dee,
                ref_dee_range: range,
                max_abs_grip_logit: logit,
                grip_differ: differ,
                grip_agreement_pct: agreement,
                pass: dee.iter().all(|d| *d <= 1e-3) && agreement >= 99.9,
            };
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string(&r).expect("plain data serialises")
                );
            } else {
                println!(
                    "check {} {} px, engine {} vs f32, {} ({} episodes, {} frames): max |d dee| = \
                     {:.2e} / {:.2e} / {:.2e} (dx / dy / dz; f32 dee spans {}), max |d grip logit| = \
                     {:.2e}, gripper class agrees on {:.2} % ({} differ): {}",
                    r.variant, r.res, r.engine, r.dataset, r.episodes, r.frames, dee[0], dee[1], dee[2],
                    range.iter().map(|[a, b]| format!("[{a:.3}, {b:.3}]")).collect::<Vec<_>>().join(" "),
                    logit, agreement, differ,
                    if r.pass { "PASS (<= 1e-3, >= 99.9 %)" } else { "FAIL (bound: <= 1e-3, >= 99.9 %)" }
                );
            }
            results.push(r);
        }
    }
    Ok(results)
}

//! `hil_sim record`: expert demonstrations in the format of [`crate::dataset`].
//!
//! Episode `i` belongs to layout group `i / n_tasks` and performs task `i % n_tasks`, so every
//! group holds each task once and [`Split::of_group`] splits every task 2 : 1 : 1. The group's
//! layout seed is derived from the dataset seed; if the expert fails, the episode is re-drawn
//! with the next attempt's seed (up to [`MAX_ATTEMPTS`]) so that the data shows successes, as
//! the paper's did.
//!
//! Resuming: episodes listed in `meta.json` whose file still has the recorded size and SHA-256
//! are kept; a missing, truncated or corrupt file is reported and recorded again. Each file is
//! written to a temporary name and renamed, and `meta.json` is rewritten after every episode,
//! so an interruption loses at most the episode in progress.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

use crate::camera::Camera;
use crate::dataset::{
    episode_file, io_err, sha256_hex, verified_bytes, DatasetError, EpisodeData, EpisodeEntry,
    Meta, Split, EPISODE_DIR,
};
use crate::episode::run_expert;
use crate::expert::{PushFinish, PushFinishError};
use crate::layout::{EpisodeSpec, TaskSpec};
use crate::metrics::EpisodeResult;
use crate::noise::ActionNoise;
use crate::rng::derive_seed;
use crate::scenario::{kit, Backdrop, Kit, Scenario, View};
use crate::sim::{Sim, SimError};

/// Why a recording stopped: the scene or renderer, or the dataset folder.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    PushFinish(#[from] PushFinishError),
}

type Result<T, E = RecordError> = std::result::Result<T, E>;

/// Expert attempts per episode before a failed one is kept (marked `success: false`).
pub const MAX_ATTEMPTS: u64 = 10;

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    pub scenario: Scenario,
    pub episodes: u64,
    pub res: usize,
    pub steps: u32,
    pub seed: u64,
    /// Perturbation of the executed commands (labels stay clean).
    pub noise: ActionNoise,
    /// Another backdrop than the scenario's own (domain randomisation); `None`: the scenario's.
    pub backdrop: Option<Backdrop>,
    /// How the pushing expert ends an episode.
    pub push_finish: PushFinish,
    /// The camera's view.
    pub view: View,
    pub out: PathBuf,
    /// Draw a progress bar on stderr (when it is a terminal).
    pub progress: bool,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RecordSummary {
    /// Episodes recorded by this run.
    pub recorded: u64,
    /// Episodes already present and verified.
    pub kept: u64,
    /// Episodes found broken and recorded again.
    pub repaired: u64,
    /// Episodes whose expert failed on every attempt.
    pub failures: u64,
    /// Extra expert attempts spent on failures.
    pub retries: u64,
    pub elapsed: Duration,
}

/// Where episode `index` of a dataset sits: its layout group, its task and its split. The one
/// place that maps an index to these, so that `eval --split test` regenerates exactly the
/// episodes the recorder held out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetSlot {
    pub index: u64,
    pub group: u64,
    pub task: TaskSpec,
    pub split: Split,
}

impl DatasetSlot {
    pub fn of(scenario: Scenario, index: u64) -> Self {
        let tasks: Vec<TaskSpec> = TaskSpec::all(kit(scenario).count).collect();
        let group = index / tasks.len() as u64;
        Self {
            index,
            group,
            task: tasks[(index % tasks.len() as u64) as usize],
            split: Split::of_group(group),
        }
    }

    /// The episode drawn on the `attempt`-th try (0 first) in a dataset recorded with `seed`:
    /// the group's layout seed for that attempt, with the slot's task.
    pub fn spec(&self, scenario: Scenario, seed: u64, attempt: u64) -> EpisodeSpec {
        let layout_seed = derive_seed(seed, &[self.group, attempt]);
        EpisodeSpec::with_task(scenario, layout_seed, self.task)
    }
}

/// Records one episode; returns its data and the expert's result. With noise, `data.executed`
/// holds the command each step executed (the label perturbed, as `Action::to_row`, before the
/// simulator's clipping) beside the clean label in `data.cmd`; without noise the two are equal
/// and `executed` is left out, so noise-free recordings keep the bytes they always had.
pub fn record_episode(
    sim: &mut Sim,
    cam: &mut Camera,
    spec: &EpisodeSpec,
    steps: u32,
    noise: ActionNoise,
    finish: PushFinish,
) -> Result<(EpisodeData, EpisodeResult), SimError> {
    let mut data = EpisodeData::with_capacity(steps as usize, cam.res());
    let mut executed = Vec::with_capacity(steps as usize);
    let result = run_expert(
        sim,
        spec,
        steps,
        noise,
        finish,
        |sim, _step, label, done| {
            let (truth, joints) = (sim.truth(), sim.joints());
            data.push_step(cam.render(sim)?, joints, &truth, label);
            executed.push(done.to_row());
            Ok::<(), SimError>(())
        },
    )?;
    if !noise.is_none() {
        data.executed = Some(executed);
    }
    Ok((data, result))
}

/// Writes `bytes` to `path` through a temporary file and a rename.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    Ok(())
}

/// Writes one finished episode of `slot` (drawn with layout seed `seed`) into `dir` and lists
/// it in `meta.json`, both atomically: an interruption loses at most this episode.
pub fn store_episode(
    dir: &Path,
    meta: &mut Meta,
    scenario: Scenario,
    slot: &DatasetSlot,
    seed: u64,
    data: &EpisodeData,
    success: bool,
) -> Result<(), DatasetError> {
    // One header key: safetensors writes its metadata map in hash order, so several keys
    // would make the same recording come out with different bytes (and SHA-256) each time.
    let metadata = HashMap::from([(
        "geeco_episode".to_string(),
        format!(
            r#"{{"scenario":"{}","seed":{seed},"task_object":{},"task_goal":{}}}"#,
            scenario.name(),
            slot.task.object,
            slot.task.goal
        ),
    )]);
    let bytes = data.to_safetensors(metadata);
    let file = episode_file(slot.index);
    write_atomically(&dir.join(&file), &bytes)?;
    meta.episodes.retain(|e| e.index != slot.index);
    meta.episodes.push(EpisodeEntry {
        index: slot.index,
        file,
        seed,
        layout: slot.group,
        task: slot.task,
        split: slot.split,
        bytes: bytes.len() as u64,
        sha256: sha256_hex(&bytes),
        success,
    });
    meta.episodes.sort_by_key(|e| e.index);
    meta.store(dir)
}

/// Records (or completes) a dataset.
pub fn record(cfg: &RecordConfig) -> Result<RecordSummary> {
    cfg.push_finish.check(cfg.scenario)?;
    let start = Instant::now();
    std::fs::create_dir_all(cfg.out.join(EPISODE_DIR))
        .map_err(io_err(&cfg.out.join(EPISODE_DIR)))?;
    let fresh = Meta {
        backdrop: cfg.backdrop,
        push_finish: cfg.push_finish,
        view: cfg.view,
        ..Meta::new(cfg.scenario.name(), cfg.res, cfg.steps, cfg.seed, cfg.noise)
    };
    let mut meta = Meta::resume_or(&cfg.out, fresh)?;
    let mut summary = RecordSummary::default();

    let bar = if cfg.progress {
        ProgressBar::new(cfg.episodes)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} episodes, {per_sec}, eta {eta} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );

    // Keep what verifies; report and drop the rest.
    let mut present: HashMap<u64, EpisodeEntry> = HashMap::new();
    let mut broken = HashSet::new();
    for entry in std::mem::take(&mut meta.episodes) {
        match verified_bytes(&cfg.out, &entry) {
            Ok(_) => {
                present.insert(entry.index, entry);
            }
            Err(e) => {
                bar.suspend(|| log::warn!("episode {}: {e}; recording it again", entry.index));
                broken.insert(entry.index);
            }
        }
    }
    meta.episodes = present.values().cloned().collect();
    meta.episodes.sort_by_key(|e| e.index);
    summary.kept = (0..cfg.episodes)
        .filter(|i| present.contains_key(i))
        .count() as u64;
    bar.set_position(summary.kept);

    let scene = kit(cfg.scenario);
    let backdrop = cfg.backdrop.unwrap_or(scene.backdrop);
    let mut sim = Sim::with_kit(
        cfg.scenario,
        Kit {
            backdrop,
            view: cfg.view,
            ..scene
        },
    )?;
    let mut cam = Camera::new(&sim, cfg.res)?;
    for index in (0..cfg.episodes).filter(|i| !present.contains_key(i)) {
        let slot = DatasetSlot::of(cfg.scenario, index);
        let (mut data, mut result, mut seed) = (None, None, 0);
        for attempt in 0..MAX_ATTEMPTS {
            let spec = slot.spec(cfg.scenario, cfg.seed, attempt);
            seed = spec.seed;
            let (d, r) = record_episode(
                &mut sim,
                &mut cam,
                &spec,
                cfg.steps,
                cfg.noise,
                cfg.push_finish,
            )?;
            (data, result) = (Some(d), Some(r));
            if r.goal {
                break;
            }
            summary.retries += 1;
        }
        let (data, result) = (
            data.expect("at least one attempt"),
            result.expect("at least one attempt"),
        );
        if !result.goal {
            summary.failures += 1;
            bar.suspend(|| log::warn!("episode {index}: the expert failed {MAX_ATTEMPTS} times; kept with success=false"));
        }
        store_episode(
            &cfg.out,
            &mut meta,
            cfg.scenario,
            &slot,
            seed,
            &data,
            result.goal,
        )?;
        summary.recorded += 1;
        summary.repaired += broken.contains(&index) as u64;
        bar.inc(1);
    }
    meta.store(&cfg.out)?;
    bar.finish_and_clear();
    summary.elapsed = start.elapsed();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With noise, `executed` is the label plus the noise (the gripper never perturbed); without
    /// noise it is left out.
    #[test]
    fn a_noisy_recording_keeps_the_executed_command_beside_the_label() {
        let scenario = Scenario::Goal2Cube2Pick;
        let noise = ActionNoise::new(0.5, 0.5)
            .unwrap()
            .with_contact(0.2)
            .unwrap();
        let spec = EpisodeSpec::with_task(scenario, 11, TaskSpec { object: 1, goal: 0 });
        let steps = 60;
        let mut sim = Sim::new(scenario).unwrap();
        let mut cam = Camera::new(&sim, 16).unwrap();
        let (clean, _) = record_episode(
            &mut sim,
            &mut cam,
            &spec,
            steps,
            ActionNoise::NONE,
            PushFinish::Hold,
        )
        .unwrap();
        assert!(clean.executed.is_none());
        let (noisy, _) =
            record_episode(&mut sim, &mut cam, &spec, steps, noise, PushFinish::Hold).unwrap();
        let executed = noisy
            .executed
            .expect("a noisy recording stores what it executed");
        assert_eq!(executed.len(), steps as usize);
        let moved = executed.iter().zip(&noisy.cmd).filter(|(e, c)| e != c);
        assert!(moved.count() > 0, "the noise perturbs some steps");
        assert!(executed.iter().zip(&noisy.cmd).all(|(e, c)| e[3] == c[3]));
    }
}

//! On-policy data labelled by the expert (DAgger, Ross, Gordon & Bagnell 2011), collected
//! through the real daemon: `hil_sim collect`.
//!
//! Demonstrations show only the expert's own states (plus injected noise); a learned policy
//! fails in states it reaches by itself. Here the policy drives the arm in closed loop
//! (lockstep, through `geeco run`), and at every step the command executed is the expert's
//! with probability beta and the policy's otherwise (the beta-mixture of DAgger). Every
//! visited state is stored with the relabelling expert's command for that state
//! ([`Expert::relabel`]) as its label, in the recorder's format, so the training loader reads
//! on-policy and expert episodes together. `meta.json` says which policy and beta
//! ([`OnPolicy`]); each episode also stores the target image it was given and the command
//! that was executed.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use crate::control::Action;
use crate::dataset::{io_err, sha256_hex, DatasetError, EpisodeData, Meta, OnPolicy, EPISODE_DIR};
use crate::expert::Expert;
use crate::noise::ActionNoise;
use crate::recorder::{store_episode, DatasetSlot};
use crate::rng::{derive_seed, SplitMix64};
use crate::scenario::{kit, Scenario, View};
use crate::server::{ServedEpisode, StepView};

/// Stream of the per-episode mixture draws (apart from every other use of the episode seed).
const MIXTURE_STREAM: u64 = 0xda66e7;

/// What `hil_sim collect` asks of an evaluation run.
#[derive(Debug, Clone)]
pub struct Collect {
    /// The dataset folder (created, or resumed if it holds the same collection).
    pub out: PathBuf,
    /// Probability per step of executing the expert's command instead of the policy's.
    pub beta: f64,
    /// Training layouts to pass over first (a later iteration can visit new ones).
    pub first: u32,
    /// The policy's camera view (the frames are rendered as the daemon announces; another
    /// one is refused).
    pub view: View,
}

impl Collect {
    /// Where a `collect` run into `out` writes its eval report: `collect_report.json` for a
    /// fresh folder; a resumed one writes `collect_report.resumed-at-N.json` (N episodes
    /// already there), so that it does not overwrite the report of the episodes before it.
    pub fn report_in(out: &Path) -> PathBuf {
        match Meta::load(out) {
            Ok(meta) if !meta.episodes.is_empty() => out.join(format!(
                "collect_report.resumed-at-{}.json",
                meta.episodes.len()
            )),
            _ => out.join("collect_report.json"),
        }
    }
}

/// The episode being collected.
struct Episode {
    expert: Expert,
    data: EpisodeData,
    executed: Vec<[f32; 4]>,
    rng: SplitMix64,
    /// The relabelling expert's command for the state last shown.
    label: Action,
}

/// Records the served states of one run into an on-policy dataset.
pub struct Collector {
    out: PathBuf,
    scenario: Scenario,
    beta: f64,
    meta: Meta,
    episode: Option<Episode>,
    /// The frame size and view served, if they disagree with the folder's.
    wrong_frames: Option<(usize, View)>,
}

impl Collector {
    /// Opens `c.out` for a collection with `model` on the layouts of the dataset recorded with
    /// `seed`; resumes a folder that holds the same collection, refuses any other. `res` is
    /// the frame size the model runs at.
    pub fn open(
        c: &Collect,
        scenario: Scenario,
        seed: u64,
        steps: u32,
        res: usize,
        model: &Path,
    ) -> Result<Self, DatasetError> {
        if !(0.0..=1.0).contains(&c.beta) {
            return Err(DatasetError::Mismatch {
                dir: c.out.clone(),
                expected: "beta in [0, 1]".into(),
                found: format!("beta {}", c.beta),
            });
        }
        let bytes = std::fs::read(model).map_err(io_err(model))?;
        let mut fresh = Meta::new(scenario.name(), res, steps, seed, ActionNoise::NONE);
        fresh.view = c.view;
        fresh.on_policy = Some(OnPolicy {
            model: model.display().to_string(),
            model_sha256: sha256_hex(&bytes),
            beta: c.beta,
        });
        std::fs::create_dir_all(c.out.join(EPISODE_DIR)).map_err(io_err(&c.out))?;
        let meta = Meta::resume_or(&c.out, fresh)?;
        meta.store(&c.out)?;
        Ok(Self {
            out: c.out.clone(),
            scenario,
            beta: c.beta,
            meta,
            episode: None,
            wrong_frames: None,
        })
    }

    /// Dataset indices already collected (a resumed run skips them).
    pub fn collected(&self) -> HashSet<u64> {
        self.meta.episodes.iter().map(|e| e.index).collect()
    }

    /// A served state: starts the episode at its first step, labels the state.
    pub fn step(&mut self, v: &StepView) {
        if (v.res, v.view) != (self.meta.res, self.meta.view) {
            self.wrong_frames = Some((v.res, v.view));
            return;
        }
        if v.step == 0 {
            let mut data = EpisodeData::with_capacity(v.steps as usize, v.res);
            data.target = Some(v.target.to_vec());
            self.episode = Some(Episode {
                expert: Expert::new(&kit(self.scenario)),
                data,
                executed: Vec::with_capacity(v.steps as usize),
                rng: SplitMix64::new(derive_seed(v.spec.seed, &[MIXTURE_STREAM])),
                label: Action::NOOP,
            });
        }
        let Some(ep) = &mut self.episode else { return };
        ep.label = ep.expert.relabel(&v.truth);
        ep.data.push_step(v.rgb, v.joints, &v.truth, &ep.label);
    }

    /// The beta-mixture: the expert's label with probability beta, else the policy's command.
    /// The expert's is executed as stored (rounded to f32, as the policy's commands are), so
    /// replaying `executed` reproduces the episode exactly.
    pub fn execute(&mut self, commanded: Action) -> Action {
        let Some(ep) = &mut self.episode else {
            return commanded;
        };
        let executed = if ep.rng.next_f64() < self.beta {
            Action::from_row(ep.label.to_row())
        } else {
            commanded
        };
        ep.executed.push(executed.to_row());
        executed
    }

    /// The episode of `slot` ended: stored if it ran every step, dropped (and logged) if it
    /// was aborted.
    pub fn finish(&mut self, slot: &DatasetSlot, e: &ServedEpisode) -> Result<(), DatasetError> {
        if let Some((res, view)) = self.wrong_frames {
            return Err(DatasetError::WrongFrames {
                dir: self.out.clone(),
                expected: format!("{} px frames of the {} view", self.meta.res, self.meta.view),
                served: format!("{res} px frames of the {view} view"),
            });
        }
        let Some(ep) = self.episode.take() else {
            return Ok(());
        };
        if e.aborted || ep.data.steps != self.meta.steps as usize {
            log::warn!(
                "episode {} ran {} of {} steps (aborted); not stored",
                slot.index,
                ep.data.steps,
                self.meta.steps
            );
            return Ok(());
        }
        let mut data = ep.data;
        data.executed = Some(ep.executed);
        store_episode(
            &self.out,
            &mut self.meta,
            self.scenario,
            slot,
            e.seed,
            &data,
            e.result.goal,
        )
    }
}

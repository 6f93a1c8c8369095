//! Which episodes an evaluation serves, and which of them a shard runs.
//!
//! `--split test --seed X` re-creates the held-out episodes of the dataset `hil_sim record
//! --seed X` writes: dataset episodes are walked in index order, those whose layout group
//! falls in the split are kept, and each is drawn on its first attempt (the recorder redraws
//! an episode only when the expert fails, which it rarely does; see docs/expert_and_metrics.md,
//! Recording). Trials past the dataset's end continue the same sequence, so they are still
//! layouts no model trained on.
//! `--split any` draws layout and task at random from `(seed, trial)`.

use serde::{Deserialize, Serialize};

use crate::dataset::Split;
use crate::layout::EpisodeSpec;
use crate::recorder::DatasetSlot;
use crate::scenario::Scenario;
use crate::server::random_specs;

/// Where trials come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitChoice {
    /// The recorded dataset's training layouts.
    Train,
    /// Its validation layouts.
    Val,
    /// Its held-out test layouts (what the paper's tables report).
    Test,
    /// Random layouts and tasks drawn from the seed, unrelated to any dataset.
    Any,
}

impl SplitChoice {
    pub fn name(self) -> &'static str {
        match self {
            SplitChoice::Train => "train",
            SplitChoice::Val => "val",
            SplitChoice::Test => "test",
            SplitChoice::Any => "any",
        }
    }

    fn dataset_split(self) -> Option<Split> {
        match self {
            SplitChoice::Train => Some(Split::Train),
            SplitChoice::Val => Some(Split::Val),
            SplitChoice::Test => Some(Split::Test),
            SplitChoice::Any => None,
        }
    }
}

/// One trial: its position in the list and the episode it serves.
#[derive(Debug, Clone)]
pub struct Trial {
    pub index: u32,
    /// The dataset episode it re-creates (not for `--split any`).
    pub slot: Option<DatasetSlot>,
    pub spec: EpisodeSpec,
}

/// The first `count` trials of `split` for a dataset (or random draw) with `seed`.
pub fn select(scenario: Scenario, split: SplitChoice, seed: u64, count: u32) -> Vec<Trial> {
    match split.dataset_split() {
        None => random_specs(scenario, seed, count)
            .into_iter()
            .enumerate()
            .map(|(k, spec)| Trial {
                index: k as u32,
                slot: None,
                spec,
            })
            .collect(),
        Some(wanted) => (0..)
            .map(|index| DatasetSlot::of(scenario, index))
            .filter(|slot| slot.split == wanted)
            .take(count as usize)
            .enumerate()
            .map(|(k, slot)| Trial {
                index: k as u32,
                slot: Some(slot),
                spec: slot.spec(scenario, seed, 0),
            })
            .collect(),
    }
}

/// `trials` without those in `done` (finished by an earlier run, `eval --resume`).
pub fn without(trials: Vec<Trial>, done: &std::collections::BTreeSet<u32>) -> Vec<Trial> {
    trials
        .into_iter()
        .filter(|t| !done.contains(&t.index))
        .collect()
}

/// One of `count` parallel parts of a run (`--shard i/J`, 1-based on the command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based.
    pub index: u32,
    pub count: u32,
}

impl Shard {
    /// The trials this shard runs: every `count`-th of the list, so that shards get equal
    /// shares and the first trials (the ones filmed) run at once, one per shard.
    pub fn take(self, trials: Vec<Trial>) -> Vec<Trial> {
        trials
            .into_iter()
            .enumerate()
            .filter(|(k, _)| *k as u32 % self.count == self.index)
            .map(|(_, t)| t)
            .collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index + 1, self.count)
    }
}

/// Parses `i/J` (1 <= i <= J) for clap.
pub fn parse_shard(s: &str) -> Result<Shard, String> {
    let bad = || format!("'{s}' is not a shard i/J with 1 <= i <= J");
    let (i, j) = s.split_once('/').ok_or_else(bad)?;
    let (i, j): (u32, u32) = (i.parse().map_err(|_| bad())?, j.parse().map_err(|_| bad())?);
    if i == 0 || i > j {
        return Err(bad());
    }
    Ok(Shard {
        index: i - 1,
        count: j,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn test_trials_are_the_recorders_held_out_episodes() {
        let s = Scenario::Goal2Cube2Pick;
        let trials = select(s, SplitChoice::Test, 7, 6);
        // Four tasks per layout; groups 3 and 7 are the first test groups.
        let indices: Vec<u64> = trials.iter().map(|t| t.slot.unwrap().index).collect();
        assert_eq!(indices, [12, 13, 14, 15, 28, 29]);
        for t in &trials {
            let slot = t.slot.unwrap();
            assert_eq!(slot.split, Split::Test);
            assert_eq!(t.spec, slot.spec(s, 7, 0));
        }
        assert_eq!(trials[0].spec.seed, crate::rng::derive_seed(7, &[3, 0]));
        // One task per layout in goal1cube1.
        let one = select(Scenario::Goal1Cube1, SplitChoice::Test, 7, 2);
        assert_eq!(one[1].slot.unwrap().group, 7);
    }

    #[test]
    fn shards_partition_the_trials() {
        let trials = select(Scenario::Goal2Cube2Pick, SplitChoice::Any, 1, 7);
        let shard = |i| {
            Shard { index: i, count: 3 }
                .take(trials.clone())
                .iter()
                .map(|t| t.index)
                .collect::<Vec<_>>()
        };
        assert_eq!(
            (shard(0), shard(1), shard(2)),
            (vec![0, 3, 6], vec![1, 4], vec![2, 5])
        );
        assert_eq!(parse_shard("2/3"), Ok(Shard { index: 1, count: 3 }));
        // Resumed, a shard takes every count-th trial of those left, not of all.
        let left: Vec<Trial> = trials
            .into_iter()
            .filter(|t| [1, 4, 5].contains(&t.index))
            .collect();
        let take = |i| {
            Shard { index: i, count: 2 }
                .take(left.clone())
                .iter()
                .map(|t| t.index)
                .collect::<Vec<_>>()
        };
        assert_eq!((take(0), take(1)), (vec![1, 5], vec![4]));
        assert!(parse_shard("0/3").is_err() && parse_shard("4/3").is_err());
        assert!(parse_shard("x").is_err());
    }
}

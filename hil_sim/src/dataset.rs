//! The demonstration format of `docs/contracts.md` §1 and its verifying reader.
//!
//! A dataset is a folder with `meta.json` and one safetensors file per episode. `meta.json`
//! records each finished episode's size and SHA-256, so a truncated or corrupt file is detected
//! before anything in it is used: [`read_episode`] checks size, hash, then every tensor's dtype
//! and shape, and returns a typed [`DatasetError`] instead of data on any mismatch.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::control::Action;
use crate::expert::PushFinish;
use crate::layout::TaskSpec;
use crate::noise::ActionNoise;
use crate::scenario::{Backdrop, View};
use crate::sim::Truth;

pub const FORMAT: &str = "geeco-demos";
pub const VERSION: u32 = 1;
pub const META_FILE: &str = "meta.json";
pub const EPISODE_DIR: &str = "episodes";
/// Frames (control steps) per second of every recording: one frame per 40 ms control step
/// (`control::CONTROL_DT`).
pub const FPS: u32 = 25;
/// The seed every shipped model's recordings were made with, so the default of `record`,
/// `eval` and `collect`: a bare `eval` serves the held-out tasks the result tables report.
pub const DATASET_SEED: u64 = 7;

fn default_fps() -> u32 {
    FPS
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not valid dataset metadata: {source}")]
    Meta {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: format '{format}' version {version}, expected '{FORMAT}' version {VERSION}")]
    Format {
        path: PathBuf,
        format: String,
        version: u32,
    },
    #[error("{path}: {found} bytes, meta.json says {expected} (truncated or replaced)")]
    Size {
        path: PathBuf,
        expected: u64,
        found: u64,
    },
    #[error("{path}: SHA-256 {found}, meta.json says {expected} (corrupt)")]
    Hash {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error("{path}: not a readable safetensors file: {source}")]
    Safetensors {
        path: PathBuf,
        source: safetensors::SafeTensorError,
    },
    #[error("{path}: tensor '{name}' is {found}, expected {expected}")]
    Tensor {
        path: PathBuf,
        name: &'static str,
        expected: String,
        found: String,
    },
    #[error("{path}: {reason}")]
    Entries { path: PathBuf, reason: String },
    #[error("{path}: {what} holds {value} at step {step} (expected {expected})")]
    Value {
        path: PathBuf,
        what: &'static str,
        step: usize,
        value: String,
        expected: &'static str,
    },
    #[error("{path}: recorded for scenario '{found}', meta.json says '{expected}'")]
    Scenario {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error("{dir} holds a dataset of {found}, this run asks for {expected}: use another folder")]
    Mismatch {
        dir: PathBuf,
        expected: String,
        found: String,
    },
    /// The controller serves frames the collection was not opened for (its model's size or
    /// view differs from `collect --res/--view`); nothing of the episode is stored.
    #[error(
        "{dir} collects {expected}, but the daemon's model asks for {served}: nothing stored; \
         run again with the model's --res and --view"
    )]
    WrongFrames {
        dir: PathBuf,
        expected: String,
        served: String,
    },
}

/// `map_err` adapter for an I/O error on `path`.
pub fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Train / validation / test membership (2 : 1 : 1, balanced per task).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    /// Split of the `group`-th layout: groups cycle train, train, val, test. Each group holds
    /// every task once, so each task is split 2 : 1 : 1 as well.
    pub fn of_group(group: u64) -> Self {
        match group % 4 {
            0 | 1 => Split::Train,
            2 => Split::Val,
            _ => Split::Test,
        }
    }
}

/// One finished episode, as listed in `meta.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEntry {
    pub index: u64,
    /// Path relative to the dataset folder.
    pub file: String,
    /// Layout seed: `EpisodeSpec::with_task(scenario, seed, task)` rebuilds the episode.
    pub seed: u64,
    /// Layout group: the episodes of one group share a layout (when the expert succeeded on
    /// its first try) and a split.
    pub layout: u64,
    pub task: TaskSpec,
    pub split: Split,
    pub bytes: u64,
    pub sha256: String,
    pub success: bool,
}

/// `meta.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub format: String,
    pub version: u32,
    pub scenario: String,
    pub res: usize,
    pub steps: u32,
    /// Frames per second (absent in datasets recorded before it was written: they were
    /// recorded at the same 25 Hz).
    #[serde(default = "default_fps")]
    pub fps: u32,
    pub seed: u64,
    /// Execution noise of the expert (absent in datasets recorded before it existed: none).
    #[serde(default)]
    pub noise: ActionNoise,
    /// Set when the states come from a learned policy in closed loop (DAgger collection,
    /// `hil_sim collect`) rather than from the expert; absent for expert demonstrations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on_policy: Option<OnPolicy>,
    /// What was behind the table when it differs from the scenario's own (a randomised
    /// recording); absent otherwise, as in every dataset recorded before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backdrop: Option<Backdrop>,
    /// How the pushing expert ended its episodes; absent when it held still (`hold`), as in
    /// every dataset recorded before the choice existed.
    #[serde(default, skip_serializing_if = "is_hold")]
    pub push_finish: PushFinish,
    /// The camera view of the frames; absent for the paper's, as in every dataset recorded
    /// before the choice existed.
    #[serde(default, skip_serializing_if = "is_paper")]
    pub view: View,
    pub episodes: Vec<EpisodeEntry>,
}

/// How an on-policy dataset was collected. The labels are still the expert's: the relabelling
/// expert's command for every visited state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnPolicy {
    /// The policy's model file, as given.
    pub model: String,
    /// SHA-256 of the model file: which policy visited the states.
    pub model_sha256: String,
    /// Probability per step that the expert's command was executed instead of the policy's.
    pub beta: f64,
}

fn is_hold(finish: &PushFinish) -> bool {
    *finish == PushFinish::Hold
}

fn is_paper(view: &View) -> bool {
    *view == View::Paper
}

impl Meta {
    pub fn new(scenario: &str, res: usize, steps: u32, seed: u64, noise: ActionNoise) -> Self {
        Self {
            format: FORMAT.into(),
            version: VERSION,
            scenario: scenario.into(),
            res,
            steps,
            fps: FPS,
            seed,
            noise,
            on_policy: None,
            backdrop: None,
            push_finish: PushFinish::Hold,
            view: View::Paper,
            episodes: Vec::new(),
        }
    }

    /// "scenario S, R px, T steps, seed X, noise N[, source][, backdrop][, push finish F][, view V]":
    /// what must match to resume into a folder.
    pub fn identity(&self) -> String {
        let source = match &self.on_policy {
            None => String::new(),
            Some(p) => format!(", on-policy model {} beta {}", p.model_sha256, p.beta),
        };
        let backdrop = match self.backdrop {
            None => String::new(),
            Some(b) => format!(", backdrop {}", b.name()),
        };
        let finish = match self.push_finish {
            PushFinish::Hold => "",
            PushFinish::RedoLegs => ", push finish redo-legs",
        };
        let view = match self.view {
            View::Paper => String::new(),
            v => format!(", view {v}"),
        };
        format!(
            "scenario {}, {} px, {} steps, seed {}, noise sigma {} rate {} contact sigma {}{source}{backdrop}{finish}{view}",
            self.scenario,
            self.res,
            self.steps,
            self.seed,
            self.noise.sigma,
            self.noise.rate,
            self.noise.contact_sigma
        )
    }

    /// Reads and checks `DIR/meta.json`.
    pub fn load(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let meta: Meta = serde_json::from_str(&text).map_err(|source| DatasetError::Meta {
            path: path.clone(),
            source,
        })?;
        if meta.format != FORMAT || meta.version != VERSION {
            return Err(DatasetError::Format {
                path,
                format: meta.format,
                version: meta.version,
            });
        }
        meta.check_entries(&path)?;
        Ok(meta)
    }

    /// Each episode listed once, at the one file name its index has (which also keeps every
    /// file inside the folder: no entry can point at another episode's file or at `..`).
    fn check_entries(&self, path: &Path) -> Result<(), DatasetError> {
        let mut seen = std::collections::HashSet::new();
        for e in &self.episodes {
            let reason = if !seen.insert(e.index) {
                format!("episode {} is listed twice", e.index)
            } else if e.file != episode_file(e.index) {
                format!(
                    "episode {} names the file '{}', expected '{}'",
                    e.index,
                    e.file,
                    episode_file(e.index)
                )
            } else {
                continue;
            };
            return Err(DatasetError::Entries {
                path: path.to_path_buf(),
                reason,
            });
        }
        Ok(())
    }

    /// The metadata in `dir` if it describes the same dataset as `fresh` (a resume), `fresh` if
    /// `dir` has none yet or an index without episodes (a run refused before its first one
    /// leaves nothing to keep); any other dataset there is refused, naming both.
    pub fn resume_or(dir: &Path, fresh: Meta) -> Result<Meta, DatasetError> {
        if !dir.join(META_FILE).exists() {
            return Ok(fresh);
        }
        let found = Meta::load(dir)?;
        if found.episodes.is_empty() {
            return Ok(fresh);
        }
        if found.identity() != fresh.identity() {
            return Err(DatasetError::Mismatch {
                dir: dir.to_path_buf(),
                expected: fresh.identity(),
                found: found.identity(),
            });
        }
        Ok(found)
    }

    /// Writes `DIR/meta.json` atomically (temporary file, then rename), so an interrupted run
    /// never leaves a half-written index behind.
    pub fn store(&self, dir: &Path) -> Result<(), DatasetError> {
        let path = dir.join(META_FILE);
        let tmp = dir.join(format!("{META_FILE}.tmp"));
        let text = serde_json::to_string_pretty(self).expect("metadata always serialises");
        std::fs::write(&tmp, text).map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io_err(&path))
    }
}

/// Relative file name of episode `index`.
pub fn episode_file(index: u64) -> String {
    format!("{EPISODE_DIR}/ep_{index:06}.safetensors")
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The tensors of one episode, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    pub steps: usize,
    pub res: usize,
    /// [T, R, R, 3], row 0 = top.
    pub rgb: Vec<u8>,
    pub joints: Vec<[f32; 7]>,
    pub cmd: Vec<[f32; 4]>,
    pub grip_class: Vec<i64>,
    pub ee: Vec<[f32; 3]>,
    pub obj: Vec<[f32; 3]>,
    pub goal: Vec<[f32; 3]>,
    pub finger: Vec<[f32; 2]>,
    /// On-policy episodes only: the target image the controller was given ([R, R, 3]); an
    /// expert demonstration's target image is its last frame.
    pub target: Option<Vec<u8>>,
    /// The command actually executed at each step, beside the label in `cmd`: on-policy
    /// episodes (the policy's or, with probability beta, the expert's) and expert recordings
    /// with execution noise (the noise-perturbed command); absent where the label was
    /// executed as it is.
    pub executed: Option<Vec<[f32; 4]>>,
}

impl EpisodeData {
    pub fn with_capacity(steps: usize, res: usize) -> Self {
        Self {
            steps: 0,
            res,
            rgb: Vec::with_capacity(steps * res * res * 3),
            joints: Vec::with_capacity(steps),
            cmd: Vec::with_capacity(steps),
            grip_class: Vec::with_capacity(steps),
            ee: Vec::with_capacity(steps),
            obj: Vec::with_capacity(steps),
            goal: Vec::with_capacity(steps),
            finger: Vec::with_capacity(steps),
            target: None,
            executed: None,
        }
    }

    /// Appends one step: the frame and joints the controller saw, the ground truth at that
    /// moment, and the step's label (the expert's command for that state).
    pub fn push_step(&mut self, rgb: &[u8], joints: [f32; 7], truth: &Truth, label: &Action) {
        self.rgb.extend_from_slice(rgb);
        self.joints.push(joints);
        let row = label.to_row();
        self.cmd.push(row);
        self.grip_class.push(row[3] as i64 + 1);
        self.ee.push(truth.ee.map(|v| v as f32));
        self.obj.push(truth.obj.map(|v| v as f32));
        self.goal.push(truth.goal.map(|v| v as f32));
        self.finger.push(truth.finger.map(|v| v as f32));
        self.steps += 1;
    }

    /// The safetensors encoding, with `metadata` in the file header.
    pub fn to_safetensors(&self, metadata: HashMap<String, String>) -> Vec<u8> {
        use safetensors::tensor::TensorView;
        let (t, r) = (self.steps, self.res);
        let f32s =
            |rows: &[f32]| -> Vec<u8> { rows.iter().flat_map(|v| v.to_le_bytes()).collect() };
        let joints = f32s(self.joints.as_flattened());
        let cmd = f32s(self.cmd.as_flattened());
        let ee = f32s(self.ee.as_flattened());
        let obj = f32s(self.obj.as_flattened());
        let goal = f32s(self.goal.as_flattened());
        let finger = f32s(self.finger.as_flattened());
        let executed = self.executed.as_ref().map(|e| f32s(e.as_flattened()));
        let grip: Vec<u8> = self
            .grip_class
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> TensorView<'_> {
            TensorView::new(dtype, shape, data).expect("shapes match the buffers by construction")
        }
        let mut tensors = vec![
            ("rgb", view(Dtype::U8, vec![t, r, r, 3], &self.rgb)),
            ("joints", view(Dtype::F32, vec![t, 7], &joints)),
            ("cmd", view(Dtype::F32, vec![t, 4], &cmd)),
            ("grip_class", view(Dtype::I64, vec![t], &grip)),
            ("ee", view(Dtype::F32, vec![t, 3], &ee)),
            ("obj", view(Dtype::F32, vec![t, 3], &obj)),
            ("goal", view(Dtype::F32, vec![t, 3], &goal)),
            ("finger", view(Dtype::F32, vec![t, 2], &finger)),
        ];
        if let Some(target) = &self.target {
            tensors.push(("target", view(Dtype::U8, vec![r, r, 3], target)));
        }
        if let Some(executed) = &executed {
            tensors.push(("executed", view(Dtype::F32, vec![t, 4], executed)));
        }
        safetensors::serialize(tensors, Some(metadata)).expect("valid tensors always serialise")
    }
}

fn tensor<'a>(
    st: &SafeTensors<'a>,
    path: &Path,
    name: &'static str,
    dtype: Dtype,
    shape: &[usize],
) -> Result<&'a [u8], DatasetError> {
    let bad = |found: String| DatasetError::Tensor {
        path: path.to_path_buf(),
        name,
        expected: format!("{dtype:?} {shape:?}"),
        found,
    };
    let view = st.tensor(name).map_err(|_| bad("missing".into()))?;
    if view.dtype() != dtype || view.shape() != shape {
        return Err(bad(format!("{:?} {:?}", view.dtype(), view.shape())));
    }
    Ok(view.data())
}

/// A tensor only some episodes have: `None` if absent, checked like [`tensor`] if present.
fn optional<'a>(
    st: &SafeTensors<'a>,
    path: &Path,
    name: &'static str,
    dtype: Dtype,
    shape: &[usize],
) -> Result<Option<&'a [u8]>, DatasetError> {
    if st.names().contains(&name) {
        tensor(st, path, name, dtype, shape).map(Some)
    } else {
        Ok(None)
    }
}

fn rows<const N: usize>(bytes: &[u8]) -> Vec<[f32; N]> {
    bytes
        .chunks_exact(4 * N)
        .map(|row| {
            std::array::from_fn(|i| {
                f32::from_le_bytes(row[4 * i..4 * i + 4].try_into().expect("4 bytes"))
            })
        })
        .collect()
}

/// Checks an episode file's size and hash against its entry; returns its bytes.
pub fn verified_bytes(dir: &Path, entry: &EpisodeEntry) -> Result<Vec<u8>, DatasetError> {
    let path = dir.join(&entry.file);
    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
    if bytes.len() as u64 != entry.bytes {
        return Err(DatasetError::Size {
            path,
            expected: entry.bytes,
            found: bytes.len() as u64,
        });
    }
    let found = sha256_hex(&bytes);
    if found != entry.sha256 {
        return Err(DatasetError::Hash {
            path,
            expected: entry.sha256.clone(),
            found,
        });
    }
    Ok(bytes)
}

/// Reads one episode after verifying it completely.
pub fn read_episode(
    dir: &Path,
    meta: &Meta,
    entry: &EpisodeEntry,
) -> Result<EpisodeData, DatasetError> {
    let path = dir.join(&entry.file);
    let bytes = verified_bytes(dir, entry)?;
    let st = SafeTensors::deserialize(&bytes).map_err(|source| DatasetError::Safetensors {
        path: path.clone(),
        source,
    })?;
    check_header_scenario(&bytes, &path, &meta.scenario)?;
    let (t, r) = (meta.steps as usize, meta.res);
    let rgb = tensor(&st, &path, "rgb", Dtype::U8, &[t, r, r, 3])?.to_vec();
    let grip_class = tensor(&st, &path, "grip_class", Dtype::I64, &[t])?
        .chunks_exact(8)
        .map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes")))
        .collect();
    let data = EpisodeData {
        steps: t,
        res: r,
        rgb,
        joints: rows(tensor(&st, &path, "joints", Dtype::F32, &[t, 7])?),
        cmd: rows(tensor(&st, &path, "cmd", Dtype::F32, &[t, 4])?),
        grip_class,
        ee: rows(tensor(&st, &path, "ee", Dtype::F32, &[t, 3])?),
        obj: rows(tensor(&st, &path, "obj", Dtype::F32, &[t, 3])?),
        goal: rows(tensor(&st, &path, "goal", Dtype::F32, &[t, 3])?),
        finger: rows(tensor(&st, &path, "finger", Dtype::F32, &[t, 2])?),
        target: optional(&st, &path, "target", Dtype::U8, &[r, r, 3])?.map(<[u8]>::to_vec),
        executed: optional(&st, &path, "executed", Dtype::F32, &[t, 4])?.map(rows),
    };
    check_values(&data, &path)?;
    Ok(data)
}

/// The values a reader must refuse, the same rules as the Python loader's: every float
/// finite, every gripper class 0, 1 or 2.
fn check_values(d: &EpisodeData, path: &Path) -> Result<(), DatasetError> {
    let bad = |what, step, value: String, expected| DatasetError::Value {
        path: path.to_path_buf(),
        what,
        step,
        value,
        expected,
    };
    let rows: [(&'static str, Vec<&[f32]>); 6] = [
        ("joints", d.joints.iter().map(|r| &r[..]).collect()),
        ("cmd", d.cmd.iter().map(|r| &r[..]).collect()),
        ("ee", d.ee.iter().map(|r| &r[..]).collect()),
        ("obj", d.obj.iter().map(|r| &r[..]).collect()),
        ("goal", d.goal.iter().map(|r| &r[..]).collect()),
        ("finger", d.finger.iter().map(|r| &r[..]).collect()),
    ];
    for (what, rows) in rows {
        if let Some((step, row)) = rows
            .iter()
            .enumerate()
            .find(|(_, r)| r.iter().any(|v| !v.is_finite()))
        {
            return Err(bad(what, step, format!("{row:?}"), "finite values"));
        }
    }
    if let Some((step, g)) = d
        .grip_class
        .iter()
        .enumerate()
        .find(|(_, g)| !(0..=2).contains(*g))
    {
        return Err(bad("grip_class", step, g.to_string(), "0, 1 or 2"));
    }
    Ok(())
}

/// The scenario the file's header names, against meta.json's. The header is one key,
/// `geeco_episode` (a JSON object), or in older recordings a plain `scenario` key.
fn check_header_scenario(bytes: &[u8], path: &Path, expected: &str) -> Result<(), DatasetError> {
    let Ok((_, header)) = SafeTensors::read_metadata(bytes) else {
        return Ok(()); // a broken header fails the tensor checks with its own reason
    };
    let Some(map) = header.metadata() else {
        return Ok(());
    };
    let found = match map.get("geeco_episode") {
        Some(json) => serde_json::from_str::<serde_json::Value>(json)
            .ok()
            .and_then(|v| v["scenario"].as_str().map(str::to_owned)),
        None => map.get("scenario").cloned(),
    };
    match found {
        Some(found) if found != expected => Err(DatasetError::Scenario {
            path: path.to_path_buf(),
            expected: expected.into(),
            found,
        }),
        _ => Ok(()),
    }
}

/// Outcome of verifying a whole dataset.
#[derive(Debug)]
pub struct Verification {
    pub meta: Meta,
    /// Indices of episodes that read back completely.
    pub good: Vec<u64>,
    /// Episodes that failed, with the reason; never read.
    pub bad: Vec<(u64, DatasetError)>,
}

/// Reads every episode of `dir` and sorts them into good and bad.
pub fn verify(dir: &Path) -> Result<Verification, DatasetError> {
    let meta = Meta::load(dir)?;
    let mut good = Vec::new();
    let mut bad = Vec::new();
    for entry in &meta.episodes {
        match read_episode(dir, &meta, entry) {
            Ok(_) => good.push(entry.index),
            Err(e) => bad.push((entry.index, e)),
        }
    }
    Ok(Verification { meta, good, bad })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fps_is_the_control_rate_and_an_old_meta_json_without_it_reads_as_25() {
        assert_eq!((1.0 / crate::control::CONTROL_DT).round() as u32, FPS);
        let fresh = Meta::new("goal2cube2-pick", 64, 100, 7, ActionNoise::NONE);
        assert_eq!(fresh.fps, 25);
        let text = serde_json::to_string(&fresh).unwrap();
        assert!(text.contains(r#""fps":25"#), "{text}");
        let old = r#"{"format": "geeco-demos", "version": 1, "scenario": "goal2cube2-pick",
            "res": 64, "steps": 100, "seed": 7, "episodes": []}"#;
        let parsed: Meta = serde_json::from_str(old).unwrap();
        assert_eq!(parsed, fresh);
    }

    /// A folder whose index lists no episode (a run refused before its first one) takes the
    /// next run's request; one with an episode refuses any other request.
    #[test]
    fn an_index_without_episodes_takes_the_next_request_and_one_with_an_episode_does_not() {
        let dir = std::env::temp_dir().join(format!("hil_sim_resume_or_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let request = |view| Meta {
            view,
            ..Meta::new("goal2cube2-push", 64, 100, 7, ActionNoise::NONE)
        };
        request(View::Workspace).store(&dir).unwrap();
        let taken = Meta::resume_or(&dir, request(View::Paper)).unwrap();
        assert_eq!(taken.view, View::Paper);

        let mut one = taken;
        one.episodes.push(EpisodeEntry {
            index: 0,
            file: episode_file(0),
            seed: 1,
            layout: 0,
            task: TaskSpec { object: 0, goal: 0 },
            split: Split::Train,
            bytes: 0,
            sha256: String::new(),
            success: true,
        });
        one.store(&dir).unwrap();
        let refused = Meta::resume_or(&dir, request(View::Workspace)).unwrap_err();
        assert!(
            matches!(refused, DatasetError::Mismatch { .. }),
            "{refused}"
        );
        assert_eq!(Meta::resume_or(&dir, request(View::Paper)).unwrap(), one);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

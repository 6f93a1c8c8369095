//! Property-based tests (proptest) of the dataset reader: whatever bytes an episode file or
//! `meta.json` holds, reading returns data or a typed error and never panics. The CI run uses
//! proptest's default of 256 cases per property; a longer run:
//! `PROPTEST_CASES=100000 cargo test --release -p hil_sim --test properties`.

use std::path::PathBuf;

use proptest::prelude::*;

use hil_sim::dataset::{read_episode, sha256_hex, EpisodeData, EpisodeEntry, Meta, Split};
use hil_sim::layout::TaskSpec;
use hil_sim::noise::ActionNoise;

fn folder(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hil_sim-prop-{name}-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("episodes")).unwrap();
    dir
}

fn meta_for(bytes: &[u8]) -> Meta {
    let mut meta = Meta::new("goal2cube2-pick", 4, 3, 0, ActionNoise::NONE);
    meta.episodes.push(EpisodeEntry {
        index: 0,
        file: "episodes/ep_000000.safetensors".into(),
        seed: 0,
        layout: 0,
        task: TaskSpec { object: 0, goal: 0 },
        split: Split::Train,
        bytes: bytes.len() as u64,
        sha256: sha256_hex(bytes),
        success: true,
    });
    meta
}

/// A valid 3-step, 4 px episode whose float values come from `values`.
fn episode(values: &[f32]) -> Vec<u8> {
    let mut d = EpisodeData::with_capacity(3, 4);
    let v = |i: usize| values[i % values.len()];
    for t in 0..3 {
        d.rgb.extend_from_slice(&[7; 4 * 4 * 3]);
        d.joints.push(std::array::from_fn(|i| v(t * 7 + i)));
        d.cmd.push([v(t), v(t + 1), v(t + 2), 0.0]);
        d.grip_class.push(1);
        d.ee.push([v(t + 3); 3]);
        d.obj.push([v(t + 4); 3]);
        d.goal.push([v(t + 5); 3]);
        d.finger.push([v(t + 6); 2]);
        d.steps += 1;
    }
    d.to_safetensors(Default::default())
}

proptest! {
    /// Random bytes that pass the size and hash check (the entry matches them) still never
    /// reach the caller as data, and never panic the reader.
    #[test]
    fn random_episode_bytes_are_refused_not_read(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        let dir = folder("bytes");
        std::fs::write(dir.join("episodes/ep_000000.safetensors"), &bytes).unwrap();
        let meta = meta_for(&bytes);
        prop_assert!(read_episode(&dir, &meta, &meta.episodes[0]).is_err());
    }

    /// A well-formed episode is read exactly when every float in it is finite.
    #[test]
    fn an_episode_reads_exactly_when_its_values_are_finite(
        values in prop::collection::vec(prop_oneof![8 => -10.0f32..10.0, 1 => Just(f32::NAN), 1 => Just(f32::INFINITY)], 1..40)
    ) {
        let dir = folder("values");
        let bytes = episode(&values);
        std::fs::write(dir.join("episodes/ep_000000.safetensors"), &bytes).unwrap();
        let meta = meta_for(&bytes);
        let read = read_episode(&dir, &meta, &meta.episodes[0]);
        // Only the first 9 + 7 values are used by `episode` (3 steps); check those.
        let used: Vec<f32> = (0..3).flat_map(|t| (0..7).map(move |i| t * 7 + i).chain(t..t + 7)).map(|i| values[i % values.len()]).collect();
        prop_assert_eq!(read.is_ok(), used.iter().all(|v| v.is_finite()), "{:?}", read.err());
    }

    /// Any text as meta.json: loading never panics; an error names the file.
    #[test]
    fn any_meta_json_is_loaded_or_refused_by_name(text in "\\PC{0,400}") {
        let dir = folder("meta");
        std::fs::write(dir.join("meta.json"), &text).unwrap();
        if let Err(e) = Meta::load(&dir) {
            prop_assert!(e.to_string().contains("meta.json"), "{}", e);
        }
    }
}

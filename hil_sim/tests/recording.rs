//! Recording, verifying, resuming; corrupt and truncated files are rejected, never read.

use std::path::{Path, PathBuf};

use hil_sim::dataset::{read_episode, verify, DatasetError, Meta, Split};
use hil_sim::recorder::{record, RecordConfig};
use hil_sim::scenario::{Backdrop, Scenario, View};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hil_sim_test_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn config(out: &Path, episodes: u64) -> RecordConfig {
    RecordConfig {
        scenario: Scenario::Goal2Cube2Pick,
        episodes,
        res: 16,
        steps: 100,
        seed: 7,
        noise: hil_sim::noise::ActionNoise::NONE,
        backdrop: None,
        push_finish: hil_sim::expert::PushFinish::Hold,
        view: View::Paper,
        out: out.to_path_buf(),
        progress: false,
    }
}

#[test]
fn record_verify_resume_and_reject_corruption() {
    let dir = temp_dir("rec");
    let s = record(&config(&dir, 8)).unwrap();
    assert_eq!((s.recorded, s.kept), (8, 0));

    let meta = Meta::load(&dir).unwrap();
    assert_eq!(meta.episodes.len(), 8);
    assert_eq!(
        (meta.scenario.as_str(), meta.res, meta.steps, meta.seed),
        ("goal2cube2-pick", 16, 100, 7)
    );
    // Two layout groups of four tasks: train, train.
    assert!(meta
        .episodes
        .iter()
        .all(|e| e.split == Split::Train && e.success));
    let tasks: std::collections::HashSet<_> = meta.episodes[..4].iter().map(|e| e.task).collect();
    assert_eq!(tasks.len(), 4, "each group holds every task once");

    let e0 = read_episode(&dir, &meta, &meta.episodes[0]).unwrap();
    assert_eq!(e0.rgb.len(), 100 * 16 * 16 * 3);
    assert_eq!(e0.joints.len(), 100);
    for (cmd, class) in e0.cmd.iter().zip(&e0.grip_class) {
        assert_eq!(*class, cmd[3] as i64 + 1);
        assert!(cmd[3] == -1.0 || cmd[3] == 0.0 || cmd[3] == 1.0);
    }
    assert!(
        e0.cmd
            .iter()
            .any(|c| c[0].abs() > 1.0 || c[1].abs() > 1.0 || c[2].abs() > 1.0),
        "commands are stored before clipping"
    );
    assert!(
        e0.grip_class.contains(&0) && e0.grip_class.contains(&2),
        "the expert opens and closes"
    );
    // The recorded episode replays bit for bit.
    let again = hil_sim::recorder::record_episode(
        &mut hil_sim::sim::Sim::new(Scenario::Goal2Cube2Pick).unwrap(),
        &mut {
            let sim = hil_sim::sim::Sim::new(Scenario::Goal2Cube2Pick).unwrap();
            hil_sim::camera::Camera::new(&sim, 16).unwrap()
        },
        &hil_sim::layout::EpisodeSpec::with_task(
            Scenario::Goal2Cube2Pick,
            meta.episodes[0].seed,
            meta.episodes[0].task,
        ),
        100,
        hil_sim::noise::ActionNoise::NONE,
        hil_sim::expert::PushFinish::Hold,
    )
    .unwrap()
    .0;
    assert_eq!(again, e0);

    // Resume: nothing to do.
    let s = record(&config(&dir, 8)).unwrap();
    assert_eq!((s.recorded, s.kept), (0, 8));

    // Flip one byte of episode 2 and truncate episode 5.
    let p2 = dir.join(&meta.episodes[2].file);
    let mut bytes = std::fs::read(&p2).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&p2, bytes).unwrap();
    let p5 = dir.join(&meta.episodes[5].file);
    let bytes = std::fs::read(&p5).unwrap();
    std::fs::write(&p5, &bytes[..bytes.len() - 100]).unwrap();

    assert!(matches!(
        read_episode(&dir, &meta, &meta.episodes[2]),
        Err(DatasetError::Hash { .. })
    ));
    assert!(matches!(
        read_episode(&dir, &meta, &meta.episodes[5]),
        Err(DatasetError::Size { .. })
    ));
    let v = verify(&dir).unwrap();
    assert_eq!(v.good.len(), 6);
    let bad: Vec<u64> = v.bad.iter().map(|(i, _)| *i).collect();
    assert_eq!(bad, vec![2, 5]);

    // Resume repairs exactly those two, and extends the dataset.
    let s = record(&config(&dir, 12)).unwrap();
    assert_eq!((s.recorded, s.kept, s.repaired), (6, 6, 2));
    let v = verify(&dir).unwrap();
    assert!(v.bad.is_empty());
    assert_eq!(v.good.len(), 12);
    let meta = Meta::load(&dir).unwrap();
    assert_eq!(meta.episodes[8].split, Split::Val);

    // A different request into the same folder is refused.
    let mut other = config(&dir, 12);
    other.res = 64;
    assert!(record(&other).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_file_that_is_not_safetensors_is_rejected() {
    let dir = temp_dir("garbage");
    record(&config(&dir, 1)).unwrap();
    let mut meta = Meta::load(&dir).unwrap();
    // Replace the file with garbage and make meta.json agree with it: size and hash pass, the
    // content check must still refuse it.
    let garbage = vec![0xffu8; 64];
    let path = dir.join(&meta.episodes[0].file);
    std::fs::write(&path, &garbage).unwrap();
    meta.episodes[0].bytes = 64;
    meta.episodes[0].sha256 = hil_sim::dataset::sha256_hex(&garbage);
    meta.store(&dir).unwrap();
    assert!(matches!(
        read_episode(&dir, &meta, &meta.episodes[0]),
        Err(DatasetError::Safetensors { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn noisy_recordings_say_so_and_refuse_to_resume_without_noise() {
    let dir = temp_dir("noise");
    let noise = hil_sim::noise::ActionNoise::new(0.5, 0.3).unwrap();
    record(&RecordConfig {
        noise,
        ..config(&dir, 2)
    })
    .unwrap();
    assert_eq!(Meta::load(&dir).unwrap().noise, noise);
    let err = record(&config(&dir, 3)).unwrap_err().to_string();
    assert!(err.contains("noise sigma 0.5 rate 0.3"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// How the pushing expert finished is part of a dataset's identity: stored in meta.json, and a
/// resume with the other choice is refused (its new episodes would mix two experts).
#[test]
fn the_push_finish_is_stored_and_must_match_to_resume() {
    use hil_sim::expert::PushFinish;
    let dir = temp_dir("finish");
    record(&RecordConfig {
        scenario: Scenario::Goal2Cube2Push,
        push_finish: PushFinish::RedoLegs,
        ..config(&dir, 1)
    })
    .unwrap();
    assert_eq!(Meta::load(&dir).unwrap().push_finish, PushFinish::RedoLegs);
    let err = record(&RecordConfig {
        scenario: Scenario::Goal2Cube2Push,
        ..config(&dir, 2)
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("push finish redo-legs"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
    // Pick-and-place has no push to finish: refused before anything is written.
    let pick = temp_dir("finish-pick");
    let err = record(&RecordConfig {
        push_finish: PushFinish::RedoLegs,
        ..config(&pick, 1)
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("pushing scenarios only"), "{err}");
    assert!(!pick.join("meta.json").exists());
    let _ = std::fs::remove_dir_all(&pick);
}

/// The workspace view keeps the scenario's layouts, tasks and labels: only the picture changes,
/// meta.json says so, and a resume must name it.
#[test]
fn the_workspace_view_changes_the_frames_not_the_labels_and_must_match_to_resume() {
    let (paper, close) = (temp_dir("view-paper"), temp_dir("view-workspace"));
    let with = |dir: &Path, view| RecordConfig {
        res: 64,
        steps: 20,
        view,
        ..config(dir, 1)
    };
    record(&with(&paper, View::Paper)).unwrap();
    record(&with(&close, View::Workspace)).unwrap();
    let (mp, mw) = (Meta::load(&paper).unwrap(), Meta::load(&close).unwrap());
    assert_eq!((mp.view, mw.view), (View::Paper, View::Workspace));
    let text = std::fs::read_to_string(close.join("meta.json")).unwrap();
    assert!(text.contains("\"view\": \"workspace\""), "{text}");
    let (a, b) = (
        read_episode(&paper, &mp, &mp.episodes[0]).unwrap(),
        read_episode(&close, &mw, &mw.episodes[0]).unwrap(),
    );
    assert_eq!(a.cmd, b.cmd, "the same expert commands");
    assert_eq!(a.obj, b.obj, "the same physics");
    assert_ne!(a.rgb, b.rgb, "another picture");
    let err = record(&with(&close, View::Paper)).unwrap_err().to_string();
    assert!(err.contains("view workspace"), "{err}");
    for dir in [paper, close] {
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// A randomised backdrop keeps the scenario's layouts, tasks and labels; only the picture
/// changes, the stripes differ from episode to episode, and a resume must name it.
#[test]
fn a_randomised_backdrop_changes_the_frames_not_the_labels_and_must_match_to_resume() {
    let (plain, striped) = (temp_dir("plain"), temp_dir("striped"));
    let res = 64;
    let with = |dir: &Path, backdrop| RecordConfig {
        res,
        steps: 30,
        backdrop,
        push_finish: hil_sim::expert::PushFinish::Hold,
        ..config(dir, 2)
    };
    record(&with(&plain, None)).unwrap();
    record(&with(&striped, Some(Backdrop::RandomStripes))).unwrap();
    let (mp, ms) = (Meta::load(&plain).unwrap(), Meta::load(&striped).unwrap());
    assert_eq!(
        (mp.backdrop, ms.backdrop),
        (None, Some(Backdrop::RandomStripes))
    );
    let eps = |dir: &Path, meta: &Meta| -> Vec<_> {
        meta.episodes
            .iter()
            .map(|e| read_episode(dir, meta, e).unwrap())
            .collect()
    };
    let (p, s) = (eps(&plain, &mp), eps(&striped, &ms));
    for (a, b) in p.iter().zip(&s) {
        assert_eq!(a.cmd, b.cmd, "the same expert commands");
        assert_eq!(a.obj, b.obj, "the same physics");
        assert_ne!(a.rgb, b.rgb, "another picture");
    }
    // The top rows show the back wall: the same paper in both plain episodes, other stripes
    // in the two striped ones.
    let top = |e: &hil_sim::dataset::EpisodeData| e.rgb[..3 * res * 4].to_vec();
    assert_eq!(top(&p[0]), top(&p[1]));
    assert_ne!(top(&s[0]), top(&s[1]));

    let err = record(&with(&striped, None)).unwrap_err().to_string();
    assert!(err.contains("backdrop random-stripes"), "{err}");
    for dir in [plain, striped] {
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// A drifting backdrop starts as the still one and moves during the episode, so its target
/// image (the last frame) shows another wall than its first frame; the physics are the same.
#[test]
fn a_drifting_backdrop_starts_as_the_still_one_and_moves_before_the_target_image() {
    let (still, drifting) = (temp_dir("still"), temp_dir("drifting"));
    let (res, steps) = (64, 30);
    let with = |dir: &Path, backdrop| RecordConfig {
        res,
        steps,
        backdrop: Some(backdrop),
        push_finish: hil_sim::expert::PushFinish::Hold,
        ..config(dir, 1)
    };
    record(&with(&still, Backdrop::RandomStripes)).unwrap();
    record(&with(&drifting, Backdrop::DriftingStripes)).unwrap();
    let first_episode = |dir: &Path| {
        let meta = Meta::load(dir).unwrap();
        (
            meta.backdrop,
            read_episode(dir, &meta, &meta.episodes[0]).unwrap(),
        )
    };
    let ((sb, s), (db, d)) = (first_episode(&still), first_episode(&drifting));
    assert_eq!(
        (sb, db),
        (
            Some(Backdrop::RandomStripes),
            Some(Backdrop::DriftingStripes)
        )
    );
    assert_eq!(s.cmd, d.cmd, "the same expert commands");
    assert_eq!(s.obj, d.obj, "the same physics");
    let frame_len = res * res * 3;
    assert_eq!(d.rgb.len(), steps as usize * frame_len);
    // The same arm in both at every step, so any difference is the wall; its top rows show
    // nothing else.
    let frame = |e: &hil_sim::dataset::EpisodeData, t: usize| {
        e.rgb[t * frame_len..(t + 1) * frame_len].to_vec()
    };
    let top = |e: &hil_sim::dataset::EpisodeData, t: usize| frame(e, t)[..3 * res * 4].to_vec();
    assert_eq!(frame(&s, 0), frame(&d, 0), "key 0 is the still backdrop");
    for t in [1, 11, steps as usize - 1] {
        assert_ne!(top(&s, t), top(&d, t), "drifted away by step {t}");
    }

    let err = record(&with(&drifting, Backdrop::RandomStripes))
        .unwrap_err()
        .to_string();
    assert!(err.contains("backdrop drifting-stripes"), "{err}");
    for dir in [still, drifting] {
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn contact_noise_is_part_of_what_a_resume_must_match_and_old_files_read_as_none() {
    let transit = hil_sim::noise::ActionNoise::new(0.5, 0.3).unwrap();
    let contact = transit.with_contact(0.15).unwrap();
    let meta = |noise| Meta::new("goal2cube2-push", 64, 100, 7, noise);
    assert_ne!(meta(transit).identity(), meta(contact).identity());
    assert!(meta(contact).identity().contains("contact sigma 0.15"));
    // a meta.json written before contact noise existed has no contact_sigma: none
    let old = r#"{"sigma": 0.5, "rate": 0.3}"#;
    let parsed: hil_sim::noise::ActionNoise = serde_json::from_str(old).unwrap();
    assert_eq!(parsed, transit);
}

/// The same seed gives the same bytes: every episode file's SHA-256, and so `meta.json` and
/// the dataset id the trainer derives from it. (Before, the file header's metadata came out
/// in hash order, different on each run.)
#[test]
fn recordings_are_byte_reproducible() {
    let (a, b) = (temp_dir("repro_a"), temp_dir("repro_b"));
    record(&config(&a, 3)).unwrap();
    record(&config(&b, 3)).unwrap();
    let hashes = |dir: &Path| -> Vec<String> {
        Meta::load(dir)
            .unwrap()
            .episodes
            .iter()
            .map(|e| e.sha256.clone())
            .collect()
    };
    assert_eq!(hashes(&a), hashes(&b));
    assert_eq!(
        std::fs::read(a.join("meta.json")).unwrap(),
        std::fs::read(b.join("meta.json")).unwrap()
    );
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

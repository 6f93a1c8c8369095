//! Property-based tests (proptest) of the daemon's input checks: message validation and config
//! parsing. The CI run uses proptest's default of 256 cases per property; a longer run:
//! `PROPTEST_CASES=100000 cargo test --release --test properties`.

use proptest::prelude::*;

use geeco::config::{Config, MAX_TELEMETRY_QUEUE};
use geeco::msg::{
    Command, Gripper, MsgHeader, Rejection, SeqTracker, KIND_COMMAND, MAGIC, VERSION,
};

/// A command with every field drawn freely (header included), as a broken or hostile peer
/// could publish it.
fn any_command() -> impl Strategy<Value = Command> {
    (
        (any::<u32>(), any::<u16>(), any::<u16>(), any::<u64>()),
        prop::array::uniform3(any::<f32>()),
        any::<i32>(),
        any::<bool>(),
    )
        .prop_map(|((magic, version, kind, seq), dee, gripper, honest)| {
            // Half the cases keep a well-formed header, so the value checks are reached.
            let header = if honest {
                MsgHeader::new(KIND_COMMAND, seq, 0)
            } else {
                MsgHeader {
                    magic,
                    version,
                    kind,
                    seq,
                    publish_ns: 0,
                }
            };
            Command {
                header,
                episode: 1,
                answers_seq: seq,
                obs_capture_ns: 0,
                obs_receive_ns: 0,
                step: 0,
                flags: 0,
                dee,
                gripper,
                aux_ee: [0.0; 3],
                aux_obj: [0.0; 3],
                compute_ns: 0,
            }
        })
}

proptest! {
    /// A command passes exactly when its header is this contract's and its values are ones the
    /// robot may apply: finite moves within [-1, 1], a known gripper command.
    #[test]
    fn a_command_validates_exactly_when_the_robot_may_apply_it(cmd in any_command()) {
        let h = cmd.header;
        let header_ok = h.magic == MAGIC && h.version == VERSION && h.kind == KIND_COMMAND;
        let values_ok = cmd.dee.iter().all(|v| v.is_finite() && v.abs() <= 1.0)
            && Gripper::from_i32(cmd.gripper).is_some();
        prop_assert_eq!(cmd.validate().is_ok(), header_ok && values_ok);
    }

    /// Sequence numbers: accepted exactly when newer than the last accepted one; gaps counted.
    #[test]
    fn sequence_numbers_are_accepted_only_when_new(seqs in prop::collection::vec(0u64..50, 1..60)) {
        let mut t = SeqTracker::default();
        let mut last: Option<u64> = None;
        let mut gaps = 0;
        for s in seqs {
            let got = t.accept(s);
            match last {
                Some(l) if s <= l => {
                    let refused = matches!(
                        got,
                        Err(Rejection::RepeatedSeq { .. } | Rejection::OutOfOrderSeq { .. })
                    );
                    prop_assert!(refused, "{} after {}: {:?}", s, l, got);
                }
                _ => {
                    prop_assert_eq!(got, Ok(()));
                    gaps += last.map_or(0, |l| s - l - 1);
                    last = Some(s);
                }
            }
        }
        prop_assert_eq!(t.gaps, gaps);
    }

    /// Any text at all: parsing and validating never panic; an error names the file.
    #[test]
    fn any_config_text_is_parsed_or_refused_by_name(text in "\\PC{0,300}") {
        let dir = std::env::temp_dir().join(format!("geeco-prop-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("any.toml");
        std::fs::write(&path, &text).unwrap();
        if let Err(e) = Config::load(&path) {
            prop_assert!(e.to_string().contains("any.toml"), "{}", e);
        }
    }

    /// Numbers in a config: accepted exactly inside the documented bounds, else refused naming
    /// the key (whatever else the file says).
    #[test]
    fn config_numbers_are_accepted_exactly_within_their_bounds(
        period in prop_oneof![Just(f64::NAN), -10.0f64..2000.0],
        heartbeat in prop_oneof![Just(1e12), 0.0f64..2000.0],
        age in prop_oneof![Just(1e-6), 0.0f64..2000.0],
        queue in prop_oneof![Just(1usize << 40), 0usize..100_000],
    ) {
        let text = format!(
            "[model]\npath = \"tests/data/tiny_geeco-f.onnx\"\n\
             [loop]\nperiod_ms = {period:?}\ndeadline_ms = 0.5\nheartbeat_ms = {heartbeat:?}\n\
             max_frame_age_ms = {age:?}\npoll_us = 100\n\
             [rt]\ncpu = -1\n[telemetry]\nqueue = {queue}\n"
        ).replace("NaN", "nan");
        let cfg: Config = toml::from_str(&text).unwrap();
        let ok = (1.0..=1000.0).contains(&period)
            && period * 250.0 >= 100.0
            && (10.0..=1000.0).contains(&heartbeat)
            && (1.0..=1000.0).contains(&age)
            && (16..=MAX_TELEMETRY_QUEUE).contains(&queue);
        let got = cfg.validate("prop.toml");
        prop_assert_eq!(got.is_ok(), ok, "{:?}", got);
        if let Err(e) = got {
            prop_assert!(e.to_string().contains("key '"), "{}", e);
        }
    }
}

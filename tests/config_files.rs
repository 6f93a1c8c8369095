//! Config validation on real files: the shipped configs, a minimal good file, and one bad file
//! per rule, each with the error it must produce (naming the key and the reason).

use std::path::Path;
use std::process::Command;

use geeco::config::{Config, OverrunPolicy};

const BAD: &[(&str, &[&str])] = &[
    (
        "bad_deadline_over_period.toml",
        &["loop.deadline_ms", "must be <= loop.period_ms"],
    ),
    (
        "bad_period_zero.toml",
        &["loop.period_ms", "must be in [1, 1000]"],
    ),
    (
        "bad_queue_huge.toml",
        &["telemetry.queue", "16..=65536", "1099511627776"],
    ),
    (
        "bad_report_folder.toml",
        &["telemetry.report", "no_such_folder", "does not exist"],
    ),
    ("bad_heartbeat.toml", &["loop.heartbeat_ms", "[10, 1000]"]),
    ("bad_spin.toml", &["loop.spin_us", "0..=10000", "20000"]),
    (
        "bad_spin_late.toml",
        &["loop.spin_late_us", "0..=10000", "10001"],
    ),
    (
        "bad_frame_interval.toml",
        &["loop.min_frame_interval_ms", "loop.period_ms = 40"],
    ),
    (
        "bad_frame_age.toml",
        &["loop.max_frame_age_ms", "[1, 1000]"],
    ),
    (
        "bad_holds.toml",
        &["loop.max_consecutive_holds", "1..=10", "got 0"],
    ),
    ("bad_priority.toml", &["rt.priority", "1..=99", "120"]),
    (
        "bad_missing_model.toml",
        &["model.path", "no model file", "no_such_model.onnx"],
    ),
    ("bad_unknown_key.toml", &["unknown field", "period_msec"]),
    (
        "bad_overrun.toml",
        &["unknown variant", "panic", "safe-stop"],
    ),
    ("bad_no_model.toml", &["missing field", "model"]),
    ("bad_cpu.toml", &["rt.cpu", "512"]),
    (
        "bad_deadband.toml",
        &["model.deadband", "[0, 1) command units", "1.5"],
    ),
    ("bad_deadband_nan.toml", &["model.deadband", "NaN"]),
    ("bad_syntax.toml", &["bad_syntax.toml"]),
];

#[test]
fn minimal_file_gets_defaults() {
    let cfg = Config::load(Path::new("tests/data/config/good.toml")).expect("good config");
    assert_eq!(cfg.control.period_ms, 40.0);
    assert_eq!(cfg.control.deadline_ms, 30.0);
    assert_eq!(cfg.control.overrun, OverrunPolicy::Hold);
    assert_eq!(cfg.control.max_consecutive_holds, 1);
    assert_eq!(cfg.ipc.prefix, "geeco");
}

#[test]
fn each_bad_file_fails_with_its_reason() {
    for (file, needles) in BAD {
        let path = Path::new("tests/data/config").join(file);
        let err = Config::load(&path)
            .err()
            .unwrap_or_else(|| panic!("{file} must be rejected"))
            .to_string();
        for n in *needles {
            assert!(
                err.contains(n),
                "{file}: error '{err}' does not mention '{n}'"
            );
        }
    }
}

#[test]
fn shipped_configs_parse_and_validate_except_for_a_missing_model() {
    for file in ["rt_config/default.toml", "rt_config/lockstep.toml"] {
        match Config::load(Path::new(file)) {
            Ok(cfg) => assert!(cfg.control.deadline_ms <= cfg.control.period_ms),
            // Before the trained model is in the tree, only the model path may be wrong.
            Err(e) => assert!(e.to_string().contains("model.path"), "{file}: {e}"),
        }
    }
}

#[test]
fn check_config_cli_prints_effective_config_or_exits_2() {
    let bin = env!("CARGO_BIN_EXE_geeco");
    let ok = Command::new(bin)
        .args(["check-config", "tests/data/config/good.toml"])
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let text = String::from_utf8_lossy(&ok.stdout);
    assert!(
        text.contains("deadline_ms = 30.0") && text.contains("overrun = \"hold\""),
        "{text}"
    );

    let bad = Command::new(bin)
        .args(["check-config", "tests/data/config/bad_priority.toml"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("rt.priority"));
}

/// `check-config` loads the model as `run` would: a file that is not an ONNX policy (here a
/// text file) exits 2 naming the key, before anything would open the bus.
#[test]
fn check_config_refuses_a_model_file_that_is_not_a_policy() {
    let out = Command::new(env!("CARGO_BIN_EXE_geeco"))
        .args(["check-config", "tests/data/config/bad_model_not_onnx.toml"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("model.path") && err.contains("not_a_model.onnx"),
        "{err}"
    );
}

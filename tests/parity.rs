//! Parity with the PyTorch training code, on fixtures that `models/scripts/make_test_fixtures.py`
//! generated: the dynamic images must equal Python's, and each committed tiny ONNX model must
//! give PyTorch's outputs in the Rust runtime (max abs difference <= the fixture's tolerance,
//! 1e-4).

use std::path::Path;

use geeco::dynimg;
use geeco::policy::{Input, Policy};
use serde_json::Value;

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn floats(v: &Value) -> Vec<f32> {
    v["data"]
        .as_array()
        .expect("data array")
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn dynamic_images_match_python() {
    let fx: Value =
        serde_json::from_str(&std::fs::read_to_string(data("dynimg_parity.json")).unwrap())
            .unwrap();
    let tol = fx["tolerance"].as_f64().unwrap() as f32;
    let cases = fx["cases"].as_array().unwrap();
    assert!(cases.len() >= 10);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let h = case["h"].as_u64().unwrap() as usize;
        let w = dynimg::weights(h);
        let py_alpha = floats(&serde_json::json!({"data": case["alpha"]}));
        assert!(
            max_abs_diff(&w, &py_alpha) <= 1e-6,
            "{name}: weights {w:?} vs {py_alpha:?}"
        );

        // frames_u8 is [H, 3, h, w] (already CHW), I_t = u8 / 255.
        let frames: Vec<f32> = floats(&case["frames_u8"])
            .iter()
            .map(|v| *v / 255.0)
            .collect();
        let n = frames.len() / h;
        let refs: Vec<&[f32]> = frames.chunks_exact(n).collect();
        let mut raw = vec![0.0; n];
        dynimg::weighted_sum(&refs, &w, &mut raw);
        let d_raw = max_abs_diff(&raw, &floats(&case["raw"]));
        assert!(d_raw <= tol, "{name}: raw differs by {d_raw}");
        dynimg::normalise(&mut raw);
        let d_norm = max_abs_diff(&raw, &floats(&case["normalised"]));
        assert!(d_norm <= tol, "{name}: normalised differs by {d_norm}");
    }
}

#[test]
fn tiny_models_match_pytorch_in_the_rust_runtime() {
    // tinyu2: the tiny GEECO-F with the unshuffle (space-to-depth) stem before conv1
    // (docs/network.md, "Resolution"), so the runtime's reshape-transpose and 12-channel conv1
    // are checked too.
    for (tag, variant) in [
        ("tiny", "geeco-f"),
        ("tiny", "geeco-d"),
        ("tiny", "geeco-r"),
        ("tiny", "e2evmc"),
        ("tinyu2", "geeco-f"),
    ] {
        let fx_path = data(&format!("{tag}_{variant}.parity.json"));
        let fx: Value = serde_json::from_str(&std::fs::read_to_string(&fx_path).unwrap()).unwrap();
        let tol = fx["tolerance"].as_f64().unwrap() as f32;
        assert!(tol <= 1e-4);
        let mut policy =
            Policy::load(&data(fx["onnx"].as_str().unwrap())).expect("load tiny model");
        assert_eq!(policy.meta().variant, variant);
        for case in fx["cases"].as_array().unwrap() {
            let inputs = &case["inputs"];
            for input in policy.variant().inputs() {
                let values = floats(&inputs[input.name()]);
                match input {
                    Input::H | Input::C => {}
                    _ => policy
                        .input_mut(*input)
                        .expect("data input")
                        .copy_from_slice(&values),
                }
            }
            policy
                .set_lstm_state(&floats(&inputs["h"]), &floats(&inputs["c"]))
                .unwrap();
            let out = policy.step().expect("step");
            let expect = &case["outputs"];
            let dee = floats(&expect["dee"]);
            let clipped: Vec<f32> = dee.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
            let checks = [
                ("dee", max_abs_diff(&out.dee, &clipped)),
                (
                    "grip_logits",
                    max_abs_diff(&out.grip_logits, &floats(&expect["grip_logits"])),
                ),
                (
                    "aux_ee",
                    max_abs_diff(&out.aux_ee, &floats(&expect["aux_ee"])),
                ),
                (
                    "aux_obj",
                    max_abs_diff(&out.aux_obj, &floats(&expect["aux_obj"])),
                ),
            ];
            for (name, d) in checks {
                assert!(
                    d <= tol,
                    "{tag}_{variant} {}: {name} differs by {d}",
                    case["name"]
                );
            }
        }
    }
}

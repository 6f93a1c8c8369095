//! A wrong model fails at start-up with a message that names what was expected and what was
//! found. Each case takes the committed tiny GEECO-F model, breaks one thing in its ONNX
//! protobuf, and checks `Policy::load`'s error.

use std::path::{Path, PathBuf};

use geeco::msg::View;
use geeco::policy::Policy;
use prost::Message;
use tract_onnx::pb::{ModelProto, StringStringEntryProto};

fn tiny() -> ModelProto {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny_geeco-f.onnx");
    ModelProto::decode(std::fs::read(path).unwrap().as_slice()).unwrap()
}

fn set_meta(m: &mut ModelProto, key: &str, value: &str) {
    m.metadata_props.retain(|e| e.key != key);
    m.metadata_props.push(StringStringEntryProto {
        key: key.into(),
        value: value.into(),
    });
}

fn write_model(name: &str, m: &ModelProto) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("geeco-model-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path: PathBuf = dir.join(format!("{name}.onnx"));
    std::fs::write(&path, m.encode_to_vec()).unwrap();
    path
}

fn load_broken(name: &str, m: &ModelProto) -> String {
    let err = Policy::load(&write_model(name, m))
        .err()
        .unwrap_or_else(|| panic!("{name}: a broken model loaded"));
    err.to_string()
}

/// The committed tiny model as it is.
fn plain() -> Policy {
    Policy::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny_geeco-f.onnx"))
        .unwrap()
}

fn assert_mentions(msg: &str, needles: &[&str]) {
    for n in needles {
        assert!(msg.contains(n), "error '{msg}' does not mention '{n}'");
    }
}

#[test]
fn unknown_variant_is_named() {
    let mut m = tiny();
    set_meta(&mut m, "geeco.variant", "geeco-x");
    assert_mentions(
        &load_broken("variant", &m),
        &["unknown variant 'geeco-x'", "geeco-f, geeco-d"],
    );
}

#[test]
fn missing_metadata_is_named() {
    let mut m = tiny();
    m.metadata_props.retain(|e| e.key != "geeco.res");
    assert_mentions(&load_broken("no_res", &m), &["no metadata key 'geeco.res'"]);
}

#[test]
fn a_deadband_outside_0_to_1_is_refused_and_one_inside_is_the_models() {
    for bad in ["1.5", "-0.1", "NaN", "hold"] {
        let mut m = tiny();
        set_meta(&mut m, "geeco.deadband", bad);
        assert_mentions(
            &load_broken("deadband", &m),
            &["'geeco.deadband'", &format!("'{bad}'"), "[0, 1)"],
        );
    }
    let mut m = tiny();
    set_meta(&mut m, "geeco.deadband", "0.03");
    let path = write_model("deadband_ok", &m);
    assert_eq!(Policy::load(&path).unwrap().meta().deadband, 0.03);
    // The committed model has none: off.
    assert_eq!(plain().meta().deadband, 0.0);
}

#[test]
fn an_unknown_view_is_refused_and_a_known_one_is_the_models() {
    let mut m = tiny();
    set_meta(&mut m, "geeco.view", "zoom");
    assert_mentions(
        &load_broken("view", &m),
        &["'geeco.view'", "'zoom'", "paper or workspace"],
    );
    let mut m = tiny();
    set_meta(&mut m, "geeco.view", "workspace");
    let path = write_model("view_ok", &m);
    assert_eq!(Policy::load(&path).unwrap().view(), View::Workspace);
    // The committed model has none: the paper's camera.
    assert_eq!(plain().view(), View::Paper);
}

#[test]
fn resolution_that_disagrees_with_the_input_shapes_is_reported() {
    let mut m = tiny();
    set_meta(&mut m, "geeco.res", "64");
    assert_mentions(
        &load_broken("res", &m),
        &["input 'obs'", "[1, 3, 16, 16]", "expected [1, 3, 64, 64]"],
    );
}

#[test]
fn inputs_of_another_variant_are_reported() {
    let mut m = tiny();
    set_meta(&mut m, "geeco.variant", "geeco-d");
    assert_mentions(
        &load_broken("inputs", &m),
        &[
            "(geeco-d)",
            "obs, dyn, diff, joints, h, c",
            "expected [obs, diff, joints, h, c]",
        ],
    );
}

#[test]
fn missing_output_is_reported() {
    let mut m = tiny();
    m.graph
        .as_mut()
        .unwrap()
        .output
        .retain(|o| o.name != "aux_obj");
    assert_mentions(
        &load_broken("outputs", &m),
        &[
            "outputs are [",
            "expected [dee, grip_logits, aux_ee, aux_obj",
        ],
    );
}

#[test]
fn a_file_that_is_not_onnx_is_reported() {
    let dir = std::env::temp_dir().join(format!("geeco-model-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("garbage.onnx");
    std::fs::write(&path, b"this is not a protobuf").unwrap();
    let msg = Policy::load(&path)
        .err()
        .expect("garbage must not load")
        .to_string();
    assert_mentions(&msg, &["garbage.onnx", "not a readable ONNX file"]);
}

/// A model whose weights are all NaN would load and then answer every tick with a stop; the
/// warm-up step at load refuses it instead.
#[test]
fn a_model_that_can_only_say_nan_is_refused_at_load() {
    let mut m = tiny();
    let nan = f32::NAN.to_le_bytes();
    for t in &mut m.graph.as_mut().unwrap().initializer {
        if t.data_type == 1 {
            t.raw_data = t.raw_data.chunks(4).flat_map(|_| nan).collect();
            t.float_data.iter_mut().for_each(|v| *v = f32::NAN);
        }
    }
    assert_mentions(
        &load_broken("nan", &m),
        &["nan.onnx", "NaN or infinity", "refused"],
    );
}

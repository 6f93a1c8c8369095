//! The GEECO policy runtime: an ONNX model run by tract, one control step per call.
//!
//! Setup ([`Policy::load`]) reads the model's metadata (variant, resolution, K), checks the
//! model's inputs and outputs against the signature of its variant (`docs/contracts.md` §2),
//! fixes the input facts, optimises the graph and builds one execution state that every tick
//! reuses. The LSTM state (`h`, `c`) is carried from one call's outputs to the next call's
//! inputs without copying, and reset to zeros on a new task.
//!
//! Input tensors are kept between ticks and filled in place through [`Policy::input_mut`], so
//! the tick writes the dynamic images straight into the tensors tract reads.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use tract_onnx::pb;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::SimpleState;

use crate::engine::Engine;
use crate::msg::{Gripper, View, N_JOINTS};

/// The four network signatures the runtime knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// Full GEECO: current frame, dynamic image of the buffer, goal difference.
    GeecoF,
    /// GEECO without the buffer's dynamic image.
    GeecoD,
    /// GEECO with residual goal features per frame instead of the difference image.
    GeecoR,
    /// Unconditioned baseline: per-frame encoder and LSTM over the buffer.
    E2evmc,
}

impl Variant {
    pub const ALL: [Variant; 4] = [
        Variant::GeecoF,
        Variant::GeecoD,
        Variant::GeecoR,
        Variant::E2evmc,
    ];

    pub const fn name(self) -> &'static str {
        match self {
            Variant::GeecoF => "geeco-f",
            Variant::GeecoD => "geeco-d",
            Variant::GeecoR => "geeco-r",
            Variant::E2evmc => "e2evmc",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == s)
    }

    /// Inputs of this variant, in the order the exported model declares them.
    pub const fn inputs(self) -> &'static [Input] {
        use Input::*;
        match self {
            Variant::GeecoF => &[Obs, Dyn, Diff, Joints, H, C],
            Variant::GeecoD => &[Obs, Diff, Joints, H, C],
            Variant::GeecoR => &[Frames, Target, JointsSeq, H, C],
            Variant::E2evmc => &[Frames, JointsSeq, H, C],
        }
    }
}

/// A named model input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// Newest frame I_t, [1, 3, R, R].
    Obs,
    /// Normalised dynamic image of the last K frames, [1, 3, R, R].
    Dyn,
    /// Normalised goal difference rho(I_t, I_T), [1, 3, R, R].
    Diff,
    /// Newest joint angles, [1, 7].
    Joints,
    /// The last K frames, oldest first, [1, K, 3, R, R].
    Frames,
    /// Target image I_T, [1, 3, R, R].
    Target,
    /// Joint angles of the last K frames, [1, K, 7].
    JointsSeq,
    /// LSTM hidden state, [1, hidden].
    H,
    /// LSTM cell state, [1, hidden].
    C,
}

impl Input {
    pub const fn name(self) -> &'static str {
        match self {
            Input::Obs => "obs",
            Input::Dyn => "dyn",
            Input::Diff => "diff",
            Input::Joints => "joints",
            Input::Frames => "frames",
            Input::Target => "target",
            Input::JointsSeq => "joints_seq",
            Input::H => "h",
            Input::C => "c",
        }
    }

    fn shape(self, res: usize, k: usize, hidden: usize) -> TVec<usize> {
        match self {
            Input::Obs | Input::Dyn | Input::Diff | Input::Target => tvec![1, 3, res, res],
            Input::Joints => tvec![1, N_JOINTS],
            Input::Frames => tvec![1, k, 3, res, res],
            Input::JointsSeq => tvec![1, k, N_JOINTS],
            Input::H | Input::C => tvec![1, hidden],
        }
    }
}

/// Output names, in the order [`Policy`] stores their positions.
const OUTPUTS: [&str; 6] = ["dee", "grip_logits", "aux_ee", "aux_obj", "h_out", "c_out"];
const OUT_DEE: usize = 0;
const OUT_GRIP: usize = 1;
const OUT_AUX_EE: usize = 2;
const OUT_AUX_OBJ: usize = 3;
const OUT_H: usize = 4;
const OUT_C: usize = 5;

/// What the model says about itself (ONNX `metadata_props`, keys `geeco.*`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelMeta {
    pub variant: &'static str,
    pub res: usize,
    pub k: usize,
    pub hidden: usize,
    pub lambda: String,
    pub dataset: String,
    pub train_steps: String,
    pub commit: String,
    pub aux_frame: String,
    /// The camera view the model was trained on (`geeco.view`; the paper's when absent).
    pub view: View,
    /// The model's own deadband (`geeco.deadband`, command units; 0 when the model has none):
    /// the one it was selected with (docs/contracts.md §2).
    pub deadband: f32,
    pub path: String,
}

/// Why a model could not be loaded; each names what was expected and what was found.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model file {path}: {reason}")]
    File { path: String, reason: String },
    #[error("model {path} is not a readable ONNX file: {reason}")]
    Parse { path: String, reason: String },
    #[error("model {path} has no metadata key '{key}' (expected the geeco export's metadata)")]
    MissingMetadata { path: String, key: &'static str },
    #[error("model {path}: metadata '{key}' = '{found}', expected {expected}")]
    BadMetadata {
        path: String,
        key: &'static str,
        found: String,
        expected: &'static str,
    },
    #[error("model {path}: unknown variant '{found}', expected one of geeco-f, geeco-d, geeco-r, e2evmc")]
    UnknownVariant { path: String, found: String },
    #[error("model {path} ({variant}): inputs are [{found}], expected [{expected}]")]
    Inputs {
        path: String,
        variant: &'static str,
        found: String,
        expected: String,
    },
    #[error("model {path}: input '{name}' has shape {found}, expected {expected}")]
    InputShape {
        path: String,
        name: &'static str,
        found: String,
        expected: String,
    },
    #[error("model {path}: outputs are [{found}], expected [{expected}]")]
    Outputs {
        path: String,
        found: String,
        expected: String,
    },
    #[error("model {path}: output '{name}' has shape {found}, expected {expected}")]
    OutputShape {
        path: String,
        name: &'static str,
        found: String,
        expected: String,
    },
    #[error("model {path}: tract could not build the plan: {reason}")]
    Plan { path: String, reason: String },
    #[error(
        "model {path}: a step on zero inputs gives NaN or infinity (corrupt weights?); refused"
    )]
    NonFinite { path: String },
}

/// A failed control step; `Copy` so the tick can count it. The engine's message is logged once
/// where it happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InferError {
    /// tract returned an error.
    Engine,
    /// An output held NaN or infinity; the step is discarded.
    NonFiniteOutput,
}

impl core::fmt::Display for InferError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            InferError::Engine => f.write_str("inference engine error"),
            InferError::NonFiniteOutput => f.write_str("model output contains NaN or infinity"),
        }
    }
}

/// One decoded control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyOutput {
    /// (dx, dy, dz) clipped to [-1, 1].
    pub dee: [f32; 3],
    pub gripper: Gripper,
    pub grip_logits: [f32; 3],
    pub aux_ee: [f32; 3],
    pub aux_obj: [f32; 3],
}

type Plan = TypedSimplePlan;

/// A loaded, optimised model with its reusable execution state.
pub struct Policy {
    meta: ModelMeta,
    variant: Variant,
    state: TypedSimpleState,
    /// Input tensors in model order; filled in place between calls.
    inputs: Vec<(Input, Arc<Tensor>)>,
    /// Zero LSTM state, shared by reference whenever a task starts.
    zero_state: Arc<Tensor>,
    /// Position of each of `OUTPUTS` in the plan's outputs.
    out_pos: [usize; 6],
}

fn meta_get<'a>(
    props: &'a HashMap<String, String>,
    path: &str,
    key: &'static str,
) -> Result<&'a str, ModelError> {
    props
        .get(key)
        .map(String::as_str)
        .ok_or_else(|| ModelError::MissingMetadata {
            path: path.into(),
            key,
        })
}

fn parse_usize_meta(
    props: &HashMap<String, String>,
    path: &str,
    key: &'static str,
) -> Result<usize, ModelError> {
    let v = meta_get(props, path, key)?;
    v.parse().map_err(|_| ModelError::BadMetadata {
        path: path.into(),
        key,
        found: v.into(),
        expected: "a positive integer",
    })
}

/// Declared dims of an ONNX value; a symbolic dim reads as `None`.
fn declared_dims(info: &pb::ValueInfoProto) -> Vec<Option<i64>> {
    use pb::tensor_shape_proto::dimension::Value as Dim;
    use pb::type_proto::Value;
    let Some(Value::TensorType(t)) = info.r#type.as_ref().and_then(|t| t.value.as_ref()) else {
        return Vec::new();
    };
    t.shape
        .as_ref()
        .map(|s| {
            s.dim
                .iter()
                .map(|d| match d.value {
                    Some(Dim::DimValue(v)) => Some(v),
                    _ => None,
                })
                .collect()
        })
        .unwrap_or_default()
}

fn dims_str(d: &[Option<i64>]) -> String {
    let parts: Vec<String> = d
        .iter()
        .map(|x| x.map_or_else(|| "?".to_string(), |v| v.to_string()))
        .collect();
    format!("[{}]", parts.join(", "))
}

/// Shape check that lets a symbolic batch dimension pass (it is fixed to 1 by the input fact).
fn shape_matches(declared: &[Option<i64>], expected: &[usize]) -> bool {
    declared.len() == expected.len()
        && declared
            .iter()
            .zip(expected)
            .enumerate()
            .all(|(i, (d, e))| match d {
                Some(v) => *v == *e as i64,
                None => i == 0,
            })
}

impl Policy {
    /// Loads and checks `path`, builds the optimised plan and one reusable state, with the
    /// default (plain f32) engine options.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        Self::load_with(path, &Engine::default())
    }

    /// [`Policy::load`] with the given engine options.
    pub fn load_with(path: &Path, opts: &Engine) -> Result<Self, ModelError> {
        let p = path.display().to_string();
        if !path.is_file() {
            return Err(ModelError::File {
                path: p,
                reason: "no such file".into(),
            });
        }
        let onnx = tract_onnx::onnx();
        let proto = onnx
            .proto_model_for_path(path)
            .map_err(|e| ModelError::Parse {
                path: p.clone(),
                reason: format!("{e:#}"),
            })?;
        let props: HashMap<String, String> = proto
            .metadata_props
            .iter()
            .map(|e| (e.key.clone(), e.value.clone()))
            .collect();

        let variant_name = meta_get(&props, &p, "geeco.variant")?;
        let variant =
            Variant::from_name(variant_name).ok_or_else(|| ModelError::UnknownVariant {
                path: p.clone(),
                found: variant_name.into(),
            })?;
        let res = parse_usize_meta(&props, &p, "geeco.res")?;
        let k = parse_usize_meta(&props, &p, "geeco.k")?;
        if k != crate::K {
            return Err(ModelError::BadMetadata {
                path: p,
                key: "geeco.k",
                found: k.to_string(),
                expected: "4 (the controller's compile-time window length)",
            });
        }
        if !crate::msg::SUPPORTED_RES.contains(&(res as u16)) {
            return Err(ModelError::BadMetadata {
                path: p,
                key: "geeco.res",
                found: res.to_string(),
                expected: "one of 16, 64, 128, 256",
            });
        }

        let view = match props.get("geeco.view") {
            None => View::Paper,
            Some(found) => View::from_name(found).ok_or_else(|| ModelError::BadMetadata {
                path: p.clone(),
                key: "geeco.view",
                found: found.clone(),
                expected: "paper or workspace",
            })?,
        };
        let deadband = match props.get("geeco.deadband") {
            None => 0.0,
            Some(found) => found
                .parse::<f32>()
                .ok()
                .filter(|d| crate::controller::DEADBAND_RANGE.contains(d))
                .ok_or_else(|| ModelError::BadMetadata {
                    path: p.clone(),
                    key: "geeco.deadband",
                    found: found.clone(),
                    expected: "a number in [0, 1) (command units)",
                })?,
        };

        let graph = proto.graph.as_ref().ok_or_else(|| ModelError::Parse {
            path: p.clone(),
            reason: "no graph".into(),
        })?;
        // Initializers may be listed as graph inputs by old exporters; they are not real inputs.
        let init_names: std::collections::HashSet<&str> =
            graph.initializer.iter().map(|t| t.name.as_str()).collect();
        let declared: Vec<&pb::ValueInfoProto> = graph
            .input
            .iter()
            .filter(|i| !init_names.contains(i.name.as_str()))
            .collect();
        let found_names: Vec<&str> = declared.iter().map(|i| i.name.as_str()).collect();
        let expected_names: Vec<&str> = variant.inputs().iter().map(|i| i.name()).collect();
        if found_names != expected_names {
            return Err(ModelError::Inputs {
                path: p,
                variant: variant.name(),
                found: found_names.join(", "),
                expected: expected_names.join(", "),
            });
        }
        // The hidden size comes from the declared `h` input.
        let h_dims = declared_dims(declared[variant.inputs().len() - 2]);
        let hidden = match h_dims.as_slice() {
            [_, Some(h)] if *h > 0 => *h as usize,
            _ => {
                return Err(ModelError::InputShape {
                    path: p,
                    name: "h",
                    found: dims_str(&h_dims),
                    expected: "[1, hidden]".into(),
                })
            }
        };
        for (info, input) in declared.iter().zip(variant.inputs()) {
            let expected = input.shape(res, k, hidden);
            let dims = declared_dims(info);
            if !shape_matches(&dims, &expected) {
                return Err(ModelError::InputShape {
                    path: p,
                    name: input.name(),
                    found: dims_str(&dims),
                    expected: format!("{expected:?}"),
                });
            }
        }
        let out_names: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
        let mut out_pos = [0usize; 6];
        for (slot, want) in OUTPUTS.iter().enumerate() {
            match out_names.iter().position(|n| n == want) {
                Some(i) => out_pos[slot] = i,
                None => {
                    return Err(ModelError::Outputs {
                        path: p,
                        found: out_names.join(", "),
                        expected: OUTPUTS.join(", "),
                    })
                }
            }
        }

        let plan_err = |e: TractError| ModelError::Plan {
            path: p.clone(),
            reason: format!("{e:#}"),
        };
        let mut model = onnx.model_for_proto_model(&proto).map_err(plan_err)?;
        for (i, input) in variant.inputs().iter().enumerate() {
            let shape = input.shape(res, k, hidden);
            model
                .set_input_fact(i, f32::fact(&shape).into())
                .map_err(plan_err)?;
        }
        let typed = opts
            .optimize(model.into_typed().map_err(plan_err)?)
            .map_err(plan_err)?;
        for (slot, name) in OUTPUTS.iter().enumerate() {
            let fact = typed.output_fact(out_pos[slot]).map_err(plan_err)?;
            let want: usize = if slot >= OUT_H { hidden } else { 3 };
            let ok = fact.shape.as_concrete().is_some_and(|s| s == [1, want]);
            if !ok {
                return Err(ModelError::OutputShape {
                    path: p,
                    name,
                    found: format!("{:?}", fact.shape),
                    expected: format!("[1, {want}]"),
                });
            }
        }
        let plan: Arc<Plan> = typed.into_runnable().map_err(plan_err)?;
        let state = SimpleState::new(&plan).map_err(plan_err)?;

        let zero_state = Arc::new(Tensor::zero::<f32>(&[1, hidden]).map_err(plan_err)?);
        let mut inputs = Vec::with_capacity(variant.inputs().len());
        for input in variant.inputs() {
            let t = match input {
                Input::H | Input::C => zero_state.clone(),
                _ => Arc::new(Tensor::zero::<f32>(&input.shape(res, k, hidden)).map_err(plan_err)?),
            };
            inputs.push((*input, t));
        }
        let text = |key: &str| props.get(key).cloned().unwrap_or_else(|| "unknown".into());
        let meta = ModelMeta {
            variant: variant.name(),
            res,
            k,
            hidden,
            lambda: text("geeco.lambda"),
            dataset: text("geeco.dataset"),
            train_steps: text("geeco.train_steps"),
            commit: text("geeco.commit"),
            aux_frame: text("geeco.aux_frame"),
            view,
            deadband,
            path: p,
        };
        let mut policy = Self {
            meta,
            variant,
            state,
            inputs,
            zero_state,
            out_pos,
        };
        policy.warm_up()?;
        Ok(policy)
    }

    /// One step on all-zero inputs, at load: a model that cannot run, or that answers NaN or
    /// infinity (e.g. corrupt weights), is refused here instead of stopping the arm on every
    /// tick. It also makes tract allocate its buffers once before the first real frame.
    fn warm_up(&mut self) -> Result<(), ModelError> {
        let result = self.step();
        self.reset();
        match result {
            Ok(_) => Ok(()),
            Err(InferError::NonFiniteOutput) => Err(ModelError::NonFinite {
                path: self.meta.path.clone(),
            }),
            Err(InferError::Engine) => Err(ModelError::Plan {
                path: self.meta.path.clone(),
                reason: "the first step on zero inputs failed (see the error above)".into(),
            }),
        }
    }

    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    pub fn variant(&self) -> Variant {
        self.variant
    }

    pub fn res(&self) -> usize {
        self.meta.res
    }

    pub fn view(&self) -> View {
        self.meta.view
    }

    /// Zeroes the LSTM state: called when a new task starts.
    pub fn reset(&mut self) {
        for (input, t) in self.inputs.iter_mut() {
            if matches!(input, Input::H | Input::C) {
                *t = self.zero_state.clone();
            }
        }
    }

    /// Sets the LSTM state (`h`, `c`, `hidden` values each), e.g. to replay a recorded state.
    pub fn set_lstm_state(&mut self, h: &[f32], c: &[f32]) -> Result<(), InferError> {
        let n = self.inputs.len();
        for (slot, values) in [(n - 2, h), (n - 1, c)] {
            if values.len() != self.meta.hidden {
                return Err(InferError::Engine);
            }
            let t = Tensor::from_shape(&[1, self.meta.hidden], values)
                .map_err(|_| InferError::Engine)?;
            self.inputs[slot].1 = Arc::new(t);
        }
        Ok(())
    }

    /// The buffer of a data input, to be filled before [`Policy::step`]; `None` if this variant
    /// has no such input. Exclusive after the previous step returned, so this does not copy.
    pub fn input_mut(&mut self, which: Input) -> Option<&mut [f32]> {
        debug_assert!(
            !matches!(which, Input::H | Input::C),
            "the LSTM state is managed here"
        );
        let (_, t) = self.inputs.iter_mut().find(|(i, _)| *i == which)?;
        let t = Arc::make_mut(t);
        t.to_plain_array_view_mut::<f32>().ok()?.into_slice()
    }

    /// Runs one control step on the current inputs and carries the LSTM state forward.
    pub fn step(&mut self) -> Result<PolicyOutput, InferError> {
        let values = self.input_values();
        let outputs = match self.state.run(values) {
            Ok(o) => o,
            Err(e) => {
                log::error!("tract failed on model {}: {e:#}", self.meta.path);
                return Err(InferError::Engine);
            }
        };
        self.finish(outputs)
    }

    /// Runs one control step like [`Policy::step`] and times every node of the plan, in plan
    /// order. For profiling (`geeco_bench --profile`): it allocates, so not for the tick.
    pub fn step_profiled(&mut self) -> Result<(PolicyOutput, Vec<NodeTime>), InferError> {
        let values = self.input_values();
        let mut times = Vec::new();
        let outputs = self
            .state
            .run_plan_with_eval(values, |ctx, op_state, node, inputs| {
                let t0 = std::time::Instant::now();
                let r = tract_onnx::tract_core::plan::eval(ctx, op_state, node, inputs);
                times.push(NodeTime {
                    name: node.name.clone(),
                    op: node.op().name().to_string(),
                    info: node.op().info().map(|i| i.join("; ")).unwrap_or_default(),
                    ns: t0.elapsed().as_nanos() as u64,
                });
                r
            });
        let outputs = match outputs {
            Ok(o) => o,
            Err(e) => {
                log::error!("tract failed on model {}: {e:#}", self.meta.path);
                return Err(InferError::Engine);
            }
        };
        Ok((self.finish(outputs)?, times))
    }

    fn input_values(&self) -> TVec<TValue> {
        self.inputs
            .iter()
            .map(|(_, t)| t.clone().into_tvalue())
            .collect()
    }

    /// Decodes the outputs of one call and carries the LSTM state into the next call's inputs.
    fn finish(&mut self, outputs: TVec<TValue>) -> Result<PolicyOutput, InferError> {
        let vec3 = |slot: usize| -> Result<[f32; 3], InferError> {
            let view = outputs[self.out_pos[slot]]
                .to_plain_array_view::<f32>()
                .map_err(|_| InferError::Engine)?;
            let mut it = view.iter().copied();
            let mut next = || it.next().ok_or(InferError::Engine);
            let v = [next()?, next()?, next()?];
            if v.iter().all(|x| x.is_finite()) {
                Ok(v)
            } else {
                Err(InferError::NonFiniteOutput)
            }
        };
        let dee = vec3(OUT_DEE)?;
        let grip_logits = vec3(OUT_GRIP)?;
        let aux_ee = vec3(OUT_AUX_EE)?;
        let aux_obj = vec3(OUT_AUX_OBJ)?;
        for slot in [OUT_H, OUT_C] {
            let view = outputs[self.out_pos[slot]]
                .to_plain_array_view::<f32>()
                .map_err(|_| InferError::Engine)?;
            if !view.iter().all(|x| x.is_finite()) {
                return Err(InferError::NonFiniteOutput);
            }
        }
        // Carry the state: the output tensors become the next call's inputs.
        let n = self.inputs.len();
        self.inputs[n - 2].1 = outputs[self.out_pos[OUT_H]].clone().into_arc_tensor();
        self.inputs[n - 1].1 = outputs[self.out_pos[OUT_C]].clone().into_arc_tensor();
        drop(outputs);

        let class = argmax3(&grip_logits);
        Ok(PolicyOutput {
            dee: dee.map(|v| v.clamp(-1.0, 1.0)),
            gripper: Gripper::from_class(class).unwrap_or(Gripper::NoOp),
            grip_logits,
            aux_ee,
            aux_obj,
        })
    }
}

/// Wall time of one node of the plan in one profiled step.
#[derive(Debug, Clone)]
pub struct NodeTime {
    /// Node name in the optimised graph (derived from the ONNX node names).
    pub name: String,
    /// tract operator, e.g. `OptMatMul`, `LazyIm2col`, `DirectSpatialConv`.
    pub op: String,
    /// The operator's own description (kernel, geometry).
    pub info: String,
    pub ns: u64,
}

/// Index of the largest of three logits (the first one on ties).
fn argmax3(v: &[f32; 3]) -> usize {
    let mut best = 0;
    for i in 1..3 {
        if v[i] > v[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_prefers_first_on_ties() {
        assert_eq!(argmax3(&[0.0, 0.0, 0.0]), 0);
        assert_eq!(argmax3(&[0.0, 2.0, 1.0]), 1);
        assert_eq!(argmax3(&[-1.0, -2.0, 3.0]), 2);
    }

    #[test]
    fn variants_round_trip_names() {
        for v in Variant::ALL {
            assert_eq!(Variant::from_name(v.name()), Some(v));
        }
    }

    #[test]
    fn missing_file_is_reported_with_its_path() {
        let err = Policy::load(Path::new("/nonexistent/model.onnx"))
            .err()
            .expect("must fail");
        let msg = err.to_string();
        assert!(
            msg.contains("/nonexistent/model.onnx") && msg.contains("no such file"),
            "{msg}"
        );
    }
}

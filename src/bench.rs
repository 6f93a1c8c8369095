//! `geeco bench`: how long one control step takes on one core, against onnxruntime.
//!
//! For each configuration (variant x resolution) the benchmark
//!
//! 1. makes sure a random-weight model of the exact paper architecture exists
//!    (`models/scripts/make_bench_models.py`, cached under `target/bench_models/`) and reads its
//!    analytic MAC count from the JSON sidecar;
//! 2. loads it with [`Policy::load_with`] (the production path) and times inference alone
//!    ([`Controller::infer`] on prepared inputs);
//! 3. times the whole tick as the daemon runs it: receive the frame from a real iceoryx2
//!    subscriber, [`Controller::accept`], [`Controller::preprocess`] (dynamic images),
//!    [`Controller::infer`], encode and publish the command in place on a real publisher. The
//!    frames come from a synthetic scene with a moving gripper, so the dynamic images look like
//!    the real ones (mostly static, a few moving blobs); rendering them is the robot's work and
//!    is not timed;
//! 4. runs `models/scripts/ort_bench.py` on the same ONNX file, pinned to the same core, and
//!    reports the ratio tract / onnxruntime from that same run, so machine noise hits both.
//!
//! The process pins itself to one CPU and (by default) takes SCHED_FIFO like the daemon, so the
//! other work on a shared machine does not preempt the measurement; ticks are paced at the
//! control period so the figures include what a real 25 Hz loop sees (caches shared with other
//! work between ticks) and the kernel's real-time throttling never cuts into a timed call.

use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::time::{Duration, Instant};

use crate::clock::{mono_ns, sleep_until_ns};
use crate::controller::{encode, Controller};
use crate::ipc::{Bus, IpcError, ServiceNames};
use crate::msg::{MsgHeader, Observation, Scenario, Task, KIND_OBSERVATION, KIND_TASK, N_JOINTS};
use crate::policy::{EngineOptions, ModelError, NodeTime, Policy, Variant};

/// Command-line options of `geeco bench`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_long_help = AFTER_HELP)]
pub struct BenchArgs {
    /// Variants to benchmark, comma-separated (geeco-f, geeco-d, geeco-r).
    #[arg(long, value_delimiter = ',', default_value = "geeco-f,geeco-d,geeco-r")]
    pub variants: Vec<String>,
    /// Resolutions to benchmark, comma-separated (64, 128, 256).
    #[arg(long, value_delimiter = ',', default_value = "64,128,256")]
    pub res: Vec<usize>,
    /// Benchmark this ONNX file only (variant and resolution from its metadata) instead of the
    /// generated models. The MAC count is read from a JSON sidecar beside it if there is one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Cache folder of the generated models (made by models/scripts/make_bench_models.py when a
    /// model is missing).
    #[arg(long, default_value = "target/bench_models")]
    pub models_dir: PathBuf,
    /// Timed iterations per measurement (inference alone, tick, onnxruntime).
    #[arg(long, default_value_t = 200)]
    pub iters: usize,
    /// Untimed iterations before each measurement.
    #[arg(long, default_value_t = 20)]
    pub warmup: usize,
    /// CPU to pin the benchmark (and onnxruntime) to; default: the daemon's CPU 1 if allowed,
    /// else the first allowed CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority of the timed thread (and of onnxruntime); 0 = default scheduler.
    #[arg(long, default_value_t = 80)]
    pub priority: i32,
    /// Start one timed iteration every this many ms, like the 25 Hz loop; 0 = back to back.
    #[arg(long, default_value_t = 40.0)]
    pub period_ms: f64,
    /// Python interpreter with onnxruntime and the geeco_models package's dependencies.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Skip the onnxruntime comparison.
    #[arg(long)]
    pub no_ort: bool,
    /// Seconds of the stall probe run before the measurements (0 = none): a busy loop at the
    /// benchmark's priority on its core, busy 60 % of each period, that reports how often and
    /// how long the machine took the core away (hypervisor, interrupts, other work).
    #[arg(long, default_value_t = 5.0)]
    pub stall_probe_s: f64,
    /// Print one JSON object per configuration (one per line) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also print a per-operator profile (median over the timed profiled steps) of every
    /// configuration, and the N most expensive nodes.
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "15")]
    pub profile: Option<usize>,
    /// Instead of timing: replay the recorded episodes of this dataset (hil_sim record, 256 px
    /// or the resolution it was recorded at; repeatable) through the f32 engine and through
    /// --engine, and report the action error between them (max |d dee| per axis, gripper class
    /// agreement) against the acceptance bound: 1e-3 on dx, dy, dz and the same class on
    /// >= 99.9 % of frames.
    #[arg(long, value_name = "DIR")]
    pub check: Vec<PathBuf>,
    /// tract engines to time, comma-separated, each as in the daemon config's
    /// `[model] engine`: `f32` (tract's own kernels, the default engine), `amx-bf16x3` (3x3
    /// convolutions on AMX tiles with split bf16 operands: near-f32 accuracy), `amx-bf16`
    /// (plain bf16 operands: fastest, ~1 % command error). See docs/perf.md.
    #[arg(long, default_value = "f32,amx-bf16x3")]
    pub engine: String,
}

const AFTER_HELP: &str = "\
Output (table): per configuration and engine the tick (receive + accept + dynamic images +
inference + command publish) and inference-alone median / p99 / max in ms, `pre` the median of
receive + accept + dynamic images, onnxruntime's median / p99 on the same file, the ratio
tract / onnxruntime of the inference medians, and the achieved GFLOP/s (2 flop per analytic MAC
of the f32 model, at the inference median) as a percentage of the core's f32 peak. The AMX
engines do their products on bf16 tiles (amx-bf16x3: three per f32 product), so their
f32-equivalent rate can exceed the AVX-512 f32 peak.

Peak: measured with a loop of independent AVX-512 FMAs on the pinned core (16 accumulators, best
of several runs, so the AVX-512 clock is included), and the nominal figure 2 FMA units x 16 f32
lanes x 2 flop x the clock /proc/cpuinfo reports.

--json prints one object per configuration and engine with the keys variant, res, tick_p50_ms,
tick_p99_ms, tick_max_ms, infer_p50_ms, infer_p99_ms, infer_max_ms, preprocess_p50_ms,
ort_p50_ms, ort_p99_ms, ratio (tract / onnxruntime medians; null without onnxruntime), macs,
gflops, peak_gflops, engine, cpu, load_ms.

Machine noise: compare tract and onnxruntime from the same run (the ratio), and check `uptime`
before trusting absolute figures on a shared machine.

--check DIR replays recorded episodes (hil_sim record) through f32 and each other engine of
--engine and prints the action error; it times nothing.

Examples:
  geeco bench --variants geeco-f --res 256 --engine f32,amx-bf16x3 --profile
  geeco bench --json > bench.jsonl && python3 models/scripts/plot_bench.py bench.jsonl
  geeco bench --model models/policy.onnx --iters 1000
  geeco bench --variants geeco-f --engine amx-bf16x3,amx-bf16 --check data/pick256";

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("unknown variant '{0}' (expected geeco-f, geeco-d, geeco-r)")]
    Variant(String),
    #[error("resolution {0} not supported (expected 64, 128 or 256)")]
    Res(usize),
    #[error("{0}")]
    Options(String),
    #[error("could not make the benchmark models: {0}")]
    MakeModels(String),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("the policy failed during the benchmark: {0}")]
    Infer(crate::policy::InferError),
    #[error("publishing a message failed: {0}")]
    Publish(crate::ipc::PublishError),
    #[error("the controller rejected a benchmark message: {0}")]
    Rejected(crate::msg::Rejection),
    #[error("a command for frame {0} never arrived")]
    LostCommand(u64),
    #[error("onnxruntime benchmark failed: {0}")]
    Ort(String),
    #[error("dataset {path}: {reason}")]
    Dataset { path: String, reason: String },
    #[error("cannot pin to CPU {cpu}: {reason}")]
    Pin { cpu: usize, reason: String },
}

/// Latency percentiles of one measurement, ms.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Stats {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Stats {
    /// Nearest-rank percentiles (the higher sample), the same rule ort_bench.py uses.
    fn of(ns: &mut [u64]) -> Self {
        ns.sort_unstable();
        let q = |p: f64| {
            ns[((p * ns.len() as f64).ceil() as usize).clamp(1, ns.len()) - 1] as f64 / 1e6
        };
        Self {
            p50: q(0.5),
            p99: q(0.99),
            max: ns[ns.len() - 1] as f64 / 1e6,
        }
    }
}

/// One configuration's result; serialised as one `--json` line.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchResult {
    pub variant: &'static str,
    pub res: usize,
    pub tick_p50_ms: f64,
    pub tick_p99_ms: f64,
    pub tick_max_ms: f64,
    pub infer_p50_ms: f64,
    pub infer_p99_ms: f64,
    pub infer_max_ms: f64,
    pub preprocess_p50_ms: f64,
    pub ort_p50_ms: Option<f64>,
    pub ort_p99_ms: Option<f64>,
    pub ratio: Option<f64>,
    pub macs: Option<u64>,
    pub gflops: Option<f64>,
    pub peak_gflops: f64,
    pub engine: String,
    pub cpu: usize,
    pub load_ms: f64,
    #[serde(skip)]
    pub profile: Vec<NodeTime>,
}

/// The core's f32 peak: measured and nominal.
#[derive(Debug, Clone, Copy)]
pub struct Peak {
    /// From an AVX-512 FMA loop on this core, GFLOP/s; `None` without AVX-512.
    pub measured: Option<f64>,
    /// 2 FMA units x 16 lanes x 2 flop x the clock of /proc/cpuinfo, GFLOP/s.
    pub nominal: Option<f64>,
    pub mhz: Option<f64>,
}

impl Peak {
    fn best(&self) -> f64 {
        self.measured.or(self.nominal).unwrap_or(f64::NAN)
    }
}

/// Runs the benchmark described by `args` and prints its report.
pub fn run(args: &BenchArgs) -> Result<Vec<BenchResult>, BenchError> {
    let engines = engines(&args.engine)?;
    if args.iters == 0 {
        return Err(BenchError::Options("--iters must be at least 1".into()));
    }
    let cpu = pin(args.cpu)?;
    let fifo = set_fifo(args.priority);
    // As the daemon does (rt::apply): keep tract's per-run tensors in already-mapped memory,
    // and lock the pages so that nothing this process touches can be paged out under it.
    let retained = crate::rt::retain_freed_memory();
    // SAFETY: plain syscall with flag arguments.
    let locked = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0;

    let peak = Peak {
        measured: measure_peak_gflops(),
        nominal: None,
        mhz: cpu_mhz(),
    };
    let peak = Peak {
        nominal: peak.mhz.map(|m| 2.0 * 16.0 * 2.0 * m / 1e3),
        ..peak
    };
    if !args.check.is_empty() {
        return check(args, &engines).map(|_| Vec::new());
    }
    let configs = configs(args)?;
    if !args.json {
        println!(
            "geeco bench: CPU {cpu}{}, {} iterations after {} warm-up, period {} ms, engines {}",
            if fifo {
                format!(", SCHED_FIFO {}", args.priority)
            } else {
                String::new()
            },
            args.iters,
            args.warmup,
            args.period_ms,
            engines
                .iter()
                .map(|e| e.name())
                .collect::<Vec<_>>()
                .join(", "),
        );
        println!(
            "peak f32: measured {} GFLOP/s (AVX-512 FMA loop), nominal {} GFLOP/s \
             (2 FMA x 16 lanes x 2 flop x {} MHz)",
            fmt_opt(peak.measured, 1),
            fmt_opt(peak.nominal, 1),
            fmt_opt(peak.mhz, 0),
        );
        println!(
            "load average: {}; allocator keeps freed memory: {retained}; mlockall: {locked}",
            load_average()
        );
        let stall = stall_probe(Duration::from_secs_f64(args.stall_probe_s), args.period_ms);
        println!(
            "environment: a busy loop at this priority, 60 % of each period, stalled {} times > 1 ms \
             and {} times > 10 ms in {:.0} s (longest {:.1} ms): no engine's p99 can beat that",
            stall.over_1ms, stall.over_10ms, args.stall_probe_s, stall.max_ms
        );
    }
    let bus = Bus::new(&format!("geeco-bench-{}", std::process::id()))?;
    let mut results = Vec::new();
    for (path, macs) in configs {
        let mut rows = Vec::with_capacity(engines.len());
        for engine in &engines {
            rows.push(bench_one(args, engine, &bus, &path, macs, cpu, &peak)?);
        }
        // onnxruntime right after tract on the same file, so both see the same machine state.
        let ort = if args.no_ort {
            None
        } else {
            Some(ort_bench(args, &path, cpu, fifo)?)
        };
        for mut r in rows {
            if let Some(o) = ort {
                (r.ort_p50_ms, r.ort_p99_ms, r.ratio) =
                    (Some(o.p50), Some(o.p99), Some(r.infer_p50_ms / o.p50));
            }
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string(&r).expect("plain data serialises")
                );
            } else {
                print_row(&r, results.is_empty());
            }
            results.push(r);
        }
    }
    if let Some(top) = args.profile {
        for r in &results {
            print_profile(r, top);
        }
    }
    if !args.json {
        println!("load average after: {}", load_average());
    }
    Ok(results)
}

/// Model files and MAC counts of the requested configurations, making missing models.
fn configs(args: &BenchArgs) -> Result<Vec<(PathBuf, Option<u64>)>, BenchError> {
    if let Some(m) = &args.model {
        return Ok(vec![(m.clone(), read_macs(&m.with_extension("json")))]);
    }
    let mut out = Vec::new();
    let mut missing = false;
    for v in &args.variants {
        let variant = match Variant::from_name(v) {
            Some(x @ (Variant::GeecoF | Variant::GeecoD | Variant::GeecoR)) => x,
            _ => return Err(BenchError::Variant(v.clone())),
        };
        for &r in &args.res {
            if ![64, 128, 256].contains(&r) {
                return Err(BenchError::Res(r));
            }
            let base = args.models_dir.join(format!("{}_{r}", variant.name()));
            let (onnx, side) = (base.with_extension("onnx"), base.with_extension("json"));
            missing |= !onnx.is_file() || !side.is_file();
            out.push((onnx, side));
        }
    }
    if missing {
        make_models(args)?;
    }
    Ok(out
        .into_iter()
        .map(|(onnx, side)| (onnx, read_macs(&side)))
        .collect())
}

fn scripts_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/scripts")
}

fn make_models(args: &BenchArgs) -> Result<(), BenchError> {
    let script = scripts_dir().join("make_bench_models.py");
    eprintln!(
        "making benchmark models in {} ({})",
        args.models_dir.display(),
        script.display()
    );
    let status = Process::new(&args.python)
        .arg(&script)
        .arg("--out")
        .arg(&args.models_dir)
        .arg("--variants")
        .arg(args.variants.join(","))
        .arg("--res")
        .arg(
            args.res
                .iter()
                .map(|r| r.to_string())
                .collect::<Vec<_>>()
                .join(","),
        )
        .stdout(std::process::Stdio::null())
        .status()
        .map_err(|e| BenchError::MakeModels(format!("cannot run {}: {e}", args.python)))?;
    if !status.success() {
        return Err(BenchError::MakeModels(format!(
            "{} exited with {status}",
            script.display()
        )));
    }
    Ok(())
}

fn read_macs(sidecar: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(sidecar).ok()?;
    serde_json::from_str::<serde_json::Value>(&text)
        .ok()?
        .get("macs")?
        .as_u64()
}

/// The engines of `--engine`, in order.
fn engines(list: &str) -> Result<Vec<EngineOptions>, BenchError> {
    let engines: Vec<EngineOptions> = list
        .split(',')
        .map(EngineOptions::parse)
        .collect::<Result<_, _>>()
        .map_err(BenchError::Options)?;
    for e in &engines {
        e.check_available().map_err(BenchError::Options)?;
    }
    Ok(engines)
}

/// tract's figures for one configuration and engine (the onnxruntime fields are left empty).
fn bench_one(
    args: &BenchArgs,
    engine: &EngineOptions,
    bus: &Bus,
    path: &Path,
    macs: Option<u64>,
    cpu: usize,
    peak: &Peak,
) -> Result<BenchResult, BenchError> {
    let t0 = Instant::now();
    let policy = Policy::load_with(path, engine)?;
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let variant = policy.variant().name();
    let res = policy.res();
    let mut ctl = Controller::new(policy);
    let scene = Scene::new(res);

    let prefix = format!(
        "geeco-bench-{}-{variant}-{res}-{engine}",
        std::process::id()
    );
    let names = ServiceNames::new(&prefix);
    let mut robot = bus.robot_ports(&names)?;
    let mut ports = bus.controller_ports(&names)?;

    let mut task: Box<Task> = zeroed();
    task.header = MsgHeader::new(KIND_TASK, 1, mono_ns());
    task.episode = 1;
    task.scenario = Scenario::Goal2Cube2Pick as u32;
    task.steps = u32::MAX;
    task.res = res as u16;
    scene.render(task.target_pixels_mut(), Scene::TARGET_STEP);
    ctl.start_task(&task).map_err(BenchError::Rejected)?;

    let n = args.warmup + args.iters;
    let period_ns = (args.period_ms * 1e6) as u64;
    let mut tick_ns = Vec::with_capacity(n);
    let mut pre_ns = Vec::with_capacity(n);
    let mut next = mono_ns();
    for step in 0..n as u32 {
        if period_ns > 0 {
            next += period_ns;
            sleep_until_ns(next);
        }
        // The robot's half: render and publish a frame (not timed).
        let seq = robot
            .observations
            .publish_with(|o| {
                o.episode = 1;
                o.capture_ns = mono_ns();
                o.step = step;
                o.res = res as u16;
                o.joints = scene.joints(step);
                scene.render(o.pixels_mut(), step);
            })
            .map_err(BenchError::Publish)?;
        // The controller's tick, as in daemon.rs.
        let t0 = mono_ns();
        let sample = ports
            .observations
            .receive()
            .ok_or(BenchError::LostCommand(seq))?;
        let frame = ctl.accept(&sample, t0).map_err(BenchError::Rejected)?;
        drop(sample);
        ctl.preprocess();
        let t1 = mono_ns();
        let out = ctl.infer().map_err(BenchError::Infer)?;
        let t2 = mono_ns();
        ports
            .commands
            .publish_with(|c| encode(c, &frame, &out, 0, t2 - t0))
            .map_err(BenchError::Publish)?;
        let t3 = mono_ns();
        // The robot receives the command (not timed).
        match robot.commands.receive() {
            Some(c) if c.answers_seq == seq => {}
            _ => return Err(BenchError::LostCommand(seq)),
        }
        if step as usize >= args.warmup {
            tick_ns.push(t3 - t0);
            pre_ns.push(t1 - t0);
        }
    }
    let tick = Stats::of(&mut tick_ns);
    let pre = Stats::of(&mut pre_ns);
    drop((robot, ports));

    // Inference alone, on the inputs of the last frame, with the LSTM state carried on.
    let mut alone = Vec::with_capacity(args.iters);
    let mut next = mono_ns();
    for i in 0..n {
        if period_ns > 0 {
            next += period_ns;
            sleep_until_ns(next);
        }
        let t0 = mono_ns();
        ctl.infer().map_err(BenchError::Infer)?;
        if i >= args.warmup {
            alone.push(mono_ns() - t0);
        }
    }
    let infer = Stats::of(&mut alone);

    let profile = match args.profile {
        Some(_) => profile(&mut ctl, args.iters.min(50))?,
        None => Vec::new(),
    };

    let gflops = macs.map(|m| 2.0 * m as f64 / (infer.p50 * 1e-3) / 1e9);
    Ok(BenchResult {
        variant,
        res,
        tick_p50_ms: tick.p50,
        tick_p99_ms: tick.p99,
        tick_max_ms: tick.max,
        infer_p50_ms: infer.p50,
        infer_p99_ms: infer.p99,
        infer_max_ms: infer.max,
        preprocess_p50_ms: pre.p50,
        ort_p50_ms: None,
        ort_p99_ms: None,
        ratio: None,
        macs,
        gflops,
        peak_gflops: peak.best(),
        engine: engine.to_string(),
        cpu,
        load_ms,
        profile,
    })
}

/// Action error of one engine against the f32 engine on recorded episodes.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CheckResult {
    pub variant: &'static str,
    pub res: usize,
    pub engine: String,
    pub dataset: String,
    pub episodes: usize,
    pub frames: usize,
    /// Max |dee_engine - dee_f32| over the frames, per axis (the commanded, clipped values).
    pub max_abs_dee: [f32; 3],
    /// Range of the f32 engine's dee over the frames, per axis: how much the command actually
    /// depends on the images (a check on an image-blind model would prove nothing).
    pub ref_dee_range: [[f32; 2]; 3],
    /// Max |logit difference| of the gripper head.
    pub max_abs_grip_logit: f32,
    /// Frames whose gripper class differs.
    pub grip_differ: usize,
    pub grip_agreement_pct: f64,
    pub pass: bool,
}

/// The recorded frames and joints of one episode file (safetensors, docs/contracts.md §1).
struct Episode {
    steps: usize,
    res: usize,
    rgb: Vec<u8>,
    joints: Vec<f32>,
}

fn read_episode(path: &Path) -> Result<Episode, BenchError> {
    let err = |reason: String| BenchError::Dataset {
        path: path.display().to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize);
    let n = n
        .filter(|n| 8 + n <= bytes.len())
        .ok_or_else(|| err("truncated header".into()))?;
    let header: serde_json::Value =
        serde_json::from_slice(&bytes[8..8 + n]).map_err(|e| err(format!("bad header: {e}")))?;
    let tensor = |name: &str, dtype: &str| -> Result<(Vec<usize>, &[u8]), BenchError> {
        let t = header
            .get(name)
            .ok_or_else(|| err(format!("no tensor '{name}'")))?;
        if t.get("dtype").and_then(|d| d.as_str()) != Some(dtype) {
            return Err(err(format!("tensor '{name}' is not {dtype}")));
        }
        let usizes = |key: &str| -> Vec<usize> {
            t[key]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|d| d.as_u64())
                .map(|d| d as usize)
                .collect()
        };
        let shape = usizes("shape");
        let off = usizes("data_offsets");
        let data = match off.as_slice() {
            [a, b] if a <= b && 8 + n + b <= bytes.len() => &bytes[8 + n + a..8 + n + b],
            _ => return Err(err(format!("tensor '{name}' has bad offsets"))),
        };
        Ok((shape, data))
    };
    let (rs, rgb) = tensor("rgb", "U8")?;
    let (js, joints) = tensor("joints", "F32")?;
    let &[steps, res, _, 3] = rs.as_slice() else {
        return Err(err(format!("rgb shape {rs:?}")));
    };
    if js != [steps, N_JOINTS] || rgb.len() != steps * res * res * 3 {
        return Err(err(format!("joints shape {js:?} for {steps} steps")));
    }
    let joints = joints
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
        .collect();
    Ok(Episode {
        steps,
        res,
        rgb: rgb.to_vec(),
        joints,
    })
}

/// Episode files listed in a dataset's meta.json.
fn episode_files(dir: &Path) -> Result<Vec<PathBuf>, BenchError> {
    let meta = dir.join("meta.json");
    let err = |reason: String| BenchError::Dataset {
        path: meta.display().to_string(),
        reason,
    };
    let text = std::fs::read_to_string(&meta).map_err(|e| err(e.to_string()))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
    let files: Vec<PathBuf> = v["episodes"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|e| e.get("file").and_then(|f| f.as_str()))
        .map(|f| dir.join(f))
        .collect();
    if files.is_empty() {
        return Err(err("no episodes".into()));
    }
    Ok(files)
}

/// Runs one episode through `ctl` and returns each step's output.
fn replay(
    ctl: &mut Controller,
    ep: &Episode,
    episode: u64,
) -> Result<Vec<crate::policy::PolicyOutput>, BenchError> {
    let frame = ep.res * ep.res * 3;
    let mut task: Box<Task> = zeroed();
    task.header = MsgHeader::new(KIND_TASK, episode, 0);
    task.episode = episode;
    task.scenario = Scenario::Goal2Cube2Pick as u32;
    task.steps = ep.steps as u32;
    task.res = ep.res as u16;
    // The target image I_T is the last frame of the demonstration (facts §4).
    task.target_pixels_mut()
        .copy_from_slice(&ep.rgb[(ep.steps - 1) * frame..]);
    ctl.start_task(&task).map_err(BenchError::Rejected)?;
    let mut obs: Box<Observation> = zeroed();
    obs.episode = episode;
    obs.res = ep.res as u16;
    let mut out = Vec::with_capacity(ep.steps);
    for t in 0..ep.steps {
        obs.header = MsgHeader::new(KIND_OBSERVATION, t as u64 + 1, 0);
        obs.step = t as u32;
        obs.joints
            .copy_from_slice(&ep.joints[t * N_JOINTS..(t + 1) * N_JOINTS]);
        obs.pixels_mut()
            .copy_from_slice(&ep.rgb[t * frame..(t + 1) * frame]);
        ctl.accept(&obs, 0).map_err(BenchError::Rejected)?;
        ctl.preprocess();
        out.push(ctl.infer().map_err(BenchError::Infer)?);
    }
    Ok(out)
}

/// `--check`: replays every dataset through the f32 engine and each other engine, per variant.
fn check(args: &BenchArgs, engines: &[EngineOptions]) -> Result<Vec<CheckResult>, BenchError> {
    let mut results = Vec::new();
    for dir in &args.check {
        let files = episode_files(dir)?;
        let first = read_episode(&files[0])?;
        let sub = BenchArgs {
            res: vec![first.res],
            model: None,
            ..args.clone()
        };
        for ((path, _), engine) in configs(&sub)?.into_iter().flat_map(|c| {
            engines
                .iter()
                .filter(|e| **e != EngineOptions::F32)
                .map(move |e| (c.clone(), e))
        }) {
            let mut reference = Controller::new(Policy::load(&path)?);
            let mut tested = Controller::new(Policy::load_with(&path, engine)?);
            let variant = reference.policy().variant().name();
            let (mut dee, mut logit, mut differ, mut frames) = ([0f32; 3], 0f32, 0usize, 0usize);
            let mut range = [[f32::INFINITY, f32::NEG_INFINITY]; 3];
            for (i, file) in files.iter().enumerate() {
                let ep = read_episode(file)?;
                let a = replay(&mut reference, &ep, i as u64 + 1)?;
                let b = replay(&mut tested, &ep, i as u64 + 1)?;
                for (x, y) in a.iter().zip(&b) {
                    for k in 0..3 {
                        dee[k] = dee[k].max((x.dee[k] - y.dee[k]).abs());
                        range[k] = [range[k][0].min(x.dee[k]), range[k][1].max(x.dee[k])];
                        logit = logit.max((x.grip_logits[k] - y.grip_logits[k]).abs());
                    }
                    differ += usize::from(x.gripper != y.gripper);
                }
                frames += a.len();
            }
            let agreement = 100.0 * (frames - differ) as f64 / frames as f64;
            let r = CheckResult {
                variant,
                res: first.res,
                engine: engine.to_string(),
                dataset: dir.display().to_string(),
                episodes: files.len(),
                frames,
                max_abs_dee: dee,
                ref_dee_range: range,
                max_abs_grip_logit: logit,
                grip_differ: differ,
                grip_agreement_pct: agreement,
                pass: dee.iter().all(|d| *d <= 1e-3) && agreement >= 99.9,
            };
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string(&r).expect("plain data serialises")
                );
            } else {
                println!(
                    "check {} {} px, engine {} vs f32, {} ({} episodes, {} frames): max |d dee| = \
                     {:.2e} / {:.2e} / {:.2e} (dx / dy / dz; f32 dee spans {}), max |d grip logit| = \
                     {:.2e}, gripper class agrees on {:.2} % ({} differ): {}",
                    r.variant, r.res, r.engine, r.dataset, r.episodes, r.frames, dee[0], dee[1], dee[2],
                    range.iter().map(|[a, b]| format!("[{a:.3}, {b:.3}]")).collect::<Vec<_>>().join(" "),
                    logit, agreement, differ,
                    if r.pass { "PASS (<= 1e-3, >= 99.9 %)" } else { "FAIL (bound: <= 1e-3, >= 99.9 %)" }
                );
            }
            results.push(r);
        }
    }
    Ok(results)
}

/// Median time per node over `steps` profiled steps, in plan order.
fn profile(ctl: &mut Controller, steps: usize) -> Result<Vec<NodeTime>, BenchError> {
    let mut all: Vec<Vec<NodeTime>> = Vec::with_capacity(steps);
    for _ in 0..steps.max(1) {
        let (_, t) = ctl
            .policy_mut()
            .step_profiled()
            .map_err(BenchError::Infer)?;
        all.push(t);
    }
    let mut out = all[0].clone();
    for (i, node) in out.iter_mut().enumerate() {
        let mut v: Vec<u64> = all.iter().map(|t| t[i].ns).collect();
        v.sort_unstable();
        node.ns = v[v.len() / 2];
    }
    Ok(out)
}

/// onnxruntime's timing of `path`, from `ort_bench.py`.
fn ort_bench(args: &BenchArgs, path: &Path, cpu: usize, fifo: bool) -> Result<Stats, BenchError> {
    let script = scripts_dir().join("ort_bench.py");
    let out = Process::new(&args.python)
        .arg(&script)
        .arg(path)
        .args([
            "--iters",
            &args.iters.to_string(),
            "--warmup",
            &args.warmup.to_string(),
        ])
        .args([
            "--cpu",
            &cpu.to_string(),
            "--period-ms",
            &args.period_ms.to_string(),
        ])
        .args([
            "--priority",
            &(if fifo { args.priority } else { 0 }).to_string(),
        ])
        .output()
        .map_err(|e| BenchError::Ort(format!("cannot run {}: {e}", args.python)))?;
    if !out.status.success() {
        return Err(BenchError::Ort(format!(
            "{} exited with {}: {}",
            script.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        )));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| BenchError::Ort(format!("unreadable output of {}: {e}", script.display())))?;
    let get = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_f64())
            .ok_or_else(|| BenchError::Ort(format!("no '{k}' in its output")))
    };
    Ok(Stats {
        p50: get("p50_ms")?,
        p99: get("p99_ms")?,
        max: get("max_ms")?,
    })
}

fn print_row(r: &BenchResult, header: bool) {
    if header {
        println!(
            "{:<8} {:>4} {:<10} | {:>18} | {:>18} | {:>5} | {:>13} | {:>5} | {:>13}",
            "variant",
            "res",
            "engine",
            "tick p50/p99/max",
            "infer p50/p99/max",
            "pre",
            "ort p50/p99",
            "ratio",
            "GFLOP/s (peak)"
        );
    }
    let three = |a: f64, b: f64, c: f64| format!("{a:.2}/{b:.2}/{c:.2}");
    println!(
        "{:<8} {:>4} {:<10} | {:>18} | {:>18} | {:>5.2} | {:>13} | {:>5} | {:>13}",
        r.variant,
        r.res,
        r.engine,
        three(r.tick_p50_ms, r.tick_p99_ms, r.tick_max_ms),
        three(r.infer_p50_ms, r.infer_p99_ms, r.infer_max_ms),
        r.preprocess_p50_ms,
        match (r.ort_p50_ms, r.ort_p99_ms) {
            (Some(a), Some(b)) => format!("{a:.2}/{b:.2}"),
            _ => "-".into(),
        },
        fmt_opt(r.ratio, 2),
        match r.gflops {
            Some(g) => format!("{g:.0} ({:.0}%)", 100.0 * g / r.peak_gflops),
            None => "-".into(),
        },
    );
}

fn print_profile(r: &BenchResult, top: usize) {
    let total: u64 = r.profile.iter().map(|n| n.ns).sum();
    println!(
        "\nprofile {} {} px, engine {}: {:.2} ms summed over {} nodes (median per node)",
        r.variant,
        r.res,
        r.engine,
        total as f64 / 1e6,
        r.profile.len()
    );
    let mut by_op: Vec<(String, u64, usize)> = Vec::new();
    for n in &r.profile {
        match by_op.iter_mut().find(|(op, _, _)| *op == n.op) {
            Some(e) => {
                e.1 += n.ns;
                e.2 += 1;
            }
            None => by_op.push((n.op.clone(), n.ns, 1)),
        }
    }
    by_op.sort_by_key(|e| std::cmp::Reverse(e.1));
    println!("  {:<28} {:>5} {:>9} {:>6}", "operator", "nodes", "ms", "%");
    for (op, ns, count) in &by_op {
        println!(
            "  {op:<28} {count:>5} {:>9.3} {:>5.1}%",
            *ns as f64 / 1e6,
            100.0 * *ns as f64 / total as f64
        );
    }
    let mut nodes: Vec<&NodeTime> = r.profile.iter().collect();
    nodes.sort_by_key(|n| std::cmp::Reverse(n.ns));
    println!("  top {top} nodes:");
    for n in nodes.into_iter().take(top) {
        println!(
            "  {:>8.3} ms {:>5.1}%  {:<22} {}  {}",
            n.ns as f64 / 1e6,
            100.0 * n.ns as f64 / total as f64,
            n.op,
            n.name,
            n.info
        );
    }
}

/// What the stall probe saw.
struct Stalls {
    over_1ms: usize,
    over_10ms: usize,
    max_ms: f64,
}

/// Spins for 60 % of each period (or 25 ms when unpaced) and sleeps the rest, for `total`,
/// recording every gap between two clock reads: time the core was taken away.
fn stall_probe(total: Duration, period_ms: f64) -> Stalls {
    let period = Duration::from_secs_f64(if period_ms > 0.0 { period_ms } else { 40.0 } / 1e3);
    let busy = period.mul_f64(0.6);
    let mut s = Stalls {
        over_1ms: 0,
        over_10ms: 0,
        max_ms: 0.0,
    };
    let start = Instant::now();
    while start.elapsed() < total {
        let t0 = Instant::now();
        let mut prev = t0;
        while prev - t0 < busy {
            let now = Instant::now();
            let gap = (now - prev).as_secs_f64() * 1e3;
            s.max_ms = s.max_ms.max(gap);
            s.over_1ms += usize::from(gap > 1.0);
            s.over_10ms += usize::from(gap > 10.0);
            prev = now;
        }
        std::thread::sleep(period - busy);
    }
    s
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "n/a".into(), |x| format!("{x:.digits$}"))
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "n/a".into())
}

/// Pins the calling thread to `cpu` (default: CPU 1, the daemon's, if allowed, else the first
/// allowed one). Children (onnxruntime) are pinned by their own script.
fn pin(cpu: Option<usize>) -> Result<usize, BenchError> {
    // SAFETY: zeroed cpu_set_t is the empty set; the kernel fills it.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    let size = core::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: valid set pointer and size for the calling thread.
    if unsafe { libc::sched_getaffinity(0, size, &mut set) } != 0 {
        return Err(BenchError::Pin {
            cpu: cpu.unwrap_or(0),
            reason: std::io::Error::last_os_error().to_string(),
        });
    }
    // SAFETY: CPU_ISSET reads within the set.
    let allowed: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect();
    let cpu = cpu.unwrap_or(if allowed.contains(&1) { 1 } else { allowed[0] });
    // SAFETY: as above; CPU_SET writes within the set.
    let ok = unsafe {
        let mut one: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu, &mut one);
        libc::sched_setaffinity(0, size, &one) == 0
    };
    if !ok {
        return Err(BenchError::Pin {
            cpu,
            reason: std::io::Error::last_os_error().to_string(),
        });
    }
    Ok(cpu)
}

/// SCHED_FIFO for the calling thread; `false` (with a warning) when refused or not asked for.
fn set_fifo(priority: i32) -> bool {
    if priority <= 0 {
        return false;
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid param for the calling thread.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc != 0 {
        log::warn!(
            "SCHED_FIFO {priority} refused ({}); timing under the default scheduler",
            std::io::Error::from_raw_os_error(rc)
        );
    }
    rc == 0
}

fn cpu_mhz() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    text.lines()
        .find(|l| l.starts_with("cpu MHz"))
        .and_then(|l| l.split(':').nth(1))
        .and_then(|v| v.trim().parse().ok())
}

/// f32 GFLOP/s of independent AVX-512 FMAs on this core: best of 7 runs of ~5 ms.
fn measure_peak_gflops() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::is_x86_feature_detected!("avx512f") {
            return None;
        }
        const ITERS: u64 = 200_000;
        // Warm up to the AVX-512 clock first, then keep the fastest run.
        // SAFETY: AVX-512F was detected above.
        unsafe { fma_loop(ITERS) };
        let best = (0..7)
            .map(|_| {
                let t = Instant::now();
                // SAFETY: as above.
                let sink = unsafe { fma_loop(ITERS) };
                std::hint::black_box(sink);
                t.elapsed()
            })
            .min()
            .unwrap_or(Duration::MAX);
        // 16 accumulators x 16 lanes x 2 flop per iteration.
        Some((ITERS * 16 * 16 * 2) as f64 / best.as_secs_f64() / 1e9)
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// 16 independent FMA chains on zmm registers: enough to cover 2 ports x 4 cycles latency.
/// The operands come through `black_box` so the compiler cannot fold or merge the chains.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_loop(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm512_set1_ps(std::hint::black_box(0.999_999));
    let b = _mm512_set1_ps(std::hint::black_box(1e-7));
    let mut acc: [__m512; 16] =
        core::array::from_fn(|i| _mm512_set1_ps(std::hint::black_box(i as f32)));
    for _ in 0..std::hint::black_box(iters) {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for x in acc {
        s = _mm512_add_ps(s, x);
    }
    _mm512_reduce_add_ps(s)
}

fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the plain-data message types, for which all-zero is valid.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

/// A synthetic tabletop: wall and table, two cubes and two pads, and a grey gripper that moves
/// on a smooth path. Its frames change in a few places between steps, like the simulator's,
/// so the dynamic images (and the cost of computing them) are realistic.
pub struct Scene {
    res: usize,
}

impl Scene {
    /// The step whose frame serves as the target image I_T.
    pub const TARGET_STEP: u32 = 90;

    pub fn new(res: usize) -> Self {
        Self { res }
    }

    /// Gripper centre at `step`, in [0, 1] image coordinates.
    fn gripper(step: u32) -> (f32, f32) {
        let t = step as f32 * 0.04;
        (0.5 + 0.25 * (0.7 * t).sin(), 0.45 + 0.2 * (0.5 * t).cos())
    }

    /// Plausible joint angles that follow the gripper.
    pub fn joints(&self, step: u32) -> [f32; 7] {
        let (x, y) = Self::gripper(step);
        [x - 0.5, 0.3 + y, 0.0, -1.2 + x, 0.0, 1.0 - y, 0.1]
    }

    /// Writes the frame of `step` (RGB, HWC, row 0 = top) into `rgb`.
    pub fn render(&self, rgb: &mut [u8], step: u32) {
        let r = self.res;
        let s = r as f32;
        let (gx, gy) = Self::gripper(step);
        let boxes: [(f32, f32, f32, [u8; 3]); 5] = [
            (0.30, 0.62, 0.07, [200, 30, 30]),  // red cube
            (0.62, 0.70, 0.07, [210, 200, 40]), // yellow cube
            (0.42, 0.80, 0.10, [30, 40, 190]),  // blue pad
            (0.75, 0.58, 0.10, [40, 170, 60]),  // green pad
            (gx, gy, 0.09, [150, 150, 155]),    // gripper
        ];
        for (row, line) in rgb.chunks_exact_mut(3 * r).enumerate() {
            let y = row as f32 / s;
            for (col, px) in line.chunks_exact_mut(3).enumerate() {
                let x = col as f32 / s;
                let mut c = if y < 0.4 {
                    [180, 170 - (60.0 * y) as u8, 150] // wall
                } else {
                    [120 + (40.0 * x) as u8, 80, 50] // table
                };
                for (bx, by, half, colour) in boxes {
                    if (x - bx).abs() < half && (y - by).abs() < half {
                        c = colour;
                    }
                }
                px.copy_from_slice(&c);
            }
        }
    }
}

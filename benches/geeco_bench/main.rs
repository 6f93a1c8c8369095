//! The geeco benchmark: how long one control step takes on one core, against onnxruntime.
//!
//! `cargo bench --bench geeco_bench -- --help` (a bench target of the `geeco` package, not part
//! of the daemon; run from the repository root, it finds `models/scripts/` there).
//!
//! For each configuration (variant x resolution) the benchmark
//!
//! 1. makes sure a random-weight model of the exact paper architecture exists
//!    (`models/scripts/make_bench_models.py`, cached under `target/bench_models/`) and reads its
//!    analytic MAC count from the JSON sidecar;
//! 2. loads it with `Policy::load_with` (the production path) and times inference alone
//!    (`Controller::infer` on prepared inputs);
//! 3. times the whole tick as the daemon runs it: receive the frame from a real iceoryx2
//!    subscriber, `Controller::accept`, `Controller::preprocess` (dynamic images),
//!    `Controller::infer`, encode and publish the command in place on a real publisher. The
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

mod check;
mod machine;
mod scene;
mod timing;

use std::path::{Path, PathBuf};
use std::process::{Command as Process, ExitCode};
use std::time::Duration;

use clap::Parser;

use geeco::engine::Engine;
use geeco::ipc::{Bus, IpcError};
use geeco::policy::{ModelError, Variant};
use machine::{fmt_opt, load_average, Peak};
use timing::BenchResult;

/// Times one GEECO control step on one pinned core: random-weight models of the paper's
/// architecture (GEECO-F, -D, -R at 64, 128, 256 px), inference alone and the whole tick over
/// iceoryx2, median / p99 / max, GFLOP/s against the core's peak, and onnxruntime on the same
/// file in the same run.
#[derive(Debug, Clone, Parser)]
#[command(name = "geeco_bench", after_long_help = AFTER_HELP)]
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
    /// Python interpreter with onnxruntime and the geeco_models package's dependencies (the
    /// project environment that scripts/setup_python.sh makes).
    #[arg(long, default_value = ".venv/bin/python")]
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
    /// (plain bf16 operands: fastest, ~1 % command error). See docs/perf.md. [default: f32,
    /// and amx-bf16x3 where the CPU has AMX]
    #[arg(long)]
    pub engine: Option<String>,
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
  cargo bench --bench geeco_bench -- --variants geeco-f --res 256 --engine f32,amx-bf16x3 --profile
  cargo bench --bench geeco_bench -- --json > bench.jsonl && .venv/bin/python models/scripts/plot_bench.py bench.jsonl
  cargo bench --bench geeco_bench -- --model models/policy.onnx --iters 1000
  cargo bench --bench geeco_bench -- --variants geeco-f --engine amx-bf16x3,amx-bf16 --check data/pick256";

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
    Infer(geeco::policy::InferError),
    #[error("publishing a message failed: {0}")]
    Publish(geeco::ipc::PublishError),
    #[error("the controller rejected a benchmark message: {0}")]
    Rejected(geeco::msg::Rejection),
    #[error("a command for frame {0} never arrived")]
    LostCommand(u64),
    #[error("onnxruntime benchmark failed: {0}")]
    Ort(String),
    #[error(transparent)]
    Dataset(#[from] hil_sim::dataset::DatasetError),
    #[error("dataset {0} has no episodes")]
    EmptyDataset(PathBuf),
    #[error("cannot pin the benchmark to CPU {0} (see the warning above; --cpu picks another)")]
    Pin(usize),
}

/// Runs the benchmark described by `args` and prints its report.
pub fn run(args: &BenchArgs) -> Result<Vec<BenchResult>, BenchError> {
    let engines = match &args.engine {
        Some(list) => engines(list)?,
        None => default_engines(),
    };
    if args.iters == 0 {
        return Err(BenchError::Options("--iters must be at least 1".into()));
    }
    // The daemon's own set-up (rt::apply): pinned core, SCHED_FIFO, mlockall, and an allocator
    // that keeps tract's per-run tensors in already-mapped memory.
    let cpu = args.cpu.unwrap_or_else(machine::default_cpu);
    let granted = geeco::rt::apply(&geeco::config::RtConfig {
        mlockall: true,
        priority: args.priority.max(0),
        cpu: cpu as i32,
        ..Default::default()
    });
    if granted.cpu != cpu as i32 {
        return Err(BenchError::Pin(cpu));
    }
    let fifo = granted.priority > 0;
    let (retained, locked) = (geeco::rt::retain_freed_memory(), granted.mlockall);
    let peak = Peak {
        measured: machine::measure_peak_gflops(),
        nominal: None,
        mhz: machine::cpu_mhz(),
    };
    let peak = Peak {
        nominal: peak.mhz.map(|m| 2.0 * 16.0 * 2.0 * m / 1e3),
        ..peak
    };
    if !args.check.is_empty() {
        return check::check(args, &engines).map(|_| Vec::new());
    }
    let configs = configs(args)?;
    if !args.json {
        println!(
            "geeco_bench: CPU {cpu}{}, {} iterations after {} warm-up, period {} ms, engines {}",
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
        let stall =
            machine::stall_probe(Duration::from_secs_f64(args.stall_probe_s), args.period_ms);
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
            rows.push(timing::bench_one(
                args, engine, &bus, &path, macs, cpu, &peak,
            )?);
        }
        // onnxruntime right after tract on the same file, so both see the same machine state.
        let ort = if args.no_ort {
            None
        } else {
            Some(timing::ort_bench(args, &path, cpu, fifo)?)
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
                timing::print_row(&r, results.is_empty());
            }
            results.push(r);
        }
    }
    if let Some(top) = args.profile {
        for r in &results {
            timing::print_profile(r, top);
        }
    }
    if !args.json {
        println!("load average after: {}", load_average());
    }
    Ok(results)
}

/// Model files and MAC counts of the requested configurations, making missing models.
pub(crate) fn configs(args: &BenchArgs) -> Result<Vec<(PathBuf, Option<u64>)>, BenchError> {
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

pub(crate) fn scripts_dir() -> PathBuf {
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
fn engines(list: &str) -> Result<Vec<Engine>, BenchError> {
    let engines: Vec<Engine> = list
        .split(',')
        .map(Engine::parse)
        .collect::<Result<_, _>>()
        .map_err(BenchError::Options)?;
    for e in &engines {
        e.check_available().map_err(BenchError::Options)?;
    }
    Ok(engines)
}

/// `f32`, and `amx-bf16x3` where this CPU can run it (named engines are checked instead).
fn default_engines() -> Vec<Engine> {
    let mut engines = vec![Engine::F32];
    match Engine::AmxBf16x3.check_available() {
        Ok(()) => engines.push(Engine::AmxBf16x3),
        Err(why) => log::info!("timing f32 only: {why}"),
    }
    engines
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    // `cargo bench` appends `--bench` to the arguments; it means nothing here.
    let args = BenchArgs::parse_from(std::env::args().filter(|a| a != "--bench"));
    match run(&args) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

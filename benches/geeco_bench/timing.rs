//! Timing one configuration: the whole tick over iceoryx2, inference alone, an optional
//! per-operator profile, and onnxruntime on the same file.

use std::path::Path;
use std::process::Command as Process;
use std::time::Instant;

use geeco::clock::{mono_ns, sleep_until_ns};
use geeco::controller::{encode, Controller};
use geeco::engine::Engine;
use geeco::ipc::{Bus, ServiceNames};
use geeco::msg::{MsgHeader, Scenario, Task, KIND_TASK};
use geeco::policy::{NodeTime, Policy};

use crate::machine::{fmt_opt, Peak};
use crate::scene::Scene;
use crate::{scripts_dir, BenchArgs, BenchError};

/// Latency percentiles of one measurement, ms.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Stats {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Stats {
    /// Nearest-rank percentiles (the higher sample), the same rule ort_bench.py uses.
    pub(crate) fn of(ns: &mut [u64]) -> Self {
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

/// tract's figures for one configuration and engine (the onnxruntime fields are left empty).
pub(crate) fn bench_one(
    args: &BenchArgs,
    engine: &Engine,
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
pub(crate) fn ort_bench(
    args: &BenchArgs,
    path: &Path,
    cpu: usize,
    fifo: bool,
) -> Result<Stats, BenchError> {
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

pub(crate) fn print_row(r: &BenchResult, header: bool) {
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

pub(crate) fn print_profile(r: &BenchResult, top: usize) {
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

pub(crate) fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the plain-data message types, for which all-zero is valid.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

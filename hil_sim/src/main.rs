//! `hil_sim`: the MuJoCo stand-in for the Fetch robot. See `hil_sim --help`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};

use hil_sim::bench::{recorder_throughput, time_resolution, BENCH_RES};
use hil_sim::camera::{check_res, Camera};
use hil_sim::dagger::Collect;
use hil_sim::dataset::{verify, DATASET_SEED};
use hil_sim::episode::{run_expert, EVAL_STEPS, RECORD_STEPS};
use hil_sim::error::Error;
use hil_sim::eval::trials::SplitChoice;
use hil_sim::eval::{self, EvalArgs};
use hil_sim::expert::{Expert, PushFinish};
use hil_sim::layout::EpisodeSpec;
use hil_sim::metrics::{Report, Tally};
use hil_sim::noise::ActionNoise;
use hil_sim::output::{write_json, write_png};
use hil_sim::recorder::{record, RecordConfig};
use hil_sim::scenario::{kit, parse_scenario, parse_view, Backdrop, Kit, Scenario, View};
use hil_sim::server::{
    random_specs, serve, Mode, ServeConfig, COMMAND_TIMEOUT_MS, HEARTBEAT_TIMEOUT_MS, STOP_AFTER_MS,
};
use hil_sim::sim::{Sim, SimError};

type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Parser)]
#[command(version, about = "MuJoCo stand-in for the Fetch robot: scenes, scripted expert, demonstrations, serving", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

fn parse_res(s: &str) -> std::result::Result<usize, String> {
    let res: usize = s.parse().map_err(|_| format!("'{s}' is not a number"))?;
    check_res(res).map_err(|e| e.to_string())
}

#[derive(Subcommand)]
enum Command {
    /// Run the scripted expert and print reach / pick / place (or push) rates with 95 % CIs.
    Expert {
        /// Scenario: goal1cube1, goal2cube2-pick, goal2cube2-push, fg-clutter, bg-prisma, nut-on-cone, ball-in-cup.
        #[arg(long, value_parser = parse_scenario)]
        scenario: Scenario,
        /// Episodes (random layouts and tasks).
        #[arg(long, default_value_t = 200)]
        episodes: u32,
        /// Episode k uses the layout seed derived from (seed, k).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Commands per episode (100 as when recording, 200 as when evaluating a controller).
        #[arg(long, default_value_t = RECORD_STEPS)]
        steps: u32,
        /// Pushing: what the expert does once its legs are pushed. `hold` stays still wherever
        /// the cube ended (every shipped model's recordings); `redo-legs` pushes a leg again
        /// whose axis has come more than 2.5 cm off the goal (docs/expert_and_metrics.md).
        #[arg(long, value_enum, default_value_t = PushFinish::Hold)]
        push_finish: PushFinish,
        /// Also write the rates as the evaluation report's JSON.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Record expert demonstrations (docs/contracts.md §1); resumes an interrupted run in DIR.
    Record {
        /// Scenario, as for `expert`.
        #[arg(long, value_parser = parse_scenario)]
        scenario: Scenario,
        /// Episodes to keep (failed attempts are redrawn and not counted).
        #[arg(long)]
        episodes: u64,
        /// Frame size in pixels: 16, 64, 128 or 256.
        #[arg(long, default_value = "64", value_parser = parse_res)]
        res: usize,
        /// Dataset seed: episode k's layout, task and split (train / val / test) come from
        /// (seed, k); `eval --split S --seed N` serves split S of the dataset of seed N.
        #[arg(long, default_value_t = DATASET_SEED)]
        seed: u64,
        /// Commands per episode.
        #[arg(long, default_value_t = RECORD_STEPS)]
        steps: u32,
        /// Dataset folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Perturb the executed command by N(0, SIGMA^2) command units per axis while the
        /// expert moves through free space; the label stays the clean command (DART-style
        /// noise injection, so the data shows recoveries). 0 = none.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Probability per step that the noise is applied.
        #[arg(long, default_value_t = 0.3)]
        noise_rate: f64,
        /// The same perturbation, with this SIGMA, in the phases outside free space (lining
        /// up, pushing, grasping), so the data also shows recoveries where precision decides
        /// success; failed attempts are retried as always, so kept episodes still succeed.
        /// 0 = none.
        #[arg(long, default_value_t = 0.0)]
        contact_noise: f64,
        /// Record with another backdrop than the scenario's: `random-stripes` puts a striped
        /// back wall behind the table, each stripe a random colour per episode;
        /// `drifting-stripes` moves each stripe to a new random colour every 10 steps (domain
        /// randomisation; the layouts, tasks and labels are those of the scenario's own).
        #[arg(long, value_enum)]
        backdrop: Option<Backdrop>,
        /// Pushing: what the expert does once its legs are pushed. `hold` stays still wherever
        /// the cube ended (every shipped model's recordings); `redo-legs` pushes a leg again
        /// whose axis has come more than 2.5 cm off the goal (docs/expert_and_metrics.md).
        #[arg(long, value_enum, default_value_t = PushFinish::Hold)]
        push_finish: PushFinish,
        /// Camera view: `paper` (the paper's camera, every shipped model's), or `workspace`
        /// (the same camera narrowed onto the spawn area, 1.8 cm per pixel at the table's
        /// centre at 64 px instead of 2.6; docs/scene.md, Camera views). A model trained on
        /// it carries `geeco.view`, and `eval` renders what the controller announces.
        #[arg(long, default_value = "paper", value_parser = parse_view)]
        view: View,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Check every episode of a dataset (meta.json entries, size, SHA-256, tensors, values);
    /// exits 1 if any is bad or the dataset lists none.
    Verify {
        /// Dataset folder (the one holding meta.json).
        dir: PathBuf,
    },
    /// Render one camera frame of a scenario to a PNG file.
    Snapshot {
        /// Scenario, as for `expert`.
        #[arg(long, value_parser = parse_scenario)]
        scenario: Scenario,
        /// Layout and task seed (as `expert`'s episode 0 of this seed).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frame size in pixels: 16, 64, 128 or 256.
        #[arg(long, default_value = "256", value_parser = parse_res)]
        res: usize,
        /// Let the expert run this many steps first.
        #[arg(long, default_value_t = 0)]
        steps: u32,
        /// Another backdrop than the scenario's, as `record --backdrop`.
        #[arg(long, value_enum)]
        backdrop: Option<Backdrop>,
        /// Camera view, as `record --view`.
        #[arg(long, default_value = "paper", value_parser = parse_view)]
        view: View,
        /// PNG file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Print render ms/frame and physics ms/step at 64, 128 and 256 px, and recorder episodes/s.
    Bench {
        #[arg(long, default_value = "goal2cube2-pick", value_parser = parse_scenario)]
        scenario: Scenario,
        /// Frames timed per resolution.
        #[arg(long, default_value_t = 300)]
        frames: u32,
        /// Episodes recorded (at 64 px) to time the recorder.
        #[arg(long, default_value_t = 8)]
        record_episodes: u64,
    },
    /// Serve episodes to the controller over iceoryx2 (task, frames, commands, status).
    Serve {
        /// Scenario, as for `expert`.
        #[arg(long, value_parser = parse_scenario)]
        scenario: Scenario,
        /// realtime: wall-clock 25 Hz; lockstep: wait for each command.
        #[arg(long, value_enum, default_value_t = Mode::Lockstep)]
        mode: Mode,
        /// Frame size in pixels; the controller must run a model of this size.
        #[arg(long, default_value = "64", value_parser = parse_res)]
        res: usize,
        /// Random layouts and tasks drawn from (seed, k) for episode k, as `expert` draws
        /// them; not a dataset split (`eval --split` serves those).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Episodes to serve, one after the other.
        #[arg(long, default_value_t = 1)]
        episodes: u32,
        /// Commands per episode.
        #[arg(long, default_value_t = EVAL_STEPS)]
        steps: u32,
        /// Service-name prefix; controller and robot must use the same (`geeco run --prefix`).
        #[arg(long, visible_alias = "instance", default_value = "geeco")]
        prefix: String,
        /// realtime: stop the arm once the frame the last valid command answered is this many ms old.
        #[arg(long, default_value_t = STOP_AFTER_MS)]
        stop_after_ms: u64,
        /// lockstep: give up an episode after this many ms without a valid command.
        #[arg(long, default_value_t = COMMAND_TIMEOUT_MS)]
        command_timeout_ms: u64,
        /// Give up waiting when the controller's heartbeat stops for this many ms.
        #[arg(long, default_value_t = HEARTBEAT_TIMEOUT_MS)]
        heartbeat_timeout_ms: u64,
        /// Also write the per-episode results and rates as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Evaluate a model in closed loop against the geeco daemon (started here): success rates
    /// with 95 % intervals in the paper's form, latency summary, JSON report, videos.
    /// Flags given twice take the last value.
    #[command(args_override_self = true)]
    Eval(EvalArgs),
    /// DAgger collection: run the policy in closed loop through the geeco daemon (lockstep) on
    /// the training layouts of the dataset recorded with --seed, execute the expert's command
    /// with probability --beta per step and the policy's otherwise, and store every visited
    /// state with the relabelling expert's command as its label (docs/contracts.md §1,
    /// `on_policy` in meta.json). Resumes an interrupted run in --out. Prints the policy's
    /// success on the collected episodes.
    Collect {
        /// The ONNX policy that drives (docs/contracts.md §2).
        #[arg(long)]
        model: PathBuf,
        /// Its resolution (the frames are rendered at the size the daemon announces; a
        /// different one is refused).
        #[arg(long, default_value = "64", value_parser = parse_res)]
        res: usize,
        /// Its camera view (`geeco.view`; as for the resolution, another one is refused).
        #[arg(long, default_value = "paper", value_parser = parse_view)]
        view: View,
        /// Scenario of the expert dataset.
        #[arg(long, value_parser = parse_scenario)]
        scenario: Scenario,
        /// Episodes: N training layouts of the dataset, from the --first-th on.
        #[arg(long)]
        episodes: u32,
        /// The first training layout to use (0-based): a later DAgger iteration can visit
        /// layouts the earlier ones did not.
        #[arg(long, default_value_t = 0)]
        first: u32,
        /// The expert dataset's seed (`hil_sim record --seed`): its training layouts are used.
        #[arg(long, default_value_t = DATASET_SEED)]
        seed: u64,
        /// Probability per step that the expert's command is executed instead of the policy's.
        #[arg(long)]
        beta: f64,
        /// Episode length: that of the expert data the episodes will train beside (the
        /// loader trains only folders of one length together).
        #[arg(long, default_value_t = RECORD_STEPS)]
        steps: u32,
        /// Dataset folder (created if missing, resumed if it holds the same collection).
        #[arg(long)]
        out: PathBuf,
        /// Daemon configuration [default: rt_config/lockstep.toml].
        #[arg(long)]
        config: Option<PathBuf>,
        /// The geeco daemon binary [default: `geeco` next to this executable].
        #[arg(long)]
        geeco: Option<PathBuf>,
    },
}

fn run_expert_cmd(
    scenario: Scenario,
    episodes: u32,
    seed: u64,
    steps: u32,
    push_finish: PushFinish,
    report: Option<PathBuf>,
) -> Result<()> {
    push_finish.check(scenario)?;
    let mut sim = Sim::new(scenario)?;
    let mut tally = Tally::default();
    for spec in random_specs(scenario, seed, episodes) {
        tally.add(&run_expert(
            &mut sim,
            &spec,
            steps,
            ActionNoise::NONE,
            push_finish,
            |_, _, _, _| Ok::<(), SimError>(()),
        )?);
    }
    let skill = sim.kit().skill;
    println!("expert on {scenario}: {episodes} episodes of {steps} steps, seed {seed}");
    for (name, rate) in tally.rates(skill) {
        println!("  {name:<6} {rate}");
    }
    if let Some(path) = report {
        write_json(
            &path,
            &Report::new(scenario.name(), seed, steps, skill, &tally),
        )?;
    }
    Ok(())
}

fn run_snapshot(
    scenario: Scenario,
    seed: u64,
    res: usize,
    steps: u32,
    backdrop: Option<Backdrop>,
    view: View,
    out: PathBuf,
) -> Result<()> {
    let scene = kit(scenario);
    let mut sim = Sim::with_kit(
        scenario,
        Kit {
            backdrop: backdrop.unwrap_or(scene.backdrop),
            view,
            ..scene
        },
    )?;
    sim.reset(&EpisodeSpec::from_seed(scenario, seed));
    let mut expert = Expert::new(sim.kit());
    for _ in 0..steps {
        let action = expert.act(&sim.truth());
        sim.step(&action);
    }
    let mut cam = Camera::new(&sim, res)?;
    let rgb = cam.render(&mut sim)?.to_vec();
    write_png(&out, &rgb, res, res)?;
    println!(
        "{}: {scenario}, seed {seed}, after {steps} expert steps (phase: {})",
        out.display(),
        expert.phase_name()
    );
    Ok(())
}

fn run_bench(scenario: Scenario, frames: u32, record_episodes: u64) -> Result<()> {
    println!("bench on {scenario} ({frames} frames per resolution, expert motion)");
    println!(
        "  {:>5}  {:>14}  {:>18}",
        "res", "render ms/frame", "physics ms/step"
    );
    for res in BENCH_RES {
        let t = time_resolution(scenario, res, frames)?;
        println!(
            "  {:>5}  {:>14.3}  {:>18.3}",
            t.res,
            t.render.as_secs_f64() * 1e3,
            t.physics_step.as_secs_f64() * 1e3
        );
    }
    println!("  (one step = 20 physics substeps of 2 ms + forward kinematics)");
    let eps = recorder_throughput(scenario, 64, record_episodes)?;
    println!(
        "  recorder at 64 px: {eps:.2} episodes/s ({:.0} steps/s)",
        eps * RECORD_STEPS as f64
    );
    Ok(())
}

fn run_verify(dir: PathBuf) -> Result<bool> {
    let v = verify(&dir)?;
    if v.meta.episodes.is_empty() {
        log::error!("{}: the dataset lists no episodes", dir.display());
        return Ok(false);
    }
    for (index, err) in &v.bad {
        log::warn!("episode {index}: {err}");
    }
    println!(
        "{}: {} of {} episodes verified, {} bad",
        dir.display(),
        v.good.len(),
        v.meta.episodes.len(),
        v.bad.len()
    );
    Ok(v.bad.is_empty())
}

fn run(cli: Cli) -> Result<bool> {
    match cli.command {
        Command::Expert {
            scenario,
            episodes,
            seed,
            steps,
            push_finish,
            report,
        } => run_expert_cmd(scenario, episodes, seed, steps, push_finish, report)?,
        Command::Record {
            scenario,
            episodes,
            res,
            seed,
            steps,
            out,
            noise,
            noise_rate,
            contact_noise,
            backdrop,
            push_finish,
            view,
            quiet,
        } => {
            let cfg = RecordConfig {
                scenario,
                episodes,
                res,
                steps,
                seed,
                noise: ActionNoise::new(noise, noise_rate)?.with_contact(contact_noise)?,
                backdrop,
                push_finish,
                view,
                out,
                progress: !quiet,
            };
            let s = record(&cfg)?;
            println!(
                "{}: {} recorded ({} repaired), {} already there, {} expert failures kept, {} retries, {:.1} s",
                cfg.out.display(),
                s.recorded,
                s.repaired,
                s.kept,
                s.failures,
                s.retries,
                s.elapsed.as_secs_f64()
            );
        }
        Command::Verify { dir } => return run_verify(dir),
        Command::Snapshot {
            scenario,
            seed,
            res,
            steps,
            backdrop,
            view,
            out,
        } => run_snapshot(scenario, seed, res, steps, backdrop, view, out)?,
        Command::Bench {
            scenario,
            frames,
            record_episodes,
        } => run_bench(scenario, frames, record_episodes)?,
        Command::Serve {
            scenario,
            mode,
            res,
            seed,
            episodes,
            steps,
            prefix,
            stop_after_ms,
            command_timeout_ms,
            heartbeat_timeout_ms,
            report,
        } => {
            let cfg = ServeConfig {
                scenario,
                mode,
                res: Some(res),
                steps,
                prefix,
                stop_after: Duration::from_millis(stop_after_ms),
                command_timeout: Duration::from_millis(command_timeout_ms),
                heartbeat_timeout: Duration::from_millis(heartbeat_timeout_ms),
                connect_timeout: None,
            };
            let served = serve(&cfg, &random_specs(scenario, seed, episodes), &mut ());
            served.summary.print();
            let requested = episodes as usize;
            if let Some(path) = report {
                let r = served
                    .summary
                    .report(seed, requested, served.error.as_ref());
                write_json(&path, &r)?;
            }
            if let Some(e) = served.error {
                return Err(e.into());
            }
            // An aborted episode (lockstep: no command in time) fails the run.
            if !served.summary.complete(requested) {
                log::error!("not every episode ran to its end (see the aborted ones above)");
                return Ok(false);
            }
        }
        Command::Eval(args) => return run_eval(&args),
        Command::Collect {
            model,
            res,
            view,
            scenario,
            episodes,
            seed,
            beta,
            steps,
            first,
            out,
            config,
            geeco,
        } => {
            let args = EvalArgs {
                model,
                scenario,
                trials: first + episodes,
                mode: Mode::Lockstep,
                split: SplitChoice::Train,
                seed,
                steps,
                report: Collect::report_in(&out),
                jobs: 1,
                video: None,
                videos: 0,
                config,
                geeco,
                deadband: None,
                stop_after_ms: STOP_AFTER_MS,
                command_timeout_ms: COMMAND_TIMEOUT_MS,
                heartbeat_timeout_ms: HEARTBEAT_TIMEOUT_MS,
                resume: false,
                shard: None,
                resumed_from: None,
                collect: Some((
                    Collect {
                        out,
                        beta,
                        first,
                        view,
                    },
                    res,
                )),
            };
            return run_eval(&args);
        }
    }
    Ok(true)
}

/// `eval`: prints the table (a shard leaves that to its parent); false if the run is incomplete.
fn run_eval(args: &EvalArgs) -> Result<bool> {
    let report = match eval::run(args) {
        Ok(r) => r,
        Err(e @ eval::EvalError::AlreadyCollected { .. }) => {
            log::info!("collect: {e}");
            return Ok(true);
        }
        Err(e) => {
            log::error!("eval: {e}");
            return Ok(false);
        }
    };
    if args.shard.is_none() {
        report.print();
        println!("report: {}", args.report.display());
    }
    if !report.complete {
        log::error!(
            "eval: INCOMPLETE, {} of {} trials finished: {}",
            report.trials,
            report.trials_requested,
            report
                .failure
                .as_deref()
                .unwrap_or("not every trial finished")
        );
    }
    Ok(report.complete)
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    match run(Cli::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            log::error!("{e}");
            ExitCode::FAILURE
        }
    }
}

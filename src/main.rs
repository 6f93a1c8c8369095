//! `geeco`: the control daemon (`run`) and its config check (`check-config`). The benchmark is
//! a bench target of its own: `cargo bench --bench geeco_bench -- --help`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use geeco::config::Config;
use geeco::daemon::Daemon;
use geeco::policy::Policy;
use geeco::tick_memory::TickAllocator;

/// The control thread's allocations come from a locked pool once it enters the tick
/// (`geeco::tick_memory`); every other allocation goes to the system allocator.
#[global_allocator]
static ALLOCATOR: TickAllocator = TickAllocator;

/// Real-time GEECO controller: runs a goal-conditioned visuomotor policy at 25 Hz against a
/// robot (or the `hil_sim` simulator) over iceoryx2 shared memory.
#[derive(Parser)]
#[command(name = "geeco", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the control daemon: wait for a task, answer every frame with a command, and on
    /// SIGINT / SIGTERM stop the arm and write the JSON latency report.
    Run {
        /// Daemon configuration (TOML), e.g. rt_config/default.toml.
        #[arg(long)]
        config: PathBuf,
        /// Use this ONNX model instead of the config's `model.path`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Use this service-name prefix instead of the config's `ipc.prefix`.
        #[arg(long)]
        prefix: Option<String>,
        /// Write the latency report here instead of the config's `telemetry.report`.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Use this deadband (command units; 0 = off) instead of the config's `model.deadband`
        /// or the model's own: moves below it on every axis are sent as no move.
        #[arg(long)]
        deadband: Option<f32>,
    },
    /// Validate a configuration file and its model (loaded and run once, as `run` would) and
    /// print the effective configuration (defaults filled in). Exits with code 2 and names the
    /// offending key if either is invalid.
    CheckConfig {
        /// The TOML file to check.
        file: PathBuf,
    },
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    match cli.command {
        Cmd::CheckConfig { file } => match Config::load(&file) {
            // The model is loaded as `run` would (signature, metadata, a warm-up step), so a
            // file that is not a usable policy fails here and not after the bus is open.
            Ok(cfg) => match Policy::load_with(&cfg.model.path, &cfg.model.engine) {
                Ok(_) => {
                    print!("{}", cfg.to_toml());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: config {}: key 'model.path': {e}", file.display());
                    ExitCode::from(2)
                }
            },
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Cmd::Run {
            config,
            model,
            prefix,
            report,
            deadband,
        } => {
            let mut cfg = match Config::read(&config) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            if let Some(m) = model {
                cfg.model.path = m;
            }
            if let Some(p) = prefix {
                cfg.ipc.prefix = p;
            }
            if let Some(r) = report {
                cfg.telemetry.report = r;
            }
            if deadband.is_some() {
                cfg.model.deadband = deadband;
            }
            if let Err(e) = cfg.validate(&config.display().to_string()) {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
            let node = format!("geeco-{}", std::process::id());
            match Daemon::new(cfg, &node).and_then(Daemon::run) {
                Ok(_) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

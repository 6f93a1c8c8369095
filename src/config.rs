//! The daemon's typed configuration (`rt_config/*.toml`).
//!
//! Every key has its default here and nowhere else; unknown keys are rejected, and values are
//! validated at load, so a typo or an impossible deadline fails before the robot moves. Errors
//! name the key and the reason.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// What the loop does when a tick's command is ready only after the frame's deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Drop the late command; the robot keeps its last one (it counts the step as missing).
    Skip,
    /// Publish the previous command again for this frame, flagged `HOLD`, if it is at most two
    /// periods old; after `max_consecutive_holds` late ticks in a row, or with no such command,
    /// zero motion until a tick is on time.
    Hold,
    /// Publish a zero-motion command and latch the stop until the next task.
    SafeStop,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Nominal control period (the camera's frame interval), ms.
    pub period_ms: f64,
    /// Budget from a frame's capture to its command being published, ms; <= period.
    pub deadline_ms: f64,
    pub overrun: OverrunPolicy,
    /// Late ticks in a row that `hold` repeats the previous command for; later ones publish
    /// zero motion (flagged `SAFE_STOP | LATE`, not latched), since a command is a relative
    /// move and repeating it while the loop keeps missing would drive the arm on and on.
    pub max_consecutive_holds: u32,
    /// A frame older than this when it is received is stale: counted and not acted on, ms.
    pub max_frame_age_ms: f64,
    /// Sleep between checks for a new frame, us. Bounds the added latency.
    pub poll_us: u64,
    /// Check for the next frame without sleeping from this long before it is due (one period
    /// after the last frame on the camera's grid), so its pick-up is not delayed by up to
    /// `poll_us` (`release.rs`); costs this much CPU per period, us.
    pub spin_us: u64,
    /// ... and on until this long after the due time, for a frame the camera sends late; costs
    /// CPU only while a frame is late (or in transit past its capture time), us. Both 0 = no
    /// spinning.
    pub spin_late_us: u64,
    /// Interval of the controller's status heartbeat, ms.
    pub heartbeat_ms: f64,
    /// Frames that come faster than one per this much capture time, on average, are refused
    /// (a robot flooding the bus would shrink the window's span below the trained K periods);
    /// a burst of two (a late frame and the on-time one after it) is accepted, ms. 0 accepts
    /// any rate (lockstep, where frames come as fast as commands).
    pub min_frame_interval_ms: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            period_ms: 40.0,
            deadline_ms: 30.0,
            overrun: OverrunPolicy::Hold,
            max_consecutive_holds: 1,
            max_frame_age_ms: 40.0,
            poll_us: 100,
            spin_us: 0,
            spin_late_us: 0,
            heartbeat_ms: 200.0,
            min_frame_interval_ms: 0.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// Lock all current and future pages in RAM (no page faults on the tick).
    pub mlockall: bool,
    /// SCHED_FIFO priority 1..=99 for the control thread; 0 keeps the default scheduler.
    pub priority: i32,
    /// CPU to pin the control thread to; -1 leaves it unpinned.
    pub cpu: i32,
    /// Size of the locked, pre-touched memory pool the control thread allocates from, MiB
    /// (`tick_memory`); setup refuses to start if warm-up ticks use more than half of it.
    pub tick_pool_mb: usize,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            mlockall: true,
            priority: 80,
            cpu: 1,
            tick_pool_mb: 128,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// ONNX policy file (relative paths are relative to the working directory).
    pub path: PathBuf,
    /// How tract runs it: `f32` (tract's kernels, the default), `amx-bf16x3` (convolutions on
    /// AMX tiles, near-f32 accuracy) or `amx-bf16` (fastest, lossy); see `docs/perf.md`.
    #[serde(default)]
    pub engine: crate::engine::Engine,
    /// Moves none of whose axes reaches this many command units (1 unit = 5 cm) are sent as no
    /// move, so the arm holds still instead of creeping; 0 = off. Unset, the model's own
    /// (`geeco.deadband`, chosen on the validation split with it; 0 if it has none); see
    /// docs/contracts.md §2, "From the outputs to a command".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deadband: Option<f32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Service-name prefix shared with the robot process.
    pub prefix: String,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: "geeco".into(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryConfig {
    /// Capacity of the queue from the control thread to the logger thread (events).
    pub queue: usize,
    /// Where the latency report is written on shutdown.
    pub report: PathBuf,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            queue: 1024,
            report: PathBuf::from("geeco_latency.json"),
        }
    }
}

/// Largest telemetry queue: 64 Ki events (a few MB), far more than a logger thread ever lags.
pub const MAX_TELEMETRY_QUEUE: usize = 1 << 16;

/// Whether this process may create files in `dir`.
fn writable(dir: &Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else {
        return false;
    };
    // SAFETY: a valid NUL-terminated path; access only reads it.
    unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) == 0 }
}

/// The whole daemon configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default, rename = "loop")]
    pub control: LoopConfig,
    #[serde(default)]
    pub rt: RtConfig,
    pub model: ModelConfig,
    #[serde(default)]
    pub ipc: IpcConfig,
    #[serde(default)]
    pub telemetry: TelemetryConfig,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("config {path}: {reason}")]
    Syntax { path: String, reason: String },
    #[error("config {path}: key '{key}': {reason}")]
    Invalid {
        path: String,
        key: &'static str,
        reason: String,
    },
}

impl Config {
    /// Reads, parses and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let cfg = Self::read(path)?;
        cfg.validate(&path.display().to_string())?;
        Ok(cfg)
    }

    /// Reads and parses a TOML file without validating its values, so that command-line
    /// overrides can be applied first; call [`Config::validate`] afterwards.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: p.clone(),
            reason: e.to_string(),
        })?;
        toml::from_str(&text).map_err(|e| ConfigError::Syntax {
            path: p,
            reason: e.to_string().trim_end().into(),
        })
    }

    /// Checks the values that the types alone cannot.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let bad = |key: &'static str, reason: String| ConfigError::Invalid {
            path: origin.into(),
            key,
            reason,
        };
        let l = &self.control;
        if !(1.0..=1000.0).contains(&l.period_ms) {
            return Err(bad(
                "loop.period_ms",
                format!(
                    "must be in [1, 1000] ms (1 kHz .. 1 Hz), got {}",
                    l.period_ms
                ),
            ));
        }
        if !(l.deadline_ms.is_finite() && l.deadline_ms > 0.0) {
            return Err(bad(
                "loop.deadline_ms",
                format!("must be > 0, got {}", l.deadline_ms),
            ));
        }
        if l.deadline_ms > l.period_ms {
            return Err(bad(
                "loop.deadline_ms",
                format!(
                    "must be <= loop.period_ms ({}), got {}",
                    l.period_ms, l.deadline_ms
                ),
            ));
        }
        // Below 1 ms even a fresh frame is stale after the bus and the poll; a frame a second
        // old no longer shows the robot's present.
        if !(1.0..=1000.0).contains(&l.max_frame_age_ms) {
            return Err(bad(
                "loop.max_frame_age_ms",
                format!("must be in [1, 1000] ms, got {}", l.max_frame_age_ms),
            ));
        }
        // Each bounds a wait inside one period: at most a quarter of it.
        let quarter_us = (l.period_ms * 250.0) as u64;
        for (key, value, min, note) in [
            ("loop.poll_us", l.poll_us, 1, "a quarter period"),
            ("loop.spin_us", l.spin_us, 0, "a quarter period; 0 = off"),
            (
                "loop.spin_late_us",
                l.spin_late_us,
                0,
                "a quarter period; 0 = off",
            ),
        ] {
            if !(min..=quarter_us).contains(&value) {
                return Err(bad(
                    key,
                    format!("must be in {min}..={quarter_us} ({note}), got {value}"),
                ));
            }
        }
        // The robot gives up on a controller silent for 3 s by default (hil_sim serve).
        if !(10.0..=1000.0).contains(&l.heartbeat_ms) {
            return Err(bad(
                "loop.heartbeat_ms",
                format!(
                    "must be in [10, 1000] ms (the robot waits 3 s for a heartbeat), got {}",
                    l.heartbeat_ms
                ),
            ));
        }
        if !(0.0..=l.period_ms).contains(&l.min_frame_interval_ms) {
            return Err(bad(
                "loop.min_frame_interval_ms",
                format!(
                    "must be in [0, loop.period_ms = {}], got {}",
                    l.period_ms, l.min_frame_interval_ms
                ),
            ));
        }
        // Each held tick repeats a relative move; more than a few in a row is a runaway.
        if !(1..=10).contains(&l.max_consecutive_holds) {
            return Err(bad(
                "loop.max_consecutive_holds",
                format!("must be in 1..=10, got {}", l.max_consecutive_holds),
            ));
        }
        if !(0..=99).contains(&self.rt.priority) {
            return Err(bad(
                "rt.priority",
                format!("must be 0 (off) or 1..=99, got {}", self.rt.priority),
            ));
        }
        // SAFETY: sysconf has no preconditions.
        let cpus = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) }.max(1) as i32;
        if self.rt.cpu < -1 || self.rt.cpu >= cpus {
            return Err(bad(
                "rt.cpu",
                format!(
                    "must be -1 (unpinned) or 0..={} on this machine, got {}",
                    cpus - 1,
                    self.rt.cpu
                ),
            ));
        }
        if !(1..=4096).contains(&self.rt.tick_pool_mb) {
            return Err(bad(
                "rt.tick_pool_mb",
                format!("must be in 1..=4096 MiB, got {}", self.rt.tick_pool_mb),
            ));
        }
        if !self.model.path.is_file() {
            return Err(bad(
                "model.path",
                format!("no model file at {}", self.model.path.display()),
            ));
        }
        if let Err(reason) = self.model.engine.check_available() {
            return Err(bad("model.engine", reason));
        }
        if let Some(d) = self
            .model
            .deadband
            .filter(|d| !crate::controller::DEADBAND_RANGE.contains(d))
        {
            return Err(bad(
                "model.deadband",
                format!("must be in [0, 1) command units (0 = off), got {d}"),
            ));
        }
        if self.ipc.prefix.is_empty()
            || self.ipc.prefix.len() > 64
            || self.ipc.prefix.contains(char::is_whitespace)
        {
            return Err(bad(
                "ipc.prefix",
                format!(
                    "must be 1..=64 characters without spaces, got '{}'",
                    self.ipc.prefix
                ),
            ));
        }
        if !(16..=MAX_TELEMETRY_QUEUE).contains(&self.telemetry.queue) {
            return Err(bad(
                "telemetry.queue",
                format!(
                    "must be in 16..={MAX_TELEMETRY_QUEUE} events, got {}",
                    self.telemetry.queue
                ),
            ));
        }
        // The report is written at shutdown; a folder that is missing or read-only would lose
        // the whole run's figures then, so it is checked now.
        let report = &self.telemetry.report;
        let folder = match report.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if !folder.is_dir() || !writable(folder) {
            return Err(bad(
                "telemetry.report",
                format!(
                    "the folder {} of {} does not exist or is not writable",
                    folder.display(),
                    report.display()
                ),
            ));
        }
        Ok(())
    }

    /// The effective configuration as TOML (defaults filled in).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a Config always serialises")
    }

    pub fn period_ns(&self) -> u64 {
        (self.control.period_ms * 1e6) as u64
    }

    pub fn deadline_ns(&self) -> u64 {
        (self.control.deadline_ms * 1e6) as u64
    }

    pub fn max_frame_age_ns(&self) -> u64 {
        (self.control.max_frame_age_ms * 1e6) as u64
    }
}

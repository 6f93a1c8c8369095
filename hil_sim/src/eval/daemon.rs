//! Child processes of `eval`: the `geeco run` daemon, and shard copies of `hil_sim` itself.
//!
//! A child is tied to its parent both ways: it gets SIGTERM if the parent dies (Linux
//! `PR_SET_PDEATHSIG`, so a killed `hil_sim` leaves no daemon running), and the parent kills
//! and reaps it when the handle drops, whatever path the run took.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use super::EvalError;

/// How long a child may take to exit after SIGTERM (the daemon writes its report then) before
/// it is killed.
const STOP_GRACE: Duration = Duration::from_secs(10);

/// A running child process.
#[derive(Debug)]
pub struct ChildProc {
    child: Child,
    status: Option<ExitStatus>,
}

impl ChildProc {
    /// Starts `cmd`; the child gets SIGTERM if this process dies.
    pub fn spawn(mut cmd: Command, what: &str, program: &Path) -> Result<Self, EvalError> {
        let parent = std::process::id();
        // SAFETY: the closure runs between fork and exec and calls only async-signal-safe
        // functions (prctl, getppid, _exit).
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                // The parent may have died before prctl took effect.
                if libc::getppid() as u32 != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = cmd.spawn().map_err(|source| EvalError::Spawn {
            what: what.to_string(),
            program: program.to_path_buf(),
            source,
        })?;
        Ok(Self {
            child,
            status: None,
        })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status, once the child has ended (reaps it).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// Blocks until the child ends.
    pub fn wait(&mut self) -> ExitStatus {
        if self.status.is_none() {
            self.status = Some(self.child.wait().expect("waiting for our own child"));
        }
        self.status.expect("just set")
    }

    /// Ends the child: SIGTERM, then SIGKILL after `STOP_GRACE`. Returns its status and
    /// whether it had to be killed.
    pub fn stop(&mut self) -> (ExitStatus, bool) {
        if let Some(s) = self.exited() {
            return (s, false);
        }
        // SIGCONT too, so that a stopped (SIGSTOP) child can act on the SIGTERM.
        // SAFETY: kill(2) on our own, not yet reaped child.
        unsafe {
            libc::kill(self.pid() as libc::pid_t, libc::SIGTERM);
            libc::kill(self.pid() as libc::pid_t, libc::SIGCONT);
        }
        let start = Instant::now();
        while start.elapsed() < STOP_GRACE {
            if let Some(s) = self.exited() {
                return (s, false);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        (self.wait(), true)
    }
}

impl Drop for ChildProc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            self.wait();
        }
    }
}

/// Where a daemon's files go: beside the eval report, named after it.
#[derive(Debug, Clone)]
pub struct DaemonFiles {
    /// The daemon's own latency report (`--report` of `geeco run`).
    pub report: PathBuf,
    /// Its stdout and stderr.
    pub log: PathBuf,
}

impl DaemonFiles {
    /// `out.json` -> `out.daemon.json`, `out.daemon.log`.
    pub fn beside(eval_report: &Path) -> Self {
        Self {
            report: eval_report.with_extension("daemon.json"),
            log: eval_report.with_extension("daemon.log"),
        }
    }

    /// The last `n` non-empty lines of the log, for error messages.
    pub fn log_tail(&self, n: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        lines[lines.len().saturating_sub(n)..].join("\n    ")
    }
}

/// Starts `geeco run` with the given config, model, service prefix and report path, and the
/// deadband if one is given (else the config's).
pub fn spawn_daemon(
    program: &Path,
    config: &Path,
    model: &Path,
    prefix: &str,
    deadband: Option<f32>,
    files: &DaemonFiles,
) -> Result<ChildProc, EvalError> {
    let _ = std::fs::remove_file(&files.report);
    let log = std::fs::File::create(&files.log).map_err(|source| EvalError::Io {
        path: files.log.clone(),
        source,
    })?;
    let log2 = log.try_clone().map_err(|source| EvalError::Io {
        path: files.log.clone(),
        source,
    })?;
    let mut cmd = Command::new(program);
    cmd.arg("run")
        .arg("--config")
        .arg(config)
        .arg("--model")
        .arg(model)
        .arg("--prefix")
        .arg(prefix)
        .arg("--report")
        .arg(&files.report)
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(log2);
    if let Some(d) = deadband {
        cmd.arg("--deadband").arg(d.to_string());
    }
    ChildProc::spawn(cmd, "the geeco daemon", program)
}

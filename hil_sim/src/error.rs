//! Errors of the simulator process. Set-up and file errors carry context for the operator; the
//! step path has no error cases (commands are validated before they reach the simulation).

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("MuJoCo could not compile the {scenario} scene: {source:?}")]
    Model {
        scenario: &'static str,
        source: mujoco_rs::prelude::MjModelError,
    },
    #[error("the {scenario} scene lacks the {kind} named '{name}'")]
    MissingName {
        scenario: &'static str,
        kind: &'static str,
        name: String,
    },
    #[error("cannot open an offscreen renderer (EGL on Mesa; run scripts/setup_mujoco.sh): {0}")]
    Renderer(#[from] mujoco_rs::prelude::RendererError),
    #[error("noise {what} must be in {expected}, got {value}")]
    Noise {
        what: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("resolution {0} px is not supported (one of 16, 64, 128, 256)")]
    Resolution(usize),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode PNG {path}: {source}")]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Ipc(#[from] geeco::ipc::IpcError),
    #[error("cannot publish: {0}")]
    Publish(geeco::ipc::PublishError),
    #[error("the controller runs at {controller} px, this robot renders {robot} px")]
    ControllerResolution { controller: usize, robot: usize },
    #[error("interrupted (SIGINT or SIGTERM)")]
    Interrupted,
    #[error("no controller heartbeat on '{instance}' within {ms} ms")]
    NoController { instance: String, ms: u64 },
    #[error("no heartbeat from the controller for {ms} ms")]
    ControllerSilent { ms: u64 },
    #[error("the controller announced that it is shutting down")]
    ControllerShutdown,
    #[error("the controller process (pid {pid}) ended: {status}")]
    ControllerExited { pid: u32, status: String },
    #[error("no valid command for {ms} ms at step {step} (lockstep command timeout)")]
    CommandTimeout { step: u32, ms: u64 },
    #[error("cannot encode GIF {path}: {source}")]
    Gif {
        path: PathBuf,
        source: gif::EncodingError,
    },
}

impl SimError {
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> SimError {
        let path = path.into();
        move |source| SimError::Io { path, source }
    }
}

pub type Result<T, E = SimError> = std::result::Result<T, E>;

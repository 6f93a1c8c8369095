//! Why serving stopped: the scene, the bus, the controller, or the caller's observer.

use crate::output::OutputError;
use crate::sim::SimError;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Ipc(#[from] geeco::ipc::IpcError),
    #[error("cannot publish: {0}")]
    Publish(geeco::ipc::PublishError),
    #[error("the controller runs at {controller} px, this robot renders {robot} px")]
    ControllerResolution { controller: usize, robot: usize },
    #[error(
        "the controller's model sees the {controller} view, this robot renders the {robot} view"
    )]
    ControllerView {
        controller: geeco::msg::View,
        robot: geeco::msg::View,
    },
    #[error("the controller announced camera view {found}, which this robot does not know (0 paper, 1 workspace)")]
    UnknownView { found: u16 },
    #[error("interrupted (SIGINT or SIGTERM)")]
    Interrupted,
    #[error("no controller heartbeat on '{prefix}' within {ms} ms")]
    NoController { prefix: String, ms: u64 },
    #[error("no heartbeat from the controller for {ms} ms")]
    ControllerSilent { ms: u64 },
    #[error("the controller announced that it is shutting down")]
    ControllerShutdown,
    #[error("the controller process (pid {pid}) ended: {status}")]
    ControllerExited { pid: u32, status: String },
    #[error("no valid command for {ms} ms at step {step} (lockstep command timeout)")]
    CommandTimeout { step: u32, ms: u64 },
    /// An observer could not write what it films or reports.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// The DAgger collector could not store an episode.
    #[error(transparent)]
    Collect(crate::dataset::DatasetError),
}

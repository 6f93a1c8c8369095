//! iceoryx2 ports for both ends of the contract in [`crate::msg`].
//!
//! Service names and quality-of-service limits are defined here and nowhere else, so the
//! controller and the robot always open the same services with the same limits. Every
//! publisher preallocates `subscribers x (buffer + borrowed) + history + loaned` chunks of its
//! payload, so the limits are kept small: a 256 px observation is 197 KB, and the five services
//! together stay under 5 MB of `/dev/shm`.
//!
//! Setup (`Bus::new`, `*_ports`) allocates; `publish_with` and `receive` do not.

use core::cell::Cell;
use core::time::Duration;

use iceoryx2::port::publisher::Publisher as RawPublisher;
use iceoryx2::port::subscriber::Subscriber as RawSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::clock::mono_ns;
use crate::msg::{Command, ControllerStatus, EpisodeStatus, Message, MsgHeader, Observation, Task};

/// Errors while opening the bus; they happen at start-up only.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("cannot create the iceoryx2 node: {0:?}")]
    Node(iceoryx2::node::NodeCreationFailure),
    #[error("invalid service name '{name}': {reason}")]
    Name { name: String, reason: String },
    #[error("cannot open service '{name}': {reason}")]
    Service { name: String, reason: String },
    #[error("cannot create a port on service '{name}': {reason}")]
    Port { name: String, reason: String },
    /// Shared memory would run out while the ports are mapped, and the first write past the
    /// end would kill the process with SIGBUS; refused before anything is mapped.
    #[error(
        "{SHM_DIR} has {free} bytes free, these ports need about {need}: enlarge it \
         (e.g. mount -o remount,size=64M {SHM_DIR}) or stop what fills it"
    )]
    SharedMemoryFull { need: u64, free: u64 },
}

/// Where iceoryx2 maps its segments on Linux (POSIX shared memory).
pub const SHM_DIR: &str = "/dev/shm";
/// Room kept free beyond the publishers' payload segments: service and port bookkeeping.
const SHM_MARGIN: u64 = 1 << 20;

/// Bytes a publisher of `T` maps: one chunk per sample any subscriber may hold (its queue
/// plus one borrowed), the history, and one loan.
fn publisher_bytes<T>(qos: Qos) -> u64 {
    let chunks = qos.subscribers * (qos.buffer + 1) + qos.history + 1;
    (core::mem::size_of::<T>() * chunks) as u64
}

/// Refuses to go on when `SHM_DIR` has less than `need` bytes (plus the margin) free. Where
/// the folder cannot be queried, nothing is checked.
fn check_shared_memory(need: u64) -> Result<(), IpcError> {
    let path = std::ffi::CString::new(SHM_DIR).expect("no NUL in the path");
    // SAFETY: statvfs writes into the zeroed struct we pass; the path is NUL-terminated.
    let mut st: libc::statvfs = unsafe { core::mem::zeroed() };
    if unsafe { libc::statvfs(path.as_ptr(), &mut st) } != 0 {
        return Ok(());
    }
    let free = st.f_bavail as u64 * st.f_frsize as u64;
    let need = need + SHM_MARGIN;
    if free < need {
        return Err(IpcError::SharedMemoryFull { need, free });
    }
    Ok(())
}

/// Failure to publish one message; `Copy` so the tick can count it without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublishError {
    Loan(iceoryx2::port::LoanError),
    Send(iceoryx2::port::SendError),
    Connect(iceoryx2::port::update_connections::ConnectionFailure),
}

impl core::fmt::Display for PublishError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PublishError::Loan(e) => write!(f, "cannot loan a sample: {e}"),
            PublishError::Send(e) => write!(f, "cannot send a sample: {e}"),
            PublishError::Connect(e) => write!(f, "cannot connect to a new subscriber: {e}"),
        }
    }
}

/// The five service names of one controller / robot pair, derived from one prefix.
///
/// Tests use a unique prefix each, so they can run in parallel on one machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    pub observation: String,
    pub command: String,
    pub task: String,
    pub episode_status: String,
    pub controller_status: String,
}

impl ServiceNames {
    pub fn new(prefix: &str) -> Self {
        Self {
            observation: format!("{prefix}/observation"),
            command: format!("{prefix}/command"),
            task: format!("{prefix}/task"),
            episode_status: format!("{prefix}/episode_status"),
            controller_status: format!("{prefix}/controller_status"),
        }
    }
}

/// Quality-of-service limits of one service.
#[derive(Debug, Clone, Copy)]
struct Qos {
    publishers: usize,
    subscribers: usize,
    /// Samples a subscriber queues before the oldest is overwritten.
    buffer: usize,
    /// Samples a late subscriber receives on connecting.
    history: usize,
}

/// Frames: one robot, the controller plus one monitor; a short queue so a slow controller sees
/// the gap in sequence numbers instead of working through old frames.
const OBSERVATION_QOS: Qos = Qos {
    publishers: 1,
    subscribers: 2,
    buffer: 2,
    history: 0,
};
/// Commands: one controller, the robot plus one monitor.
const COMMAND_QOS: Qos = Qos {
    publishers: 1,
    subscribers: 2,
    buffer: 4,
    history: 0,
};
/// Tasks are rare and large.
const TASK_QOS: Qos = Qos {
    publishers: 1,
    subscribers: 2,
    buffer: 1,
    history: 0,
};
/// Status messages are small; a few of them queue.
const STATUS_QOS: Qos = Qos {
    publishers: 1,
    subscribers: 4,
    buffer: 8,
    history: 1,
};

/// A publisher that stamps the header and writes the payload in place in shared memory.
pub struct Publisher<T: Message> {
    port: RawPublisher<ipc::Service, T, ()>,
    seq: u64,
}

impl<T: Message> Publisher<T> {
    /// Loans a zeroed sample, lets `fill` write it, stamps the header (kind, next sequence
    /// number, publish time) and sends it. Returns the sequence number used.
    pub fn publish_with(&mut self, fill: impl FnOnce(&mut T)) -> Result<u64, PublishError> {
        let mut sample = self.port.loan_uninit().map_err(PublishError::Loan)?;
        // SAFETY: every `Message` is `repr(C)` plain data (integers, floats and arrays of them),
        // for which the all-zero bit pattern is a valid value.
        let mut sample = unsafe {
            core::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, 1);
            sample.assume_init()
        };
        let msg = sample.payload_mut();
        fill(msg);
        self.seq += 1;
        *msg.header_mut() = MsgHeader::new(T::KIND, self.seq, mono_ns());
        sample.send().map_err(PublishError::Send)?;
        Ok(self.seq)
    }

    /// Sends exactly what `fill` writes, header included (no stamping). For fault-injection
    /// tests: forged magic, version, repeated or reordered sequence numbers.
    pub fn publish_forged(&mut self, fill: impl FnOnce(&mut T)) -> Result<(), PublishError> {
        let mut sample = self.port.loan_uninit().map_err(PublishError::Loan)?;
        // SAFETY: as in `publish_with`.
        let mut sample = unsafe {
            core::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, 1);
            sample.assume_init()
        };
        fill(sample.payload_mut());
        sample.send().map_err(PublishError::Send)?;
        Ok(())
    }

    /// Connects to subscribers that appeared since the last send. A send does this itself, but
    /// a first connection maps the subscriber's shared memory (a system call, and with
    /// `mlockall` a page fault): the controller calls this when a task starts, so its first
    /// tick finds the robot connected.
    pub fn connect_new_subscribers(&self) -> Result<(), PublishError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.port
            .update_connections()
            .map_err(PublishError::Connect)
    }

    /// Sequence number of the last message sent (0 before the first).
    pub fn last_seq(&self) -> u64 {
        self.seq
    }
}

/// A subscriber that hands out zero-copy samples.
pub struct Subscriber<T: Message> {
    port: RawSubscriber<ipc::Service, T, ()>,
    /// Failed receives (a broken connection), counted for the report.
    errors: Cell<u64>,
}

impl<T: Message> Subscriber<T> {
    /// The oldest queued sample, if any. Never blocks. A failed receive (a broken connection)
    /// reads as "nothing" and is counted ([`Self::receive_errors`]): the loop's own checks
    /// (stale frames, the robot's silence) decide what the gap means.
    pub fn receive(&self) -> Option<Sample<ipc::Service, T, ()>> {
        match self.port.receive() {
            Ok(sample) => sample,
            Err(_) => {
                self.errors.set(self.errors.get() + 1);
                None
            }
        }
    }

    /// Receives that failed so far.
    pub fn receive_errors(&self) -> u64 {
        self.errors.get()
    }
}

/// The controller's end: frames and tasks in, commands and heartbeat out.
pub struct ControllerPorts {
    pub observations: Subscriber<Observation>,
    pub tasks: Subscriber<Task>,
    pub episode_status: Subscriber<EpisodeStatus>,
    pub commands: Publisher<Command>,
    pub status: Publisher<ControllerStatus>,
}

/// The robot's end: frames and tasks out, commands and heartbeat in.
pub struct RobotPorts {
    pub observations: Publisher<Observation>,
    pub tasks: Publisher<Task>,
    pub episode_status: Publisher<EpisodeStatus>,
    pub commands: Subscriber<Command>,
    pub controller_status: Subscriber<ControllerStatus>,
}

/// A process's connection to the shared-memory bus (one iceoryx2 node).
pub struct Bus {
    node: Node<ipc::Service>,
}

impl Bus {
    /// Creates the node and removes what dead processes of earlier runs left in `/dev/shm`.
    pub fn new(node_name: &str) -> Result<Self, IpcError> {
        let name = NodeName::new(node_name).map_err(|e| IpcError::Name {
            name: node_name.into(),
            reason: format!("{e:?}"),
        })?;
        crate::shutdown::install();
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(IpcError::Node)?;
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
            log::info!(
                "removed shared-memory resources of {} dead node(s) ({} could not be removed)",
                cleaned.cleanups,
                cleaned.failed_cleanups
            );
        }
        Ok(Self { node })
    }

    /// Sleeps for `d`; returns `false` once SIGINT or SIGTERM was received (at any time since
    /// the bus was opened: see [`crate::shutdown`]).
    pub fn wait(&self, d: Duration) -> bool {
        if crate::shutdown::requested() {
            return false;
        }
        std::thread::sleep(d);
        !crate::shutdown::requested()
    }

    pub fn controller_ports(&self, names: &ServiceNames) -> Result<ControllerPorts, IpcError> {
        check_shared_memory(
            publisher_bytes::<Command>(COMMAND_QOS)
                + publisher_bytes::<ControllerStatus>(STATUS_QOS),
        )?;
        Ok(ControllerPorts {
            observations: self.subscriber(&names.observation, OBSERVATION_QOS)?,
            tasks: self.subscriber(&names.task, TASK_QOS)?,
            episode_status: self.subscriber(&names.episode_status, STATUS_QOS)?,
            commands: self.publisher(&names.command, COMMAND_QOS)?,
            status: self.publisher(&names.controller_status, STATUS_QOS)?,
        })
    }

    pub fn robot_ports(&self, names: &ServiceNames) -> Result<RobotPorts, IpcError> {
        check_shared_memory(
            publisher_bytes::<Observation>(OBSERVATION_QOS)
                + publisher_bytes::<Task>(TASK_QOS)
                + publisher_bytes::<EpisodeStatus>(STATUS_QOS),
        )?;
        Ok(RobotPorts {
            observations: self.publisher(&names.observation, OBSERVATION_QOS)?,
            tasks: self.publisher(&names.task, TASK_QOS)?,
            episode_status: self.publisher(&names.episode_status, STATUS_QOS)?,
            commands: self.subscriber(&names.command, COMMAND_QOS)?,
            controller_status: self.subscriber(&names.controller_status, STATUS_QOS)?,
        })
    }

    fn service<T: Message>(
        &self,
        name: &str,
        qos: Qos,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        IpcError,
    > {
        let service_name = ServiceName::new(name).map_err(|e| IpcError::Name {
            name: name.into(),
            reason: format!("{e:?}"),
        })?;
        self.node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .max_publishers(qos.publishers)
            .max_subscribers(qos.subscribers)
            .subscriber_max_buffer_size(qos.buffer)
            .subscriber_max_borrowed_samples(1)
            .history_size(qos.history)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| IpcError::Service {
                name: name.into(),
                reason: format!("{e:?}"),
            })
    }

    fn publisher<T: Message>(&self, name: &str, qos: Qos) -> Result<Publisher<T>, IpcError> {
        let port = self
            .service::<T>(name, qos)?
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| IpcError::Port {
                name: name.into(),
                reason: format!("{e:?}"),
            })?;
        Ok(Publisher { port, seq: 0 })
    }

    fn subscriber<T: Message>(&self, name: &str, qos: Qos) -> Result<Subscriber<T>, IpcError> {
        let port = self
            .service::<T>(name, qos)?
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError::Port {
                name: name.into(),
                reason: format!("{e:?}"),
            })?;
        Ok(Subscriber {
            port,
            errors: Cell::new(0),
        })
    }
}

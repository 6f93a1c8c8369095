//! geeco: a real-time controller that runs a goal-conditioned visuomotor policy (GEECO) at 25 Hz.
//!
//! The crate has two layers:
//!
//! * **The message contract** (always built, no policy runtime): `msg` (message layouts and
//!   validation), `ipc` (iceoryx2 services, QoS), `clock` (CLOCK_MONOTONIC), `shutdown`
//!   (signals), `deadline` (latency histograms and their JSON summary). The simulator
//!   (`hil_sim`) depends on this layer only: `geeco = { default-features = false }`.
//! * **The controller** (feature `runtime`, on by default): `controller` (the tick without I/O:
//!   `buffer`, `dynimg`, `policy`), `engine` (how tract prepares a model), `daemon` (setup, the
//!   frame-driven loop, report), `release` (when the loop checks for a frame), `config`,
//!   `rt`, `telemetry`, `tick_memory` (the tick's allocator pool and page-fault counts).
//!
//! Data flow of one tick: `ipc` (frame in) -> `controller` -> `ipc` (command out), timed by
//! `deadline`, reported through `telemetry`. See `ARCHITECTURE.md`.

pub mod clock;
pub mod deadline;
pub mod ipc;
pub mod msg;
pub mod shutdown;

#[cfg(feature = "runtime")]
pub mod buffer;
#[cfg(feature = "runtime")]
pub mod config;
#[cfg(feature = "runtime")]
pub mod controller;
#[cfg(feature = "runtime")]
pub mod daemon;
#[cfg(feature = "runtime")]
pub mod dynimg;
#[cfg(feature = "runtime")]
pub mod engine;
#[cfg(feature = "runtime")]
pub mod policy;
#[cfg(feature = "runtime")]
pub mod release;
#[cfg(feature = "runtime")]
pub mod rt;
#[cfg(feature = "runtime")]
pub mod telemetry;
#[cfg(feature = "runtime")]
pub mod tick_memory;

/// Frames in the dynamic-image window (the paper's K).
pub const K: usize = 4;

//! geeco: a real-time controller that runs a goal-conditioned visuomotor policy (GEECO) at 25 Hz.
//!
//! Data flow of one tick: `ipc` (frame in) -> `controller` (validate, `buffer`, `dynimg`,
//! `policy`) -> `ipc` (command out), timed by `deadline`, reported through `telemetry`.
//! `daemon` owns the loop; `config` and `rt` are its setup. See `ARCHITECTURE.md`.

#[cfg(target_arch = "x86_64")]
pub mod amx_conv;
pub mod bench;
pub mod buffer;
pub mod clock;
pub mod config;
pub mod controller;
#[cfg(all(test, target_arch = "x86_64"))]
mod conv_reference;
pub mod daemon;
pub mod deadline;
#[cfg(target_arch = "x86_64")]
pub mod direct_conv;
pub mod dynimg;
pub mod ipc;
pub mod msg;
pub mod policy;
pub mod rt;
pub mod shutdown;
pub mod telemetry;

/// Frames in the dynamic-image window (the paper's K).
pub const K: usize = 4;

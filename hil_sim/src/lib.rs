//! `hil_sim`: the MuJoCo process that stands in for the Fetch robot.
//!
//! | module | what |
//! | --- | --- |
//! | [`geometry`] | every figure of scene and robot (docs/scene.md) |
//! | [`scenario`], [`layout`], [`rng`] | what each scenario holds; seeded layouts and tasks |
//! | [`scene`] | MJCF generation |
//! | [`control`], [`sim`] | the control interface and the physics ([`sim::SimError`]) |
//! | [`camera`] | offscreen frames from `external_camera_1` |
//! | [`expert`], [`metrics`], [`episode`] | scripted expert, success metrics, episode runner |
//! | [`noise`] | execution noise for recording (DART), a leaf the dataset format records |
//! | [`dataset`], [`recorder`] | demonstration files (docs/contracts.md §1): reader and writer |
//! | [`server`] | serving episodes to the controller over iceoryx2 |
//! | [`eval`] | closed-loop evaluation against the `geeco` daemon: trials, report, videos |
//! | [`dagger`] | on-policy states labelled by the relabelling expert (DAgger collection) |
//! | [`bench`] | render, physics and recorder timings |
//! | [`output`] | PNG, GIF and JSON files for people |
//! | [`error`] | the CLI's error: each area's error type, converted where they meet |

pub mod bench;
pub mod camera;
pub mod control;
pub mod dagger;
pub mod dataset;
pub mod episode;
pub mod error;
pub mod eval;
pub mod expert;
pub mod geometry;
pub mod layout;
pub mod metrics;
pub mod noise;
pub mod output;
pub mod recorder;
pub mod rng;
pub mod scenario;
pub mod scene;
pub mod server;
pub mod sim;

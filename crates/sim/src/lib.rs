//! # actorcast-sim
//!
//! The built-in traffic world: actorcast's embedded default data source, so `cargo xtask pipeline`
//! runs with no downloads (see `docs/crates/sim.md`).
//!
//! * **Maps** (procedural, seeded): street grids or irregular blocks with 4-way and T
//!   intersections, curved streets, 1–3 lanes per direction, left-turn-only lanes, connectors
//!   through intersections as cubic Bézier curves sampled every ~1 m, crosswalks, curb parking and
//!   driveways (off-street entries). Speed limits 20–25 mph (the paper's scope, §3.1.1: "we only
//!   considered roads with maximum speed limit of 25 mph").
//! * **Vehicles**: a realistic size mix (cars, SUVs, vans, trucks, buses); IDM car following with
//!   heterogeneous drivers; MOBIL lane changes with gap acceptance, smoothed over 3–5 s; signals
//!   (green/amber/all-red) and all-way stops with conflict-zone reservations, left turns yielding to
//!   oncoming traffic; curve speeds from a lateral-acceleration limit; parked cars, temporary
//!   in-lane stops; driveway entries that cut across lanes (the paper's first case study, §4.2).
//!   Motion is a kinematic bicycle model steered by pure pursuit, integrated at 20 Hz (two substeps per 10 Hz control step).
//! * **Observation** (§4 Data): box detections at 10 Hz with position / heading / size noise and
//!   missed detections, within a sensor range around the ego vehicle (or a fixed sensor), filtered by
//!   [`actorcast_tracking::filter_detections`] (CTRA UKF). The tracked states are what models see
//!   and — as in the paper — what the training labels are; the true states are kept in
//!   [`SimScene::truth`].
//!
//! Everything is deterministic for a seed: scene `i` draws from the ChaCha8 stream `(seed, i)`,
//! and [`World::generate`] runs scenes in parallel with rayon without changing the output.

mod config;
mod geom;
mod network;
mod render;
mod stats;
mod traffic;
mod world;

pub use config::{JAM_DENSITY_PER_KM, MPH, MapConfig, MapKind, ObserverKind, SensorConfig, SimConfig, SimError, TrafficConfig};
pub use render::{RenderOptions, render_png};
pub use stats::{Difficulty, SimStats, difficulty, sim_stats};
pub use traffic::SceneStats;
pub use world::{SimScene, TRACK_ID_STRIDE, World};

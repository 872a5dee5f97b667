//! # actorcast-scene
//!
//! The domain model every other actorcast crate stands on (see `docs/ARCHITECTURE.md`):
//!
//! * [`Map`]: road polygons, crosswalk polygons, lanes (centerline, left/right boundaries, topology,
//!   speed limit) and free-standing map lines, in metres in one world frame, with a spatial index
//!   ([`Map::query_rect`], [`Map::query_radius`]).
//! * [`TrackedState`] / [`Track`] / [`Scene`]: the tracker's output on a fixed 10 Hz grid
//!   (Djuric et al. 2020, §3: "time gap between consecutive time steps is constant (e.g., gap is
//!   equal to 0.1 s for tracker running at the frequency of 10 Hz)").
//! * [`ActorFrame`]: world ↔ actor-centric coordinates (§3: "forward direction represents x-axis,
//!   left-hand direction represents y-axis, and actor's bounding box centroid represents the origin").
//! * [`extract_samples`]: training / evaluation windows (history K, horizon H = 30) with the
//!   static-actor and class filters.
//! * [`Predictor`] / [`Prediction`]: the seam shared by baselines and learned models.
//! * [`SigmaCalibration`] / [`Calibrated`]: per-horizon-step recalibration of σ̂ (temperature
//!   scaling or isotonic), fitted on held-out predictions, saved as JSON.
//!
//! Nothing in this crate panics on bad data: constructors validate and return [`SceneError`]
//! naming the offending record and field.

mod calibrated;
mod calibration;
mod covariates;
mod deployment;
mod error;
mod frame;
mod geometry;
mod io;
mod map;
mod online;
mod predict;
mod sample;
mod scene;
mod track;

pub use calibrated::Calibrated;
pub use calibration::{
    CALIBRATION_VERSION, CalibrationMethod, DEFAULT_CALIBRATION_THRESHOLD, FitStats, ReliabilityCounts, ReliabilityDiagram,
    SigmaCalibration, StepCalibration, StepMap, calibration_error, calibration_levels, half_normal_quantile, step_errors,
};
pub use covariates::{ActorCovariates, COVARIATE_COUNT, COVARIATE_NAMES, CovariateModel, NEIGHBOUR_RADIUS_M};
pub use deployment::{DeploymentSigma, DeploymentSigmaConfig};
pub use error::SceneError;
pub use frame::ActorFrame;
pub use geometry::{OrientedRect, Polygon, Polyline, normalize_angle, point_segment_distance, polyline_length};
pub use io::{WriteError, write_atomic};
pub use map::{Lane, LaneId, LineKind, Map, MapElement, MapLine, grid_city_lanes};
pub use online::{OnlinePooling, OnlineSigma, OnlineSigmaConfig};
pub use predict::{AlongCrossSigma, PredictError, Prediction, Predictor, TANGENT_MIN_STEP_M, along_cross_error, travel_directions};
pub use sample::{PredictorInput, Sample, SampleConfig, SampleStats, extract_samples, extract_samples_with_stats, state_feature_len};
pub use scene::{Scene, SceneMeta, TimeGrid};
pub use track::{ActorClass, ActorId, StateCovariance, Track, TrackedState};

/// Re-exported so downstream crates use the same vector type.
pub use glam::DVec2;

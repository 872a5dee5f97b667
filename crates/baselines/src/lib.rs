//! # actorcast-baselines
//!
//! The three baselines of Djuric et al. 2020, §4 Baselines, as [`Predictor`](actorcast_scene::Predictor)s:
//!
//! 1. [`UkfBaseline`] ("UKF"): "We used UKF to predict future motion by forward propagating estimated
//!    states in time" — the tracker's CTRA model ([`actorcast_tracking::propagate`]) run H steps from
//!    the tracked state. Table 1: 1.46 / 1.21 / 0.57 m (displacement / along / cross).
//! 2. [`LinearBaseline`] ("Linear"): "a linear baseline that directly converts input states (of size 3)
//!    into future positions for each time step" — least squares (optional ridge) from
//!    (velocity, acceleration, heading change rate) to the 2H actor-frame coordinates. Table 1:
//!    1.19 / 1.03 / 0.43 m.
//! 3. [`LaneAssoc`] ("Lane-assoc"): "an actor was assigned to nearby lanes within 5 m radius, and Pure
//!    Pursuit algorithm with dynamic lookahead was used to follow that lane. If there are multiple
//!    associated lanes, the one with the lowest error was reported" — [`LaneAssocMode::Oracle`]
//!    reproduces that (it looks at the ground truth, and is labelled so), [`LaneAssocMode::BestAligned`]
//!    is the honest variant that picks the best-aligned lane without the future. Table 1:
//!    1.09 / 1.09 / 0.19 m.
//!
//! Every prediction is in the sample's actor frame (x forward, y left), H points at t_{j+1} … t_{j+H},
//! with H = the sample's ground-truth length. Nothing here panics on bad data.

mod diagnostics;
mod error;
mod lane_assoc;
mod linear;
mod pursuit;
mod ukf;

pub use diagnostics::{
    DiagnosticRate, LaneAssocDiagnostics, MOTION_DISAGREE_DEG, MOTION_MIN_M, OFF_LANES_CTE_M, SPLIT_SPREAD_M, WRONG_CHOICE_MARGIN_M,
};
pub use error::BaselineError;
pub use lane_assoc::{FallbackReason, HonestChoice, LaneAssoc, LaneAssocConfig, LaneAssocInfo, LaneAssocMode, LaneFallback, SpeedProfile};
pub use linear::{LinearAccumulator, LinearBaseline, LinearConfig};
pub use pursuit::{PurePursuitConfig, follow_path, follow_path_distances};
pub use ukf::{UkfBaseline, UkfBaselineConfig};

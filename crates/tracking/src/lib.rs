//! # actorcast-tracking
//!
//! The tracker of Djuric et al. 2020, §4 Data: "We ran a state-of-the-art detector and Unscented KF
//! (UKF) tracker (Wan & van der Merwe 2000) with the kinematic state-transition model on this data to
//! produce a set of tracked vehicle detections", and the UKF baseline of §4 Baselines: "We used UKF
//! to predict future motion by forward propagating estimated states in time".
//!
//! * [`Ukf`]: a scaled unscented Kalman filter over the 6-D state ([`CtraState`]) `(x, y, heading,
//!   speed, acceleration, yaw rate)` — exactly the state the paper's tracker outputs (§3: "position,
//!   velocity, acceleration, heading, and heading change rate").
//! * [`filter_detections`]: one actor's detections on a 10 Hz grid → [`TrackedState`]s with
//!   covariance, coasting through short gaps.
//! * [`ctra_step`] / [`propagate`] / [`propagate_with_covariance`]: forward propagation.
//!
//! ## Why CTRA
//! The kinematic model is CTRA (constant turn rate and acceleration): its state is the 6-D state
//! above, so the filter estimates every quantity the paper's tracker outputs and nothing else. A
//! kinematic bicycle model (Kong et al. 2015) needs the wheelbase and models steering angle, which
//! detections do not give; under the bicycle model with a constant steering angle the motion over a
//! step is again a constant-curvature arc, so CTRA is the same kinematics parameterised by the
//! observable yaw rate. The position is integrated exactly (closed form, or its power series when
//! `|ω·dt|` < [`SERIES_LIMIT`], so ω → 0 is smooth and never divides by zero).
//!
//! ## Angles
//! Heading residuals and innovations are wrapped to (−π, π] and sigma-point headings are averaged
//! circularly, so a track crossing ±π stays continuous.
//!
//! Nothing here panics on bad data: detections, configs and time steps are validated and give a
//! [`TrackingError`] naming the record and field.

mod config;
mod ctra;
mod error;
mod filter;
mod ukf;

pub use config::UkfConfig;
pub use ctra::{CtraState, SERIES_LIMIT, ctra_from_tracked, ctra_step, propagate, tracked_from_ctra};
pub use error::TrackingError;
pub use filter::{GRID_TOLERANCE, filter_detections, propagate_with_covariance, try_propagate};
pub use ukf::{Detection, Ukf};

/// Re-exported for convenience: the scene types this crate produces.
pub use actorcast_scene::{StateCovariance, TrackedState};

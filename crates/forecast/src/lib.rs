//! # actorcast-forecast
//!
//! The onboard forecaster (Djuric et al. 2020, §3: the predictor runs on the vehicle, on the
//! tracker's output at 10 Hz): live tracker frames in, forecasts for every actor out.
//!
//! A [`Forecaster`] holds a map and any [`actorcast_scene::Predictor`] (a trained
//! `actorcast_zoo::TrainedModel`, or a baseline of `actorcast-baselines`), takes one
//! [`TrackerFrame`] at a time, keeps each actor's last K states, and returns a [`FrameForecast`]:
//! for every vehicle of the frame its H future positions in world coordinates with σ (calibrated
//! when the model has a calibration), plus the actors it skipped and why ([`SkipReason`]). No
//! ground truth is on this path: predictors see [`actorcast_scene::PredictorInput`]s, the same type
//! offline samples carry beside their labels, so a model forecasts live exactly as it was scored.
//!
//! ```
//! use std::sync::Arc;
//! use actorcast_baselines::UkfBaseline;
//! use actorcast_forecast::{Forecaster, ForecasterConfig, TrackedActor, TrackerFrame};
//! use actorcast_scene::{ActorClass, DVec2, Map, TrackedState};
//!
//! let mut forecaster = Forecaster::new(Arc::new(Map::empty()), UkfBaseline::default(), ForecasterConfig::default())?;
//! for k in 0..3 {
//!     let t = 0.1 * k as f64;
//!     let car = TrackedState {
//!         t,
//!         position: DVec2::new(10.0 * t, 0.0),
//!         velocity: DVec2::new(10.0, 0.0),
//!         acceleration: DVec2::ZERO,
//!         heading: 0.0,
//!         yaw_rate: 0.0,
//!         length: 4.5,
//!         width: 1.9,
//!         covariance: None,
//!     };
//!     let frame = TrackerFrame { t, actors: vec![TrackedActor { id: 7, class: ActorClass::Vehicle, state: car }] };
//!     let out = forecaster.push(&frame)?;
//!     // 30 points at 10 Hz: 3 s ahead, world coordinates.
//!     let last = out.forecasts[0].points_world[29];
//!     assert!((last.x - (10.0 * t + 30.0)).abs() < 1e-6);
//! }
//! # Ok::<(), actorcast_forecast::ForecastError>(())
//! ```
//!
//! `examples/downstream.rs` is a program a downstream crate can copy: it trains nothing, loads a
//! model directory when given one (else uses the lane follower), replays a simulated scene frame by
//! frame and prints each frame's latency.

mod forecaster;
mod frame;
pub mod synthetic;

pub use forecaster::{Forecast, ForecastError, Forecaster, ForecasterConfig, FrameForecast, SkipReason, Skipped};
pub use frame::{TrackedActor, TrackerFrame};

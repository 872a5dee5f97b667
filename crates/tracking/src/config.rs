use serde::{Deserialize, Serialize};

use crate::error::TrackingError;

/// Noise model and tuning of the unscented Kalman filter. Every field has a documented default
/// ([`UkfConfig::default`]); a config file may give any subset (`#[serde(default)]`).
///
/// Units: metres, radians, seconds. All σ are standard deviations (not variances).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UkfConfig {
    /// Process noise: σ of the longitudinal jerk (white, piecewise constant over a step), m/s³.
    /// Default 3.0: urban braking onsets of a passenger car reach 2–5 m/s³ (the braking-turn test
    /// scenario peaks at 4 m/s³); smaller values lag behind the speed while braking.
    pub jerk_sigma: f64,
    /// Process noise: σ of the yaw acceleration (white, piecewise constant over a step), rad/s².
    /// Default 0.6: entering a 90° urban turn ramps the yaw rate from 0 to ≈ 0.8 rad/s in ≈ 1–2 s.
    pub yaw_accel_sigma: f64,
    /// Measurement noise: σ of each detected centroid coordinate, m. Default 0.2 (lidar-grade detector).
    pub position_sigma: f64,
    /// Measurement noise: σ of the detected box heading, rad. Default 2° = 0.0349 rad.
    pub heading_sigma: f64,
    /// Measurement noise: σ of a detected speed (radar / detector velocity head), m/s. Default
    /// `Some(0.5)`. `None` ignores detection speeds entirely (initialisation and updates).
    pub speed_sigma: Option<f64>,
    /// Initial σ of the speed when the first detection carries none, m/s. Default 10.0 (any urban
    /// speed): the second detection then fixes the speed, i.e. an implicit two-point initialisation.
    pub init_speed_sigma: f64,
    /// Initial σ of the longitudinal acceleration, m/s². Default 3.0 (acceleration is assumed 0).
    pub init_accel_sigma: f64,
    /// Initial σ of the yaw rate, rad/s. Default 0.5 (yaw rate is assumed 0).
    pub init_yaw_rate_sigma: f64,
    /// Missed detections the track coasts through (predict only) before it is dropped. Default 5
    /// (0.5 s at 10 Hz).
    pub max_coast: usize,
    /// Scaled unscented transform spread α (Wan & van der Merwe 2000). Default 1.0.
    ///
    /// With α = 1, κ = 0 the sigma points sit at ±√6 σ and all weights are non-negative (W₀ᵐ = 0,
    /// W₀ᶜ = 2), so the predicted covariance is a sum of positive semi-definite terms; the tiny
    /// α = 10⁻³ often quoted gives W₀ = −10⁶-scale weights that wreck the circular heading mean.
    pub alpha: f64,
    /// Prior-distribution parameter β. Default 2.0 (optimal for Gaussian priors).
    pub beta: f64,
    /// Secondary scaling κ. Default 0.0.
    pub kappa: f64,
}

impl Default for UkfConfig {
    fn default() -> Self {
        Self {
            jerk_sigma: 3.0,
            yaw_accel_sigma: 0.6,
            position_sigma: 0.2,
            heading_sigma: 2f64.to_radians(),
            speed_sigma: Some(0.5),
            init_speed_sigma: 10.0,
            init_accel_sigma: 3.0,
            init_yaw_rate_sigma: 0.5,
            max_coast: 5,
            alpha: 1.0,
            beta: 2.0,
            kappa: 0.0,
        }
    }
}

impl UkfConfig {
    /// Checks every σ is finite and positive and the unscented-transform parameters are usable
    /// (α > 0, n + λ = α²(n + κ) > 0 with n = 6).
    pub fn validate(&self) -> Result<(), TrackingError> {
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(TrackingError::Config { field, reason: format!("{v} is not a positive finite number") })
            }
        };
        positive("jerk_sigma", self.jerk_sigma)?;
        positive("yaw_accel_sigma", self.yaw_accel_sigma)?;
        positive("position_sigma", self.position_sigma)?;
        positive("heading_sigma", self.heading_sigma)?;
        if let Some(s) = self.speed_sigma {
            positive("speed_sigma", s)?;
        }
        positive("init_speed_sigma", self.init_speed_sigma)?;
        positive("init_accel_sigma", self.init_accel_sigma)?;
        positive("init_yaw_rate_sigma", self.init_yaw_rate_sigma)?;
        positive("alpha", self.alpha)?;
        if !self.beta.is_finite() {
            return Err(TrackingError::Config { field: "beta", reason: format!("{} is not finite", self.beta) });
        }
        if !self.kappa.is_finite() || self.alpha * self.alpha * (crate::ctra::N as f64 + self.kappa) <= 0.0 {
            return Err(TrackingError::Config {
                field: "kappa", reason: format!("{} makes α²(n + κ) non-positive (n = 6)", self.kappa)
            });
        }
        Ok(())
    }
}

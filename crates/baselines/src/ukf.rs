use actorcast_scene::{DVec2, PredictError, Prediction, Predictor, PredictorInput, Scene, TrackedState};
use actorcast_tracking::{CtraState, ctra_from_tracked, ctra_step, propagate};
use serde::{Deserialize, Serialize};

/// Settings of the UKF baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UkfBaselineConfig {
    /// H for samples without a ground-truth future (default 30).
    pub horizon: usize,
    /// Stop instead of reversing when a negative acceleration brings the speed to zero (default
    /// `false`: the tracker's CTRA model as is, the paper's "forward propagating estimated states").
    pub stop_at_zero_speed: bool,
}

impl Default for UkfBaselineConfig {
    fn default() -> Self {
        Self { horizon: 30, stop_at_zero_speed: false }
    }
}

/// "UKF" (§4 Baselines 1): forward propagation of the tracked state with the tracker's CTRA model
/// ([`actorcast_tracking::propagate`]), positions converted to the sample's actor frame. No σ̂.
#[derive(Debug, Clone, Default)]
pub struct UkfBaseline {
    /// Settings.
    pub config: UkfBaselineConfig,
}

impl UkfBaseline {
    /// A baseline with these settings.
    pub fn new(config: UkfBaselineConfig) -> Self {
        Self { config }
    }

    /// Predicts one input with grid step `dt` ([`UkfBaselineConfig::horizon`] points).
    pub fn predict_one(&self, sample: &PredictorInput, dt: f64) -> Prediction {
        let h = self.config.horizon;
        let points = if self.config.stop_at_zero_speed {
            propagate_stopping(&sample.current, h, dt).into_iter().map(|p| sample.frame.to_actor(p)).collect()
        } else {
            propagate(&sample.current, h, dt).iter().map(|s| sample.frame.to_actor(s.position)).collect()
        };
        Prediction { points, sigma: None, sigma_along_cross: None }
    }
}

/// CTRA propagation that stops (speed 0, position held) once the speed would change sign under a
/// constant acceleration opposing the motion.
pub(crate) fn propagate_stopping(state: &TrackedState, steps: usize, dt: f64) -> Vec<DVec2> {
    let mut s: CtraState = ctra_from_tracked(state);
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        if s.speed * s.accel < 0.0 && (s.speed + s.accel * dt) * s.speed <= 0.0 {
            // Stops within this step: travel v²/(2|a|) along the current arc, then hold.
            let t_stop = (-s.speed / s.accel).clamp(0.0, dt);
            s = ctra_step(&s, t_stop);
            s.speed = 0.0;
            s.accel = 0.0;
            s.yaw_rate = 0.0;
        } else {
            s = ctra_step(&s, dt);
        }
        out.push(s.position());
    }
    out
}

impl Predictor for UkfBaseline {
    fn name(&self) -> &str {
        "UKF"
    }

    fn predict(&self, scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        Ok(inputs.iter().map(|s| self.predict_one(s, scene.grid.dt)).collect())
    }
}

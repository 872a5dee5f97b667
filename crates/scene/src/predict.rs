use glam::DVec2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::sample::Sample;
use crate::scene::Scene;

/// A predicted trajectory for one sample: H positions in the sample's actor frame at
/// t_{j+1} … t_{j+H}, and optionally a standard deviation per point (the σ̂ of the half-normal
/// displacement model, Eq. 5, metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Predicted positions, actor frame, metres.
    pub points: Vec<DVec2>,
    /// Per-point σ̂, metres, when the method predicts uncertainty.
    pub sigma: Option<Vec<f64>>,
}

impl Prediction {
    /// Checks shape (H points, H σ̂) and that every number is finite and σ̂ positive.
    pub fn validate(&self, horizon: usize) -> Result<(), PredictError> {
        if self.points.len() != horizon {
            return Err(PredictError::new(format!("prediction has {} points, expected H = {horizon}", self.points.len())));
        }
        if let Some(h) = self.points.iter().position(|p| !p.is_finite()) {
            return Err(PredictError::new(format!("prediction point {h} is not finite ({:?})", self.points[h])));
        }
        if let Some(s) = &self.sigma {
            if s.len() != horizon {
                return Err(PredictError::new(format!("prediction has {} sigmas, expected H = {horizon}", s.len())));
            }
            if let Some(h) = s.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(PredictError::new(format!("prediction sigma {h} = {} is not a positive finite number", s[h])));
            }
        }
        Ok(())
    }
}

/// Why a predictor could not predict.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{0}")]
pub struct PredictError(pub String);

impl PredictError {
    /// An error with this message.
    pub fn new(msg: impl Into<String>) -> Self {
        Self(msg.into())
    }
}

/// The seam shared by baselines and learned models: samples of one scene in, one prediction per
/// sample out, in the same order. Implementations may batch internally.
pub trait Predictor: Send + Sync {
    /// Display name, e.g. `UKF`, `Linear`, `Lane-assoc (oracle)`, `MobileNet-v2 LSTM (Eq. 5)`.
    fn name(&self) -> &str;

    /// Predicts every sample (all from `scene`).
    fn predict(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError>;
}

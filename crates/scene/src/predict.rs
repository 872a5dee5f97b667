use std::sync::Arc;

use glam::DVec2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::sample::{PredictorInput, Sample};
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

/// The seam shared by baselines and learned models: the inputs of one scene in (what each actor
/// shows at its t_j, no future), one prediction per input out, in the same order. Implementations
/// may batch internally.
///
/// Offline, [`Predictor::predict_samples`] predicts labelled [`Sample`]s; online, a forecaster
/// builds [`PredictorInput`]s from live tracker frames and calls [`Predictor::predict`] directly,
/// so the same implementation serves both with no ground truth on the online path.
pub trait Predictor: Send + Sync {
    /// Display name, e.g. `UKF`, `Linear`, `Lane-assoc (oracle)`, `MobileNet-v2 LSTM (Eq. 5)`.
    fn name(&self) -> &str;

    /// Predicts every input (all from `scene`; the scene may hold only the past of t_j).
    fn predict(&self, scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError>;

    /// Predicts labelled samples (offline evaluation). The default predicts their inputs; only a
    /// method that reads the labels (an oracle, for analysis) overrides it.
    fn predict_samples(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError> {
        self.predict(scene, &Sample::inputs(samples))
    }

    /// Whether [`Predictor::predict`] works without labels (false for an oracle): what an online
    /// forecaster checks before accepting a predictor.
    fn is_causal(&self) -> bool {
        true
    }

    /// How many states of history K the predictor reads (t_{j−K+1} … t_j: the actor's own and, in
    /// a raster, the other actors' boxes): 1 for the baselines, the raster's K for a learned model
    /// (§3.1.1: K = 1 or 5). An online forecaster keeps at least this many frames.
    fn history(&self) -> usize {
        1
    }
}

/// `impl Predictor for $ptr<P>`, forwarding every method to the pointee.
macro_rules! forward_predictor {
    ($ptr:ident) => {
        /// Forwards to the pointee, so a boxed or shared predictor is a predictor.
        impl<P: Predictor + ?Sized> Predictor for $ptr<P> {
            fn name(&self) -> &str {
                (**self).name()
            }

            fn predict(&self, scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
                (**self).predict(scene, inputs)
            }

            fn predict_samples(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError> {
                (**self).predict_samples(scene, samples)
            }

            fn is_causal(&self) -> bool {
                (**self).is_causal()
            }

            fn history(&self) -> usize {
                (**self).history()
            }
        }
    };
}

forward_predictor!(Box);
forward_predictor!(Arc);

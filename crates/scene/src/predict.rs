use std::sync::Arc;

use glam::DVec2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::sample::{PredictorInput, Sample};
use crate::scene::Scene;

/// A predicted trajectory for one sample: H positions in the sample's actor frame at
/// t_{j+1} … t_{j+H}, and optionally a standard deviation per point (the σ̂ of the half-normal
/// displacement model, Eq. 5, metres).
///
/// A model with along/cross-track σ (beyond the paper) also fills [`Prediction::sigma_along_cross`]:
/// per step, the standard deviations of a 2-D Gaussian error along and across its own direction of
/// travel ([`travel_directions`]). It then sets `sigma` to the radial-equivalent isotropic scale
/// √(σ_along² + σ_cross²) ([`AlongCrossSigma::radial`]): the half-normal σ with the same mean squared
/// displacement E[d²], so every consumer of `sigma` (reliability, calibration, logs, the forecaster)
/// keeps working unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Predicted positions, actor frame, metres.
    pub points: Vec<DVec2>,
    /// Per-point σ̂, metres, when the method predicts uncertainty.
    pub sigma: Option<Vec<f64>>,
    /// Per-point σ along / across the predicted direction of travel, metres, when the method predicts
    /// them (absent in JSON written before the field existed, and for every isotropic method).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_along_cross: Option<Vec<AlongCrossSigma>>,
}

/// The standard deviations of one predicted point's error along and across the predicted direction of
/// travel at that step ([`travel_directions`]), metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AlongCrossSigma {
    /// σ along the direction of travel (longitudinal: timing, speed).
    pub along: f64,
    /// σ across it (lateral: lane position, turn or not).
    pub cross: f64,
}

impl AlongCrossSigma {
    /// The radial-equivalent isotropic scale √(σ_along² + σ_cross²): E[d²] of the 2-D Gaussian, i.e. the
    /// half-normal σ (Eq. 5) with the same mean squared displacement.
    pub fn radial(self) -> f64 {
        self.along.hypot(self.cross)
    }

    /// Both scaled by `factor` (e.g. a recalibration of the radial σ̂ that keeps the ratio).
    pub fn scaled(self, factor: f64) -> Self {
        Self { along: self.along * factor, cross: self.cross * factor }
    }
}

/// A tangent step shorter than this (metres per 0.1 s step, i.e. below 0.5 m/s) is degenerate and
/// keeps the previous step's direction (see [`travel_directions`]).
pub const TANGENT_MIN_STEP_M: f64 = 0.05;

/// The predicted direction of travel at every step of `points` (actor frame), as unit vectors.
///
/// Causal and label-free, so it exists at inference time: the direction at step h is the trajectory's
/// own tangent from point h − 1 to point h (point −1 is the actor's origin). A tangent shorter than
/// [`TANGENT_MIN_STEP_M`] (a stopped or nearly stopped actor, where it would be noise) keeps the
/// direction of the step before, and before step 0 that is the actor frame's x axis (its heading at
/// t_j). The learned along/cross-track σ are defined in these directions, both in training (`zoo`'s
/// loss) and in evaluation (`metrics`' per-direction reliability).
pub fn travel_directions(points: &[DVec2]) -> Vec<DVec2> {
    let mut prev_point = DVec2::ZERO;
    let mut dir = DVec2::X;
    points
        .iter()
        .map(|&p| {
            let d = p - prev_point;
            let n = d.length();
            if n.is_finite() && n >= TANGENT_MIN_STEP_M {
                dir = d / n;
            }
            prev_point = p;
            dir
        })
        .collect()
}

/// The residual `truth − pred` split into its components (along, cross) along and across the unit
/// `direction` (signed: along > 0 when the truth is ahead of the predicted point, cross > 0 when it
/// is to its left); along² + cross² = d².
pub fn along_cross_error(pred: DVec2, truth: DVec2, direction: DVec2) -> (f64, f64) {
    let e = truth - pred;
    (e.dot(direction), direction.perp_dot(e))
}

impl Prediction {
    /// A prediction of these points and optional σ̂ (no along/cross-track σ).
    pub fn new(points: Vec<DVec2>, sigma: Option<Vec<f64>>) -> Self {
        Self { points, sigma, sigma_along_cross: None }
    }

    /// A prediction with along/cross-track σ; `sigma` becomes their radial-equivalent scale
    /// ([`AlongCrossSigma::radial`]).
    pub fn with_along_cross(points: Vec<DVec2>, sigma_along_cross: Vec<AlongCrossSigma>) -> Self {
        let sigma = sigma_along_cross.iter().map(|s| s.radial()).collect();
        Self { points, sigma: Some(sigma), sigma_along_cross: Some(sigma_along_cross) }
    }

    /// Checks shape (H points, H σ̂, H along/cross-track pairs) and that every number is finite and
    /// every σ positive; along/cross-track σ need `sigma` too.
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
        if let Some(ac) = &self.sigma_along_cross {
            if self.sigma.is_none() {
                return Err(PredictError::new("prediction has sigma_along_cross but no sigma (set it to their radial scale)"));
            }
            if ac.len() != horizon {
                return Err(PredictError::new(format!("prediction has {} sigma_along_cross pairs, expected H = {horizon}", ac.len())));
            }
            for (h, s) in ac.iter().enumerate() {
                for (field, v) in [("along", s.along), ("cross", s.cross)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(PredictError::new(format!(
                            "prediction sigma_along_cross {h}.{field} = {v} is not a positive finite number"
                        )));
                    }
                }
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn travel_directions_follow_the_tangent_and_carry_over_degenerate_steps() {
        // Step 0: 1 m ahead → +x. Step 1: 1 m left → +y. Step 2: 1 cm (degenerate) → keeps +y.
        // Step 3: back along −x.
        let pts = [DVec2::new(1.0, 0.0), DVec2::new(1.0, 1.0), DVec2::new(1.01, 1.0), DVec2::new(0.0, 1.0)];
        let d = travel_directions(&pts);
        assert_eq!(d, vec![DVec2::X, DVec2::Y, DVec2::Y, DVec2::NEG_X]);
        // A stopped actor: the actor frame's x axis throughout.
        assert_eq!(travel_directions(&[DVec2::ZERO; 3]), vec![DVec2::X; 3]);
        // A 3-4-5 tangent.
        let d = travel_directions(&[DVec2::new(3.0, 4.0)]);
        assert!((d[0] - DVec2::new(0.6, 0.8)).length() < 1e-12);
    }

    #[test]
    fn along_cross_error_is_signed_and_splits_the_displacement() {
        // Truth 3 m ahead and 4 m to the left of the prediction, travelling along +x.
        assert_eq!(along_cross_error(DVec2::ZERO, DVec2::new(3.0, 4.0), DVec2::X), (3.0, 4.0));
        // Travelling along +y: ahead is +y, left is −x.
        assert_eq!(along_cross_error(DVec2::ZERO, DVec2::new(3.0, 4.0), DVec2::Y), (4.0, -3.0));
    }

    #[test]
    fn along_cross_sigma_is_validated_and_sets_the_radial_sigma() {
        let p = Prediction::with_along_cross(vec![DVec2::X; 2], vec![AlongCrossSigma { along: 3.0, cross: 4.0 }; 2]);
        assert_eq!(p.sigma, Some(vec![5.0, 5.0]));
        p.validate(2).unwrap();
        let mut bad = p.clone();
        bad.sigma_along_cross.as_mut().unwrap()[1].cross = 0.0;
        let e = bad.validate(2).unwrap_err().to_string();
        assert!(e.contains("sigma_along_cross 1.cross") && e.contains("positive"), "{e}");
        let mut bad = p.clone();
        bad.sigma_along_cross.as_mut().unwrap()[0].along = f64::NAN;
        assert!(bad.validate(2).unwrap_err().to_string().contains("sigma_along_cross 0.along"));
        let mut bad = p.clone();
        bad.sigma_along_cross.as_mut().unwrap().pop();
        assert!(bad.validate(2).unwrap_err().to_string().contains("1 sigma_along_cross pairs, expected H = 2"));
        let bad = Prediction { sigma: None, ..p.clone() };
        assert!(bad.validate(2).unwrap_err().to_string().contains("no sigma"));
    }

    #[test]
    fn prediction_json_without_along_cross_still_loads() {
        let old: Prediction = serde_json::from_str(r#"{"points":[{"x":1.0,"y":2.0}],"sigma":[0.5]}"#)
            .or_else(|_| serde_json::from_str(r#"{"points":[[1.0,2.0]],"sigma":[0.5]}"#))
            .unwrap();
        assert_eq!(old, Prediction::new(vec![DVec2::new(1.0, 2.0)], Some(vec![0.5])));
        // Isotropic predictions write no new key; along/cross ones round-trip.
        assert!(!serde_json::to_string(&old).unwrap().contains("sigma_along_cross"));
        let p = Prediction::with_along_cross(vec![DVec2::X], vec![AlongCrossSigma { along: 1.0, cross: 0.25 }]);
        let back: Prediction = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }
}

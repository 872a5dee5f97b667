//! Helpers shared by the calibration test binaries.
#![allow(dead_code)]

use actorcast_scene::{DVec2, PredictError, Prediction, Predictor, PredictorInput, Scene, SceneError};

/// Predicts zeros with σ̂ = 1 at both of its two steps.
pub struct Fixed;

impl Predictor for Fixed {
    fn name(&self) -> &str {
        "Fixed"
    }
    fn predict(&self, _scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        Ok(inputs
            .iter()
            .map(|_| Prediction { points: vec![DVec2::ZERO; 2], sigma: Some(vec![1.0, 1.0]), sigma_along_cross: None })
            .collect())
    }
}

/// The field a scene error names (panics on other errors).
pub fn field_of(e: SceneError) -> &'static str {
    match e {
        SceneError::Invalid { field, .. } | SceneError::NonFinite { field, .. } => field,
        other => panic!("{other}"),
    }
}

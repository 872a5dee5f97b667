//! [`Calibrated`]: any [`Predictor`] with its σ̂ mapped through a [`SigmaCalibration`] (the actor's
//! covariates computed from the scene where the map uses them).

use crate::calibration::SigmaCalibration;
use crate::predict::{PredictError, Prediction, Predictor};
use crate::sample::{PredictorInput, Sample};
use crate::scene::Scene;

/// Any [`Predictor`] with its σ̂ recalibrated: predictions are the inner predictor's with
/// [`SigmaCalibration::apply`] on each (positions unchanged; predictions without σ̂ pass through).
#[derive(Debug, Clone)]
pub struct Calibrated<P> {
    inner: P,
    calibration: SigmaCalibration,
    name: String,
}

impl<P: Predictor> Calibrated<P> {
    /// Wraps `inner`; the name is the inner one with ` (recalibrated)` appended.
    pub fn new(inner: P, calibration: SigmaCalibration) -> Self {
        let name = format!("{} (recalibrated)", inner.name());
        Self { inner, calibration, name }
    }

    /// Renames it (the [`Predictor::name`]).
    pub fn with_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// The wrapped predictor (raw σ̂).
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The calibration applied.
    pub fn calibration(&self) -> &SigmaCalibration {
        &self.calibration
    }

    /// The wrapped predictor, consumed.
    pub fn into_inner(self) -> P {
        self.inner
    }
}

impl<P: Predictor> Calibrated<P> {
    /// Maps the σ̂ of `preds` (one per input of `scene`, in order) through the calibration.
    fn apply_all<'a>(
        &self,
        scene: &Scene,
        mut preds: Vec<Prediction>,
        inputs: impl Iterator<Item = &'a PredictorInput>,
    ) -> Result<Vec<Prediction>, PredictError> {
        for (p, s) in preds.iter_mut().zip(inputs) {
            self.calibration.apply_in(scene, s, p).map_err(|e| {
                PredictError::new(format!("{}: scene {} track {} step {}: {e}", self.name, scene.id, s.track_index, s.step))
            })?;
        }
        Ok(preds)
    }
}

impl<P: Predictor> Predictor for Calibrated<P> {
    fn name(&self) -> &str {
        &self.name
    }

    fn predict(&self, scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        self.apply_all(scene, self.inner.predict(scene, inputs)?, inputs.iter())
    }

    fn predict_samples(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError> {
        self.apply_all(scene, self.inner.predict_samples(scene, samples)?, samples.iter().map(|s| &s.input))
    }

    fn is_causal(&self) -> bool {
        self.inner.is_causal()
    }

    fn history(&self) -> usize {
        self.inner.history()
    }
}

//! The calibration's JSON file (`calibration.json` in a model directory): [`SigmaCalibration::save`],
//! [`SigmaCalibration::load`] and [`SigmaCalibration::from_json`], every number validated.

use std::path::Path;

use serde::Deserialize;

use super::{CalibrationMethod, SigmaCalibration, StepCalibration};
use crate::covariates::CovariateModel;
use crate::error::{SceneError, invalid};

/// The unvalidated file contents.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCalibration {
    version: u32,
    #[serde(default)]
    method: Option<CalibrationMethod>,
    steps: Vec<StepCalibration>,
    #[serde(default)]
    covariates: Option<CovariateModel>,
}

impl SigmaCalibration {
    /// Writes the calibration as pretty JSON to `path`, atomically (a temporary file beside it, then a
    /// rename), so a reader never sees half a file.
    pub fn save(&self, path: &Path) -> Result<(), SceneError> {
        let json =
            serde_json::to_vec_pretty(self).map_err(|e| invalid(path.display().to_string(), "file", format!("encoding JSON: {e}")))?;
        Ok(crate::io::write_atomic(path, &json)?)
    }

    /// Reads and validates a calibration saved by [`SigmaCalibration::save`]. Errors name the file and
    /// the field (a JSON error names the field and its line and column).
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| invalid(file.clone(), "file", format!("reading: {e}")))?;
        Self::from_json(&text).map_err(|e| match e {
            SceneError::Invalid { record, field, reason } => SceneError::Invalid { record: format!("{file}: {record}"), field, reason },
            SceneError::NonFinite { record, field, value } => SceneError::NonFinite { record: format!("{file}: {record}"), field, value },
            other => other,
        })
    }

    /// Parses and validates the JSON of [`SigmaCalibration::save`].
    pub fn from_json(text: &str) -> Result<Self, SceneError> {
        let raw: RawCalibration = serde_json::from_str(text).map_err(|e| invalid("sigma calibration", "json", e.to_string()))?;
        let cal = Self { version: raw.version, method: raw.method, steps: raw.steps, covariates: raw.covariates };
        cal.validate("sigma calibration")?;
        Ok(cal)
    }
}

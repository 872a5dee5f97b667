use std::path::PathBuf;

use thiserror::Error;

/// Every way a baseline can fail to fit, load or save. Messages name the file and field.
#[derive(Debug, Error)]
pub enum BaselineError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A model file is not valid JSON for the expected type.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A model file or config holds a value outside its allowed range.
    #[error("{record}: field `{field}` is invalid: {reason}")]
    Invalid {
        /// The file or config (e.g. `linear.json`, `lane-assoc config`).
        record: String,
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// Fitting failed (no samples, mismatched horizons, non-finite data).
    #[error("fit: {0}")]
    Fit(String),
}

/// A failed [`actorcast_scene::write_atomic`], as the I/O error of its file.
impl From<actorcast_scene::WriteError> for BaselineError {
    fn from(e: actorcast_scene::WriteError) -> Self {
        BaselineError::Io { path: e.path, source: e.source }
    }
}

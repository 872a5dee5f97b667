use std::path::PathBuf;

use thiserror::Error;

/// Every way an evaluation can be rejected. Messages name the method, the sample and the field.
#[derive(Debug, Error)]
pub enum MetricsError {
    /// A prediction failed validation (wrong length, NaN / infinite point, non-positive σ̂).
    #[error("method `{method}`, sample {sample} (actor {actor}, step {step}): {reason}")]
    InvalidPrediction {
        /// The method's name.
        method: String,
        /// Index of the sample in the slice passed to [`crate::Evaluation::evaluate`].
        sample: usize,
        /// The sample's actor id.
        actor: u64,
        /// The sample's grid step j.
        step: usize,
        /// What is wrong, naming the horizon step.
        reason: String,
    },
    /// Inputs that do not fit together (lengths, horizons, unknown methods, mismatched pairs).
    #[error("{0}")]
    Mismatch(String),
    /// A configuration value outside its allowed range.
    #[error("metrics config: field `{field}` is invalid: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// JSON (de)serialisation failed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// Drawing a plot failed.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// The drawing backend's message.
        reason: String,
    },
}

/// A failed [`actorcast_scene::write_atomic`], as the I/O error of its file.
impl From<actorcast_scene::WriteError> for MetricsError {
    fn from(e: actorcast_scene::WriteError) -> Self {
        MetricsError::Io { path: e.path, source: e.source }
    }
}

use std::path::PathBuf;

use thiserror::Error;

/// Every way the zoo can fail. Messages name the file, record or field at fault.
#[derive(Debug, Error)]
pub enum ZooError {
    /// A configuration field is out of range.
    #[error("{record}: field `{field}` is invalid: {reason}")]
    Config {
        /// The config, e.g. `model config` or a file path.
        record: String,
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {what}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done (`reading`, `writing`, `renaming` …).
        what: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON file could not be parsed or written.
    #[error("{path}: JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error (with line and column).
        source: serde_json::Error,
    },
    /// A weight or optimizer record could not be read, written or applied.
    #[error("{path}: burn record: {reason}")]
    Record {
        /// The record file.
        path: PathBuf,
        /// burn's message.
        reason: String,
    },
    /// The rasterizer refused a batch.
    #[error("rasterizing scene {scene}: {source}")]
    Raster {
        /// The scene id.
        scene: String,
        /// The rasterizer's error.
        source: actorcast_raster::RasterError,
    },
    /// A data set is unusable (empty, a sample referring to a missing scene, wrong horizon …).
    #[error("data set `{name}`: {reason}")]
    Data {
        /// Which data set (`train`, `val`, …).
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// A predictor input lacks what the model reads (e.g. fewer past states than its state input's
    /// `state_history`); the message names the actor and step.
    #[error("input: {0}")]
    Input(String),
    /// A tensor came back with the wrong shape or non-finite numbers.
    #[error("model output: {0}")]
    Output(String),
    /// The requested device is not compiled in or not usable.
    #[error("device: {0}")]
    Device(String),
    /// A collective between the ranks of a multi-process job failed or timed out; the message names
    /// the rank, the operation and why.
    #[error("collective: {0}")]
    Collective(String),
    /// Training was stopped (by the progress callback or a worker failure).
    #[error("training interrupted: {0}")]
    Interrupted(String),
}

/// A failed [`actorcast_scene::write_atomic`], as the I/O error of its file.
impl From<actorcast_scene::WriteError> for ZooError {
    fn from(e: actorcast_scene::WriteError) -> Self {
        ZooError::io(e.path, "writing atomically", e.source)
    }
}

impl ZooError {
    pub(crate) fn config(record: impl Into<String>, field: &'static str, reason: impl Into<String>) -> Self {
        ZooError::Config { record: record.into(), field, reason: reason.into() }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, what: &'static str, source: std::io::Error) -> Self {
        ZooError::Io { path: path.into(), what, source }
    }

    pub(crate) fn data(name: impl Into<String>, reason: impl Into<String>) -> Self {
        ZooError::Data { name: name.into(), reason: reason.into() }
    }
}

use std::path::{Path, PathBuf};

use thiserror::Error;

/// Every way reading or writing a dataset file or log can fail.
///
/// Messages always name the file; data errors also name the record (a TFRecord index, a scenario
/// id, an MCAP message, a parquet row) and the field that was rejected.
#[derive(Debug, Error)]
pub enum LogError {
    /// The operating system refused a read or write.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file's contents are malformed or inconsistent.
    #[error("{}: {record}: field `{field}`: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The record, e.g. `record 3` or `record 0 (scenario 637f20cafde22ff8) track 17 step 4`.
        record: String,
        /// The field, e.g. `payload crc`, `tracks.states.center_x`, `position_x`.
        field: String,
        /// Why it is rejected.
        reason: String,
    },
}

impl LogError {
    /// An [`LogError::Invalid`] error.
    pub fn invalid(path: &Path, record: impl Into<String>, field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { path: path.to_path_buf(), record: record.into(), field: field.into(), reason: reason.into() }
    }

    /// An [`LogError::Io`] error.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. } | Self::Invalid { path, .. } => path,
        }
    }

    /// The rejected field, for data errors.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Io { .. } => None,
            Self::Invalid { field, .. } => Some(field),
        }
    }

    /// The rejected record, for data errors.
    pub fn record(&self) -> Option<&str> {
        match self {
            Self::Io { .. } => None,
            Self::Invalid { record, .. } => Some(record),
        }
    }
}

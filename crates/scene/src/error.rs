use thiserror::Error;

/// Every way scene data can be rejected. Messages name the record and the field.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SceneError {
    /// A number that must be finite is NaN or infinite.
    #[error("{record}: field `{field}` is not finite ({value})")]
    NonFinite {
        /// The record, e.g. `track 17 step 4`.
        record: String,
        /// The field, e.g. `position.x`.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A value outside its allowed range.
    #[error("{record}: field `{field}` is invalid: {reason}")]
    Invalid {
        /// The record.
        record: String,
        /// The field.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// A state's time does not sit on the scene's time grid.
    #[error("{record}: field `t` = {t} s is off the {dt} s grid starting at {t0} s")]
    OffGrid {
        /// The record.
        record: String,
        /// The state's time.
        t: f64,
        /// Grid start.
        t0: f64,
        /// Grid step.
        dt: f64,
    },
    /// A lane refers to a lane id that the map does not hold.
    #[error("lane {lane}: field `{field}` refers to unknown lane {target}")]
    UnknownLane {
        /// The referring lane.
        lane: u64,
        /// Which list (`successors`, `predecessors`, `left_neighbors`, `right_neighbors`).
        field: &'static str,
        /// The missing id.
        target: u64,
    },
    /// Two records share an id that must be unique.
    #[error("duplicate {what} id {id}")]
    DuplicateId {
        /// `lane` or `track`.
        what: &'static str,
        /// The repeated id.
        id: u64,
    },
}

/// Checks that `value` is finite, naming `record` and `field` otherwise.
pub(crate) fn finite(record: impl FnOnce() -> String, field: &'static str, value: f64) -> Result<(), SceneError> {
    if value.is_finite() { Ok(()) } else { Err(SceneError::NonFinite { record: record(), field, value }) }
}

/// A [`SceneError::Invalid`] naming the record, field and reason.
pub(crate) fn invalid(record: impl Into<String>, field: &'static str, reason: impl Into<String>) -> SceneError {
    SceneError::Invalid { record: record.into(), field, reason: reason.into() }
}

/// A failed atomic write, as the file error of [`SceneError::Invalid`] (field `file`).
impl From<crate::io::WriteError> for SceneError {
    fn from(e: crate::io::WriteError) -> Self {
        invalid(e.path.display().to_string(), "file", format!("writing atomically: {}", e.source))
    }
}

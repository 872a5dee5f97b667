use thiserror::Error;

/// Every way the tracker rejects its input or gives up. Messages name the record and the field.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TrackingError {
    /// A number that must be finite is NaN or infinite.
    #[error("{record}: field `{field}` is not finite ({value})")]
    NonFinite {
        /// The record, e.g. `detection 17` or `tracked state at t = 3.2 s`.
        record: String,
        /// The field, e.g. `position.x`.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A value outside its allowed range (box size ≤ 0, detection time off the grid, …).
    #[error("{record}: field `{field}` is invalid: {reason}")]
    Invalid {
        /// The record.
        record: String,
        /// The field.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// A time step that is not a finite positive number of seconds.
    #[error("{record}: field `dt` = {dt} s is not a positive finite time step")]
    InvalidDt {
        /// Where the step was given (`predict`, `filter_detections`, …).
        record: String,
        /// The offending step.
        dt: f64,
    },
    /// A [`crate::UkfConfig`] field out of range.
    #[error("UKF config: field `{field}` is invalid: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// A covariance matrix that is not positive definite even after symmetrising and adding jitter
    /// (the filter has diverged or was fed degenerate numbers).
    #[error("{record}: {what} is not positive definite")]
    NotPositiveDefinite {
        /// The step at which it happened.
        record: String,
        /// Which matrix (`state covariance P`, `innovation covariance S`).
        what: &'static str,
    },
    /// The filter state became non-finite (the inputs overflowed `f64`).
    #[error("{record}: filter state diverged (non-finite `{field}`)")]
    Diverged {
        /// The step at which it happened.
        record: String,
        /// The first non-finite state component or `covariance`.
        field: &'static str,
    },
    /// A tracked state given to the tracker failed [`actorcast_scene::TrackedState::validate`].
    #[error("{0}")]
    State(#[from] actorcast_scene::SceneError),
}

/// Checks that `value` is finite, naming `record` and `field` otherwise.
pub(crate) fn finite(record: impl FnOnce() -> String, field: &'static str, value: f64) -> Result<(), TrackingError> {
    if value.is_finite() { Ok(()) } else { Err(TrackingError::NonFinite { record: record(), field, value }) }
}

impl TrackingError {
    /// Prefixes the record with `prefix` (e.g. `detection 17: …`).
    pub(crate) fn at(self, prefix: &str) -> Self {
        use TrackingError::*;
        let p = |r: String| format!("{prefix}: {r}");
        match self {
            NonFinite { record, field, value } => NonFinite { record: p(record), field, value },
            Invalid { record, field, reason } => Invalid { record: p(record), field, reason },
            InvalidDt { record, dt } => InvalidDt { record: p(record), dt },
            NotPositiveDefinite { record, what } => NotPositiveDefinite { record: p(record), what },
            Diverged { record, field } => Diverged { record: p(record), field },
            State(e) => State(e),
            Config { field, reason } => Config { field, reason },
        }
    }
}

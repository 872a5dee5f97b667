use actorcast_scene::{DVec2, Prediction, Sample};
use serde::{Deserialize, Serialize};

/// The three error measures of Table 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ErrorKind {
    /// Displacement error d_{i(j+h)} (Eq. 1): Euclidean distance, metres.
    Displacement,
    /// |along-track error|: the error's component along the ground-truth direction of travel, metres.
    AlongTrack,
    /// |cross-track error|: the error's component across the ground-truth direction, metres.
    CrossTrack,
}

impl ErrorKind {
    /// All three, in Table 1's column order.
    pub const ALL: [ErrorKind; 3] = [ErrorKind::Displacement, ErrorKind::AlongTrack, ErrorKind::CrossTrack];

    /// Human label, as in Table 1.
    pub fn label(self) -> &'static str {
        match self {
            ErrorKind::Displacement => "Displacement",
            ErrorKind::AlongTrack => "Along-track",
            ErrorKind::CrossTrack => "Cross-track",
        }
    }
}

/// Errors of one predicted point against its ground truth, metres (all non-negative).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepErrors {
    /// d = ‖p̂ − p‖ (Eq. 1).
    pub displacement: f64,
    /// |(p̂ − p) · u|, u = unit vector of the ground-truth heading.
    pub along_track: f64,
    /// |(p̂ − p) · n|, n = u rotated +90° (left).
    pub cross_track: f64,
}

impl StepErrors {
    /// The value of one measure.
    pub fn get(&self, kind: ErrorKind) -> f64 {
        match kind {
            ErrorKind::Displacement => self.displacement,
            ErrorKind::AlongTrack => self.along_track,
            ErrorKind::CrossTrack => self.cross_track,
        }
    }
}

/// Errors of a predicted point `pred` against the ground-truth point `truth`, whose ground-truth
/// heading is `truth_heading` (radians, same frame as the points).
///
/// The along/cross decomposition follows Gong et al. (2004), cited by §4 Results: the error vector is
/// projected on the direction of the ground-truth path at that horizon (the tracked heading at
/// t_{j+h}, [`Sample::future_headings`]) and on its normal. Absolute values are returned, as Table 1
/// averages magnitudes (along² + cross² = d²).
pub fn step_errors(pred: DVec2, truth: DVec2, truth_heading: f64) -> StepErrors {
    let e = pred - truth;
    let u = DVec2::from_angle(truth_heading);
    StepErrors { displacement: e.length(), along_track: e.dot(u).abs(), cross_track: e.perp_dot(u).abs() }
}

/// Per-horizon errors of one sample, `per_step[h − 1]` for h = 1 … H.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleErrors {
    /// Errors at t_{j+1} … t_{j+H}.
    pub per_step: Vec<StepErrors>,
}

impl SampleErrors {
    /// The measure averaged over the horizon (one summand of Table 1's numbers).
    pub fn horizon_mean(&self, kind: ErrorKind) -> f64 {
        if self.per_step.is_empty() {
            return 0.0;
        }
        self.per_step.iter().map(|s| s.get(kind)).sum::<f64>() / self.per_step.len() as f64
    }
}

/// Errors of `pred` against `sample`'s ground truth (actor frame). The caller validates the
/// prediction first ([`Prediction::validate`]); extra points beyond the sample's horizon are ignored.
pub fn sample_errors(sample: &Sample, pred: &Prediction) -> SampleErrors {
    let per_step = sample
        .future
        .iter()
        .zip(&sample.future_headings)
        .zip(&pred.points)
        .map(|((&truth, &heading), &p)| step_errors(p, truth, heading))
        .collect();
    SampleErrors { per_step }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_step_errors() {
        // Truth at (10, 0) heading along +x; prediction 3 m ahead and 4 m to the left.
        let e = step_errors(DVec2::new(13.0, 4.0), DVec2::new(10.0, 0.0), 0.0);
        assert!((e.displacement - 5.0).abs() < 1e-12);
        assert!((e.along_track - 3.0).abs() < 1e-12);
        assert!((e.cross_track - 4.0).abs() < 1e-12);
        // Truth heading +90°: the same error vector is 4 m along and 3 m across.
        let e = step_errors(DVec2::new(13.0, 4.0), DVec2::new(10.0, 0.0), std::f64::consts::FRAC_PI_2);
        assert!((e.along_track - 4.0).abs() < 1e-12);
        assert!((e.cross_track - 3.0).abs() < 1e-12);
        // Behind and to the right: magnitudes.
        let e = step_errors(DVec2::new(8.0, -1.0), DVec2::new(10.0, 0.0), 0.0);
        assert!((e.along_track - 2.0).abs() < 1e-12 && (e.cross_track - 1.0).abs() < 1e-12);
        assert!((e.displacement - 5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn horizon_mean_is_the_plain_average() {
        let s = SampleErrors {
            per_step: vec![
                StepErrors { displacement: 1.0, along_track: 0.5, cross_track: 0.0 },
                StepErrors { displacement: 3.0, along_track: 1.5, cross_track: 2.0 },
            ],
        };
        assert_eq!(s.horizon_mean(ErrorKind::Displacement), 2.0);
        assert_eq!(s.horizon_mean(ErrorKind::AlongTrack), 1.0);
        assert_eq!(s.horizon_mean(ErrorKind::CrossTrack), 1.0);
    }
}

use actorcast_scene::{Prediction, Sample};
use serde::{Deserialize, Serialize};

use crate::error::MetricsError;
use crate::errors::sample_errors;

/// Along- and cross-track errors of one actor through an event (Fig. 5): one column per prediction
/// time t_j, one row per horizon step h.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorHeatmap {
    /// The actor.
    pub actor: u64,
    /// Prediction times t_j, seconds from the first one (the figure's x-axis), ascending.
    pub times: Vec<f64>,
    /// Horizon step length, seconds (0.1 at 10 Hz).
    pub dt: f64,
    /// `along_track[j][h − 1]`: |along-track error| at time `times[j]`, horizon h, metres.
    pub along_track: Vec<Vec<f64>>,
    /// `cross_track[j][h − 1]`, metres.
    pub cross_track: Vec<Vec<f64>>,
}

impl ErrorHeatmap {
    /// Builds the heatmap from one actor's samples (any order; sorted by time here) and their
    /// predictions. `dt` is the grid step. Errors: empty input, length mismatch, samples of several
    /// actors, different horizons, or an invalid prediction (named by sample index and horizon step).
    pub fn from_samples(method: &str, samples: &[Sample], predictions: &[Prediction], dt: f64) -> Result<Self, MetricsError> {
        if samples.is_empty() {
            return Err(MetricsError::Mismatch(format!("heatmap for `{method}`: no samples")));
        }
        if samples.len() != predictions.len() {
            return Err(MetricsError::Mismatch(format!(
                "heatmap for `{method}`: {} samples but {} predictions",
                samples.len(),
                predictions.len()
            )));
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(MetricsError::Config { field: "dt", reason: format!("{dt} s is not a positive step") });
        }
        let actor = samples[0].actor;
        let h = samples[0].future.len();
        let mut order: Vec<usize> = (0..samples.len()).collect();
        order.sort_by(|&a, &b| samples[a].t.total_cmp(&samples[b].t));
        let t0 = samples[order[0]].t;
        let mut out = Self { actor, times: Vec::new(), dt, along_track: Vec::new(), cross_track: Vec::new() };
        for i in order {
            let s = &samples[i];
            if s.actor != actor {
                return Err(MetricsError::Mismatch(format!(
                    "heatmap for `{method}`: sample {i} is actor {} but sample 0 is actor {actor}; a heatmap follows one actor",
                    s.actor
                )));
            }
            if s.future.len() != h {
                return Err(MetricsError::Mismatch(format!(
                    "heatmap for `{method}`: sample {i} has horizon {} but sample 0 has {h}",
                    s.future.len()
                )));
            }
            predictions[i].validate(h).map_err(|e| MetricsError::InvalidPrediction {
                method: method.to_string(),
                sample: i,
                actor: s.actor,
                step: s.step,
                reason: e.to_string(),
            })?;
            let e = sample_errors(s, &predictions[i]);
            out.times.push(s.t - t0);
            out.along_track.push(e.per_step.iter().map(|x| x.along_track).collect());
            out.cross_track.push(e.per_step.iter().map(|x| x.cross_track).collect());
        }
        Ok(out)
    }

    /// Number of horizon steps H.
    pub fn horizon(&self) -> usize {
        self.along_track.first().map_or(0, Vec::len)
    }

    /// Largest error in either map (for a shared colour scale).
    pub fn max_error(&self) -> f64 {
        self.along_track.iter().chain(&self.cross_track).flatten().copied().fold(0.0, f64::max)
    }
}

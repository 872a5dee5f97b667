//! Calibration per direction (beyond the paper): the error split along and across the *predicted*
//! direction of travel, each component judged against its own σ.
//!
//! A model with along/cross-track σ ([`actorcast_scene::Prediction::sigma_along_cross`]) predicts a
//! 2-D Gaussian error per step with standard deviations σ_a along and σ_c across its direction of
//! travel. Its signed components e_a, e_c are then N(0, σ_a²) and N(0, σ_c²), so |e_a| / σ_a and
//! |e_c| / σ_c are half-normal with scale 1, and the reliability diagrams, calibration error,
//! sharpness and 68 % / 95 % coverage of [`CalibrationStats`] apply to each direction exactly.
//!
//! **Direction: the model's own.** The split uses the prediction's own tangent at step h
//! ([`actorcast_scene::travel_directions`]), the frame its σ are defined in and the one a planner
//! consumes (it has no ground truth). Table 1's along/cross-track *errors* ([`crate::step_errors`])
//! use the ground-truth heading instead, as Gong et al. (2004); the two agree wherever the prediction's
//! heading is right and differ by the heading error otherwise.
//!
//! **Isotropic methods.** A method with one σ̂ per step gets the same statistics with the σ its
//! isotropic error model implies in every direction, σ̂ / √2 (the isotropic 2-D Gaussian with
//! E[d²] = σ̂², the same radial scale an along/cross model reports as its `sigma`), so the two kinds
//! compare per direction on the same footing. [`AlongCrossReport::sigma_source`] says which.
//!
//! **NLL** per direction is the 1-D Gaussian negative log-likelihood of the signed component,
//! log σ + ½ log 2π + e²/(2σ²) (the half-normal NLL of |e| + log 2), so NLL_along + NLL_cross is the 2-D
//! Gaussian NLL of the error vector (the along/cross training loss + log 2π).

use actorcast_scene::{Prediction, Sample, along_cross_error, travel_directions};
use serde::{Deserialize, Serialize};

use crate::calibration::{CalibrationReport, CalibrationStats};
use crate::error::MetricsError;
use crate::reliability::ReliabilityDiagram;
use crate::womd::check_pair;

const CONTEXT: &str = "AlongCrossStats";

/// Where a method's per-direction σ come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SigmaSource {
    /// The method predicts σ_along and σ_cross ([`Prediction::sigma_along_cross`]).
    Predicted,
    /// The method predicts one σ̂; each direction gets σ̂ / √2.
    Isotropic,
}

impl SigmaSource {
    /// The source of `pred`'s per-direction σ (`None` without any σ).
    pub fn of(pred: &Prediction) -> Option<Self> {
        match (&pred.sigma_along_cross, &pred.sigma) {
            (Some(_), _) => Some(SigmaSource::Predicted),
            (None, Some(_)) => Some(SigmaSource::Isotropic),
            (None, None) => None,
        }
    }

    /// `predicted` or `isotropic σ̂/√2`.
    pub fn label(self) -> &'static str {
        match self {
            SigmaSource::Predicted => "predicted",
            SigmaSource::Isotropic => "isotropic σ̂/√2",
        }
    }
}

/// The per-step (σ_along, σ_cross) of a prediction: its own, or σ̂/√2 for both (none without σ).
pub fn along_cross_sigmas(pred: &Prediction) -> Option<Vec<(f64, f64)>> {
    match (&pred.sigma_along_cross, &pred.sigma) {
        (Some(ac), _) => Some(ac.iter().map(|s| (s.along, s.cross)).collect()),
        (None, Some(s)) => Some(s.iter().map(|v| (v / std::f64::consts::SQRT_2, v / std::f64::consts::SQRT_2)).collect()),
        (None, None) => None,
    }
}

/// Streaming, mergeable calibration statistics per direction: one [`CalibrationStats`] of |e_along|
/// against σ_along and one of |e_cross| against σ_cross, in the prediction's own direction of travel.
/// O(H) memory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlongCrossStats {
    source: Option<SigmaSource>,
    along: CalibrationStats,
    cross: CalibrationStats,
}

impl AlongCrossStats {
    /// Empty statistics with these reliability levels (each in (0, 1)) and horizon step `dt` seconds.
    pub fn new(levels: &[f64], dt: f64) -> Result<Self, MetricsError> {
        Ok(Self { source: None, along: CalibrationStats::new(levels, dt)?, cross: CalibrationStats::new(levels, dt)? })
    }

    /// [`crate::default_levels`] at 10 Hz.
    pub fn with_defaults() -> Self {
        Self { source: None, along: CalibrationStats::with_defaults(), cross: CalibrationStats::with_defaults() }
    }

    /// The along-track statistics.
    pub fn along(&self) -> &CalibrationStats {
        &self.along
    }

    /// The cross-track statistics.
    pub fn cross(&self) -> &CalibrationStats {
        &self.cross
    }

    /// Where the σ came from (`None` before the first pair).
    pub fn source(&self) -> Option<SigmaSource> {
        self.source
    }

    /// Adds `predictions[i]` for `samples[i]`; every pair is validated first (σ present, finite points,
    /// along/cross σ positive, one [`SigmaSource`] for all), so a rejected call records nothing (the
    /// error names the sample index, actor and step).
    pub fn add_all(&mut self, samples: &[Sample], predictions: &[Prediction]) -> Result<(), MetricsError> {
        if samples.len() != predictions.len() {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: {} samples but {} predictions", samples.len(), predictions.len())));
        }
        let mut covered = Vec::with_capacity(samples.len());
        let mut source = self.source;
        for (i, (s, p)) in samples.iter().zip(predictions).enumerate() {
            let invalid = |reason: String| MetricsError::InvalidPrediction {
                method: CONTEXT.into(),
                sample: i,
                actor: s.actor,
                step: s.step,
                reason,
            };
            let Some(src) = SigmaSource::of(p) else { return Err(invalid("prediction has no sigma".into())) };
            if source.is_some_and(|s| s != src) {
                return Err(invalid(format!(
                    "prediction's σ are {} but earlier ones were {}",
                    src.label(),
                    source.map_or("", |s| s.label())
                )));
            }
            source = Some(src);
            p.validate(p.points.len()).map_err(|e| invalid(e.to_string()))?;
            covered.push(check_pair(CONTEXT, i, s, p)?);
        }
        self.source = source;
        for ((s, p), c) in samples.iter().zip(predictions).zip(covered) {
            self.record_validated(s, p, c);
        }
        Ok(())
    }

    /// Adds a pair already validated (σ present, [`Prediction::validate`] passed), over its first
    /// `covered` steps.
    pub(crate) fn record_validated(&mut self, sample: &Sample, pred: &Prediction, covered: usize) {
        let Some(sig) = along_cross_sigmas(pred) else { return };
        self.source = self.source.or(SigmaSource::of(pred));
        let dirs = travel_directions(&pred.points);
        for h in 0..covered.min(sig.len()) {
            let (ea, ec) = along_cross_error(pred.points[h], sample.future[h], dirs[h]);
            self.along.record_error(h, ea.abs(), sig[h].0);
            self.cross.record_error(h, ec.abs(), sig[h].1);
        }
    }

    /// Adds another set of statistics (same levels and dt, same σ source).
    pub fn merge(&mut self, other: &AlongCrossStats) -> Result<(), MetricsError> {
        if let (Some(a), Some(b)) = (self.source, other.source)
            && a != b
        {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: cannot merge {} with {} σ", a.label(), b.label())));
        }
        self.along.merge(&other.along)?;
        self.cross.merge(&other.cross)?;
        self.source = self.source.or(other.source);
        Ok(())
    }

    /// Per-step statistics of both directions at `confidence`, with their reliability diagrams at
    /// `reliability_steps` (1-based, e.g. `&[10, 30]`). NLLs are the 1-D Gaussian ones (see the
    /// module docs). `None` before the first pair.
    pub fn report(&self, confidence: f64, reliability_steps: &[usize]) -> Option<AlongCrossReport> {
        let source = self.source?;
        let gaussian = |mut r: CalibrationReport| {
            // Half-normal NLL of |e| + log 2 = the Gaussian NLL of the signed component.
            let ln2 = std::f64::consts::LN_2;
            for st in &mut r.per_step {
                st.nll.mean += ln2;
                st.nll.lo += ln2;
                st.nll.hi += ln2;
            }
            r.mean_over_horizon.nll += ln2;
            r
        };
        Some(AlongCrossReport {
            sigma_source: source,
            direction: "predicted tangent".into(),
            along: gaussian(self.along.report(confidence)),
            cross: gaussian(self.cross.report(confidence)),
            reliability_along: self.along.diagrams(reliability_steps),
            reliability_cross: self.cross.diagrams(reliability_steps),
        })
    }
}

impl Default for AlongCrossStats {
    fn default() -> Self {
        Self::with_defaults()
    }
}

/// [`AlongCrossStats::report`]'s result; in `metrics.json` as a method's `along_cross`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlongCrossReport {
    /// Whether the σ are the method's own along/cross σ or σ̂/√2 of an isotropic one.
    pub sigma_source: SigmaSource,
    /// The direction the errors are split in: `"predicted tangent"` (the prediction's own direction
    /// of travel, [`actorcast_scene::travel_directions`]).
    pub direction: String,
    /// Along-track calibration per step (NLL: 1-D Gaussian of the signed component, nats).
    pub along: CalibrationReport,
    /// Cross-track calibration per step.
    pub cross: CalibrationReport,
    /// Along-track reliability diagrams at the evaluation's reliability horizons.
    pub reliability_along: Vec<ReliabilityDiagram>,
    /// Cross-track reliability diagrams at the same horizons.
    pub reliability_cross: Vec<ReliabilityDiagram>,
}

/// Per-direction calibration as a markdown table: per method, rows at `times_s` (those present) and
/// the mean over the horizon; calibration error, Gaussian NLL and 68 % coverage along and across,
/// the mean σ of each direction, and the 2-D NLL (along + cross).
pub fn along_cross_table_markdown(methods: &[(&str, &AlongCrossReport)], times_s: &[f64]) -> String {
    let mut s = String::from(
        "Calibration per direction, in each prediction's own direction of travel (its tangent at step h): \
         |e_along| against σ_along and |e_cross| against σ_cross (methods with one σ̂: σ̂/√2 for both). \
         Cal. error as above; NLL = 1-D Gaussian −log density of the signed component, nats (2-D = along + cross); \
         σ̄ = mean σ, metres; 68 % = fraction within one σ (nominal 0.683).\n\n\
         | Method | σ | Horizon | Cal. error along | Cal. error cross | NLL along | NLL cross | NLL 2-D | σ̄ along [m] | σ̄ cross [m] | 68 % along | 68 % cross |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for (name, r) in methods {
        let src = r.sigma_source.label();
        for &t in times_s {
            if let (Some(a), Some(c)) = (r.along.at(t).filter(|st| st.samples > 0), r.cross.at(t).filter(|st| st.samples > 0)) {
                s.push_str(&format!(
                    "| {name} | {src} | {t} s | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
                    a.calibration_error,
                    c.calibration_error,
                    a.nll.mean,
                    c.nll.mean,
                    a.nll.mean + c.nll.mean,
                    a.sharpness.mean,
                    c.sharpness.mean,
                    a.coverage_68.mean,
                    c.coverage_68.mean
                ));
            }
        }
        let (a, c) = (&r.along.mean_over_horizon, &r.cross.mean_over_horizon);
        if a.steps > 0 && c.steps > 0 {
            s.push_str(&format!(
                "| {name} | {src} | mean over horizon | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
                a.calibration_error,
                c.calibration_error,
                a.nll,
                c.nll,
                a.nll + c.nll,
                a.sharpness,
                c.sharpness,
                a.coverage_68,
                c.coverage_68
            ));
        }
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use actorcast_scene::AlongCrossSigma;

    #[test]
    fn sigmas_of_each_source() {
        let p = Prediction::with_along_cross(vec![actorcast_scene::DVec2::X], vec![AlongCrossSigma { along: 2.0, cross: 0.5 }]);
        assert_eq!(along_cross_sigmas(&p), Some(vec![(2.0, 0.5)]));
        assert_eq!(SigmaSource::of(&p), Some(SigmaSource::Predicted));
        let iso = Prediction::new(vec![actorcast_scene::DVec2::X], Some(vec![2.0]));
        let s = along_cross_sigmas(&iso).unwrap()[0];
        assert!((s.0 - 2.0f64.sqrt()).abs() < 1e-12 && (s.1 - 2.0f64.sqrt()).abs() < 1e-12);
        assert_eq!(SigmaSource::of(&iso), Some(SigmaSource::Isotropic));
        assert_eq!(along_cross_sigmas(&Prediction::new(vec![], None)), None);
    }
}

//! Calibration statistics of predicted σ̂ under the paper's half-normal model (Eq. 4), per horizon
//! step and averaged over the horizon: calibration error, negative log-likelihood, sharpness and
//! the observed coverage of the 68 % and 95 % intervals.

use actorcast_scene::{Prediction, Sample};
use serde::{Deserialize, Serialize};

use crate::bootstrap::{Interval, normal_interval};
use crate::error::MetricsError;
use crate::reliability::{ReliabilityCounts, ReliabilityDiagram, default_levels, half_normal_quantile};
use crate::womd::check_pair;

/// The "68 %" level: p = erf(1/√2) ≈ 0.6827, whose half-normal quantile is exactly σ̂ (the paper's
/// "68 % of observed errors within the predicted one sigma").
pub const COVERAGE_68: f64 = 0.682_689_492_137_085_9;
/// The 95 % level.
pub const COVERAGE_95: f64 = 0.95;

/// Half-normal negative log-likelihood of an observed displacement error `d` under scale `sigma`
/// (Eq. 4's density f(d) = √2/(σ√π)·exp(−d²/(2σ²)), d ≥ 0): −log(√2/(σ√π)) + d²/(2σ²) =
/// log σ + ½·log(π/2) + d²/(2σ²). Eq. 5's training loss is this without the constant ½·log(π/2).
pub fn half_normal_nll(d: f64, sigma: f64) -> f64 {
    sigma.ln() + 0.5 * (std::f64::consts::PI / 2.0).ln() + d * d / (2.0 * sigma * sigma)
}

/// Running totals of one horizon step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StepAccum {
    counts: ReliabilityCounts,
    n: u64,
    nll: f64,
    nll_sq: f64,
    sigma: f64,
    sigma_sq: f64,
    within_68: u64,
    within_95: u64,
    /// Σ d, Σ d², Σ d·σ̂ (resolution: the correlation of the error with σ̂).
    #[serde(default)]
    d: f64,
    #[serde(default)]
    d_sq: f64,
    #[serde(default)]
    d_sigma: f64,
}

impl StepAccum {
    /// Coefficient of variation of σ̂ over the step's errors (standard deviation / mean; 0 when every
    /// actor gets the same σ̂).
    fn sigma_spread(&self) -> f64 {
        if self.n == 0 {
            return f64::NAN;
        }
        let n = self.n as f64;
        let mean = self.sigma / n;
        (self.sigma_sq / n - mean * mean).max(0.0).sqrt() / mean
    }

    /// Pearson correlation of d and σ̂ over the step's errors; `None` with fewer than two errors or
    /// when d or σ̂ does not vary (relative spread below 10⁻⁹).
    fn error_sigma_correlation(&self) -> Option<f64> {
        if self.n < 2 {
            return None;
        }
        let n = self.n as f64;
        let (md, ms) = (self.d / n, self.sigma / n);
        let vd = (self.d_sq / n - md * md).max(0.0);
        let vs = (self.sigma_sq / n - ms * ms).max(0.0);
        if vd.sqrt() <= 1e-9 * md.abs().max(f64::MIN_POSITIVE) || vs.sqrt() <= 1e-9 * ms.abs() {
            return None;
        }
        Some(((self.d_sigma / n - md * ms) / (vd.sqrt() * vs.sqrt())).clamp(-1.0, 1.0))
    }
}

/// Streaming, mergeable calibration statistics over (sample, prediction) pairs with σ̂: per
/// horizon step, reliability counts (for the calibration error), sums for the NLL and sharpness,
/// and counts within the 68 % / 95 % half-normal intervals. O(H) memory, nothing per sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStats {
    levels: Vec<f64>,
    dt: f64,
    /// z-values of the 68 % and 95 % levels (d ≤ q_p(σ) ⇔ d/σ ≤ z_p); z_68 is exactly 1 (q = σ̂).
    z68: f64,
    z95: f64,
    steps: Vec<StepAccum>,
}

const CONTEXT: &str = "CalibrationStats";

impl CalibrationStats {
    /// Empty statistics with the reliability levels `levels` (each in (0, 1)) and horizon step
    /// `dt` seconds. Steps are added as predictions reach them.
    pub fn new(levels: &[f64], dt: f64) -> Result<Self, MetricsError> {
        if levels.is_empty() || levels.iter().any(|p| !(*p > 0.0 && *p < 1.0)) {
            return Err(MetricsError::Config { field: "levels", reason: "need at least one level, each strictly between 0 and 1".into() });
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(MetricsError::Config { field: "dt", reason: format!("{dt} s is not a positive step") });
        }
        Ok(Self { levels: levels.to_vec(), dt, z68: 1.0, z95: half_normal_quantile(1.0, COVERAGE_95), steps: Vec::new() })
    }

    /// [`default_levels`] (0.05 … 0.95) at 10 Hz.
    pub fn with_defaults() -> Self {
        let levels = default_levels();
        Self { z68: 1.0, z95: half_normal_quantile(1.0, COVERAGE_95), levels, dt: 0.1, steps: Vec::new() }
    }

    /// Number of horizon steps with at least one error.
    pub fn horizon(&self) -> usize {
        self.steps.len()
    }

    /// Number of errors at horizon step `h` (1-based).
    pub fn count(&self, h: usize) -> u64 {
        h.checked_sub(1).and_then(|i| self.steps.get(i)).map_or(0, |s| s.n)
    }

    /// Adds one pair: the displacement error at each step covered by both the prediction and the
    /// ground truth, under its σ̂. A prediction without σ̂, a non-finite point or a σ̂ ≤ 0 is an error
    /// and records nothing.
    pub fn add(&mut self, sample: &Sample, pred: &Prediction) -> Result<(), MetricsError> {
        self.add_all(std::slice::from_ref(sample), std::slice::from_ref(pred))
    }

    /// Adds `predictions[i]` for `samples[i]`; every pair is validated first, so a rejected call
    /// records nothing (the error names the sample index, actor and step).
    pub fn add_all(&mut self, samples: &[Sample], predictions: &[Prediction]) -> Result<(), MetricsError> {
        if samples.len() != predictions.len() {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: {} samples but {} predictions", samples.len(), predictions.len())));
        }
        let mut covered = Vec::with_capacity(samples.len());
        for (i, (s, p)) in samples.iter().zip(predictions).enumerate() {
            if p.sigma.is_none() {
                return Err(MetricsError::InvalidPrediction {
                    method: CONTEXT.into(),
                    sample: i,
                    actor: s.actor,
                    step: s.step,
                    reason: "prediction has no sigma".into(),
                });
            }
            covered.push(check_pair(CONTEXT, i, s, p)?);
        }
        for ((s, p), c) in samples.iter().zip(predictions).zip(covered) {
            self.record_validated(s, p, c);
        }
        Ok(())
    }

    /// Adds a pair already checked by `check_pair` (with σ̂).
    pub(crate) fn record_validated(&mut self, sample: &Sample, pred: &Prediction, covered: usize) {
        let Some(sig) = pred.sigma.as_ref() else { return };
        for (h, ((p, t), &s)) in pred.points.iter().zip(&sample.future).zip(sig).take(covered).enumerate() {
            self.record_error(h, p.distance(*t), s);
        }
    }

    /// Adds observed displacement errors `d[h]` with predicted `sigma[h]` at horizon steps
    /// h = 1 … len (both slices the same length; every d finite and ≥ 0, every σ̂ finite and > 0).
    pub fn add_errors(&mut self, d: &[f64], sigma: &[f64]) -> Result<(), MetricsError> {
        if d.len() != sigma.len() {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: {} errors but {} sigmas", d.len(), sigma.len())));
        }
        if let Some(h) = d.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: error at horizon step {h} is {} (must be finite and ≥ 0)", d[h])));
        }
        if let Some(h) = sigma.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: sigma at horizon step {h} is {} (must be finite and > 0)", sigma[h])));
        }
        for (h, (&e, &s)) in d.iter().zip(sigma).enumerate() {
            self.record_error(h, e, s);
        }
        Ok(())
    }

    pub(crate) fn record_error(&mut self, h: usize, d: f64, sigma: f64) {
        while self.steps.len() <= h {
            self.steps.push(StepAccum {
                counts: ReliabilityCounts::new(&self.levels),
                n: 0,
                nll: 0.0,
                nll_sq: 0.0,
                sigma: 0.0,
                sigma_sq: 0.0,
                within_68: 0,
                within_95: 0,
                d: 0.0,
                d_sq: 0.0,
                d_sigma: 0.0,
            });
        }
        let a = &mut self.steps[h];
        a.counts.add(d, sigma);
        let nll = half_normal_nll(d, sigma);
        a.n += 1;
        a.nll += nll;
        a.nll_sq += nll * nll;
        a.sigma += sigma;
        a.sigma_sq += sigma * sigma;
        a.d += d;
        a.d_sq += d * d;
        a.d_sigma += d * sigma;
        // As in ReliabilityCounts::add: the boundary d = q_p(σ) counts as within.
        let r = d / sigma * (1.0 - 4.0 * f64::EPSILON);
        a.within_68 += u64::from(r <= self.z68);
        a.within_95 += u64::from(r <= self.z95);
    }

    /// Adds another set of statistics (same levels and dt).
    pub fn merge(&mut self, other: &CalibrationStats) -> Result<(), MetricsError> {
        if self.levels != other.levels || self.dt != other.dt {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: cannot merge statistics with different levels or dt")));
        }
        for (h, o) in other.steps.iter().enumerate() {
            if h < self.steps.len() {
                let a = &mut self.steps[h];
                a.counts.merge(&o.counts);
                a.n += o.n;
                a.nll += o.nll;
                a.nll_sq += o.nll_sq;
                a.sigma += o.sigma;
                a.sigma_sq += o.sigma_sq;
                a.within_68 += o.within_68;
                a.within_95 += o.within_95;
                a.d += o.d;
                a.d_sq += o.d_sq;
                a.d_sigma += o.d_sigma;
            } else {
                self.steps.push(o.clone());
            }
        }
        Ok(())
    }

    /// The reliability diagram at horizon step `h` (1-based), when some error reached it.
    pub fn diagram(&self, h: usize) -> Option<ReliabilityDiagram> {
        h.checked_sub(1).and_then(|i| self.steps.get(i)).map(|a| a.counts.diagram(h, self.dt))
    }

    /// The diagrams at these horizon steps (those some error reached), e.g. `&[10, 30]` for 1 s / 3 s.
    pub fn diagrams(&self, steps: &[usize]) -> Vec<ReliabilityDiagram> {
        steps.iter().filter_map(|&h| self.diagram(h)).collect()
    }

    /// Per-step statistics with normal-approximation intervals at `confidence` (e.g. 0.95), and
    /// their mean over the horizon.
    pub fn report(&self, confidence: f64) -> CalibrationReport {
        let per_step: Vec<CalibrationStepStats> = self
            .steps
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let n = a.n as usize;
                let nan = Interval { mean: f64::NAN, lo: f64::NAN, hi: f64::NAN };
                let iv = |s: f64, s2: f64| normal_interval(s, s2, n, confidence).unwrap_or(nan);
                let (w68, w95) = (a.within_68 as f64, a.within_95 as f64);
                CalibrationStepStats {
                    step: i + 1,
                    horizon_s: (i + 1) as f64 * self.dt,
                    samples: a.n,
                    calibration_error: a.counts.diagram(i + 1, self.dt).calibration_error(),
                    nll: iv(a.nll, a.nll_sq),
                    sharpness: iv(a.sigma, a.sigma_sq),
                    // 0/1 values: the sum of squares equals the sum.
                    coverage_68: iv(w68, w68),
                    coverage_95: iv(w95, w95),
                    sigma_spread: a.sigma_spread(),
                    error_sigma_correlation: a.error_sigma_correlation(),
                }
            })
            .collect();
        let used: Vec<&CalibrationStepStats> = per_step.iter().filter(|s| s.samples > 0).collect();
        let mean = |f: &dyn Fn(&CalibrationStepStats) -> f64| {
            if used.is_empty() { f64::NAN } else { used.iter().map(|s| f(s)).sum::<f64>() / used.len() as f64 }
        };
        let mean_over_horizon = CalibrationSummary {
            steps: used.len(),
            calibration_error: mean(&|s| s.calibration_error),
            nll: mean(&|s| s.nll.mean),
            sharpness: mean(&|s| s.sharpness.mean),
            coverage_68: mean(&|s| s.coverage_68.mean),
            coverage_95: mean(&|s| s.coverage_95.mean),
            sigma_spread: mean(&|s| s.sigma_spread),
            error_sigma_correlation: {
                let c: Vec<f64> = used.iter().filter_map(|s| s.error_sigma_correlation).collect();
                (!c.is_empty()).then(|| c.iter().sum::<f64>() / c.len() as f64)
            },
        };
        CalibrationReport { dt: self.dt, confidence, per_step, mean_over_horizon }
    }
}

/// Calibration at one horizon step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStepStats {
    /// Horizon step h (1-based).
    pub step: usize,
    /// h·dt, seconds.
    pub horizon_s: f64,
    /// Number of errors.
    pub samples: u64,
    /// [`ReliabilityDiagram::calibration_error`] of this step's diagram.
    pub calibration_error: f64,
    /// Mean half-normal NLL ([`half_normal_nll`]), nats, normal interval.
    pub nll: Interval,
    /// Sharpness: mean σ̂, metres.
    pub sharpness: Interval,
    /// Fraction of errors with d ≤ σ̂ (the 68.27 % half-normal interval), normal interval.
    pub coverage_68: Interval,
    /// Fraction of errors with d ≤ 1.96·σ̂ (the 95 % half-normal interval).
    pub coverage_95: Interval,
    /// Resolution (beyond the paper): the coefficient of variation of σ̂ over the errors, sd(σ̂) /
    /// mean(σ̂). 0 means one σ̂ for every actor: calibrated on average, but no actor is told apart as
    /// harder than another.
    #[serde(default)]
    pub sigma_spread: f64,
    /// Resolution: the Pearson correlation of the error d with σ̂ (> 0: larger σ̂ where errors are
    /// larger); `None` when σ̂ or d does not vary.
    #[serde(default)]
    pub error_sigma_correlation: Option<f64>,
}

/// Per-step statistics averaged over the horizon steps that have errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSummary {
    /// Number of steps averaged.
    pub steps: usize,
    /// Mean calibration error.
    pub calibration_error: f64,
    /// Mean NLL, nats.
    pub nll: f64,
    /// Mean σ̂, metres.
    pub sharpness: f64,
    /// Mean 68 % coverage (nominal 0.6827).
    pub coverage_68: f64,
    /// Mean 95 % coverage (nominal 0.95).
    pub coverage_95: f64,
    /// Mean [`CalibrationStepStats::sigma_spread`].
    #[serde(default)]
    pub sigma_spread: f64,
    /// Mean [`CalibrationStepStats::error_sigma_correlation`] over the steps that have one.
    #[serde(default)]
    pub error_sigma_correlation: Option<f64>,
}

/// [`CalibrationStats::report`]'s result; in `metrics.json` as a method's `calibration`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// Horizon step length, seconds.
    pub dt: f64,
    /// Confidence level of the intervals.
    pub confidence: f64,
    /// Per horizon step.
    pub per_step: Vec<CalibrationStepStats>,
    /// Averaged over the horizon.
    pub mean_over_horizon: CalibrationSummary,
}

impl CalibrationReport {
    /// The step at `seconds` (within 1 ms).
    pub fn at(&self, seconds: f64) -> Option<&CalibrationStepStats> {
        self.per_step.iter().find(|s| (s.horizon_s - seconds).abs() < 1e-3)
    }
}

/// Calibration as a markdown table: per method (or variant, e.g. "raw" and "recalibrated"), rows at
/// `times_s` (those present; e.g. `&[1.0, 2.0, 3.0]`) and the mean over the horizon.
pub fn calibration_table_markdown(methods: &[(&str, &CalibrationReport)], times_s: &[f64]) -> String {
    let mut s = String::from(
        "Calibration of σ̂ under the half-normal model (Eq. 4): calibration error = mean |observed − expected| over the \
         reliability levels; NLL = −log f(d | σ̂), nats; sharpness = mean σ̂; coverage = fraction of errors within the \
         68.27 % (d ≤ σ̂) and 95 % (d ≤ 1.96 σ̂) intervals; σ̂ spread = sd(σ̂)/mean(σ̂) over the actors and corr(d, σ̂) \
         = the correlation of the error with σ̂ (resolution, beyond the paper: a σ̂ that is one number per horizon step \
         has spread 0 and tells no actor apart, however well calibrated).\n\n\
         | Method | Horizon | Errors | Cal. error | NLL | Sharpness [m] | 68 % coverage | 95 % coverage | σ̂ spread | corr(d, σ̂) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for (name, r) in methods {
        for &t in times_s {
            if let Some(st) = r.at(t).filter(|st| st.samples > 0) {
                s.push_str(&format!(
                    "| {name} | {t} s | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} |\n",
                    st.samples,
                    st.calibration_error,
                    st.nll.mean,
                    st.sharpness.mean,
                    st.coverage_68.mean,
                    st.coverage_95.mean,
                    st.sigma_spread,
                    correlation(st.error_sigma_correlation)
                ));
            }
        }
        let m = &r.mean_over_horizon;
        if m.steps > 0 {
            s.push_str(&format!(
                "| {name} | mean over horizon | | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} |\n",
                m.calibration_error,
                m.nll,
                m.sharpness,
                m.coverage_68,
                m.coverage_95,
                m.sigma_spread,
                correlation(m.error_sigma_correlation)
            ));
        }
    }
    s
}

/// A correlation for a table cell (— when there is none).
fn correlation(c: Option<f64>) -> String {
    c.map_or_else(|| "—".into(), |v| format!("{v:.3}"))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn nll_matches_the_density() {
        let (d, s) = (0.7, 1.3);
        let f = (2.0f64).sqrt() / (s * std::f64::consts::PI.sqrt()) * (-d * d / (2.0 * s * s)).exp();
        assert!((half_normal_nll(d, s) + f.ln()).abs() < 1e-12);
        // 68 % level is exactly one sigma.
        assert!((half_normal_quantile(2.0, COVERAGE_68) - 2.0).abs() < 1e-9);
        let p = statrs::function::erf::erf(1.0 / std::f64::consts::SQRT_2);
        // statrs' erf is accurate to ~3e-11 here (0.6826894921098855).
        assert!((COVERAGE_68 - p).abs() < 1e-9, "{COVERAGE_68} vs {p}");
    }

    #[test]
    fn hand_counted_step() {
        let mut c = CalibrationStats::new(&[0.5], 0.1).unwrap();
        // σ = 1: d = 0.5 (inside both), 1.0 (at the 68 % boundary: inside), 1.5 (inside 95 % only), 3 (outside).
        for d in [0.5, 1.0, 1.5, 3.0] {
            c.add_errors(&[d], &[1.0]).unwrap();
        }
        c.add_errors(&[0.0, 0.0], &[2.0, 2.0]).unwrap();
        let r = c.report(0.95);
        let s1 = &r.per_step[0];
        assert_eq!(s1.samples, 5);
        assert!((s1.coverage_68.mean - 3.0 / 5.0).abs() < 1e-12);
        assert!((s1.coverage_95.mean - 4.0 / 5.0).abs() < 1e-12);
        assert!((s1.sharpness.mean - 6.0 / 5.0).abs() < 1e-12);
        let nll = [0.5, 1.0, 1.5, 3.0].iter().map(|d| half_normal_nll(*d, 1.0)).sum::<f64>() + half_normal_nll(0.0, 2.0);
        assert!((s1.nll.mean - nll / 5.0).abs() < 1e-12);
        // Level 0.5 → z = 0.674: within = {0.5, 0 (σ 2)} → 2/5, calibration error |0.4 − 0.5|.
        assert!((s1.calibration_error - 0.1).abs() < 1e-12);
        let s2 = &r.per_step[1];
        assert_eq!(s2.samples, 1);
        assert_eq!(r.mean_over_horizon.steps, 2);
        assert!((r.mean_over_horizon.sharpness - (1.2 + 2.0) / 2.0).abs() < 1e-12);
        // Resolution: σ̂ = (1, 1, 1, 1, 2), d = (0.5, 1, 1.5, 3, 0): sd(σ̂) = 0.4, mean 1.2; the one
        // larger σ̂ has the smallest error, so d and σ̂ are anti-correlated.
        assert!((s1.sigma_spread - 0.4 / 1.2).abs() < 1e-12, "{}", s1.sigma_spread);
        let (dm, sm) = (6.0 / 5.0, 1.2);
        let d = [0.5, 1.0, 1.5, 3.0, 0.0];
        let sg = [1.0, 1.0, 1.0, 1.0, 2.0];
        let cov: f64 = d.iter().zip(&sg).map(|(a, b)| (a - dm) * (b - sm)).sum::<f64>() / 5.0;
        let sd = |v: &[f64], m: f64| (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / 5.0).sqrt();
        let want = cov / (sd(&d, dm) * sd(&sg, sm));
        assert!((s1.error_sigma_correlation.unwrap() - want).abs() < 1e-9 && want < -0.5, "{:?} vs {want}", s1.error_sigma_correlation);
        // One error at step 2: no spread, no correlation; the summary averages the steps that have one.
        assert_eq!((s2.sigma_spread, s2.error_sigma_correlation), (0.0, None));
        assert!((r.mean_over_horizon.sigma_spread - s1.sigma_spread / 2.0).abs() < 1e-12);
        assert_eq!(r.mean_over_horizon.error_sigma_correlation, s1.error_sigma_correlation);
        // Merged halves give the same figures.
        let mut a = CalibrationStats::new(&[0.5], 0.1).unwrap();
        let mut b = CalibrationStats::new(&[0.5], 0.1).unwrap();
        for (i, (dv, sv)) in d.iter().zip(&sg).enumerate() {
            if i % 2 == 0 { a.add_errors(&[*dv], &[*sv]).unwrap() } else { b.add_errors(&[*dv], &[*sv]).unwrap() }
        }
        a.merge(&b).unwrap();
        let m = a.report(0.95);
        assert!((m.per_step[0].sigma_spread - s1.sigma_spread).abs() < 1e-12);
        assert!((m.per_step[0].error_sigma_correlation.unwrap() - want).abs() < 1e-9);
        // A constant σ̂ has spread 0 and no correlation.
        let mut k = CalibrationStats::new(&[0.5], 0.1).unwrap();
        for dv in d {
            k.add_errors(&[dv], &[1.5]).unwrap();
        }
        let kr = k.report(0.95);
        assert_eq!((kr.per_step[0].sigma_spread, kr.per_step[0].error_sigma_correlation), (0.0, None));
        // Bad input.
        assert!(c.add_errors(&[1.0], &[0.0]).is_err());
        assert!(c.add_errors(&[f64::NAN], &[1.0]).is_err());
        assert!(c.add_errors(&[1.0, 2.0], &[1.0]).is_err());
        assert!(CalibrationStats::new(&[], 0.1).is_err());
        assert!(CalibrationStats::new(&[0.5], f64::NAN).is_err());
        assert_eq!(c.count(1), 5);
    }
}

use std::path::Path;

use actorcast_scene::{Prediction, Sample};
use serde::{Deserialize, Serialize};

use crate::bootstrap::{BootstrapConfig, Interval, bootstrap_means, normal_interval};
use crate::calibration::{CalibrationReport, CalibrationStats, calibration_table_markdown};
use crate::directional::{AlongCrossReport, AlongCrossStats, along_cross_table_markdown};
use crate::error::MetricsError;
use crate::errors::step_errors;
use crate::reliability::{ReliabilityDiagram, default_levels};
use crate::womd::{ActorSelection, WomdConfig, WomdMetrics, WomdReport, womd_table_markdown};

/// How an evaluation aggregates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EvalConfig {
    /// Horizon step length, seconds (default 0.1: 10 Hz, §4 Data).
    pub dt: f64,
    /// Bootstrap for the horizon-averaged (Table 1) numbers and paired differences (default
    /// 1,000 resamples, 95 %, seeded).
    pub bootstrap: BootstrapConfig,
    /// Confidence levels of the reliability diagrams (default 0.05, 0.10, …, 0.95).
    pub reliability_levels: Vec<f64>,
    /// Horizon steps whose full diagrams go into the report (default 10 and 30: 1 s and 3 s, Fig. 4).
    /// Calibration errors are reported for every step.
    pub reliability_horizons: Vec<usize>,
    /// The Waymo Open Motion metrics (default: Waymo's challenge config; at H = 30 only its 3 s step
    /// is covered). Its `dt` should equal `dt`.
    pub womd: WomdConfig,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            bootstrap: BootstrapConfig::default(),
            reliability_levels: default_levels(),
            reliability_horizons: vec![10, 30],
            womd: WomdConfig::default(),
        }
    }
}

impl EvalConfig {
    /// Checks the numbers make sense.
    pub fn validate(&self) -> Result<(), MetricsError> {
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(MetricsError::Config { field: "dt", reason: format!("{} s is not a positive step", self.dt) });
        }
        self.bootstrap.validate()?;
        if self.reliability_levels.is_empty() || self.reliability_levels.iter().any(|p| !(*p > 0.0 && *p < 1.0)) {
            return Err(MetricsError::Config {
                field: "reliability_levels",
                reason: "need at least one level, each strictly between 0 and 1".into(),
            });
        }
        WomdMetrics::new(self.womd.clone())?;
        Ok(())
    }
}

/// One method's running totals.
#[derive(Debug, Clone)]
struct MethodAccum {
    name: String,
    horizon: usize,
    /// (actor, step) of every sample, in order, to check pairing.
    keys: Vec<(u64, usize)>,
    /// Per sample: horizon-averaged displacement, along-track, cross-track.
    means: Vec<[f64; 3]>,
    /// Per horizon step: sums and sums of squares of the three measures.
    sum: Vec<[f64; 3]>,
    sum_sq: Vec<[f64; 3]>,
    /// Reliability counts and calibration sums per horizon step, when the method predicts σ̂.
    calibration: Option<CalibrationStats>,
    /// The same per direction (along / across the predicted direction of travel), when it predicts σ̂.
    along_cross: Option<AlongCrossStats>,
    /// Whether its predictions carry along/cross-track σ.
    has_along_cross: bool,
    /// WOMD metrics of the selected samples.
    womd: WomdMetrics,
}

/// Accumulates per-method, per-sample errors (Table 1, Fig. 4, Fig. 6) over any number of scenes.
///
/// Memory: three `f64` plus one key per sample and method (≈ 40 B), plus O(H) totals; per-horizon
/// values are kept as running sums, and reliability as streaming counts.
#[derive(Debug, Clone)]
pub struct Evaluation {
    cfg: EvalConfig,
    methods: Vec<MethodAccum>,
}

impl Evaluation {
    /// An empty evaluation (validates the config).
    pub fn new(cfg: EvalConfig) -> Result<Self, MetricsError> {
        cfg.validate()?;
        Ok(Self { cfg, methods: Vec::new() })
    }

    /// The config.
    pub fn config(&self) -> &EvalConfig {
        &self.cfg
    }

    /// Method names, in the order first evaluated.
    pub fn methods(&self) -> Vec<&str> {
        self.methods.iter().map(|m| m.name.as_str()).collect()
    }

    /// Number of samples recorded for `method`.
    pub fn sample_count(&self, method: &str) -> usize {
        self.find(method).map_or(0, |m| m.means.len())
    }

    fn find(&self, method: &str) -> Option<&MethodAccum> {
        self.methods.iter().find(|m| m.name == method)
    }

    /// Adds `predictions[i]` for `samples[i]` under `method`. Every prediction is validated first
    /// ([`Prediction::validate`]: H points, all finite, σ̂ positive and finite), so a rejected call
    /// records nothing; the error names the method, the sample index and the horizon step. A method
    /// must keep one horizon and either always or never predict σ̂. The WOMD metrics count every
    /// moving sample ([`ActorSelection::AllMoving`]); see [`Evaluation::evaluate_selected`].
    pub fn evaluate(&mut self, method: &str, samples: &[Sample], predictions: &[Prediction]) -> Result<(), MetricsError> {
        self.evaluate_selected(method, samples, predictions, &ActorSelection::AllMoving)
    }

    /// [`Evaluation::evaluate`], with the WOMD metrics restricted to the samples `womd_selection`
    /// includes (e.g. [`ActorSelection::for_scene`] of the samples' scene). Table 1, the curves and
    /// the calibration statistics use every sample.
    pub fn evaluate_selected(
        &mut self,
        method: &str,
        samples: &[Sample],
        predictions: &[Prediction],
        womd_selection: &ActorSelection,
    ) -> Result<(), MetricsError> {
        if samples.len() != predictions.len() {
            return Err(MetricsError::Mismatch(format!(
                "method `{method}`: {} samples but {} predictions",
                samples.len(),
                predictions.len()
            )));
        }
        let Some(first) = samples.first() else { return Ok(()) };
        let existing = self.methods.iter().position(|m| m.name == method);
        let horizon = existing.map_or(first.future.len(), |i| self.methods[i].horizon);
        let has_sigma = match existing {
            Some(i) => self.methods[i].calibration.is_some(),
            None => predictions[0].sigma.is_some(),
        };
        let has_along_cross = match existing {
            Some(i) => self.methods[i].has_along_cross,
            None => predictions[0].sigma_along_cross.is_some(),
        };
        if horizon == 0 {
            return Err(MetricsError::Mismatch(format!("method `{method}`: sample 0 has an empty ground-truth future")));
        }
        for (i, (s, p)) in samples.iter().zip(predictions).enumerate() {
            let invalid =
                |reason: String| MetricsError::InvalidPrediction { method: method.into(), sample: i, actor: s.actor, step: s.step, reason };
            if s.future.len() != horizon || s.future_headings.len() != horizon {
                return Err(invalid(format!(
                    "sample has {} future points and {} headings, but this method is evaluated at horizon H = {horizon}",
                    s.future.len(),
                    s.future_headings.len()
                )));
            }
            p.validate(horizon).map_err(|e| invalid(format!("{e} (horizon steps are numbered from 0 = t+{:.1} s)", self.cfg.dt)))?;
            if p.sigma.is_some() != has_sigma {
                return Err(invalid(if has_sigma {
                    "prediction has no sigma but this method's other predictions do".into()
                } else {
                    "prediction has sigma but this method's other predictions do not".into()
                }));
            }
            if p.sigma_along_cross.is_some() != has_along_cross {
                return Err(invalid(if has_along_cross {
                    "prediction has no sigma_along_cross but this method's other predictions do".into()
                } else {
                    "prediction has sigma_along_cross but this method's other predictions do not".into()
                }));
            }
        }
        let idx = match existing {
            Some(i) => i,
            None => {
                self.methods.push(MethodAccum {
                    name: method.to_string(),
                    horizon,
                    keys: Vec::new(),
                    means: Vec::new(),
                    sum: vec![[0.0; 3]; horizon],
                    sum_sq: vec![[0.0; 3]; horizon],
                    calibration: match has_sigma {
                        true => Some(CalibrationStats::new(&self.cfg.reliability_levels, self.cfg.dt)?),
                        false => None,
                    },
                    along_cross: match has_sigma {
                        true => Some(AlongCrossStats::new(&self.cfg.reliability_levels, self.cfg.dt)?),
                        false => None,
                    },
                    has_along_cross,
                    womd: WomdMetrics::new(self.cfg.womd.clone())?,
                });
                self.methods.len() - 1
            }
        };
        let m = &mut self.methods[idx];
        m.keys.reserve(samples.len());
        m.means.reserve(samples.len());
        let inv_h = 1.0 / horizon as f64;
        for (s, p) in samples.iter().zip(predictions) {
            let mut acc = [0.0; 3];
            for h in 0..horizon {
                let e = step_errors(p.points[h], s.future[h], s.future_headings[h]);
                let v = [e.displacement, e.along_track, e.cross_track];
                for k in 0..3 {
                    acc[k] += v[k];
                    m.sum[h][k] += v[k];
                    m.sum_sq[h][k] += v[k] * v[k];
                }
                if let (Some(cal), Some(sig)) = (m.calibration.as_mut(), p.sigma.as_ref()) {
                    cal.record_error(h, e.displacement, sig[h]);
                }
            }
            if let Some(ac) = m.along_cross.as_mut() {
                ac.record_validated(s, p, horizon);
            }
            if womd_selection.includes(s) {
                m.womd.record_validated(womd_selection.kind(), s, p, horizon);
            } else {
                m.womd.record_not_selected(1);
            }
            m.keys.push((s.actor, s.step));
            m.means.push(acc.map(|a| a * inv_h));
        }
        Ok(())
    }

    /// The reliability diagram of `method` at horizon step `horizon_step` (1-based), when the method
    /// predicts σ̂ and the step exists.
    pub fn reliability(&self, method: &str, horizon_step: usize) -> Option<ReliabilityDiagram> {
        self.find(method)?.calibration.as_ref()?.diagram(horizon_step)
    }

    /// The calibration statistics of `method`, when it predicts σ̂.
    pub fn calibration(&self, method: &str) -> Option<&CalibrationStats> {
        self.find(method)?.calibration.as_ref()
    }

    /// The per-direction calibration statistics of `method` (along / across its predicted direction of
    /// travel; σ̂/√2 for both when it predicts one isotropic σ̂), when it predicts σ̂.
    pub fn along_cross(&self, method: &str) -> Option<&AlongCrossStats> {
        self.find(method)?.along_cross.as_ref()
    }

    /// The WOMD metrics accumulator of `method`.
    pub fn womd(&self, method: &str) -> Option<&WomdMetrics> {
        self.find(method).map(|m| &m.womd)
    }

    /// Paired bootstrap of the difference `a − b` of the horizon-averaged errors over the same samples
    /// (both methods must have been evaluated on the same samples in the same order).
    pub fn paired_difference(&self, a: &str, b: &str) -> Result<PairedDifference, MetricsError> {
        let ma = self.find(a).ok_or_else(|| MetricsError::Mismatch(format!("unknown method `{a}`")))?;
        let mb = self.find(b).ok_or_else(|| MetricsError::Mismatch(format!("unknown method `{b}`")))?;
        if ma.keys != mb.keys {
            return Err(MetricsError::Mismatch(format!(
                "methods `{a}` ({} samples) and `{b}` ({} samples) were not evaluated on the same samples in the same order",
                ma.keys.len(),
                mb.keys.len()
            )));
        }
        let n = ma.means.len();
        let ci = bootstrap_means::<3>(n, |i| std::array::from_fn(|k| ma.means[i][k] - mb.means[i][k]), &self.cfg.bootstrap)
            .ok_or_else(|| MetricsError::Mismatch(format!("methods `{a}` and `{b}` have no samples")))?;
        Ok(PairedDifference {
            a: a.into(),
            b: b.into(),
            samples: n,
            interval_method: self.cfg.bootstrap.method_for(n).to_string(),
            displacement: ci[0],
            along_track: ci[1],
            cross_track: ci[2],
        })
    }

    /// The per-method summary (Table 1 numbers with bootstrap intervals, per-horizon curves with
    /// normal intervals, reliability) and paired differences for every pair of methods evaluated on
    /// the same samples.
    pub fn report(&self) -> Result<MetricsReport, MetricsError> {
        let conf = self.cfg.bootstrap.confidence;
        let mut methods = Vec::with_capacity(self.methods.len());
        for m in &self.methods {
            let n = m.means.len();
            let ci = bootstrap_means::<3>(n, |i| m.means[i], &self.cfg.bootstrap)
                .ok_or_else(|| MetricsError::Mismatch(format!("method `{}` has no samples", m.name)))?;
            let per_horizon = (0..m.horizon)
                .map(|h| {
                    let iv = |k: usize| {
                        normal_interval(m.sum[h][k], m.sum_sq[h][k], n, conf).unwrap_or(Interval { mean: 0.0, lo: 0.0, hi: 0.0 })
                    };
                    HorizonMetrics {
                        step: h + 1,
                        horizon_s: (h + 1) as f64 * self.cfg.dt,
                        displacement: iv(0),
                        along_track: iv(1),
                        cross_track: iv(2),
                    }
                })
                .collect();
            let calibration = m.calibration.as_ref().map(|c| c.report(conf));
            let reliability: Vec<ReliabilityDiagram> = match &m.calibration {
                Some(c) => (1..=c.horizon()).filter(|h| self.cfg.reliability_horizons.contains(h)).filter_map(|h| c.diagram(h)).collect(),
                None => Vec::new(),
            };
            let calibration_error_per_step: Vec<f64> =
                calibration.as_ref().map(|c| c.per_step.iter().map(|s| s.calibration_error).collect()).unwrap_or_default();
            let calibration_error = (!calibration_error_per_step.is_empty())
                .then(|| calibration_error_per_step.iter().sum::<f64>() / calibration_error_per_step.len() as f64);
            methods.push(MethodMetrics {
                name: m.name.clone(),
                samples: n,
                interval_method: self.cfg.bootstrap.method_for(n).to_string(),
                horizon: m.horizon,
                displacement: ci[0],
                along_track: ci[1],
                cross_track: ci[2],
                per_horizon,
                reliability,
                calibration_error,
                calibration_error_per_step,
                womd: Some(m.womd.report(&self.cfg.bootstrap)),
                calibration,
                along_cross: m.along_cross.as_ref().and_then(|a| a.report(conf, &self.cfg.reliability_horizons)),
            });
        }
        let mut paired = Vec::new();
        for (i, a) in self.methods.iter().enumerate() {
            for b in &self.methods[i + 1..] {
                if a.keys == b.keys {
                    paired.push(self.paired_difference(&a.name, &b.name)?);
                }
            }
        }
        Ok(MetricsReport { config: self.cfg.clone(), methods, paired })
    }
}

/// Errors at one horizon step, mean over samples with a normal-approximation interval (Fig. 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonMetrics {
    /// Horizon step h (1-based).
    pub step: usize,
    /// h·dt, seconds.
    pub horizon_s: f64,
    /// Displacement error, metres.
    pub displacement: Interval,
    /// |Along-track error|, metres.
    pub along_track: Interval,
    /// |Cross-track error|, metres.
    pub cross_track: Interval,
}

/// One method's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodMetrics {
    /// Display name.
    pub name: String,
    /// Number of samples.
    pub samples: usize,
    /// How the Table 1 intervals were computed: `"bootstrap"` (percentile, B resamples) or `"normal"`
    /// (above [`BootstrapConfig::max_samples`]).
    pub interval_method: String,
    /// Horizon H.
    pub horizon: usize,
    /// Table 1 "Displacement": mean over samples of the horizon-averaged d, metres, bootstrap interval.
    pub displacement: Interval,
    /// Table 1 "Along-track", metres.
    pub along_track: Interval,
    /// Table 1 "Cross-track", metres.
    pub cross_track: Interval,
    /// Per horizon step (Fig. 6).
    pub per_horizon: Vec<HorizonMetrics>,
    /// Reliability diagrams at [`EvalConfig::reliability_horizons`] (empty without σ̂).
    pub reliability: Vec<ReliabilityDiagram>,
    /// Calibration error averaged over every horizon step (None without σ̂).
    pub calibration_error: Option<f64>,
    /// Calibration error per horizon step (empty without σ̂).
    pub calibration_error_per_step: Vec<f64>,
    /// Waymo Open Motion metrics (k = 1) of the selected samples (absent in files written before
    /// they were added).
    #[serde(default)]
    pub womd: Option<WomdReport>,
    /// Calibration statistics per horizon step and averaged (None without σ̂).
    #[serde(default)]
    pub calibration: Option<CalibrationReport>,
    /// Calibration per direction, along and across the method's own predicted direction of travel
    /// (beyond the paper; [`crate::AlongCrossStats`]): its along/cross-track σ, or σ̂/√2 for both
    /// when it predicts one σ̂. None without σ̂, and absent in files written before it was added.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub along_cross: Option<AlongCrossReport>,
}

impl MethodMetrics {
    /// The Table 1 number for one measure.
    pub fn table_value(&self, kind: crate::ErrorKind) -> Interval {
        match kind {
            crate::ErrorKind::Displacement => self.displacement,
            crate::ErrorKind::AlongTrack => self.along_track,
            crate::ErrorKind::CrossTrack => self.cross_track,
        }
    }
}

/// Paired-bootstrap difference `a − b` of the horizon-averaged errors, metres (negative: `a` is better).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedDifference {
    /// First method.
    pub a: String,
    /// Second method.
    pub b: String,
    /// Number of shared samples.
    pub samples: usize,
    /// `"bootstrap"` (paired percentile bootstrap) or `"normal"` (above the bootstrap size cap).
    pub interval_method: String,
    /// Displacement difference.
    pub displacement: Interval,
    /// Along-track difference.
    pub along_track: Interval,
    /// Cross-track difference.
    pub cross_track: Interval,
}

/// Everything `metrics.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsReport {
    /// The settings used.
    pub config: EvalConfig,
    /// Per method, in evaluation order.
    pub methods: Vec<MethodMetrics>,
    /// Paired differences for every pair of methods evaluated on the same samples.
    pub paired: Vec<PairedDifference>,
}

impl MetricsReport {
    /// The method named `name`.
    pub fn method(&self, name: &str) -> Option<&MethodMetrics> {
        self.methods.iter().find(|m| m.name == name)
    }

    /// Writes pretty JSON atomically (temp file + rename); errors name the file.
    pub fn write_json(&self, path: &Path) -> Result<(), MetricsError> {
        let json = serde_json::to_vec_pretty(self).map_err(|source| MetricsError::Json { path: path.to_path_buf(), source })?;
        Ok(actorcast_scene::write_atomic(path, &json)?)
    }

    /// Reads a report written by [`MetricsReport::write_json`]; errors name the file.
    pub fn read_json(path: &Path) -> Result<Self, MetricsError> {
        let bytes = std::fs::read(path).map_err(|source| MetricsError::Io { path: path.to_path_buf(), source })?;
        serde_json::from_slice(&bytes).map_err(|source| MetricsError::Json { path: path.to_path_buf(), source })
    }

    /// Table 1 as a markdown table: per method, the three horizon-averaged errors with intervals.
    pub fn table_markdown(&self) -> String {
        let pct = (self.config.bootstrap.confidence * 100.0).round();
        let mut s = format!(
            "Mean over samples of the horizon-averaged error, with {pct}% bootstrap intervals ({} resamples).\n\n\
             | Method | Samples | Displacement [m] | Along-track [m] | Cross-track [m] |\n|---|---:|---:|---:|---:|\n",
            self.config.bootstrap.resamples
        );
        let f = |i: &Interval| format!("{:.3} [{:.3}, {:.3}]", i.mean, i.lo, i.hi);
        for m in &self.methods {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                m.name,
                m.samples,
                f(&m.displacement),
                f(&m.along_track),
                f(&m.cross_track)
            ));
        }
        s
    }

    /// The WOMD metrics of every method that has them, as a markdown table ([`womd_table_markdown`]).
    pub fn womd_table_markdown(&self) -> String {
        let rows: Vec<(&str, &WomdReport)> = self.methods.iter().filter_map(|m| m.womd.as_ref().map(|w| (m.name.as_str(), w))).collect();
        womd_table_markdown(&rows)
    }

    /// The calibration statistics of every method with σ̂ at 1 s, 2 s, 3 s and averaged over the
    /// horizon, as a markdown table ([`calibration_table_markdown`]).
    pub fn calibration_table_markdown(&self) -> String {
        let rows: Vec<(&str, &CalibrationReport)> =
            self.methods.iter().filter_map(|m| m.calibration.as_ref().map(|c| (m.name.as_str(), c))).collect();
        calibration_table_markdown(&rows, &[1.0, 2.0, 3.0])
    }

    /// The per-direction calibration of every method with σ̂ at 1 s, 2 s, 3 s and averaged over the
    /// horizon ([`along_cross_table_markdown`]); `predicted_only` keeps the methods that predict
    /// along/cross σ themselves.
    pub fn along_cross_table_markdown(&self, predicted_only: bool) -> String {
        let rows: Vec<(&str, &AlongCrossReport)> = self
            .methods
            .iter()
            .filter_map(|m| m.along_cross.as_ref().map(|c| (m.name.as_str(), c)))
            .filter(|(_, c)| !predicted_only || c.sigma_source == crate::SigmaSource::Predicted)
            .collect();
        along_cross_table_markdown(&rows, &[1.0, 2.0, 3.0])
    }
}

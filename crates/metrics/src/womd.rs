//! Waymo Open Motion Dataset (WOMD) motion metrics for one prediction per object (k = 1): minADE,
//! minFDE and miss rate, exactly as Waymo's `motion_metrics` computes them.
//!
//! Source: `waymo-research/waymo-open-dataset`, `waymo_open_dataset/metrics/motion_metrics.cc`
//! (`AverageDisplacement`, `DisplacementAtStep`, `GetDisplacementAtStep`, `SpeedScaleFactor`,
//! `IsTruePositive`, `ComputeMissRate`, `GetChallengeConfig`) and
//! `waymo_open_dataset/protos/motion_metrics.proto` (`MotionMetricsConfig`, `MotionMetricsBundle`).
//! The definitions used, quoted from there:
//!
//! * Sampling: "track_steps_per_second: 10, prediction_steps_per_second: 2"; "IMPORTANT: Note that
//!   the first element of the prediction corresponds to time (1.0 / prediction_steps_per_second) NOT
//!   time 0", and prediction step i is track step `(i + 1) * ratio + track_history_samples`. So at
//!   10 Hz the 2 Hz points are our horizon steps h = 5, 10, …, 30 (0.5 s … 3.0 s).
//! * minADE: "the average difference from the ground truth in meters is computed up to the
//!   measurement time step" — `for (int i = 0; i <= max_prediction_step; ++i) error +=
//!   std::hypot(dx, dy)`, divided by the number of valid states: the mean L2 distance over the 2 Hz
//!   points up to and including the measurement step. With k = 1 the minimum is that one value.
//! * minFDE: "the error for a given trajectory at the measurement time step" — `std::hypot(dx, dy)`
//!   at the measurement step.
//! * Miss: `Vec2d displacement = Vec2d(dx, dy).Rotate(-track_state.heading())` with `track_state`
//!   the ground truth at the measurement step; "lateral displacement is along the Y axis, and
//!   longitudinal displacement is along the X axis"; both are divided by the speed scale and it is a
//!   miss when `std::abs(lateral) > lateral_miss_threshold || std::abs(longitudinal) >
//!   longitudinal_miss_threshold` (strictly greater: a displacement exactly at the scaled threshold
//!   is a hit). Miss rate: "the number of misses for all objects divided by the total number of
//!   objects" (k = 1: one 0/1 measurement per object).
//! * Speed scale: "If the object speed is below speed_lower_bound, the scale factor for the
//!   thresholds will equal speed_scale_lower. Above speed_upper_bound, the scale factor will equal
//!   speed_scale_upper. In between the two bounds, the scale factor will be interpolated linearly";
//!   the speed is `std::hypot(state.velocity_x(), state.velocity_y())` of the state at
//!   `track_history_samples`, the current time (not [`actorcast_scene::TrackedState::speed`], which
//!   is the signed speed along the heading).
//! * Challenge config: `speed_lower_bound: 1.4, speed_upper_bound: 11.0, speed_scale_lower: 0.5,
//!   speed_scale_upper: 1.0`; measurement steps 5 / 9 / 15 (3 s / 5 s / 8 s) with lateral / longitudinal
//!   thresholds 1.0 / 2.0, 1.8 / 3.6 and 3.0 / 6.0 m.
//!
//! Differences from Waymo's evaluation, by construction of our data: Waymo evaluates each scenario's
//! `tracks_to_predict` once, at `current_time_index`; an "object" here is one [`Sample`] (actor i at
//! time t_j), restricted by an [`ActorSelection`] (use [`ActorSelection::at_step`] for Waymo's one
//! time per scenario). Our futures have no invalid states, so no point is skipped. Waymo buckets by
//! object type; samples here are vehicles only (`SampleConfig::classes`). Thresholds are `f64` (Waymo
//! stores them as `float`, so its 1.8 is 1.7999999523).

use std::collections::BTreeSet;

use actorcast_scene::{ActorId, DVec2, Prediction, Sample, SceneMeta};
use serde::{Deserialize, Serialize};

use crate::bootstrap::{BootstrapConfig, Interval, bootstrap_means};
use crate::error::MetricsError;

/// Lateral and longitudinal miss thresholds of one measurement step, metres (before speed scaling).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MissThresholds {
    /// Threshold on |lateral displacement| (across the ground-truth heading).
    pub lateral: f64,
    /// Threshold on |longitudinal displacement| (along the ground-truth heading).
    pub longitudinal: f64,
}

/// One time at which the metrics are measured (Waymo's `MeasurementStepConfig`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WomdStepConfig {
    /// Time after t_j, seconds (must fall on a 2 Hz point: 0.5, 1.0, …).
    pub measurement_s: f64,
    /// Miss thresholds; `None` measures minADE and minFDE only (Waymo defines thresholds only at
    /// 3, 5 and 8 s).
    pub miss_thresholds: Option<MissThresholds>,
}

impl WomdStepConfig {
    /// A step with Waymo-style thresholds.
    pub fn new(measurement_s: f64, lateral: f64, longitudinal: f64) -> Self {
        Self { measurement_s, miss_thresholds: Some(MissThresholds { lateral, longitudinal }) }
    }

    /// A step that measures minADE and minFDE only (e.g. 1 s or 2 s for predictors with H < 30).
    pub fn ade_fde_only(measurement_s: f64) -> Self {
        Self { measurement_s, miss_thresholds: None }
    }
}

/// Waymo's `MotionMetricsConfig`, for our 10 Hz horizon. Defaults: `GetChallengeConfig()`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct WomdConfig {
    /// Our horizon step length, seconds (default 0.1, Waymo's `track_steps_per_second: 10`).
    pub dt: f64,
    /// Waymo's `prediction_steps_per_second` (default 2): predictions and ground truth are
    /// subsampled to this rate before every metric.
    pub prediction_steps_per_second: u32,
    /// Below this speed (m/s) the thresholds are scaled by `speed_scale_lower` (default 1.4).
    pub speed_lower_bound: f64,
    /// Above this speed (m/s) the thresholds are scaled by `speed_scale_upper` (default 11.0).
    pub speed_upper_bound: f64,
    /// Scale at low speed (default 0.5).
    pub speed_scale_lower: f64,
    /// Scale at high speed (default 1.0).
    pub speed_scale_upper: f64,
    /// Measurement steps (default 3 s: 1.0 / 2.0 m, 5 s: 1.8 / 3.6 m, 8 s: 3.0 / 6.0 m). A step
    /// beyond a prediction's horizon is not evaluated for it (counted as `uncovered`).
    pub steps: Vec<WomdStepConfig>,
}

impl Default for WomdConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            prediction_steps_per_second: 2,
            speed_lower_bound: 1.4,
            speed_upper_bound: 11.0,
            speed_scale_lower: 0.5,
            speed_scale_upper: 1.0,
            steps: vec![WomdStepConfig::new(3.0, 1.0, 2.0), WomdStepConfig::new(5.0, 1.8, 3.6), WomdStepConfig::new(8.0, 3.0, 6.0)],
        }
    }
}

impl WomdConfig {
    /// Checks the numbers and returns the subsampling stride (horizon steps per 2 Hz point) and,
    /// per measurement step, its 1-based horizon step h.
    fn resolve(&self) -> Result<(usize, Vec<usize>), MetricsError> {
        let cfg = |field, reason: String| Err(MetricsError::Config { field, reason });
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return cfg("womd.dt", format!("{} s is not a positive step", self.dt));
        }
        if self.prediction_steps_per_second == 0 {
            return cfg("womd.prediction_steps_per_second", "must be at least 1".into());
        }
        let ratio = 1.0 / (self.prediction_steps_per_second as f64 * self.dt);
        let stride = ratio.round();
        if !(stride >= 1.0 && (ratio - stride).abs() < 1e-6 && stride < 1e9) {
            return cfg(
                "womd.prediction_steps_per_second",
                format!("{} Hz is not an integer divisor of the {} Hz track rate", self.prediction_steps_per_second, 1.0 / self.dt),
            );
        }
        let stride = stride as usize;
        let finite = [self.speed_lower_bound, self.speed_upper_bound, self.speed_scale_lower, self.speed_scale_upper];
        if finite.iter().any(|v| !v.is_finite()) {
            return cfg("womd.speed_*", "speed bounds and scales must be finite".into());
        }
        if self.speed_lower_bound >= self.speed_upper_bound {
            // Waymo: "Speed upper bound must be greater than the speed lower bound."
            return cfg(
                "womd.speed_upper_bound",
                format!("{} is not greater than speed_lower_bound {}", self.speed_upper_bound, self.speed_lower_bound),
            );
        }
        if !(self.speed_scale_lower > 0.0 && self.speed_scale_upper > 0.0) {
            return cfg("womd.speed_scale_*", "scales must be positive".into());
        }
        let mut horizons = Vec::with_capacity(self.steps.len());
        for s in &self.steps {
            let k = s.measurement_s / (stride as f64 * self.dt);
            let kr = k.round();
            if !(s.measurement_s.is_finite() && kr >= 1.0 && (k - kr).abs() < 1e-6 && kr < 1e9) {
                return cfg(
                    "womd.steps.measurement_s",
                    format!("{} s is not a positive multiple of {} s", s.measurement_s, stride as f64 * self.dt),
                );
            }
            if let Some(t) = s.miss_thresholds
                && !(t.lateral.is_finite() && t.lateral > 0.0 && t.longitudinal.is_finite() && t.longitudinal > 0.0)
            {
                return cfg(
                    "womd.steps.miss_thresholds",
                    format!("{t:?} at {} s: thresholds must be positive and finite", s.measurement_s),
                );
            }
            horizons.push(kr as usize * stride);
        }
        Ok((stride, horizons))
    }

    /// Waymo's `SpeedScaleFactor`: `speed_scale_lower` below `speed_lower_bound`, `speed_scale_upper`
    /// above `speed_upper_bound`, linear in between (`speed` in m/s, the norm of the current velocity).
    pub fn speed_scale(&self, speed: f64) -> f64 {
        if speed < self.speed_lower_bound {
            return self.speed_scale_lower;
        }
        if speed > self.speed_upper_bound {
            return self.speed_scale_upper;
        }
        let fraction = (speed - self.speed_lower_bound) / (self.speed_upper_bound - self.speed_lower_bound);
        self.speed_scale_lower + (self.speed_scale_upper - self.speed_scale_lower) * fraction
    }

    /// Waymo's `IsTruePositive` negated, for one trajectory: the displacement `pred − truth` rotated
    /// into the ground-truth heading ([`lateral_longitudinal`]), divided by [`Self::speed_scale`] of
    /// `speed`, misses when |lateral| > `thresholds.lateral` or |longitudinal| > `thresholds.longitudinal`.
    pub fn is_miss(&self, thresholds: &MissThresholds, pred: DVec2, truth: DVec2, truth_heading: f64, speed: f64) -> bool {
        let (lat, lon) = lateral_longitudinal(pred, truth, truth_heading);
        let scale = self.speed_scale(speed);
        (lat / scale).abs() > thresholds.lateral || (lon / scale).abs() > thresholds.longitudinal
    }
}

/// Waymo's `GetDisplacementAtStep`: the displacement `pred − truth` rotated by −`truth_heading`
/// (`Vec2d(dx, dy).Rotate(-track_state.heading())`), returned as signed `(lateral, longitudinal)`
/// (its y and x components). All in one frame (ours: the actor frame at t_j).
pub fn lateral_longitudinal(pred: DVec2, truth: DVec2, truth_heading: f64) -> (f64, f64) {
    let e = pred - truth;
    let r = DVec2::from_angle(-truth_heading).rotate(e);
    (r.y, r.x)
}

/// Which samples of a scene count as WOMD "objects to predict".
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ActorSelection {
    /// The source's `tracks_to_predict` ids (WOMD `tracks_to_predict`, AV2 focal/scored), optionally
    /// only at one grid step (Waymo evaluates at `current_time_index` only).
    TracksToPredict {
        /// The ids.
        ids: BTreeSet<ActorId>,
        /// When set, only samples at this grid step j.
        step: Option<usize>,
    },
    /// Every sample that is not static (the samples are vehicles: `SampleConfig::classes`).
    AllMoving,
}

/// Which rule an [`ActorSelection`] applies, for reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectionKind {
    /// The scene's `tracks_to_predict`.
    TracksToPredict,
    /// All moving vehicles.
    AllMoving,
}

impl ActorSelection {
    /// The scene's `tracks_to_predict` when non-empty (at every step), else all moving vehicles.
    pub fn for_scene(meta: &SceneMeta) -> Self {
        if meta.tracks_to_predict.is_empty() {
            ActorSelection::AllMoving
        } else {
            ActorSelection::TracksToPredict { ids: meta.tracks_to_predict.iter().copied().collect(), step: None }
        }
    }

    /// Waymo's own protocol: [`Self::for_scene`], and with `tracks_to_predict` only at the source's
    /// current step (`meta.current_step`, WOMD `current_time_index`) when it names one.
    pub fn waymo_protocol(meta: &SceneMeta) -> Self {
        Self::for_scene(meta).at_step(meta.current_step)
    }

    /// Restricts a `TracksToPredict` selection to one grid step (no effect on `AllMoving`).
    pub fn at_step(self, step: Option<usize>) -> Self {
        match self {
            ActorSelection::TracksToPredict { ids, .. } => ActorSelection::TracksToPredict { ids, step },
            other => other,
        }
    }

    /// Which rule this is.
    pub fn kind(&self) -> SelectionKind {
        match self {
            ActorSelection::TracksToPredict { .. } => SelectionKind::TracksToPredict,
            ActorSelection::AllMoving => SelectionKind::AllMoving,
        }
    }

    /// Whether `sample` is selected. Static samples are never selected (Waymo's `tracks_to_predict`
    /// may hold parked cars, but our samples of those are only kept with `keep_static`).
    pub fn includes(&self, sample: &Sample) -> bool {
        if sample.is_static {
            return false;
        }
        match self {
            ActorSelection::TracksToPredict { ids, step } => ids.contains(&sample.actor) && step.is_none_or(|j| j == sample.step),
            ActorSelection::AllMoving => true,
        }
    }
}

/// How many pairs each selection rule admitted or left out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SelectionSummary {
    /// Pairs evaluated under a `tracks_to_predict` selection.
    pub tracks_to_predict: u64,
    /// Pairs evaluated under the all-moving-vehicles rule.
    pub all_moving: u64,
    /// Pairs offered but not selected.
    pub not_selected: u64,
}

impl SelectionSummary {
    /// Which rule was used: `"tracks_to_predict"`, `"all_moving"`, `"mixed"` (some scenes each) or
    /// `"none"` (nothing evaluated).
    pub fn used(&self) -> &'static str {
        match (self.tracks_to_predict > 0, self.all_moving > 0) {
            (true, false) => "tracks_to_predict",
            (false, true) => "all_moving",
            (true, true) => "mixed",
            (false, false) => "none",
        }
    }

    fn merge(&mut self, o: &SelectionSummary) {
        self.tracks_to_predict += o.tracks_to_predict;
        self.all_moving += o.all_moving;
        self.not_selected += o.not_selected;
    }
}

/// The WOMD metrics of one object (sample) at one measurement step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WomdObjectMetrics {
    /// Mean L2 distance over the 2 Hz points up to the measurement step, metres.
    pub ade: f64,
    /// L2 distance at the measurement step, metres.
    pub fde: f64,
    /// Whether it is a miss (`None` when the step has no thresholds).
    pub miss: Option<bool>,
}

/// Per measurement step: the per-object values `[ade, fde, miss]` and how many were not covered.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct StepAccum {
    values: Vec<[f64; 3]>,
    uncovered: u64,
}

/// Streaming, mergeable WOMD metrics (k = 1) over (sample, prediction) pairs: per measurement step,
/// one `[minADE, minFDE, miss]` per object (24 B), so that [`WomdMetrics::report`] can bootstrap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WomdMetrics {
    cfg: WomdConfig,
    stride: usize,
    horizons: Vec<usize>,
    steps: Vec<StepAccum>,
    selection: SelectionSummary,
}

const CONTEXT: &str = "WomdMetrics";

/// Checks one pair for the metrics crate's streaming accumulators: ground truth lengths agree and
/// are finite, prediction points finite over the covered steps. Returns the covered horizon.
pub(crate) fn check_pair(context: &str, index: usize, sample: &Sample, pred: &Prediction) -> Result<usize, MetricsError> {
    let invalid = |reason: String| MetricsError::InvalidPrediction {
        method: context.into(),
        sample: index,
        actor: sample.actor,
        step: sample.step,
        reason,
    };
    if sample.future.len() != sample.future_headings.len() {
        return Err(invalid(format!("sample has {} future points but {} headings", sample.future.len(), sample.future_headings.len())));
    }
    let covered = sample.future.len().min(pred.points.len());
    if let Some(h) = sample.future.iter().zip(&sample.future_headings).position(|(p, a)| !(p.is_finite() && a.is_finite())) {
        return Err(invalid(format!("ground truth at horizon step {h} is not finite")));
    }
    if let Some(h) = pred.points[..covered].iter().position(|p| !p.is_finite()) {
        return Err(invalid(format!("prediction point {h} is not finite ({:?})", pred.points[h])));
    }
    if let Some(s) = &pred.sigma {
        if s.len() != pred.points.len() {
            return Err(invalid(format!("prediction has {} points but {} sigmas", pred.points.len(), s.len())));
        }
        if let Some(h) = s[..covered].iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(invalid(format!("prediction sigma {h} is {} (must be positive and finite)", s[h])));
        }
    }
    Ok(covered)
}

impl WomdMetrics {
    /// An empty accumulator (validates the config).
    pub fn new(cfg: WomdConfig) -> Result<Self, MetricsError> {
        let (stride, horizons) = cfg.resolve()?;
        let steps = vec![StepAccum::default(); horizons.len()];
        Ok(Self { cfg, stride, horizons, steps, selection: SelectionSummary::default() })
    }

    /// The config.
    pub fn config(&self) -> &WomdConfig {
        &self.cfg
    }

    /// Number of objects (pairs) evaluated.
    pub fn objects(&self) -> u64 {
        self.selection.tracks_to_predict + self.selection.all_moving
    }

    /// Which selection rules admitted how many pairs.
    pub fn selection(&self) -> SelectionSummary {
        self.selection
    }

    /// The metrics of one pair at every measurement step (`None` where the step lies beyond the
    /// covered horizon min(prediction length, ground-truth length)). Validates the pair.
    pub fn evaluate_pair(&self, sample: &Sample, pred: &Prediction) -> Result<Vec<Option<WomdObjectMetrics>>, MetricsError> {
        let covered = check_pair(CONTEXT, 0, sample, pred)?;
        Ok(self.object_metrics(sample, pred, covered))
    }

    fn object_metrics(&self, sample: &Sample, pred: &Prediction, covered: usize) -> Vec<Option<WomdObjectMetrics>> {
        let speed = sample.current.velocity.length();
        self.horizons
            .iter()
            .zip(&self.cfg.steps)
            .map(|(&h, step)| {
                if h > covered {
                    return None;
                }
                // 2 Hz points h = stride, 2·stride, …, h (index h − 1).
                let n = h / self.stride;
                let ade = (1..=n).map(|k| k * self.stride - 1).map(|i| pred.points[i].distance(sample.future[i])).sum::<f64>() / n as f64;
                let i = h - 1;
                let fde = pred.points[i].distance(sample.future[i]);
                let miss =
                    step.miss_thresholds.map(|t| self.cfg.is_miss(&t, pred.points[i], sample.future[i], sample.future_headings[i], speed));
                Some(WomdObjectMetrics { ade, fde, miss })
            })
            .collect()
    }

    /// Adds one pair when `selection` includes the sample (returns whether it did). A rejected pair
    /// (non-finite point, mismatched lengths) records nothing.
    pub fn add(&mut self, selection: &ActorSelection, sample: &Sample, pred: &Prediction) -> Result<bool, MetricsError> {
        self.add_all(selection, std::slice::from_ref(sample), std::slice::from_ref(pred)).map(|n| n == 1)
    }

    /// Adds `predictions[i]` for `samples[i]` for every sample `selection` includes; returns how many
    /// were added. Every selected pair is validated first, so a rejected call records nothing; the
    /// error names the sample index, its actor and step.
    pub fn add_all(&mut self, selection: &ActorSelection, samples: &[Sample], predictions: &[Prediction]) -> Result<usize, MetricsError> {
        if samples.len() != predictions.len() {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: {} samples but {} predictions", samples.len(), predictions.len())));
        }
        let mut chosen = Vec::new();
        for (i, (s, p)) in samples.iter().zip(predictions).enumerate() {
            if selection.includes(s) {
                chosen.push((s, p, check_pair(CONTEXT, i, s, p)?));
            }
        }
        self.selection.not_selected += (samples.len() - chosen.len()) as u64;
        match selection.kind() {
            SelectionKind::TracksToPredict => self.selection.tracks_to_predict += chosen.len() as u64,
            SelectionKind::AllMoving => self.selection.all_moving += chosen.len() as u64,
        }
        for &(s, p, covered) in &chosen {
            self.record(s, p, covered);
        }
        Ok(chosen.len())
    }

    /// Records an already validated pair (the caller has applied its selection).
    pub(crate) fn record_validated(&mut self, kind: SelectionKind, sample: &Sample, pred: &Prediction, covered: usize) {
        match kind {
            SelectionKind::TracksToPredict => self.selection.tracks_to_predict += 1,
            SelectionKind::AllMoving => self.selection.all_moving += 1,
        }
        self.record(sample, pred, covered);
    }

    pub(crate) fn record_not_selected(&mut self, n: usize) {
        self.selection.not_selected += n as u64;
    }

    fn record(&mut self, sample: &Sample, pred: &Prediction, covered: usize) {
        let metrics = self.object_metrics(sample, pred, covered);
        for (acc, m) in self.steps.iter_mut().zip(metrics) {
            match m {
                Some(m) => acc.values.push([m.ade, m.fde, if m.miss == Some(true) { 1.0 } else { 0.0 }]),
                None => acc.uncovered += 1,
            }
        }
    }

    /// Adds another accumulator's objects (the configs must be equal).
    pub fn merge(&mut self, other: &WomdMetrics) -> Result<(), MetricsError> {
        if self.cfg != other.cfg {
            return Err(MetricsError::Mismatch(format!("{CONTEXT}: cannot merge accumulators with different configs")));
        }
        for (a, b) in self.steps.iter_mut().zip(&other.steps) {
            a.values.extend_from_slice(&b.values);
            a.uncovered += b.uncovered;
        }
        self.selection.merge(&other.selection);
        Ok(())
    }

    /// Means over objects with bootstrap intervals (`bootstrap`; the three metrics of a step share
    /// one resampling), per measurement step.
    pub fn report(&self, bootstrap: &BootstrapConfig) -> WomdReport {
        let steps = self
            .cfg
            .steps
            .iter()
            .zip(&self.horizons)
            .zip(&self.steps)
            .map(|((sc, &h), acc)| {
                let n = acc.values.len();
                let ci = bootstrap_means::<3>(n, |i| acc.values[i], bootstrap);
                WomdStepMetrics {
                    measurement_s: sc.measurement_s,
                    horizon_step: h,
                    waymo_measurement_step: h / self.stride - 1,
                    objects: n,
                    uncovered: acc.uncovered,
                    interval_method: bootstrap.method_for(n).to_string(),
                    min_ade: ci.map(|c| c[0]),
                    min_fde: ci.map(|c| c[1]),
                    miss_rate: sc.miss_thresholds.and(ci.map(|c| c[2])),
                    misses: if sc.miss_thresholds.is_some() { acc.values.iter().filter(|v| v[2] > 0.5).count() as u64 } else { 0 },
                    miss_thresholds: sc.miss_thresholds,
                }
            })
            .collect();
        WomdReport { confidence: bootstrap.confidence, selection: self.selection, steps }
    }
}

/// The WOMD metrics at one measurement step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WomdStepMetrics {
    /// Time after t_j, seconds.
    pub measurement_s: f64,
    /// Our 1-based 10 Hz horizon step h of the measurement (30 at 3 s).
    pub horizon_step: usize,
    /// Waymo's 0-based 2 Hz `measurement_step` (5 at 3 s).
    pub waymo_measurement_step: usize,
    /// Objects evaluated at this step.
    pub objects: usize,
    /// Objects whose prediction or ground truth did not reach this step.
    pub uncovered: u64,
    /// `"bootstrap"` or `"normal"` (above the bootstrap's size cap).
    pub interval_method: String,
    /// minADE (k = 1), metres (`None` without objects).
    pub min_ade: Option<Interval>,
    /// minFDE (k = 1), metres.
    pub min_fde: Option<Interval>,
    /// Miss rate, fraction (`None` without objects or thresholds).
    pub miss_rate: Option<Interval>,
    /// Number of misses.
    pub misses: u64,
    /// The thresholds used (before speed scaling).
    pub miss_thresholds: Option<MissThresholds>,
}

/// [`WomdMetrics::report`]'s result; in `metrics.json` as a method's `womd`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WomdReport {
    /// Confidence level of the intervals.
    pub confidence: f64,
    /// Which selection rules admitted the objects ([`SelectionSummary::used`]).
    pub selection: SelectionSummary,
    /// Per measurement step, in config order (steps no object reached have `objects` = 0).
    pub steps: Vec<WomdStepMetrics>,
}

impl WomdReport {
    /// The step measured at `seconds` (within 1 ms).
    pub fn at(&self, seconds: f64) -> Option<&WomdStepMetrics> {
        self.steps.iter().find(|s| (s.measurement_s - seconds).abs() < 1e-3)
    }
}

/// WOMD metrics as a markdown table, one row per method and measurement step that has objects.
pub fn womd_table_markdown(methods: &[(&str, &WomdReport)]) -> String {
    let pct = methods.first().map_or(95.0, |(_, r)| (r.confidence * 100.0).round());
    let mut s = format!(
        "Waymo Open Motion metrics, k = 1 (2 Hz points; miss: |lateral| or |longitudinal| displacement in the ground-truth \
         heading above the speed-scaled threshold), with {pct}% bootstrap intervals.\n\n\
         | Method | Objects | Selection | Horizon | minADE [m] | minFDE [m] | Miss rate |\n|---|---:|---|---:|---:|---:|---:|\n"
    );
    let f = |i: &Option<Interval>, d: usize| match i {
        Some(i) => format!("{:.d$} [{:.d$}, {:.d$}]", i.mean, i.lo, i.hi),
        None => "–".into(),
    };
    for (name, r) in methods {
        for st in r.steps.iter().filter(|st| st.objects > 0) {
            s.push_str(&format!(
                "| {name} | {} | {} | {} s | {} | {} | {} |\n",
                st.objects,
                r.selection.used(),
                st.measurement_s,
                f(&st.min_ade, 3),
                f(&st.min_fde, 3),
                f(&st.miss_rate, 3)
            ));
        }
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn rotation_into_truth_heading() {
        // Truth heading +90° (north): an error 2 m east is 2 m lateral (to the right: −2), 0 longitudinal.
        let (lat, lon) = lateral_longitudinal(DVec2::new(2.0, 0.0), DVec2::ZERO, std::f64::consts::FRAC_PI_2);
        assert!((lat + 2.0).abs() < 1e-12 && lon.abs() < 1e-12, "{lat} {lon}");
        let (lat, lon) = lateral_longitudinal(DVec2::new(1.0, 5.0), DVec2::new(1.0, 2.0), std::f64::consts::FRAC_PI_2);
        assert!(lat.abs() < 1e-12 && (lon - 3.0).abs() < 1e-12);
    }

    #[test]
    fn config_validation() {
        assert!(WomdMetrics::new(WomdConfig::default()).is_ok());
        let (stride, h) = WomdConfig::default().resolve().unwrap();
        assert_eq!((stride, h), (5, vec![30, 50, 80]));
        for bad in [
            WomdConfig { dt: 0.0, ..Default::default() },
            WomdConfig { prediction_steps_per_second: 3, ..Default::default() },
            WomdConfig { speed_upper_bound: 1.0, ..Default::default() },
            WomdConfig { steps: vec![WomdStepConfig::new(0.7, 1.0, 2.0)], ..Default::default() },
            WomdConfig { steps: vec![WomdStepConfig::new(3.0, f64::NAN, 2.0)], ..Default::default() },
        ] {
            assert!(WomdMetrics::new(bad).is_err());
        }
    }
}

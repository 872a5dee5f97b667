//! Scene-adaptive σ (beyond the paper): [`OnlineSigma`] rescales a model's (recalibrated) σ by the
//! errors its own earlier predictions turned out to have in the same scene.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::calibration::qq_slope;
use crate::error::SceneError;
use crate::error::invalid;
use crate::predict::Prediction;
use crate::sample::Sample;

/// Which realised errors set [`OnlineSigma`]'s factor at a horizon step.
///
/// A scene's error scale is largely shared by its horizon steps, and the short steps' errors are
/// known first: step 1's 0.1 s after a prediction, step 30's only 3 s after, so in a 9 s WOMD scene
/// no 3 s error is known before its fourth second. The scene's factor, from every step's errors
/// pooled, adapts the long horizons from the first frames on; a step's own errors correct what its
/// σ gets wrong apart from the others (a map fitted on few scenes can miss one step more than
/// another). [`OnlinePooling::Partial`], the default, does both, and was chosen over the other two
/// on held-out scenes of each WOMD set, with the map fitted on all or on 2 of the other scenes
/// (`docs/crates/scene.md`): never on a test split.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnlinePooling {
    /// Step h's own quantile scale q_h, trusted in proportion to its n_h errors, and the scene's
    /// factor f for the rest: f_h = exp(w·ln q_h + (1 − w)·ln f), w = n_h / (n_h + n₁) with n₁ =
    /// [`OnlineSigmaConfig::step_prior_weight`] (w = 0 below `min_errors`).
    #[default]
    Partial,
    /// One factor for the whole scene, f = q^{n/(n + n₀)} from the ratios of every step pooled.
    Scene,
    /// Each step's own factor, q_h^{n_h/(n_h + n₀)} from that step's ratios alone.
    PerStep,
}

impl OnlinePooling {
    /// Every pooling, in the order a command line lists them.
    pub const ALL: [OnlinePooling; 3] = [OnlinePooling::Partial, OnlinePooling::Scene, OnlinePooling::PerStep];

    /// The command line's name (`partial`, `scene`, `per-step`).
    pub fn id(self) -> &'static str {
        match self {
            OnlinePooling::Partial => "partial",
            OnlinePooling::Scene => "scene",
            OnlinePooling::PerStep => "per-step",
        }
    }
}

impl std::str::FromStr for OnlinePooling {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|p| p.id() == s)
            .ok_or_else(|| format!("unknown online σ pooling `{s}` (expected partial, scene or per-step)"))
    }
}

/// Settings of [`OnlineSigma`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineSigmaConfig {
    /// Prior weight n₀: with n realised errors at a step, the factor is the scene's quantile scale
    /// raised to w = n / (n + n₀), so the first few errors move σ little. Default 5, chosen among
    /// 5 / 10 / 20 on the held-out cross-fit folds of a real WOMD run (never its test scenes).
    pub prior_weight: f64,
    /// No adaptation at a step before this many of its errors are known (default 5).
    pub min_errors: usize,
    /// Only the most recent this many errors per step count (default 1,000): the scene can change.
    pub window: usize,
    /// Which errors set a step's factor (default [`OnlinePooling::Partial`]); the scene's factor
    /// counts `min_errors` over every step together.
    #[serde(default)]
    pub pooling: OnlinePooling,
    /// Prior weight n₁ of a step's own errors against the scene's factor with
    /// [`OnlinePooling::Partial`] (default 10, chosen with it among 5, 10, 20 and 50, which differ by at most 0.003 there).
    #[serde(default = "default_step_prior_weight")]
    pub step_prior_weight: f64,
}

fn default_step_prior_weight() -> f64 {
    10.0
}

impl Default for OnlineSigmaConfig {
    fn default() -> Self {
        Self {
            prior_weight: 5.0,
            min_errors: 5,
            window: 1000,
            pooling: OnlinePooling::Partial,
            step_prior_weight: default_step_prior_weight(),
        }
    }
}

impl OnlineSigmaConfig {
    /// Checks the numbers: n₀ and n₁ finite and ≥ 0, at least one error before adapting, a window of
    /// at least `min_errors` per step (at least 1 when the scene's factor pools the steps' windows).
    pub fn validate(&self) -> Result<(), SceneError> {
        if !(self.prior_weight.is_finite() && self.prior_weight >= 0.0) {
            return Err(invalid("online sigma config", "prior_weight", format!("{} is not a finite weight ≥ 0", self.prior_weight)));
        }
        if !(self.step_prior_weight.is_finite() && self.step_prior_weight >= 0.0) {
            return Err(invalid(
                "online sigma config",
                "step_prior_weight",
                format!("{} is not a finite weight ≥ 0", self.step_prior_weight),
            ));
        }
        if self.min_errors == 0 {
            return Err(invalid("online sigma config", "min_errors", "must be at least 1"));
        }
        // Per step, the window must hold `min_errors`; pooled, the steps' windows add up.
        let least = match self.pooling {
            OnlinePooling::PerStep => self.min_errors,
            OnlinePooling::Scene | OnlinePooling::Partial => 1,
        };
        if self.window < least {
            return Err(invalid(
                "online sigma config",
                "window",
                format!("{} errors per step cannot hold the {least} needed to adapt", self.window),
            ));
        }
        Ok(())
    }
}

/// The factor is kept within [1/`FACTOR_LIMIT`, `FACTOR_LIMIT`]: a scene whose errors are all zero so
/// far (parked traffic) must not shrink σ to nothing. [`crate::DeploymentSigma`]'s too.
pub(crate) const FACTOR_LIMIT: f64 = 4.0;

fn clamped(f: f64) -> f64 {
    f.max(f64::MIN_POSITIVE).clamp(1.0 / FACTOR_LIMIT, FACTOR_LIMIT)
}

/// q^{n/(n + n₀)} for the quantile scale q of `ratios` (n of them, finite ≥ 0), clamped to [¼, 4]; 1
/// below `min_errors`: the factor rule [`OnlineSigma`] and [`crate::DeploymentSigma`] share.
pub(crate) fn shrunk_scale(ratios: Vec<f64>, prior_weight: f64, min_errors: usize) -> f64 {
    if ratios.len() < min_errors {
        return 1.0;
    }
    let n = ratios.len() as f64;
    let w = n / (n + prior_weight);
    clamped((w * qq_slope(ratios).max(f64::MIN_POSITIVE).ln()).exp())
}

/// Checks one realised error for an adapter of `horizon` steps (`what` names it in the record):
/// `step` within the horizon, `d` finite ≥ 0, σ finite > 0.
pub(crate) fn check_error(what: &str, horizon: usize, step: usize, d: f64, sigma: f64) -> Result<(), SceneError> {
    let record = || format!("{what}: horizon step {step}");
    if step >= horizon {
        return Err(invalid(record(), "step", format!("the {what} covers H = {horizon} steps")));
    }
    if !(d.is_finite() && d >= 0.0) {
        return Err(invalid(record(), "d", format!("{d} is not a finite distance ≥ 0")));
    }
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(invalid(record(), "sigma", format!("{sigma} is not a positive finite σ")));
    }
    Ok(())
}

/// Multiplies the prediction's σ (and along/cross σ, keeping their ratio) at each step h by
/// `factor(h)`, for an adapter of `horizon` steps (`what` names it). A prediction without σ is left
/// as it is; one with σ must have at most `horizon` of them.
pub(crate) fn scale_sigma(
    prediction: &mut Prediction,
    what: &str,
    horizon: usize,
    mut factor: impl FnMut(usize) -> f64,
) -> Result<(), SceneError> {
    let Some(sigma) = &mut prediction.sigma else { return Ok(()) };
    if sigma.len() > horizon {
        return Err(invalid("prediction", "sigma", format!("{} σ for {what} of H = {horizon} steps", sigma.len())));
    }
    for (h, s) in sigma.iter_mut().enumerate() {
        let f = factor(h);
        *s *= f;
        if let Some(ac) = prediction.sigma_along_cross.as_mut().and_then(|a| a.get_mut(h)) {
            *ac = ac.scaled(f);
        }
    }
    Ok(())
}

/// A replay's error about `sample`'s prediction, with the track and step it came from in the record.
pub(crate) fn at_sample(e: SceneError, sample: &Sample) -> SceneError {
    match e {
        SceneError::Invalid { record, field, reason } => {
            SceneError::Invalid { record: format!("{record} (track {} step {})", sample.track_index, sample.step), field, reason }
        }
        other => other,
    }
}

/// Scene-adaptive σ (beyond the paper). A σ̂ recalibration ([`crate::SigmaCalibration`]) is fitted
/// once, on other scenes; on real traffic the scale of the errors changes from one scene to the next
/// (on the 44 cross-fitted WOMD scenes the per-scene quantile scale at 3 s spans 0.64–1.37 between
/// the 10th and 90th percentile), and a network whose σ̂ is almost one number per horizon step cannot
/// follow it. Onboard, the errors of the predictor's own earlier predictions become known as the scene
/// unfolds: the prediction made at t_j for step h is scored at t_j + h·Δt. `OnlineSigma` keeps those
/// realised ratios r = d/σ per step and multiplies each new σ at step h by
/// f_h = q_h^{n/(n + n₀)}, where q_h is the least-squares slope of the half-normal Q–Q plot of the
/// step's recent ratios at the calibration levels (the quantile scale of
/// [`crate::CalibrationMethod::Quantile`]), n their count and n₀ the prior weight
/// ([`OnlineSigmaConfig`]); f_h = 1 until `min_errors` are known, and is clamped to [¼, 4]. That is
/// [`OnlinePooling::PerStep`]; [`OnlinePooling::Scene`] pools every step's ratios into one q and n
/// for one factor, and [`OnlinePooling::Partial`] (the default) shrinks each step's own scale toward
/// that scene's factor instead of toward 1. It uses
/// nothing a vehicle would not know at t_j: one `OnlineSigma` per scene (drive), fed with
/// [`OnlineSigma::observe`] as futures arrive ([`OnlineSigma::replay`] does both over a scene's
/// samples in time order).
///
/// Ratios are of the σ the adapter is fed, so feed the σ *before* its own factor (the recalibrated
/// σ), and apply the factor to that σ again.
#[derive(Debug, Clone)]
pub struct OnlineSigma {
    cfg: OnlineSigmaConfig,
    ratios: Vec<VecDeque<f64>>,
    /// Each step's factor since the last new error it depends on (`None`: to be computed).
    cache: Vec<Option<f64>>,
    /// The scene's factor from every step's ratios, likewise.
    scene: Option<f64>,
}

impl OnlineSigma {
    /// An adapter for `horizon` steps with no errors yet.
    pub fn new(horizon: usize, cfg: OnlineSigmaConfig) -> Result<Self, SceneError> {
        cfg.validate()?;
        if horizon == 0 {
            return Err(invalid("online sigma", "horizon", "must be at least 1 step"));
        }
        Ok(Self { cfg, ratios: vec![VecDeque::new(); horizon], cache: vec![None; horizon], scene: None })
    }

    /// Horizon H (steps).
    pub fn horizon(&self) -> usize {
        self.ratios.len()
    }

    /// Errors known at horizon step `step` (0-based), within the window.
    pub fn count(&self, step: usize) -> usize {
        self.ratios.get(step).map_or(0, VecDeque::len)
    }

    /// Forgets every error (a new scene).
    pub fn reset(&mut self) {
        self.ratios.iter_mut().for_each(VecDeque::clear);
        self.cache.iter_mut().for_each(|c| *c = None);
        self.scene = None;
    }

    /// Records a realised error: `d` metres at horizon step `step` (0-based) of a prediction whose σ
    /// there was `sigma` (before this adapter's factor). `d` finite ≥ 0, σ finite > 0.
    pub fn observe(&mut self, step: usize, d: f64, sigma: f64) -> Result<(), SceneError> {
        check_error("online sigma", self.horizon(), step, d, sigma)?;
        let q = &mut self.ratios[step];
        if q.len() == self.cfg.window {
            q.pop_front();
        }
        q.push_back(d / sigma);
        // A per-step factor depends on its own step's errors; the others on the scene's.
        match self.cfg.pooling {
            OnlinePooling::PerStep => self.cache[step] = None,
            OnlinePooling::Scene | OnlinePooling::Partial => {
                self.cache.iter_mut().for_each(|c| *c = None);
                self.scene = None;
            }
        }
        Ok(())
    }

    /// The factor f_h at horizon step `step` (0-based; 1 beyond the horizon or before any error counts),
    /// computed once per new error it depends on.
    pub fn factor(&mut self, step: usize) -> f64 {
        if step >= self.horizon() {
            return 1.0;
        }
        if let Some(f) = self.cache[step] {
            return f;
        }
        let f = match self.cfg.pooling {
            OnlinePooling::PerStep => self.shrunk_scale(self.ratios[step].iter().copied().collect()),
            OnlinePooling::Scene => self.scene_factor(),
            OnlinePooling::Partial => {
                // The step's own quantile scale, trusted by w = n_h / (n_h + n₁), the scene's factor
                // for the rest (in log space).
                let own = &self.ratios[step];
                let n = own.len();
                let w = if n >= self.cfg.min_errors { n as f64 / (n as f64 + self.cfg.step_prior_weight) } else { 0.0 };
                let step_ln = if w > 0.0 { clamped(qq_slope(own.iter().copied().collect())).ln() } else { 0.0 };
                let scene_ln = self.scene_factor().ln();
                (w * step_ln + (1.0 - w) * scene_ln).exp()
            }
        };
        self.cache[step] = Some(f);
        f
    }

    /// The scene's factor: the shrunk quantile scale of every step's ratios pooled.
    fn scene_factor(&mut self) -> f64 {
        if let Some(f) = self.scene {
            return f;
        }
        let f = self.shrunk_scale(self.ratios.iter().flatten().copied().collect());
        self.scene = Some(f);
        f
    }

    /// [`shrunk_scale`] with this adapter's n₀ and `min_errors`.
    fn shrunk_scale(&self, ratios: Vec<f64>) -> f64 {
        shrunk_scale(ratios, self.cfg.prior_weight, self.cfg.min_errors)
    }

    /// Multiplies the prediction's σ (and along/cross σ, keeping their ratio) by each step's factor.
    /// A prediction without σ is left as it is; one with σ must have at most H of them.
    pub fn apply(&mut self, prediction: &mut Prediction) -> Result<(), SceneError> {
        let horizon = self.horizon();
        scale_sigma(prediction, "an adapter", horizon, |h| self.factor(h))
    }

    /// One scene's predictions made online: `predictions[i]` (with σ, e.g. recalibrated) is for
    /// `samples[i]`; samples are taken in time order (`step`, then input order), and before each, every
    /// error already known at its time — step h of a prediction made at grid step j is known from grid
    /// step j + h + 1 on — is observed with that prediction's σ as given. Returns the predictions with
    /// σ multiplied by the factors of that moment, in input order. A fresh adapter per scene.
    pub fn replay(samples: &[Sample], predictions: &[Prediction], cfg: OnlineSigmaConfig) -> Result<Vec<Prediction>, SceneError> {
        if samples.len() != predictions.len() {
            return Err(invalid(
                "online replay",
                "predictions",
                format!("{} predictions for {} samples", predictions.len(), samples.len()),
            ));
        }
        let horizon = predictions.iter().filter_map(|p| p.sigma.as_ref().map(Vec::len)).max().unwrap_or(0);
        let mut out = predictions.to_vec();
        if horizon == 0 {
            return Ok(out);
        }
        let mut adapter = Self::new(horizon, cfg)?;
        let mut order: Vec<usize> = (0..samples.len()).collect();
        order.sort_by_key(|&i| samples[i].step);
        // Every (time known, sample, step) of the scene, in time order.
        let mut events: Vec<(usize, usize, usize)> = Vec::new();
        for (i, (s, p)) in samples.iter().zip(predictions).enumerate() {
            let n = p.sigma.as_ref().map_or(0, Vec::len).min(s.future.len()).min(p.points.len());
            events.extend((0..n).map(|h| (s.step.saturating_add(h + 1), i, h)));
        }
        events.sort_unstable();
        let mut next = 0;
        for &i in &order {
            let t = samples[i].step;
            while let Some(&(_, j, h)) = events.get(next).filter(|e| e.0 <= t) {
                let p = &predictions[j];
                let (Some(sigma), Some(point), Some(truth)) = (p.sigma.as_ref(), p.points.get(h), samples[j].future.get(h)) else {
                    next += 1;
                    continue;
                };
                adapter.observe(h, point.distance(*truth), sigma[h]).map_err(|e| at_sample(e, &samples[j]))?;
                next += 1;
            }
            adapter.apply(&mut out[i])?;
        }
        Ok(out)
    }
}

//! σ adapted over a deployment (beyond the paper): [`DeploymentSigma`] carries, from one scene (drive)
//! to the next, a per-step factor learned from every earlier scene's realised errors, under the
//! scene-adaptive [`OnlineSigma`] that starts afresh in each scene.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{SceneError, invalid};
use crate::online::{FACTOR_LIMIT, OnlineSigma, OnlineSigmaConfig, at_sample, check_error, scale_sigma, shrunk_scale};
use crate::predict::Prediction;
use crate::sample::Sample;

/// Settings of [`DeploymentSigma`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentSigmaConfig {
    /// Prior weight n_g: with n_h earlier errors at step h, its factor is their quantile scale raised
    /// to n_h / (n_h + n_g). Default 20, chosen among 20, 50 and 200 on held-out scenes of each WOMD
    /// set (`docs/crates/scene.md`), never on a test split.
    pub prior_weight: f64,
    /// No factor at a step before this many of its errors are known (default 5).
    pub min_errors: usize,
    /// Only the most recent this many errors per step count (default 20,000): a deployment's
    /// conditions drift, and the state stays bounded.
    pub window: usize,
}

impl Default for DeploymentSigmaConfig {
    fn default() -> Self {
        Self { prior_weight: 20.0, min_errors: 5, window: 20_000 }
    }
}

impl DeploymentSigmaConfig {
    /// Checks the numbers: n_g finite and ≥ 0, at least one error before a factor, a window that
    /// holds `min_errors`.
    pub fn validate(&self) -> Result<(), SceneError> {
        if !(self.prior_weight.is_finite() && self.prior_weight >= 0.0) {
            return Err(invalid("deployment sigma config", "prior_weight", format!("{} is not a finite weight ≥ 0", self.prior_weight)));
        }
        if self.min_errors == 0 {
            return Err(invalid("deployment sigma config", "min_errors", "must be at least 1"));
        }
        if self.window < self.min_errors {
            return Err(invalid(
                "deployment sigma config",
                "window",
                format!("{} errors per step cannot hold the {} needed for a factor", self.window, self.min_errors),
            ));
        }
        Ok(())
    }
}

/// σ adapted over a deployment (beyond the paper).
///
/// A σ̂ map fitted on one dataset's scenes gets another's error level wrong, and a map fitted on a
/// few scenes gets its profile over the horizon wrong: on the WOMD sets, val15's map on val40 misses
/// by a different factor at each step. [`OnlineSigma`] corrects a scene's level from its own errors,
/// but starts from the map again in every scene, and its 3 s factor leans on the map's profile
/// (no 3 s error is known in a scene's first 3 s). A vehicle (or a replay of a dataset) sees one
/// scene after another: `DeploymentSigma` keeps every finished scene's realised ratios r = d/σ per
/// horizon step (σ as the map gives it, before any factor), and multiplies each σ of a later scene at
/// step h by G_h = q_h^{n_h/(n_h + n_g)}, q_h the quantile scale of the step's ratios (as
/// [`crate::CalibrationMethod::Quantile`]), n_h their count (the last `window`), n_g the prior
/// weight ([`DeploymentSigmaConfig`]); G_h = 1 below `min_errors`, clamped to [¼, 4]. The factors
/// change only between scenes ([`DeploymentSigma::end_scene`]); the scene's own adapter then works
/// on σ·G. It uses nothing a vehicle would not know: only scenes that ended before the current one
/// began.
///
/// The state is serialisable, so a deployment's factors survive from one run to the next.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentSigma {
    #[serde(rename = "config")]
    cfg: DeploymentSigmaConfig,
    /// Each step's ratios of finished scenes (oldest first), at most `window`.
    ratios: Vec<VecDeque<f64>>,
    /// The current scene's ratios, joined at [`DeploymentSigma::end_scene`].
    #[serde(default)]
    pending: Vec<Vec<f64>>,
    /// Each step's factor G_h, from `ratios`.
    factors: Vec<f64>,
    /// Scenes finished.
    scenes: u64,
}

impl DeploymentSigma {
    /// A deployment of `horizon` steps with no scene yet (every factor 1).
    pub fn new(horizon: usize, cfg: DeploymentSigmaConfig) -> Result<Self, SceneError> {
        cfg.validate()?;
        if horizon == 0 {
            return Err(invalid("deployment sigma", "horizon", "must be at least 1 step"));
        }
        Ok(Self { cfg, ratios: vec![VecDeque::new(); horizon], pending: vec![Vec::new(); horizon], factors: vec![1.0; horizon], scenes: 0 })
    }

    /// Checks a state read back (from a file): the config, one ratio queue, pending list and factor
    /// per step, finite ratios ≥ 0 within the window, factors within [¼, 4].
    pub fn validate(&self) -> Result<(), SceneError> {
        self.cfg.validate()?;
        let h = self.ratios.len();
        if h == 0 || self.pending.len() != h || self.factors.len() != h {
            return Err(invalid(
                "deployment sigma",
                "ratios",
                format!("{h} steps of ratios, {} of pending ratios, {} factors", self.pending.len(), self.factors.len()),
            ));
        }
        for (step, q) in self.ratios.iter().enumerate() {
            if q.len() > self.cfg.window {
                return Err(invalid(
                    format!("deployment sigma: step {step}"),
                    "ratios",
                    format!("{} ratios beyond the window of {}", q.len(), self.cfg.window),
                ));
            }
            if let Some(r) = q.iter().chain(&self.pending[step]).find(|r| !(r.is_finite() && **r >= 0.0)) {
                return Err(invalid(format!("deployment sigma: step {step}"), "ratios", format!("{r} is not a finite ratio ≥ 0")));
            }
        }
        if let Some((step, f)) =
            self.factors.iter().enumerate().find(|(_, f)| !(f.is_finite() && (1.0 / FACTOR_LIMIT..=FACTOR_LIMIT).contains(*f)))
        {
            return Err(invalid(
                format!("deployment sigma: step {step}"),
                "factors",
                format!("{f} is outside [1/{FACTOR_LIMIT}, {FACTOR_LIMIT}]"),
            ));
        }
        Ok(())
    }

    /// Horizon H (steps).
    pub fn horizon(&self) -> usize {
        self.ratios.len()
    }

    /// The settings.
    pub fn config(&self) -> &DeploymentSigmaConfig {
        &self.cfg
    }

    /// Scenes finished so far.
    pub fn scenes(&self) -> u64 {
        self.scenes
    }

    /// Errors of finished scenes behind step `step`'s factor (0-based), within the window.
    pub fn count(&self, step: usize) -> usize {
        self.ratios.get(step).map_or(0, VecDeque::len)
    }

    /// The factor G_h at horizon step `step` (0-based; 1 beyond the horizon).
    pub fn factor(&self, step: usize) -> f64 {
        self.factors.get(step).copied().unwrap_or(1.0)
    }

    /// Records a realised error of the current scene: `d` metres at horizon step `step` (0-based) of
    /// a prediction whose σ there was `sigma` before this deployment's factor (and the scene's).
    /// `d` finite ≥ 0, σ finite > 0. It counts from the next scene on.
    pub fn observe(&mut self, step: usize, d: f64, sigma: f64) -> Result<(), SceneError> {
        check_error("deployment sigma", self.horizon(), step, d, sigma)?;
        let p = &mut self.pending[step];
        p.push(d / sigma);
        Ok(())
    }

    /// Ends the current scene: its errors join the deployment's and every step's factor is computed
    /// again. A scene without errors changes nothing (and is not counted).
    pub fn end_scene(&mut self) {
        if self.pending.iter().all(Vec::is_empty) {
            return;
        }
        for (q, p) in self.ratios.iter_mut().zip(&mut self.pending) {
            q.extend(p.drain(..));
            while q.len() > self.cfg.window {
                q.pop_front();
            }
        }
        let (n_g, min) = (self.cfg.prior_weight, self.cfg.min_errors);
        self.factors = self.ratios.iter().map(|q| shrunk_scale(q.iter().copied().collect(), n_g, min)).collect();
        self.scenes += 1;
    }

    /// Multiplies the prediction's σ (and along/cross σ, keeping their ratio) by each step's factor.
    /// A prediction without σ is left as it is; one with σ must have at most H of them.
    pub fn apply(&self, prediction: &mut Prediction) -> Result<(), SceneError> {
        scale_sigma(prediction, "a deployment", self.horizon(), |h| self.factor(h))
    }

    /// One more scene of the deployment, replayed: `predictions[i]` (with σ, e.g. recalibrated) is for
    /// `samples[i]`. Each σ is multiplied by the deployment's factors (from the scenes before), then
    /// made scene-adaptive by [`OnlineSigma::replay`] with `online`; afterwards every error of the
    /// scene is observed (against σ as given) and the scene ended. Returns the predictions with σ as
    /// a vehicle would have had it, in input order.
    pub fn replay_scene(
        &mut self,
        samples: &[Sample],
        predictions: &[Prediction],
        online: OnlineSigmaConfig,
    ) -> Result<Vec<Prediction>, SceneError> {
        if samples.len() != predictions.len() {
            return Err(invalid(
                "deployment replay",
                "predictions",
                format!("{} predictions for {} samples", predictions.len(), samples.len()),
            ));
        }
        let mut carried = predictions.to_vec();
        for p in &mut carried {
            self.apply(p)?;
        }
        let out = OnlineSigma::replay(samples, &carried, online)?;
        for (s, p) in samples.iter().zip(predictions) {
            let Some(sigma) = &p.sigma else { continue };
            for (h, ((point, truth), &sg)) in p.points.iter().zip(&s.future).zip(sigma).enumerate() {
                self.observe(h, point.distance(*truth), sg).map_err(|e| at_sample(e, s))?;
            }
        }
        self.end_scene();
        Ok(out)
    }
}

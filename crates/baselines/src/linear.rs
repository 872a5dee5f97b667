use std::path::Path;

use actorcast_scene::{DVec2, PredictError, Prediction, Predictor, PredictorInput, Sample, Scene, state_feature_len};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::error::BaselineError;

/// Fitting settings of the linear baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LinearConfig {
    /// Ridge penalty λ on the *standardised* state features (default 0: ordinary least squares). The
    /// bias is never penalised. λ is in units of samples: λ = n shrinks the weights by about half.
    pub ridge: f64,
    /// Past positions among the features (beyond the paper; 0 = the paper's 3-D state, the "Linear"
    /// row of Table 1): [`PredictorInput::state_features`] with this many steps, so the samples'
    /// history must hold at least this + 1 states.
    pub history_steps: usize,
}

impl Default for LinearConfig {
    fn default() -> Self {
        Self { ridge: 0.0, history_steps: 0 }
    }
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

/// Streaming least-squares accumulator: add training samples (from any number of scenes) one at a
/// time, then [`LinearAccumulator::finish`]. Holds O(H · D) numbers, not the samples.
#[derive(Debug, Clone)]
pub struct LinearAccumulator {
    horizon: usize,
    history_steps: usize,
    n: u64,
    /// Σ x (raw features), D values.
    sx: Vec<f64>,
    /// Σ x xᵀ, D × D row-major.
    sxx: Vec<f64>,
    /// Σ y, per output (2H: x₁, y₁, x₂, y₂ …).
    sy: Vec<f64>,
    /// Σ x y, `sxy[o * D + k]`.
    sxy: Vec<f64>,
}

impl LinearAccumulator {
    /// An empty accumulator for horizon H on the paper's 3-D state.
    pub fn new(horizon: usize) -> Self {
        Self::with_history(horizon, 0)
    }

    /// An empty accumulator for horizon H on the state and `history_steps` past positions
    /// ([`LinearConfig::history_steps`]).
    pub fn with_history(horizon: usize, history_steps: usize) -> Self {
        let d = state_feature_len(history_steps);
        Self {
            horizon,
            history_steps,
            n: 0,
            sx: vec![0.0; d],
            sxx: vec![0.0; d * d],
            sy: vec![0.0; 2 * horizon],
            sxy: vec![0.0; 2 * horizon * d],
        }
    }

    /// Number of samples added.
    pub fn len(&self) -> u64 {
        self.n
    }

    /// Whether no sample was added.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Adds one training sample: features [`PredictorInput::state_features`], targets the
    /// actor-frame future. Rejects a sample of another horizon, one with too short a history, or
    /// with non-finite numbers (naming actor and step).
    pub fn add(&mut self, s: &Sample) -> Result<(), BaselineError> {
        if s.future.len() != self.horizon {
            return Err(BaselineError::Fit(format!(
                "sample (actor {}, step {}) has horizon {}, the accumulator {}",
                s.actor,
                s.step,
                s.future.len(),
                self.horizon
            )));
        }
        let x = s.state_features(self.history_steps).map_err(|e| BaselineError::Fit(e.0))?;
        if x.iter().any(|v| !v.is_finite()) || s.future.iter().any(|p| !p.is_finite()) {
            return Err(BaselineError::Fit(format!("sample (actor {}, step {}) has non-finite state or future", s.actor, s.step)));
        }
        let d = x.len();
        self.n += 1;
        for i in 0..d {
            self.sx[i] += x[i];
            for j in 0..d {
                self.sxx[i * d + j] += x[i] * x[j];
            }
        }
        for (h, p) in s.future.iter().enumerate() {
            for (o, y) in [(2 * h, p.x), (2 * h + 1, p.y)] {
                self.sy[o] += y;
                for (acc, xi) in self.sxy[o * d..(o + 1) * d].iter_mut().zip(&x) {
                    *acc += xi * y;
                }
            }
        }
        Ok(())
    }

    /// Solves the (ridge) normal equations on standardised features, z = (x − μ)/s:
    /// (ZᵀZ + λI) W = Zᵀ(Y − Ȳ), bias = Ȳ, with a Cholesky factorisation (nalgebra); when the
    /// matrix is singular (a constant feature, λ = 0) the minimum-norm least-squares solution from an
    /// SVD is used instead, so a feature without variance gets weight 0.
    pub fn finish(&self, cfg: &LinearConfig) -> Result<LinearBaseline, BaselineError> {
        if !(cfg.ridge.is_finite() && cfg.ridge >= 0.0) {
            return Err(BaselineError::Invalid {
                record: "linear config".into(),
                field: "ridge",
                reason: format!("{} is not ≥ 0", cfg.ridge),
            });
        }
        if cfg.history_steps != self.history_steps {
            return Err(BaselineError::Invalid {
                record: "linear config".into(),
                field: "history_steps",
                reason: format!("{} past positions, the accumulator has {}", cfg.history_steps, self.history_steps),
            });
        }
        if self.n == 0 {
            return Err(BaselineError::Fit("no training samples".into()));
        }
        let d = self.sx.len();
        let n = self.n as f64;
        let mean: Vec<f64> = self.sx.iter().map(|v| v / n).collect();
        let cov = DMatrix::from_fn(d, d, |i, j| self.sxx[i * d + j] - n * mean[i] * mean[j]);
        let scale: Vec<f64> = (0..d)
            .map(|i| {
                let sd = (cov[(i, i)].max(0.0) / n).sqrt();
                if sd > 1e-12 { sd } else { 1.0 }
            })
            .collect();
        // ZᵀZ = S⁻¹ (XᵀX − n μ μᵀ) S⁻¹ (+ λ I).
        let mut a = DMatrix::from_fn(d, d, |i, j| cov[(i, j)] / (scale[i] * scale[j]));
        for i in 0..d {
            a[(i, i)] += cfg.ridge;
        }
        let outs = 2 * self.horizon;
        let ybar: Vec<f64> = self.sy.iter().map(|s| s / n).collect();
        // Zᵀ(Y − Ȳ) = S⁻¹ (XᵀY − n μ Ȳᵀ), D × 2H.
        let b = DMatrix::from_fn(d, outs, |i, o| (self.sxy[o * d + i] - n * mean[i] * ybar[o]) / scale[i]);
        let w = match a.clone().cholesky() {
            Some(ch) => ch.solve(&b),
            None => a.svd(true, true).solve(&b, 1e-10).map_err(|e| BaselineError::Fit(format!("least squares failed: {e}")))?,
        };
        let weights: Vec<Vec<f64>> = (0..outs).map(|o| (0..d).map(|i| w[(i, o)]).collect()).collect();
        if weights.iter().flatten().chain(&ybar).any(|v| !v.is_finite()) {
            return Err(BaselineError::Fit("the solution is not finite".into()));
        }
        Ok(LinearBaseline {
            horizon: self.horizon,
            ridge: cfg.ridge,
            history_steps: self.history_steps,
            train_samples: self.n,
            feature_mean: mean,
            feature_scale: scale,
            weights,
            bias: ybar,
        })
    }
}

/// "Linear model" (§4 Baselines 2): the 3-D state (velocity m/s, acceleration m/s², heading change
/// rate rad/s; [`Sample::state_vector`]) → the 2H actor-frame future coordinates, plus a bias,
/// fitted by least squares (Eq. 2's squared displacement, summed over the horizon, is exactly the
/// squared error of the 2H outputs). No σ̂. With [`LinearConfig::history_steps`] > 0 (beyond the
/// paper) the features also hold that many past positions ([`PredictorInput::state_features`]);
/// the learned models use that fit as their prior on real data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearBaseline {
    /// Horizon H (2H outputs).
    pub horizon: usize,
    /// The ridge penalty it was fitted with.
    pub ridge: f64,
    /// Past positions among the features (0, absent in old files: the paper's 3-D state).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub history_steps: usize,
    /// Number of training samples.
    pub train_samples: u64,
    /// Feature means μ (velocity, acceleration, heading change rate, then the past positions).
    pub feature_mean: Vec<f64>,
    /// Feature standard deviations s (1 for a constant feature).
    pub feature_scale: Vec<f64>,
    /// Weights on the standardised features, one row per output (x₁, y₁, x₂, y₂, …).
    pub weights: Vec<Vec<f64>>,
    /// Bias per output (the training mean of that output).
    pub bias: Vec<f64>,
}

impl LinearBaseline {
    /// Fits on `samples` (e.g. a whole training split; all of one horizon).
    pub fn fit<'a>(samples: impl IntoIterator<Item = &'a Sample>, cfg: &LinearConfig) -> Result<Self, BaselineError> {
        let mut it = samples.into_iter().peekable();
        let Some(first) = it.peek() else { return Err(BaselineError::Fit("no training samples".into())) };
        let mut acc = LinearAccumulator::with_history(first.future.len(), cfg.history_steps);
        for s in it {
            acc.add(s)?;
        }
        acc.finish(cfg)
    }

    /// Number of features D ([`state_feature_len`] of its history steps).
    pub fn feature_len(&self) -> usize {
        state_feature_len(self.history_steps)
    }

    /// The model in raw units: per output (x₁, y₁, x₂, …), `[bias, c_1, …, c_D]` with output =
    /// bias + Σ c_i · x_i over [`PredictorInput::state_features`] (for the paper's state:
    /// `[bias, c_v, c_a, c_ω]`).
    pub fn coefficients(&self) -> Vec<Vec<f64>> {
        let d = self.feature_len();
        self.weights
            .iter()
            .zip(&self.bias)
            .map(|(w, b)| {
                let c: Vec<f64> = (0..d).map(|i| w[i] / self.feature_scale[i]).collect();
                let b0 = b - (0..d).map(|i| c[i] * self.feature_mean[i]).sum::<f64>();
                std::iter::once(b0).chain(c).collect()
            })
            .collect()
    }

    /// Predicts H actor-frame points from a feature vector ([`PredictorInput::state_features`] with
    /// this model's history steps; [`feature_len`](Self::feature_len) values).
    pub fn predict_features(&self, x: &[f64]) -> Result<Vec<DVec2>, PredictError> {
        let d = self.feature_len();
        if x.len() != d {
            return Err(PredictError::new(format!("the linear model reads {d} features, got {}", x.len())));
        }
        let z: Vec<f64> = (0..d).map(|i| (x[i] - self.feature_mean[i]) / self.feature_scale[i]).collect();
        let out = |o: usize| self.bias[o] + (0..d).map(|i| self.weights[o][i] * z[i]).sum::<f64>();
        Ok((0..self.horizon).map(|h| DVec2::new(out(2 * h), out(2 * h + 1))).collect())
    }

    /// Predicts H actor-frame points for one input.
    pub fn predict_input(&self, input: &PredictorInput) -> Result<Vec<DVec2>, PredictError> {
        self.predict_features(&input.state_features(self.history_steps)?)
    }

    /// Saves as pretty JSON, atomically ([`actorcast_scene::write_atomic`]).
    pub fn save(&self, path: &Path) -> Result<(), BaselineError> {
        let json = serde_json::to_vec_pretty(self).map_err(|source| BaselineError::Json { path: path.to_path_buf(), source })?;
        Ok(actorcast_scene::write_atomic(path, &json)?)
    }

    /// Loads a model saved by [`LinearBaseline::save`], checking its shape and numbers; errors name
    /// the file and field.
    pub fn load(path: &Path) -> Result<Self, BaselineError> {
        let bytes = std::fs::read(path).map_err(|source| BaselineError::Io { path: path.to_path_buf(), source })?;
        let m: Self = serde_json::from_slice(&bytes).map_err(|source| BaselineError::Json { path: path.to_path_buf(), source })?;
        let bad = |field, reason: String| Err(BaselineError::Invalid { record: path.display().to_string(), field, reason });
        if m.horizon == 0 {
            return bad("horizon", "must be at least 1".into());
        }
        if m.weights.len() != 2 * m.horizon {
            return bad("weights", format!("{} rows, expected 2H = {}", m.weights.len(), 2 * m.horizon));
        }
        if m.bias.len() != 2 * m.horizon {
            return bad("bias", format!("{} values, expected 2H = {}", m.bias.len(), 2 * m.horizon));
        }
        let d = m.feature_len();
        if m.feature_mean.len() != d || m.feature_scale.len() != d {
            return bad(
                "feature_mean",
                format!("{} means and {} scales, expected {d} features", m.feature_mean.len(), m.feature_scale.len()),
            );
        }
        if let Some(o) = m.weights.iter().position(|w| w.len() != d) {
            return bad("weights", format!("row {o} has {} weights, expected {d}", m.weights[o].len()));
        }
        if m.weights.iter().flatten().chain(&m.bias).chain(&m.feature_mean).any(|v| !v.is_finite()) {
            return bad("weights", "contains a non-finite number".into());
        }
        if m.feature_scale.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return bad("feature_scale", "every scale must be a positive finite number".into());
        }
        Ok(m)
    }
}

impl Predictor for LinearBaseline {
    fn name(&self) -> &str {
        if self.history_steps == 0 { "Linear" } else { "Linear (state + past positions)" }
    }

    fn predict(&self, _scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        inputs.iter().map(|s| Ok(Prediction { points: self.predict_input(s)?, sigma: None, sigma_along_cross: None })).collect()
    }

    /// The current state and its `history_steps` predecessors.
    fn history(&self) -> usize {
        self.history_steps + 1
    }
}

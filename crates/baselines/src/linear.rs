use std::path::Path;

use actorcast_scene::{DVec2, PredictError, Prediction, Predictor, PredictorInput, Sample, Scene};
use nalgebra::{DMatrix, Matrix3};
use serde::{Deserialize, Serialize};

use crate::error::BaselineError;

/// Fitting settings of the linear baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LinearConfig {
    /// Ridge penalty λ on the *standardised* state features (default 0: ordinary least squares). The
    /// bias is never penalised. λ is in units of samples: λ = n shrinks the weights by about half.
    pub ridge: f64,
}

impl Default for LinearConfig {
    fn default() -> Self {
        Self { ridge: 0.0 }
    }
}

/// Streaming least-squares accumulator: add training samples (from any number of scenes) one at a
/// time, then [`LinearAccumulator::finish`]. Holds O(H) numbers, not the samples.
#[derive(Debug, Clone)]
pub struct LinearAccumulator {
    horizon: usize,
    n: u64,
    /// Σ x (raw features).
    sx: [f64; 3],
    /// Σ x xᵀ.
    sxx: [[f64; 3]; 3],
    /// Σ y, per output (2H: x₁, y₁, x₂, y₂ …).
    sy: Vec<f64>,
    /// Σ x y, `sxy[o][k]`.
    sxy: Vec<[f64; 3]>,
}

impl LinearAccumulator {
    /// An empty accumulator for horizon H.
    pub fn new(horizon: usize) -> Self {
        Self { horizon, n: 0, sx: [0.0; 3], sxx: [[0.0; 3]; 3], sy: vec![0.0; 2 * horizon], sxy: vec![[0.0; 3]; 2 * horizon] }
    }

    /// Number of samples added.
    pub fn len(&self) -> u64 {
        self.n
    }

    /// Whether no sample was added.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Adds one training sample: features [`Sample::state_vector`], targets the actor-frame future.
    /// Rejects a sample of another horizon or with non-finite numbers (naming actor and step).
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
        let x = s.state_vector();
        if x.iter().any(|v| !v.is_finite()) || s.future.iter().any(|p| !p.is_finite()) {
            return Err(BaselineError::Fit(format!("sample (actor {}, step {}) has non-finite state or future", s.actor, s.step)));
        }
        self.n += 1;
        for i in 0..3 {
            self.sx[i] += x[i];
            for j in 0..3 {
                self.sxx[i][j] += x[i] * x[j];
            }
        }
        for (h, p) in s.future.iter().enumerate() {
            for (o, y) in [(2 * h, p.x), (2 * h + 1, p.y)] {
                self.sy[o] += y;
                for (acc, xi) in self.sxy[o].iter_mut().zip(x) {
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
        if self.n == 0 {
            return Err(BaselineError::Fit("no training samples".into()));
        }
        let n = self.n as f64;
        let mean: [f64; 3] = std::array::from_fn(|i| self.sx[i] / n);
        let cov = Matrix3::from_fn(|i, j| self.sxx[i][j] - n * mean[i] * mean[j]);
        let scale: [f64; 3] = std::array::from_fn(|i| {
            let sd = (cov[(i, i)].max(0.0) / n).sqrt();
            if sd > 1e-12 { sd } else { 1.0 }
        });
        // ZᵀZ = S⁻¹ (XᵀX − n μ μᵀ) S⁻¹ (+ λ I).
        let mut a = Matrix3::from_fn(|i, j| cov[(i, j)] / (scale[i] * scale[j]));
        for i in 0..3 {
            a[(i, i)] += cfg.ridge;
        }
        let outs = 2 * self.horizon;
        let ybar: Vec<f64> = self.sy.iter().map(|s| s / n).collect();
        // Zᵀ(Y − Ȳ) = S⁻¹ (XᵀY − n μ Ȳᵀ), 3 × 2H.
        let b = DMatrix::from_fn(3, outs, |i, o| (self.sxy[o][i] - n * mean[i] * ybar[o]) / scale[i]);
        let a = DMatrix::from_fn(3, 3, |i, j| a[(i, j)]);
        let w = match a.clone().cholesky() {
            Some(ch) => ch.solve(&b),
            None => a.svd(true, true).solve(&b, 1e-10).map_err(|e| BaselineError::Fit(format!("least squares failed: {e}")))?,
        };
        let weights: Vec<[f64; 3]> = (0..outs).map(|o| [w[(0, o)], w[(1, o)], w[(2, o)]]).collect();
        if weights.iter().flatten().chain(&ybar).any(|v| !v.is_finite()) {
            return Err(BaselineError::Fit("the solution is not finite".into()));
        }
        Ok(LinearBaseline {
            horizon: self.horizon,
            ridge: cfg.ridge,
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
/// squared error of the 2H outputs). No σ̂.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearBaseline {
    /// Horizon H (2H outputs).
    pub horizon: usize,
    /// The ridge penalty it was fitted with.
    pub ridge: f64,
    /// Number of training samples.
    pub train_samples: u64,
    /// Feature means μ (velocity, acceleration, heading change rate).
    pub feature_mean: [f64; 3],
    /// Feature standard deviations s (1 for a constant feature).
    pub feature_scale: [f64; 3],
    /// Weights on the standardised features, one row per output (x₁, y₁, x₂, y₂, …).
    pub weights: Vec<[f64; 3]>,
    /// Bias per output (the training mean of that output).
    pub bias: Vec<f64>,
}

impl LinearBaseline {
    /// Fits on `samples` (e.g. a whole training split; all of one horizon).
    pub fn fit<'a>(samples: impl IntoIterator<Item = &'a Sample>, cfg: &LinearConfig) -> Result<Self, BaselineError> {
        let mut it = samples.into_iter().peekable();
        let Some(first) = it.peek() else { return Err(BaselineError::Fit("no training samples".into())) };
        let mut acc = LinearAccumulator::new(first.future.len());
        for s in it {
            acc.add(s)?;
        }
        acc.finish(cfg)
    }

    /// The model in raw units: per output (x₁, y₁, x₂, …), `[bias, c_v, c_a, c_ω]` with
    /// output = bias + c_v·v + c_a·a + c_ω·ω.
    pub fn coefficients(&self) -> Vec<[f64; 4]> {
        self.weights
            .iter()
            .zip(&self.bias)
            .map(|(w, b)| {
                let c: [f64; 3] = std::array::from_fn(|i| w[i] / self.feature_scale[i]);
                let b0 = b - (0..3).map(|i| c[i] * self.feature_mean[i]).sum::<f64>();
                [b0, c[0], c[1], c[2]]
            })
            .collect()
    }

    /// Predicts H actor-frame points from a state vector.
    pub fn predict_state(&self, x: [f64; 3]) -> Vec<DVec2> {
        let z: [f64; 3] = std::array::from_fn(|i| (x[i] - self.feature_mean[i]) / self.feature_scale[i]);
        let out = |o: usize| self.bias[o] + (0..3).map(|i| self.weights[o][i] * z[i]).sum::<f64>();
        (0..self.horizon).map(|h| DVec2::new(out(2 * h), out(2 * h + 1))).collect()
    }

    /// Saves as pretty JSON, atomically ([`actorcast_scene::write_atomic`]).
    pub fn save(&self, path: &Path) -> Result<(), BaselineError> {
        let json = serde_json::to_vec_pretty(self).map_err(|source| BaselineError::Json { path: path.to_path_buf(), source })?;
        actorcast_scene::write_atomic(path, &json).map_err(|source| BaselineError::Io { path: path.to_path_buf(), source })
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
        "Linear"
    }

    fn predict(&self, _scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        Ok(inputs
            .iter()
            .map(|s| Prediction { points: self.predict_state(s.state_vector()), sigma: None, sigma_along_cross: None })
            .collect())
    }
}

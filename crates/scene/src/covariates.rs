//! Actor covariates of the σ̂ recalibration (beyond the paper): [`ActorCovariates`] and the per-step
//! log-linear scale model [`CovariateModel`] that [`crate::SigmaCalibration`] can carry.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{SceneError, invalid};
use crate::sample::PredictorInput;
use crate::scene::Scene;

/// Number of actor covariates ([`COVARIATE_NAMES`]).
pub const COVARIATE_COUNT: usize = 4;

/// What each covariate is, in order (also the `names` of a saved [`CovariateModel`], checked on load):
/// ln(1 + |v|) with v the tracked speed (m/s), ln(1 + |a|) with a the longitudinal acceleration
/// (m/s²), ln(1 + 10·|ω|) with ω the yaw rate (rad/s), and ln(1 + n) with n the other tracked actors
/// within [`NEIGHBOUR_RADIUS_M`] at the same time step.
pub const COVARIATE_NAMES: [&str; COVARIATE_COUNT] =
    ["ln1p_speed", "ln1p_abs_acceleration", "ln1p_abs_yaw_rate_x10", "ln1p_neighbours_20m"];

/// Radius of the neighbour count, metres (20 m: the vehicles a driver interacts with in the next
/// seconds at urban speeds).
pub const NEIGHBOUR_RADIUS_M: f64 = 20.0;

/// Standardised covariates are clamped to ±4 standard deviations of the fit data, so an actor unlike
/// any fitted on (e.g. a crowd of 200 pedestrians) cannot scale σ without bound.
const Z_LIMIT: f64 = 4.0;

/// Ridge weight on the slopes β (standardised covariates), a small prior towards "no effect".
const RIDGE: f64 = 1e-3;

/// A covariate whose standard deviation on the fit data is below this carries no information there
/// (e.g. every actor without neighbours); its slope is fixed at 0.
const MIN_SD: f64 = 1e-6;

/// Newton iterations per step (the problem is convex; it converges in under 10).
const NEWTON_MAX_ITERS: usize = 50;

/// What a predictor knows about one actor at t_j that says how predictable it is: the
/// [`COVARIATE_NAMES`], computed by [`ActorCovariates::of`] from the actor's tracked state and the
/// scene at the same step (nothing from the future).
///
/// The network's σ̂ is one number per horizon step on real traffic (spread under 1 %): it does not
/// tell a parked-then-moving car from a car cruising on an empty road. On 44 cross-fitted real WOMD
/// scenes these four covariates, in a log-linear scale model ([`CovariateModel`]), lower the held-out
/// negative log-likelihood by about 0.16 nats per step at the same calibration error, and halve the
/// scene-to-scene spread of the error scale at 3 s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActorCovariates {
    values: [f64; COVARIATE_COUNT],
}

impl ActorCovariates {
    /// The covariates of the actor of `input` in `scene` (neighbours: other tracks with a state at
    /// `input.step` within [`NEIGHBOUR_RADIUS_M`] of the actor's position).
    pub fn of(scene: &Scene, input: &PredictorInput) -> Self {
        let c = &input.current;
        let neighbours = scene
            .tracks
            .iter()
            .enumerate()
            .filter(|&(j, t)| {
                j != input.track_index
                    && t.state_at(input.step)
                        .is_some_and(|o| (o.position - c.position).length_squared() < NEIGHBOUR_RADIUS_M * NEIGHBOUR_RADIUS_M)
            })
            .count();
        Self {
            values: [
                c.speed().abs().ln_1p(),
                c.longitudinal_acceleration().abs().ln_1p(),
                (10.0 * c.yaw_rate.abs()).ln_1p(),
                (neighbours as f64).ln_1p(),
            ],
        }
    }

    /// Covariates from their values (in [`COVARIATE_NAMES`] order), each finite.
    pub fn from_values(values: [f64; COVARIATE_COUNT]) -> Result<Self, SceneError> {
        for (k, &v) in values.iter().enumerate() {
            crate::error::finite(|| "actor covariates".to_string(), field_name(k), v)?;
        }
        Ok(Self { values })
    }

    /// The values, in [`COVARIATE_NAMES`] order.
    pub fn values(&self) -> [f64; COVARIATE_COUNT] {
        self.values
    }
}

fn field_name(k: usize) -> &'static str {
    COVARIATE_NAMES.get(k).copied().unwrap_or("covariate")
}

/// A per-horizon-step log-linear model of the error scale in the [`ActorCovariates`]:
/// σ̂ is multiplied by f_h(x) = exp(β_h · z) before the step's map, with z = clamp((x − μ)/s, ±4) the
/// covariates standardised by the fit data's mean μ and standard deviation s.
///
/// Fitting ([`CovariateModel::fit`]), per step: (a_h, β_h) maximise the half-normal likelihood of the
/// errors under σ = σ̂·exp(a_h + β_h·z), i.e. minimise mean(η + r² e^{−2η}/2) + λ|β|²/2 with
/// η = a_h + β_h·z and r = d/σ̂ (convex; Newton's method), λ = 10⁻³. The intercept a_h is dropped:
/// the step map fitted afterwards on the adjusted σ̂ sets the scale (and the calibration), the model
/// only says which actors get more or less of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CovariateModel {
    /// [`COVARIATE_NAMES`], so a file written for other covariates is refused.
    pub names: Vec<String>,
    /// Mean of each covariate on the fit data.
    pub mean: Vec<f64>,
    /// Standard deviation of each covariate on the fit data (> 0).
    pub sd: Vec<f64>,
    /// Slopes β_h per horizon step (one value per covariate).
    pub beta: Vec<Vec<f64>>,
}

type Vec5 = SVector<f64, { COVARIATE_COUNT + 1 }>;
type Mat5 = SMatrix<f64, { COVARIATE_COUNT + 1 }, { COVARIATE_COUNT + 1 }>;

impl CovariateModel {
    /// Fits on per-step (d, σ̂) pairs whose i-th pair at every step belongs to `covariates[i]` (as
    /// [`crate::step_errors`] gives them). The pairs must be valid (d ≥ 0, σ̂ > 0, finite) and every
    /// step must hold one pair per covariate row.
    pub fn fit(steps: &[Vec<(f64, f64)>], covariates: &[ActorCovariates]) -> Result<Self, SceneError> {
        let n = covariates.len();
        if n == 0 {
            return Err(invalid("covariate fit", "covariates", "no actors to fit on"));
        }
        if let Some(h) = steps.iter().position(|s| s.len() != n) {
            return Err(invalid(
                format!("covariate fit: horizon step {h}"),
                "pairs",
                format!("{} errors for {n} covariate rows", steps[h].len()),
            ));
        }
        let nf = n as f64;
        let mut mean = [0.0; COVARIATE_COUNT];
        for c in covariates {
            for (m, v) in mean.iter_mut().zip(c.values) {
                *m += v / nf;
            }
        }
        let mut sd = [0.0; COVARIATE_COUNT];
        for c in covariates {
            for ((s, v), m) in sd.iter_mut().zip(c.values).zip(mean) {
                *s += (v - m) * (v - m) / nf;
            }
        }
        let informative = sd.map(|v| v.sqrt() >= MIN_SD);
        let sd = sd.map(|v| v.sqrt().max(MIN_SD));
        let z: Vec<Vec5> = covariates
            .iter()
            .map(|c| {
                let mut x = Vec5::zeros();
                x[0] = 1.0;
                for k in 0..COVARIATE_COUNT {
                    x[k + 1] = if informative[k] { ((c.values[k] - mean[k]) / sd[k]).clamp(-Z_LIMIT, Z_LIMIT) } else { 0.0 };
                }
                x
            })
            .collect();
        let mut beta = Vec::with_capacity(steps.len());
        for (h, pairs) in steps.iter().enumerate() {
            let r2: Vec<f64> = pairs.iter().map(|&(d, s)| (d / s) * (d / s)).collect();
            let ms = r2.iter().sum::<f64>() / nf;
            if !(ms.is_finite() && ms > 0.0) {
                return Err(invalid(format!("covariate fit: horizon step {h}"), "pairs", "the errors are all zero (no scale to model)"));
            }
            let w = newton(&z, &r2, &informative);
            beta.push((1..=COVARIATE_COUNT).map(|k| w[k]).collect());
        }
        let model = Self { names: COVARIATE_NAMES.iter().map(|s| s.to_string()).collect(), mean: mean.to_vec(), sd: sd.to_vec(), beta };
        model.validate("covariate fit", steps.len())?;
        Ok(model)
    }

    /// The factor f_h(x) = exp(β_h · z) at horizon step `step` (0-based; the model must cover it, as a
    /// validated [`crate::SigmaCalibration`]'s does).
    pub fn factor(&self, step: usize, x: &ActorCovariates) -> f64 {
        let Some(b) = self.beta.get(step) else { return 1.0 };
        let eta: f64 = (0..COVARIATE_COUNT).map(|k| b[k] * ((x.values[k] - self.mean[k]) / self.sd[k]).clamp(-Z_LIMIT, Z_LIMIT)).sum();
        eta.exp()
    }

    /// Checks names, sizes and numbers; `horizon` is the calibration's H.
    pub(crate) fn validate(&self, record: &str, horizon: usize) -> Result<(), SceneError> {
        if self.names.len() != COVARIATE_COUNT || self.names.iter().zip(COVARIATE_NAMES).any(|(a, b)| a != b) {
            return Err(invalid(
                record,
                "names",
                format!("{:?} are not the covariates this version computes ({COVARIATE_NAMES:?})", self.names),
            ));
        }
        for (field, v) in [("mean", &self.mean), ("sd", &self.sd)] {
            if v.len() != COVARIATE_COUNT {
                return Err(invalid(record, field, format!("{} values for {COVARIATE_COUNT} covariates", v.len())));
            }
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(invalid(record, field, format!("{} of {} is not finite", v[k], COVARIATE_NAMES[k])));
            }
        }
        if let Some(k) = self.sd.iter().position(|&s| s <= 0.0) {
            return Err(invalid(record, "sd", format!("{} of {} is not positive", self.sd[k], COVARIATE_NAMES[k])));
        }
        if self.beta.len() != horizon {
            return Err(invalid(record, "beta", format!("{} steps of slopes for a calibration of H = {horizon} steps", self.beta.len())));
        }
        for (h, b) in self.beta.iter().enumerate() {
            if b.len() != COVARIATE_COUNT {
                return Err(invalid(format!("{record}: step {h}"), "beta", format!("{} slopes for {COVARIATE_COUNT} covariates", b.len())));
            }
            if let Some(k) = b.iter().position(|x| !x.is_finite()) {
                return Err(invalid(format!("{record}: step {h}"), "beta", format!("slope {k} = {} is not finite", b[k])));
            }
        }
        Ok(())
    }
}

/// Newton's method on mean(η + r² e^{−2η}/2) + λ|β|²/2, η = w·z (z₀ = 1 the intercept), with step
/// halving so the loss never rises. Uninformative covariates keep w = 0. Returns w.
fn newton(z: &[Vec5], r2: &[f64], informative: &[bool; COVARIATE_COUNT]) -> Vec5 {
    let nf = z.len() as f64;
    let loss = |w: &Vec5| -> f64 {
        let data: f64 = z
            .iter()
            .zip(r2)
            .map(|(x, &y)| {
                let eta = w.dot(x);
                eta + 0.5 * y * (-2.0 * eta).exp()
            })
            .sum::<f64>()
            / nf;
        data + 0.5 * RIDGE * w.rows(1, COVARIATE_COUNT).norm_squared()
    };
    let mut w = Vec5::zeros();
    // Start at the likelihood scale: e^{2a} = mean(r²).
    w[0] = 0.5 * (r2.iter().sum::<f64>() / nf).ln();
    let mut current = loss(&w);
    for _ in 0..NEWTON_MAX_ITERS {
        let mut g = Vec5::zeros();
        let mut hess = Mat5::zeros();
        for (x, &y) in z.iter().zip(r2) {
            let q = y * (-2.0 * w.dot(x)).exp();
            g += x * ((1.0 - q) / nf);
            hess += x * x.transpose() * (2.0 * q / nf);
        }
        for k in 1..=COVARIATE_COUNT {
            g[k] += RIDGE * w[k];
            hess[(k, k)] += RIDGE;
            if !informative[k - 1] {
                // Pin the slope at 0: no gradient, unit curvature, no coupling.
                g[k] = 0.0;
                for j in 0..=COVARIATE_COUNT {
                    hess[(k, j)] = 0.0;
                    hess[(j, k)] = 0.0;
                }
                hess[(k, k)] = 1.0;
            }
        }
        let Some(step) = hess.cholesky().map(|c| c.solve(&g)) else { break };
        let mut t = 1.0;
        let mut accepted = false;
        while t > 1e-6 {
            let cand = w - step * t;
            let l = loss(&cand);
            if l.is_finite() && l <= current {
                let done = (current - l).abs() < 1e-12 || (step * t).amax() < 1e-9;
                w = cand;
                current = l;
                accepted = true;
                if done {
                    return w;
                }
                break;
            }
            t *= 0.5;
        }
        if !accepted {
            break;
        }
    }
    w
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn newton_recovers_a_known_log_linear_scale() {
        // r = |N(0, 1)|·exp(0.5·z₁) with z₁ uniform: the slope on covariate 1 is 0.5, the others 0.
        let mut state = 7u64;
        let mut unif = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let n = 20_000;
        let mut cov = Vec::with_capacity(n);
        let mut pairs = Vec::with_capacity(n);
        for _ in 0..n {
            let x = [unif() * 2.0, unif(), unif(), 0.3];
            let (u1, u2) = (unif(), unif());
            let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            cov.push(ActorCovariates::from_values(x).unwrap());
            pairs.push((g.abs() * (0.5 * x[0]).exp(), 1.0));
        }
        let m = CovariateModel::fit(&[pairs], &cov).unwrap();
        // β on the standardised covariate = 0.5 · sd(x₀) (uniform on [0, 2]: sd = 2/√12).
        let expect = 0.5 * 2.0 / 12f64.sqrt();
        assert!((m.beta[0][0] - expect).abs() < 0.03, "{:?}", m.beta);
        assert!(m.beta[0][1].abs() < 0.03 && m.beta[0][2].abs() < 0.03, "{:?}", m.beta);
        // A constant covariate carries nothing.
        assert_eq!(m.beta[0][3], 0.0);
    }
}

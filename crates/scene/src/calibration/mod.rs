//! σ̂ recalibration per horizon step: [`SigmaCalibration`], [`Calibrated`](crate::Calibrated) (see
//! `SigmaCalibration`'s docs). The maps and their application are here; the fits in `fit.rs`, the
//! JSON file in `file.rs`, and the calibration error they are measured by in `reliability.rs`.

mod file;
mod fit;
mod reliability;

use serde::{Deserialize, Serialize};

use crate::covariates::{ActorCovariates, CovariateModel};
use crate::error::{SceneError, invalid};
use crate::predict::Prediction;
use crate::sample::PredictorInput;
use crate::scene::Scene;

pub(crate) use fit::qq_slope;
pub use fit::step_errors;
pub use reliability::{ReliabilityCounts, ReliabilityDiagram, calibration_error, calibration_levels, half_normal_quantile};

/// The file format version [`SigmaCalibration::save`] writes. [`SigmaCalibration::load`] accepts it
/// and version 1 (the same file without `covariates`).
pub const CALIBRATION_VERSION: u32 = 2;

/// Default threshold of [`CalibrationMethod::Auto`]: a step whose scaled calibration error stays above
/// 0.02 (2 percentage points of coverage, on average over the levels) gets the isotonic map.
pub const DEFAULT_CALIBRATION_THRESHOLD: f64 = 0.02;

/// How [`SigmaCalibration::fit`] maps σ̂ at each horizon step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum CalibrationMethod {
    /// Temperature scaling σ' = s_h·σ̂ at every step, s_h by maximum half-normal likelihood.
    Scaling,
    /// Quantile scaling σ' = q_h·σ̂ at every step, q_h matched to the calibration error's own
    /// quantiles: the least-squares slope through the origin of the half-normal Q–Q plot of
    /// r = d/σ̂ at the diagram's levels p = 0.05 … 0.95, q_h = Σ_p z_p r̂_p / Σ_p z_p² (r̂_p the
    /// empirical p-quantile of r, z_p = √2·erfinv(p)). The likelihood scale of
    /// [`CalibrationMethod::Scaling`] is the root mean square of r, which the largest errors pull up
    /// when r is heavier-tailed than half-normal (as real traffic's are); the quantile scale fits the
    /// coverage the diagram measures instead.
    Quantile,
    /// The isotonic map σ̂ → σ' ([`StepMap::Isotonic`]) at every step.
    Isotonic,
    /// Scaling, and the isotonic map at the steps where scaling leaves the calibration error
    /// ([`calibration_error`], on the fit data) above `threshold` and the isotonic map lowers it.
    Auto {
        /// Calibration error above which a step tries the isotonic map, in [0, 1].
        threshold: f64,
    },
}

impl Default for CalibrationMethod {
    /// [`CalibrationMethod::Auto`] with [`DEFAULT_CALIBRATION_THRESHOLD`].
    fn default() -> Self {
        CalibrationMethod::Auto { threshold: DEFAULT_CALIBRATION_THRESHOLD }
    }
}

/// The map σ̂ → σ' of one horizon step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum StepMap {
    /// σ' = scale·σ̂ (finite, > 0).
    Scale(f64),
    /// A strictly increasing piecewise-linear map through the knots (σ̂_k, σ'_k); below the first and
    /// above the last knot it continues proportionally (σ' = σ̂·σ'_k/σ̂_k), so it is monotone, positive
    /// and continuous for every σ̂ > 0.
    ///
    /// Fitting (per step): the errors are sorted by σ̂ and cut into bins of equal count (at least 250
    /// errors, at most 20 bins; equal σ̂ never straddle a cut). Within a bin the probability integral
    /// transform u = erf(d/(σ̂√2)) has the recalibration map R(p) = P̂(u ≤ p) of Kuleshov et al. (2018),
    /// monotone by construction; its recalibrated half-normal quantiles are σ̂·√2·erfinv(R⁻¹(p)), which
    /// is σ̂ times the empirical p-quantile q̂_p of r = d/σ̂. One σ per point must keep the half-normal
    /// shape, so the bin's scale is the one whose quantiles z_p = √2·erfinv(p) match q̂_p best at the
    /// diagram's levels p = 0.05 … 0.95 jointly: the least-squares slope through the origin of the
    /// half-normal Q–Q plot, s_b = Σ_p z_p q̂_p / Σ_p z_p². The bin's knot is (median σ̂, s_b·median σ̂).
    /// Pool-adjacent-violators (weighted by bin counts) then pools neighbouring bins until σ' strictly
    /// increases with σ̂: isotonic least squares of σ' on σ̂, so a larger σ̂ never gets a smaller σ'.
    /// With a single bin the map is a scaling fitted by quantile matching instead of likelihood.
    Isotonic {
        /// Knot abscissae σ̂_k, strictly increasing, > 0.
        sigma_hat: Vec<f64>,
        /// Knot values σ'_k, strictly increasing, > 0.
        sigma: Vec<f64>,
    },
}

impl StepMap {
    /// σ' for a predicted σ̂ (> 0). The map must be valid (as every map inside a
    /// [`SigmaCalibration`] is).
    fn map(&self, s: f64) -> f64 {
        match self {
            StepMap::Scale(k) => k * s,
            StepMap::Isotonic { sigma_hat: x, sigma: y } => {
                let (Some(&x0), Some(&xn), Some(&y0), Some(&yn)) = (x.first(), x.last(), y.first(), y.last()) else {
                    return s;
                };
                if s <= x0 {
                    return s * (y0 / x0);
                }
                if s >= xn {
                    return s * (yn / xn);
                }
                // x[k-1] < s < x[k] with 1 ≤ k < len.
                let k = x.partition_point(|&v| v <= s);
                let (xa, xb, ya, yb) = (x[k - 1], x[k], y[k - 1], y[k]);
                ya + (yb - ya) * (s - xa) / (xb - xa)
            }
        }
    }

    fn validate(&self, record: &dyn Fn() -> String) -> Result<(), SceneError> {
        match self {
            StepMap::Scale(k) => {
                if !(k.is_finite() && *k > 0.0) {
                    return Err(invalid(record(), "scale", format!("{k} is not a positive finite number")));
                }
            }
            StepMap::Isotonic { sigma_hat, sigma } => {
                if sigma_hat.is_empty() {
                    return Err(invalid(record(), "sigma_hat", "no knots"));
                }
                if sigma_hat.len() != sigma.len() {
                    return Err(invalid(record(), "sigma", format!("{} values for {} knots", sigma.len(), sigma_hat.len())));
                }
                for (field, v) in [("sigma_hat", sigma_hat), ("sigma", sigma)] {
                    if let Some(k) = v.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                        return Err(invalid(record(), field, format!("knot {k} = {} is not a positive finite number", v[k])));
                    }
                    if let Some(k) = v.windows(2).position(|w| w[1] <= w[0]) {
                        return Err(invalid(
                            record(),
                            field,
                            format!("not strictly increasing (monotone): knot {} = {} ≥ knot {} = {}", k, v[k], k + 1, v[k + 1]),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// What a fit measured at one step, on its own fit data.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitStats {
    /// Errors the step was fitted on.
    pub samples: u64,
    /// [`calibration_error`] of the raw σ̂.
    pub raw_error: f64,
    /// [`calibration_error`] after the map (in-sample, so optimistic; measure on another split).
    pub error: f64,
}

/// The calibration of one horizon step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepCalibration {
    /// The map σ̂ → σ'.
    pub map: StepMap,
    /// What the fit measured (absent for hand-made calibrations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitStats>,
}

/// A per-horizon-step map from the predicted σ̂ to a calibrated σ', fitted on held-out predictions
/// (issue #15: "recalibration fitted on the validation split").
///
/// Eq. 4 of the paper models the displacement error as half-normal, d ~ FN(0, σ̂²), whose CDF is
/// erf(d / (σ̂√2)): "we expect 68 % of observed errors to be within the predicted one sigma". A network
/// trained with Eq. 5 need not honour that on unseen data (σ̂ is typically too large at 1 s and too
/// small at 3 s), so a `SigmaCalibration` maps each predicted σ̂ at horizon step h to a calibrated σ'
/// and leaves the positions alone. Two maps per step ([`StepMap`]):
///
/// * **Temperature scaling** ([`CalibrationMethod::Scaling`]): σ' = s_h·σ̂, with s_h the maximum
///   half-normal likelihood scale. The negative log-likelihood Σ_i d_i²/(2 s² σ̂_i²) + log(s σ̂_i) is
///   minimised at the closed form s_h² = mean(d²/σ̂²).
/// * **Quantile scaling** ([`CalibrationMethod::Quantile`]): σ' = q_h·σ̂, with q_h fitted to the
///   quantiles of d/σ̂ at the diagram's levels, robust to the heavy tails that pull the likelihood
///   scale up.
/// * **Isotonic** ([`CalibrationMethod::Isotonic`]): a monotone piecewise-linear map σ̂ → σ'
///   (see [`StepMap::Isotonic`] for the construction) for a step whose miscalibration depends on σ̂
///   itself, which one scale cannot fix.
///
/// [`CalibrationMethod::Auto`] scales every step and switches a step to the isotonic map only where
/// scaling leaves the calibration error above a threshold and the isotonic map lowers it.
///
/// The calibration error is the one of the report's reliability diagrams (Fig. 4;
/// [`ReliabilityDiagram::calibration_error`]): at the levels p = 0.05, 0.10, …, 0.95,
/// the fraction of errors within the half-normal p-quantile q_p = σ·√2·erfinv(p), and the mean absolute
/// gap to p ([`calibration_error`]).
///
/// **Actor covariates** (beyond the paper; [`SigmaCalibration::fit_errors_with_covariates`]): the map
/// can carry a [`CovariateModel`] that first multiplies σ̂ by exp(β_h·z) of the actor's
/// [`ActorCovariates`] (speed, acceleration, yaw rate, neighbours), so σ' = map_h(σ̂·f_h(x)). It
/// gives the σ of a network whose σ̂ is one number per step a per-actor resolution; such a map needs
/// the covariates to apply ([`SigmaCalibration::apply_for`]); [`SigmaCalibration::apply_in`]
/// computes them from the scene, as [`Calibrated`] and the zoo's `TrainedModel` do.
///
/// A calibration is saved as JSON ([`SigmaCalibration::save`], atomically) and loaded with every
/// number validated ([`SigmaCalibration::load`]); [`Calibrated`](crate::Calibrated) wraps any [`Predictor`].
///
/// The file (`calibration.json` in a model directory):
///
/// ```json
/// {
///   "version": 2,
///   "method": { "auto": { "threshold": 0.02 } },
///   "steps": [
///     { "map": { "scale": 0.83 }, "fit": { "samples": 5120, "raw_error": 0.11, "error": 0.006 } },
///     { "map": { "isotonic": { "sigma_hat": [0.4, 0.9, 2.1], "sigma": [0.5, 1.2, 3.4] } },
///       "fit": { "samples": 5120, "raw_error": 0.14, "error": 0.009 } }
///   ]
/// }
/// ```
///
/// `method` is `"scaling"`, `"quantile"`, `"isotonic"`, `{"auto": {"threshold": t}}`, or absent for a
/// hand-made calibration ([`SigmaCalibration::from_scales`]); `fit` is absent there too. A map with
/// covariates adds `"covariates": {"names": [...], "mean": [...], "sd": [...], "beta": [[...], ...]}`
/// ([`CovariateModel`]; the step maps then apply to σ̂·f_h(x)).
///
/// Every instance is valid: built by [`SigmaCalibration::fit`], [`SigmaCalibration::new`],
/// [`SigmaCalibration::from_scales`] or [`SigmaCalibration::load`], all of which validate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SigmaCalibration {
    version: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    method: Option<CalibrationMethod>,
    steps: Vec<StepCalibration>,
    #[serde(skip_serializing_if = "Option::is_none")]
    covariates: Option<CovariateModel>,
}

impl SigmaCalibration {
    /// A calibration from its steps (step h = index h, 0-based), validated.
    pub fn new(method: Option<CalibrationMethod>, steps: Vec<StepCalibration>) -> Result<Self, SceneError> {
        let cal = Self { version: CALIBRATION_VERSION, method, steps, covariates: None };
        cal.validate("sigma calibration")?;
        Ok(cal)
    }

    /// The covariate model applied before the step maps, if any.
    pub fn covariates(&self) -> Option<&CovariateModel> {
        self.covariates.as_ref()
    }

    /// Whether applying it needs the actor's [`ActorCovariates`] (it carries a [`CovariateModel`]).
    pub fn needs_covariates(&self) -> bool {
        self.covariates.is_some()
    }

    /// Temperature scaling with given scales, one per horizon step (σ' = `scales[h]`·σ̂).
    pub fn from_scales(scales: &[f64]) -> Result<Self, SceneError> {
        Self::new(None, scales.iter().map(|&s| StepCalibration { map: StepMap::Scale(s), fit: None }).collect())
    }

    /// Horizon H (number of steps).
    pub fn horizon(&self) -> usize {
        self.steps.len()
    }

    /// The method it was fitted with (`None` for a hand-made calibration).
    pub fn method(&self) -> Option<CalibrationMethod> {
        self.method
    }

    /// The per-step maps (index h = horizon step h + 1).
    pub fn steps(&self) -> &[StepCalibration] {
        &self.steps
    }

    /// σ' for σ̂ = `sigma_hat` at horizon step `step` (0-based). Strictly increasing in σ̂. A map
    /// with covariates needs them: see [`SigmaCalibration::sigma_for`].
    pub fn sigma(&self, step: usize, sigma_hat: f64) -> Result<f64, SceneError> {
        self.sigma_for(step, sigma_hat, None)
    }

    /// σ' for σ̂ = `sigma_hat` at horizon step `step` (0-based) of an actor with `covariates`
    /// (required when [`SigmaCalibration::needs_covariates`], ignored otherwise). Strictly
    /// increasing in σ̂.
    pub fn sigma_for(&self, step: usize, sigma_hat: f64, covariates: Option<&ActorCovariates>) -> Result<f64, SceneError> {
        let Some(st) = self.steps.get(step) else {
            return Err(invalid(format!("horizon step {step}"), "step", format!("the calibration covers H = {} steps", self.horizon())));
        };
        check_sigma(&|| format!("horizon step {step}"), sigma_hat)?;
        Ok(st.map.map(sigma_hat * self.factor(step, covariates)?))
    }

    /// The covariate factor f_h(x) of step `step` (1 without a covariate model).
    fn factor(&self, step: usize, covariates: Option<&ActorCovariates>) -> Result<f64, SceneError> {
        match (&self.covariates, covariates) {
            (None, _) => Ok(1.0),
            (Some(m), Some(x)) => Ok(m.factor(step, x)),
            (Some(_), None) => Err(invalid(
                "sigma calibration",
                "covariates",
                "this map scales σ̂ by the actor's covariates, and none were given (ActorCovariates::of)",
            )),
        }
    }

    /// Replaces the prediction's σ̂ by the calibrated σ', point by point (positions unchanged). A
    /// prediction without σ̂ is left as it is; one with σ̂ must have H = [`SigmaCalibration::horizon`]
    /// of them, each positive and finite (nothing is changed on error). Along/cross-track σ
    /// ([`Prediction::sigma_along_cross`]) are scaled by each step's σ'/σ̂, so they keep their ratio
    /// and stay equivalent to the calibrated radial σ'.
    pub fn apply(&self, prediction: &mut Prediction) -> Result<(), SceneError> {
        self.apply_for(prediction, None)
    }

    /// [`SigmaCalibration::apply`] to the prediction of `input` in `scene`, with the actor's
    /// [`ActorCovariates`] computed from the scene when the map needs them: what every predictor
    /// wrapper calls.
    pub fn apply_in(&self, scene: &Scene, input: &PredictorInput, prediction: &mut Prediction) -> Result<(), SceneError> {
        let x = self.needs_covariates().then(|| ActorCovariates::of(scene, input));
        self.apply_for(prediction, x.as_ref())
    }

    /// [`SigmaCalibration::apply`] for the actor with `covariates` (required when
    /// [`SigmaCalibration::needs_covariates`], ignored otherwise).
    pub fn apply_for(&self, prediction: &mut Prediction, covariates: Option<&ActorCovariates>) -> Result<(), SceneError> {
        if prediction.sigma.is_some() {
            self.factor(0, covariates)?;
        }
        let Some(sigma) = &mut prediction.sigma else {
            return Ok(());
        };
        if sigma.len() != self.steps.len() {
            return Err(invalid("prediction", "sigma", format!("{} σ̂ for a calibration of H = {} steps", sigma.len(), self.steps.len())));
        }
        for (h, &s) in sigma.iter().enumerate() {
            check_sigma(&|| format!("prediction horizon step {h}"), s)?;
        }
        if let Some(ac) = &prediction.sigma_along_cross
            && ac.len() != sigma.len()
        {
            return Err(invalid("prediction", "sigma_along_cross", format!("{} pairs for {} σ̂", ac.len(), sigma.len())));
        }
        for (h, (s, st)) in sigma.iter_mut().zip(&self.steps).enumerate() {
            let mapped = st.map.map(*s * self.factor(h, covariates)?);
            // Along/cross-track σ keep their ratio: both scale with the radial σ̂ they are equivalent to.
            if let Some(ac) = &mut prediction.sigma_along_cross {
                ac[h] = ac[h].scaled(mapped / *s);
            }
            *s = mapped;
        }
        Ok(())
    }

    fn validate(&self, record: &str) -> Result<(), SceneError> {
        if !(1..=CALIBRATION_VERSION).contains(&self.version) {
            return Err(invalid(record, "version", format!("{} is not a supported version (1 … {CALIBRATION_VERSION})", self.version)));
        }
        if let Some(m) = &self.covariates {
            if self.version < 2 {
                return Err(invalid(record, "covariates", "version 1 files have no covariates"));
            }
            m.validate(&format!("{record}: covariates"), self.steps.len())?;
        }
        if let Some(CalibrationMethod::Auto { threshold }) = self.method
            && !(threshold.is_finite() && (0.0..=1.0).contains(&threshold))
        {
            return Err(invalid(record, "threshold", format!("{threshold} is not in [0, 1]")));
        }
        if self.steps.is_empty() {
            return Err(invalid(record, "steps", "no horizon steps"));
        }
        for (h, st) in self.steps.iter().enumerate() {
            let at = || format!("{record}: step {h}");
            st.map.validate(&at)?;
            if let Some(f) = &st.fit {
                if f.samples == 0 {
                    return Err(invalid(at(), "samples", "a fit needs at least one error"));
                }
                for (field, v) in [("raw_error", f.raw_error), ("error", f.error)] {
                    if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                        return Err(invalid(at(), field, format!("{v} is not a calibration error in [0, 1]")));
                    }
                }
            }
        }
        Ok(())
    }
}

fn check_sigma(record: &dyn Fn() -> String, s: f64) -> Result<(), SceneError> {
    crate::error::finite(record, "sigma_hat", s)?;
    if s <= 0.0 {
        return Err(invalid(record(), "sigma_hat", format!("{s} is not positive")));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn isotonic_map_interpolates_and_extrapolates_proportionally() {
        let m = StepMap::Isotonic { sigma_hat: vec![1.0, 2.0], sigma: vec![2.0, 3.0] };
        assert_eq!(m.map(0.5), 1.0);
        assert_eq!(m.map(1.5), 2.5);
        assert_eq!(m.map(4.0), 6.0);
        assert_eq!(m.map(1.0), 2.0);
        assert_eq!(m.map(2.0), 3.0);
    }
}

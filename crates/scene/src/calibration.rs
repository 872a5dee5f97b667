//! σ̂ recalibration per horizon step: [`SigmaCalibration`], [`Calibrated`] (see `SigmaCalibration`'s docs).

use std::path::Path;

use serde::{Deserialize, Serialize};
use statrs::function::erf::erf_inv;

use crate::covariates::{ActorCovariates, CovariateModel};
use crate::error::{SceneError, invalid};
use crate::predict::Prediction;
use crate::sample::{PredictorInput, Sample};
use crate::scene::Scene;

/// The file format version [`SigmaCalibration::save`] writes. [`SigmaCalibration::load`] accepts it
/// and version 1 (the same file without `covariates`).
pub const CALIBRATION_VERSION: u32 = 2;

/// Default threshold of [`CalibrationMethod::Auto`]: a step whose scaled calibration error stays above
/// 0.02 (2 percentage points of coverage, on average over the levels) gets the isotonic map.
pub const DEFAULT_CALIBRATION_THRESHOLD: f64 = 0.02;

/// The isotonic map uses σ̂-bins of at least this many errors (fewer bins on small data).
const ISOTONIC_MIN_PER_BIN: usize = 250;
/// … and at most this many bins (knots) per step.
const ISOTONIC_MAX_BINS: usize = 20;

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
/// `actorcast_metrics::ReliabilityDiagram::calibration_error`): at the levels p = 0.05, 0.10, …, 0.95,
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

/// The unvalidated file contents.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCalibration {
    version: u32,
    #[serde(default)]
    method: Option<CalibrationMethod>,
    steps: Vec<StepCalibration>,
    #[serde(default)]
    covariates: Option<CovariateModel>,
}

/// The confidence levels of the calibration error: p = 0.05, 0.10, …, 0.95 (19 levels, as
/// `actorcast_metrics::default_levels`).
pub fn calibration_levels() -> [f64; 19] {
    std::array::from_fn(|k| (k + 1) as f64 * 0.05)
}

/// z_p = √2·erfinv(p) at the [`calibration_levels`]: the half-normal p-quantile of σ = 1.
fn level_quantiles() -> [f64; 19] {
    calibration_levels().map(|p| std::f64::consts::SQRT_2 * erf_inv(p))
}

/// The calibration error of (d, σ) pairs: mean over the [`calibration_levels`] p of |observed − p|,
/// where "observed" is the fraction of pairs with d ≤ σ·√2·erfinv(p) (the half-normal p-quantile of
/// Eq. 4). Equal to `actorcast_metrics::ReliabilityDiagram::calibration_error` over the same pairs
/// (same boundary rule); NaN for no pairs. Pairs whose σ is not positive are counted as outside.
pub fn calibration_error(pairs: &[(f64, f64)]) -> f64 {
    if pairs.is_empty() {
        return f64::NAN;
    }
    let z = level_quantiles();
    let mut bins = [0u64; 20];
    for &(d, s) in pairs {
        // d ≤ q_p counts as within; the factor absorbs the rounding of σ·z / σ at the boundary.
        let r = d / s * (1.0 - 4.0 * f64::EPSILON);
        let k = if r.is_nan() { z.len() } else { z.partition_point(|&v| v < r) };
        bins[k] += 1;
    }
    let n = pairs.len() as f64;
    let mut cum = 0u64;
    let levels = calibration_levels();
    levels
        .iter()
        .zip(&bins)
        .map(|(p, b)| {
            cum += b;
            (cum as f64 / n - p).abs()
        })
        .sum::<f64>()
        / levels.len() as f64
}

/// The displacement errors of (sample, prediction) pairs, grouped by horizon step: `out[h]` holds
/// (d, σ̂) of every pair at step h, d = |`future[h]` − `points[h]`| (Eq. 1, both in the sample's actor
/// frame). Every prediction must carry σ̂, and every pair the same horizon H = `points.len()` =
/// `future.len()` = `sigma.len()`; numbers must be finite, σ̂ > 0.
pub fn step_errors<'a>(pairs: impl IntoIterator<Item = (&'a Sample, &'a Prediction)>) -> Result<Vec<Vec<(f64, f64)>>, SceneError> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut horizon = None;
    for (i, (sample, pred)) in pairs.into_iter().enumerate() {
        let record = || format!("calibration data: pair {i} (track {} step {})", sample.track_index, sample.step);
        let Some(sigma) = &pred.sigma else {
            return Err(invalid(record(), "sigma", "the prediction has no σ̂ to calibrate"));
        };
        let h = pred.points.len();
        if h == 0 {
            return Err(invalid(record(), "points", "the prediction is empty"));
        }
        match horizon {
            None => {
                horizon = Some(h);
                out = vec![Vec::new(); h];
            }
            Some(expected) if expected != h => {
                return Err(invalid(record(), "points", format!("{h} points, but the first pair has H = {expected}")));
            }
            Some(_) => {}
        }
        if sample.future.len() != h {
            return Err(invalid(record(), "future", format!("{} ground-truth positions for {h} predicted points", sample.future.len())));
        }
        if sigma.len() != h {
            return Err(invalid(record(), "sigma", format!("{} σ̂ for {h} predicted points", sigma.len())));
        }
        for (k, ((p, f), &s)) in pred.points.iter().zip(&sample.future).zip(sigma).enumerate() {
            let at = || format!("{} horizon step {k}", record());
            if !p.is_finite() {
                return Err(invalid(at(), "points", format!("{p:?} is not finite")));
            }
            if !f.is_finite() {
                return Err(invalid(at(), "future", format!("{f:?} is not finite")));
            }
            check_sigma(&at, s)?;
            out[k].push(((*f - *p).length(), s));
        }
    }
    if out.is_empty() {
        return Err(invalid("calibration data", "pairs", "no (sample, prediction) pairs to fit on"));
    }
    Ok(out)
}

fn check_sigma(record: &dyn Fn() -> String, s: f64) -> Result<(), SceneError> {
    crate::error::finite(record, "sigma_hat", s)?;
    if s <= 0.0 {
        return Err(invalid(record(), "sigma_hat", format!("{s} is not positive")));
    }
    Ok(())
}

/// Maximum half-normal likelihood scale: s² = mean(d²/σ̂²) (the NLL Σ d²/(2s²σ̂²) + log s σ̂ has
/// derivative n/s − Σ d²/(s³σ̂²)).
fn ml_scale(pairs: &[(f64, f64)]) -> f64 {
    (pairs.iter().map(|(d, s)| (d / s) * (d / s)).sum::<f64>() / pairs.len() as f64).sqrt()
}

/// The empirical p-quantile of sorted values (linear interpolation between order statistics).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The least-squares slope through the origin of the half-normal Q–Q plot of r = d/σ̂ at the
/// [`calibration_levels`] (see [`CalibrationMethod::Quantile`]); `pairs` non-empty and valid.
fn qq_scale(pairs: &[(f64, f64)]) -> f64 {
    qq_slope(pairs.iter().map(|(d, s)| d / s).collect())
}

/// [`qq_scale`] of ratios r = d/σ already divided (non-empty, finite, ≥ 0).
pub(crate) fn qq_slope(mut r: Vec<f64>) -> f64 {
    let z = level_quantiles();
    let zz: f64 = z.iter().map(|v| v * v).sum();
    r.sort_by(f64::total_cmp);
    calibration_levels().iter().zip(&z).map(|(&p, &zp)| zp * quantile(&r, p)).sum::<f64>() / zz
}

/// The isotonic map of one step (see [`StepMap::Isotonic`]); `pairs` non-empty and valid.
fn fit_isotonic(step: usize, pairs: &[(f64, f64)]) -> Result<StepMap, SceneError> {
    let mut sorted = pairs.to_vec();
    sorted.sort_by(|a, b| a.1.total_cmp(&b.1));
    let n = sorted.len();
    let bins = (n / ISOTONIC_MIN_PER_BIN).clamp(1, ISOTONIC_MAX_BINS);
    // (weight, σ̂ knot, σ' knot) per bin, in σ̂ order.
    let mut blocks: Vec<(f64, f64, f64)> = Vec::with_capacity(bins);
    let mut start = 0;
    for b in 1..=bins {
        let mut end = if b == bins { n } else { (b * n / bins).max(start) };
        // Equal σ̂ stay in one bin, so bin medians strictly increase.
        while end < n && end > 0 && sorted[end].1 == sorted[end - 1].1 {
            end += 1;
        }
        if end <= start {
            continue;
        }
        let bin = &sorted[start..end];
        let scale = qq_scale(bin);
        let median = bin[bin.len() / 2].1;
        blocks.push((bin.len() as f64, median, scale * median));
        start = end;
    }
    // Pool adjacent violators: merge while σ' does not strictly increase.
    let mut pooled: Vec<(f64, f64, f64)> = Vec::with_capacity(blocks.len());
    for blk in blocks {
        let mut cur = blk;
        while let Some(&prev) = pooled.last() {
            if prev.2 < cur.2 {
                break;
            }
            pooled.pop();
            let w = prev.0 + cur.0;
            cur = (w, (prev.0 * prev.1 + cur.0 * cur.1) / w, (prev.0 * prev.2 + cur.0 * cur.2) / w);
        }
        pooled.push(cur);
    }
    let map = StepMap::Isotonic { sigma_hat: pooled.iter().map(|b| b.1).collect(), sigma: pooled.iter().map(|b| b.2).collect() };
    map.validate(&|| format!("calibration fit: horizon step {step}: isotonic map (are the errors all zero?)"))?;
    Ok(map)
}

/// Checks fit data: at least one step, each with pairs, every d ≥ 0 and σ̂ > 0 finite.
fn validate_pairs(steps: &[Vec<(f64, f64)>]) -> Result<(), SceneError> {
    if steps.is_empty() {
        return Err(invalid("calibration data", "steps", "no horizon steps to fit"));
    }
    for (h, pairs) in steps.iter().enumerate() {
        if pairs.is_empty() {
            return Err(invalid(format!("calibration data: horizon step {h}"), "pairs", "no errors to fit on"));
        }
        for (i, &(d, s)) in pairs.iter().enumerate() {
            let record = || format!("calibration data: horizon step {h} pair {i}");
            crate::error::finite(record, "d", d)?;
            if d < 0.0 {
                return Err(invalid(record(), "d", format!("{d} is negative (a displacement error is a distance)")));
            }
            check_sigma(&record, s)?;
        }
    }
    Ok(())
}

fn mapped_error(map: &StepMap, pairs: &[(f64, f64)]) -> f64 {
    let mapped: Vec<(f64, f64)> = pairs.iter().map(|&(d, s)| (d, map.map(s))).collect();
    calibration_error(&mapped)
}

impl SigmaCalibration {
    /// A calibration from its steps (step h = index h, 0-based), validated.
    pub fn new(method: Option<CalibrationMethod>, steps: Vec<StepCalibration>) -> Result<Self, SceneError> {
        let cal = Self { version: CALIBRATION_VERSION, method, steps, covariates: None };
        cal.validate("sigma calibration")?;
        Ok(cal)
    }

    /// Fits a [`CovariateModel`] and then the step maps of `method` on σ̂·f_h(x)
    /// ([`SigmaCalibration::fit_errors_with_covariate_model`]): `steps[h][i]` is the (d, σ̂) of actor
    /// `covariates[i]` at step h, as [`step_errors`] lays them out. Each step's
    /// [`FitStats::raw_error`] is of the unadjusted σ̂.
    pub fn fit_errors_with_covariates(
        steps: &[Vec<(f64, f64)>],
        covariates: &[ActorCovariates],
        method: CalibrationMethod,
    ) -> Result<Self, SceneError> {
        validate_pairs(steps)?;
        let model = CovariateModel::fit(steps, covariates)?;
        Self::fit_errors_with_covariate_model(steps, covariates, &model, method)
    }

    /// The step maps of `method` fitted on σ̂·f_h(x) of an already fitted `model`
    /// ([`SigmaCalibration::fit_errors`] of the adjusted pairs), carrying that model: for a model
    /// fitted once and shared by several map families. The layout is that of
    /// [`SigmaCalibration::fit_errors_with_covariates`]; `model` must cover every step.
    pub fn fit_errors_with_covariate_model(
        steps: &[Vec<(f64, f64)>],
        covariates: &[ActorCovariates],
        model: &CovariateModel,
        method: CalibrationMethod,
    ) -> Result<Self, SceneError> {
        validate_pairs(steps)?;
        model.validate("covariate model", steps.len())?;
        if let Some(h) = steps.iter().position(|s| s.len() != covariates.len()) {
            return Err(invalid(
                format!("calibration data: horizon step {h}"),
                "pairs",
                format!("{} errors for {} covariate rows", steps[h].len(), covariates.len()),
            ));
        }
        let adjusted: Vec<Vec<(f64, f64)>> = steps
            .iter()
            .enumerate()
            .map(|(h, pairs)| pairs.iter().zip(covariates).map(|(&(d, s), x)| (d, s * model.factor(h, x))).collect())
            .collect();
        let mut cal = Self::fit_errors(&adjusted, method)?;
        for (st, pairs) in cal.steps.iter_mut().zip(steps) {
            if let Some(f) = &mut st.fit {
                f.raw_error = calibration_error(pairs);
            }
        }
        cal.covariates = Some(model.clone());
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

    /// Fits on (sample, prediction) pairs, e.g. a model's predictions on the validation split
    /// ([`step_errors`] gives the errors; see [`SigmaCalibration::fit_errors`]).
    pub fn fit<'a>(pairs: impl IntoIterator<Item = (&'a Sample, &'a Prediction)>, method: CalibrationMethod) -> Result<Self, SceneError> {
        Self::fit_errors(&step_errors(pairs)?, method)
    }

    /// Fits on displacement errors grouped by horizon step: `steps[h]` holds (d, σ̂) pairs of step h
    /// (d ≥ 0 finite, σ̂ > 0 finite). Rejects no steps, a step without pairs, non-finite numbers,
    /// negative errors, non-positive σ̂ and a step whose errors are all zero (no positive scale).
    pub fn fit_errors(steps: &[Vec<(f64, f64)>], method: CalibrationMethod) -> Result<Self, SceneError> {
        if let CalibrationMethod::Auto { threshold } = method
            && !(threshold.is_finite() && (0.0..=1.0).contains(&threshold))
        {
            return Err(invalid("calibration method", "threshold", format!("{threshold} is not in [0, 1]")));
        }
        validate_pairs(steps)?;
        let mut out = Vec::with_capacity(steps.len());
        for (h, pairs) in steps.iter().enumerate() {
            let raw_error = calibration_error(pairs);
            let scaled = || -> Result<StepMap, SceneError> {
                let map = StepMap::Scale(ml_scale(pairs));
                map.validate(&|| format!("calibration fit: horizon step {h} (are the errors all zero?)"))?;
                Ok(map)
            };
            let map = match method {
                CalibrationMethod::Scaling => scaled()?,
                CalibrationMethod::Quantile => {
                    let map = StepMap::Scale(qq_scale(pairs));
                    map.validate(&|| format!("calibration fit: horizon step {h} (are most errors zero?)"))?;
                    map
                }
                CalibrationMethod::Isotonic => fit_isotonic(h, pairs)?,
                CalibrationMethod::Auto { threshold } => {
                    let s = scaled()?;
                    let e = mapped_error(&s, pairs);
                    if e > threshold {
                        match fit_isotonic(h, pairs) {
                            Ok(iso) if mapped_error(&iso, pairs) < e => iso,
                            _ => s,
                        }
                    } else {
                        s
                    }
                }
            };
            let error = mapped_error(&map, pairs);
            out.push(StepCalibration { map, fit: Some(FitStats { samples: pairs.len() as u64, raw_error, error }) });
        }
        Self::new(Some(method), out)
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

    /// Writes the calibration as pretty JSON to `path`, atomically (a temporary file beside it, then a
    /// rename), so a reader never sees half a file.
    pub fn save(&self, path: &Path) -> Result<(), SceneError> {
        let json =
            serde_json::to_vec_pretty(self).map_err(|e| invalid(path.display().to_string(), "file", format!("encoding JSON: {e}")))?;
        Ok(crate::io::write_atomic(path, &json)?)
    }

    /// Reads and validates a calibration saved by [`SigmaCalibration::save`]. Errors name the file and
    /// the field (a JSON error names the field and its line and column).
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| invalid(file.clone(), "file", format!("reading: {e}")))?;
        Self::from_json(&text).map_err(|e| match e {
            SceneError::Invalid { record, field, reason } => SceneError::Invalid { record: format!("{file}: {record}"), field, reason },
            SceneError::NonFinite { record, field, value } => SceneError::NonFinite { record: format!("{file}: {record}"), field, value },
            other => other,
        })
    }

    /// Parses and validates the JSON of [`SigmaCalibration::save`].
    pub fn from_json(text: &str) -> Result<Self, SceneError> {
        let raw: RawCalibration = serde_json::from_str(text).map_err(|e| invalid("sigma calibration", "json", e.to_string()))?;
        let cal = Self { version: raw.version, method: raw.method, steps: raw.steps, covariates: raw.covariates };
        cal.validate("sigma calibration")?;
        Ok(cal)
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use statrs::function::erf::erf;

    #[test]
    fn one_sigma_level_and_hand_counted_error() {
        // 68.27 % within one σ (Eq. 4).
        assert!((erf(1.0 / std::f64::consts::SQRT_2) - 0.682_689_492).abs() < 1e-8);
        let z = level_quantiles();
        assert!((z[9] - 0.674_489_750_196_081_7).abs() < 1e-9);
        // Every error at 0 is within every quantile: observed 1 at each level.
        let e = calibration_error(&[(0.0, 1.0); 4]);
        let expect = calibration_levels().iter().map(|p| 1.0 - p).sum::<f64>() / 19.0;
        assert!((e - expect).abs() < 1e-12);
        assert!(calibration_error(&[]).is_nan());
    }

    #[test]
    fn isotonic_map_interpolates_and_extrapolates_proportionally() {
        let m = StepMap::Isotonic { sigma_hat: vec![1.0, 2.0], sigma: vec![2.0, 3.0] };
        assert_eq!(m.map(0.5), 1.0);
        assert_eq!(m.map(1.5), 2.5);
        assert_eq!(m.map(4.0), 6.0);
        assert_eq!(m.map(1.0), 2.0);
        assert_eq!(m.map(2.0), 3.0);
    }

    #[test]
    fn quantile_interpolates() {
        assert_eq!(quantile(&[1.0], 0.3), 1.0);
        assert_eq!(quantile(&[0.0, 1.0, 2.0], 0.5), 1.0);
        assert!((quantile(&[0.0, 1.0], 0.25) - 0.25).abs() < 1e-12);
    }
}

//! Fitting a [`SigmaCalibration`] on held-out errors: the per-step errors of (sample, prediction)
//! pairs, temperature and quantile scaling, the isotonic map, and the automatic choice between them.

use super::reliability::{calibration_error, calibration_levels, level_quantiles};
use super::{CalibrationMethod, FitStats, SigmaCalibration, StepCalibration, StepMap, check_sigma};
use crate::covariates::{ActorCovariates, CovariateModel};
use crate::error::{SceneError, invalid};
use crate::predict::Prediction;
use crate::sample::Sample;

/// The isotonic map uses σ̂-bins of at least this many errors (fewer bins on small data).
const ISOTONIC_MIN_PER_BIN: usize = 250;
/// … and at most this many bins (knots) per step.
const ISOTONIC_MAX_BINS: usize = 20;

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
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn quantile_interpolates() {
        assert_eq!(quantile(&[1.0], 0.3), 1.0);
        assert_eq!(quantile(&[0.0, 1.0, 2.0], 0.5), 1.0);
        assert!((quantile(&[0.0, 1.0], 0.25) - 0.25).abs() < 1e-12);
    }
}

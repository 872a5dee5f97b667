//! The calibration error of Eq. 4's half-normal σ, in one place: the confidence levels, the half-normal
//! quantiles, the streaming counts of errors within each quantile ([`ReliabilityCounts`]), the
//! reliability diagram they give (Fig. 4, [`ReliabilityDiagram`]) and its calibration error, which
//! the σ̂ fits use on plain (d, σ) pairs ([`calibration_error`]) and `actorcast_metrics` reports.

use serde::{Deserialize, Serialize};
use statrs::function::erf::erf_inv;

/// The confidence levels of the calibration error: p = 0.05, 0.10, …, 0.95 (19 levels; a
/// reliability diagram's default levels, `actorcast_metrics::default_levels`).
pub fn calibration_levels() -> [f64; 19] {
    std::array::from_fn(|k| (k + 1) as f64 * 0.05)
}

/// The half-normal p-quantile for scale σ: q_p = σ·√2·erfinv(p).
///
/// Eq. 4 of the paper models the displacement error as d ~ FN(0, σ̂²) (half-normal), whose CDF is
/// erf(d / (σ√2)); so a fraction p of errors should fall below q_p. At p = 0.6827, q_p = σ (the
/// paper's "we expect 68 % of observed errors to be within the predicted one sigma").
pub fn half_normal_quantile(sigma: f64, p: f64) -> f64 {
    sigma * std::f64::consts::SQRT_2 * erf_inv(p)
}

/// z_p = √2·erfinv(p) at the [`calibration_levels`]: the half-normal p-quantile of σ = 1.
pub(crate) fn level_quantiles() -> [f64; 19] {
    calibration_levels().map(|p| half_normal_quantile(1.0, p))
}

/// The calibration error of (d, σ) pairs: mean over the [`calibration_levels`] p of |observed − p|,
/// where "observed" is the fraction of pairs with d ≤ σ·√2·erfinv(p) (the half-normal p-quantile of
/// Eq. 4): [`ReliabilityCounts::calibration_error`] of the pairs at those levels, so equal to the
/// report's [`ReliabilityDiagram::calibration_error`] over the same pairs. NaN for no pairs.
pub fn calibration_error(pairs: &[(f64, f64)]) -> f64 {
    let mut counts = ReliabilityCounts::new(&calibration_levels());
    for &(d, s) in pairs {
        counts.add(d, s);
    }
    counts.calibration_error()
}

/// Streaming counts behind one reliability diagram (one method, one horizon step): for each
/// confidence level p_k, how many observed errors satisfy d ≤ q_{p_k}(σ̂). Adding an error costs one
/// binary search, so a diagram over millions of samples needs no per-sample storage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityCounts {
    levels: Vec<f64>,
    /// √2·erfinv(p_k), ascending: d ≤ q_p(σ) ⇔ d/σ ≤ z_k.
    z: Vec<f64>,
    /// `bins[k]`: errors whose d/σ falls in (z_{k−1}, z_k]; `bins[L]`: above every level.
    bins: Vec<u64>,
    total: u64,
}

impl ReliabilityCounts {
    /// Empty counts for these confidence levels (each in (0, 1); sorted and de-duplicated here).
    pub fn new(levels: &[f64]) -> Self {
        let mut levels: Vec<f64> = levels.iter().copied().filter(|p| *p > 0.0 && *p < 1.0).collect();
        levels.sort_by(f64::total_cmp);
        levels.dedup();
        let z = levels.iter().map(|&p| half_normal_quantile(1.0, p)).collect();
        let bins = vec![0; levels.len() + 1];
        Self { levels, z, bins, total: 0 }
    }

    /// Records one observed displacement error `d` with predicted σ̂ `sigma` (> 0). A ratio d/σ that
    /// is not a number (d = σ = 0) counts as outside every level.
    pub fn add(&mut self, d: f64, sigma: f64) {
        // d ≤ q_p counts as within; the factor absorbs the rounding of σ·z / σ at the boundary.
        let r = d / sigma * (1.0 - 4.0 * f64::EPSILON);
        let k = if r.is_nan() { self.z.len() } else { self.z.partition_point(|&z| z < r) };
        self.bins[k] += 1;
        self.total += 1;
    }

    /// Adds another set of counts over the same levels (returns `false`, changing nothing, when the
    /// levels differ).
    pub fn merge(&mut self, other: &ReliabilityCounts) -> bool {
        if self.levels != other.levels {
            return false;
        }
        self.bins.iter_mut().zip(&other.bins).for_each(|(a, b)| *a += b);
        self.total += other.total;
        true
    }

    /// Number of errors recorded.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// The fraction of errors within each level's quantile (NaN when none was recorded).
    fn observed(&self) -> Vec<f64> {
        let mut cum = 0u64;
        self.bins
            .iter()
            .take(self.levels.len())
            .map(|&b| {
                cum += b;
                if self.total == 0 { f64::NAN } else { cum as f64 / self.total as f64 }
            })
            .collect()
    }

    /// The calibration error of the counts: [`ReliabilityDiagram::calibration_error`] of their
    /// diagram.
    pub fn calibration_error(&self) -> f64 {
        mean_gap(&self.levels, &self.observed(), f64::abs)
    }

    /// The diagram for horizon step `horizon_step` (1-based, for labels) with time step `dt` seconds.
    pub fn diagram(&self, horizon_step: usize, dt: f64) -> ReliabilityDiagram {
        ReliabilityDiagram {
            horizon_step,
            horizon_s: horizon_step as f64 * dt,
            samples: self.total,
            expected: self.levels.clone(),
            observed: self.observed(),
        }
    }
}

/// One reliability diagram (Fig. 4): for each confidence level p ("expected"), the fraction of
/// observed displacement errors within the half-normal p-quantile of the predicted σ̂ ("observed").
/// A calibrated model lies on the diagonal; below it the model is over-confident (σ̂ too small).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityDiagram {
    /// Horizon step h (1-based; h = 10 is 1 s, h = 30 is 3 s at 10 Hz).
    pub horizon_step: usize,
    /// The horizon in seconds.
    pub horizon_s: f64,
    /// Number of errors behind the diagram.
    pub samples: u64,
    /// Confidence levels p.
    pub expected: Vec<f64>,
    /// Observed fractions, one per level (NaN when `samples` is 0).
    pub observed: Vec<f64>,
}

impl ReliabilityDiagram {
    /// Calibration error: mean |observed − expected| over the levels (0 = perfectly calibrated).
    pub fn calibration_error(&self) -> f64 {
        mean_gap(&self.expected, &self.observed, f64::abs)
    }

    /// Mean signed (observed − expected): negative when over-confident, positive when under-confident.
    pub fn mean_signed_gap(&self) -> f64 {
        mean_gap(&self.expected, &self.observed, |g| g)
    }
}

/// The mean of `f(observed − expected)` over the levels; NaN without levels.
fn mean_gap(expected: &[f64], observed: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    if expected.is_empty() {
        return f64::NAN;
    }
    expected.iter().zip(observed).map(|(e, o)| f(o - e)).sum::<f64>() / expected.len() as f64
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
        // 0 / 0 is outside every level.
        let e = calibration_error(&[(0.0, 0.0)]);
        assert!((e - calibration_levels().iter().sum::<f64>() / 19.0).abs() < 1e-12);
    }

    #[test]
    fn quantile_at_one_sigma_is_68_percent() {
        let p = erf(1.0 / std::f64::consts::SQRT_2);
        assert!((half_normal_quantile(2.0, p) - 2.0).abs() < 1e-9);
        assert!((half_normal_quantile(1.0, 0.5) - 0.674_489_750_196_081_7).abs() < 1e-9);
    }

    #[test]
    fn hand_counted_diagram() {
        // Levels p = 0.5 (z = 0.6745) and 0.9 (z = 1.6449); σ = 1.
        let mut c = ReliabilityCounts::new(&[0.9, 0.5]);
        for d in [0.1, 0.5, 1.0, 2.0] {
            c.add(d, 1.0);
        }
        let dia = c.diagram(10, 0.1);
        assert_eq!(dia.expected, vec![0.5, 0.9]);
        assert_eq!(dia.observed, vec![0.5, 0.75]);
        assert!((dia.horizon_s - 1.0).abs() < 1e-12);
        assert!((dia.calibration_error() - (0.0 + 0.15) / 2.0).abs() < 1e-12);
        assert_eq!(c.calibration_error().to_bits(), dia.calibration_error().to_bits());
        // The boundary counts as within.
        let mut c = ReliabilityCounts::new(&[0.5]);
        c.add(half_normal_quantile(3.0, 0.5), 3.0);
        assert_eq!(c.diagram(1, 0.1).observed, vec![1.0]);
    }
}

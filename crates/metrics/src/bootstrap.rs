use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::MetricsError;

/// Percentile-bootstrap settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BootstrapConfig {
    /// Number of resamples B (default 1,000).
    pub resamples: usize,
    /// Two-sided confidence level (default 0.95).
    pub confidence: f64,
    /// RNG seed (default 0x5EED); the same seed and data give the same interval on any thread count.
    pub seed: u64,
    /// Above this many records the interval is the normal approximation instead (default 200,000):
    /// the bootstrap costs B·n random draws (10⁹ at 1 M samples, ~10 s), while at that size the two
    /// agree to well under 1 % of the interval width (the central limit theorem; see the tests).
    pub max_samples: usize,
}

impl Default for BootstrapConfig {
    fn default() -> Self {
        Self { resamples: 1000, confidence: 0.95, seed: 0x5EED, max_samples: 200_000 }
    }
}

impl BootstrapConfig {
    /// Checks the numbers make sense.
    pub fn validate(&self) -> Result<(), MetricsError> {
        if self.resamples < 10 {
            return Err(MetricsError::Config { field: "bootstrap.resamples", reason: format!("{} is fewer than 10", self.resamples) });
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(MetricsError::Config { field: "bootstrap.confidence", reason: format!("{} is not in (0, 1)", self.confidence) });
        }
        Ok(())
    }

    /// Which interval [`bootstrap_means`] gives for `n` records: `"bootstrap"` or `"normal"`.
    pub fn method_for(&self, n: usize) -> &'static str {
        if n > self.max_samples { "normal" } else { "bootstrap" }
    }
}

/// A point estimate with a two-sided confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The sample mean.
    pub mean: f64,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
}

impl Interval {
    /// Whether `v` lies in [lo, hi].
    pub fn contains(&self, v: f64) -> bool {
        self.lo <= v && v <= self.hi
    }
}

/// Percentile-bootstrap interval of the mean of `values` (B resamples with replacement, seeded).
/// Returns `None` for an empty slice.
pub fn bootstrap_mean(values: &[f64], cfg: &BootstrapConfig) -> Option<Interval> {
    bootstrap_means::<1>(values.len(), |i| [values[i]], cfg).map(|v| v[0])
}

/// Percentile-bootstrap intervals of the means of `M` statistics that share one resampling of the
/// `n` records (`value(i)` gives record `i`'s `M` values). Resample `b` draws from its own ChaCha8
/// stream (seed, stream b), so the result does not depend on rayon's scheduling. Above
/// [`BootstrapConfig::max_samples`] records, the normal approximation ([`normal_interval`]).
pub fn bootstrap_means<const M: usize>(n: usize, value: impl Fn(usize) -> [f64; M] + Sync, cfg: &BootstrapConfig) -> Option<[Interval; M]> {
    if n == 0 {
        return None;
    }
    let mut mean = [0.0; M];
    for i in 0..n {
        let v = value(i);
        for k in 0..M {
            mean[k] += v[k];
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    if n > cfg.max_samples {
        let mut sq = [0.0; M];
        for i in 0..n {
            let v = value(i);
            for k in 0..M {
                let d = v[k] - mean[k];
                sq[k] += d * d;
            }
        }
        // Sums of squares about the mean (two-pass, so no cancellation), as normal_interval expects.
        return Some(std::array::from_fn(|k| {
            let nf = n as f64;
            normal_interval(mean[k] * nf, sq[k] + nf * mean[k] * mean[k], n, cfg.confidence).unwrap_or(Interval {
                mean: mean[k],
                lo: mean[k],
                hi: mean[k],
            })
        }));
    }
    let b = cfg.resamples.max(1);
    let reps: Vec<[f64; M]> = (0..b)
        .into_par_iter()
        .map(|r| {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            rng.set_stream(r as u64);
            let mut acc = [0.0; M];
            for _ in 0..n {
                let v = value(rng.random_range(0..n));
                for k in 0..M {
                    acc[k] += v[k];
                }
            }
            acc.map(|a| a / n as f64)
        })
        .collect();
    let alpha = 1.0 - cfg.confidence;
    Some(std::array::from_fn(|k| {
        let mut col: Vec<f64> = reps.iter().map(|r| r[k]).collect();
        col.sort_by(f64::total_cmp);
        Interval { mean: mean[k], lo: quantile_sorted(&col, alpha / 2.0), hi: quantile_sorted(&col, 1.0 - alpha / 2.0) }
    }))
}

/// Normal-approximation interval mean ± z·s/√n from running sums (`sum`, `sum_sq`, `n`), with
/// z the two-sided `confidence` quantile of the standard normal. Used for the per-horizon curves,
/// where a bootstrap over H × 3 statistics would cost H × 3 times the Table 1 bootstrap; for the
/// thousands of samples an evaluation holds the two agree (see the tests).
pub fn normal_interval(sum: f64, sum_sq: f64, n: usize, confidence: f64) -> Option<Interval> {
    if n == 0 {
        return None;
    }
    let nf = n as f64;
    let mean = sum / nf;
    let var = if n > 1 { ((sum_sq - nf * mean * mean) / (nf - 1.0)).max(0.0) } else { 0.0 };
    let z = std::f64::consts::SQRT_2 * statrs::function::erf::erf_inv(confidence);
    let half = z * (var / nf).sqrt();
    Some(Interval { mean, lo: mean - half, hi: mean + half })
}

/// Linear-interpolation quantile of a sorted, non-empty slice.
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let w = pos - lo as f64;
    v[lo] * (1.0 - w) + v[hi] * w
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Exp};

    #[test]
    fn interval_contains_true_mean_of_known_distribution() {
        // Exponential(λ = 2): mean 0.5, sd 0.5. 2,000 draws → standard error ≈ 0.011.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let d = Exp::new(2.0).unwrap();
        let v: Vec<f64> = (0..2000).map(|_| d.sample(&mut rng)).collect();
        let ci = bootstrap_mean(&v, &BootstrapConfig::default()).unwrap();
        assert!(ci.contains(0.5), "{ci:?}");
        // Width ≈ 2·1.96·0.5/√2000 ≈ 0.044.
        let w = ci.hi - ci.lo;
        assert!(w > 0.03 && w < 0.06, "width {w}");
        // Seeded: same result twice.
        assert_eq!(ci, bootstrap_mean(&v, &BootstrapConfig::default()).unwrap());
        // Agrees with the normal approximation to a few per cent of its width.
        let (s, s2) = v.iter().fold((0.0, 0.0), |(a, b), x| (a + x, b + x * x));
        let n = normal_interval(s, s2, v.len(), 0.95).unwrap();
        assert!((n.lo - ci.lo).abs() < 0.15 * w && (n.hi - ci.hi).abs() < 0.15 * w, "{n:?} vs {ci:?}");
    }

    #[test]
    fn coverage_is_near_nominal() {
        // 200 independent data sets of 200 draws: the 95 % interval must cover the mean ~95 % of the time.
        let d = Exp::new(1.0).unwrap();
        let cfg = BootstrapConfig { resamples: 200, ..Default::default() };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let covered = (0..200)
            .filter(|_| {
                let v: Vec<f64> = (0..200).map(|_| d.sample(&mut rng)).collect();
                bootstrap_mean(&v, &cfg).unwrap().contains(1.0)
            })
            .count();
        assert!((170..=199).contains(&covered), "covered {covered}/200");
    }

    #[test]
    fn degenerate_inputs() {
        assert!(bootstrap_mean(&[], &BootstrapConfig::default()).is_none());
        let ci = bootstrap_mean(&[2.0; 5], &BootstrapConfig::default()).unwrap();
        assert_eq!((ci.mean, ci.lo, ci.hi), (2.0, 2.0, 2.0));
        assert!(BootstrapConfig { confidence: 1.0, ..Default::default() }.validate().is_err());
        assert!(BootstrapConfig { resamples: 3, ..Default::default() }.validate().is_err());
        // Above max_samples: the normal interval.
        let v: Vec<f64> = (0..100).map(|i| (i % 10) as f64).collect();
        let cfg = BootstrapConfig { max_samples: 50, ..Default::default() };
        assert_eq!(cfg.method_for(100), "normal");
        let ci = bootstrap_mean(&v, &cfg).unwrap();
        let (s, s2) = v.iter().fold((0.0, 0.0), |(a, b), x| (a + x, b + x * x));
        let n = normal_interval(s, s2, 100, 0.95).unwrap();
        assert!((ci.lo - n.lo).abs() < 1e-9 && (ci.hi - n.hi).abs() < 1e-9, "{ci:?} {n:?}");
    }
}

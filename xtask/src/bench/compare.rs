//! Noise-aware comparison of two runs on their normalised figures.
//!
//! For each figure both runs have, the change is the ratio of the normalised medians, oriented so
//! that a negative change is worse (a throughput that fell, a latency that grew): `new/old − 1` for
//! throughputs, `old/new − 1` for times. A figure *regresses* when its change is below −threshold,
//! where its threshold is the larger of
//!
//! * the base threshold ([`DEFAULT_THRESHOLD`], 40 %; doubled when the two runs come from different
//!   CPU models or core counts, where the reference captures the machine only approximately), and
//! * the sum of the two runs' relative spreads over their repeats (so a figure that was noisy in
//!   either run needs a larger drop to fail).
//!
//! `docs/bench-history.md` gives the measured run-to-run spread this threshold sits above (`docs/crates/bench.md`: why).

use std::fmt::Write as _;

use anyhow::bail;

use super::record::{BenchRun, Better};

/// Base regression threshold on a normalised figure: 40 %. Five full runs of one commit on this
/// 2-core machine, at load averages from 1.3 to 7, moved normalised figures by up to 17 % between
/// idle runs and up to 43 % across loads (the reference workload's own repeats spread 20–60 %, which
/// the per-figure spreads do not include); a halving (−50 %) still fails.
pub const DEFAULT_THRESHOLD: f64 = 0.40;

/// The outcome for one figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Within the threshold.
    Ok,
    /// Better by more than the threshold.
    Improved,
    /// Worse by more than the threshold: the comparison fails.
    Regressed,
}

/// One figure of a comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Figure key.
    pub key: String,
    /// Normalised median of the stored run.
    pub old: f64,
    /// Normalised median of the new run.
    pub new: f64,
    /// Oriented relative change (negative = worse).
    pub change: f64,
    /// This figure's threshold.
    pub threshold: f64,
    /// The outcome.
    pub status: Status,
}

/// A whole comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Figures both runs have, in the new run's order.
    pub verdicts: Vec<Verdict>,
    /// Figures only one run has (not compared).
    pub unmatched: Vec<String>,
    /// Whether the machines are of other kinds (CPU model, vector instructions or cores), which
    /// doubled the base threshold.
    pub other_machine: bool,
}

impl Comparison {
    /// The figures that regressed.
    pub fn regressions(&self) -> impl Iterator<Item = &Verdict> {
        self.verdicts.iter().filter(|v| v.status == Status::Regressed)
    }

    /// A plain-text table of the comparison.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ =
            writeln!(s, "{:<24} {:>12} {:>12} {:>9} {:>10}  verdict", "figure (normalised)", "baseline", "this run", "change", "threshold");
        for v in &self.verdicts {
            let verdict = match v.status {
                Status::Ok => "ok",
                Status::Improved => "improved",
                Status::Regressed => "REGRESSED",
            };
            let _ = writeln!(
                s,
                "{:<24} {:>12} {:>12} {:>+8.1}% {:>9.1}%  {verdict}",
                v.key,
                super::fmt_num(v.old),
                super::fmt_num(v.new),
                100.0 * v.change,
                100.0 * v.threshold
            );
        }
        for k in &self.unmatched {
            let _ = writeln!(s, "{k:<24} (in one run only: not compared)");
        }
        if self.other_machine {
            let _ = writeln!(s, "(baseline from another machine: base threshold doubled)");
        }
        s
    }
}

/// Compares `new` against `old` with base threshold `base` (a fraction, e.g. 0.25).
pub fn compare(old: &BenchRun, new: &BenchRun, base: f64) -> anyhow::Result<Comparison> {
    if !(base.is_finite() && base > 0.0 && base < 1.0) {
        bail!("--threshold {base}: must be a fraction in (0, 1)");
    }
    if old.quick != new.quick {
        bail!(
            "cannot compare a --quick run with a full one (baseline quick = {}, this run quick = {}): their workloads differ",
            old.quick,
            new.quick
        );
    }
    let other_machine = !old.machine.same_kind(&new.machine);
    let base = if other_machine { (2.0 * base).min(0.9) } else { base };
    let mut verdicts = Vec::new();
    let mut unmatched = Vec::new();
    for f in &new.figures {
        let Some(o) = old.figure(&f.key) else {
            unmatched.push(f.key.clone());
            continue;
        };
        if o.better != f.better || o.unit != f.unit {
            bail!("figure {}: the baseline measures it differently ({} {:?} vs {} {:?})", f.key, o.unit, o.better, f.unit, f.better);
        }
        let (a, b) = (o.normalised.median, f.normalised.median);
        let change = match f.better {
            Better::Higher => b / a - 1.0,
            Better::Lower => a / b - 1.0,
        };
        let threshold = base.max(o.normalised.spread + f.normalised.spread);
        let status = if change < -threshold {
            Status::Regressed
        } else if change > threshold {
            Status::Improved
        } else {
            Status::Ok
        };
        verdicts.push(Verdict { key: f.key.clone(), old: a, new: b, change, threshold, status });
    }
    unmatched.extend(old.figures.iter().filter(|o| new.figure(&o.key).is_none()).map(|o| o.key.clone()));
    Ok(Comparison { verdicts, unmatched, other_machine })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::bench::record::{Figure, Machine, Reference, SCHEMA, Stats, Threads};

    /// A run on "test cpu" (2 cores) with these figures' normalised repeats.
    pub(crate) fn run(figs: &[(&str, Better, &[f64])]) -> BenchRun {
        let one = |v: f64| Stats::of(vec![v, v]).expect("stats");
        BenchRun {
            schema: SCHEMA,
            git_sha: "0".repeat(40),
            git_dirty: false,
            recorded_at: "2026-01-01T00:00:00Z".into(),
            quick: false,
            repeats: 3,
            machine: Machine {
                cpu_model: "test cpu".into(),
                cores: 2,
                threads: 2,
                memory_gib: 8.0,
                os: "linux".into(),
                load_average: None,
                simd: "avx2".into(),
            },
            toolchain: "rustc".into(),
            reference: Reference { description: "r".into(), single_thread: one(1.0), all_cores: one(2.0) },
            figures: figs
                .iter()
                .map(|(k, b, s)| Figure {
                    key: (*k).into(),
                    label: (*k).into(),
                    unit: "u".into(),
                    better: *b,
                    threads: Threads::One,
                    raw: Stats::of(s.to_vec()).expect("stats"),
                    normalised: Stats::of(s.to_vec()).expect("stats"),
                })
                .collect(),
            skipped: vec![],
            peers: vec![],
            pool: vec![],
            wall_s: 1.0,
        }
    }

    #[test]
    fn a_halved_throughput_regresses_and_noise_does_not() {
        let old = run(&[("raster", Better::Higher, &[100.0, 104.0, 98.0]), ("smoke", Better::Lower, &[30.0, 31.0, 29.5])]);
        let slow = run(&[("raster", Better::Higher, &[50.0, 52.0, 49.0]), ("smoke", Better::Lower, &[30.5, 30.0, 31.0])]);
        let c = compare(&old, &slow, DEFAULT_THRESHOLD).expect("compare");
        let bad: Vec<_> = c.regressions().map(|v| v.key.as_str()).collect();
        assert_eq!(bad, ["raster"]);
        let noisy = run(&[("raster", Better::Higher, &[92.0, 95.0, 90.0]), ("smoke", Better::Lower, &[34.0, 33.0, 35.0])]);
        let c = compare(&old, &noisy, DEFAULT_THRESHOLD).expect("compare");
        assert_eq!(c.regressions().count(), 0, "{}", c.table());
    }

    #[test]
    fn a_slower_time_regresses_a_faster_one_improves() {
        let old = run(&[("smoke", Better::Lower, &[30.0, 30.0])]);
        let c = compare(&old, &run(&[("smoke", Better::Lower, &[60.0, 60.0])]), DEFAULT_THRESHOLD).expect("compare");
        assert_eq!(c.verdicts[0].status, Status::Regressed);
        assert!((c.verdicts[0].change + 0.5).abs() < 1e-12);
        let c = compare(&old, &run(&[("smoke", Better::Lower, &[15.0, 15.0])]), DEFAULT_THRESHOLD).expect("compare");
        assert_eq!(c.verdicts[0].status, Status::Improved);
    }

    #[test]
    fn a_noisy_figure_widens_its_threshold() {
        let old = run(&[("train", Better::Higher, &[100.0, 60.0, 140.0])]);
        let new = run(&[("train", Better::Higher, &[65.0, 64.0, 66.0])]);
        let c = compare(&old, &new, DEFAULT_THRESHOLD).expect("compare");
        assert!(c.verdicts[0].threshold > 0.8);
        assert_eq!(c.verdicts[0].status, Status::Ok);
    }

    #[test]
    fn other_machines_double_the_base_threshold_and_quick_does_not_mix() {
        let old = run(&[("raster", Better::Higher, &[100.0, 100.0])]);
        let mut new = run(&[("raster", Better::Higher, &[50.0, 50.0])]);
        assert_eq!(compare(&old, &new, DEFAULT_THRESHOLD).expect("compare").verdicts[0].status, Status::Regressed);
        new.machine.cpu_model = "other cpu".into();
        let c = compare(&old, &new, DEFAULT_THRESHOLD).expect("compare");
        assert!(c.other_machine);
        assert_eq!(c.verdicts[0].status, Status::Ok);
        new.quick = true;
        assert!(compare(&old, &new, DEFAULT_THRESHOLD).is_err());
    }

    #[test]
    fn figures_in_one_run_only_are_listed_not_failed() {
        let old = run(&[("a", Better::Higher, &[1.0, 1.0]), ("b", Better::Higher, &[1.0, 1.0])]);
        let new = run(&[("a", Better::Higher, &[1.0, 1.0]), ("c", Better::Higher, &[1.0, 1.0])]);
        let c = compare(&old, &new, DEFAULT_THRESHOLD).expect("compare");
        assert_eq!(c.verdicts.len(), 1);
        assert_eq!(c.unmatched, ["c", "b"]);
        assert_eq!(c.regressions().count(), 0);
    }
}

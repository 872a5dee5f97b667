//! Baselines per CPU kind: `benches/baselines/<kind>.json`, one landed run for each kind of machine
//! (CPU model and core count) that CI has run on.
//!
//! A figure normalised by the reference workload still moves by up to ~2.4× across CPU kinds
//! (`docs/bench-history.md`), so a comparison across kinds needs a doubled threshold and lets a 2×
//! regression through. Against a baseline of the same kind the base threshold holds. `--record DIR`
//! keeps that baseline current: it writes this run as its kind's baseline when the kind has none, or
//! when a figure improved beyond its threshold and none regressed. Otherwise a later regression of
//! the improvement's size would still compare as "no change" against the stale baseline. Commit
//! the file it writes.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::compare::{Comparison, Status};
use super::record::{BenchRun, Machine};

/// The file name of a machine's kind: the CPU model in lower-case words joined by `-`, then the
/// core count, e.g. `intel-r-xeon-r-processor-2-00ghz-2c.json`.
pub fn file_name(m: &Machine) -> String {
    let words: Vec<String> =
        m.cpu_model.split(|c: char| !c.is_ascii_alphanumeric()).filter(|w| !w.is_empty()).map(|w| w.to_ascii_lowercase()).collect();
    let model = if words.is_empty() { "unknown".to_string() } else { words.join("-") };
    format!("{model}-{}c.json", m.cores)
}

/// The baseline to compare `machine`'s run with, from a folder of baselines: its own kind's file
/// when there is one (`true`), else the most recently recorded file of another kind (`false`; the
/// comparison then doubles its base threshold). `None` for a folder without baselines.
pub fn pick(dir: &Path, machine: &Machine) -> anyhow::Result<Option<(PathBuf, bool)>> {
    let own = dir.join(file_name(machine));
    if own.is_file() {
        return Ok(Some((own, true)));
    }
    let mut newest: Option<(String, PathBuf)> = None;
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading the baselines folder {}", dir.display()))?;
    for e in entries {
        let path = e.with_context(|| format!("reading the baselines folder {}", dir.display()))?.path();
        if path.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let run = BenchRun::load(&path)?;
        if newest.as_ref().is_none_or(|(at, _)| run.recorded_at > *at) {
            newest = Some((run.recorded_at, path));
        }
    }
    Ok(newest.map(|(_, p)| (p, false)))
}

/// What [`record`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Recorded {
    /// The kind had no baseline: this run is its first.
    First(PathBuf),
    /// These figures improved beyond their thresholds (none regressed): this run replaced the baseline.
    Improved(PathBuf, Vec<String>),
    /// The baseline stays (no figure improved beyond its threshold, or one regressed).
    Kept(PathBuf),
}

/// Writes `current` as its kind's baseline in `dir` when the kind has none, or when `same_kind`
/// (its comparison with that baseline) shows an improvement beyond a threshold and no regression.
/// A `--quick` run is never recorded.
pub fn record(dir: &Path, current: &BenchRun, same_kind: Option<&Comparison>) -> anyhow::Result<Recorded> {
    anyhow::ensure!(!current.quick, "--record: a --quick run is not comparable with full runs and is never a baseline");
    let path = dir.join(file_name(&current.machine));
    if !path.is_file() {
        current.save(&path)?;
        return Ok(Recorded::First(path));
    }
    let Some(c) = same_kind else {
        return Ok(Recorded::Kept(path));
    };
    let improved: Vec<String> = c.verdicts.iter().filter(|v| v.status == Status::Improved).map(|v| v.key.clone()).collect();
    if improved.is_empty() || c.regressions().next().is_some() {
        return Ok(Recorded::Kept(path));
    }
    current.save(&path)?;
    Ok(Recorded::Improved(path, improved))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::bench::compare::{DEFAULT_THRESHOLD, compare, tests::run};
    use crate::bench::record::Better;

    fn on(mut r: BenchRun, cpu: &str, at: &str) -> BenchRun {
        r.machine.cpu_model = cpu.into();
        r.recorded_at = at.into();
        r
    }

    #[test]
    fn kinds_are_named_by_cpu_model_and_cores() {
        let r = on(run(&[]), "Intel(R) Xeon(R) Processor @ 2.00GHz", "t");
        assert_eq!(file_name(&r.machine), "intel-r-xeon-r-processor-2-00ghz-2c.json");
        assert_eq!(file_name(&on(run(&[]), " ", "t").machine), "unknown-2c.json");
    }

    /// The gate of issue #32: inference got 3× faster on one CPU kind; that run becomes the
    /// kind's baseline, so inference 2× slower than it (half the improvement undone) fails, where
    /// the stale baseline would have let it pass.
    #[test]
    fn an_improvement_is_recorded_so_half_of_it_lost_fails_on_the_same_kind() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let fig = |ms: f64| {
            run(&[("zoo_infer_b32", Better::Lower, &[ms, ms * 1.01, ms * 0.99]), ("raster", Better::Higher, &[100.0, 101.0, 99.0])])
        };
        let epyc = "AMD EPYC";
        // Another kind's older baseline; this kind has none yet.
        on(fig(900.0), "Intel Xeon", "2026-12-15T00:00:00Z").save(&dir.join("intel-xeon-2c.json")).unwrap();
        let first = on(fig(300.0), epyc, "2026-12-20T00:00:00Z");
        let (p, same) = pick(dir, &first.machine).unwrap().unwrap();
        assert!(!same && p.ends_with("intel-xeon-2c.json"));
        assert!(matches!(record(dir, &first, None).unwrap(), Recorded::First(_)));
        // Inference 3× faster on the same kind: improved, recorded.
        let fast = on(fig(100.0), epyc, "2026-12-22T00:00:00Z");
        let (p, same) = pick(dir, &fast.machine).unwrap().unwrap();
        assert!(same && p.ends_with("amd-epyc-2c.json"));
        let c = compare(&BenchRun::load(&p).unwrap(), &fast, DEFAULT_THRESHOLD).unwrap();
        assert_eq!(c.regressions().count(), 0);
        assert_eq!(record(dir, &fast, Some(&c)).unwrap(), Recorded::Improved(p.clone(), vec!["zoo_infer_b32".into()]));
        // 2× slower than the recorded run: a regression against the kind's baseline …
        let slow = on(fig(200.0), epyc, "2026-12-23T00:00:00Z");
        let c = compare(&BenchRun::load(&p).unwrap(), &slow, DEFAULT_THRESHOLD).unwrap();
        let bad: Vec<&str> = c.regressions().map(|v| v.key.as_str()).collect();
        assert_eq!(bad, ["zoo_infer_b32"], "{}", c.table());
        assert!(matches!(record(dir, &slow, Some(&c)).unwrap(), Recorded::Kept(_)), "a regressed run is never recorded");
        // … where the first baseline of the kind (300 ms) would have read it as an improvement.
        let stale = compare(&first, &slow, DEFAULT_THRESHOLD).unwrap();
        assert_eq!(stale.regressions().count(), 0);
        // A run within the thresholds keeps the baseline.
        let same_speed = on(fig(105.0), epyc, "2026-12-24T00:00:00Z");
        let c = compare(&BenchRun::load(&p).unwrap(), &same_speed, DEFAULT_THRESHOLD).unwrap();
        assert!(matches!(record(dir, &same_speed, Some(&c)).unwrap(), Recorded::Kept(_)));
        assert_eq!(BenchRun::load(&p).unwrap().recorded_at, "2026-12-22T00:00:00Z");
    }

    #[test]
    fn a_quick_run_is_never_a_baseline_and_bad_files_are_named() {
        let tmp = tempfile::tempdir().unwrap();
        let mut q = run(&[]);
        q.quick = true;
        assert!(record(tmp.path(), &q, None).unwrap_err().to_string().contains("--quick"));
        std::fs::write(tmp.path().join("broken.json"), "{").unwrap();
        let e = pick(tmp.path(), &run(&[]).machine).unwrap_err().to_string();
        assert!(e.contains("broken.json"), "{e}");
    }
}

//! Baselines per CPU kind: `benches/baselines/<kind>.json`, one file for each kind of machine (CPU
//! model, vector instructions and core count) that CI has run on.
//!
//! A figure normalised by the reference workload still moves by up to ~2.4× across CPU kinds
//! (`docs/bench-history.md`), so a comparison across kinds needs a doubled threshold and lets a 2×
//! regression through. Against a baseline of the same kind the base threshold holds.
//!
//! A baseline is the **median of up to [`POOL`] recorded runs**, not one run: each figure is that of
//! the run in the middle among them (the slower of the two middles for an even count). On a shared
//! 2-core VM one run can come from a fast hour: on 2026-12-22 a baseline recorded from a single such
//! run read inference batch 1 at 0.73 ms where seven later runs of the same code read 1.48–2.64 ms
//! (normalised 14.6 against 23.2–33.8), and the gate failed on the hour, not the code. `--record DIR`
//! adds this run to its kind's pool (the kind's first run starts it) unless a figure regressed
//! against the current baseline, and writes the pooled baseline. One lucky or unlucky run never moves
//! it; after a real speedup, recording three runs moves it, so a later loss of half the speedup fails.
//! Commit the file it writes.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::compare::Comparison;
use super::record::{BenchRun, Machine};

/// The file name of a machine's kind: the CPU model in lower-case words joined by `-`, the vector
/// instructions ([`super::record::simd_level`]) and the core count, e.g.
/// `amd-epyc-avx512-2c.json` (a run recorded before the vector instructions were kept:
/// `amd-epyc-2c.json`). Hosts of one CPU model name with and without AVX-512 are two kinds: the
/// same code ran inference 2× faster on an AVX-512 EPYC than on an AVX2 one.
pub fn file_name(m: &Machine) -> String {
    let words: Vec<String> =
        m.cpu_model.split(|c: char| !c.is_ascii_alphanumeric()).filter(|w| !w.is_empty()).map(|w| w.to_ascii_lowercase()).collect();
    let model = if words.is_empty() { "unknown".to_string() } else { words.join("-") };
    let simd = m.simd.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>().to_ascii_lowercase();
    if simd.is_empty() { format!("{model}-{}c.json", m.cores) } else { format!("{model}-{simd}-{}c.json", m.cores) }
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

/// Runs a baseline pools: its figures are the median run's among the newest this many.
pub const POOL: usize = 5;

/// The baseline of `runs` (one kind, oldest first, none `--quick`): the newest run's header and,
/// for each of its figures, the figure of the median run among those that measured it, ordered
/// from worst to best (for an even count the worse of the two middles); `pool` holds the runs.
pub fn pooled(runs: &[BenchRun]) -> anyhow::Result<BenchRun> {
    let Some(newest) = runs.last() else { anyhow::bail!("a baseline pools at least one run") };
    let mut base = BenchRun { pool: Vec::new(), ..newest.clone() };
    for f in &mut base.figures {
        let mut of_runs: Vec<&super::record::Figure> = runs.iter().filter_map(|r| r.figure(&f.key)).collect();
        // Worst first: the lowest throughput, the longest time.
        of_runs.sort_by(|a, b| {
            let (x, y) = (a.normalised.median, b.normalised.median);
            match f.better {
                super::record::Better::Higher => x.total_cmp(&y),
                super::record::Better::Lower => y.total_cmp(&x),
            }
        });
        *f = of_runs[(of_runs.len() - 1) / 2].clone();
    }
    base.pool = runs.iter().map(|r| BenchRun { pool: Vec::new(), ..r.clone() }).collect();
    Ok(base)
}

/// What [`record`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Recorded {
    /// The kind had no baseline: this run is its first.
    First(PathBuf),
    /// This run joined the kind's pool, which now holds this many runs; the baseline was rewritten.
    Pooled(PathBuf, usize),
    /// These figures regressed against the baseline: the run was not pooled.
    Refused(PathBuf, Vec<String>),
}

/// Adds `current` to its kind's baseline in `dir` ([`pooled`] over the newest [`POOL`] runs): the
/// kind's first run starts it; a run with a figure regressed in `same_kind` (its comparison with
/// the current baseline) is refused, so a slow build or a slow hour does not drag the baseline
/// down. A baseline from before pooling counts as a pool of its one run. `--quick` runs never count.
pub fn record(dir: &Path, current: &BenchRun, same_kind: Option<&Comparison>) -> anyhow::Result<Recorded> {
    anyhow::ensure!(!current.quick, "--record: a --quick run is not comparable with full runs and is never a baseline");
    let path = dir.join(file_name(&current.machine));
    if !path.is_file() {
        pooled(std::slice::from_ref(current))?.save(&path)?;
        return Ok(Recorded::First(path));
    }
    let regressed: Vec<String> = same_kind.map(|c| c.regressions().map(|v| v.key.clone()).collect()).unwrap_or_default();
    if !regressed.is_empty() {
        return Ok(Recorded::Refused(path, regressed));
    }
    let old = BenchRun::load(&path)?;
    let mut runs = if old.pool.is_empty() { vec![old] } else { old.pool };
    runs.push(BenchRun { pool: Vec::new(), ..current.clone() });
    let drop = runs.len().saturating_sub(POOL);
    runs.drain(..drop);
    pooled(&runs)?.save(&path)?;
    Ok(Recorded::Pooled(path, runs.len()))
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
    fn kinds_are_named_by_cpu_model_vector_instructions_and_cores() {
        let mut r = on(run(&[]), "Intel(R) Xeon(R) Processor @ 2.00GHz", "t");
        r.machine.simd = "avx512".into();
        assert_eq!(file_name(&r.machine), "intel-r-xeon-r-processor-2-00ghz-avx512-2c.json");
        assert_eq!(file_name(&on(run(&[]), " ", "t").machine), "unknown-avx2-2c.json");
        // Recorded before the vector instructions were kept.
        r.machine.simd.clear();
        assert_eq!(file_name(&r.machine), "intel-r-xeon-r-processor-2-00ghz-2c.json");
    }

    /// One CPU model name with and without AVX-512 is two kinds: an AVX-512 run finds no baseline
    /// of its own beside the AVX2 one, is compared with a doubled threshold, and starts its own
    /// file, so the AVX2 pool never takes it in.
    #[test]
    fn hosts_with_other_vector_instructions_keep_their_own_baselines() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let fig = |ms: f64| run(&[("zoo_infer_b32", Better::Lower, &[ms, ms, ms])]);
        let avx2 = on(fig(200.0), "AMD EPYC", "2026-12-22T00:00:00Z");
        assert!(matches!(record(dir, &avx2, None).unwrap(), Recorded::First(_)));
        let mut wide = on(fig(100.0), "AMD EPYC", "2026-12-24T00:00:00Z");
        wide.machine.simd = "avx512".into();
        assert!(!wide.machine.same_kind(&avx2.machine));
        let (p, same) = pick(dir, &wide.machine).unwrap().unwrap();
        assert!(!same && p.ends_with("amd-epyc-avx2-2c.json"), "{}", p.display());
        assert!(compare(&avx2, &wide, DEFAULT_THRESHOLD).unwrap().other_machine);
        assert!(matches!(record(dir, &wide, None).unwrap(), Recorded::First(p) if p.ends_with("amd-epyc-avx512-2c.json")));
        assert_eq!(BenchRun::load(&dir.join("amd-epyc-avx2-2c.json")).unwrap().pool.len(), 1, "the AVX2 pool is untouched");
        assert!(pick(dir, &avx2.machine).unwrap().unwrap().1);
    }

    /// The gate of issue #32 with pooled baselines: one fast outlier does not move the baseline (the
    /// hour that read inference at 0.73 ms); three runs after a real 3× speedup do, so inference 2×
    /// slower than them then fails, where the kind's first baseline would have let it pass. A
    /// regressed run is refused and the pool keeps the newest [`POOL`] runs.
    #[test]
    fn a_baseline_is_the_median_of_its_pooled_runs() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let fig = |ms: f64| {
            run(&[("zoo_infer_b32", Better::Lower, &[ms, ms * 1.01, ms * 0.99]), ("raster", Better::Higher, &[100.0, 101.0, 99.0])])
        };
        let epyc = "AMD EPYC";
        let base_of = |dir: &Path| BenchRun::load(&dir.join("amd-epyc-avx2-2c.json")).unwrap();
        let b32 = |r: &BenchRun| r.figure("zoo_infer_b32").unwrap().normalised.median;
        let add = |r: &BenchRun| {
            let (p, same) = pick(dir, &r.machine).unwrap().unwrap();
            let c = same.then(|| compare(&BenchRun::load(&p).unwrap(), r, DEFAULT_THRESHOLD).unwrap());
            record(dir, r, c.as_ref()).unwrap()
        };
        // Another kind's older baseline; this kind has none yet.
        on(fig(900.0), "Intel Xeon", "2026-12-15T00:00:00Z").save(&dir.join("intel-xeon-avx2-2c.json")).unwrap();
        let first = on(fig(300.0), epyc, "2026-12-20T00:00:00Z");
        let (p, same) = pick(dir, &first.machine).unwrap().unwrap();
        assert!(!same && p.ends_with("intel-xeon-avx2-2c.json"));
        assert!(matches!(record(dir, &first, None).unwrap(), Recorded::First(_)));
        assert_eq!(base_of(dir).pool.len(), 1);
        // One fast outlier joins the pool but the baseline stays at the slower middle.
        let lucky = on(fig(100.0), epyc, "2026-12-21T00:00:00Z");
        assert!(matches!(add(&lucky), Recorded::Pooled(_, 2)));
        assert_eq!(b32(&base_of(dir)), 300.0);
        // A real 3× speedup, recorded twice more: the median run is now a fast one.
        for day in ["22", "23"] {
            add(&on(fig(100.0), epyc, &format!("2026-12-{day}T00:00:00Z")));
        }
        let b = base_of(dir);
        assert_eq!((b.pool.len(), b32(&b), b.recorded_at.as_str()), (4, 100.0, "2026-12-23T00:00:00Z"));
        // 2× slower than that: a regression, refused from the pool …
        let slow = on(fig(200.0), epyc, "2026-12-24T00:00:00Z");
        let c = compare(&base_of(dir), &slow, DEFAULT_THRESHOLD).unwrap();
        let bad: Vec<&str> = c.regressions().map(|v| v.key.as_str()).collect();
        assert_eq!(bad, ["zoo_infer_b32"], "{}", c.table());
        assert!(matches!(add(&slow), Recorded::Refused(_, k) if k == ["zoo_infer_b32"]));
        assert_eq!(base_of(dir).pool.len(), 4);
        // … where the kind's first baseline (300 ms) would have read it as an improvement.
        assert_eq!(compare(&first, &slow, DEFAULT_THRESHOLD).unwrap().regressions().count(), 0);
        // The pool keeps the newest POOL runs, oldest dropped first.
        for day in 25..28 {
            add(&on(fig(110.0), epyc, &format!("2026-12-{day}T00:00:00Z")));
        }
        let b = base_of(dir);
        assert_eq!(b.pool.len(), POOL);
        assert_eq!(b.pool[0].recorded_at, "2026-12-22T00:00:00Z");
        assert!(b.pool.iter().all(|r| r.pool.is_empty()));
        assert_eq!(b32(&b), 110.0, "worse of the middles among 100, 100, 110, 110, 110");
    }

    /// A baseline written before pooling (no `pool`) counts as a pool of its one run.
    #[test]
    fn an_old_single_run_baseline_starts_the_pool() {
        let tmp = tempfile::tempdir().unwrap();
        let old = on(run(&[("raster", Better::Higher, &[100.0, 100.0])]), "AMD EPYC", "2026-12-20T00:00:00Z");
        old.save(&tmp.path().join("amd-epyc-avx2-2c.json")).unwrap();
        let new = on(run(&[("raster", Better::Higher, &[120.0, 120.0])]), "AMD EPYC", "2026-12-21T00:00:00Z");
        let c = compare(&old, &new, DEFAULT_THRESHOLD).unwrap();
        assert!(matches!(record(tmp.path(), &new, Some(&c)).unwrap(), Recorded::Pooled(_, 2)));
        let b = BenchRun::load(&tmp.path().join("amd-epyc-avx2-2c.json")).unwrap();
        assert_eq!(b.figure("raster").unwrap().normalised.median, 100.0);
        assert!(pooled(&[]).is_err());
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

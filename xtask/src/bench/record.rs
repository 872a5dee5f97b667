//! The stored form of a benchmark run (`target/bench/<git sha>.json`): the machine, the toolchain, the
//! reference workload and every figure with its repeats, raw and normalised.

use std::path::Path;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

/// Version of the JSON layout; a file of another version is refused with a named error.
pub const SCHEMA: u32 = 1;

/// Which direction of a figure is good.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Better {
    /// A throughput: more per second is better.
    Higher,
    /// A latency or a wall time: less is better.
    Lower,
}

/// How many cores a figure's workload uses, which picks the reference it is divided by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Threads {
    /// One thread: normalised by the single-thread reference.
    One,
    /// Every core of rayon's pool: normalised by the all-cores reference.
    All,
}

/// Repeats of one quantity and their summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Every repeat, in the order measured.
    pub samples: Vec<f64>,
    /// Median of the repeats.
    pub median: f64,
    /// Smallest repeat.
    pub min: f64,
    /// Largest repeat.
    pub max: f64,
    /// Relative spread: (max − min) / median (0 for a single repeat).
    pub spread: f64,
}

impl Stats {
    /// Summarises repeats (at least one, all finite).
    pub fn of(samples: Vec<f64>) -> anyhow::Result<Self> {
        if samples.is_empty() || samples.iter().any(|v| !v.is_finite()) {
            bail!("a figure needs at least one finite repeat, got {samples:?}");
        }
        let mut s = samples.clone();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let median = if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) };
        let (min, max) = (s[0], s[n - 1]);
        let spread = if median.abs() > 0.0 { (max - min) / median.abs() } else { 0.0 };
        Ok(Self { samples, median, min, max, spread })
    }

    /// Every repeat multiplied by `k` (> 0), as the normalisation does.
    pub fn scaled(&self, k: f64) -> anyhow::Result<Self> {
        Self::of(self.samples.iter().map(|v| v * k).collect())
    }
}

/// One measured figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// Stable identifier (`raster_womd_1t`, …): figures are matched by it across runs.
    pub key: String,
    /// What is measured, for the table.
    pub label: String,
    /// Unit of the raw figure.
    pub unit: String,
    /// Which direction is good.
    pub better: Better,
    /// Which reference divides it.
    pub threads: Threads,
    /// The figure as measured.
    pub raw: Stats,
    /// The figure divided by the reference: a rate over the reference rate ([`Better::Higher`]), or a
    /// time over the reference's time, i.e. times the reference rate ([`Better::Lower`]).
    pub normalised: Stats,
}

/// The machine a run was made on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// `model name` of `/proc/cpuinfo` (or `unknown`).
    pub cpu_model: String,
    /// Logical cores the process may use.
    pub cores: usize,
    /// Threads of rayon's pool (the "all cores" figures).
    pub threads: usize,
    /// Total memory, GiB (`/proc/meminfo`), 0 when unknown.
    pub memory_gib: f64,
    /// Operating system and architecture.
    pub os: String,
    /// 1-minute load average when the run started (`/proc/loadavg`), when known.
    #[serde(default)]
    pub load_average: Option<f64>,
    /// The widest vector instructions the CPU kernels dispatch to at run time (`avx512`, `avx2`,
    /// `neon` or `scalar`; [`simd_level`]); empty in runs recorded before it was kept. One CPU
    /// model name covers hosts with and without AVX-512 (an AMD EPYC read inference 2× faster with
    /// it), so it is part of the CPU kind.
    #[serde(default)]
    pub simd: String,
}

impl Machine {
    /// Whether `other` is the same CPU kind: CPU model, vector instructions and cores (the
    /// baselines are kept per kind, [`super::baselines`]).
    pub fn same_kind(&self, other: &Machine) -> bool {
        self.cpu_model == other.cpu_model && self.simd == other.simd && self.cores == other.cores
    }
}

/// The widest vector instruction set of this CPU among those the kernels (multiversioned
/// `avx512f+avx512vl`, `avx2+fma`, `neon`) and `gemm` dispatch to.
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512vl") {
            return "avx512";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            return "avx2";
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        if std::arch::is_aarch64_feature_detected!("neon") {
            return "neon";
        }
    }
    "scalar"
}

/// The reference workload's scores (see `reference.rs`): higher = faster machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// What it is.
    pub description: String,
    /// One thread, every time it was measured.
    pub single_thread: Stats,
    /// Every thread of rayon's pool at once, every time it was measured.
    pub all_cores: Stats,
}

impl Reference {
    /// The reference score that divides a figure using `threads`.
    pub fn score(&self, threads: Threads) -> f64 {
        match threads {
            Threads::One => self.single_thread.median,
            Threads::All => self.all_cores.median,
        }
    }
}

/// A figure that was not measured, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    /// The figure's key.
    pub key: String,
    /// Why.
    pub reason: String,
}

/// A peer framework's figure beside ours (`--peers`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Peer {
    /// What is compared.
    pub label: String,
    /// Unit of both figures.
    pub unit: String,
    /// Our figure.
    pub ours: f64,
    /// The peer's figure.
    pub theirs: f64,
    /// Which direction is good.
    pub better: Better,
}

/// One run of `cargo xtask bench`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchRun {
    /// [`SCHEMA`].
    pub schema: u32,
    /// `git rev-parse HEAD` of the measured tree.
    pub git_sha: String,
    /// Whether the tree had uncommitted changes.
    pub git_dirty: bool,
    /// When the run started (RFC 3339, UTC).
    pub recorded_at: String,
    /// `--quick`: tiny workloads, not comparable with a full run.
    pub quick: bool,
    /// Repeats per figure.
    pub repeats: usize,
    /// The machine.
    pub machine: Machine,
    /// `rustc --version`.
    pub toolchain: String,
    /// The reference workload.
    pub reference: Reference,
    /// The figures, in suite order.
    pub figures: Vec<Figure>,
    /// Figures not measured in this run.
    #[serde(default)]
    pub skipped: Vec<Skipped>,
    /// Peer figures (`--peers`), when measured.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub peers: Vec<Peer>,
    /// Wall time of the whole suite, seconds.
    pub wall_s: f64,
    /// Only in a baseline (`benches/baselines/<kind>.json`): the recorded runs it pools, oldest
    /// first, at most [`POOL`](super::baselines::POOL); each figure above is the figure of the
    /// median run among them (`super::baselines::pooled`). Empty in a plain run.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pool: Vec<BenchRun>,
}

impl BenchRun {
    /// The figure with `key`.
    pub fn figure(&self, key: &str) -> Option<&Figure> {
        self.figures.iter().find(|f| f.key == key)
    }

    /// Reads a stored run; errors name the file and what is wrong with it.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("bench run {}: cannot read the file", path.display()))?;
        let value: serde_json::Value =
            serde_json::from_slice(&bytes).with_context(|| format!("bench run {}: not a bench run (invalid JSON)", path.display()))?;
        match value.get("schema").and_then(|s| s.as_u64()) {
            Some(v) if v == u64::from(SCHEMA) => {}
            Some(v) => bail!("bench run {}: schema {v}, this build reads schema {SCHEMA}", path.display()),
            None => bail!("bench run {}: not a bench run (no \"schema\" field)", path.display()),
        }
        let run: Self =
            serde_json::from_value(value).with_context(|| format!("bench run {}: not a bench run (bad fields)", path.display()))?;
        for f in &run.figures {
            if !(f.raw.median.is_finite() && f.normalised.median.is_finite() && f.raw.median > 0.0) {
                bail!("bench run {}: figure {} has a non-positive or non-finite median", path.display(), f.key);
            }
        }
        Ok(run)
    }

    /// Writes the run as pretty JSON, atomically (temp file + rename), creating the folder.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let mut bytes = serde_json::to_vec_pretty(self)?;
        bytes.push(b'\n');
        Ok(actorcast_scene::write_atomic(path, &bytes)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_median_and_spread() {
        let s = Stats::of(vec![3.0, 1.0, 2.0]).expect("stats");
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        assert!((s.spread - 1.0).abs() < 1e-12);
        let e = Stats::of(vec![1.0, 3.0]).expect("stats");
        assert_eq!(e.median, 2.0);
        assert!(Stats::of(vec![]).is_err());
        assert!(Stats::of(vec![f64::NAN]).is_err());
    }
}

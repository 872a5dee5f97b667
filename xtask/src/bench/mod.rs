//! `cargo xtask bench`: a fixed, short benchmark suite for CI and for the figures in `docs/`.
//!
//! It measures CPU raster throughput on the real WOMD scene (one thread, all cores), training
//! samples/s and inference latency of the quick preset's network, the simulator's scene-seconds per
//! second, WOMD import MB/s and the wall time of the smoke pipeline; times a fixed reference workload
//! ([`reference`]) between the figures; writes `target/bench/<git sha>.json` ([`record::BenchRun`]) and
//! prints a table. `--compare FILE` fails on a normalised regression beyond the noise threshold
//! ([`compare`]); `--history DIR` plots stored runs ([`history`]); `--peers` runs the TensorFlow
//! anchor ([`peers`]). See `docs/crates/bench.md`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};

mod baselines;
mod compare;
mod history;
mod peers;
mod record;
mod reference;
mod suite;

use record::{BenchRun, Better, Figure, Machine, Reference, SCHEMA, Skipped, Stats, Threads};

/// Options of `cargo xtask bench`.
#[derive(clap::Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("peer_modes").args(["peers", "peers_only"]).multiple(true)))]
pub struct Args {
    /// Tiny workloads and 2 repeats, no smoke pipeline (seconds; for tests). Not comparable with a full run.
    #[arg(long)]
    pub quick: bool,
    /// Repeats per figure (default 5, or 2 with --quick; the smoke pipeline runs at most 3 times).
    #[arg(long)]
    pub repeats: Option<usize>,
    /// Where to write the run (default `target/bench/<git sha>.json`, `-dirty` appended for a tree with
    /// uncommitted changes). To update a committed baseline: `--record benches/baselines`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Compare with a stored run, or with a folder of baselines per CPU kind (`benches/baselines`:
    /// this machine's kind, else the newest of another kind); exits non-zero when a normalised
    /// figure regressed beyond its threshold.
    #[arg(long, value_name = "FILE|DIR")]
    pub compare: Option<PathBuf>,
    /// Add this run to its CPU kind's baseline in DIR (`DIR/<cpu>-<simd>-<cores>c.json`), which is the
    /// median of the kind's newest 5 recorded runs (the first run starts it; a run with a regressed
    /// figure is not added); commit the file. Record three runs after a speedup to move it.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// With --compare: compare this stored run instead of measuring a new one.
    #[arg(long, value_name = "FILE", requires = "compare")]
    pub current: Option<PathBuf>,
    /// Base regression threshold, a fraction (a figure's own threshold is at least the sum of both
    /// runs' spreads; doubled across machines).
    #[arg(long, default_value_t = compare::DEFAULT_THRESHOLD)]
    pub threshold: f64,
    /// Also run the TensorFlow anchor (`../shared/anchors/tf_mnv2.py`) when `tensorflow` imports.
    #[arg(long)]
    pub peers: bool,
    /// Run only the TensorFlow side-by-side (no suite, no run file) and print it; fails when
    /// TensorFlow does not import.
    #[arg(long, conflicts_with_all = ["compare", "quick", "out", "repeats"])]
    pub peers_only: bool,
    /// Raster side of the side-by-side, pixels (`--peer-size 300 --peer-alpha 1.0`: the paper's network);
    /// with --peers or --peers-only.
    #[arg(long, value_name = "PX", default_value_t = peers::PeerConfig::default().size, requires = "peer_modes")]
    pub peer_size: usize,
    /// MobileNet-v2 width of the side-by-side; with --peers or --peers-only.
    #[arg(long, value_name = "ALPHA", default_value_t = peers::PeerConfig::default().alpha, requires = "peer_modes")]
    pub peer_alpha: f64,
    /// Plot the stored runs (`*.json`) of a folder, one PNG per figure, and exit.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["compare", "quick", "peers", "peers_only"])]
    pub history: Option<PathBuf>,
    /// With --history: where the plots go (default `DIR/history`).
    #[arg(long, value_name = "DIR", requires = "history")]
    pub plots: Option<PathBuf>,
}

impl Args {
    fn peer_config(&self) -> peers::PeerConfig {
        peers::PeerConfig { size: self.peer_size, alpha: self.peer_alpha }
    }
}

/// A number with about four significant digits.
pub fn fmt_num(v: f64) -> String {
    let a = v.abs();
    if a >= 1000.0 {
        format!("{v:.0}")
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| workspace().join("target"))
}

fn output(cmd: &mut Command) -> Option<String> {
    let o = cmd.output().ok()?;
    o.status.success().then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

fn git_state() -> (String, bool) {
    let ws = workspace();
    let sha = output(Command::new("git").arg("-C").arg(&ws).args(["rev-parse", "HEAD"])).unwrap_or_else(|| "unknown".into());
    let dirty = output(Command::new("git").arg("-C").arg(&ws).args(["status", "--porcelain", "--untracked-files=no"]))
        .is_some_and(|s| !s.is_empty());
    (sha, dirty)
}

fn machine() -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu_model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let memory_gib = meminfo
        .lines()
        .find(|l| l.starts_with("MemTotal:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / (1024.0 * 1024.0))
        .unwrap_or(0.0);
    let load_average = std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()));
    Machine {
        cpu_model,
        cores: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        threads: rayon::current_num_threads(),
        memory_gib,
        os: format!("{} {}", std::env::consts::OS, std::env::consts::ARCH),
        load_average,
        simd: record::simd_level().into(),
    }
}

fn toolchain() -> String {
    output(Command::new("rustc").arg("--version").current_dir(workspace())).unwrap_or_else(|| "unknown".into())
}

/// A scratch folder under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> anyhow::Result<Self> {
        let p = std::env::temp_dir().join(format!("actorcast-bench-{}", std::process::id()));
        std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
        Ok(Self(p))
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Reference scores measured between the figures.
struct Refs {
    seconds: f64,
    single: Vec<f64>,
    all: Vec<f64>,
}

impl Refs {
    fn measure(&mut self) {
        self.single.push(reference::score_single(self.seconds));
        self.all.push(reference::score_all(self.seconds));
    }
}

/// Measures the whole suite.
fn measure(a: &Args) -> anyhow::Result<BenchRun> {
    let started = Instant::now();
    let recorded_at = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true);
    let repeats = a.repeats.unwrap_or(if a.quick { 2 } else { 5 });
    if repeats == 0 {
        bail!("--repeats must be at least 1");
    }
    let size = suite::Size { quick: a.quick, repeats, min_s: if a.quick { 0.02 } else { 0.5 } };
    let (git_sha, git_dirty) = git_state();
    let machine = machine();
    let tmp = TempDir::new()?;
    let mut refs = Refs { seconds: if a.quick { 0.02 } else { 0.3 }, single: Vec::new(), all: Vec::new() };
    let mut measured = Vec::new();
    let mut skipped = Vec::new();
    let mut skip = |keys: &[&str], reason: String| {
        for k in keys {
            eprintln!("bench: {k} skipped: {reason}");
            skipped.push(Skipped { key: (*k).into(), reason: reason.clone() });
        }
    };
    eprintln!("bench: reference workload");
    refs.measure();
    let womd = suite::womd_dir();
    let have_womd = womd.join(suite::WOMD_SCENE).exists() && womd.join(suite::WOMD_SECOND).exists();
    if have_womd {
        eprintln!("bench: rasters");
        measured.extend(suite::raster(size)?);
    } else {
        skip(&["raster_womd_1t", "raster_womd_all"], format!("{} not found", womd.display()));
    }
    refs.measure();
    eprintln!("bench: training");
    measured.extend(suite::train(size, tmp.path())?);
    refs.measure();
    eprintln!("bench: inference");
    measured.extend(suite::infer(size)?);
    refs.measure();
    eprintln!("bench: simulator");
    measured.push(suite::sim(size)?);
    refs.measure();
    if have_womd {
        eprintln!("bench: WOMD import");
        measured.push(suite::import(size)?);
    } else {
        skip(&["womd_import"], format!("{} not found", womd.display()));
    }
    refs.measure();
    if a.quick {
        skip(&["smoke_pipeline"], "--quick".into());
    } else {
        eprintln!("bench: smoke pipeline");
        measured.push(suite::smoke_pipeline(repeats.min(3), tmp.path())?);
        refs.measure();
    }
    let peers = if a.peers { peers::run(a.peer_config())?.unwrap_or_default() } else { Vec::new() };
    let reference =
        Reference { description: reference::DESCRIPTION.into(), single_thread: Stats::of(refs.single)?, all_cores: Stats::of(refs.all)? };
    let figures = measured
        .into_iter()
        .map(|m| {
            let raw = Stats::of(m.samples).with_context(|| m.key.to_string())?;
            let r = reference.score(m.threads);
            let k = match m.better {
                Better::Higher => 1.0 / r,
                Better::Lower => r,
            };
            Ok(Figure {
                key: m.key.into(),
                label: m.label,
                unit: m.unit.into(),
                better: m.better,
                threads: m.threads,
                normalised: raw.scaled(k)?,
                raw,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(BenchRun {
        schema: SCHEMA,
        git_sha,
        git_dirty,
        recorded_at,
        quick: a.quick,
        repeats,
        machine,
        toolchain: toolchain(),
        reference,
        figures,
        skipped,
        peers,
        wall_s: started.elapsed().as_secs_f64(),
        pool: Vec::new(),
    })
}

/// The table of a run's figures.
fn table(run: &BenchRun) -> String {
    let mut s = String::new();
    let m = &run.machine;
    let sha: String = run.git_sha.chars().take(12).collect();
    let _ = writeln!(
        s,
        "bench {sha}{} ({}{}), {} — {}, {} cores ({} threads), {:.1} GiB, {}",
        if run.git_dirty { "-dirty" } else { "" },
        if run.quick { "quick, " } else { "" },
        run.recorded_at,
        run.toolchain,
        m.cpu_model,
        m.cores,
        m.threads,
        m.memory_gib,
        m.load_average.map(|l| format!("load {l:.2} at start")).unwrap_or_default()
    );
    let r = &run.reference;
    let _ = writeln!(
        s,
        "reference ({}): 1 thread {} (spread {:.1}%), all cores {} (spread {:.1}%), {} measurements",
        r.description,
        fmt_num(r.single_thread.median),
        100.0 * r.single_thread.spread,
        fmt_num(r.all_cores.median),
        100.0 * r.all_cores.spread,
        r.single_thread.samples.len()
    );
    let _ = writeln!(s, "{:<20} {:>10} {:<10} {:>8} {:>11} {:>4}  what", "figure", "median", "unit", "spread", "normalised", "ref");
    for f in &run.figures {
        let _ = writeln!(
            s,
            "{:<20} {:>10} {:<10} {:>7.1}% {:>11} {:>4}  {}",
            f.key,
            fmt_num(f.raw.median),
            f.unit,
            100.0 * f.raw.spread,
            fmt_num(f.normalised.median),
            match f.threads {
                Threads::One => "1t",
                Threads::All => "all",
            },
            f.label
        );
    }
    for k in &run.skipped {
        let _ = writeln!(s, "{:<20} skipped: {}", k.key, k.reason);
    }
    s.push_str(&peer_lines(&run.peers));
    let _ = writeln!(
        s,
        "spread = (max − min) / median over {} repeats; normalised = rate / reference (throughputs) or time × reference (times); suite {:.0} s",
        run.repeats, run.wall_s
    );
    s
}

/// One line per peer comparison: ours, TensorFlow's, and our speed as a multiple of theirs.
fn peer_lines(peers: &[record::Peer]) -> String {
    let mut s = String::new();
    for p in peers {
        let ratio = match p.better {
            Better::Higher => p.ours / p.theirs,
            Better::Lower => p.theirs / p.ours,
        };
        let _ = writeln!(
            s,
            "peer: {}: ours {} vs TensorFlow {} {} — {ratio:.2}× TensorFlow's speed",
            p.label,
            fmt_num(p.ours),
            fmt_num(p.theirs),
            p.unit
        );
    }
    s
}

/// `--record DIR`: this run joins its CPU kind's pooled baseline ([`baselines::record`]) unless a
/// figure regressed against it.
fn record_baseline(dir: &Path, current: &BenchRun, threshold: f64) -> anyhow::Result<()> {
    let own = dir.join(baselines::file_name(&current.machine));
    let same_kind = if own.is_file() { Some(compare::compare(&BenchRun::load(&own)?, current, threshold)?) } else { None };
    match baselines::record(dir, current, same_kind.as_ref())? {
        baselines::Recorded::First(p) => println!("\nrecorded {} as the first baseline of this CPU kind: commit it", p.display()),
        baselines::Recorded::Pooled(p, n) => println!(
            "\nadded this run to {}: the baseline is now the median of {n} run(s) (at most {}); commit it",
            p.display(),
            baselines::POOL
        ),
        baselines::Recorded::Refused(p, keys) => {
            println!("\nbaseline {} kept: {} regressed, so this run is not pooled", p.display(), keys.join(", "))
        }
    }
    Ok(())
}

/// Runs `cargo xtask bench`.
pub fn run(a: Args) -> anyhow::Result<()> {
    if let Some(dir) = &a.history {
        let out = a.plots.clone().unwrap_or_else(|| dir.join("history"));
        let files = history::render(dir, &out)?;
        println!("{} plots in {}", files.len(), out.display());
        for f in files {
            println!("  {}", f.display());
        }
        return Ok(());
    }
    if a.peers_only {
        let Some(peers) = peers::run(a.peer_config())? else {
            bail!("--peers-only: TensorFlow is not available (see the line above)");
        };
        print!("{}", peer_lines(&peers));
        return Ok(());
    }
    if a.peers {
        // A bad size fails before minutes of measuring.
        a.peer_config().validate()?;
    }
    // Read the baseline first, so a bad file fails before minutes of measuring.
    let stored = a.current.as_deref().map(BenchRun::load).transpose()?;
    let this_machine = stored.as_ref().map_or_else(machine, |r| r.machine.clone());
    let compare_with = match &a.compare {
        Some(dir) if dir.is_dir() => match baselines::pick(dir, &this_machine)? {
            Some((file, same_kind)) => {
                if !same_kind {
                    eprintln!(
                        "bench: {} has no baseline for this CPU kind ({}); comparing with {} (threshold doubled); \
                         record one with --record {}",
                        dir.display(),
                        baselines::file_name(&this_machine),
                        file.display(),
                        dir.display()
                    );
                }
                Some(file)
            }
            None => bail!("--compare {}: the folder holds no baseline (*.json)", dir.display()),
        },
        other => other.clone(),
    };
    let baseline = compare_with.as_deref().map(BenchRun::load).transpose()?;
    let current = match stored {
        Some(run) => run,
        None => {
            let run = measure(&a)?;
            let path = a.out.clone().unwrap_or_else(|| {
                let name = format!("{}{}.json", run.git_sha, if run.git_dirty { "-dirty" } else { "" });
                target_dir().join("bench").join(name)
            });
            run.save(&path)?;
            eprintln!("bench: wrote {}", path.display());
            run
        }
    };
    print!("{}", table(&current));
    if let Some(dir) = &a.record {
        record_baseline(dir, &current, a.threshold)?;
    }
    if let (Some(base), Some(path)) = (baseline, &compare_with) {
        let c = compare::compare(&base, &current, a.threshold).with_context(|| format!("comparing with {}", path.display()))?;
        println!("\ncompared with {} ({} of {}):", path.display(), base.git_sha.chars().take(12).collect::<String>(), base.recorded_at);
        print!("{}", c.table());
        let bad: Vec<String> =
            c.regressions().map(|v| format!("{} {:+.1}% (threshold {:.1}%)", v.key, 100.0 * v.change, 100.0 * v.threshold)).collect();
        if !bad.is_empty() {
            bail!("benchmark regression against {}: {}", path.display(), bad.join(", "));
        }
        println!("no regression beyond the thresholds");
    }
    Ok(())
}

//! `cargo xtask predict`: replays logs frame by frame through the onboard forecaster
//! (`actorcast-forecast`) and writes each log again with `/predictions` and the Foxglove views.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, UkfBaseline};
use actorcast_forecast::{Forecaster, ForecasterConfig, TrackerFrame};
use actorcast_logs::{Format, PredictionSet, list_sources, read_scene, write_scene};
use actorcast_scene::{DeploymentSigma, DeploymentSigmaConfig, OnlinePooling, OnlineSigmaConfig, Predictor, Scene, calibration_error};
use actorcast_zoo::{DeviceKind, TrainedModel};
use anyhow::{Context, bail};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use serde::Serialize;

use actorcast_scene::write_atomic;

/// A baseline to forecast with instead of a trained model.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaselineKind {
    /// "UKF": the tracked state propagated with the CTRA model (§4 Baselines 1).
    Ukf,
    /// "Lane-assoc": lane association + pure pursuit at constant speed (§4 Baselines 3).
    LaneAssoc,
}

/// Replay logs' `/tracks` through the onboard forecaster; write each log with `/predictions`.
#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("predictor").required(true).args(["model", "baseline"])))]
pub struct Args {
    /// Logs to replay (`.mcap`: simulated, or imported WOMD / AV2 with `cargo xtask import`): files,
    /// or folders searched for `*.mcap` logs as `--data` folders are (sorted).
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// A model directory (`model.json` + `weights.bpk`, and `calibration.json` when fitted): σ is
    /// calibrated when it has one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Forecast with a baseline instead of a model.
    #[arg(long, value_enum)]
    pub baseline: Option<BaselineKind>,
    /// Output folder: one log per input (same file name) and `predict.json` (latency, errors).
    #[arg(long)]
    pub out: PathBuf,
    /// Device for the model: `cpu` (default) or `wgpu`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Forecast static actors too (by default they are skipped, as offline).
    #[arg(long)]
    pub keep_static: bool,
    /// Scene-adaptive σ (beyond the paper): scale each forecast's σ by the errors of the earlier
    /// forecasts in the same log that are known by its frame (`scene::OnlineSigma`, its defaults).
    #[arg(long)]
    pub online_sigma: bool,
    /// With `--online-sigma`: which errors set each step's factor (`scene::OnlinePooling`):
    /// `partial` (the default), step h's own errors shrunk toward the scene's factor from every
    /// step's, so the 3 s σ adapts from the first frames on, which assumes the σ's profile over the
    /// horizon is right (a trained model with its σ̂ map); `scene`, one factor for the scene from
    /// every step's errors; `per-step`, each step's own errors alone, for a σ whose profile over the
    /// horizon may be off.
    #[arg(
        long,
        default_value = "partial",
        requires = "online_sigma",
        value_parser = PossibleValuesParser::new(OnlinePooling::ALL.map(OnlinePooling::id)).try_map(|s| s.parse::<OnlinePooling>())
    )]
    pub online_pooling: OnlinePooling,
    /// Carry σ across the logs as one deployment (beyond the paper; `scene::DeploymentSigma`): each
    /// log's σ is scaled per horizon step by the errors of the logs replayed before it (and of the
    /// runs before, kept in FILE), before `--online-sigma`'s factor. FILE holds the deployment's
    /// state: read when it exists, written after each log.
    #[arg(long, value_name = "FILE")]
    pub deployment: Option<PathBuf>,
}

/// Latency percentiles of one set of frames, milliseconds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Latency {
    /// Frames measured.
    pub frames: usize,
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Slowest frame.
    pub max_ms: f64,
}

impl Latency {
    /// Percentiles of `d` (`None` when empty).
    pub(crate) fn of(mut d: Vec<Duration>) -> Option<Self> {
        if d.is_empty() {
            return None;
        }
        d.sort();
        let pct = |q: f64| d[((d.len() - 1) as f64 * q).round() as usize].as_secs_f64() * 1e3;
        Some(Self { frames: d.len(), p50_ms: pct(0.5), p99_ms: pct(0.99), max_ms: pct(1.0) })
    }
}

/// Errors of the forecasts whose whole future the log holds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct ForecastErrors {
    /// Forecasts scored.
    pub forecasts: usize,
    /// Displacement error averaged over the horizon, metres.
    pub ade_m: f64,
    /// Displacement error at the last point (3 s for H = 30), metres.
    pub fde_m: f64,
    /// Calibration error of the scored forecasts' σ (the reliability diagrams' mean |observed −
    /// expected|, averaged over the horizon steps), for predictors with σ.
    pub calibration_error: Option<f64>,
}

/// What one log gave.
#[derive(Debug, Clone, Serialize)]
pub struct LogSummary {
    /// The input log.
    pub log: String,
    /// The written log.
    pub out: String,
    /// Frames replayed.
    pub frames: usize,
    /// Forecasts made.
    pub forecasts: usize,
    /// Actor skips, by reason kind ([`actorcast_forecast::SkipReason::kind`]).
    pub skipped: std::collections::BTreeMap<String, usize>,
    /// Largest number of actors forecast in one frame.
    pub max_actors_per_frame: usize,
    /// Latency of every frame with at least one forecast.
    pub latency: Option<Latency>,
    /// Errors against the log's future, where it has one.
    pub errors: Option<ForecastErrors>,
}

/// The whole run (`predict.json`).
#[derive(Debug, Clone, Serialize)]
pub struct PredictSummary {
    /// The predictor's name.
    pub predictor: String,
    /// History K the forecaster kept.
    pub history: usize,
    /// The scene-adaptive σ's settings with `--online-sigma` (`None` without).
    pub online_sigma: Option<OnlineSigmaConfig>,
    /// With `--deployment`: the state's file, its settings and the scenes it has counted at the end.
    pub deployment: Option<DeploymentSummary>,
    /// Per log.
    pub logs: Vec<LogSummary>,
    /// Over every log's frames.
    pub latency: Option<Latency>,
}

/// The deployment a `predict --deployment` run carried (`predict.json`).
#[derive(Debug, Clone, Serialize)]
pub struct DeploymentSummary {
    /// The state's file.
    pub file: String,
    /// Its settings.
    pub config: DeploymentSigmaConfig,
    /// Scenes with errors it had counted before this run.
    pub scenes_before: u64,
    /// … and after it.
    pub scenes_after: u64,
}

/// Reads a deployment's state written by an earlier `--deployment` run.
fn read_deployment(path: &Path) -> anyhow::Result<DeploymentSigma> {
    let bytes = std::fs::read(path).with_context(|| format!("--deployment {}: reading", path.display()))?;
    let d: DeploymentSigma =
        serde_json::from_slice(&bytes).with_context(|| format!("--deployment {}: not a deployment state (JSON)", path.display()))?;
    d.validate().with_context(|| format!("--deployment {}", path.display()))?;
    Ok(d)
}

fn predictor(args: &Args) -> anyhow::Result<Arc<dyn Predictor>> {
    if let Some(dir) = &args.model {
        let device = DeviceKind::parse(&args.device).with_context(|| format!("--device {}", args.device))?;
        let mut m = TrainedModel::load_with(dir, device).with_context(|| format!("loading model directory {}", dir.display()))?;
        // One raster batch and one forward pass per frame, however many actors it holds.
        m.batch_size = 1024;
        return Ok(Arc::new(m));
    }
    Ok(match args.baseline {
        Some(BaselineKind::Ukf) => Arc::new(UkfBaseline::default()),
        Some(BaselineKind::LaneAssoc) => Arc::new(LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned)?),
        None => bail!("give --model DIR or --baseline"),
    })
}

/// Runs the replay.
pub fn run(args: Args) -> anyhow::Result<()> {
    let paths = log_paths(&args.logs)?;
    let predictor = predictor(&args)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut deployment = match &args.deployment {
        Some(path) if path.exists() => Some(read_deployment(path)?),
        _ => None,
    };
    let scenes_before = deployment.as_ref().map_or(0, DeploymentSigma::scenes);
    let cfg = ForecasterConfig {
        keep_static: args.keep_static,
        online_sigma: args.online_sigma.then(|| OnlineSigmaConfig { pooling: args.online_pooling, ..OnlineSigmaConfig::default() }),
        deployment_sigma: args
            .deployment
            .as_ref()
            .map(|_| deployment.as_ref().map_or_else(DeploymentSigmaConfig::default, |d| *d.config())),
        ..ForecasterConfig::default()
    };
    let mut logs = Vec::new();
    let mut all = Vec::new();
    let mut history = predictor.history();
    for path in &paths {
        let out = args.out.join(path.file_name().with_context(|| format!("{} is not a file", path.display()))?);
        if out.canonicalize().ok().is_some_and(|o| path.canonicalize().ok().is_some_and(|p| p == o)) {
            bail!("{}: --out would overwrite the input log; choose another folder", path.display());
        }
        let scene = read_scene(path).with_context(|| format!("reading {}", path.display()))?;
        let (summary, sets, latencies, k, carried) = replay(&scene, Arc::clone(&predictor), cfg.clone(), deployment.take())
            .with_context(|| format!("replaying {}", path.display()))?;
        history = k;
        write_scene(&out, &scene, &sets).with_context(|| format!("writing {}", out.display()))?;
        if let (Some(file), Some(d)) = (&args.deployment, &carried) {
            write_atomic(file, &serde_json::to_vec(d)?).with_context(|| format!("--deployment {}: writing", file.display()))?;
        }
        deployment = carried;
        let summary = LogSummary { log: path.display().to_string(), out: out.display().to_string(), ..summary };
        print_log(&summary);
        all.extend(latencies);
        logs.push(summary);
    }
    let summary = PredictSummary {
        predictor: predictor.name().to_string(),
        history,
        online_sigma: cfg.online_sigma,
        deployment: args.deployment.as_ref().zip(cfg.deployment_sigma).map(|(file, config)| DeploymentSummary {
            file: file.display().to_string(),
            config,
            scenes_before,
            scenes_after: deployment.as_ref().map_or(scenes_before, DeploymentSigma::scenes),
        }),
        logs,
        latency: Latency::of(all),
    };
    if let Some(l) = &summary.latency {
        println!(
            "{}: {} logs, {} frames: latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms per frame",
            summary.predictor,
            summary.logs.len(),
            l.frames,
            l.p50_ms,
            l.p99_ms,
            l.max_ms
        );
    }
    if let (Some(d), Some(file)) = (&deployment, &args.deployment) {
        let at = |h: usize| if h <= d.horizon() { format!("{:.3}", d.factor(h - 1)) } else { "-".into() };
        println!(
            "deployment: {} scenes counted ({scenes_before} before this run), σ factor {} at 1 s, {} at 3 s; state in {}",
            d.scenes(),
            at(10),
            at(30),
            file.display()
        );
    }
    let json_path = args.out.join("predict.json");
    write_atomic(&json_path, &serde_json::to_vec_pretty(&summary)?)?;
    println!("wrote {} logs and {}", summary.logs.len(), json_path.display());
    Ok(())
}

/// The logs to replay, in the order given: each named file as it is (read as an actorcast log), and
/// every `*.mcap` log in each named folder ([`list_sources`]: [`actorcast_logs::source::MAX_DEPTH`]
/// levels deep, sorted). A WOMD or AV2 input, named or in a folder, is refused with the import to run
/// first; a path named twice is replayed once; two logs with one file name are refused, since each
/// output log takes its input's file name.
fn log_paths(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    /// `input` is what the user named; `path` the log found there (the same, or inside the folder).
    fn refuse_unimported(input: &Path, path: &Path, format: Format) -> anyhow::Result<()> {
        if format == Format::Mcap {
            return Ok(());
        }
        let found = if input == path { String::new() } else { format!(" ({} among them)", path.display()) };
        bail!(
            "{}: {} input{found}; predict replays actorcast logs: import first (`cargo xtask import --out DIR {}`) and replay DIR",
            input.display(),
            format.id(),
            input.display()
        )
    }
    let mut paths: Vec<PathBuf> = Vec::new();
    for input in inputs {
        if input.is_dir() {
            for source in list_sources(std::slice::from_ref(input), None)? {
                refuse_unimported(input, &source.path, source.format)?;
                paths.push(source.path);
            }
        } else {
            if let Some(format) = Format::of_file(input) {
                refuse_unimported(input, input, format)?;
            }
            paths.push(input.clone());
        }
    }
    let mut seen = std::collections::HashSet::new();
    paths.retain(|p| seen.insert(p.canonicalize().unwrap_or_else(|_| p.clone())));
    let mut by_name: HashMap<&std::ffi::OsStr, &Path> = HashMap::new();
    for path in &paths {
        let name = path.file_name().with_context(|| format!("{} is not a file", path.display()))?;
        if let Some(first) = by_name.insert(name, path) {
            bail!(
                "{} and {} have one file name, and each output log takes its input's: replay them into separate --out folders",
                first.display(),
                path.display()
            );
        }
    }
    Ok(paths)
}

fn print_log(s: &LogSummary) {
    let lat = s
        .latency
        .map_or("no forecasts".into(), |l| format!("latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms", l.p50_ms, l.p99_ms, l.max_ms));
    println!("{} → {}: {} frames, {} forecasts (≤ {} actors a frame); {lat}", s.log, s.out, s.frames, s.forecasts, s.max_actors_per_frame);
    if let Some(e) = s.errors {
        let ce = e.calibration_error.map(|c| format!(", σ calibration error {c:.3}")).unwrap_or_default();
        println!(
            "  against the log's future: {} forecasts, displacement {:.3} m averaged, {:.3} m at the last point{ce}",
            e.forecasts, e.ade_m, e.fde_m
        );
    }
    if !s.skipped.is_empty() {
        let parts: Vec<String> = s.skipped.iter().map(|(k, n)| format!("{k} {n}")).collect();
        println!("  skipped: {}", parts.join(", "));
    }
}

type Replay = (LogSummary, Vec<PredictionSet>, Vec<Duration>, usize, Option<DeploymentSigma>);

/// Replays `scene`'s frames through a new forecaster, carrying `deployment` (when given): the summary
/// (without paths), the prediction sets for the log, every frame's latency, the history K used and
/// the deployment with this log counted.
pub fn replay(
    scene: &Scene,
    predictor: Arc<dyn Predictor>,
    cfg: ForecasterConfig,
    deployment: Option<DeploymentSigma>,
) -> anyhow::Result<Replay> {
    let name = predictor.name().to_string();
    let mut f = Forecaster::new(Arc::clone(&scene.map), predictor, cfg)?;
    f.set_deployment(deployment);
    let mut sets = Vec::new();
    let mut latencies = Vec::new();
    let mut summary = LogSummary {
        log: String::new(),
        out: String::new(),
        frames: 0,
        forecasts: 0,
        skipped: Default::default(),
        max_actors_per_frame: 0,
        latency: None,
        errors: None,
    };
    let (mut errors, mut de_sum, mut points) = (ForecastErrors::default(), 0.0, 0usize);
    // (d, σ) per horizon step of the scored forecasts with σ.
    let mut pairs: Vec<Vec<(f64, f64)>> = Vec::new();
    for frame in TrackerFrame::replay(scene) {
        let out = f.push(&frame)?;
        summary.frames += 1;
        for s in &out.skipped {
            *summary.skipped.entry(s.reason.kind().to_string()).or_default() += 1;
        }
        if out.forecasts.is_empty() {
            continue;
        }
        latencies.push(out.latency);
        summary.forecasts += out.forecasts.len();
        summary.max_actors_per_frame = summary.max_actors_per_frame.max(out.forecasts.len());
        let step = scene.grid.step_of(out.t).with_context(|| format!("frame at t = {} s is off the log's grid", out.t))?;
        for fc in out.forecasts {
            if let Some(track) = scene.track(fc.actor) {
                let truth: Option<Vec<_>> = (1..=fc.points_world.len()).map(|h| track.state_at(step + h).map(|s| s.position)).collect();
                if let Some(truth) = truth.filter(|t| !t.is_empty()) {
                    let d: Vec<f64> = fc.points_world.iter().zip(&truth).map(|(p, q)| p.distance(*q)).collect();
                    de_sum += d.iter().sum::<f64>();
                    points += d.len();
                    errors.fde_m += d[d.len() - 1];
                    errors.forecasts += 1;
                    if let Some(sigma) = &fc.sigma {
                        if pairs.len() < d.len() {
                            pairs.resize(d.len(), Vec::new());
                        }
                        for (h, (e, s)) in d.iter().zip(sigma).enumerate() {
                            pairs[h].push((*e, *s));
                        }
                    }
                }
            }
            sets.push(PredictionSet { model: name.clone(), step, actor: fc.actor, points_world: fc.points_world, sigma: fc.sigma });
        }
    }
    if errors.forecasts > 0 {
        errors.ade_m = de_sum / points as f64;
        errors.fde_m /= errors.forecasts as f64;
        let steps: Vec<f64> = pairs.iter().filter(|p| !p.is_empty()).map(|p| calibration_error(p)).collect();
        errors.calibration_error = (!steps.is_empty()).then(|| steps.iter().sum::<f64>() / steps.len() as f64);
        summary.errors = Some(errors);
    }
    summary.latency = Latency::of(latencies.clone());
    let deployment = f.take_deployment();
    Ok((summary, sets, latencies, f.history(), deployment))
}

//! `cargo xtask evaluate`: trained models scored on any data, beside every baseline, with no training.
//!
//! The models' directories carry what the evaluation needs ([`ModelProvenance`]): the linear baseline
//! fitted on their own training split, the sample configuration and preset of their run, and the ids
//! of every scene they have seen. The data is imported as the pipeline imports it; a scene a model has
//! seen (training, validation or simulated pretraining) is refused by name, or with
//! [`EvaluateConfig::skip_seen`] left out. Then the pipeline's own report step runs on the rest:
//! Table 1 with paired bootstrap intervals, the WOMD metrics, reliability and calibration, the lane
//! follower's rates, case studies. On a run's own test split the figures equal its report's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use actorcast_scene::write_atomic;
use actorcast_zoo::{DeviceKind, TrainedModel};
use anyhow::{Context, bail};
use serde::Serialize;

use crate::data::{self, DataFormat, Part, Split};
use crate::eval::{baseline_methods, evaluate_with_raw, model_method};
use crate::provenance::{ModelProvenance, SeenAs};
use crate::report;
use crate::run::{RunOutput, describe_source};
use crate::steps::{Steps, key_of};
use crate::training::{TrainedSpec, best_model};

/// What `cargo xtask evaluate` scores, on what, and where it writes.
#[derive(Debug, Clone)]
pub struct EvaluateConfig {
    /// Model directories (`models/<key>/model/` of a run, or `models/<key>/`), each with its
    /// `provenance.json` and `linear.json`. The first one's linear fit, sample configuration and
    /// preset (bootstrap resamples, MC-dropout passes) serve the whole evaluation.
    pub models: Vec<PathBuf>,
    /// The data: files or folders, formats mixed, as the pipeline's `--data` takes them.
    pub data: Vec<PathBuf>,
    /// Read every input as this format (default: told by each file's name).
    pub format: Option<DataFormat>,
    /// Output folder: `data/` (the imported logs), `report.md`, `metrics.json`, plots.
    pub out: PathBuf,
    /// Where the models predict.
    pub device: DeviceKind,
    /// Leave out the scenes a model has seen instead of refusing to run.
    pub skip_seen: bool,
    /// Hold the scenes in memory when there are at most this many (default: the first model's
    /// [`Preset::resident_scenes`](crate::Preset::resident_scenes)); more are read from their logs
    /// whenever the evaluation goes through them, so memory does not grow with the data.
    pub resident_scenes: Option<usize>,
}

impl EvaluateConfig {
    /// An evaluation of `models` on `data` into `out`, on the CPU, refusing seen scenes.
    pub fn new(models: Vec<PathBuf>, data: Vec<PathBuf>, out: impl Into<PathBuf>) -> Self {
        Self { models, data, format: None, out: out.into(), device: DeviceKind::Cpu, skip_seen: false, resident_scenes: None }
    }
}

/// `evaluate.json` in the output folder: what was evaluated.
#[derive(Serialize)]
struct EvaluateRecord<'a> {
    models: Vec<String>,
    data: &'a [PathBuf],
    format: Option<DataFormat>,
    scenes: usize,
    skipped_seen: Vec<String>,
}

/// The model directory `path` names: itself when it holds `model.json`, else its `model/` folder.
fn model_dir_of(path: &Path) -> anyhow::Result<PathBuf> {
    if path.join(actorcast_zoo::CONFIG_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    let inner = path.join("model");
    if inner.join(actorcast_zoo::CONFIG_FILE).is_file() {
        return Ok(inner);
    }
    if !path.exists() {
        bail!("--model {}: no such directory", path.display());
    }
    bail!("--model {}: not a model directory (no {} in it or in its model/ folder)", path.display(), actorcast_zoo::CONFIG_FILE)
}

/// Scores the models of `cfg` and every baseline on the scenes of `cfg.data`; writes the report.
pub fn evaluate(cfg: &EvaluateConfig) -> anyhow::Result<RunOutput> {
    let started = Instant::now();
    if cfg.models.is_empty() {
        bail!("no model to evaluate (--model DIR)");
    }
    if cfg.data.is_empty() {
        bail!("no data to evaluate on (--data PATH…)");
    }
    let dirs: Vec<PathBuf> = cfg.models.iter().map(|m| model_dir_of(m)).collect::<anyhow::Result<_>>()?;
    let provs: Vec<ModelProvenance> = dirs.iter().map(|d| ModelProvenance::load(d)).collect::<anyhow::Result<_>>()?;
    let first = &provs[0];
    for (d, p) in dirs.iter().zip(&provs).skip(1) {
        if p.eval_samples != first.eval_samples {
            bail!(
                "{}: its samples (K = {}, H = {}, every {} steps) differ from those of {} (K = {}, H = {}, every {} steps); \
                 evaluate models of one sample configuration together",
                d.display(),
                p.eval_samples.history,
                p.eval_samples.horizon,
                p.eval_samples.stride,
                dirs[0].display(),
                first.eval_samples.history,
                first.eval_samples.horizon,
                first.eval_samples.stride
            );
        }
    }
    let mut keys = std::collections::BTreeSet::new();
    for (d, p) in dirs.iter().zip(&provs) {
        if !keys.insert(p.spec.key.as_str()) {
            bail!("{}: a second model with the key `{}`; evaluate models of different keys together", d.display(), p.spec.key);
        }
    }
    let linear = ModelProvenance::load_linear(&dirs[0])?;
    let past = ModelProvenance::load_linear_past(&dirs[0])?;
    for d in &dirs[1..] {
        if ModelProvenance::load_linear(d)? != linear {
            eprintln!(
                "warning: {} was trained on another split than {}: the baselines use the linear fit of the first",
                d.display(),
                dirs[0].display()
            );
        }
    }

    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let run_dir = cfg.out.canonicalize().with_context(|| format!("resolving {}", cfg.out.display()))?;
    eprintln!("actorcast evaluate: {} model(s) on {} input(s), output {}", dirs.len(), cfg.data.len(), run_dir.display());
    let mut steps = Steps::new(&run_dir);
    let names_path = run_dir.join("data/scenes.json");
    let data_key = key_of(&("evaluate-data", &cfg.data, cfg.format))?;
    steps.run(
        "data",
        &data_key,
        || read_names(&names_path).is_ok_and(|names: Vec<String>| names.iter().all(|n| run_dir.join(n).is_file())),
        || {
            let names = data::import_logs(&run_dir, &cfg.data, cfg.format)?;
            Ok(write_atomic(&names_path, &serde_json::to_vec_pretty(&names)?)?)
        },
    )?;
    let names = read_names(&names_path)?;
    let resident = cfg.resident_scenes.unwrap_or(first.preset.resident_scenes);
    let all = Part::load(&run_dir, &names, &first.eval_samples, names.len() <= resident)?;

    // No scene a model has seen is scored.
    let mut seen: BTreeMap<&str, (SeenAs, &Path)> = BTreeMap::new();
    for (d, p) in dirs.iter().zip(&provs) {
        for (id, as_) in &p.seen {
            seen.entry(id.as_str()).or_insert((*as_, d.as_path()));
        }
    }
    let (mut test_names, mut skipped) = (Vec::new(), Vec::new());
    for (info, name) in all.info().iter().zip(&names) {
        match seen.get(info.id.as_str()) {
            Some(&(as_, d)) => skipped.push((info.id.clone(), name.clone(), as_, d)),
            None => test_names.push(name.clone()),
        }
    }
    if let Some((id, name, as_, d)) = skipped.first() {
        if !cfg.skip_seen {
            bail!(
                "scene {id} ({}) was in the {} of the model {}{}: a model is never scored on scenes it has seen \
                 (pass --skip-seen to score the others only)",
                run_dir.join(name).display(),
                as_.label(),
                d.display(),
                if skipped.len() > 1 { format!(", and {} more scenes were seen too", skipped.len() - 1) } else { String::new() }
            );
        }
        eprintln!("[evaluate] left out {} scene(s) the models have seen (--skip-seen)", skipped.len());
    }
    if test_names.is_empty() {
        bail!("no scene left to evaluate: every one of the {} scenes was seen by a model", skipped.len());
    }
    let test = all.retain(|info| !seen.contains_key(info.id.as_str()));
    let real = test.info().iter().any(|s| s.source != "sim");
    if test.is_empty() {
        bail!(
            "no samples in the {} scenes (each needs an actor with K = {} states of history and H = {} of future, moving)",
            test.scene_count(),
            first.eval_samples.history,
            first.eval_samples.horizon
        );
    }
    let record = EvaluateRecord {
        models: dirs.iter().map(|d| d.display().to_string()).collect(),
        data: &cfg.data,
        format: cfg.format,
        scenes: test.scene_count(),
        skipped_seen: skipped.iter().map(|(id, ..)| id.clone()).collect(),
    };
    write_atomic(&run_dir.join("evaluate.json"), &serde_json::to_vec_pretty(&record)?)?;
    eprintln!(
        "[samples] test {} from {} scenes{}",
        test.len(),
        test.scene_count(),
        if test.is_resident() { "" } else { ", streamed from their logs" }
    );

    // What the report reads from a run folder: the linear fit and each model's σ̂ fit report.
    let baselines = run_dir.join("baselines");
    std::fs::create_dir_all(&baselines).with_context(|| format!("creating {}", baselines.display()))?;
    linear.save(&baselines.join("linear.json"))?;
    if let Some(p) = &past {
        p.save(&baselines.join(crate::provenance::LINEAR_PAST_FILE))?;
    }
    let mut trained = Vec::new();
    let mut models = Vec::new();
    for (d, p) in dirs.iter().zip(&provs) {
        let fit_path = run_dir.join("models").join(&p.spec.key).join(crate::CALIBRATION_FIT_FILE);
        match &p.calibration_fit {
            Some(fit) => write_atomic(&fit_path, &serde_json::to_vec_pretty(fit)?)?,
            None if fit_path.exists() => std::fs::remove_file(&fit_path).with_context(|| format!("removing {}", fit_path.display()))?,
            None => {}
        }
        let m = TrainedModel::load_with(d, cfg.device).with_context(|| format!("loading {}", d.display()))?.with_name(p.spec.method_name());
        models.push(Arc::new(m));
        trained.push(TrainedSpec { spec: p.spec.clone(), report: p.train_report.clone() });
    }
    let mut methods = baseline_methods(&linear, past.as_ref())?;
    for (p, m) in provs.iter().zip(&models) {
        methods.push(model_method(&p.spec.key, m));
    }
    let t = Instant::now();
    let preds = evaluate_with_raw(&methods, &models, &test, &run_dir)?;
    let predict_secs = t.elapsed().as_secs_f64();
    let split = Split {
        train: first.seen.iter().filter(|(_, a)| **a == SeenAs::Train).map(|(id, _)| id.clone()).collect(),
        val: first.seen.iter().filter(|(_, a)| **a == SeenAs::Validation).map(|(id, _)| id.clone()).collect(),
        test: test_names,
    };
    let empty = Part::empty();
    let mut step_log = steps.log.clone();
    step_log.push(("evaluate: predictions".into(), predict_secs, true));
    let ctx = report::Context {
        run_dir: &run_dir,
        heading: format!(
            "# actorcast evaluation: {} on {} scenes it has never seen",
            provs.iter().map(|p| format!("`{}`", p.spec.key)).collect::<Vec<_>>().join(", "),
            test.scene_count()
        ),
        trained_elsewhere: true,
        preset: &first.preset,
        seed: first.seed,
        split: &split,
        source: describe_source(&[&test], real),
        train: &empty,
        val: &empty,
        test: &test,
        methods: &methods,
        preds: &preds,
        models: &models,
        best: best_model(&trained),
        trained: &trained,
        steps: &step_log,
        started,
    };
    report::write(&ctx)?;
    let out = RunOutput { report: run_dir.join("report.md"), metrics: run_dir.join("metrics.json"), run_dir };
    eprintln!("report: {}", out.report.display());
    eprintln!("evaluate finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(out)
}

fn read_names(path: &Path) -> anyhow::Result<Vec<String>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))
}

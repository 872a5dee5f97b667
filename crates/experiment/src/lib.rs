//! The paper's §4 experiment (Djuric et al., WACV 2020) end to end on our data, as a library:
//! `cargo xtask pipeline` parses its arguments into an [`ExperimentConfig`] and calls [`run`]; a
//! downstream crate or a CI bench can do the same without the command line.
//!
//! Steps (each a library call, each resumable through [`Steps`], each skipped when its inputs are
//! unchanged):
//! 1. `data`: simulate scenes with `actorcast-sim` (or import [`ExperimentConfig::data`]), write them
//!    as MCAP logs, split 3:1:1 by scene ([`split_by_scene`]); cut samples (static actors removed).
//! 2. `linear`: fit the linear baseline on the training split (UKF and lane-assoc need no fitting).
//! 3. `train-<model>`: train each model of the [`Preset`], rasters on the fly, with checkpoints (a
//!    killed run resumes from its last checkpoint).
//! 4. `calibrate-<model>`: fit each Eq. 5 model's σ̂ recalibration on the validation split, or with
//!    [`CalibrationFit::CrossFit`] (real runs) on out-of-fold predictions over the training and
//!    validation scenes, after `fold<k>-train-<model>` steps train the Eq. 5 chains again per fold.
//! 5. `report`: evaluate every method on the same test samples, write `metrics.json`, plots, case
//!    studies, the error heatmap, an MCAP log with predictions and `report.md`.
//!
//! Progress ([`progress_bar`]): an `indicatif` bar on stderr when it is a terminal, else a plain line
//! about once a minute (position, rate, ETA); hidden when the environment variable
//! `ACTORCAST_NO_PROGRESS` is set. Step messages go to stderr either way.

mod crossfit;
mod data;
mod eval;
mod evaluate;
mod presets;
mod progress;
mod provenance;
mod report;
mod split;
mod steps;
mod training;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LinearBaseline, LinearConfig};
use actorcast_scene::{SampleConfig, write_atomic};
use actorcast_zoo::{DeviceKind, TrainReport, TrainedModel};
use anyhow::{Context, bail};
use serde::Serialize;

pub use crossfit::{
    CALIBRATION_CANDIDATES, CALIBRATION_FIT_FILE, COVARIATE_MAX_CE_LOSS, COVARIATE_MIN_NLL_GAIN, CalibrationFitReport, CalibrationFloor,
    CandidateFit, CrossFitFold, FoldFit, calibration_floor, cross_fit_folds, fit_calibration_pooled,
};
pub use data::{
    DataFormat, ImportSummary, Part, SourceSummary, Split, import_logs, load_part, load_scenes, load_split, part_of, write_log,
};
pub use eval::{
    AllPredictions, Evaluated, Method, MethodId, baseline_methods, evaluate_all, evaluate_with_raw, model_method, scene_samples,
};
pub use evaluate::{EvaluateConfig, evaluate};
pub use presets::{CROSS_FIT_FOLDS, CalibrationFit, ModelSpec, Preset, PresetName, Prior, TrainOn};
pub use progress::progress_bar;
pub use provenance::{LINEAR_FILE, LINEAR_PAST_FILE, ModelProvenance, PROVENANCE_FILE, PROVENANCE_VERSION, SeenAs};
pub use report::{PAPER_TABLE, PaperRow, paper_row};
pub use split::{SceneSplit, scene_draw, split_by_scene, split_train_val};
pub use steps::{Stamp, Steps, key_of};
pub use training::{
    RESIDUAL_SCALE_FILE, RESIDUAL_SCALES, ResidualScaleChoice, TrainedSpec, best_model, choose_residual_scale, fit_calibration,
};

/// Bumped when the report's contents change, so old runs regenerate their report.
const REPORT_VERSION: u32 = 3;

/// What one experiment runs: the plain form of `cargo xtask pipeline`'s options.
#[derive(Debug, Clone)]
pub struct ExperimentConfig {
    /// Sizes and models.
    pub preset: PresetName,
    /// Where models train and predict; more than one trains data-parallel (batch size per device).
    /// The first is the device of calibration and evaluation.
    pub devices: Vec<DeviceKind>,
    /// Seed of the simulated world, the split, initialisation and data order.
    pub seed: u64,
    /// Run folder. Rerunning with the same folder resumes: finished steps are skipped, training
    /// continues from its last checkpoint.
    pub out: PathBuf,
    /// Number of simulated scenes (overrides the preset).
    pub scenes: Option<usize>,
    /// Training iterations of the point models (fine-tuning stages get a third; overrides the preset).
    pub iterations: Option<u64>,
    /// Real logs instead of the simulated world: files or folders, formats mixed (see
    /// [`list_sources`]). The run then also pretrains a model on the built-in world and fine-tunes it
    /// on the real training split (the sim-to-real rows of Table 1).
    pub data: Vec<PathBuf>,
    /// The cross-set protocol: test on these logs (files or folders, as `data`), and train and
    /// validate on every scene of `data` (3:1 by scene, [`split_train_val`]) instead of cutting a test
    /// split out of it. Needs `data`.
    pub test_data: Vec<PathBuf>,
    /// Read every `data` input as this format (default: told by each file's name).
    pub format: Option<DataFormat>,
    /// Where σ̂ recalibrations are fitted (overrides the preset: [`Preset::calibration`]).
    pub calibration: Option<CalibrationFit>,
    /// What the networks start from (overrides the preset: [`Preset::with_prior`]).
    pub prior: Option<Prior>,
}

impl ExperimentConfig {
    /// A run of `preset` into `out` on the CPU, seed 42, simulated data, no overrides.
    pub fn new(preset: PresetName, out: impl Into<PathBuf>) -> Self {
        Self {
            preset,
            devices: vec![DeviceKind::Cpu],
            seed: 42,
            out: out.into(),
            scenes: None,
            iterations: None,
            data: Vec::new(),
            test_data: Vec::new(),
            format: None,
            calibration: None,
            prior: None,
        }
    }

    /// The preset with this configuration's overrides and devices applied.
    pub fn resolved_preset(&self) -> anyhow::Result<Preset> {
        let Some(&device) = self.devices.first() else { bail!("no device to train on") };
        let mut preset = Preset::new(self.preset, self.seed);
        if let Some(n) = self.scenes {
            preset = preset.with_scenes(n);
        }
        if !self.data.is_empty() {
            preset = preset.for_real_data();
        }
        if let Some(n) = self.iterations {
            preset = preset.with_iterations(n);
        }
        if let Some(c) = self.calibration {
            preset.calibration = c;
        }
        if let Some(p) = self.prior {
            preset = preset.with_prior(p);
        }
        for m in &mut preset.models {
            m.train.device = device;
            m.train.devices = if self.devices.len() > 1 { self.devices.clone() } else { Vec::new() };
        }
        Ok(preset)
    }
}

/// Where a finished run left its results.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// The run folder (canonical).
    pub run_dir: PathBuf,
    /// `report.md`.
    pub report: PathBuf,
    /// `metrics.json`.
    pub metrics: PathBuf,
}

/// The state the steps of one run share.
struct Run<'a> {
    cfg: &'a ExperimentConfig,
    preset: Preset,
    device: DeviceKind,
    run_dir: PathBuf,
    steps: Steps,
    started: Instant,
}

/// The loaded parts of the split, with their sample configurations and the data step's key.
struct Loaded {
    split: Split,
    data_key: String,
    train_cfg: SampleConfig,
    eval_cfg: SampleConfig,
    train: Part,
    val: Part,
    test: Part,
    sim_train: Option<Part>,
}

/// `(name, input key)` of finished steps, in order: a model's key or `calibrate-<model>`.
type StepKeys = Vec<(String, String)>;

/// Runs the experiment (every step not already up to date in `cfg.out`).
pub fn run(cfg: &ExperimentConfig) -> anyhow::Result<RunOutput> {
    let started = Instant::now();
    if !cfg.test_data.is_empty() && cfg.data.is_empty() {
        bail!("--test-data needs --data: the logs to train and validate on");
    }
    let preset = cfg.resolved_preset()?;
    let device = cfg.devices[0];
    let run_dir = &cfg.out;
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let run_dir = run_dir.canonicalize().with_context(|| format!("resolving {}", run_dir.display()))?;
    eprintln!("actorcast pipeline: preset {:?}, seed {}, run folder {}", cfg.preset, cfg.seed, run_dir.display());
    write_atomic(&run_dir.join("preset.json"), &serde_json::to_vec_pretty(&preset)?)?;
    let steps = Steps::new(&run_dir);
    let mut r = Run { cfg, preset, device, run_dir, steps, started };

    let data = r.data_step()?;
    let linear_key = r.linear_step(&data)?;
    let (trained, mut model_keys) = r.train_steps(&data)?;
    let folds = r.cross_fit_steps(&data, &model_keys)?;
    let calibrate_keys = r.calibrate_steps(&data, &trained, &model_keys, &folds)?;
    model_keys.extend(calibrate_keys);
    r.provenance_step(&data, &trained)?;
    r.report_step(&data, &linear_key, &model_keys, &trained)?;
    let out = RunOutput { report: r.run_dir.join("report.md"), metrics: r.run_dir.join("metrics.json"), run_dir: r.run_dir };
    eprintln!("report: {}", out.report.display());
    eprintln!("pipeline finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(out)
}

impl Run<'_> {
    /// Step 1: the data, then every part's samples.
    fn data_step(&mut self) -> anyhow::Result<Loaded> {
        #[derive(Serialize)]
        struct DataKey<'a> {
            sim: &'a actorcast_sim::SimConfig,
            seed: u64,
            data: Option<&'a [PathBuf]>,
            #[serde(skip_serializing_if = "<[PathBuf]>::is_empty")]
            test_data: &'a [PathBuf],
            format: Option<DataFormat>,
            #[serde(skip_serializing_if = "std::ops::Not::not")]
            pretrain: bool,
        }
        let (cfg, preset, run_dir) = (self.cfg, &self.preset, &self.run_dir);
        let pretrain = preset.models.iter().any(|m| m.train_on == TrainOn::Sim);
        let data_key = key_of(&DataKey {
            sim: &preset.sim,
            seed: cfg.seed,
            data: (!cfg.data.is_empty()).then_some(cfg.data.as_slice()),
            test_data: &cfg.test_data,
            format: cfg.format,
            pretrain,
        })?;
        self.steps.run(
            "data",
            &data_key,
            || data::split_ok(run_dir),
            || {
                let mut split = if cfg.data.is_empty() {
                    data::simulate(run_dir, &preset.sim, cfg.seed)?
                } else {
                    data::import(run_dir, &cfg.data, &cfg.test_data, cfg.format, cfg.seed)?
                };
                if pretrain {
                    split.pretrain = data::simulate_logs(run_dir, &preset.sim, cfg.seed, "data/sim")?;
                }
                data::save_split(run_dir, &split)
            },
        )?;
        let split = load_split(run_dir)?;
        let history = preset.models.iter().map(|m| m.model.sample_history()).max().unwrap_or(5);
        let horizon = preset.models.first().map(|m| m.model.horizon).unwrap_or(30);
        let train_cfg = SampleConfig { history, horizon, stride: preset.train_stride, ..SampleConfig::default() };
        let eval_cfg = SampleConfig { stride: preset.eval_stride, ..train_cfg.clone() };
        let t = Instant::now();
        let train = load_part(run_dir, &split.train, &train_cfg)?;
        let val = load_part(run_dir, &split.val, &eval_cfg)?;
        let test = load_part(run_dir, &split.test, &eval_cfg)?;
        let sim_train = if pretrain { Some(load_part(run_dir, &split.pretrain, &train_cfg)?) } else { None };
        if let Some(p) = &sim_train {
            eprintln!("[samples] pretraining {} (from {} simulated scenes)", p.samples.len(), p.scenes.len());
        }
        eprintln!(
            "[samples] train {} (from {} scenes), val {} ({}), test {} ({}) in {:.1} s",
            train.samples.len(),
            train.scenes.len(),
            val.samples.len(),
            val.scenes.len(),
            test.samples.len(),
            test.scenes.len(),
            t.elapsed().as_secs_f64()
        );
        if train.samples.is_empty() || test.samples.is_empty() {
            bail!(
                "no samples: the training split has {} and the test split {} (scenes too short or all actors static?)",
                train.samples.len(),
                test.samples.len()
            );
        }
        Ok(Loaded { split, data_key, train_cfg, eval_cfg, train, val, test, sim_train })
    }

    /// Step 2: the linear baseline, and the linear model on past positions when a network starts
    /// from one (`baselines/linear-past.json`, the most past positions any of them reads); returns
    /// the step's key.
    fn linear_step(&mut self, d: &Loaded) -> anyhow::Result<String> {
        let run_dir = &self.run_dir;
        let linear_path = run_dir.join("baselines/linear.json");
        let past_path = run_dir.join("baselines").join(LINEAR_PAST_FILE);
        let past_k = self.preset.models.iter().filter(|m| m.linear_prior).map(|m| m.model.state_history).max().unwrap_or(0);
        // Without a fit on past positions the key is the one runs had before there was one, so
        // their linear step stays up to date.
        let linear_key = if past_k == 0 {
            key_of(&("linear", &d.data_key, &d.train_cfg))?
        } else {
            key_of(&("linear", &d.data_key, &d.train_cfg, past_k))?
        };
        self.steps.run(
            "linear",
            &linear_key,
            || linear_path.is_file() && (past_k == 0 || past_path.is_file()),
            || {
                let lin = LinearBaseline::fit(d.train.samples.iter().map(|(_, s)| s), &LinearConfig::default())?;
                std::fs::create_dir_all(run_dir.join("baselines"))?;
                lin.save(&linear_path)?;
                if past_k > 0 {
                    let cfg = LinearConfig { history_steps: past_k, ..LinearConfig::default() };
                    LinearBaseline::fit(d.train.samples.iter().map(|(_, s)| s), &cfg)?.save(&past_path)?;
                }
                Ok(())
            },
        )?;
        Ok(linear_key)
    }

    /// The run's linear model on past positions (`baselines/linear-past.json`), if it has one.
    fn linear_past(&self) -> anyhow::Result<Option<LinearBaseline>> {
        provenance::load_linear_past(&self.run_dir.join("baselines"))
    }

    /// Step 3: every model of the preset, in order; returns the trained models and `(key, step key)`
    /// of each.
    fn train_steps(&mut self, d: &Loaded) -> anyhow::Result<(Vec<TrainedSpec>, StepKeys)> {
        let run_dir = &self.run_dir;
        let mut model_keys: StepKeys = Vec::new();
        let mut trained = Vec::new();
        let linear = LinearBaseline::load(&run_dir.join("baselines/linear.json"))?;
        let fits: Vec<LinearBaseline> = std::iter::once(linear).chain(self.linear_past()?).collect();
        let specs = training::with_fitted_priors(&self.preset.models, &fits, &d.train.samples)?;
        for spec in &specs {
            let parent_key = match &spec.init_from {
                Some(p) => Some(
                    model_keys
                        .iter()
                        .find(|(k, _)| k == p)
                        .map(|(_, v)| v.clone())
                        .with_context(|| format!("model {} starts from {p}, which the preset does not train first", spec.key))?,
                ),
                None => None,
            };
            let key = key_of(&("train", &d.data_key, &d.train_cfg, &d.eval_cfg, spec, &parent_key))?;
            let dir = run_dir.join("models").join(&spec.key);
            let report_path = dir.join("train_report.json");
            let on = match (spec.train_on, &d.sim_train) {
                (TrainOn::Sim, Some(p)) => p,
                (TrainOn::Sim, None) => bail!("model {} trains on simulated scenes, which this run has none of", spec.key),
                (TrainOn::Split, _) => &d.train,
            };
            let init = spec.init_from.as_ref().map(|p| run_dir.join("models").join(p).join("model"));
            let label = format!("train-{}", spec.key);
            self.steps.run(
                &label,
                &key,
                || training::is_trained(&dir),
                || training::train_resumable(spec, &label, init, &dir, &key, on, &d.val),
            )?;
            let report: TrainReport =
                serde_json::from_slice(&std::fs::read(&report_path)?).with_context(|| format!("parsing {}", report_path.display()))?;
            model_keys.push((spec.key.clone(), key));
            trained.push(TrainedSpec { spec: spec.clone(), report });
        }
        Ok((trained, model_keys))
    }

    /// Step 4, σ̂ recalibration (beyond the paper): a per-step map fitted on raw predictions of the
    /// validation split, and with [`CalibrationFit::CrossFit`] also on each fold model's predictions
    /// of its held-out training scenes; saved as the model's `calibration.json`, which `TrainedModel`
    /// applies whenever it predicts, with its [`CalibrationFitReport`] beside the model. Never fitted
    /// on test samples. Returns `(step, key)` of each calibration.
    fn calibrate_steps(
        &mut self,
        d: &Loaded,
        trained: &[TrainedSpec],
        model_keys: &[(String, String)],
        folds: &[crossfit::FoldModels],
    ) -> anyhow::Result<StepKeys> {
        let mut calibrate_keys = Vec::new();
        for (t, (_, train_key)) in trained.iter().zip(model_keys) {
            if t.spec.model.loss != actorcast_zoo::LossKind::Nll {
                continue;
            }
            let model_root = self.run_dir.join("models").join(&t.spec.key);
            let dir = model_root.join("model");
            if d.val.samples.is_empty() {
                eprintln!("[calibrate-{}] no validation samples: σ̂ stays raw", t.spec.key);
                continue;
            }
            // Fold 0 is the validation split, predicted by the model itself; then each fold model.
            let mut sources: Vec<(PathBuf, &Part)> = vec![(dir.clone(), &d.val)];
            let mut fold_keys: Vec<&str> = Vec::new();
            for f in folds {
                let Some((_, k)) = f.keys.iter().find(|(m, _)| *m == t.spec.key) else {
                    bail!("cross-fit fold {} has no model {}", f.fold.index, t.spec.key)
                };
                sources.push((crossfit::fold_root(&self.run_dir, f.fold.index).join(&t.spec.key).join("model"), &f.held_out));
                fold_keys.push(k);
            }
            let fit = if folds.is_empty() { CalibrationFit::Validation } else { CalibrationFit::CrossFit };
            let covariates = (actorcast_scene::COVARIATE_NAMES, crossfit::COVARIATE_MIN_NLL_GAIN, crossfit::COVARIATE_MAX_CE_LOSS);
            let key = key_of(&("calibrate", train_key, &d.eval_cfg, CALIBRATION_CANDIDATES, covariates, fit, &fold_keys))?;
            let (device, run_dir) = (self.device, &self.run_dir);
            let report_path = model_root.join(CALIBRATION_FIT_FILE);
            self.steps.run(
                &format!("calibrate-{}", t.spec.key),
                &key,
                || dir.join(actorcast_zoo::CALIBRATION_FILE).is_file() && report_path.is_file(),
                || {
                    let r = fit_calibration_pooled(&dir, device, &sources, fit, run_dir)?;
                    let (scenes, samples) = r.totals();
                    let held = r.held_out_calibration_error.map(|e| format!("; {e:.3} on held-out folds")).unwrap_or_default();
                    eprintln!(
                        "[calibrate-{}] {} map fitted on {samples} samples of {scenes} scenes ({}, {} fold(s)): calibration error {:.3} raw → {:.3} recalibrated on the fit data{held}",
                        t.spec.key,
                        crossfit::map_label(r.method, r.covariates),
                        fit.id(),
                        r.folds.len(),
                        r.raw_calibration_error,
                        r.recalibrated_calibration_error,
                    );
                    Ok(write_atomic(&report_path, &serde_json::to_vec_pretty(&r)?)?)
                },
            )?;
            calibrate_keys.push((format!("calibrate-{}", t.spec.key), key));
        }
        Ok(calibrate_keys)
    }

    /// Each model directory's provenance (`provenance.json`, `linear.json`: [`ModelProvenance`]), so
    /// that `cargo xtask evaluate` can score it on other data. Rewritten on every run (cheap), so a
    /// retrained or recalibrated model's directory always says what it saw.
    fn provenance_step(&self, d: &Loaded, trained: &[TrainedSpec]) -> anyhow::Result<()> {
        let linear = LinearBaseline::load(&self.run_dir.join("baselines/linear.json"))?;
        let past = self.linear_past()?;
        let mut parts = vec![(SeenAs::Train, &d.train), (SeenAs::Validation, &d.val)];
        if let Some(p) = &d.sim_train {
            parts.push((SeenAs::Pretrain, p));
        }
        let seen = provenance::seen_scenes(parts);
        let source = describe_source(&[&d.train, &d.val, &d.test], !self.cfg.data.is_empty());
        for t in trained {
            let root = self.run_dir.join("models").join(&t.spec.key);
            let p = ModelProvenance {
                version: PROVENANCE_VERSION,
                spec: t.spec.clone(),
                preset: self.preset.clone(),
                seed: self.cfg.seed,
                data: self.cfg.data.clone(),
                test_data: self.cfg.test_data.clone(),
                format: self.cfg.format,
                source: source.clone(),
                eval_samples: d.eval_cfg.clone(),
                seen: seen.clone(),
                test_scenes: d.test.scenes.iter().map(|s| s.id.clone()).collect(),
                train_report: t.report.clone(),
                calibration_fit: CalibrationFitReport::load(&root.join(CALIBRATION_FIT_FILE))?,
            };
            p.save(&root.join("model"), &linear, past.as_ref())?;
        }
        Ok(())
    }

    /// Step 5: evaluation and the report.
    fn report_step(
        &mut self,
        d: &Loaded,
        linear_key: &str,
        model_keys: &[(String, String)],
        trained: &[TrainedSpec],
    ) -> anyhow::Result<()> {
        let preset = &self.preset;
        let report_key = key_of(&(
            "report",
            REPORT_VERSION,
            &d.data_key,
            linear_key,
            model_keys,
            &d.eval_cfg,
            preset.mc_passes,
            preset.occlusion_stride,
            preset.bootstrap_resamples,
        ))?;
        let run_dir = &self.run_dir;
        let report_path = run_dir.join("report.md");
        let step_log = self.steps.log.clone();
        let (cfg, device, started) = (self.cfg, self.device, self.started);
        let past = self.linear_past()?;
        self.steps.run(
            "report",
            &report_key,
            || report_path.is_file() && run_dir.join("metrics.json").is_file(),
            || {
                let linear = LinearBaseline::load(&run_dir.join("baselines/linear.json"))?;
                // Lane-assoc follows the lane's shape for the distance the fitted linear model predicts;
                // the constant-speed variant is shown beside it.
                let mut methods = baseline_methods(&linear, past.as_ref())?;
                let mut models = Vec::new();
                for t in trained {
                    let m = TrainedModel::load_with(&run_dir.join("models").join(&t.spec.key).join("model"), device)?
                        .with_name(t.spec.method_name());
                    models.push(Arc::new(m));
                }
                for (t, m) in trained.iter().zip(&models) {
                    methods.push(model_method(&t.spec.key, m));
                }
                let Evaluated { preds, raw } = evaluate_with_raw(&methods, &models, &d.test)?;
                let ctx = report::Context {
                    run_dir,
                    heading: format!("# actorcast report: preset `{:?}`, seed {}", preset.name, cfg.seed),
                    trained_elsewhere: false,
                    preset,
                    seed: cfg.seed,
                    split: &d.split,
                    source: describe_source(&[&d.train, &d.val, &d.test], !cfg.data.is_empty()),
                    train: &d.train,
                    val: &d.val,
                    test: &d.test,
                    methods: &methods,
                    preds: &preds,
                    raw_preds: &raw,
                    models: &models,
                    best: best_model(trained),
                    trained,
                    steps: &step_log,
                    started,
                };
                report::write(&ctx)
            },
        )?;
        Ok(())
    }
}

/// `simulated`, or `real (12 womd, 1 av2)` counting the scenes' sources.
pub(crate) fn describe_source(parts: &[&Part], real: bool) -> String {
    if !real {
        return "simulated".into();
    }
    let mut counts: std::collections::BTreeMap<&str, usize> = std::collections::BTreeMap::new();
    for p in parts {
        for s in &p.scenes {
            *counts.entry(s.meta.source.as_str()).or_default() += 1;
        }
    }
    let list: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    format!("real ({})", list.join(", "))
}

/// The default run folder under a target folder: `<target>/actorcast/<preset>-seed<seed>`.
pub fn default_run_dir(target: &Path, preset: PresetName, seed: u64) -> PathBuf {
    target.join("actorcast").join(format!("{}-seed{seed}", preset.id()))
}

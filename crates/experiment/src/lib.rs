//! `cargo xtask pipeline`: the paper's §4 experiment end to end on our data.
//!
//! Steps (each a library call, each resumable through [`cache::Steps`], each skipped when its
//! inputs are unchanged):
//! 1. `data`: simulate scenes with `actorcast-sim` (or import `--data`), write them as MCAP logs,
//!    split 3:1:1 by scene; cut samples (static actors removed).
//! 2. `linear`: fit the linear baseline on the training split (UKF and lane-assoc need no fitting).
//! 3. `train-<model>`: train each model of the preset, rasters on the fly, with checkpoints (a
//!    killed run resumes from its last checkpoint).
//! 4. `report`: evaluate every method on the same test samples, write `metrics.json`, plots,
//!    case studies, the error heatmap, an MCAP log with predictions and `report.md`.

pub(crate) mod cache;
mod data;
mod presets;
mod report;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, LinearBaseline, LinearConfig, UkfBaseline, UkfBaselineConfig};
use actorcast_scene::{CalibrationMethod, SigmaCalibration};
use actorcast_scene::{Prediction, Predictor, Sample, SampleConfig};
use actorcast_zoo::{Dataset, DeviceKind, TrainReport, TrainedModel};
use anyhow::{Context, bail};
use serde::Serialize;

pub use cache::{Steps, key_of, write_atomic};
pub use data::{DataFormat, Part};
pub use presets::{ModelSpec, Preset, PresetName, TrainOn};

/// Bumped when the report's contents change, so old runs regenerate their report.
const REPORT_VERSION: u32 = 1;

/// Options of `cargo xtask pipeline`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Sizes and models: quick (default, ~15 min on 2 CPU cores), smoke (< 3 min), ablation (Table 1's
    /// twelve rows, reduced size) or paper (full size, for a GPU).
    #[arg(long, value_enum, default_value = "quick")]
    pub preset: PresetName,
    /// Where models train: cpu (burn flex), wgpu or cuda[:N] (needs the zoo's `wgpu` / `cuda` feature);
    /// a comma-separated list (`cuda:0,cuda:1`) trains data-parallel, batch size per device.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Seed of the simulated world, the split, initialisation and data order.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Run folder (default `target/actorcast/<preset>-seed<seed>`). Rerunning with the same folder
    /// resumes: finished steps are skipped, training continues from its last checkpoint.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Number of simulated scenes (overrides the preset).
    #[arg(long)]
    pub scenes: Option<usize>,
    /// Training iterations of the point models (fine-tuning stages get a third; overrides the preset).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Use real logs instead of the simulated world: one or more files or folders, formats mixed —
    /// WOMD `Scenario` TFRecords (`*.tfrecord*`, any number of scenarios per shard), Argoverse 2
    /// scenario folders (`scenario_*.parquet` + map JSON), actorcast MCAP logs (`*.mcap`); folders are
    /// searched four levels deep. The run also pretrains a model on the built-in world and fine-tunes
    /// it on the real training split (the sim-to-real rows of Table 1).
    #[arg(long, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Read every `--data` input as this format (default: told by each file's name).
    #[arg(long, value_enum)]
    pub format: Option<DataFormat>,
}

/// Default run folder: `<workspace>/target/actorcast/<preset>-seed<seed>`.
fn default_run_dir(a: &Args) -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("target"));
    let preset = format!("{:?}", a.preset).to_lowercase();
    target.join("actorcast").join(format!("{preset}-seed{}", a.seed))
}

/// Facts about one finished model for the report.
pub struct TrainedSpec {
    /// The preset entry.
    pub spec: ModelSpec,
    /// Its training report.
    pub report: TrainReport,
}

/// Runs the pipeline.
pub fn run(a: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let devices = DeviceKind::parse_list(&a.device).with_context(|| format!("--device {}", a.device))?;
    let device = devices[0];
    let mut preset = Preset::new(a.preset, a.seed);
    if let Some(n) = a.scenes {
        preset = preset.with_scenes(n);
    }
    if !a.data.is_empty() {
        preset = preset.for_real_data();
    }
    if let Some(n) = a.iterations {
        preset = preset.with_iterations(n);
    }
    for m in &mut preset.models {
        m.train.device = device;
        m.train.devices = if devices.len() > 1 { devices.clone() } else { Vec::new() };
    }
    let run_dir = a.out.clone().unwrap_or_else(|| default_run_dir(&a));
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let run_dir = run_dir.canonicalize().with_context(|| format!("resolving {}", run_dir.display()))?;
    eprintln!("actorcast pipeline: preset {:?}, seed {}, run folder {}", a.preset, a.seed, run_dir.display());
    write_atomic(&run_dir.join("preset.json"), &serde_json::to_vec_pretty(&preset)?)?;
    let mut steps = Steps::new(&run_dir);

    // 1. Data.
    #[derive(Serialize)]
    struct DataKey<'a> {
        sim: &'a actorcast_sim::SimConfig,
        seed: u64,
        data: Option<&'a [PathBuf]>,
        format: Option<DataFormat>,
        #[serde(skip_serializing_if = "std::ops::Not::not")]
        pretrain: bool,
    }
    let pretrain = preset.models.iter().any(|m| m.train_on == TrainOn::Sim);
    let data_key = key_of(&DataKey {
        sim: &preset.sim,
        seed: a.seed,
        data: (!a.data.is_empty()).then_some(a.data.as_slice()),
        format: a.format,
        pretrain,
    })?;
    steps.run(
        "data",
        &data_key,
        || data::split_ok(&run_dir),
        || {
            let mut split = if a.data.is_empty() {
                data::simulate(&run_dir, &preset.sim, a.seed)?
            } else {
                data::import(&run_dir, &a.data, a.format, a.seed)?
            };
            if pretrain {
                split.pretrain = data::simulate_logs(&run_dir, &preset.sim, a.seed, "data/sim")?;
            }
            data::save_split(&run_dir, &split)
        },
    )?;
    let split = data::load_split(&run_dir)?;
    let history = preset.models.iter().map(|m| m.model.raster.history).max().unwrap_or(5);
    let horizon = preset.models.first().map(|m| m.model.horizon).unwrap_or(30);
    let train_cfg = SampleConfig { history, horizon, stride: preset.train_stride, ..SampleConfig::default() };
    let eval_cfg = SampleConfig { stride: preset.eval_stride, ..train_cfg.clone() };
    let t = Instant::now();
    let train = data::load_part(&run_dir, &split.train, &train_cfg)?;
    let val = data::load_part(&run_dir, &split.val, &eval_cfg)?;
    let test = data::load_part(&run_dir, &split.test, &eval_cfg)?;
    let sim_train = if pretrain { Some(data::load_part(&run_dir, &split.pretrain, &train_cfg)?) } else { None };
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

    // 2. Linear baseline.
    let linear_path = run_dir.join("baselines/linear.json");
    let linear_key = key_of(&("linear", &data_key, &train_cfg))?;
    steps.run(
        "linear",
        &linear_key,
        || linear_path.is_file(),
        || {
            let lin = LinearBaseline::fit(train.samples.iter().map(|(_, s)| s), &LinearConfig::default())?;
            std::fs::create_dir_all(run_dir.join("baselines"))?;
            lin.save(&linear_path)?;
            Ok(())
        },
    )?;

    // 3. Models.
    let mut model_keys: Vec<(String, String)> = Vec::new();
    let mut trained = Vec::new();
    for spec in &preset.models {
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
        let key = key_of(&("train", &data_key, &train_cfg, &eval_cfg, spec, &parent_key))?;
        let dir = run_dir.join("models").join(&spec.key);
        let report_path = dir.join("train_report.json");
        steps.run(
            &format!("train-{}", spec.key),
            &key,
            || report_path.is_file() && dir.join("model").join(actorcast_zoo::CONFIG_FILE).is_file(),
            || {
                // Checkpoints of an interrupted run with the same inputs are resumed; those of a run
                // with other inputs (a changed preset or data) are stale and removed.
                let key_file = dir.join("inputs.key");
                if std::fs::read_to_string(&key_file).ok().as_deref() != Some(key.as_str()) {
                    let ckpts = dir.join("checkpoints");
                    if ckpts.exists() {
                        std::fs::remove_dir_all(&ckpts).with_context(|| format!("removing stale {}", ckpts.display()))?;
                    }
                    write_atomic(&key_file, key.as_bytes())?;
                }
                let on = match (spec.train_on, &sim_train) {
                    (TrainOn::Sim, Some(p)) => p,
                    (TrainOn::Sim, None) => bail!("model {} trains on simulated scenes, which this run has none of", spec.key),
                    (TrainOn::Split, _) => &train,
                };
                train_model(spec, &run_dir, &dir, on, &val)
            },
        )?;
        let report: TrainReport =
            serde_json::from_slice(&std::fs::read(&report_path)?).with_context(|| format!("parsing {}", report_path.display()))?;
        model_keys.push((spec.key.clone(), key));
        trained.push(TrainedSpec { spec: spec.clone(), report });
    }

    // 3b. σ̂ recalibration (beyond the paper): a per-step map fitted on the validation split's raw
    // predictions, saved as the model's `calibration.json`, which `TrainedModel` applies whenever it
    // predicts. Never fitted on test samples.
    let mut calibrate_keys = Vec::new();
    for (t, (_, train_key)) in trained.iter().zip(&model_keys) {
        if t.spec.model.loss != actorcast_zoo::LossKind::Nll {
            continue;
        }
        let dir = run_dir.join("models").join(&t.spec.key).join("model");
        let key = key_of(&("calibrate", train_key, &eval_cfg, CalibrationMethod::default()))?;
        if val.samples.is_empty() {
            eprintln!("[calibrate-{}] no validation samples: σ̂ stays raw", t.spec.key);
            continue;
        }
        steps.run(
            &format!("calibrate-{}", t.spec.key),
            &key,
            || dir.join(actorcast_zoo::CALIBRATION_FILE).is_file(),
            || {
                let (raw, recalibrated) = fit_calibration(&dir, device, &val)?;
                eprintln!(
                    "[calibrate-{}] fitted on {} validation samples: calibration error {:.3} raw → {:.3} recalibrated (on the fit data)",
                    t.spec.key,
                    val.samples.len(),
                    raw,
                    recalibrated
                );
                Ok(())
            },
        )?;
        calibrate_keys.push((format!("calibrate-{}", t.spec.key), key));
    }
    model_keys.extend(calibrate_keys);

    // 4. Evaluation and report.
    let report_key = key_of(&(
        "report",
        REPORT_VERSION,
        &data_key,
        &linear_key,
        &model_keys,
        &eval_cfg,
        preset.mc_passes,
        preset.occlusion_stride,
        preset.bootstrap_resamples,
    ))?;
    let report_path = run_dir.join("report.md");
    let step_log = steps.log.clone();
    steps.run(
        "report",
        &report_key,
        || report_path.is_file() && run_dir.join("metrics.json").is_file(),
        || {
            let linear = LinearBaseline::load(&linear_path)?;
            // Lane-assoc follows the lane's shape for the distance the fitted linear model predicts;
            // the constant-speed variant is shown beside it.
            let mut methods: Vec<Box<dyn Predictor>> = vec![
                Box::new(UkfBaseline::new(UkfBaselineConfig::default())),
                Box::new(linear.clone()),
                Box::new(LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned)?.with_progress(linear.clone())),
                Box::new(LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::Oracle)?.with_progress(linear)),
                Box::new(LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned)?.with_label("Lane-assoc (constant speed)")),
            ];
            let mut models = Vec::new();
            for t in &trained {
                let m = TrainedModel::load_with(&run_dir.join("models").join(&t.spec.key).join("model"), device)?
                    .with_name(t.spec.method_name());
                models.push(Arc::new(m));
            }
            for m in &models {
                methods.push(Box::new(Arc::clone(m)));
            }
            let preds = evaluate_all(&methods, &test)?;
            let ctx = report::Context {
                run_dir: &run_dir,
                preset: &preset,
                seed: a.seed,
                split: &split,
                source: describe_source(&[&train, &val, &test], !a.data.is_empty()),
                train: &train,
                val: &val,
                test: &test,
                methods: &methods,
                preds: &preds,
                models: &models,
                best: best_model(&trained),
                trained: &trained,
                steps: &step_log,
                started,
            };
            report::write(&ctx)
        },
    )?;
    eprintln!("report: {}", report_path.display());
    eprintln!("pipeline finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// `simulated`, or `real (12 womd, 1 av2)` counting the scenes' sources.
fn describe_source(parts: &[&Part], real: bool) -> String {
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

/// The model a run is judged by (the report's ordering line and case studies): among the models
/// that predict σ (Eq. 5, the paper's best configuration; along/cross-track σ models, beyond the
/// paper, are compared in their own report section instead), the one with the lowest displacement on
/// the *validation* split (never the test split); the last model when none validated.
pub fn best_model(trained: &[TrainedSpec]) -> usize {
    let val = |t: &TrainedSpec| t.report.best_val.as_ref().map(|v| v.displacement_m).filter(|d| d.is_finite());
    trained
        .iter()
        .enumerate()
        .filter(|(_, t)| t.spec.model.loss == actorcast_zoo::LossKind::Nll && !t.spec.model.along_cross())
        .filter_map(|(i, t)| val(t).map(|d| (i, d)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
        .unwrap_or(trained.len().saturating_sub(1))
}

/// Fits a model's σ̂ calibration on `val` (its raw predictions) and saves it into the model
/// directory; returns the mean calibration error over the horizon before and after, on `val`.
fn fit_calibration(dir: &Path, device: DeviceKind, val: &Part) -> anyhow::Result<(f64, f64)> {
    let model = TrainedModel::load_with(dir, device)?;
    let pb = data::bar(val.samples.len() as u64, "calibrate");
    let mut preds = Vec::with_capacity(val.samples.len());
    for si in 0..val.scenes.len() {
        let samples = scene_samples(val, si);
        if samples.is_empty() {
            continue;
        }
        let p = model.predict_raw(&val.scenes[si], &samples).with_context(|| format!("predicting scene {}", val.scenes[si].id))?;
        pb.inc(samples.len() as u64);
        preds.extend(samples.into_iter().zip(p));
    }
    pb.finish_and_clear();
    let cal = SigmaCalibration::fit(preds.iter().map(|(s, p)| (s, p)), CalibrationMethod::default())
        .with_context(|| format!("fitting the σ̂ calibration of {}", dir.display()))?;
    let mean_ce = |ps: &[(Sample, Prediction)]| -> anyhow::Result<f64> {
        let steps = actorcast_scene::step_errors(ps.iter().map(|(s, p)| (s, p)))?;
        Ok(steps.iter().map(|e| actorcast_scene::calibration_error(e)).sum::<f64>() / steps.len().max(1) as f64)
    };
    let before = mean_ce(&preds)?;
    let mut after = preds.clone();
    for (_, p) in &mut after {
        cal.apply(p)?;
    }
    let after_ce = mean_ce(&after)?;
    actorcast_zoo::save_calibration(dir, &cal)?;
    Ok((before, after_ce))
}

/// Predictions of every method for every test scene: `[method][scene]`, aligned with that scene's samples.
pub type AllPredictions = Vec<Vec<Vec<Prediction>>>;

/// The test samples of scene `si`.
pub fn scene_samples(part: &Part, si: usize) -> Vec<actorcast_scene::Sample> {
    part.samples.iter().filter(|(i, _)| *i == si).map(|(_, s)| s.clone()).collect()
}

fn evaluate_all(methods: &[Box<dyn Predictor>], test: &Part) -> anyhow::Result<AllPredictions> {
    let by_scene: Vec<Vec<actorcast_scene::Sample>> = (0..test.scenes.len()).map(|si| scene_samples(test, si)).collect();
    let mut out = Vec::with_capacity(methods.len());
    for m in methods {
        let pb = data::bar(test.samples.len() as u64, "evaluate");
        pb.set_message(m.name().to_string());
        let t = Instant::now();
        let mut per_scene = Vec::with_capacity(by_scene.len());
        for (si, samples) in by_scene.iter().enumerate() {
            let p = if samples.is_empty() {
                Vec::new()
            } else {
                m.predict_samples(&test.scenes[si], samples).with_context(|| format!("{} on scene {}", m.name(), test.scenes[si].id))?
            };
            if p.len() != samples.len() {
                bail!("{} returned {} predictions for {} samples", m.name(), p.len(), samples.len());
            }
            pb.inc(samples.len() as u64);
            per_scene.push(p);
        }
        pb.finish_and_clear();
        eprintln!("[evaluate] {}: {} samples in {:.1} s", m.name(), test.samples.len(), t.elapsed().as_secs_f64());
        out.push(per_scene);
    }
    Ok(out)
}

fn train_model(spec: &ModelSpec, run_dir: &Path, dir: &Path, train: &Part, val: &Part) -> anyhow::Result<()> {
    let mut cfg = spec.train.clone();
    cfg.init_from = spec.init_from.as_ref().map(|p| run_dir.join("models").join(p).join("model"));
    let train_set = Dataset::new("train", train.scenes.clone(), train.samples.clone(), &spec.model)?;
    let val_set = Dataset::new("val", val.scenes.clone(), val.samples.clone(), &spec.model)?;
    let val_opt = (!val.samples.is_empty()).then_some(&val_set);
    let pb = data::bar(cfg.iterations, "train");
    pb.set_message(spec.key.clone());
    let mut last_val = String::new();
    let mut progress = |p: &actorcast_zoo::TrainProgress| {
        if let Some(v) = &p.val {
            last_val = format!(", val ADE {:.2} m", v.displacement_m);
            if pb.is_hidden() {
                eprintln!(
                    "[train-{}] iteration {}/{}: loss {:.3}, {:.0} samples/s, validation loss {:.3}, ADE {:.3} m",
                    spec.key, p.iteration, p.total, p.loss, p.samples_per_sec, v.loss, v.displacement_m
                );
            }
        }
        pb.set_position(p.iteration);
        pb.set_message(format!("{} loss {:.3}, {:.0} samples/s{last_val}", spec.key, p.loss, p.samples_per_sec));
        ControlFlow::Continue(())
    };
    let report = actorcast_zoo::train(&spec.model, &cfg, &train_set, val_opt, dir, &mut progress)?;
    pb.finish_and_clear();
    if let Some(from) = report.resumed_from {
        eprintln!("[train-{}] resumed from iteration {from}", spec.key);
    }
    eprintln!(
        "[train-{}] {} iterations, {:.0} samples/s, final loss {:.3}",
        spec.key, report.iterations, report.samples_per_sec, report.final_train_loss
    );
    write_atomic(&dir.join("train_report.json"), &serde_json::to_vec_pretty(&report)?)?;
    Ok(())
}

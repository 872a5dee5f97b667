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

mod cache;
mod data;
mod presets;
mod report;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, LinearBaseline, LinearConfig, UkfBaseline, UkfBaselineConfig};
use actorcast_scene::{Prediction, Predictor, SampleConfig};
use actorcast_zoo::{Dataset, DeviceKind, TrainReport, TrainedModel};
use anyhow::{Context, bail};
use serde::Serialize;

pub use cache::{Steps, key_of, write_atomic};
pub use data::{DataFormat, Part};
pub use presets::{ModelSpec, Preset, PresetName};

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
    /// Use real logs instead of the simulated world: a file or folder of `--format` inputs.
    #[arg(long, requires = "format")]
    pub data: Option<PathBuf>,
    /// Format of `--data`.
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
        data: Option<&'a Path>,
        format: Option<DataFormat>,
    }
    let data_key = key_of(&DataKey { sim: &preset.sim, seed: a.seed, data: a.data.as_deref(), format: a.format })?;
    steps.run(
        "data",
        &data_key,
        || data::split_ok(&run_dir),
        || {
            let split = match (&a.data, a.format) {
                (Some(input), Some(format)) => data::import(&run_dir, input, format, a.seed)?,
                _ => data::simulate(&run_dir, &preset.sim, a.seed)?,
            };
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
                train_model(spec, &run_dir, &dir, &train, &val)
            },
        )?;
        let report: TrainReport =
            serde_json::from_slice(&std::fs::read(&report_path)?).with_context(|| format!("parsing {}", report_path.display()))?;
        model_keys.push((spec.key.clone(), key));
        trained.push(TrainedSpec { spec: spec.clone(), report });
    }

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
                methods.push(Box::new(SharedModel(m.clone())));
            }
            let preds = evaluate_all(&methods, &test)?;
            let ctx = report::Context {
                run_dir: &run_dir,
                preset: &preset,
                seed: a.seed,
                split: &split,
                train: &train,
                val: &val,
                test: &test,
                methods: &methods,
                preds: &preds,
                models: &models,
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

/// A loaded model shared between the method list and the case studies.
struct SharedModel(Arc<TrainedModel>);

impl Predictor for SharedModel {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn predict(
        &self,
        scene: &actorcast_scene::Scene,
        samples: &[actorcast_scene::Sample],
    ) -> Result<Vec<Prediction>, actorcast_scene::PredictError> {
        self.0.predict(scene, samples)
    }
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
                m.predict(&test.scenes[si], samples).with_context(|| format!("{} on scene {}", m.name(), test.scenes[si].id))?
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

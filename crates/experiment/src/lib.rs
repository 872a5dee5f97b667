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

mod config;
mod crossfit;
mod data;
mod eval;
mod evaluate;
mod presets;
mod progress;
mod provenance;
mod report;
mod run;
mod split;
mod steps;
mod training;

use std::path::{Path, PathBuf};
use std::time::Instant;

use actorcast_scene::write_atomic;
use anyhow::{Context, bail};

use crate::run::Run;

pub use config::ExperimentConfig;
pub use crossfit::{
    CALIBRATION_CANDIDATES, CALIBRATION_FIT_FILE, CALIBRATION_MAX_SAMPLES, COVARIATE_MAX_CE_LOSS, COVARIATE_MIN_NLL_GAIN,
    CalibrationFitReport, CalibrationFloor, CandidateFit, CrossFitFold, FoldFit, calibration_floor, cross_fit_folds,
    fit_calibration_pooled,
};
pub use data::{
    DataFormat, ImportSummary, LogStore, Part, SceneInfo, SimStore, SourceSummary, Split, import_logs, load_scenes, load_split, write_log,
};
pub use eval::{
    AllPredictions, Method, MethodId, Predictions, ScenePredictions, baseline_methods, evaluate_all, evaluate_with_raw, model_method,
};
pub use evaluate::{EvaluateConfig, evaluate};
pub use presets::{CROSS_FIT_FOLDS, CalibrationFit, DEFAULT_RESIDENT_SCENES, ModelSpec, Preset, PresetName, Prior, TrainOn};
pub use progress::progress_bar;
pub use provenance::{LINEAR_FILE, LINEAR_PAST_FILE, ModelProvenance, PROVENANCE_FILE, PROVENANCE_VERSION, SeenAs};
pub use report::{PAPER_TABLE, PaperRow, paper_row};
pub use run::RunOutput;
pub use split::{SceneSplit, scene_draw, split_by_scene, split_train_val};
pub use steps::{Stamp, Steps, key_of};
pub use training::{
    RESIDUAL_SCALE_FILE, RESIDUAL_SCALES, ResidualScaleChoice, TrainedSpec, best_model, choose_residual_scale, fit_calibration,
};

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
    let train_seed = cfg.train_seed.map(|s| format!(", training seed {s}")).unwrap_or_default();
    eprintln!("actorcast pipeline: preset {:?}, seed {}{train_seed}, run folder {}", cfg.preset, cfg.seed, run_dir.display());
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

/// The default run folder under a target folder: `<target>/actorcast/<preset>-seed<seed>`.
pub fn default_run_dir(target: &Path, preset: PresetName, seed: u64) -> PathBuf {
    target.join("actorcast").join(format!("{}-seed{seed}", preset.id()))
}

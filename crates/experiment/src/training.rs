//! Steps 3 and 4: training one preset model (with its progress) and fitting its σ̂ recalibration,
//! and the choice of the model a run is judged by.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use actorcast_scene::write_atomic;
use actorcast_zoo::{DeviceKind, StreamConfig, TrainReport};
use anyhow::Context;

use crate::data::Part;
use crate::presets::{CalibrationFit, ModelSpec};
use crate::progress::progress_bar;

/// Facts about one finished model for the report.
pub struct TrainedSpec {
    /// The preset entry.
    pub spec: ModelSpec,
    /// Its training report.
    pub report: TrainReport,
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
/// directory; returns the mean calibration error over the horizon before and after, on `val`
/// ([`crate::fit_calibration_pooled`] fits on several folds and reports more).
pub fn fit_calibration(dir: &Path, device: DeviceKind, val: &Part) -> anyhow::Result<(f64, f64)> {
    let r =
        crate::fit_calibration_pooled(dir, device, &[(dir.to_path_buf(), val)], CalibrationFit::Validation, dir.parent().unwrap_or(dir))?;
    Ok((r.raw_calibration_error, r.recalibrated_calibration_error))
}

/// `specs` as they train: with [`ModelSpec::linear_prior`], a network's `linear_prior` holds the
/// coefficients of the linear model fitted on the scenes it trains on (`train`), on the same state
/// input (its `state_history` past positions). `fitted` are fits already made on `train` (the
/// run's linear baseline on the 3-D state, §4 Baselines 2, and its fit on past positions), used as
/// they are for the models that read their input; any other history is fitted here, once.
pub(crate) fn with_fitted_priors(
    specs: &[ModelSpec],
    fitted: &[actorcast_baselines::LinearBaseline],
    train: &Part,
) -> anyhow::Result<Vec<ModelSpec>> {
    let mut fits: std::collections::BTreeMap<usize, actorcast_baselines::LinearBaseline> =
        fitted.iter().map(|f| (f.history_steps, f.clone())).collect();
    let mut out = Vec::with_capacity(specs.len());
    for spec in specs {
        let mut s = spec.clone();
        if s.linear_prior {
            let k = s.model.state_history;
            if let std::collections::btree_map::Entry::Vacant(slot) = fits.entry(k) {
                let cfg = actorcast_baselines::LinearConfig { history_steps: k, ..Default::default() };
                let fit =
                    train.fit_linear(&cfg).with_context(|| format!("fitting the linear prior of model {} on {k} past positions", s.key))?;
                slot.insert(fit);
            }
            s.model.kinematic_prior = false;
            s.model.linear_prior = fits.get(&k).map(|f| f.coefficients());
        }
        out.push(s);
    }
    Ok(out)
}

/// Whether `dir` holds a finished training run (its report and its model).
pub(crate) fn is_trained(dir: &Path) -> bool {
    dir.join("train_report.json").is_file() && dir.join("model").join(actorcast_zoo::CONFIG_FILE).is_file()
}

/// Trains `spec` into `dir` (see [`train_model`]), resuming the checkpoints of an interrupted run
/// with the same inputs `key`; those of a run with other inputs (a changed preset or data) are stale
/// and removed first.
pub(crate) fn train_resumable(
    spec: &ModelSpec,
    label: &str,
    init: Option<PathBuf>,
    dir: &Path,
    key: &str,
    train: TrainData<'_>,
    val: &Part,
) -> anyhow::Result<()> {
    let key_file = dir.join("inputs.key");
    if std::fs::read_to_string(&key_file).ok().as_deref() != Some(key) {
        let ckpts = dir.join("checkpoints");
        if ckpts.exists() {
            std::fs::remove_dir_all(&ckpts).with_context(|| format!("removing stale {}", ckpts.display()))?;
        }
        write_atomic(&key_file, key.as_bytes())?;
    }
    train_model(spec, label, init, dir, train, val)
}

/// What a model trains on: a split part, or simulated scenes streamed from their logs.
#[derive(Clone, Copy)]
pub(crate) enum TrainData<'a> {
    /// The scenes and samples of a split part ([`Part::batch_source`]: in memory, or streamed with
    /// these settings when the part streams).
    Split(&'a Part, StreamConfig),
    /// Scenes read on demand (the simulated pretraining scenes).
    Streamed(&'a actorcast_zoo::StreamedDataset),
}

impl<'a> TrainData<'a> {
    /// `spec`'s training split `part`, streamed (when it streams) through `open_scenes` open scenes
    /// with at most as many samples a scene an epoch as cover every scene within the model's budget
    /// ([`StreamConfig::covering`]).
    pub(crate) fn split(spec: &ModelSpec, part: &'a Part, open_scenes: usize) -> Self {
        TrainData::Split(
            part,
            StreamConfig::covering(open_scenes, spec.train.iterations * spec.train.global_batch() as u64, part.scene_count()),
        )
    }

    /// The streaming settings that order its samples, when it streams (they are part of a trained
    /// model's inputs); `None` for a part held in memory.
    pub(crate) fn stream_config(&self) -> Option<StreamConfig> {
        match self {
            TrainData::Split(p, cfg) => (!p.is_resident()).then_some(*cfg),
            TrainData::Streamed(s) => Some(s.config()),
        }
    }
}

/// How a validation part streams (read in order, so only its open window matters).
fn val_stream(open_scenes: usize) -> StreamConfig {
    StreamConfig { open_scenes, samples_per_scene: None }
}

/// Trains `spec` into `dir` on `train`, validated on `val`, starting from the model folder `init`
/// (the model `spec.init_from` names); writes `train_report.json`. `label` names the step in messages.
fn train_model(spec: &ModelSpec, label: &str, init: Option<PathBuf>, dir: &Path, train: TrainData<'_>, val: &Part) -> anyhow::Result<()> {
    let mut cfg = spec.train.clone();
    cfg.init_from = init;
    let (train_set, open): (Box<dyn actorcast_zoo::BatchSource>, usize) = match train {
        TrainData::Split(p, stream) => (p.batch_source("train", &spec.model, stream)?, stream.open_scenes),
        TrainData::Streamed(s) => (Box::new(s.for_model(&spec.model)?), s.config().open_scenes),
    };
    let val_set = val.batch_source("val", &spec.model, val_stream(open))?;
    let val_opt = (!val.is_empty()).then_some(&*val_set);
    let pb = progress_bar(cfg.iterations, "train");
    pb.set_message(spec.key.clone());
    let mut last_val = String::new();
    let mut progress = |p: &actorcast_zoo::TrainProgress| {
        if let Some(v) = &p.val {
            last_val = format!(", val ADE {:.2} m", v.displacement_m);
            if pb.is_hidden() {
                eprintln!(
                    "[{label}] iteration {}/{}: loss {:.3}, {:.0} samples/s, validation loss {:.3}, ADE {:.3} m",
                    p.iteration, p.total, p.loss, p.samples_per_sec, v.loss, v.displacement_m
                );
            }
        }
        pb.set_position(p.iteration);
        pb.set_message(format!("{} loss {:.3}, {:.0} samples/s{last_val}", spec.key, p.loss, p.samples_per_sec));
        ControlFlow::Continue(())
    };
    let report = actorcast_zoo::train_source(&spec.model, &cfg, &*train_set, val_opt, dir, &mut progress)?;
    pb.finish_and_clear();
    if let Some(from) = report.resumed_from {
        eprintln!("[{label}] resumed from iteration {from}");
    }
    let stopped = match (cfg.early_stop_note(&report), &report.best_val) {
        (Some(note), Some(b)) => format!(" ({note}; the saved model is iteration {}'s)", b.iteration),
        _ => String::new(),
    };
    eprintln!(
        "[{label}] {} iterations{stopped}, {:.0} samples/s, final loss {:.3}",
        report.iterations, report.samples_per_sec, report.final_train_loss
    );
    if let Some(choice) = choose_residual_scale(&dir.join("model"), val)? {
        eprintln!(
            "[{label}] residual to the prior × {:.1} (validation ADE {:.3} m; {:.3} m as trained, {:.3} m the prior alone)",
            choice.chosen,
            choice.ade[choice.index()],
            choice.ade[RESIDUAL_SCALES.len() - 1],
            choice.ade[0]
        );
        write_atomic(&dir.join(RESIDUAL_SCALE_FILE), &serde_json::to_vec_pretty(&choice)?)?;
    }
    write_atomic(&dir.join("train_report.json"), &serde_json::to_vec_pretty(&report)?)?;
    Ok(())
}

/// The factors [`choose_residual_scale`] tries, ascending (0: the prior alone; 1: as trained).
pub const RESIDUAL_SCALES: [f64; 11] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// File beside `train_report.json` with the residual scale a model was given.
pub const RESIDUAL_SCALE_FILE: &str = "residual_scale.json";

/// How a model's residual scale was chosen (`residual_scale.json`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ResidualScaleChoice {
    /// The factors tried ([`RESIDUAL_SCALES`]).
    pub scales: Vec<f64>,
    /// Validation ADE (m) with each.
    pub ade: Vec<f64>,
    /// The factor chosen (written into the model's `model.json`).
    pub chosen: f64,
    /// Validation samples it was chosen on.
    pub samples: usize,
}

impl ResidualScaleChoice {
    fn index(&self) -> usize {
        self.scales.iter().position(|&s| s == self.chosen).unwrap_or(self.scales.len() - 1)
    }
}

/// Shrinkage toward the prior, chosen on the validation split (beyond the paper): for a model that
/// predicts a residual to a prior ([`actorcast_zoo::ModelConfig::has_prior`]), the factor α of
/// [`RESIDUAL_SCALES`] with the lowest validation ADE of prior + α · residual (ties keep the larger α),
/// written into the model directory's `model.json` ([`actorcast_zoo::ModelConfig::residual_scale`]).
/// A model without a prior, or no validation samples: `None`, the model unchanged.
pub fn choose_residual_scale(model_dir: &Path, val: &Part) -> anyhow::Result<Option<ResidualScaleChoice>> {
    let cfg_path = model_dir.join(actorcast_zoo::CONFIG_FILE);
    let mut cfg = actorcast_zoo::ModelConfig::load(&cfg_path)?;
    if !cfg.has_prior() || val.is_empty() {
        return Ok(None);
    }
    let model = actorcast_zoo::TrainedModel::load(model_dir)?;
    let mut sums = vec![0.0; RESIDUAL_SCALES.len()];
    let mut n = 0usize;
    val.for_each_scene(|_, scene, samples| {
        if samples.is_empty() {
            return Ok(());
        }
        let preds = model.predict_raw(scene, samples).with_context(|| format!("predicting validation scene {}", scene.id))?;
        for (s, p) in samples.iter().zip(&preds) {
            let state = cfg.state_features(&s.input)?;
            let prior = cfg.prior_points(&state).context("a model with a prior has prior points")?;
            for ((q, b), truth) in p.points.iter().zip(&prior).zip(&s.future) {
                let r = *q - *b;
                for (k, a) in RESIDUAL_SCALES.iter().enumerate() {
                    sums[k] += (*b + *a * r - *truth).length();
                }
                n += 1;
            }
        }
        Ok(())
    })?;
    if n == 0 {
        return Ok(None);
    }
    let ade: Vec<f64> = sums.iter().map(|s| s / n as f64).collect();
    let mut best = RESIDUAL_SCALES.len() - 1;
    for k in (0..RESIDUAL_SCALES.len()).rev() {
        if ade[k] < ade[best] {
            best = k;
        }
    }
    let chosen = RESIDUAL_SCALES[best] * cfg.residual_scale;
    if chosen != cfg.residual_scale {
        cfg.residual_scale = chosen;
        cfg.validate()?;
        write_atomic(&cfg_path, &serde_json::to_vec_pretty(&cfg)?)?;
    }
    Ok(Some(ResidualScaleChoice { scales: RESIDUAL_SCALES.to_vec(), ade, chosen, samples: val.len() }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use actorcast_baselines::LinearConfig;
    use actorcast_scene::{Predictor, SampleConfig};
    use actorcast_zoo::{Backbone, Decoder, LossKind, ModelConfig};

    /// A part of `scenes` simulated scenes (seed 9), samples of horizon `h`.
    fn part(scenes: usize, h: usize) -> Part {
        let sims = actorcast_sim::World::generate(&actorcast_sim::SimConfig { scenes, seconds: 8.0, ..Default::default() }, 9).unwrap();
        let scenes = sims.into_iter().map(|s| std::sync::Arc::new(s.scene)).collect();
        Part::from_scenes(scenes, &SampleConfig { horizon: h, stride: 5, ..SampleConfig::default() }).unwrap()
    }

    #[test]
    fn the_residual_scale_is_the_validation_best_and_zero_is_the_linear_model_itself() {
        let h = 6;
        let val = part(2, h);
        assert!(!val.is_empty());
        let lin = val.fit_linear(&LinearConfig::default()).unwrap();
        let cfg = ModelConfig {
            backbone: Backbone::MobilenetV2,
            width: 0.25,
            head_size: 16,
            horizon: h,
            decoder: Decoder::Fc,
            loss: LossKind::Mse,
            linear_prior: Some(lin.coefficients()),
            raster: actorcast_raster::RasterConfig::with_size_same_view(32),
            ..ModelConfig::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let model_dir = dir.path().join("model");
        let device = actorcast_zoo::DeviceKind::Cpu.device().unwrap();
        device.seed(1);
        actorcast_zoo::save_model_dir(&cfg.init(&device), &model_dir).unwrap();

        let choice = choose_residual_scale(&model_dir, &val).unwrap().unwrap();
        assert_eq!((choice.scales.len(), choice.ade.len(), choice.samples), (11, 11, val.len()));
        // α = 0 is the prior alone: the linear model's own ADE on these samples.
        let mut sum = 0.0;
        let mut n = 0;
        val.for_each_scene(|_, scene, samples| {
            for (s, p) in samples.iter().zip(lin.predict_samples(scene, samples).unwrap()) {
                for (q, t) in p.points.iter().zip(&s.future) {
                    sum += (*q - *t).length();
                    n += 1;
                }
            }
            Ok(())
        })
        .unwrap();
        assert!((choice.ade[0] - sum / n as f64).abs() < 1e-4, "{} vs {}", choice.ade[0], sum / n as f64);
        let best = choice.ade.iter().cloned().fold(f64::INFINITY, f64::min);
        assert_eq!(choice.ade[choice.index()], best, "{choice:?}");
        // The chosen factor is the model's from now on, and a second choice keeps it.
        let saved = ModelConfig::load(&model_dir.join(actorcast_zoo::CONFIG_FILE)).unwrap();
        assert_eq!(saved.residual_scale, choice.chosen);
        let again = choose_residual_scale(&model_dir, &val).unwrap().unwrap();
        assert!((again.chosen - choice.chosen).abs() < 1e-12 && (again.ade[10] - best).abs() < 1e-4, "{again:?}");

        // No prior, or no validation samples: nothing to choose.
        let plain = dir.path().join("plain");
        actorcast_zoo::save_model_dir(&ModelConfig { linear_prior: None, ..cfg }.init(&device), &plain).unwrap();
        assert!(choose_residual_scale(&plain, &val).unwrap().is_none());
        assert!(choose_residual_scale(&model_dir, &Part::empty()).unwrap().is_none());
    }
}

//! Steps 3 and 4: training one preset model (with its progress) and fitting its σ̂ recalibration,
//! and the choice of the model a run is judged by.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use actorcast_zoo::{Dataset, DeviceKind, TrainReport};
use anyhow::Context;

use crate::data::{Part, bar};
use crate::presets::{CalibrationFit, ModelSpec};
use crate::steps::write_atomic;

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

/// `spec` as it trains: with [`ModelSpec::linear_prior`], its network's `linear_prior` holds the
/// coefficients of `linear` (the linear baseline fitted on the scenes it trains on).
pub(crate) fn with_fitted_prior(spec: &ModelSpec, linear: &actorcast_baselines::LinearBaseline) -> ModelSpec {
    let mut s = spec.clone();
    if s.linear_prior {
        s.model.kinematic_prior = false;
        s.model.linear_prior = Some(linear.coefficients());
    }
    s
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
    train: &Part,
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

/// Trains `spec` into `dir` on `train`, validated on `val`, starting from the model folder `init`
/// (the model `spec.init_from` names); writes `train_report.json`. `label` names the step in messages.
fn train_model(spec: &ModelSpec, label: &str, init: Option<PathBuf>, dir: &Path, train: &Part, val: &Part) -> anyhow::Result<()> {
    let mut cfg = spec.train.clone();
    cfg.init_from = init;
    let train_set = Dataset::new("train", train.scenes.clone(), train.samples.clone(), &spec.model)?;
    let val_set = Dataset::new("val", val.scenes.clone(), val.samples.clone(), &spec.model)?;
    let val_opt = (!val.samples.is_empty()).then_some(&val_set);
    let pb = bar(cfg.iterations, "train");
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
    let report = actorcast_zoo::train(&spec.model, &cfg, &train_set, val_opt, dir, &mut progress)?;
    pb.finish_and_clear();
    if let Some(from) = report.resumed_from {
        eprintln!("[{label}] resumed from iteration {from}");
    }
    eprintln!(
        "[{label}] {} iterations, {:.0} samples/s, final loss {:.3}",
        report.iterations, report.samples_per_sec, report.final_train_loss
    );
    write_atomic(&dir.join("train_report.json"), &serde_json::to_vec_pretty(&report)?)?;
    Ok(())
}

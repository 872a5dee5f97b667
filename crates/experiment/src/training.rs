//! Steps 3 and 4: training one preset model (with its progress) and fitting its σ̂ recalibration,
//! and the choice of the model a run is judged by.

use std::ops::ControlFlow;
use std::path::Path;

use actorcast_scene::{CalibrationMethod, Prediction, Sample, SigmaCalibration};
use actorcast_zoo::{Dataset, DeviceKind, TrainReport, TrainedModel};
use anyhow::Context;

use crate::data::{Part, bar};
use crate::eval::scene_samples;
use crate::presets::ModelSpec;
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
/// directory; returns the mean calibration error over the horizon before and after, on `val`.
pub fn fit_calibration(dir: &Path, device: DeviceKind, val: &Part) -> anyhow::Result<(f64, f64)> {
    let model = TrainedModel::load_with(dir, device)?;
    let pb = bar(val.samples.len() as u64, "calibrate");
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

/// Trains `spec` into `dir` on `train`, validated on `val`; writes `train_report.json`.
pub(crate) fn train_model(spec: &ModelSpec, run_dir: &Path, dir: &Path, train: &Part, val: &Part) -> anyhow::Result<()> {
    let mut cfg = spec.train.clone();
    cfg.init_from = spec.init_from.as_ref().map(|p| run_dir.join("models").join(p).join("model"));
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

//! Step 4, `calibrate-<model>`: each Eq. 5 model's σ̂ recalibration (beyond the paper).

use std::path::PathBuf;

use actorcast_scene::write_atomic;
use anyhow::bail;

use super::cross_fit::{FoldModels, fold_root};
use crate::crossfit::{self, CALIBRATION_CANDIDATES, CALIBRATION_FIT_FILE, fit_calibration_pooled};
use crate::data::Part;
use crate::presets::CalibrationFit;
use crate::run::{Loaded, Run, StepKeys};
use crate::steps::key_of;
use crate::training::TrainedSpec;

impl Run<'_> {
    /// Step 4, σ̂ recalibration (beyond the paper): a per-step map fitted on raw predictions of the
    /// validation split, and with [`CalibrationFit::CrossFit`] also on each fold model's predictions
    /// of its held-out training scenes; saved as the model's `calibration.json`, which `TrainedModel`
    /// applies whenever it predicts, with its [`CalibrationFitReport`](crate::CalibrationFitReport) beside the model. Never fitted
    /// on test samples. Returns `(step, key)` of each calibration.
    pub(crate) fn calibrate_steps(
        &mut self,
        d: &Loaded,
        trained: &[TrainedSpec],
        model_keys: &[(String, String)],
        folds: &[FoldModels],
    ) -> anyhow::Result<StepKeys> {
        let mut calibrate_keys = Vec::new();
        for (t, (_, train_key)) in trained.iter().zip(model_keys) {
            if t.spec.model.loss != actorcast_zoo::LossKind::Nll {
                continue;
            }
            let model_root = self.run_dir.join("models").join(&t.spec.key);
            let dir = model_root.join("model");
            if d.val.is_empty() {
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
                sources.push((fold_root(&self.run_dir, f.fold.index).join(&t.spec.key).join("model"), &f.held_out));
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
}

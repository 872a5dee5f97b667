//! Step 3b, `fold<k>-train-<model>` (with [`CalibrationFit::CrossFit`] only): each cross-fit fold's
//! Eq. 5 chains trained again. The σ̂ fits on their predictions are in `crossfit.rs`.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::crossfit::{CrossFitFold, cross_fit_folds};
use crate::data::Part;
use crate::presets::{CalibrationFit, ModelSpec};
use crate::run::{Loaded, Run, StepKeys};
use crate::steps::key_of;
use crate::training;

/// The models of one cross-fit fold, trained.
pub(crate) struct FoldModels {
    /// The fold.
    pub fold: CrossFitFold,
    /// Its held-out scenes, cut with the evaluation's sample configuration.
    pub held_out: Part,
    /// `(model key, step key)` of each of its models.
    pub keys: StepKeys,
}

/// Where fold `index`'s models live: `models/folds/fold<index>/<model>/`.
pub(crate) fn fold_root(run_dir: &Path, index: usize) -> PathBuf {
    run_dir.join("models").join("folds").join(format!("fold{index}"))
}

impl Run<'_> {
    /// Step 3b (with [`CalibrationFit::CrossFit`] only): trains each fold's Eq. 5 chains
    /// ([`crate::Preset::cross_fit_models`]) on the fold's training scenes, validated on its held-out
    /// scenes, with the preset's schedules. Each model is a resumable step `fold<k>-train-<model>`.
    pub(crate) fn cross_fit_steps(&mut self, d: &Loaded, model_keys: &StepKeys) -> anyhow::Result<Vec<FoldModels>> {
        if self.preset.calibration != CalibrationFit::CrossFit || d.val.is_empty() {
            return Ok(Vec::new());
        }
        let specs: Vec<ModelSpec> = self.preset.cross_fit_models().into_iter().cloned().collect();
        if specs.is_empty() {
            return Ok(Vec::new());
        }
        let mut out = Vec::new();
        for fold in cross_fit_folds(&d.split)? {
            let train = Part::load(&self.run_dir, &fold.train, &d.train_cfg, d.in_memory)?;
            let held_out = Part::load(&self.run_dir, &fold.held_out, &d.eval_cfg, d.in_memory)?;
            eprintln!(
                "[cross-fit] fold {}: training on {} scenes ({} samples), holding out {} ({} samples)",
                fold.index,
                train.scene_count(),
                train.len(),
                held_out.scene_count(),
                held_out.len()
            );
            if held_out.is_empty() {
                eprintln!("[cross-fit] fold {}: its held-out scenes have no samples; the fold is left out", fold.index);
                continue;
            }
            let root = fold_root(&self.run_dir, fold.index);
            let mut keys: StepKeys = Vec::new();
            // A linear prior of the fold's own training scenes (fitted once per state input the
            // models read): the held-out fold stays unseen.
            let fold_specs = training::with_fitted_priors(&specs, &[], &train)
                .with_context(|| format!("fitting the linear priors of cross-fit fold {}", fold.index))?;
            for spec in &fold_specs {
                // A parent trained in this fold, or one every fold shares (pretrained on simulated scenes).
                let (init, parent_key) = match &spec.init_from {
                    None => (None, None),
                    Some(p) => match keys.iter().find(|(k, _)| k == p) {
                        Some((_, key)) => (Some(root.join(p).join("model")), Some(key.clone())),
                        None => {
                            let key = model_keys
                                .iter()
                                .find(|(k, _)| k == p)
                                .map(|(_, v)| v.clone())
                                .with_context(|| format!("model {} starts from {p}, which the run did not train", spec.key))?;
                            (Some(self.run_dir.join("models").join(p).join("model")), Some(key))
                        }
                    },
                };
                let on = training::TrainData::split(spec, &train, self.preset.stream_open_scenes);
                let inputs =
                    ("train-fold", fold.index, &fold.train, &fold.held_out, &d.data_key, &d.train_cfg, &d.eval_cfg, spec, &parent_key);
                // The streaming settings order a streamed fold's samples: a change retrains.
                let key = match on.stream_config() {
                    None => key_of(&inputs)?,
                    Some(stream) => key_of(&(inputs, stream))?,
                };
                let dir = root.join(&spec.key);
                let label = format!("fold{}-train-{}", fold.index, spec.key);
                self.steps.run(
                    &label,
                    &key,
                    || training::is_trained(&dir),
                    || training::train_resumable(spec, &label, init, &dir, &key, on, &held_out),
                )?;
                keys.push((spec.key.clone(), key));
            }
            out.push(FoldModels { fold, held_out, keys });
        }
        Ok(out)
    }
}

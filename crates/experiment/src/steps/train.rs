//! Step 3, `train-<model>`: every model of the preset, in order, each a resumable step.

use actorcast_baselines::LinearBaseline;
use actorcast_zoo::TrainReport;
use anyhow::{Context, bail};

use crate::presets::TrainOn;
use crate::run::{Loaded, Run, StepKeys};
use crate::steps::key_of;
use crate::training::{self, TrainData, TrainedSpec};

impl Run<'_> {
    /// Step 3: every model of the preset, in order; returns the trained models and `(key, step key)`
    /// of each.
    pub(crate) fn train_steps(&mut self, d: &Loaded) -> anyhow::Result<(Vec<TrainedSpec>, StepKeys)> {
        let run_dir = &self.run_dir;
        let mut model_keys: StepKeys = Vec::new();
        let mut trained = Vec::new();
        let linear = LinearBaseline::load(&run_dir.join("baselines/linear.json"))?;
        let fits: Vec<LinearBaseline> = std::iter::once(linear).chain(self.linear_past()?).collect();
        let specs = training::with_fitted_priors(&self.preset.models, &fits, &d.train)?;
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
            let on = match (spec.train_on, &d.sim_train) {
                (TrainOn::Sim, Some(s)) => TrainData::Streamed(s),
                (TrainOn::Sim, None) => bail!("model {} trains on simulated scenes, which this run has none of", spec.key),
                (TrainOn::Split, _) => TrainData::split(spec, &d.train, self.preset.stream_open_scenes),
            };
            // The streaming settings order a streamed part's samples: a change retrains.
            let key = match on.stream_config() {
                None => key_of(&("train", &d.data_key, &d.train_cfg, &d.eval_cfg, spec, &parent_key))?,
                Some(stream) => key_of(&("train", &d.data_key, &d.train_cfg, &d.eval_cfg, spec, &parent_key, stream))?,
            };
            let dir = run_dir.join("models").join(&spec.key);
            let report_path = dir.join("train_report.json");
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
}

//! Each model directory's provenance (`provenance.json`, `linear.json`), so that `cargo xtask
//! evaluate` can score it on other data.

use actorcast_baselines::LinearBaseline;

use crate::crossfit::{CALIBRATION_FIT_FILE, CalibrationFitReport};
use crate::provenance::{self, ModelProvenance, PROVENANCE_VERSION, SeenAs};
use crate::run::{Loaded, Run, describe_source};
use crate::training::TrainedSpec;

impl Run<'_> {
    /// Each model directory's provenance (`provenance.json`, `linear.json`: [`ModelProvenance`]), so
    /// that `cargo xtask evaluate` can score it on other data. Rewritten on every run (cheap), so a
    /// retrained or recalibrated model's directory always says what it saw.
    pub(crate) fn provenance_step<'a>(&self, d: &'a Loaded, trained: &[TrainedSpec]) -> anyhow::Result<()> {
        let linear = LinearBaseline::load(&self.run_dir.join("baselines/linear.json"))?;
        let past = self.linear_past()?;
        let ids = |p: &'a crate::data::Part| -> Vec<&'a str> { p.info().iter().map(|s| s.id.as_str()).collect() };
        let mut parts = vec![(SeenAs::Train, ids(&d.train)), (SeenAs::Validation, ids(&d.val))];
        if let Some(p) = &d.sim_train {
            parts.push((SeenAs::Pretrain, p.scene_ids().iter().map(String::as_str).collect()));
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
                test_scenes: d.test.info().iter().map(|s| s.id.clone()).collect(),
                train_report: t.report.clone(),
                calibration_fit: CalibrationFitReport::load(&root.join(CALIBRATION_FIT_FILE))?,
            };
            p.save(&root.join("model"), &linear, past.as_ref())?;
        }
        Ok(())
    }
}

//! Step 5, `report`: every method evaluated on the same test samples, and the report.

use std::sync::Arc;

use actorcast_baselines::LinearBaseline;
use actorcast_zoo::TrainedModel;

use crate::eval::{baseline_methods, evaluate_with_raw, model_method};
use crate::report;
use crate::run::{Loaded, Run, describe_source};
use crate::steps::key_of;
use crate::training::{TrainedSpec, best_model};

/// Bumped when the report's contents change, so old runs regenerate their report.
const REPORT_VERSION: u32 = 3;

impl Run<'_> {
    /// Step 5: evaluation and the report.
    pub(crate) fn report_step(
        &mut self,
        d: &Loaded,
        linear_key: &str,
        model_keys: &[(String, String)],
        trained: &[TrainedSpec],
    ) -> anyhow::Result<()> {
        let preset = &self.preset;
        let report_key = key_of(&(
            "report",
            REPORT_VERSION,
            &d.data_key,
            linear_key,
            model_keys,
            &d.eval_cfg,
            preset.mc_passes,
            preset.occlusion_stride,
            preset.bootstrap_resamples,
        ))?;
        let run_dir = &self.run_dir;
        let report_path = run_dir.join("report.md");
        let step_log = self.steps.log.clone();
        let (cfg, device, started) = (self.cfg, self.device, self.started);
        let past = self.linear_past()?;
        self.steps.run(
            "report",
            &report_key,
            || report_path.is_file() && run_dir.join("metrics.json").is_file(),
            || {
                let linear = LinearBaseline::load(&run_dir.join("baselines/linear.json"))?;
                // Lane-assoc follows the lane's shape for the distance the fitted linear model predicts;
                // the constant-speed variant is shown beside it.
                let mut methods = baseline_methods(&linear, past.as_ref())?;
                let mut models = Vec::new();
                for t in trained {
                    let m = TrainedModel::load_with(&run_dir.join("models").join(&t.spec.key).join("model"), device)?
                        .with_name(t.spec.method_name());
                    models.push(Arc::new(m));
                }
                for (t, m) in trained.iter().zip(&models) {
                    methods.push(model_method(&t.spec.key, m));
                }
                let preds = evaluate_with_raw(&methods, &models, &d.test, run_dir)?;
                let ctx = report::Context {
                    run_dir,
                    heading: format!("# actorcast report: preset `{:?}`, seed {}", preset.name, cfg.seed),
                    trained_elsewhere: false,
                    preset,
                    seed: cfg.seed,
                    split: &d.split,
                    source: describe_source(&[&d.train, &d.val, &d.test], !cfg.data.is_empty()),
                    train: &d.train,
                    val: &d.val,
                    test: &d.test,
                    methods: &methods,
                    preds: &preds,
                    models: &models,
                    best: best_model(trained),
                    trained,
                    steps: &step_log,
                    started,
                };
                report::write(&ctx)
            },
        )?;
        Ok(())
    }
}

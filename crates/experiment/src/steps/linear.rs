//! Step 2, `linear`: the linear baseline on the training split, and the linear model on past
//! positions when a network starts from one.

use actorcast_baselines::LinearConfig;

use crate::provenance::LINEAR_PAST_FILE;
use crate::run::{Loaded, Run};
use crate::steps::key_of;

impl Run<'_> {
    /// Step 2: the linear baseline, and the linear model on past positions when a network starts
    /// from one (`baselines/linear-past.json`, the most past positions any of them reads); returns
    /// the step's key.
    pub(crate) fn linear_step(&mut self, d: &Loaded) -> anyhow::Result<String> {
        let run_dir = &self.run_dir;
        let linear_path = run_dir.join("baselines/linear.json");
        let past_path = run_dir.join("baselines").join(LINEAR_PAST_FILE);
        let past_k = self.preset.models.iter().filter(|m| m.linear_prior).map(|m| m.model.state_history).max().unwrap_or(0);
        // Without a fit on past positions the key is the one runs had before there was one, so
        // their linear step stays up to date.
        let linear_key = if past_k == 0 {
            key_of(&("linear", &d.data_key, &d.train_cfg))?
        } else {
            key_of(&("linear", &d.data_key, &d.train_cfg, past_k))?
        };
        self.steps.run(
            "linear",
            &linear_key,
            || linear_path.is_file() && (past_k == 0 || past_path.is_file()),
            || {
                let lin = d.train.fit_linear(&LinearConfig::default())?;
                std::fs::create_dir_all(run_dir.join("baselines"))?;
                lin.save(&linear_path)?;
                if past_k > 0 {
                    let cfg = LinearConfig { history_steps: past_k, ..LinearConfig::default() };
                    d.train.fit_linear(&cfg)?.save(&past_path)?;
                }
                Ok(())
            },
        )?;
        Ok(linear_key)
    }
}

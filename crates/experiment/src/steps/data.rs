//! Step 1, `data`: simulate or import the logs, split them by scene, and cut every part's samples.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use actorcast_scene::SampleConfig;
use actorcast_zoo::{BatchSource, StreamConfig, StreamedDataset};
use anyhow::{Context, bail};
use serde::Serialize;

use crate::data::{self, DataFormat, Part, load_split};
use crate::presets::TrainOn;
use crate::run::{Loaded, Run};
use crate::steps::key_of;

impl Run<'_> {
    /// Step 1: the data, then every part's samples.
    pub(crate) fn data_step(&mut self) -> anyhow::Result<Loaded> {
        #[derive(Serialize)]
        struct DataKey<'a> {
            sim: &'a actorcast_sim::SimConfig,
            seed: u64,
            data: Option<&'a [PathBuf]>,
            #[serde(skip_serializing_if = "<[PathBuf]>::is_empty")]
            test_data: &'a [PathBuf],
            format: Option<DataFormat>,
            #[serde(skip_serializing_if = "std::ops::Not::not")]
            pretrain: bool,
        }
        let (cfg, preset, run_dir) = (self.cfg, &self.preset, &self.run_dir);
        let pretrain = preset.models.iter().any(|m| m.train_on == TrainOn::Sim);
        let data_key = key_of(&DataKey {
            sim: &preset.sim,
            seed: cfg.seed,
            data: (!cfg.data.is_empty()).then_some(cfg.data.as_slice()),
            test_data: &cfg.test_data,
            format: cfg.format,
            pretrain,
        })?;
        self.steps.run(
            "data",
            &data_key,
            || data::split_ok(run_dir),
            || {
                let split = if cfg.data.is_empty() {
                    data::simulate(run_dir, &preset.sim, cfg.seed)?
                } else {
                    data::import(run_dir, &cfg.data, &cfg.test_data, cfg.format, cfg.seed)?
                };
                data::save_split(run_dir, &split)
            },
        )?;
        let split = load_split(run_dir)?;
        let history = preset.models.iter().map(|m| m.model.sample_history()).max().unwrap_or(5);
        let horizon = preset.models.first().map(|m| m.model.horizon).unwrap_or(30);
        let train_cfg = SampleConfig { history, horizon, stride: preset.train_stride, ..SampleConfig::default() };
        let eval_cfg = SampleConfig { stride: preset.eval_stride, ..train_cfg.clone() };
        let t = Instant::now();
        // A small run holds its scenes in memory, a large one reads them from their logs whenever
        // a step goes through them (every part alike, the cross-fit folds too).
        let in_memory = split.train.len() + split.val.len() + split.test.len() <= preset.resident_scenes;
        let train = Part::load(run_dir, &split.train, &train_cfg, in_memory)?;
        let val = Part::load(run_dir, &split.val, &eval_cfg, in_memory)?;
        let test = Part::load(run_dir, &split.test, &eval_cfg, in_memory)?;
        let sim_train = match preset.models.iter().find(|m| m.train_on == TrainOn::Sim) {
            Some(first) if pretrain => {
                // The simulated pretraining scenes are generated whenever training reads them
                // (each from its own seeded stream, so the same scene every time), never written:
                // any number of them costs no disk and bounded memory.
                let world = actorcast_sim::World::new(preset.sim.clone(), cfg.seed).context("configuring the simulated world")?;
                let scenes = preset.sim.scenes;
                let store = Arc::new(data::SimStore::new(world, (0..scenes).collect()));
                // Every pretraining scene once within the longest simulated run's budget: a window
                // of open scenes alone would show a short run only its first few dozen scenes.
                let budget = preset
                    .models
                    .iter()
                    .filter(|m| m.train_on == TrainOn::Sim)
                    .map(|m| m.train.iterations * m.train.global_batch() as u64)
                    .max()
                    .unwrap_or(0);
                let stream = StreamConfig::covering(preset.stream_open_scenes, budget, scenes);
                let set = StreamedDataset::new("pretrain", store, &train_cfg, &first.model, stream)?;
                for (name, why) in set.skipped() {
                    eprintln!("[samples] skipped {name}: {why}");
                }
                eprintln!(
                    "[samples] pretraining {} (from {} simulated scenes, generated as training reads them, through {} open scenes, at most {} a scene an epoch)",
                    set.len(),
                    set.scene_count(),
                    stream.open_scenes,
                    stream.samples_per_scene.unwrap_or(usize::MAX)
                );
                Some(set)
            }
            _ => None,
        };
        eprintln!(
            "[samples] train {} (from {} scenes), val {} ({}), test {} ({}) in {:.1} s{}",
            train.len(),
            train.scene_count(),
            val.len(),
            val.scene_count(),
            test.len(),
            test.scene_count(),
            t.elapsed().as_secs_f64(),
            if in_memory {
                String::new()
            } else {
                format!("; more than {} scenes, so every part streams from its logs", preset.resident_scenes)
            }
        );
        if train.is_empty() || test.is_empty() {
            bail!(
                "no samples: the training split has {} and the test split {} (scenes too short or all actors static?)",
                train.len(),
                test.len()
            );
        }
        Ok(Loaded { split, data_key, train_cfg, eval_cfg, in_memory, train, val, test, sim_train })
    }
}

//! [`ExperimentConfig`]: what one run of the experiment does, the plain form of `cargo xtask
//! pipeline`'s options, and the preset it resolves to.

use std::path::PathBuf;

use actorcast_zoo::DeviceKind;
use actorcast_zoo::TrainConfig;
use anyhow::{Context, bail};

use crate::data::DataFormat;
use crate::presets::{CalibrationFit, Preset, PresetName, Prior};

/// What one experiment runs: the plain form of `cargo xtask pipeline`'s options.
#[derive(Debug, Clone)]
pub struct ExperimentConfig {
    /// Sizes and models.
    pub preset: PresetName,
    /// Where models train and predict; more than one trains data-parallel (batch size per device).
    /// The first is the device of calibration and evaluation.
    pub devices: Vec<DeviceKind>,
    /// Seed of the simulated world, the split, initialisation and data order.
    pub seed: u64,
    /// Run folder. Rerunning with the same folder resumes: finished steps are skipped, training
    /// continues from its last checkpoint.
    pub out: PathBuf,
    /// Number of simulated scenes (overrides the preset).
    pub scenes: Option<usize>,
    /// Training iterations of the point models (fine-tuning stages get a third; overrides the preset).
    pub iterations: Option<u64>,
    /// Real logs instead of the simulated world: files or folders, formats mixed (see
    /// [`actorcast_logs::list_sources`]). The run then also pretrains a model on the built-in world and fine-tunes it
    /// on the real training split (the sim-to-real rows of Table 1).
    pub data: Vec<PathBuf>,
    /// The cross-set protocol: test on these logs (files or folders, as `data`), and train and
    /// validate on every scene of `data` (3:1 by scene, [`split_train_val`](crate::split_train_val)) instead of cutting a test
    /// split out of it. Needs `data`.
    pub test_data: Vec<PathBuf>,
    /// Read every `data` input as this format (default: told by each file's name).
    pub format: Option<DataFormat>,
    /// Where σ̂ recalibrations are fitted (overrides the preset: [`Preset::calibration`]).
    pub calibration: Option<CalibrationFit>,
    /// What the networks start from (overrides the preset: [`Preset::with_prior`]).
    pub prior: Option<Prior>,
    /// A run of more than this many scenes streams every part from its logs (overrides the preset:
    /// [`Preset::resident_scenes`]; 0 always streams).
    pub resident_scenes: Option<usize>,
    /// Seed of every network's initialisation, data order and dropout masks (overrides `seed` for
    /// training only: the world and the split stay `seed`'s). Two runs that differ only here measure
    /// how far an endpoint moves with training noise alone on the same test split.
    pub train_seed: Option<u64>,
    /// Every network's weight-average decay (overrides the preset: [`TrainConfig::weight_average`](actorcast_zoo::TrainConfig::weight_average));
    /// `Some(0.0)` turns the average off (the last weights, as the paper).
    pub weight_average: Option<f64>,
    /// Every network's training augmentation, degrees (overrides the preset:
    /// [`TrainConfig::rotation_deg`](actorcast_zoo::TrainConfig::rotation_deg)): each training
    /// sample seen in its actor frame turned by up to ± this angle; `Some(0.0)` turns none.
    pub rotation_deg: Option<f64>,
    /// The training augmentation's noise on the past positions of the state, metres (overrides
    /// the preset: [`TrainConfig::state_noise_m`](actorcast_zoo::TrainConfig::state_noise_m)) of
    /// every network that reads past positions (the real-data chains); `Some(0.0)` adds none.
    pub state_noise_m: Option<f64>,
}

impl ExperimentConfig {
    /// A run of `preset` into `out` on the CPU, seed 42, simulated data, no overrides.
    pub fn new(preset: PresetName, out: impl Into<PathBuf>) -> Self {
        Self {
            preset,
            devices: vec![DeviceKind::Cpu],
            seed: 42,
            out: out.into(),
            scenes: None,
            iterations: None,
            data: Vec::new(),
            test_data: Vec::new(),
            format: None,
            calibration: None,
            prior: None,
            resident_scenes: None,
            train_seed: None,
            weight_average: None,
            rotation_deg: None,
            state_noise_m: None,
        }
    }

    /// The preset with this configuration's overrides and devices applied.
    pub fn resolved_preset(&self) -> anyhow::Result<Preset> {
        let Some(&device) = self.devices.first() else { bail!("no device to train on") };
        let mut preset = Preset::new(self.preset, self.seed);
        if !self.data.is_empty() {
            preset = preset.for_real_data();
        }
        // After `for_real_data`, which sets its own count of simulated pretraining scenes.
        if let Some(n) = self.scenes {
            preset = preset.with_scenes(n);
        }
        if let Some(n) = self.iterations {
            preset = preset.with_iterations(n);
        }
        if let Some(c) = self.calibration {
            preset.calibration = c;
        }
        if let Some(p) = self.prior {
            preset = preset.with_prior(p);
        }
        if let Some(n) = self.resident_scenes {
            preset.resident_scenes = n;
        }
        if let Some(d) = self.weight_average
            && d != 0.0
        {
            TrainConfig::check_weight_average(d).with_context(|| format!("weight average {d} (0 turns the average off)"))?;
        }
        if let Some(r) = self.rotation_deg {
            TrainConfig::check_rotation(r).with_context(|| format!("rotation augmentation {r}° (0 turns it off)"))?;
        }
        if let Some(n) = self.state_noise_m {
            TrainConfig::check_state_noise(n).with_context(|| format!("state noise {n} m (0 adds none)"))?;
            if n > 0.0 && !preset.models.iter().any(|m| m.model.reads_past_positions()) {
                bail!("state noise {n} m: no network of this run reads past positions (the real-data chains do: give --data)");
            }
        }
        for m in &mut preset.models {
            if let Some(n) = self.state_noise_m
                && m.model.reads_past_positions()
            {
                m.train.state_noise_m = n;
            }
            if let Some(s) = self.train_seed {
                m.train.seed = s;
            }
            if let Some(d) = self.weight_average {
                m.train.weight_average = (d > 0.0).then_some(d);
            }
            if let Some(r) = self.rotation_deg {
                m.train.rotation_deg = r;
            }
            m.train.device = device;
            m.train.devices = if self.devices.len() > 1 { self.devices.clone() } else { Vec::new() };
        }
        Ok(preset)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// `--scenes` sets the simulated pretraining scenes of a real-data run too (the real-data
    /// schedule's own count used to replace it).
    #[test]
    fn scenes_override_the_pretraining_scenes_of_a_real_data_run() {
        let mut cfg = ExperimentConfig::new(PresetName::Smoke, "out");
        cfg.data = vec!["logs".into()];
        assert_eq!(cfg.resolved_preset().unwrap().sim.scenes, 6);
        cfg.scenes = Some(2_000);
        let p = cfg.resolved_preset().unwrap();
        assert_eq!(p.sim.scenes, 2_000);
        assert!(p.models.iter().any(|m| m.train_on == crate::TrainOn::Sim));
        cfg.data.clear();
        assert_eq!(cfg.resolved_preset().unwrap().sim.scenes, 2_000);
    }
}

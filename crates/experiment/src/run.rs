//! What the steps of one pipeline run share: the run ([`Run`]), the parts the data step loads for
//! the others ([`Loaded`]), the keys of finished steps ([`StepKeys`]) and where a finished run left
//! its results ([`RunOutput`]). Below every step (`steps/`), so no step imports back up from lib.rs.

use std::path::PathBuf;
use std::time::Instant;

use actorcast_baselines::LinearBaseline;
use actorcast_scene::SampleConfig;
use actorcast_zoo::DeviceKind;

use crate::config::ExperimentConfig;
use crate::data::{Part, Split};
use crate::presets::Preset;
use crate::provenance;
use crate::steps::Steps;

/// Where a finished run left its results.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// The run folder (canonical).
    pub run_dir: PathBuf,
    /// `report.md`.
    pub report: PathBuf,
    /// `metrics.json`.
    pub metrics: PathBuf,
}

/// The state the steps of one run share.
pub(crate) struct Run<'a> {
    pub(crate) cfg: &'a ExperimentConfig,
    pub(crate) preset: Preset,
    pub(crate) device: DeviceKind,
    pub(crate) run_dir: PathBuf,
    pub(crate) steps: Steps,
    pub(crate) started: Instant,
}

/// The loaded parts of the split, with their sample configurations and the data step's key.
pub(crate) struct Loaded {
    pub(crate) split: Split,
    pub(crate) data_key: String,
    pub(crate) train_cfg: SampleConfig,
    pub(crate) eval_cfg: SampleConfig,
    /// Whether the parts (and the cross-fit folds) are held in memory ([`crate::Preset::resident_scenes`]).
    pub(crate) in_memory: bool,
    pub(crate) train: Part,
    pub(crate) val: Part,
    pub(crate) test: Part,
    /// The simulated pretraining scenes, generated as training needs them (bounded memory and no
    /// disk, however many there are).
    pub(crate) sim_train: Option<actorcast_zoo::StreamedDataset>,
}

/// `(name, input key)` of finished steps, in order: a model's key or `calibrate-<model>`.
pub(crate) type StepKeys = Vec<(String, String)>;

impl Run<'_> {
    /// The run's linear model on past positions (`baselines/linear-past.json`), if it has one.
    pub(crate) fn linear_past(&self) -> anyhow::Result<Option<LinearBaseline>> {
        provenance::load_linear_past(&self.run_dir.join("baselines"))
    }
}

/// `simulated`, or `real (12 womd, 1 av2)` counting the scenes' sources.
pub(crate) fn describe_source(parts: &[&Part], real: bool) -> String {
    if !real {
        return "simulated".into();
    }
    let mut counts: std::collections::BTreeMap<&str, usize> = std::collections::BTreeMap::new();
    for p in parts {
        for s in p.info() {
            *counts.entry(s.source.as_str()).or_default() += 1;
        }
    }
    let list: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    format!("real ({})", list.join(", "))
}

//! What a trained model directory says about where it came from, so that it can be evaluated on any
//! data later without its run folder (`cargo xtask evaluate`): the preset entry it was trained with,
//! its training report, how its σ̂ map was fitted, the fitted linear baseline of its training split,
//! and the ids of every scene it (or its σ̂ map, or the models it was fine-tuned from) has seen.
//!
//! The pipeline writes `provenance.json` and `linear.json` into each `models/<key>/model/` after the
//! calibration steps, so a model directory is self-contained: `model.json`, `weights.bpk`,
//! `calibration.json` (Eq. 5 models), `linear.json`, `provenance.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use actorcast_baselines::LinearBaseline;
use actorcast_scene::{SampleConfig, write_atomic};
use actorcast_zoo::TrainReport;
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::crossfit::CalibrationFitReport;
use crate::data::DataFormat;
use crate::presets::{ModelSpec, Preset};

/// File name of a model directory's provenance.
pub const PROVENANCE_FILE: &str = "provenance.json";
/// File name of the linear baseline fitted on a model's training split, inside its model directory.
pub const LINEAR_FILE: &str = "linear.json";
/// The linear model on the state and past positions beside a model whose run fitted one
/// (`LinearConfig::history_steps` > 0; the real-data networks' prior).
pub const LINEAR_PAST_FILE: &str = "linear-past.json";
/// The provenance file's format version.
pub const PROVENANCE_VERSION: u32 = 1;

/// Which part of its run a scene a model has seen was in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeenAs {
    /// The training split (the model trained on it; cross-fitted σ̂ maps were fitted on it).
    Train,
    /// The validation split (the saved iteration and the σ̂ map were chosen on it).
    Validation,
    /// The simulated scenes of the sim-to-real pretraining.
    Pretrain,
}

impl SeenAs {
    /// How a message names the part.
    pub fn label(self) -> &'static str {
        match self {
            SeenAs::Train => "training split",
            SeenAs::Validation => "validation split",
            SeenAs::Pretrain => "simulated pretraining",
        }
    }
}

/// `provenance.json` of a model directory.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelProvenance {
    /// [`PROVENANCE_VERSION`].
    pub version: u32,
    /// The preset entry the model was trained with (key, architecture, schedule, parent).
    pub spec: ModelSpec,
    /// The run's preset (evaluation stride, bootstrap resamples, MC-dropout passes, …).
    pub preset: Preset,
    /// The run's seed (split, initialisation, data order; the report's bootstrap).
    pub seed: u64,
    /// The run's `--data` inputs as given (empty: the built-in simulated world).
    pub data: Vec<PathBuf>,
    /// The run's `--test-data` inputs as given (the cross-set protocol), if any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub test_data: Vec<PathBuf>,
    /// The run's `--format`, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<DataFormat>,
    /// `simulated`, or `real (N womd, …)`.
    pub source: String,
    /// The sample configuration of the run's validation and test samples (history K, horizon H, stride).
    pub eval_samples: SampleConfig,
    /// Ids of the scenes the run's models have seen, by part.
    pub seen: BTreeMap<String, SeenAs>,
    /// Ids of the run's own test scenes (never seen by any model of the run).
    pub test_scenes: Vec<String>,
    /// The model's training report (iterations, validation history, throughput).
    pub train_report: TrainReport,
    /// How the model's σ̂ map was fitted (Eq. 5 models with a `calibration.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_fit: Option<CalibrationFitReport>,
}

impl ModelProvenance {
    /// Writes `provenance.json`, `linear` as `linear.json` and `past` as `linear-past.json` (removed
    /// when `None`) into the model directory `dir`, atomically.
    pub fn save(&self, dir: &Path, linear: &LinearBaseline, past: Option<&LinearBaseline>) -> anyhow::Result<()> {
        linear.save(&dir.join(LINEAR_FILE)).with_context(|| format!("writing {}", dir.join(LINEAR_FILE).display()))?;
        let past_path = dir.join(LINEAR_PAST_FILE);
        match past {
            Some(p) => p.save(&past_path).with_context(|| format!("writing {}", past_path.display()))?,
            None if past_path.exists() => std::fs::remove_file(&past_path).with_context(|| format!("removing {}", past_path.display()))?,
            None => {}
        }
        Ok(write_atomic(&dir.join(PROVENANCE_FILE), &serde_json::to_vec_pretty(self)?)?)
    }

    /// Reads `dir/provenance.json`, naming the file and what is wrong.
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(PROVENANCE_FILE);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
                "{}: no {PROVENANCE_FILE} (which scenes the model was trained on, its linear baseline); the model \
                 directories of a `cargo xtask pipeline` run have one (`<run>/models/<key>/model`)",
                dir.display()
            ),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let p: Self = serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))?;
        if p.version != PROVENANCE_VERSION {
            bail!("{}: field `version` is {}, this build reads version {PROVENANCE_VERSION}", path.display(), p.version);
        }
        if p.eval_samples.horizon != p.spec.model.horizon {
            bail!(
                "{}: field `eval_samples.horizon` is {} for a model of H = {}",
                path.display(),
                p.eval_samples.horizon,
                p.spec.model.horizon
            );
        }
        Ok(p)
    }

    /// The linear baseline saved beside it (`dir/linear.json`).
    pub fn load_linear(dir: &Path) -> anyhow::Result<LinearBaseline> {
        let path = dir.join(LINEAR_FILE);
        LinearBaseline::load(&path).with_context(|| format!("reading the model's linear baseline {}", path.display()))
    }

    /// The linear model on past positions saved beside it (`dir/linear-past.json`), if its run had one.
    pub fn load_linear_past(dir: &Path) -> anyhow::Result<Option<LinearBaseline>> {
        load_linear_past(dir)
    }
}

/// `dir/linear-past.json` (a model directory's or a run's `baselines/`), if there is one.
pub(crate) fn load_linear_past(dir: &Path) -> anyhow::Result<Option<LinearBaseline>> {
    let path = dir.join(LINEAR_PAST_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    Ok(Some(LinearBaseline::load(&path).with_context(|| format!("reading the linear model on past positions {}", path.display()))?))
}

/// The scene ids of `parts`, each with the part it was in (the first, when a scene is in several).
pub(crate) fn seen_scenes<'a>(parts: impl IntoIterator<Item = (SeenAs, Vec<&'a str>)>) -> BTreeMap<String, SeenAs> {
    let mut out = BTreeMap::new();
    for (as_, ids) in parts {
        for id in ids {
            out.entry(id.to_string()).or_insert(as_);
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::presets::PresetName;

    fn provenance() -> ModelProvenance {
        let preset = Preset::new(PresetName::Smoke, 3);
        let spec = preset.models[1].clone();
        ModelProvenance {
            version: PROVENANCE_VERSION,
            eval_samples: SampleConfig { horizon: spec.model.horizon, ..SampleConfig::default() },
            spec,
            preset,
            seed: 3,
            data: vec!["logs".into()],
            test_data: Vec::new(),
            format: None,
            source: "real (5 womd)".into(),
            seen: [("a".to_string(), SeenAs::Train), ("b".to_string(), SeenAs::Validation)].into_iter().collect(),
            test_scenes: vec!["c".into()],
            train_report: TrainReport {
                model_dir: "m".into(),
                iterations: 1,
                resumed_from: None,
                final_train_loss: 1.0,
                best_val: None,
                history: Vec::new(),
                stopped_early: false,
                samples_per_sec: 1.0,
                seconds: 1.0,
                ranks: 1,
                collective_seconds: 0.0,
            },
            calibration_fit: None,
        }
    }

    #[test]
    fn provenance_round_trips_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = provenance();
        let sims = actorcast_sim::World::generate(&actorcast_sim::SimConfig { scenes: 1, seconds: 6.0, ..Default::default() }, 5).unwrap();
        let samples = actorcast_scene::extract_samples(&sims[0].scene, &SampleConfig::default()).unwrap();
        let lin = LinearBaseline::fit(&samples, &actorcast_baselines::LinearConfig::default()).unwrap();
        p.save(dir.path(), &lin, None).unwrap();
        let q = ModelProvenance::load(dir.path()).unwrap();
        assert_eq!((q.seed, &q.seen, &q.test_scenes), (3, &p.seen, &p.test_scenes));
        assert_eq!(ModelProvenance::load_linear(dir.path()).unwrap(), lin);
        assert_eq!(ModelProvenance::load_linear_past(dir.path()).unwrap(), None);
        // The fit on past positions goes beside it, and away again when a run has none.
        let cfg = SampleConfig { history: 4, ..SampleConfig::default() };
        let samples = actorcast_scene::extract_samples(&sims[0].scene, &cfg).unwrap();
        let past = LinearBaseline::fit(&samples, &actorcast_baselines::LinearConfig { history_steps: 3, ..Default::default() }).unwrap();
        p.save(dir.path(), &lin, Some(&past)).unwrap();
        assert_eq!(ModelProvenance::load_linear_past(dir.path()).unwrap(), Some(past));
        p.save(dir.path(), &lin, None).unwrap();
        assert!(!dir.path().join(LINEAR_PAST_FILE).exists());

        let empty = tempfile::tempdir().unwrap();
        let e = format!("{:#}", ModelProvenance::load(empty.path()).unwrap_err());
        assert!(e.contains("no provenance.json"), "{e}");
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join(PROVENANCE_FILE)).unwrap()).unwrap();
        v["version"] = 9.into();
        std::fs::write(dir.path().join(PROVENANCE_FILE), serde_json::to_vec(&v).unwrap()).unwrap();
        let e = format!("{:#}", ModelProvenance::load(dir.path()).unwrap_err());
        assert!(e.contains("provenance.json") && e.contains("`version`"), "{e}");
        std::fs::write(dir.path().join(PROVENANCE_FILE), b"{").unwrap();
        let e = format!("{:#}", ModelProvenance::load(dir.path()).unwrap_err());
        assert!(e.contains("parsing") && e.contains("provenance.json"), "{e}");
    }
}

//! A model directory: `model.json` (the [`ModelConfig`]), `weights.bpk` (burn's burnpack record) and
//! optionally `calibration.json` (a [`SigmaCalibration`]), written beside its target and swapped in
//! by rename; and the file helpers training and inference share.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use actorcast_scene::{SceneError, SigmaCalibration};
use burn::module::Module;
use serde::de::DeserializeOwned;

use crate::error::ZooError;
use crate::models::TrajectoryNet;
use crate::models::config::{LossKind, ModelConfig};

/// File name of the configuration inside a model directory.
pub const CONFIG_FILE: &str = "model.json";
/// File name of the weights inside a model directory.
pub const WEIGHTS_FILE: &str = "weights.bpk";
/// File name of the optional σ̂ calibration inside a model directory ([`SigmaCalibration`] JSON).
pub const CALIBRATION_FILE: &str = "calibration.json";

/// Locks a cache of a [`TrainedModel`](crate::TrainedModel). A panic while it was held cannot leave it inconsistent (its
/// entries are whole values), so a poisoned lock is used as it is.
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

pub(crate) fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, ZooError> {
    let text = std::fs::read_to_string(path).map_err(|e| ZooError::io(path, "reading", e))?;
    serde_json::from_str(&text).map_err(|e| ZooError::Json { path: path.into(), source: e })
}

/// A calibration file's error as a zoo error naming the file and field.
pub(crate) fn calibration_file_error(path: &Path, e: SceneError) -> ZooError {
    match e {
        SceneError::Invalid { record, field, reason } => ZooError::Config { record, field, reason },
        SceneError::NonFinite { record, field, value } => ZooError::Config { record, field, reason: format!("not finite ({value})") },
        other => ZooError::config(path.display().to_string(), "calibration", other.to_string()),
    }
}

/// Checks that `cal` fits a model of `cfg`: the same horizon, and a model that predicts σ̂.
pub(crate) fn check_calibration(cfg: &ModelConfig, cal: &SigmaCalibration, record: &str) -> Result<(), ZooError> {
    if cfg.loss != LossKind::Nll {
        return Err(ZooError::config(record, "calibration", format!("the model predicts no σ̂ ({} loss)", cfg.loss.equation())));
    }
    if cal.horizon() != cfg.horizon {
        return Err(ZooError::config(record, "steps", format!("{} calibrated steps for a model of H = {}", cal.horizon(), cfg.horizon)));
    }
    Ok(())
}

/// Writes `calibration` into the model directory `dir` as `calibration.json`, atomically (a temporary
/// file, then a rename), after checking it against `dir/model.json` (same horizon, an Eq. 5 model).
/// [`TrainedModel::load`](crate::TrainedModel::load) picks it up from then on.
pub fn save_calibration(dir: &Path, calibration: &SigmaCalibration) -> Result<(), ZooError> {
    let cp = dir.join(CONFIG_FILE);
    let cfg = ModelConfig::load(&cp)?;
    check_calibration(&cfg, calibration, &cp.display().to_string())?;
    let path = dir.join(CALIBRATION_FILE);
    calibration.save(&path).map_err(|e| calibration_file_error(&path, e))
}

/// Saves `net` as a model directory: writes `<dir>.tmp/` completely, moves an existing `dir` aside,
/// renames the new one into place, then removes the old one.
///
/// The new directory holds no `calibration.json`, even where `dir` had one: a calibration is fitted
/// to one set of weights, and new weights invalidate it (fit and [`save_calibration`] it again).
/// [`TrainedModel::save`](crate::TrainedModel::save) keeps a model's own calibration.
pub fn save_model_dir(net: &TrajectoryNet, dir: &Path) -> Result<(), ZooError> {
    save_dir(net, None, dir)
}

pub(crate) fn save_dir(net: &TrajectoryNet, calibration: Option<&SigmaCalibration>, dir: &Path) -> Result<(), ZooError> {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into());
    let parent = dir.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&parent).map_err(|e| ZooError::io(&parent, "creating", e))?;
    let tmp = parent.join(format!(".{name}.tmp"));
    let old = parent.join(format!(".{name}.old"));
    for p in [&tmp, &old] {
        if p.exists() {
            std::fs::remove_dir_all(p).map_err(|e| ZooError::io(p, "removing", e))?;
        }
    }
    std::fs::create_dir_all(&tmp).map_err(|e| ZooError::io(&tmp, "creating", e))?;
    let cp = tmp.join(CONFIG_FILE);
    let json = serde_json::to_vec_pretty(net.config()).map_err(|e| ZooError::Json { path: cp.clone(), source: e })?;
    std::fs::write(&cp, json).map_err(|e| ZooError::io(&cp, "writing", e))?;
    let wp = tmp.join(WEIGHTS_FILE);
    net.valid().save_file(&wp).map_err(|e| ZooError::Record { path: wp.clone(), reason: e.to_string() })?;
    if let Some(cal) = calibration {
        let path = tmp.join(CALIBRATION_FILE);
        cal.save(&path).map_err(|e| calibration_file_error(&path, e))?;
    }
    if dir.exists() {
        std::fs::rename(dir, &old).map_err(|e| ZooError::io(dir, "moving aside", e))?;
    }
    std::fs::rename(&tmp, dir).map_err(|e| ZooError::io(dir, "renaming into place", e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| ZooError::io(&old, "removing", e))?;
    }
    Ok(())
}

/// Loads a burnpack record into `net`, naming the file when it does not fit.
pub(crate) fn load_weights(net: TrajectoryNet, path: &Path) -> Result<TrajectoryNet, ZooError> {
    net.try_load_file(path).map_err(|e| ZooError::Record { path: path.to_path_buf(), reason: e.to_string() })
}

//! Checkpoints with exact resume: `ckpt-<iteration>/` holds the network, Adam's state, the best
//! validated weights, the weight average when the run keeps one, and the run's counters (`state.json`); `latest.json` names the newest complete one
//! and is replaced atomically.

use std::path::{Path, PathBuf};

use actorcast_scene::write_atomic;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use super::config::{TrainConfig, ValMetrics};
use crate::error::ZooError;
use crate::model_dir::{load_weights, read_json};
use crate::models::{ModelConfig, TrajectoryNet};

/// Resumable state, saved as `state.json` in each checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct RunState {
    pub(super) iteration: u64,
    pub(super) epoch: u64,
    pub(super) batch_in_epoch: usize,
    pub(super) best: Option<ValMetrics>,
    pub(super) since_best: usize,
    pub(super) history: Vec<ValMetrics>,
    pub(super) recent_losses: Vec<f64>,
    pub(super) model: ModelConfig,
    pub(super) train: TrainConfig,
    /// The ranks of the job that trained it ([`super::collective`]): a resumed job needs as many.
    #[serde(default = "one_rank")]
    pub(super) ranks: usize,
}

fn one_rank() -> usize {
    1
}

/// What [`resume`] restores from a checkpoint.
pub(super) struct Resumed {
    /// The network being trained.
    pub(super) net: TrajectoryNet,
    /// The run's counters.
    pub(super) state: RunState,
    /// Adam's state.
    pub(super) optim: ModuleOptimizer,
    /// The best validated network so far.
    pub(super) best: Option<TrajectoryNet>,
    /// The weight average ([`TrainConfig::weight_average`]), when the run keeps one.
    pub(super) average: Option<TrajectoryNet>,
}

/// The weight average's file in a checkpoint.
const AVERAGE_FILE: &str = "average.bpk";

/// Restores the checkpoint at `dir` onto `device` (`optim` takes Adam's saved state); refuses one
/// trained with another model config or schedule.
pub(super) fn resume(
    dir: &Path,
    model: &ModelConfig,
    cfg: &TrainConfig,
    device: &Device,
    optim: ModuleOptimizer,
) -> Result<Resumed, ZooError> {
    let st: RunState = read_json(&dir.join("state.json"))?;
    if st.model != *model {
        return Err(ZooError::config(
            dir.join("state.json").display().to_string(),
            "model",
            "the checkpoint was trained with another model config",
        ));
    }
    if st.train.schedule_key() != cfg.schedule_key() {
        return Err(ZooError::config(
            dir.join("state.json").display().to_string(),
            "train",
            "the checkpoint was trained with another schedule (iterations, batch, learning rate, decay, warm-up, ε, seed, weight average, rotation or state noise)",
        ));
    }
    let net = load_weights(model.init(device), &dir.join("model.bpk"))?;
    let path = dir.join("optim.bpk");
    let optim = optim.load(&path).map_err(|e| ZooError::Record { path, reason: e.to_string() })?;
    let best_path = dir.join("best.bpk");
    let best = if best_path.exists() { Some(load_weights(model.init(device), &best_path)?.valid()) } else { None };
    // The average starts after the first step, so every checkpoint of a run that keeps one has it.
    let average = match cfg.weight_average {
        Some(_) => {
            let path = dir.join(AVERAGE_FILE);
            if !path.exists() {
                return Err(ZooError::data(
                    "checkpoint",
                    format!("{} is missing: the run keeps a weight average (train config `weight_average`)", path.display()),
                ));
            }
            Some(load_weights(model.init(device), &path)?.valid())
        }
        None => None,
    };
    Ok(Resumed { net, state: st, optim, best, average })
}

fn save_weights(net: &TrajectoryNet, path: &Path) -> Result<(), ZooError> {
    // `valid()` first: it folds the batch-norm statistics of the last step into the record.
    net.valid().save_file(path).map_err(|e| ZooError::Record { path: path.to_path_buf(), reason: e.to_string() })
}

/// Pointer file naming the newest complete checkpoint directory.
#[derive(Serialize, Deserialize)]
struct Latest {
    dir: String,
    iteration: u64,
}

pub(super) fn latest_checkpoint(root: &Path) -> Result<Option<PathBuf>, ZooError> {
    let p = root.join("latest.json");
    if !p.exists() {
        return Ok(None);
    }
    let l: Latest = read_json(&p)?;
    let dir = root.join(&l.dir);
    if !dir.join("state.json").exists() {
        return Err(ZooError::data("checkpoint", format!("{} names {} which has no state.json", p.display(), dir.display())));
    }
    Ok(Some(dir))
}

/// Writes `ckpt-<iteration>/` completely (model, Adam state, best weights, the weight average,
/// state.json), then points
/// `latest.json` at it with an atomic rename, then removes older checkpoint directories. A crash at
/// any point leaves `latest.json` naming a complete checkpoint.
pub(super) fn write_checkpoint(
    root: &Path,
    st: &RunState,
    net: &TrajectoryNet,
    optim: &ModuleOptimizer,
    best: Option<&TrajectoryNet>,
    average: Option<&TrajectoryNet>,
) -> Result<PathBuf, ZooError> {
    let name = format!("ckpt-{:010}", st.iteration);
    let dir = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| ZooError::io(&tmp, "removing", e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| ZooError::io(&tmp, "creating", e))?;
    save_weights(net, &tmp.join("model.bpk"))?;
    let op = tmp.join("optim.bpk");
    optim.save(&op).map_err(|e| ZooError::Record { path: op.clone(), reason: e.to_string() })?;
    if let Some(b) = best {
        save_weights(b, &tmp.join("best.bpk"))?;
    }
    if let Some(a) = average {
        save_weights(a, &tmp.join(AVERAGE_FILE))?;
    }
    let sp = tmp.join("state.json");
    write_atomic(&sp, &serde_json::to_vec_pretty(st).map_err(|e| ZooError::Json { path: sp.clone(), source: e })?)?;
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| ZooError::io(&dir, "removing", e))?;
    }
    std::fs::rename(&tmp, &dir).map_err(|e| ZooError::io(&dir, "renaming", e))?;
    let lp = root.join("latest.json");
    write_atomic(
        &lp,
        &serde_json::to_vec(&Latest { dir: name.clone(), iteration: st.iteration })
            .map_err(|e| ZooError::Json { path: lp.clone(), source: e })?,
    )?;
    if let Ok(entries) = std::fs::read_dir(root) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.starts_with("ckpt-") && n != name {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    Ok(dir)
}

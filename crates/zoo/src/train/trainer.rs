//! The training loop (§4 Training): Adam, learning rate 10⁻⁴ decayed ×0.9 every 20,000 iterations,
//! batch 64; on-the-fly rasters from a prefetching loader; atomic checkpoints with exact resume;
//! validation, early stopping; fine-tuning an Eq. 5 model from an Eq. 2 one.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::device::DeviceKind;
use crate::error::ZooError;
use crate::infer::trained::{read_json, save_model_dir, write_atomic};
use crate::kernels::flex_ext::on_cpu_pool;
use crate::models::config::{LossKind, ModelConfig};
use crate::models::trajectory::{DecoderNet, DropoutMode, TrajectoryNet};
use crate::train::adam::adam_optimizer;
use crate::train::data::{BatchSource, HostBatch, Loader, epoch_batches, sequential_batches};
use crate::train::loss;
use crate::train::parallel::data_parallel_grads;

/// Training hyper-parameters and run control, all data (saved beside checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Total optimizer steps.
    pub iterations: u64,
    /// Samples per step (paper: 64 per GPU).
    pub batch_size: usize,
    /// Initial learning rate (paper: 10⁻⁴).
    pub learning_rate: f64,
    /// Multiplicative decay (paper: 0.9) …
    pub lr_decay: f64,
    /// … every this many iterations (paper: 20,000).
    pub lr_decay_every: u64,
    /// Adam's ε (the paper's framework, TensorFlow/Keras, defaults to 10⁻⁷).
    pub adam_epsilon: f64,
    /// Clip each step's gradients to this global L2 norm before Adam (`None`, the default and the
    /// paper's setting: no clipping). Short CPU schedules at a high learning rate use it to survive the
    /// few samples whose Eq. 2 error is tens of metres.
    pub grad_clip_norm: Option<f64>,
    /// Seed of the weight initialisation, the data order (per epoch) and dropout masks (per iteration).
    pub seed: u64,
    /// Write a checkpoint every this many iterations (and always at the end).
    pub checkpoint_every: u64,
    /// Validate every this many iterations (and at the end) when a validation set is given.
    pub val_every: u64,
    /// Validate on at most this many samples (the first ones, in order); `None` = all.
    pub val_max_samples: Option<usize>,
    /// Stop when this many validations in a row did not improve the selection criterion.
    pub patience: Option<usize>,
    /// Which validation figure picks the saved model (and drives `patience`).
    #[serde(default)]
    pub select_by: SelectBy,
    /// Continue from the latest checkpoint in the output directory (same schedule, data order and
    /// learning rate as an uninterrupted run).
    pub resume: bool,
    /// Initialise from a trained model directory: the paper's uncertainty model "was initialized with a
    /// corresponding model without uncertainty and then fine-tuned". Every layer is copied; an Eq. 2
    /// output layer's x, y weights become the Eq. 5 layer's x, y part (σ̂ starts at 1 m everywhere).
    pub init_from: Option<PathBuf>,
    /// Where the network runs (when `devices` is empty).
    pub device: DeviceKind,
    /// Data-parallel training over these devices, when not empty (`device` is then unused): each takes
    /// `batch_size` samples of every step, so a step trains on `batch_size × devices` samples (the
    /// paper's "batch 64 per device"); the first holds the master weights and the optimizer. See
    /// [`crate::parallel`]'s module docs for the method and how it extends to several machines.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub devices: Vec<DeviceKind>,
    /// How an Eq. 5 network fine-tuned from an Eq. 2 model (`init_from`) starts its σ̂.
    #[serde(default, skip_serializing_if = "SigmaInit::is_constant")]
    pub sigma_init: SigmaInit,
    /// Data-loader worker threads (each renders whole batches; rasterization inside a batch also uses rayon).
    pub loader_threads: usize,
    /// Batches each worker may render ahead.
    pub prefetch: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 100_000,
            batch_size: 64,
            learning_rate: 1e-4,
            lr_decay: 0.9,
            lr_decay_every: 20_000,
            adam_epsilon: 1e-7,
            grad_clip_norm: None,
            seed: 0,
            checkpoint_every: 1_000,
            val_every: 1_000,
            val_max_samples: None,
            patience: None,
            select_by: SelectBy::Loss,
            resume: false,
            init_from: None,
            device: DeviceKind::Cpu,
            devices: Vec::new(),
            sigma_init: SigmaInit::Constant,
            loader_threads: 1,
            prefetch: 2,
        }
    }
}

impl TrainConfig {
    /// The learning rate of step `iteration` (0-based): lr₀ · decay^⌊iteration / every⌋.
    pub fn learning_rate_at(&self, iteration: u64) -> f64 {
        self.learning_rate * self.lr_decay.powi((iteration / self.lr_decay_every.max(1)) as i32)
    }

    /// The devices a step runs on: `devices`, or `[device]` when that is empty.
    pub fn device_list(&self) -> Vec<DeviceKind> {
        if self.devices.is_empty() { vec![self.device] } else { self.devices.clone() }
    }

    /// Samples per optimizer step: `batch_size` per device.
    pub fn global_batch(&self) -> usize {
        self.batch_size * self.device_list().len()
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ZooError> {
        let bad = |field, reason: String| Err(ZooError::config("train config", field, reason));
        if self.iterations == 0 {
            return bad("iterations", "must be at least 1".into());
        }
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad("learning_rate", format!("{} is not positive", self.learning_rate));
        }
        if !(self.lr_decay.is_finite() && self.lr_decay > 0.0 && self.lr_decay <= 1.0) {
            return bad("lr_decay", format!("{} is not in (0, 1]", self.lr_decay));
        }
        if self.lr_decay_every == 0 || self.checkpoint_every == 0 || self.val_every == 0 {
            return bad("lr_decay_every / checkpoint_every / val_every", "must be at least 1".into());
        }
        if !(self.adam_epsilon.is_finite() && self.adam_epsilon > 0.0) {
            return bad("adam_epsilon", format!("{} is not positive", self.adam_epsilon));
        }
        if let Some(c) = self.grad_clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return bad("grad_clip_norm", format!("{c} is not positive"));
        }
        Ok(())
    }

    /// The fields that define the optimisation trajectory (a resumed run must match them).
    fn schedule_key(&self) -> (u64, usize, usize, u64, u64, u64, u64, u64, Option<u64>) {
        (
            self.iterations,
            self.batch_size,
            self.device_list().len(),
            self.learning_rate.to_bits(),
            self.lr_decay.to_bits(),
            self.lr_decay_every,
            self.adam_epsilon.to_bits(),
            self.seed,
            self.grad_clip_norm.map(f64::to_bits),
        )
    }
}

/// How the σ̂ of an Eq. 5 fine-tune starts (§4: the uncertainty model "was initialized with a
/// corresponding model without uncertainty and then fine-tuned"; the paper does not say how σ̂ starts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SigmaInit {
    /// σ̂ = 1 m at every step: the σ column of the output layer is zero-weighted.
    #[default]
    Constant,
    /// σ̂_h starts at the point model's RMS displacement error at step h (the half-normal
    /// maximum-likelihood σ of its errors), measured on the validation set (the training set when
    /// there is none; at most `val_max_samples`), and is kept as the model's per-step σ̂ scale
    /// ([`ModelConfig::sigma_prior`]). Errors grow tenfold over 3 s, so a constant start leaves a short
    /// fine-tune underconfident early and overconfident late.
    FromErrors,
}

impl SigmaInit {
    fn is_constant(&self) -> bool {
        *self == SigmaInit::Constant
    }
}

/// The validation figure that picks the saved model among the validated iterations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectBy {
    /// The training loss on the validation set (Eq. 2 or Eq. 5).
    #[default]
    Loss,
    /// The mean displacement error on the validation set (Table 1's metric). A short Eq. 5 fine-tune
    /// keeps lowering the NLL by sharpening σ̂ while its positions get worse; this keeps the iteration
    /// with the best positions (σ̂ as trained by then).
    Displacement,
}

impl SelectBy {
    /// The figure to minimise.
    pub fn key(self, m: &ValMetrics) -> f64 {
        match self {
            SelectBy::Loss => m.loss,
            SelectBy::Displacement => m.displacement_m,
        }
    }
}

/// Validation figures at one iteration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValMetrics {
    /// Iteration after which it was measured.
    pub iteration: u64,
    /// Mean loss (Eq. 2 in m², or Eq. 5) over the validation samples.
    pub loss: f64,
    /// Mean displacement error, metres, over all points of all validation samples.
    pub displacement_m: f64,
    /// Samples evaluated.
    pub samples: usize,
}

/// What the progress callback sees after every step.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainProgress {
    /// Steps done.
    pub iteration: u64,
    /// Steps planned.
    pub total: u64,
    /// Current epoch (0-based).
    pub epoch: u64,
    /// This step's training loss.
    pub loss: f64,
    /// This step's learning rate.
    pub learning_rate: f64,
    /// Training throughput over this process's steps so far, samples per second.
    pub samples_per_sec: f64,
    /// Set on steps after which validation ran.
    pub val: Option<ValMetrics>,
    /// Set on steps after which a checkpoint was written.
    pub checkpoint: Option<PathBuf>,
}

/// The outcome of [`train`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// The saved model (`model.json` + `weights.bpk`): the weights with the best validation loss when
    /// validation ran, else the last.
    pub model_dir: PathBuf,
    /// Steps done in total (including those before a resume).
    pub iterations: u64,
    /// Iteration the run resumed from, if it did.
    pub resumed_from: Option<u64>,
    /// Mean training loss over the last (up to) 100 steps.
    pub final_train_loss: f64,
    /// Best validation figures.
    pub best_val: Option<ValMetrics>,
    /// Every validation.
    pub history: Vec<ValMetrics>,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// Training throughput of this process, samples per second.
    pub samples_per_sec: f64,
    /// Wall time of this process, seconds.
    pub seconds: f64,
}

/// Resumable state, saved as `state.json` in each checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    iteration: u64,
    epoch: u64,
    batch_in_epoch: usize,
    best: Option<ValMetrics>,
    since_best: usize,
    history: Vec<ValMetrics>,
    recent_losses: Vec<f64>,
    model: ModelConfig,
    train: TrainConfig,
}

/// Trains on a [`crate::Dataset`] (or any [`BatchSource`]); see [`train_source`].
pub fn train(
    model: &ModelConfig,
    cfg: &TrainConfig,
    train_set: &crate::Dataset,
    val_set: Option<&crate::Dataset>,
    out_dir: &Path,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainReport, ZooError> {
    train_source(model, cfg, train_set, val_set.map(|v| v as &dyn BatchSource), out_dir, progress)
}

/// Trains `model` on `train_set`, writing checkpoints under `out_dir/checkpoints/` and the final model
/// to `out_dir/model/`. The callback runs after every step; returning `ControlFlow::Break` stops the
/// run at once (like a kill: the latest checkpoint stays, and `resume` continues from it), giving
/// [`ZooError::Interrupted`].
pub fn train_source(
    model: &ModelConfig,
    cfg: &TrainConfig,
    train_set: &dyn BatchSource,
    val_set: Option<&dyn BatchSource>,
    out_dir: &Path,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainReport, ZooError> {
    model.validate()?;
    cfg.validate()?;
    check_source("train", train_set, model)?;
    if let Some(v) = val_set {
        check_source("val", v, model)?;
    }
    let with_prior;
    let model = match sigma_prior(model, cfg, val_set.unwrap_or(train_set))? {
        Some((prior, cross)) => {
            with_prior = ModelConfig { sigma_prior: Some(prior), sigma_prior_cross: cross, ..model.clone() };
            &with_prior
        }
        None => model,
    };
    std::fs::create_dir_all(out_dir).map_err(|e| ZooError::io(out_dir, "creating", e))?;
    let ckpt_root = out_dir.join("checkpoints");
    let devices = cfg.device_list().into_iter().map(|k| k.device().map(|d| d.autodiff())).collect::<Result<Vec<_>, _>>()?;
    let ad = devices[0].clone();

    let mut optim: ModuleOptimizer = adam_optimizer(cfg.adam_epsilon as f32, cfg.grad_clip_norm.map(|c| c as f32));
    let mut best_net: Option<TrajectoryNet> = None;
    let latest = if cfg.resume { latest_checkpoint(&ckpt_root)? } else { None };
    let resumed_from;
    let (net, mut st) = match latest {
        Some(dir) => {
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
                    "the checkpoint was trained with another schedule (iterations, batch, learning rate, decay, ε or seed)",
                ));
            }
            let net = load_weights(TrajectoryNet::new(model, &ad), &dir.join("model.bpk"))?;
            let path = dir.join("optim.bpk");
            optim = optim.load(&path).map_err(|e| ZooError::Record { path, reason: e.to_string() })?;
            let best_path = dir.join("best.bpk");
            if best_path.exists() {
                best_net = Some(load_weights(TrajectoryNet::new(model, &ad), &best_path)?.valid());
            }
            resumed_from = Some(st.iteration);
            (net, st)
        }
        None => {
            ad.seed(cfg.seed);
            let net = match &cfg.init_from {
                Some(dir) => fine_tune_init(model, dir, &ad)?,
                None => TrajectoryNet::new(model, &ad),
            };
            resumed_from = None;
            let st = RunState {
                iteration: 0,
                epoch: 0,
                batch_in_epoch: 0,
                best: None,
                since_best: 0,
                history: Vec::new(),
                recent_losses: Vec::new(),
                model: model.clone(),
                train: cfg.clone(),
            };
            (net, st)
        }
    };

    let mut slot = Some(net);
    let started = Instant::now();
    let mut samples_done = 0usize;
    let mut stopped_early = false;
    'epochs: while st.iteration < cfg.iterations && !stopped_early {
        let batches = epoch_batches(train_set.len(), cfg.global_batch(), cfg.seed, st.epoch);
        let start = st.batch_in_epoch.min(batches.len());
        let remaining = (cfg.iterations - st.iteration) as usize;
        let todo: Vec<Vec<usize>> = batches[start..].iter().take(remaining).cloned().collect();
        let mut interrupted = false;
        let result: Result<(), ZooError> = std::thread::scope(|scope| {
            let loader = Loader::spawn(scope, train_set, todo, cfg.loader_threads, cfg.prefetch);
            for hb in loader {
                let hb = hb?;
                let iteration = st.iteration;
                let lr = cfg.learning_rate_at(iteration);
                let Some(cur) = slot.take() else {
                    return Err(ZooError::Interrupted("network lost after a failed step".into()));
                };
                // Dropout masks depend only on (seed, iteration, device): a resumed run draws the same ones.
                let seed = |i: usize| mix(cfg.seed.wrapping_add((i as u64).wrapping_mul(0xA076_1D64_78BD_642F)), iteration);
                let optim_ref = &mut optim;
                let (net, loss_value) = on_cpu_pool(&devices[0], || -> Result<(TrajectoryNet, f64), ZooError> {
                    let (grads, loss_value) = data_parallel_grads(&cur, &hb, &devices, &seed)?;
                    if !loss_value.is_finite() {
                        return Err(ZooError::Output(format!("training loss is {loss_value} at iteration {iteration}")));
                    }
                    // The module moves into the step (no clone), so unshared tensors are updated in place.
                    Ok((optim_ref.step(lr, cur, grads), loss_value))
                })?;
                st.iteration += 1;
                st.batch_in_epoch += 1;
                samples_done += hb.len;
                st.recent_losses.push(loss_value);
                if st.recent_losses.len() > 100 {
                    st.recent_losses.remove(0);
                }
                let done = st.iteration >= cfg.iterations;
                let mut val = None;
                if let Some(v) = val_set
                    && (st.iteration % cfg.val_every == 0 || done)
                {
                    let m = validate(&net.valid(), v, cfg, st.iteration)?;
                    st.history.push(m);
                    if st.best.is_none_or(|b| cfg.select_by.key(&m) < cfg.select_by.key(&b)) {
                        st.best = Some(m);
                        st.since_best = 0;
                        // `valid()` snapshots the weights and batch-norm running statistics (a clone would share the
                        // running statistics, which later steps keep updating).
                        best_net = Some(net.valid());
                    } else {
                        st.since_best += 1;
                    }
                    if cfg.patience.is_some_and(|p| st.since_best >= p) {
                        stopped_early = true;
                    }
                    val = Some(m);
                }
                let mut checkpoint = None;
                if st.iteration % cfg.checkpoint_every == 0 || done || stopped_early {
                    checkpoint = Some(write_checkpoint(&ckpt_root, &st, &net, &optim, best_net.as_ref())?);
                }
                let secs = started.elapsed().as_secs_f64();
                let p = TrainProgress {
                    iteration: st.iteration,
                    total: cfg.iterations,
                    epoch: st.epoch,
                    loss: loss_value,
                    learning_rate: lr,
                    samples_per_sec: samples_done as f64 / secs.max(1e-9),
                    val,
                    checkpoint,
                };
                slot = Some(net);
                if progress(&p).is_break() {
                    interrupted = true;
                    return Ok(());
                }
                if done || stopped_early {
                    return Ok(());
                }
            }
            Ok(())
        });
        result?;
        if interrupted {
            return Err(ZooError::Interrupted(format!("stopped by the caller after iteration {}", st.iteration)));
        }
        if st.iteration >= cfg.iterations || stopped_early {
            break 'epochs;
        }
        st.epoch += 1;
        st.batch_in_epoch = 0;
    }

    let final_net = match (best_net, slot) {
        (Some(b), _) => b,
        (None, Some(n)) => n.valid(),
        (None, None) => return Err(ZooError::Interrupted("network lost after a failed step".into())),
    };
    let model_dir = out_dir.join("model");
    save_model_dir(&final_net, &model_dir)?;
    let secs = started.elapsed().as_secs_f64();
    let report = TrainReport {
        model_dir,
        iterations: st.iteration,
        resumed_from,
        final_train_loss: if st.recent_losses.is_empty() {
            f64::NAN
        } else {
            st.recent_losses.iter().sum::<f64>() / st.recent_losses.len() as f64
        },
        best_val: st.best,
        history: st.history,
        stopped_early,
        samples_per_sec: samples_done as f64 / secs.max(1e-9),
        seconds: secs,
    };
    write_atomic(
        &out_dir.join("train_report.json"),
        &serde_json::to_vec_pretty(&report).map_err(|e| ZooError::Json { path: out_dir.join("train_report.json"), source: e })?,
    )?;
    Ok(report)
}

fn check_source(name: &str, s: &dyn BatchSource, model: &ModelConfig) -> Result<(), ZooError> {
    if s.is_empty() {
        return Err(ZooError::data(name, "no samples"));
    }
    if s.raster_size() != model.raster.size {
        return Err(ZooError::data(name, format!("rasters are {} px, the model reads {} px", s.raster_size(), model.raster.size)));
    }
    if s.horizon() != model.horizon {
        return Err(ZooError::data(name, format!("targets have H = {}, the model predicts H = {}", s.horizon(), model.horizon)));
    }
    Ok(())
}

/// SplitMix64 of (seed, iteration): the per-step RNG seed.
fn mix(seed: u64, iteration: u64) -> u64 {
    let mut z = seed ^ iteration.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Host batch → (image `[N,3,n,n]`, state `[N,3]`, target `[N,H,2]`) tensors on `device`.
pub(crate) fn to_tensors(hb: &HostBatch, device: &Device) -> (Tensor<4>, Tensor<2>, Tensor<3>) {
    let (n, s, h) = (hb.len, hb.size, hb.horizon);
    let image = Tensor::from_data(TensorData::new(hb.images.clone(), [n, 3, s, s]), device);
    let state = Tensor::from_data(TensorData::new(hb.states.clone(), [n, 3]), device);
    let target = Tensor::from_data(TensorData::new(hb.targets.clone(), [n, h, 2]), device);
    (image, state, target)
}

pub(crate) fn scalar(t: Tensor<1>) -> Result<f64, ZooError> {
    let v = t.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?;
    v.first().map(|&x| x as f64).ok_or_else(|| ZooError::Output("empty loss tensor".into()))
}

/// Mean loss and displacement over (the first `val_max_samples` of) `set`, no dropout.
pub fn validate(net: &TrajectoryNet, set: &dyn BatchSource, cfg: &TrainConfig, iteration: u64) -> Result<ValMetrics, ZooError> {
    let n = cfg.val_max_samples.map_or(set.len(), |m| m.min(set.len()));
    let batches = sequential_batches(n, cfg.batch_size);
    let device = cfg.device.device()?;
    let (mut loss_sum, mut de_sum, mut count) = (0.0, 0.0, 0usize);
    std::thread::scope(|scope| {
        for hb in Loader::spawn(scope, set, batches, cfg.loader_threads, cfg.prefetch) {
            let hb = hb?;
            let (image, state, target) = to_tensors(&hb, &device);
            let (l, de) = on_cpu_pool(&device, || -> Result<(f64, f64), ZooError> {
                let out = net.forward(image, state, DropoutMode::Off);
                Ok((scalar(loss::loss(&out, target.clone()))?, scalar(loss::mean_displacement(out.xy, target))?))
            })?;
            loss_sum += l * hb.len as f64;
            de_sum += de * hb.len as f64;
            count += hb.len;
        }
        Ok::<(), ZooError>(())
    })?;
    let c = count.max(1) as f64;
    Ok(ValMetrics { iteration, loss: loss_sum / c, displacement_m: de_sum / c, samples: count })
}

pub(crate) fn load_weights(net: TrajectoryNet, path: &Path) -> Result<TrajectoryNet, ZooError> {
    net.try_load_file(path).map_err(|e| ZooError::Record { path: path.to_path_buf(), reason: e.to_string() })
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

fn latest_checkpoint(root: &Path) -> Result<Option<PathBuf>, ZooError> {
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

/// Writes `ckpt-<iteration>/` completely (model, Adam state, best weights, state.json), then points
/// `latest.json` at it with an atomic rename, then removes older checkpoint directories. A crash at
/// any point leaves `latest.json` naming a complete checkpoint.
fn write_checkpoint(
    root: &Path,
    st: &RunState,
    net: &TrajectoryNet,
    optim: &ModuleOptimizer,
    best: Option<&TrajectoryNet>,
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

/// Per-step σ scales: σ̂ (or σ_along) and, for along/cross σ, σ_cross.
type SigmaPrior = (Vec<f64>, Option<Vec<f64>>);

/// The per-step σ̂ scale [`SigmaInit::FromErrors`] gives `model`: the RMS displacement error per step
/// of the Eq. 2 model `cfg.init_from` on (the first `val_max_samples` of) `set`; `None` when it does
/// not apply (another init, no Eq. 2 source, or a prior already set). Deterministic, so a resumed run
/// computes the same prior.
///
/// For a model with along/cross σ ([`crate::SigmaKind::AlongCross`]) the two scales are the point
/// model's RMS along-track and cross-track errors per step, in its own direction of travel
/// ([`loss::travel_directions`], the frame the fine-tuned σ are defined in): the Gaussian
/// maximum-likelihood σ of each component. Returned as (along, Some(cross)).
fn sigma_prior(model: &ModelConfig, cfg: &TrainConfig, set: &dyn BatchSource) -> Result<Option<SigmaPrior>, ZooError> {
    let Some(dir) = &cfg.init_from else { return Ok(None) };
    if cfg.sigma_init != SigmaInit::FromErrors || model.loss != LossKind::Nll || model.sigma_prior.is_some() {
        return Ok(None);
    }
    let source = ModelConfig::load(&dir.join(crate::infer::trained::CONFIG_FILE))?;
    if source.loss != LossKind::Mse {
        return Ok(None);
    }
    let along_cross = model.along_cross();
    let device = cfg.device.device()?;
    let net = load_weights(TrajectoryNet::new(&source, &device), &dir.join(crate::infer::trained::WEIGHTS_FILE))?.valid();
    let n = cfg.val_max_samples.map_or(set.len(), |m| m.min(set.len()));
    let h = model.horizon;
    // Per step: Σ d² (isotropic), or Σ e_a² and Σ e_c² (along/cross).
    let mut sums = vec![0.0f64; h];
    let mut sums_cross = vec![0.0f64; h];
    let mut count = 0usize;
    std::thread::scope(|scope| {
        for hb in Loader::spawn(scope, set, sequential_batches(n, cfg.batch_size), cfg.loader_threads, cfg.prefetch) {
            let hb = hb?;
            let (image, state, target) = to_tensors(&hb, &device);
            let values = on_cpu_pool(&device, || {
                let out = net.forward(image, state, DropoutMode::Off);
                let t = if along_cross {
                    let dirs = loss::travel_directions(out.xy.clone());
                    loss::along_cross_errors(out.xy, target, dirs).powi_scalar(2)
                } else {
                    let [b, _, _] = out.xy.dims();
                    loss::squared_displacement(out.xy, target).reshape([b, h, 1])
                };
                t.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))
            })?;
            if along_cross {
                for (i, c) in values.chunks_exact(2).enumerate() {
                    sums[i % h] += c[0] as f64;
                    sums_cross[i % h] += c[1] as f64;
                }
            } else {
                for (i, v) in values.iter().enumerate() {
                    sums[i % h] += *v as f64;
                }
            }
            count += hb.len;
        }
        Ok::<(), ZooError>(())
    })?;
    if count == 0 {
        return Ok(None);
    }
    // σ̂_h = σ_min + prior_h · softplus(raw), and the fine-tune starts at softplus(raw) = 1.
    let prior = |sums: &[f64]| sums.iter().map(|s| ((s / count as f64).sqrt() - model.sigma_min).max(model.sigma_min)).collect();
    Ok(Some((prior(&sums), along_cross.then(|| prior(&sums_cross)))))
}

/// Builds the Eq. 5 network for `model` from a trained model at `dir` (§4: "initialized with a
/// corresponding model without uncertainty and then fine-tuned").
fn fine_tune_init(model: &ModelConfig, dir: &Path, device: &Device) -> Result<TrajectoryNet, ZooError> {
    let sc = ModelConfig::load(&dir.join(crate::infer::trained::CONFIG_FILE))?;
    let rec = dir.display().to_string();
    let same = sc.backbone == model.backbone
        && sc.width == model.width
        && sc.use_state == model.use_state
        && sc.head_size == model.head_size
        && sc.decoder == model.decoder
        && sc.horizon == model.horizon
        && sc.kinematic_prior == model.kinematic_prior
        && sc.raster.size == model.raster.size;
    if !same {
        return Err(ZooError::config(
            rec,
            "model",
            "init_from must have the same backbone, width, state input, head size, decoder, horizon, kinematic prior and raster size",
        ));
    }
    // Loaded straight onto the (autodiff) training device.
    let mut net = load_weights(TrajectoryNet::new(&sc, device), &dir.join(crate::infer::trained::WEIGHTS_FILE))?;
    let fresh = TrajectoryNet::new(model, device);
    // softplus(raw) at the start: 0.1 (× the 10 m position scale = 1 m), or 1 (× the per-step prior);
    // one σ column (Eq. 5) or two (σ_along, σ_cross).
    let start = |prior: &Option<Vec<f64>>| if prior.is_some() { 1.0 } else { 0.1 };
    let starts = if model.along_cross() {
        vec![start(&model.sigma_prior), start(&model.sigma_prior_cross)]
    } else {
        vec![start(&model.sigma_prior)]
    };
    net.decoder = match (net.decoder, fresh.decoder, sc.loss, model.loss) {
        (d, _, a, b) if a == b && sc.per_step() == model.per_step() => d,
        (DecoderNet::Fc(old), DecoderNet::Fc(_), LossKind::Mse, LossKind::Nll) => DecoderNet::Fc(widen_output(old, model.horizon, &starts)),
        (DecoderNet::Lstm(mut old), DecoderNet::Lstm(_), LossKind::Mse, LossKind::Nll) => {
            old.output = widen_output(old.output, 1, &starts);
            DecoderNet::Lstm(old)
        }
        _ => {
            return Err(ZooError::config(
                rec,
                "loss",
                "can only fine-tune an Eq. 5 model (isotropic or along/cross σ) from an Eq. 2 model, or continue the same loss and σ kind",
            ));
        }
    };
    net.set_config(model.clone());
    Ok(net)
}

/// An output layer of `steps × 2` (x, y per step) → `steps × (2 + k)` (x, y, then k = `starts.len()`
/// raw σ: one for Eq. 5, σ_along and σ_cross for along/cross σ): x, y copied, each σ column
/// zero-weighted with bias softplus⁻¹(`start`), so σ starts at `start` × its scale (0.1 × the 10 m
/// position scale ≈ 1 m, or 1 × the per-step prior).
fn widen_output(old: Linear, steps: usize, starts: &[f64]) -> Linear {
    let w = old.weight.val();
    let [d, _] = w.dims();
    let k = starts.len();
    let device = w.device();
    let w3 = Tensor::cat(vec![w.reshape([d, steps, 2]), Tensor::zeros([d, steps, k], &device)], 2).reshape([d, steps * (2 + k)]);
    let b = old.bias.map(|b| b.val()).unwrap_or_else(|| Tensor::zeros([steps * 2], &device));
    let raw: Vec<f32> = (0..steps).flat_map(|_| starts.iter().map(|s| (s.exp() - 1.0).ln() as f32)).collect();
    let raw = Tensor::<2>::from_data(TensorData::new(raw, [steps, k]), &device);
    let b3 = Tensor::cat(vec![b.reshape([steps, 2]), raw], 1).reshape([steps * (2 + k)]);
    // `detach()`: parameters must be leaves of the autodiff graph.
    Linear { weight: Param::from_tensor(w3.detach()), bias: Some(Param::from_tensor(b3.detach())) }
}

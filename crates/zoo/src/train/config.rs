//! The run's settings and what it reports: [`TrainConfig`] (hyper-parameters and run control, saved
//! beside every checkpoint), [`SigmaInit`], [`SelectBy`], and the [`TrainProgress`] / [`ValMetrics`] /
//! [`TrainReport`] a run hands back.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::device::DeviceKind;
use crate::error::ZooError;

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
    /// Ramp the learning rate up linearly over the first this many steps (step i at (i + 1) / n of
    /// its rate); 0, the default and the paper's setting: no ramp. A fine-tune starts a fresh Adam,
    /// whose first steps move every weight by about the full learning rate (its second-moment
    /// estimate holds only a few gradients yet), and on some data orders that knocks a trained
    /// network off its positions before the fine-tune's loss can guide it back.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub warmup_steps: u64,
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
    /// Validate on at most this many samples, spread evenly over the set
    /// ([`spread_batches`](crate::spread_batches)); `None` = all.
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
    /// Validate, select and save an exponential moving average of the weights (and batch-norm
    /// statistics) with this decay per step, instead of the last weights: `w̄ ← d_t·w̄ + (1 − d_t)·w`
    /// with `d_t = min(d, (1 + t)/(10 + t))`, so it averages about the last 1 / (1 − d) steps; a
    /// fine-tune (`init_from`) averages from the trained weights it starts from, at `d` from the
    /// first step. `None` (the default, and the paper: its last weights): no average. The average moves less than the
    /// iterate with the data order, dropout masks and the CPU's rounding.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_average: Option<f64>,
    /// Augmentation beyond the paper: each training sample is seen in its actor frame turned by an
    /// angle drawn uniformly from ±`rotation_deg` degrees (raster, past positions and targets
    /// together, [`render_batch_turned`](crate::render_batch_turned)), a fresh angle at every
    /// step, drawn from (seed, iteration, position in the global batch) so a resumed run and any
    /// number of ranks draw the same ones. It is the same motion seen by an actor whose heading
    /// estimate is off by that angle; validation and inference never turn. 0 (the default and the
    /// paper): no rotation. At most 45.
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub rotation_deg: f64,
    /// Augmentation beyond the paper: each past position of a training sample's state input
    /// ([`ModelConfig::state_history`](crate::ModelConfig::state_history)) moves by independent
    /// Gaussian noise of this standard deviation, metres per coordinate, a fresh draw at every step
    /// from (seed, iteration, position in the global batch), as the rotation's: a tracker's jitter
    /// on the box centre. The current state (speed, acceleration, turn rate; the position is the
    /// frame's origin) and the raster are not touched; validation and inference never add noise. The
    /// noise is the network's input alone: a fitted linear prior
    /// ([`ModelConfig::linear_prior`](crate::ModelConfig::linear_prior)) reads the same state row, so
    /// each target moves by the prior's response to the noise and the prior acts as if on the clean
    /// positions. 0 (the default and the paper): none. At most 1; a model without past positions
    /// refuses any other value.
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub state_noise_m: f64,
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
            warmup_steps: 0,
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
            weight_average: None,
            rotation_deg: 0.0,
            state_noise_m: 0.0,
            loader_threads: 1,
            prefetch: 2,
        }
    }
}

impl TrainConfig {
    /// The learning rate of step `iteration` (0-based): lr₀ · decay^⌊iteration / every⌋, times
    /// (iteration + 1) / `warmup_steps` during the warm-up.
    pub fn learning_rate_at(&self, iteration: u64) -> f64 {
        let rate = self.learning_rate * self.lr_decay.powi((iteration / self.lr_decay_every.max(1)) as i32);
        if iteration < self.warmup_steps { rate * (iteration + 1) as f64 / self.warmup_steps as f64 } else { rate }
    }

    /// Why a run of this config ended before its last step, for a log line: `stopped early of
    /// <iterations>: <patience> validation(s) without a new best`; `None` when `report` ran to the end.
    pub fn early_stop_note(&self, report: &TrainReport) -> Option<String> {
        match (report.stopped_early, self.patience) {
            (true, Some(p)) => {
                Some(format!("stopped early of {}: {p} validation{} without a new best", self.iterations, if p == 1 { "" } else { "s" }))
            }
            _ => None,
        }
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
        if let Some(d) = self.weight_average {
            Self::check_weight_average(d)?;
        }
        Self::check_rotation(self.rotation_deg)?;
        Self::check_state_noise(self.state_noise_m)
    }

    /// Checks a state-noise augmentation ([`TrainConfig::state_noise_m`]): in [0, 1] metres.
    pub fn check_state_noise(metres: f64) -> Result<(), ZooError> {
        if !(metres.is_finite() && (0.0..=1.0).contains(&metres)) {
            return Err(ZooError::config("train config", "state_noise_m", format!("{metres} m is not in [0, 1]")));
        }
        Ok(())
    }

    /// Checks a rotation augmentation ([`TrainConfig::rotation_deg`]): in [0, 45] degrees.
    pub fn check_rotation(degrees: f64) -> Result<(), ZooError> {
        if !(degrees.is_finite() && (0.0..=45.0).contains(&degrees)) {
            return Err(ZooError::config("train config", "rotation_deg", format!("{degrees}° is not in [0, 45]")));
        }
        Ok(())
    }

    /// Checks a weight-average decay ([`TrainConfig::weight_average`]): in [0, 1).
    pub fn check_weight_average(decay: f64) -> Result<(), ZooError> {
        if !(decay.is_finite() && (0.0..1.0).contains(&decay)) {
            return Err(ZooError::config("train config", "weight_average", format!("{decay} is not in [0, 1)")));
        }
        Ok(())
    }

    /// The fields that define the optimisation trajectory (a resumed run must match them).
    pub(super) fn schedule_key(&self) -> ScheduleKey {
        (
            self.warmup_steps,
            self.iterations,
            self.batch_size,
            self.device_list().len(),
            self.learning_rate.to_bits(),
            self.lr_decay.to_bits(),
            self.lr_decay_every,
            self.adam_epsilon.to_bits(),
            self.seed,
            self.grad_clip_norm.map(f64::to_bits),
            self.weight_average.map(f64::to_bits),
            (self.rotation_deg.to_bits(), self.state_noise_m.to_bits()),
        )
    }

    /// The frame rotation (radians) of the sample at position `position` of global batch
    /// `iteration` ([`TrainConfig::rotation_deg`]): uniform in ±`rotation_deg`, 0 without it.
    pub fn frame_rotation(&self, iteration: u64, position: usize) -> f64 {
        if self.rotation_deg == 0.0 {
            return 0.0;
        }
        let bits = crate::seed::mix(crate::seed::mix(self.seed ^ 0x524F_5441_5445, iteration), position as u64);
        let u = (bits >> 11) as f64 / (1u64 << 53) as f64;
        self.rotation_deg.to_radians() * (2.0 * u - 1.0)
    }

    /// The state noise (metres, [`TrainConfig::state_noise_m`]) on coordinate `index` (x₋₁, y₋₁,
    /// x₋₂, …) of the past positions of the sample at position `position` of global batch
    /// `iteration`: standard normal (Box–Muller) times `state_noise_m`, 0 without it.
    pub fn state_noise(&self, iteration: u64, position: usize, index: usize) -> f64 {
        if self.state_noise_m == 0.0 {
            return 0.0;
        }
        let base = crate::seed::mix(crate::seed::mix(self.seed ^ 0x5354_4154_454E, iteration), position as u64);
        let bits = crate::seed::mix(base, index as u64);
        let unit = |b: u64| ((b >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let (u1, u2) = (unit(bits), unit(crate::seed::mix(bits, 1)));
        self.state_noise_m * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// [`TrainConfig::schedule_key`]: warm-up, iterations, batch, devices, learning rate, decay, decay
/// interval, ε, seed, clipping, weight average, rotation and state noise (floats as bits).
pub(super) type ScheduleKey = (u64, u64, usize, usize, u64, u64, u64, u64, u64, Option<u64>, Option<u64>, (u64, u64));

fn is_zero(n: &u64) -> bool {
    *n == 0
}

fn is_zero_f64(x: &f64) -> bool {
    *x == 0.0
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
    /// ([`ModelConfig::sigma_prior`](crate::ModelConfig::sigma_prior)). Errors grow tenfold over 3 s, so a constant start leaves a short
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

/// The outcome of [`train`](super::trainer::train).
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
    /// Training throughput, samples per second (of the global batch: all ranks of a job together).
    pub samples_per_sec: f64,
    /// Wall time of this process, seconds.
    pub seconds: f64,
    /// The ranks of the job ([`crate::collective`]; 1 for one process).
    #[serde(default = "one")]
    pub ranks: usize,
    /// Seconds this process spent in the step's collectives (the gradient all-reduce, and the
    /// waiting for slower ranks inside it); 0 for one process.
    #[serde(default)]
    pub collective_seconds: f64,
}

fn one() -> usize {
    1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_warm_up_ramps_the_learning_rate_then_the_decay_takes_over() {
        let plain = TrainConfig { learning_rate: 1e-3, lr_decay: 0.5, lr_decay_every: 4, ..TrainConfig::default() };
        let warm = TrainConfig { warmup_steps: 4, ..plain.clone() };
        let rates: Vec<f64> = (0..6).map(|i| warm.learning_rate_at(i)).collect();
        assert_eq!(rates, vec![0.25e-3, 0.5e-3, 0.75e-3, 1e-3, 0.5e-3, 0.5e-3]);
        assert_eq!(plain.learning_rate_at(0), 1e-3, "no warm-up by default");
        // Another warm-up is another schedule: a checkpoint of one does not resume the other.
        assert_ne!(plain.schedule_key(), warm.schedule_key());
        assert_ne!(plain.schedule_key(), TrainConfig { weight_average: Some(0.99), ..plain.clone() }.schedule_key());
        // Unset, neither is written, so configs from before them keep their form.
        let json = serde_json::to_string(&plain).unwrap_or_default();
        assert!(!json.contains("warmup_steps") && !json.contains("weight_average"), "{json}");
    }
}

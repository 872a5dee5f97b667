//! Fine-tuning an Eq. 5 model (isotropic or along/cross σ) from a trained Eq. 2 one (§4): the point
//! model's layers are copied, the output layer widened by zero-weighted σ columns, and σ̂ starts at
//! 1 m or at the point model's RMS errors per step ([`SigmaInit::FromErrors`]).

use actorcast_kernels::on_cpu_pool;
use std::path::Path;

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};

use super::config::{SigmaInit, TrainConfig};
use super::data::{BatchSource, Loader, spread_batches};
use super::loss;
use crate::batch::to_tensors;
use crate::error::ZooError;
use crate::model_dir::{CONFIG_FILE, WEIGHTS_FILE, load_weights};
use crate::models::{DecoderNet, DropoutMode, LossKind, ModelConfig, TrajectoryNet};

/// Per-step σ scales: σ̂ (or σ_along) and, for along/cross σ, σ_cross.
type SigmaPrior = (Vec<f64>, Option<Vec<f64>>);

/// The per-step σ̂ scale [`SigmaInit::FromErrors`] gives `model`: the RMS displacement error per step
/// of the Eq. 2 model `cfg.init_from` on `set` (at most `val_max_samples` of it, spread evenly); `None` when it does
/// not apply (another init, no Eq. 2 source, or a prior already set). Deterministic, so a resumed run
/// computes the same prior.
///
/// For a model with along/cross σ ([`crate::SigmaKind::AlongCross`]) the two scales are the point
/// model's RMS along-track and cross-track errors per step, in its own direction of travel
/// ([`loss::travel_directions`], the frame the fine-tuned σ are defined in): the Gaussian
/// maximum-likelihood σ of each component. Returned as (along, Some(cross)).
pub(super) fn sigma_prior(model: &ModelConfig, cfg: &TrainConfig, set: &dyn BatchSource) -> Result<Option<SigmaPrior>, ZooError> {
    let Some(dir) = &cfg.init_from else { return Ok(None) };
    if cfg.sigma_init != SigmaInit::FromErrors || model.loss != LossKind::Nll || model.sigma_prior.is_some() {
        return Ok(None);
    }
    let source = ModelConfig::load(&dir.join(CONFIG_FILE))?;
    if source.loss != LossKind::Mse {
        return Ok(None);
    }
    let along_cross = model.along_cross();
    let device = cfg.device.device()?;
    let net = load_weights(source.init(&device), &dir.join(WEIGHTS_FILE))?.valid();
    let h = model.horizon;
    // Per step: Σ d² (isotropic), or Σ e_a² and Σ e_c² (along/cross).
    let mut sums = vec![0.0f64; h];
    let mut sums_cross = vec![0.0f64; h];
    let mut count = 0usize;
    std::thread::scope(|scope| {
        for hb in
            Loader::spawn(scope, set, spread_batches(set.len(), cfg.val_max_samples, cfg.batch_size), cfg.loader_threads, cfg.prefetch)
        {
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
pub(super) fn fine_tune_init(model: &ModelConfig, dir: &Path, device: &Device) -> Result<TrajectoryNet, ZooError> {
    let sc = ModelConfig::load(&dir.join(CONFIG_FILE))?;
    let rec = dir.display().to_string();
    let same = sc.backbone == model.backbone
        && sc.width == model.width
        && sc.use_state == model.use_state
        && sc.state_history == model.state_history
        && sc.head_size == model.head_size
        && sc.decoder == model.decoder
        && sc.horizon == model.horizon
        && sc.kinematic_prior == model.kinematic_prior
        && sc.linear_prior.is_some() == model.linear_prior.is_some()
        && sc.raster.size == model.raster.size;
    if !same {
        return Err(ZooError::config(
            rec,
            "model",
            "init_from must have the same backbone, width, state input (and its past positions), head size, decoder, horizon, kind of prior (kinematic, linear, none) and raster size",
        ));
    }
    // Loaded straight onto the (autodiff) training device.
    let mut net = load_weights(sc.init(device), &dir.join(WEIGHTS_FILE))?;
    let fresh = model.init(device);
    // softplus(raw) at the start: 0.1 (× the 10 m position scale = 1 m), or 1 (× the per-step prior);
    // one σ column (Eq. 5) or two (σ_along, σ_cross).
    let start = |prior: &Option<Vec<f64>>| if prior.is_some() { 1.0 } else { 0.1 };
    let starts = if model.along_cross() {
        vec![start(&model.sigma_prior), start(&model.sigma_prior_cross)]
    } else {
        vec![start(&model.sigma_prior)]
    };
    // A σ probe's pre-activation is g · raw: its bias starts at softplus⁻¹(start) / g.
    let gain = model.sigma_probe.unwrap_or(1.0);
    net.decoder = match (net.decoder, fresh.decoder, sc.loss, model.loss) {
        (d, _, a, b) if a == b && sc.per_step() == model.per_step() => d,
        (DecoderNet::Fc(old), DecoderNet::Fc(_), LossKind::Mse, LossKind::Nll) => {
            DecoderNet::Fc(widen_output(old, model.horizon, &starts, gain))
        }
        (DecoderNet::Lstm(mut old), DecoderNet::Lstm(_), LossKind::Mse, LossKind::Nll) => {
            old.output = widen_output(old.output, 1, &starts, gain);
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
/// zero-weighted with bias softplus⁻¹(`start`) / `gain`, so σ starts at `start` × its scale (0.1 × the
/// 10 m position scale ≈ 1 m, or 1 × the per-step prior) whatever the σ probe's gain.
fn widen_output(old: Linear, steps: usize, starts: &[f64], gain: f64) -> Linear {
    let w = old.weight.val();
    let [d, _] = w.dims();
    let k = starts.len();
    let device = w.device();
    let w3 = Tensor::cat(vec![w.reshape([d, steps, 2]), Tensor::zeros([d, steps, k], &device)], 2).reshape([d, steps * (2 + k)]);
    let b = old.bias.map(|b| b.val()).unwrap_or_else(|| Tensor::zeros([steps * 2], &device));
    let raw: Vec<f32> = (0..steps).flat_map(|_| starts.iter().map(|s| ((s.exp() - 1.0).ln() / gain) as f32)).collect();
    let raw = Tensor::<2>::from_data(TensorData::new(raw, [steps, k]), &device);
    let b3 = Tensor::cat(vec![b.reshape([steps, 2]), raw], 1).reshape([steps * (2 + k)]);
    // `detach()`: parameters must be leaves of the autodiff graph.
    Linear { weight: Param::from_tensor(w3.detach()), bias: Some(Param::from_tensor(b3.detach())) }
}

//! Data-parallel training steps over several devices (synchronous, as PyTorch's DDP and burn's
//! multi-device strategy): every device takes a slice of the step's batch, runs forward and backward
//! on a replica of the network, and the gradients are summed on the first device, which holds the
//! master weights and the optimizer state, before one optimizer step.
//!
//! Each replica's loss is weighted by its share of the batch (`nᵢ / N`), so the summed gradient is
//! the gradient of the whole batch's mean loss: for networks without batch statistics it equals the
//! one-device step on the whole batch to rounding (tested). Batch norm normalises each slice with its
//! own statistics (DDP without synchronised batch norm); the running statistics are the first
//! device's. Replicas are forked from the master weights at the start of every step (the parameter
//! broadcast), so they never drift.
//!
//! Beyond one process the same step needs exactly one collective, the gradient all-reduce, after
//! which every rank takes the same optimizer step: [`super::collective`] (MPI with the `mpi`
//! feature) sums what this module returns over the ranks of a job.

use actorcast_kernels::is_flex;
use std::borrow::Cow;

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::Device;

use crate::batch::{HostBatch, to_tensors};
use crate::error::ZooError;
use crate::models::{DropoutMode, TrajectoryNet};
use crate::train::loss::{self, scalar};

/// One replica's share of a step: its (weighted) gradients, already on the master device, and its
/// weighted loss.
struct Share {
    grads: GradientsParams,
    loss: f64,
}

/// The gradients of the mean Eq. 2 / Eq. 5 loss over `batch`, split across `devices` (autodiff
/// devices; the first holds `net`), summed on the first device, and that mean loss.
///
/// `total` is the sample count the mean runs over: `batch.len` in one process; the global batch
/// when `batch` is one rank's share of it ([`super::collective`]), whose sums over the ranks then
/// give the global batch's mean.
///
/// `seed(i)` seeds the dropout masks of device `i`'s forward pass ([`DropoutMode::Train`]). A
/// replica's pass depends only on its slice, the weights and its seed, so running the replicas in
/// threads gives what running them one after another does, bit for bit
/// (`concurrent_replicas_equal_sequential_ones`). GPU replicas run in their own threads; CPU-only
/// device lists run one after another, since each replica already uses every core and two at once
/// were 1.8× slower per step (MobileNet-v2 ×0.5, 160 px, batch 32 in 2 or 4 slices, 2 cores:
/// 0.27 s sequential against 0.48–0.51 s concurrent).
pub(crate) fn data_parallel_grads(
    net: &TrajectoryNet,
    batch: &HostBatch,
    devices: &[Device],
    seed: &(dyn Fn(usize) -> u64 + Sync),
    total: usize,
) -> Result<(GradientsParams, f64), ZooError> {
    let cpu_only = devices.iter().all(|d| is_flex(d.as_dispatch()));
    replica_grads(net, batch, devices, seed, if cpu_only { Schedule::Sequential } else { Schedule::Concurrent }, total)
}

/// How the replicas of one step run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Schedule {
    /// Each replica in its own thread (when there are several).
    Concurrent,
    /// One after another on the calling thread.
    Sequential,
}

fn replica_grads(
    net: &TrajectoryNet,
    batch: &HostBatch,
    devices: &[Device],
    seed: &(dyn Fn(usize) -> u64 + Sync),
    schedule: Schedule,
    total: usize,
) -> Result<(GradientsParams, f64), ZooError> {
    let Some(master) = devices.first() else {
        return Err(ZooError::Device("no device to train on".into()));
    };
    let slices: Vec<Cow<'_, HostBatch>> =
        if devices.len() == 1 { vec![Cow::Borrowed(batch)] } else { batch.split(devices.len()).into_iter().map(Cow::Owned).collect() };
    let total = total.max(1) as f64;
    let run = |i: usize, part: &HostBatch| -> Result<Share, ZooError> {
        let device = &devices[i];
        let replica = if i == 0 { net.clone() } else { net.clone().fork(device) };
        let (image, state, target) = to_tensors(part, device);
        let out = replica.forward(image, state, DropoutMode::Train { seed: seed(i) });
        let weight = part.len as f64 / total;
        let l = loss::loss(&out, target).mul_scalar(weight);
        let loss = scalar(l.clone())?;
        let grads = GradientsParams::from_grads(l.backward(), &replica);
        let grads = if i == 0 { grads } else { grads.to_device(master, &replica) };
        Ok(Share { grads, loss })
    };
    let shares: Vec<Result<Share, ZooError>> = if schedule == Schedule::Sequential || slices.len() == 1 {
        slices.iter().enumerate().map(|(i, p)| run(i, p.as_ref())).collect()
    } else {
        std::thread::scope(|s| {
            let handles: Vec<_> = slices.iter().enumerate().map(|(i, p)| s.spawn(move || run(i, p.as_ref()))).collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(ZooError::Device("a data-parallel replica's thread panicked".into()))))
                .collect()
        })
    };
    let mut acc = GradientsAccumulator::<TrajectoryNet>::new();
    let mut loss = 0.0;
    for share in shares {
        let share = share?;
        loss += share.loss;
        acc.accumulate(net, share.grads);
    }
    Ok((acc.grads(), loss))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) mod tests {
    use super::*;
    use crate::models::config::{Backbone, Decoder, LossKind, ModelConfig};
    use actorcast_raster::RasterConfig;
    use burn::module::ParamGroup;
    use burn::tensor::Tensor;

    /// MobileNet-v2 ×0.25 with an FC head, Eq. 5, 32 px rasters, no dropout.
    pub(crate) fn mnv2_quarter(head_size: usize) -> ModelConfig {
        ModelConfig {
            backbone: Backbone::MobilenetV2,
            width: 0.25,
            decoder: Decoder::Fc,
            loss: LossKind::Nll,
            dropout: 0.0,
            raster: RasterConfig::with_size_same_view(32),
            head_size,
            ..ModelConfig::default()
        }
    }

    /// `n` deterministic samples of `size` px and horizon `horizon`.
    pub(crate) fn batch(n: usize, size: usize, horizon: usize) -> HostBatch {
        let mut hb = HostBatch::default();
        hb.reset(n, size, horizon, 3);
        for (i, v) in hb.images.iter_mut().enumerate() {
            *v = ((i * 37) % 101) as f32 / 101.0;
        }
        for (i, v) in hb.states.iter_mut().enumerate() {
            *v = ((i * 13) % 7) as f32 / 7.0 - 0.5;
        }
        for (i, v) in hb.targets.iter_mut().enumerate() {
            *v = ((i * 11) % 17) as f32 - 8.0;
        }
        hb
    }

    #[test]
    fn two_replicas_give_the_whole_batch_gradient() {
        let dev = Device::flex().autodiff();
        let cfg = mnv2_quarter(32);
        // Batch norm on its running statistics (frozen, parameters still trainable): the forward pass
        // does not depend on how the batch is split, so the gradients must agree.
        let net = cfg.init(&dev).freeze();
        let group = ParamGroup::ids_from_module(net.clone());
        let net = net.set_require_grad_group(group, true);
        let hb = batch(5, 32, cfg.horizon);
        let seed = |_| 7;
        let (one, l1) = data_parallel_grads(&net, &hb, std::slice::from_ref(&dev), &seed, hb.len).unwrap();
        let (two, l2) = data_parallel_grads(&net, &hb, &[dev.clone(), dev.clone()], &seed, hb.len).unwrap();
        assert!((l1 - l2).abs() < 1e-4 * l1.abs().max(1.0), "losses {l1} vs {l2}");
        let w = net.fc.weight.id;
        let (a, b): (Tensor<2>, Tensor<2>) = (one.get(w).unwrap(), two.get(w).unwrap());
        let scale: f32 = a.clone().abs().max().into_scalar();
        let diff: f32 = (a - b).abs().max().into_scalar();
        assert!(scale > 0.0 && diff <= 1e-4 * scale, "FC weight gradients differ by {diff} (scale {scale})");
    }

    /// The defect of burn's process-wide CPU RNG: replicas drawing dropout masks from it at the same
    /// time computed other losses (AlexNet, first step: 8.93 against 5.42 sequentially). With masks
    /// from explicit seeds, concurrent replicas give the sequential losses and gradients bit for bit.
    #[test]
    fn concurrent_replicas_equal_sequential_ones() {
        let dev = Device::flex().autodiff();
        let cfg = ModelConfig {
            backbone: Backbone::Alexnet,
            width: 0.125,
            decoder: Decoder::Lstm { hidden: 16, increments: true },
            loss: LossKind::Nll,
            dropout: 0.5,
            raster: RasterConfig::with_size_same_view(63),
            head_size: 32,
            ..ModelConfig::default()
        };
        let net = cfg.init(&dev);
        let hb = batch(6, 63, cfg.horizon);
        let devices = [dev.clone(), dev.clone(), dev.clone()];
        let seed = |i: usize| 11 + i as u64;
        for _ in 0..3 {
            let (gs, ls) = replica_grads(&net, &hb, &devices, &seed, Schedule::Sequential, hb.len).unwrap();
            let (gc, lc) = replica_grads(&net, &hb, &devices, &seed, Schedule::Concurrent, hb.len).unwrap();
            assert_eq!(ls.to_bits(), lc.to_bits(), "losses {ls} (sequential) vs {lc} (concurrent)");
            let flat = |g: &GradientsParams| -> (Vec<f32>, Vec<f32>) {
                let w: Tensor<2> = g.get(net.fc.weight.id).unwrap();
                let b: Tensor<1> = g.get(net.fc.bias.as_ref().unwrap().id).unwrap();
                (w.into_data().try_to_vec::<f32>().unwrap(), b.into_data().try_to_vec::<f32>().unwrap())
            };
            let (a, b) = (flat(&gs), flat(&gc));
            assert!(a.0.iter().any(|v| *v != 0.0));
            assert_eq!(a, b, "head gradients differ between sequential and concurrent replicas");
        }
        // The masks are drawn: another seed gives another loss.
        let (_, other) = replica_grads(&net, &hb, &devices, &|i| 99 + i as u64, Schedule::Concurrent, hb.len).unwrap();
        let (_, ls) = replica_grads(&net, &hb, &devices, &seed, Schedule::Sequential, hb.len).unwrap();
        assert_ne!(other.to_bits(), ls.to_bits());
    }

    #[test]
    fn no_device_is_an_error() {
        let dev = Device::flex().autodiff();
        let cfg = ModelConfig { width: 0.25, raster: RasterConfig::with_size_same_view(32), head_size: 16, ..ModelConfig::default() };
        let net = cfg.init(&dev);
        assert!(data_parallel_grads(&net, &batch(2, 32, cfg.horizon), &[], &|_| 0, 2).is_err());
    }
}

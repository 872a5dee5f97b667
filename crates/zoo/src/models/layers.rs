//! Building blocks shared by the four base CNNs: burn layers built with the torchvision settings
//! ([`bn`], [`max_pool`]; convs are `actorcast_kernels::SquareConvConfig`), global average pooling, the width multiplier's channel rounding,
//! and a parameter count that skips batch-norm buffers.

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::seed::mix;

/// Scales a channel count by a width multiplier (at least 1).
pub(crate) fn scaled(c: usize, width: f64) -> usize {
    ((c as f64 * width).round() as usize).max(1)
}

/// Batch norm over `c` channels with burn's defaults (torchvision's ε and momentum).
pub(crate) fn bn(c: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(c).init(device)
}

/// A square max-pool with symmetric explicit padding.
pub(crate) fn max_pool(k: usize, s: usize, pad: usize) -> MaxPool2d {
    MaxPool2dConfig::new([k, k]).with_strides([s, s]).with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad)).init()
}

/// `[N, C, H, W]` → `[N, C]`, the mean over each channel's plane.
pub(crate) fn global_avg_pool(x: Tensor<4>) -> Tensor<2> {
    let [n, c, _, _] = x.dims();
    x.mean_dim(3).mean_dim(2).reshape([n, c])
}

/// Trainable parameters of a module: burn's `num_params` also counts batch-norm running statistics
/// (buffers, not parameters, in torchvision's counts); this skips them.
pub fn trainable_params<M: Module>(m: &M) -> usize {
    struct Count(usize, Vec<String>);
    impl ModuleVisitor for Count {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.1.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.1.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if !matches!(self.1.last().map(String::as_str), Some("running_mean" | "running_var")) {
                self.0 += param.lazy_shape().num_elements();
            }
        }
    }
    let mut c = Count(0, Vec::new());
    m.visit(&mut c);
    c.0
}

/// Inverted dropout of one forward pass: probability `p` (the paper's MC dropout drops "50 % of
/// randomly selected nodes in the fully-connected layers", §4), masks drawn from `seed`.
///
/// The masks come from a ChaCha8 stream of (`seed`, layer) on the host, never from the backend's
/// RNG: burn's CPU backend keeps one process-wide RNG, so replicas running forward passes at the same
/// time interleaved their draws there and computed other losses than the same replicas run one
/// after another (`docs/crates/zoo.md#concurrent-replicas`). With explicit seeds, a forward pass
/// depends on its inputs and its seed only, on any thread and any device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropout {
    /// Probability of dropping a value; `p ≤ 0` is the identity.
    pub p: f64,
    /// Seed of the pass's masks.
    pub seed: u64,
}

impl Dropout {
    /// No dropout.
    pub const OFF: Dropout = Dropout { p: 0.0, seed: 0 };

    /// Dropout with probability `p`, masks from `seed`.
    pub fn new(p: f64, seed: u64) -> Self {
        Dropout { p, seed }
    }

    /// `x` with each value dropped with probability `p` and the kept ones scaled by 1 / (1 − p);
    /// `layer` tells the pass's dropout sites apart (each draws its own stream).
    pub(crate) fn apply<const D: usize>(&self, x: Tensor<D>, layer: u64) -> Tensor<D> {
        if self.p <= 0.0 {
            return x;
        }
        let keep = 1.0 - self.p;
        let dims = x.dims();
        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.seed, layer));
        let scale = (1.0 / keep) as f32;
        let mask: Vec<f32> = (0..dims.iter().product::<usize>()).map(|_| if rng.random::<f64>() < keep { scale } else { 0.0 }).collect();
        let mask = Tensor::<D>::from_data(TensorData::new(mask, dims), &x.device());
        x * mask
    }
}

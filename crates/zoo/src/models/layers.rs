//! Building blocks shared by the four base CNNs: burn layers built with the torchvision settings
//! ([`bn`], [`max_pool`]; convs are `actorcast_kernels::SquareConvConfig`), global average pooling, the width multiplier's channel rounding,
//! and a parameter count that skips batch-norm buffers.

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::{Device, Distribution, Tensor};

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

/// Inverted dropout with probability `p` (identity for `p ≤ 0`).
pub(crate) fn dropout<const D: usize>(x: Tensor<D>, p: f64) -> Tensor<D> {
    if p <= 0.0 {
        return x;
    }
    let keep = 1.0 - p;
    let mask = x.random_like(Distribution::Bernoulli(keep));
    (x * mask).mul_scalar(1.0 / keep)
}

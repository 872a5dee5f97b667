//! # actorcast-kernels
//!
//! The CPU kernels behind actorcast's networks: burn backend extensions on `Flex` / `Autodiff<Flex>`
//! for the layers where burn's generic CPU ops were slow (depthwise, stem and 1 × 1 convolutions, FC
//! layers, training-mode batch norm with a fused activation), the `gemm` calls they share, helpers for
//! reaching `Flex` tensors' buffers, a one-pass Adam, and the glibc allocator settings for training.
//! Every `unsafe` block of the workspace lives here. On other devices each op falls back to burn's own
//! layer or optimizer.
//!
//! The crate knows nothing about the models that use it; its API is one small ops seam:
//!
//! * [`conv2d`]: the one dispatch from a model's convs to these kernels;
//! * [`linear`]: FC layers;
//! * [`HostDense`], [`lstm_cell`]: an FC layer and an LSTM step's gates on host slices, for
//!   inference (the head and decoder of a forecast);
//! * [`batch_norm`], [`batch_norm_act`] with an [`Activation`], and [`relu6`];
//! * [`FusedAdam`] / [`adam_optimizer`]: Adam in one pass per parameter;
//! * [`on_cpu_pool`], [`is_flex`]: running on (and recognising) burn's CPU backend;
//! * [`FoldedConv`] on [`Nhwc`] maps: channels-last inference with batch norm folded in, and
//!   [`InvertedResidual`]: MobileNet-v2's block of three such convs fused band by band;
//! * [`tune_allocator_for_training`]: glibc `malloc` settings for training processes.

mod adam;
mod alloc;
mod batchnorm;
mod dense;
mod depthwise;
mod flex_ext;
mod graph;
mod host_dense;
mod inverted;
mod matmul;
mod nhwc;
mod pointwise;
mod stem;

use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;

pub use adam::{FusedAdam, adam_optimizer};
pub use alloc::tune_allocator_for_training;
pub use batchnorm::{Activation, batch_norm, batch_norm_act, relu6};
pub use dense::linear;
pub use flex_ext::{is_flex, on_cpu_pool};
pub use host_dense::{HostDense, lstm_cell};
pub use inverted::InvertedResidual;
pub use nhwc::{FoldedConv, Nhwc};

/// A conv's forward pass. Depthwise convs go to `depthwise::depthwise_conv2d`; 1 × 1, stride-1,
/// ungrouped, unpadded convs (MobileNet-v2's expansions and projections, ResNet's bottleneck ends) to
/// `pointwise::pointwise_conv2d`: per-sample GEMMs on the same weight parameter; convs on
/// the raster's few channels (the stems) to `stem::stem_conv2d`. Same result as
/// `Conv2d::forward`; on burn's CPU backend they avoid the generic conv backward's transposing copies
/// (≈ 15 % of a MobileNet-v2 training step for the 1 × 1 convs alone).
pub fn conv2d(c: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if pointwise::is_pointwise(c) {
        pointwise::pointwise_conv2d(c, x)
    } else if c.groups > 1 {
        depthwise::depthwise_conv2d(c, x)
    } else if stem::is_stem(c) {
        stem::stem_conv2d(c, x)
    } else {
        c.forward(x)
    }
}

/// The convolutions the models build and [`conv2d`] routes: a square `kernel_size × kernel_size`
/// kernel, one stride for both axes, the same zero padding on every side, groups and an optional
/// bias; [`init`](Self::init) builds burn's `Conv2d` with burn's initialisation.
#[derive(burn::config::Config, Debug)]
pub struct SquareConvConfig {
    /// `[input, output]` channels.
    pub channels: [usize; 2],
    /// The kernel's side (1 for a 1 × 1 conv).
    pub kernel_size: usize,
    /// The stride along both axes.
    #[config(default = 1)]
    pub stride: usize,
    /// Zero padding on each of the four sides.
    #[config(default = 0)]
    pub padding: usize,
    /// Channel groups (the channel count for a depthwise conv).
    #[config(default = 1)]
    pub groups: usize,
    /// Whether the conv adds a per-channel bias.
    #[config(default = false)]
    pub bias: bool,
}

impl SquareConvConfig {
    /// The conv on `device`, its weights (and bias) drawn from burn's RNG.
    pub fn init(&self, device: &burn::tensor::Device) -> Conv2d {
        let (k, s, p) = (self.kernel_size, self.stride, self.padding);
        burn::nn::conv::Conv2dConfig::new(self.channels, [k, k])
            .with_stride([s, s])
            .with_padding(burn::nn::PaddingConfig2d::Explicit(p, p, p, p))
            .with_groups(self.groups)
            .with_bias(self.bias)
            .init(device)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn conv2d_routes_1x1_convs_to_an_equal_op_with_equal_gradients() {
        use burn::tensor::Distribution;
        let dev = Device::flex().autodiff();
        for bias in [false, true] {
            let c = SquareConvConfig::new([6, 5], 1).with_bias(bias).init(&dev);
            let x = Tensor::<4>::random([3, 6, 4, 7], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let (a, b) = (conv2d(&c, x.clone()), c.forward(x.clone()));
            assert_eq!(a.dims(), [3, 5, 4, 7]);
            let diff: f32 = (a.clone() - b.clone()).abs().max().into_scalar();
            assert!(diff < 1e-5, "forward differs by {diff}");
            // Same gradients for the input and the weight.
            let ga = a.sum().backward();
            let gb = b.sum().backward();
            let dx: f32 = (x.grad(&ga).unwrap() - x.grad(&gb).unwrap()).abs().max().into_scalar();
            let dw: f32 = (c.weight.grad(&ga).unwrap() - c.weight.grad(&gb).unwrap()).abs().max().into_scalar();
            assert!(dx < 1e-4 && dw < 1e-4, "gradients differ: x {dx}, w {dw}");
        }
        // Not pointwise (a strided, grouped 3 × 3 conv): routed elsewhere, same output shape.
        let c = SquareConvConfig::new([4, 4], 3).with_stride(2).with_padding(1).with_groups(4).init(&dev);
        let x = Tensor::<4>::random([1, 4, 6, 6], Distribution::Uniform(-1.0, 1.0), &dev);
        assert_eq!(conv2d(&c, x.clone()).dims(), c.forward(x).dims());
    }
}

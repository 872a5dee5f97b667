//! MobileNet-v2's inverted residual block (Sandler et al. §3.3).

use actorcast_kernels::{Activation, SquareConvConfig, batch_norm, batch_norm_act, conv2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::conv_bn::{ConvBn, ConvBnConfig};
use super::layers::bn;

/// One MobileNet-v2 inverted residual: (1 × 1 expansion + BN + ReLU6, when t > 1) → 3 × 3 depthwise
/// (stride here) + BN + ReLU6 → 1 × 1 linear projection + BN; residual when stride 1 and cin = cout.
#[derive(Module, Debug)]
pub struct InvertedResidual {
    pub(crate) expand: Option<ConvBn>,
    pub(crate) dw: Conv2d,
    pub(crate) dw_bn: BatchNorm,
    pub(crate) project: Conv2d,
    pub(crate) project_bn: BatchNorm,
    pub(crate) residual: bool,
}

/// An [`InvertedResidual`]: `channels` `[in, out]`, the expansion factor `t` (hidden width `in × t`;
/// 1: no expansion conv) and the depthwise conv's stride (Sandler et al. Table 2's `t`, `c`, `s`).
#[derive(Config, Debug)]
pub struct InvertedResidualConfig {
    /// `[input, output]` channels.
    pub channels: [usize; 2],
    /// The expansion factor `t`.
    pub expansion: usize,
    /// The depthwise conv's stride `s` (the first block of a stage; 1 for the others).
    #[config(default = 1)]
    pub stride: usize,
}

impl InvertedResidualConfig {
    /// The block on `device`.
    pub fn init(&self, device: &Device) -> InvertedResidual {
        let ([cin, cout], t, stride) = (self.channels, self.expansion, self.stride);
        let hidden = cin * t;
        // Parameters are drawn in evaluation order: the expansion first, then the literal's fields as
        // written (seeded weights depend on it; `tests/it/init_golden.rs` pins it).
        let expand = (t != 1).then(|| ConvBnConfig::new(SquareConvConfig::new([cin, hidden], 1)).init(device));
        InvertedResidual {
            expand,
            dw: SquareConvConfig::new([hidden, hidden], 3).with_stride(stride).with_padding(1).with_groups(hidden).init(device),
            dw_bn: bn(hidden, device),
            project: SquareConvConfig::new([hidden, cout], 1).init(device),
            project_bn: bn(cout, device),
            residual: stride == 1 && cin == cout,
        }
    }
}

impl InvertedResidual {
    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = match &self.expand {
            Some(e) => e.forward_act(x.clone(), Activation::Relu6),
            None => x.clone(),
        };
        let y = batch_norm_act(&self.dw_bn, conv2d(&self.dw, y), Activation::Relu6);
        let y = batch_norm(&self.project_bn, conv2d(&self.project, y));
        if self.residual { y + x } else { y }
    }
}

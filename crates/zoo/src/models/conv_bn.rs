//! Conv + batch norm (+ a fused activation): MobileNet-v2's expansions, ResNet's projection shortcuts.

use actorcast_kernels::{Activation, SquareConvConfig, batch_norm_act, conv2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::layers::bn;

/// A conv followed by batch norm (no activation).
#[derive(Module, Debug)]
pub struct ConvBn {
    pub(crate) conv: Conv2d,
    pub(crate) bn: BatchNorm,
}

/// A [`ConvBn`]: its conv (no bias; batch norm follows) over `conv.channels[1]` outputs.
#[derive(Config, Debug)]
pub struct ConvBnConfig {
    /// The conv.
    pub conv: SquareConvConfig,
}

impl ConvBnConfig {
    /// The block on `device`: the conv's weights drawn first, then the batch norm's.
    pub fn init(&self, device: &Device) -> ConvBn {
        ConvBn { conv: self.conv.init(device), bn: bn(self.conv.channels[1], device) }
    }
}

impl ConvBn {
    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_act(x, Activation::Identity)
    }

    pub(crate) fn forward_act(&self, x: Tensor<4>, act: Activation) -> Tensor<4> {
        batch_norm_act(&self.bn, conv2d(&self.conv, x), act)
    }
}

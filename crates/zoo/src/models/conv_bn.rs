//! Conv + batch norm (+ a fused activation): MobileNet-v2's expansions, ResNet's projection shortcuts.

use actorcast_kernels::{Activation, batch_norm_act, conv2d};
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::layers::{bn, conv};

/// A conv followed by batch norm (no activation).
#[derive(Module, Debug)]
pub struct ConvBn {
    conv: Conv2d,
    bn: BatchNorm,
}

impl ConvBn {
    pub(crate) fn new(cin: usize, cout: usize, k: usize, stride: usize, pad: usize, groups: usize, device: &Device) -> Self {
        Self { conv: conv(cin, cout, k, stride, pad, groups, false, device), bn: bn(cout, device) }
    }

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_act(x, Activation::Identity)
    }

    pub(crate) fn forward_act(&self, x: Tensor<4>, act: Activation) -> Tensor<4> {
        batch_norm_act(&self.bn, conv2d(&self.conv, x), act)
    }
}

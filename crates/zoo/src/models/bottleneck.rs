//! ResNet v1.5's bottleneck block (the stride on the 3 × 3 conv, as torchvision).

use actorcast_kernels::{Activation, batch_norm, batch_norm_act, conv2d};
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::conv_bn::ConvBn;
use super::layers::{bn, conv};

/// A ResNet v1.5 bottleneck: 1 × 1 → 3 × 3 (stride here) → 1 × 1 (×4), BN after each, projection
/// shortcut where the shape changes.
#[derive(Module, Debug)]
pub struct Bottleneck {
    conv1: Conv2d,
    bn1: BatchNorm,
    conv2: Conv2d,
    bn2: BatchNorm,
    conv3: Conv2d,
    bn3: BatchNorm,
    downsample: Option<ConvBn>,
}

impl Bottleneck {
    pub(crate) fn new(cin: usize, planes: usize, stride: usize, device: &Device) -> Self {
        let cout = planes * 4;
        // Parameters are drawn in evaluation order: the shortcut first, then conv1 … bn3 as written
        // below (seeded weights depend on it; `tests/it/init_golden.rs` pins it).
        let downsample = (stride != 1 || cin != cout).then(|| ConvBn::new(cin, cout, 1, stride, 0, 1, device));
        Self {
            conv1: conv(cin, planes, 1, 1, 0, 1, false, device),
            bn1: bn(planes, device),
            conv2: conv(planes, planes, 3, stride, 1, 1, false, device),
            bn2: bn(planes, device),
            conv3: conv(planes, cout, 1, 1, 0, 1, false, device),
            bn3: bn(cout, device),
            downsample,
        }
    }

    /// Output channels (`planes × 4`).
    pub(crate) fn out_channels(&self) -> usize {
        self.bn3.gamma.shape().dims::<1>()[0]
    }

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let y = batch_norm_act(&self.bn1, conv2d(&self.conv1, x), Activation::Relu);
        let y = batch_norm_act(&self.bn2, conv2d(&self.conv2, y), Activation::Relu);
        let y = batch_norm(&self.bn3, conv2d(&self.conv3, y));
        relu(y + identity)
    }
}

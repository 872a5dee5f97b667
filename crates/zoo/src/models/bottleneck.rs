//! ResNet v1.5's bottleneck block (the stride on the 3 × 3 conv, as torchvision).

use actorcast_kernels::{Activation, SquareConvConfig, batch_norm, batch_norm_act, conv2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::conv_bn::{ConvBn, ConvBnConfig};
use super::layers::bn;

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

/// A [`Bottleneck`]: `in_channels`, its `planes` (the 3 × 3 conv's width; `planes × 4` outputs) and
/// the 3 × 3 conv's stride (He et al. Table 1).
#[derive(Config, Debug)]
pub struct BottleneckConfig {
    /// Input channels.
    pub in_channels: usize,
    /// The middle convs' width; the block outputs `planes × 4` channels.
    pub planes: usize,
    /// The 3 × 3 conv's (and the shortcut's) stride.
    #[config(default = 1)]
    pub stride: usize,
}

impl BottleneckConfig {
    /// The block on `device`.
    pub fn init(&self, device: &Device) -> Bottleneck {
        let (cin, planes, stride) = (self.in_channels, self.planes, self.stride);
        let cout = planes * 4;
        // Parameters are drawn in evaluation order: the shortcut first, then conv1 … bn3 as written
        // below (seeded weights depend on it; `tests/it/init_golden.rs` pins it).
        let downsample =
            (stride != 1 || cin != cout).then(|| ConvBnConfig::new(SquareConvConfig::new([cin, cout], 1).with_stride(stride)).init(device));
        Bottleneck {
            conv1: SquareConvConfig::new([cin, planes], 1).init(device),
            bn1: bn(planes, device),
            conv2: SquareConvConfig::new([planes, planes], 3).with_stride(stride).with_padding(1).init(device),
            bn2: bn(planes, device),
            conv3: SquareConvConfig::new([planes, cout], 1).init(device),
            bn3: bn(cout, device),
            downsample,
        }
    }
}

impl Bottleneck {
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

//! ResNet-50 (He et al. 2016, v1.5 bottlenecks) as torchvision's `resnet50()` without `fc`.

use actorcast_kernels::{Activation, SquareConvConfig, batch_norm_act, conv2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::nn::pool::MaxPool2d;
use burn::tensor::{Device, Tensor};

use super::bottleneck::{Bottleneck, BottleneckConfig};
use super::layers::{bn, global_avg_pool, max_pool, scaled};

/// ResNet-50 without its classifier (torchvision `resnet50()` minus `fc`): 23,508,032 parameters at width 1.
#[derive(Module, Debug)]
pub struct ResNet50 {
    conv1: Conv2d,
    bn1: BatchNorm,
    pool: MaxPool2d,
    blocks: Vec<Bottleneck>,
}

/// The configuration of a [`ResNet50`]: its width multiplier.
#[derive(Config, Debug)]
pub struct ResNet50Config {
    /// Width multiplier (applied to the stem and every stage's planes).
    pub width: f64,
}

impl ResNet50Config {
    /// The network on `device`.
    pub fn init(&self, device: &Device) -> ResNet50 {
        let width = self.width;
        let stem = scaled(64, width);
        // Parameters are drawn in evaluation order: every block first, the stem conv and its BN last (in
        // the struct literal below; seeded weights depend on it, `tests/it/init_golden.rs` pins it).
        let mut blocks = Vec::new();
        let mut cin = stem;
        for (stage, (&n, &planes)) in [3usize, 4, 6, 3].iter().zip(&[64usize, 128, 256, 512]).enumerate() {
            let planes = scaled(planes, width);
            for b in 0..n {
                let stride = if b == 0 && stage > 0 { 2 } else { 1 };
                blocks.push(BottleneckConfig::new(cin, planes).with_stride(stride).init(device));
                cin = planes * 4;
            }
        }
        ResNet50 {
            conv1: SquareConvConfig::new([3, stem], 7).with_stride(2).with_padding(3).init(device),
            bn1: bn(stem, device),
            pool: max_pool(3, 2, 1),
            blocks,
        }
    }
}

impl ResNet50 {
    pub(crate) fn out_features(&self) -> usize {
        self.blocks.last().map(Bottleneck::out_channels).unwrap_or(0)
    }

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = self.pool.forward(batch_norm_act(&self.bn1, conv2d(&self.conv1, x), Activation::Relu));
        for b in &self.blocks {
            x = b.forward(x);
        }
        global_avg_pool(x)
    }
}

//! VGG-19 (Simonyan & Zisserman 2015, configuration E) as torchvision's `vgg19().features` + `avgpool`.

use actorcast_kernels::SquareConvConfig;
use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::layers::{max_pool, scaled};

/// VGG-19 features (configuration E, torchvision `vgg19().features` + `avgpool`): 20,024,384
/// parameters at width 1.
#[derive(Module, Debug)]
pub struct Vgg19 {
    convs: Vec<Conv2d>,
    pool: MaxPool2d,
    avg: AdaptiveAvgPool2d,
}

/// Configuration E: channels per conv, 0 = 2 × 2 max-pool.
const VGG19_CFG: [usize; 21] = [64, 64, 0, 128, 128, 0, 256, 256, 256, 256, 0, 512, 512, 512, 512, 0, 512, 512, 512, 512, 0];

/// The configuration of a [`Vgg19`]: its width multiplier.
#[derive(Config, Debug)]
pub struct Vgg19Config {
    /// Width multiplier (every conv's channels).
    pub width: f64,
}

impl Vgg19Config {
    /// The network on `device`.
    pub fn init(&self, device: &Device) -> Vgg19 {
        let width = self.width;
        let mut convs = Vec::new();
        let mut cin = 3;
        for &c in VGG19_CFG.iter().filter(|&&c| c != 0) {
            let cout = scaled(c, width);
            convs.push(SquareConvConfig::new([cin, cout], 3).with_padding(1).with_bias(true).init(device));
            cin = cout;
        }
        Vgg19 { convs, pool: max_pool(2, 2, 0), avg: AdaptiveAvgPool2dConfig::new([7, 7]).init() }
    }
}

impl Vgg19 {
    pub(crate) fn out_features(&self) -> usize {
        self.convs[self.convs.len() - 1].weight.shape().dims::<4>()[0] * 49
    }

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = x;
        let mut convs = self.convs.iter();
        for &c in VGG19_CFG.iter() {
            if c == 0 {
                x = self.pool.forward(x);
            } else if let Some(conv) = convs.next() {
                x = relu(conv.forward(x));
            }
        }
        self.avg.forward(x).flatten(1, 3)
    }
}

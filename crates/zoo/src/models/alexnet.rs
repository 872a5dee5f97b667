//! AlexNet (Krizhevsky et al. 2012) as torchvision's single-stream `alexnet().features` + `avgpool`.

use actorcast_kernels::SquareConvConfig;
use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::layers::{max_pool, scaled};

/// AlexNet features (torchvision `alexnet().features` + `avgpool`): 2,469,696 parameters at width 1.
#[derive(Module, Debug)]
pub struct AlexNet {
    convs: Vec<Conv2d>,
    pool: MaxPool2d,
    avg: AdaptiveAvgPool2d,
}

/// The configuration of an [`AlexNet`]: its width multiplier.
#[derive(Config, Debug)]
pub struct AlexNetConfig {
    /// Width multiplier (every conv's channels).
    pub width: f64,
}

impl AlexNetConfig {
    /// The network on `device`.
    pub fn init(&self, device: &Device) -> AlexNet {
        let width = self.width;
        let c = [64, 192, 384, 256, 256].map(|c| scaled(c, width));
        let convs = vec![
            SquareConvConfig::new([3, c[0]], 11).with_stride(4).with_padding(2).with_bias(true).init(device),
            SquareConvConfig::new([c[0], c[1]], 5).with_padding(2).with_bias(true).init(device),
            SquareConvConfig::new([c[1], c[2]], 3).with_padding(1).with_bias(true).init(device),
            SquareConvConfig::new([c[2], c[3]], 3).with_padding(1).with_bias(true).init(device),
            SquareConvConfig::new([c[3], c[4]], 3).with_padding(1).with_bias(true).init(device),
        ];
        AlexNet { convs, pool: max_pool(3, 2, 0), avg: AdaptiveAvgPool2dConfig::new([6, 6]).init() }
    }
}

impl AlexNet {
    pub(crate) fn out_features(&self) -> usize {
        self.convs[4].weight.shape().dims::<4>()[0] * 36
    }

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = x;
        for (i, c) in self.convs.iter().enumerate() {
            x = relu(c.forward(x));
            if i == 0 || i == 1 || i == 4 {
                x = self.pool.forward(x);
            }
        }
        self.avg.forward(x).flatten(1, 3)
    }
}

//! MobileNet-v2 (Sandler et al. 2018) as torchvision's `mobilenet_v2(width_mult)` without its
//! classifier: inverted residuals, ReLU6, the width multiplier α with the round-to-8 rule.

use actorcast_kernels::{Activation, SquareConvConfig, batch_norm_act, conv2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::inverted_residual::{InvertedResidual, InvertedResidualConfig};
use super::layers::{bn, global_avg_pool};

/// MobileNet-v2's `_make_divisible`: rounds to the nearest multiple of `divisor`, never below
/// `divisor` and never more than 10 % below `v`.
pub fn make_divisible(v: f64, divisor: usize) -> usize {
    let d = divisor as f64;
    let mut new_v = (((v + d / 2.0) / d).floor() * d).max(d);
    if new_v < 0.9 * v {
        new_v += d;
    }
    new_v as usize
}

/// MobileNet-v2 features (torchvision `mobilenet_v2(width_mult)` minus its classifier): 2,223,872
/// parameters at width 1.
#[derive(Module, Debug)]
pub struct MobileNetV2 {
    pub(crate) stem: Conv2d,
    pub(crate) stem_bn: BatchNorm,
    pub(crate) blocks: Vec<InvertedResidual>,
    pub(crate) last: Conv2d,
    pub(crate) last_bn: BatchNorm,
}

/// The paper's table 2 of Sandler et al.: (expansion t, channels c, repeats n, first stride s).
const MNV2_CFG: [(usize, usize, usize, usize); 7] =
    [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)];

/// The configuration of a [`MobileNetV2`]: its width multiplier α.
#[derive(Config, Debug)]
pub struct MobileNetV2Config {
    /// Width multiplier α (channels rounded to multiples of 8; the last conv keeps 1,280 channels for α ≤ 1, as in the reference implementations).
    pub width: f64,
}

impl MobileNetV2Config {
    /// The network on `device`.
    pub fn init(&self, device: &Device) -> MobileNetV2 {
        let width = self.width;
        let stem_c = make_divisible(32.0 * width, 8);
        let last_c = make_divisible(1280.0 * width.max(1.0), 8);
        // Parameters are drawn in evaluation order: every block first, then the stem and the last conv in
        // the struct literal below (seeded weights depend on it; `tests/it/init_golden.rs` pins it).
        let mut blocks = Vec::new();
        let mut cin = stem_c;
        for &(t, c, n, s) in &MNV2_CFG {
            let cout = make_divisible(c as f64 * width, 8);
            for i in 0..n {
                blocks.push(InvertedResidualConfig::new([cin, cout], t).with_stride(if i == 0 { s } else { 1 }).init(device));
                cin = cout;
            }
        }
        MobileNetV2 {
            stem: SquareConvConfig::new([3, stem_c], 3).with_stride(2).with_padding(1).init(device),
            stem_bn: bn(stem_c, device),
            blocks,
            last: SquareConvConfig::new([cin, last_c], 1).init(device),
            last_bn: bn(last_c, device),
        }
    }
}

impl MobileNetV2 {
    pub(crate) fn out_features(&self) -> usize {
        self.last_bn.gamma.shape().dims::<1>()[0]
    }

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = batch_norm_act(&self.stem_bn, conv2d(&self.stem, x), Activation::Relu6);
        for b in &self.blocks {
            x = b.forward(x);
        }
        global_avg_pool(batch_norm_act(&self.last_bn, conv2d(&self.last, x), Activation::Relu6))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn make_divisible_follows_the_reference_rule() {
        assert_eq!(make_divisible(32.0 * 0.5, 8), 16);
        assert_eq!(make_divisible(16.0 * 0.35, 8), 8);
        assert_eq!(make_divisible(24.0 * 0.75, 8), 24); // 18 → 16 is < 0.9·18, so 24
        assert_eq!(make_divisible(1280.0, 8), 1280);
        assert_eq!(make_divisible(96.0 * 1.4, 8), 136);
    }
}

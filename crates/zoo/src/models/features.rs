//! [`Features`]: one of the four base CNNs of §4 (one file each beside this one), faithful to their original layer tables (as torchvision implements them),
//! usable at any raster size: AlexNet and VGG-19 end in adaptive average pooling (6 × 6 and 7 × 7, as
//! torchvision) before flattening; ResNet-50 and MobileNet-v2 end in global average pooling.
//!
//! Every backbone maps `[N, 3, n, n]` (RGB in [0, 1]) to `[N, F]` features, `F` = [`Features::out_features`].

use actorcast_kernels::is_flex;
use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::alexnet::{AlexNet, AlexNetConfig};
use super::config::Backbone;
use super::mobilenet_v2::{MobileNetV2, MobileNetV2Config};
use super::resnet::{ResNet50, ResNet50Config};
use super::vgg::{Vgg19, Vgg19Config};

/// The smallest square raster whose feature map does not vanish.
pub fn min_raster_size(backbone: Backbone) -> usize {
    match backbone {
        // conv 11/4 (pad 2) → pool 3/2 → conv 5 → pool 3/2 → 3 convs → pool 3/2: needs 63 px (torchvision's minimum).
        Backbone::Alexnet => 63,
        // five 2 × 2 max-pools.
        Backbone::Vgg19 => 32,
        // every downsampling layer is padded, so any size works.
        Backbone::Resnet50 | Backbone::MobilenetV2 => 1,
    }
}

/// One of the four base CNNs.
// One value per network: the stack size of the variants does not matter (and burn derives
// `Module` for plain variants, not boxed ones).
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Features {
    /// AlexNet.
    Alexnet(AlexNet),
    /// VGG-19.
    Vgg19(Vgg19),
    /// ResNet-50.
    Resnet50(ResNet50),
    /// MobileNet-v2.
    MobilenetV2(MobileNetV2),
}

/// Raster pixels per pass of the base CNN at inference on the CPU (see [`Features::forward`]): 4
/// samples at 300 px (MobileNet-v2 at batch 32: 497 ms whole, 504 ms in passes of 11, 462 ms in
/// passes of 4); batches of 100 px rasters up to 39 samples run whole (passes of 4 were slower there:
/// 45 → 56 ms at batch 32, too little work per parallel op).
pub const INFER_MICRO_PIXELS: usize = 3 << 17;

/// The configuration of [`Features`]: which base CNN, at which width multiplier.
#[derive(Config, Debug)]
pub struct FeaturesConfig {
    /// The base CNN.
    pub backbone: Backbone,
    /// Its width multiplier.
    pub width: f64,
}

impl FeaturesConfig {
    /// `backbone` at `width` on `device`.
    pub fn init(&self, device: &Device) -> Features {
        let width = self.width;
        match self.backbone {
            Backbone::Alexnet => Features::Alexnet(AlexNetConfig::new(width).init(device)),
            Backbone::Vgg19 => Features::Vgg19(Vgg19Config::new(width).init(device)),
            Backbone::Resnet50 => Features::Resnet50(ResNet50Config::new(width).init(device)),
            Backbone::MobilenetV2 => Features::MobilenetV2(MobileNetV2Config::new(width).init(device)),
        }
    }
}

impl Features {
    /// Length of the flattened (AlexNet, VGG) or pooled (ResNet, MobileNet) feature vector.
    pub fn out_features(&self) -> usize {
        match self {
            Features::Alexnet(m) => m.out_features(),
            Features::Vgg19(m) => m.out_features(),
            Features::Resnet50(m) => m.out_features(),
            Features::MobilenetV2(m) => m.out_features(),
        }
    }

    /// `[N, 3, n, n]` → `[N, F]`.
    ///
    /// Inference on burn's CPU backend runs a large batch through the network in micro-batches of
    /// [`INFER_MICRO_PIXELS`] raster pixels (at least 4 samples): every sample's features are the same
    /// either way (batch norm uses its running statistics), but a micro-batch's activations stay in
    /// the caches from one layer to the next, where a whole batch's (276 MB for one expanded
    /// MobileNet-v2 layer at 300 px, batch 32) stream through memory for every layer.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [n, _, h, w] = x.dims();
        let device = x.device();
        let micro = (INFER_MICRO_PIXELS / (h * w).max(1)).max(4);
        if n > micro && !device.is_autodiff() && is_flex(device.as_dispatch()) {
            let parts = (0..n).step_by(micro).map(|i| self.forward_all(x.clone().narrow(0, i, micro.min(n - i))));
            return Tensor::cat(parts.collect(), 0);
        }
        self.forward_all(x)
    }

    fn forward_all(&self, x: Tensor<4>) -> Tensor<2> {
        match self {
            Features::Alexnet(m) => m.forward(x),
            Features::Vgg19(m) => m.forward(x),
            Features::Resnet50(m) => m.forward(x),
            Features::MobilenetV2(m) => m.forward(x),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::models::layers::trainable_params;

    fn params(b: Backbone, w: f64) -> usize {
        trainable_params(&FeaturesConfig::new(b, w).init(&Device::flex()))
    }

    // Reference counts: torchvision 0.2x models without their classifiers (trainable parameters only;
    // BN running statistics are buffers). Derivations:
    // * AlexNet features: conv 3→64 k11 (23,296) + 64→192 k5 (307,392) + 192→384 k3 (663,936)
    //   + 384→256 k3 (884,992) + 256→256 k3 (590,080) = 2,469,696.
    // * VGG-19 features: 1,792 + 36,928 + 73,856 + 147,584 + 295,168 + 3 × 590,080 + 1,180,160
    //   + 7 × 2,359,808 = 20,024,384.
    // * ResNet-50: 25,557,032 total − fc 2048 × 1000 + 1000 = 23,508,032.
    // * MobileNet-v2 ×1.0: 3,504,872 total − classifier 1280 × 1000 + 1000 = 2,223,872.
    #[test]
    fn parameter_counts_match_torchvision() {
        assert_eq!(params(Backbone::Alexnet, 1.0), 2_469_696);
        assert_eq!(params(Backbone::Vgg19, 1.0), 20_024_384);
        assert_eq!(params(Backbone::Resnet50, 1.0), 23_508_032);
        assert_eq!(params(Backbone::MobilenetV2, 1.0), 2_223_872);
    }

    #[test]
    fn inference_in_micro_batches_equals_the_whole_batch() {
        use burn::tensor::Distribution;
        let dev = Device::flex();
        let f = FeaturesConfig::new(Backbone::MobilenetV2, 0.25).init(&dev);
        // 4 samples per micro-batch at this size: two full micro-batches and a short one.
        let size = 384;
        assert_eq!((INFER_MICRO_PIXELS / (size * size)).max(4), 4);
        let x = Tensor::<4>::random([9, 3, size, size], Distribution::Uniform(0.0, 1.0), &dev);
        let (parts, whole) = (f.forward(x.clone()), f.forward_all(x));
        assert_eq!(parts.dims(), whole.dims());
        let d: f32 = (parts - whole).abs().max().into_scalar();
        assert!(d < 1e-5, "micro-batched features differ by {d}");
    }

    #[test]
    fn feature_widths() {
        let d = Device::flex();
        assert_eq!(FeaturesConfig::new(Backbone::Alexnet, 1.0).init(&d).out_features(), 9216);
        assert_eq!(FeaturesConfig::new(Backbone::Vgg19, 1.0).init(&d).out_features(), 25088);
        assert_eq!(FeaturesConfig::new(Backbone::Resnet50, 1.0).init(&d).out_features(), 2048);
        assert_eq!(FeaturesConfig::new(Backbone::MobilenetV2, 1.0).init(&d).out_features(), 1280);
        assert_eq!(FeaturesConfig::new(Backbone::MobilenetV2, 0.5).init(&d).out_features(), 1280);
    }
}

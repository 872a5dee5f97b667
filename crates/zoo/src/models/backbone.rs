//! The four base CNNs of §4, faithful to their original layer tables (as torchvision implements them),
//! usable at any raster size: AlexNet and VGG-19 end in adaptive average pooling (6 × 6 and 7 × 7, as
//! torchvision) before flattening; ResNet-50 and MobileNet-v2 end in global average pooling.
//!
//! Every backbone maps `[N, 3, n, n]` (RGB in [0, 1]) to `[N, F]` features, `F` = [`Features::out_features`].

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::kernels::batchnorm::{Activation, batch_norm, batch_norm_act};
use crate::models::config::Backbone;

/// Scales a channel count by a width multiplier (at least 1).
fn scaled(c: usize, width: f64) -> usize {
    ((c as f64 * width).round() as usize).max(1)
}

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

fn conv(cin: usize, cout: usize, k: usize, stride: usize, pad: usize, groups: usize, bias: bool, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_groups(groups)
        .with_bias(bias)
        .init(device)
}

/// A conv's forward pass. Depthwise convs go to [`crate::kernels::depthwise::depthwise_conv2d`]; 1 × 1, stride-1,
/// ungrouped, unpadded convs (MobileNet-v2's expansions and projections, ResNet's bottleneck ends) to
/// [`crate::kernels::pointwise::pointwise_conv2d`]: per-sample GEMMs on the same weight parameter; convs on
/// the raster's few channels (the stems) to [`crate::kernels::stem::stem_conv2d`]. Same result as
/// `Conv2d::forward`; on burn's CPU backend they avoid the generic conv backward's transposing copies
/// (≈ 15 % of a MobileNet-v2 training step for the 1 × 1 convs alone).
fn conv_fwd(c: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if crate::kernels::pointwise::is_pointwise(c) {
        crate::kernels::pointwise::pointwise_conv2d(c, x)
    } else if c.groups > 1 {
        crate::kernels::depthwise::depthwise_conv2d(c, x)
    } else if crate::kernels::stem::is_stem(c) {
        crate::kernels::stem::stem_conv2d(c, x)
    } else {
        c.forward(x)
    }
}

/// ReLU6, `min(max(x, 0), 6)` (Sandler et al.), written as `relu(x) − relu(x − 6)`: the same function
/// (exactly for x ≤ 12, to an f32 rounding of 6 above), but built from burn's vectorised ReLU and its
/// backward, where `clamp` lowers to two compare + masked-fill passes whose branchy in-place loop took
/// ≈ 18 % of a MobileNet-v2 training step on the CPU backend. Gradient: 1 on (0, 6], 0 elsewhere.
pub fn relu6<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    relu(x.clone()) - relu(x - 6.0)
}

fn bn(c: usize, device: &Device) -> BatchNorm {
    BatchNormConfig::new(c).init(device)
}

/// A conv followed by batch norm (no activation).
#[derive(Module, Debug)]
pub struct ConvBn {
    conv: Conv2d,
    bn: BatchNorm,
}

impl ConvBn {
    fn new(cin: usize, cout: usize, k: usize, stride: usize, pad: usize, groups: usize, device: &Device) -> Self {
        Self { conv: conv(cin, cout, k, stride, pad, groups, false, device), bn: bn(cout, device) }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_act(x, Activation::Identity)
    }

    fn forward_act(&self, x: Tensor<4>, act: Activation) -> Tensor<4> {
        batch_norm_act(&self.bn, conv_fwd(&self.conv, x), act)
    }
}

fn max_pool(k: usize, s: usize, pad: usize) -> MaxPool2d {
    MaxPool2dConfig::new([k, k]).with_strides([s, s]).with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad)).init()
}

/// Trainable parameters of a module: burn's `num_params` also counts batch-norm running statistics
/// (buffers, not parameters, in torchvision's counts); this skips them.
pub fn trainable_params<M: Module>(m: &M) -> usize {
    struct Count(usize, Vec<String>);
    impl ModuleVisitor for Count {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.1.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.1.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if !matches!(self.1.last().map(String::as_str), Some("running_mean" | "running_var")) {
                self.0 += param.lazy_shape().num_elements();
            }
        }
    }
    let mut c = Count(0, Vec::new());
    m.visit(&mut c);
    c.0
}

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

/// AlexNet features (torchvision `alexnet().features` + `avgpool`): 2,469,696 parameters at width 1.
#[derive(Module, Debug)]
pub struct AlexNet {
    convs: Vec<Conv2d>,
    pool: MaxPool2d,
    avg: AdaptiveAvgPool2d,
}

impl AlexNet {
    /// Builds the network for a width multiplier.
    pub fn new(width: f64, device: &Device) -> Self {
        let c = [64, 192, 384, 256, 256].map(|c| scaled(c, width));
        let convs = vec![
            conv(3, c[0], 11, 4, 2, 1, true, device),
            conv(c[0], c[1], 5, 1, 2, 1, true, device),
            conv(c[1], c[2], 3, 1, 1, 1, true, device),
            conv(c[2], c[3], 3, 1, 1, 1, true, device),
            conv(c[3], c[4], 3, 1, 1, 1, true, device),
        ];
        Self { convs, pool: max_pool(3, 2, 0), avg: AdaptiveAvgPool2dConfig::new([6, 6]).init() }
    }

    fn out_features(&self) -> usize {
        self.convs[4].weight.shape().dims::<4>()[0] * 36
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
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

impl Vgg19 {
    /// Builds the network for a width multiplier.
    pub fn new(width: f64, device: &Device) -> Self {
        let mut convs = Vec::new();
        let mut cin = 3;
        for &c in VGG19_CFG.iter().filter(|&&c| c != 0) {
            let cout = scaled(c, width);
            convs.push(conv(cin, cout, 3, 1, 1, 1, true, device));
            cin = cout;
        }
        Self { convs, pool: max_pool(2, 2, 0), avg: AdaptiveAvgPool2dConfig::new([7, 7]).init() }
    }

    fn out_features(&self) -> usize {
        self.convs[self.convs.len() - 1].weight.shape().dims::<4>()[0] * 49
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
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
    fn new(cin: usize, planes: usize, stride: usize, device: &Device) -> Self {
        let cout = planes * 4;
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

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let y = batch_norm_act(&self.bn1, conv_fwd(&self.conv1, x), Activation::Relu);
        let y = batch_norm_act(&self.bn2, conv_fwd(&self.conv2, y), Activation::Relu);
        let y = batch_norm(&self.bn3, conv_fwd(&self.conv3, y));
        relu(y + identity)
    }
}

/// ResNet-50 without its classifier (torchvision `resnet50()` minus `fc`): 23,508,032 parameters at width 1.
#[derive(Module, Debug)]
pub struct ResNet50 {
    conv1: Conv2d,
    bn1: BatchNorm,
    pool: MaxPool2d,
    blocks: Vec<Bottleneck>,
}

impl ResNet50 {
    /// Builds the network for a width multiplier (applied to the stem and every stage's planes).
    pub fn new(width: f64, device: &Device) -> Self {
        let stem = scaled(64, width);
        let mut blocks = Vec::new();
        let mut cin = stem;
        for (stage, (&n, &planes)) in [3usize, 4, 6, 3].iter().zip(&[64usize, 128, 256, 512]).enumerate() {
            let planes = scaled(planes, width);
            for b in 0..n {
                let stride = if b == 0 && stage > 0 { 2 } else { 1 };
                blocks.push(Bottleneck::new(cin, planes, stride, device));
                cin = planes * 4;
            }
        }
        Self { conv1: conv(3, stem, 7, 2, 3, 1, false, device), bn1: bn(stem, device), pool: max_pool(3, 2, 1), blocks }
    }

    fn out_features(&self) -> usize {
        self.blocks.last().map(|b| b.bn3.gamma.shape().dims::<1>()[0]).unwrap_or(0)
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = self.pool.forward(batch_norm_act(&self.bn1, conv_fwd(&self.conv1, x), Activation::Relu));
        for b in &self.blocks {
            x = b.forward(x);
        }
        global_avg_pool(x)
    }
}

/// One MobileNet-v2 inverted residual: (1 × 1 expansion + BN + ReLU6, when t > 1) → 3 × 3 depthwise
/// (stride here) + BN + ReLU6 → 1 × 1 linear projection + BN; residual when stride 1 and cin = cout.
#[derive(Module, Debug)]
pub struct InvertedResidual {
    expand: Option<ConvBn>,
    dw: Conv2d,
    dw_bn: BatchNorm,
    project: Conv2d,
    project_bn: BatchNorm,
    residual: bool,
}

impl InvertedResidual {
    fn new(cin: usize, cout: usize, stride: usize, t: usize, device: &Device) -> Self {
        let hidden = cin * t;
        let expand = (t != 1).then(|| ConvBn::new(cin, hidden, 1, 1, 0, 1, device));
        Self {
            expand,
            dw: conv(hidden, hidden, 3, stride, 1, hidden, false, device),
            dw_bn: bn(hidden, device),
            project: conv(hidden, cout, 1, 1, 0, 1, false, device),
            project_bn: bn(cout, device),
            residual: stride == 1 && cin == cout,
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = match &self.expand {
            Some(e) => e.forward_act(x.clone(), Activation::Relu6),
            None => x.clone(),
        };
        let y = batch_norm_act(&self.dw_bn, conv_fwd(&self.dw, y), Activation::Relu6);
        let y = batch_norm(&self.project_bn, conv_fwd(&self.project, y));
        if self.residual { y + x } else { y }
    }
}

/// MobileNet-v2 features (torchvision `mobilenet_v2(width_mult)` minus its classifier): 2,223,872
/// parameters at width 1.
#[derive(Module, Debug)]
pub struct MobileNetV2 {
    stem: Conv2d,
    stem_bn: BatchNorm,
    blocks: Vec<InvertedResidual>,
    last: Conv2d,
    last_bn: BatchNorm,
}

/// The paper's table 2 of Sandler et al.: (expansion t, channels c, repeats n, first stride s).
const MNV2_CFG: [(usize, usize, usize, usize); 7] =
    [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)];

impl MobileNetV2 {
    /// Builds the network for a width multiplier α (channels rounded to multiples of 8; the last
    /// conv keeps 1,280 channels for α ≤ 1, as in the reference implementations).
    pub fn new(width: f64, device: &Device) -> Self {
        let stem_c = make_divisible(32.0 * width, 8);
        let last_c = make_divisible(1280.0 * width.max(1.0), 8);
        let mut blocks = Vec::new();
        let mut cin = stem_c;
        for &(t, c, n, s) in &MNV2_CFG {
            let cout = make_divisible(c as f64 * width, 8);
            for i in 0..n {
                blocks.push(InvertedResidual::new(cin, cout, if i == 0 { s } else { 1 }, t, device));
                cin = cout;
            }
        }
        Self {
            stem: conv(3, stem_c, 3, 2, 1, 1, false, device),
            stem_bn: bn(stem_c, device),
            blocks,
            last: conv(cin, last_c, 1, 1, 0, 1, false, device),
            last_bn: bn(last_c, device),
        }
    }

    fn out_features(&self) -> usize {
        self.last_bn.gamma.shape().dims::<1>()[0]
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = batch_norm_act(&self.stem_bn, conv_fwd(&self.stem, x), Activation::Relu6);
        for b in &self.blocks {
            x = b.forward(x);
        }
        global_avg_pool(batch_norm_act(&self.last_bn, conv_fwd(&self.last, x), Activation::Relu6))
    }
}

fn global_avg_pool(x: Tensor<4>) -> Tensor<2> {
    let [n, c, _, _] = x.dims();
    x.mean_dim(3).mean_dim(2).reshape([n, c])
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

impl Features {
    /// Builds `backbone` at `width` on `device`.
    pub fn new(backbone: Backbone, width: f64, device: &Device) -> Self {
        match backbone {
            Backbone::Alexnet => Features::Alexnet(AlexNet::new(width, device)),
            Backbone::Vgg19 => Features::Vgg19(Vgg19::new(width, device)),
            Backbone::Resnet50 => Features::Resnet50(ResNet50::new(width, device)),
            Backbone::MobilenetV2 => Features::MobilenetV2(MobileNetV2::new(width, device)),
        }
    }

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
        if n > micro && !device.is_autodiff() && crate::kernels::flex_ext::is_flex(device.as_dispatch()) {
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

    fn params(b: Backbone, w: f64) -> usize {
        trainable_params(&Features::new(b, w, &Device::flex()))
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
    fn conv_fwd_routes_1x1_convs_to_an_equal_op_with_equal_gradients() {
        use burn::tensor::Distribution;
        let dev = Device::flex().autodiff();
        for bias in [false, true] {
            let c = conv(6, 5, 1, 1, 0, 1, bias, &dev);
            let x = Tensor::<4>::random([3, 6, 4, 7], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let (a, b) = (conv_fwd(&c, x.clone()), c.forward(x.clone()));
            assert_eq!(a.dims(), [3, 5, 4, 7]);
            let diff: f32 = (a.clone() - b.clone()).abs().max().into_scalar();
            assert!(diff < 1e-5, "forward differs by {diff}");
            // Same gradients for the input and the weight.
            let ga = a.sum().backward();
            let gb = b.sum().backward();
            let dx: f32 = (x.grad(&ga).unwrap() - x.grad(&gb).unwrap()).abs().max().into_scalar();
            let dw: f32 = (c.weight.grad(&ga).unwrap() - c.weight.grad(&gb).unwrap()).abs().max().into_scalar();
            assert!(dx < 1e-4 && dw < 1e-4, "gradients differ: x {dx}, w {dw}");
        }
        // Not pointwise (a strided, grouped 3 × 3 conv): routed elsewhere, same output shape.
        let c = conv(4, 4, 3, 2, 1, 4, false, &dev);
        let x = Tensor::<4>::random([1, 4, 6, 6], Distribution::Uniform(-1.0, 1.0), &dev);
        assert_eq!(conv_fwd(&c, x.clone()).dims(), c.forward(x).dims());
    }

    #[test]
    fn relu6_is_clamp_with_its_gradient() {
        let dev = Device::flex().autodiff();
        let v = [-3.0f32, -0.0, 0.5, 5.99, 6.0, 7.0, 11.5, 12.0, 1e3];
        let x = Tensor::<1>::from_floats(v, &dev).require_grad();
        let y = relu6(x.clone());
        let got: Vec<f32> = y.clone().into_data().try_to_vec::<f32>().unwrap();
        for (g, x) in got.iter().zip(v) {
            let want = x.clamp(0.0, 6.0);
            let tol = if x > 12.0 { 1e-3 } else { 0.0 };
            assert!((g - want).abs() <= tol, "relu6({x}) = {g}, want {want}");
        }
        let grads = y.sum().backward();
        let gx: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        // At the kinks (measure zero) ReLU's convention applies: 0 at x = 0, 1 at x = 6.
        assert_eq!(gx, vec![0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn make_divisible_follows_the_reference_rule() {
        assert_eq!(make_divisible(32.0 * 0.5, 8), 16);
        assert_eq!(make_divisible(16.0 * 0.35, 8), 8);
        assert_eq!(make_divisible(24.0 * 0.75, 8), 24); // 18 → 16 is < 0.9·18, so 24
        assert_eq!(make_divisible(1280.0, 8), 1280);
        assert_eq!(make_divisible(96.0 * 1.4, 8), 136);
    }

    #[test]
    fn inference_in_micro_batches_equals_the_whole_batch() {
        use burn::tensor::Distribution;
        let dev = Device::flex();
        let f = Features::new(Backbone::MobilenetV2, 0.25, &dev);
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
        assert_eq!(Features::new(Backbone::Alexnet, 1.0, &d).out_features(), 9216);
        assert_eq!(Features::new(Backbone::Vgg19, 1.0, &d).out_features(), 25088);
        assert_eq!(Features::new(Backbone::Resnet50, 1.0, &d).out_features(), 2048);
        assert_eq!(Features::new(Backbone::MobilenetV2, 1.0, &d).out_features(), 1280);
        assert_eq!(Features::new(Backbone::MobilenetV2, 0.5, &d).out_features(), 1280);
    }
}

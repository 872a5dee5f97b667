//! MobileNet-v2's inverted residual block (Sandler et al. §3.3).

use actorcast_kernels::{Activation, batch_norm, batch_norm_act, conv2d};
use burn::module::Module;
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::conv_bn::ConvBn;
use super::layers::{bn, conv};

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
    pub(crate) fn new(cin: usize, cout: usize, stride: usize, t: usize, device: &Device) -> Self {
        let hidden = cin * t;
        // Parameters are drawn in evaluation order: the expansion first, then the literal's fields as
        // written (seeded weights depend on it; `tests/it/init_golden.rs` pins it).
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

    pub(crate) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = match &self.expand {
            Some(e) => e.forward_act(x.clone(), Activation::Relu6),
            None => x.clone(),
        };
        let y = batch_norm_act(&self.dw_bn, conv2d(&self.dw, y), Activation::Relu6);
        let y = batch_norm(&self.project_bn, conv2d(&self.project, y));
        if self.residual { y + x } else { y }
    }
}

//! 1 × 1 convolution (MobileNet-v2's expansions and projections, ResNet-50's bottleneck ends) as
//! per-sample GEMMs on burn's CPU backend, forward and backward.
//!
//! A 1 × 1, stride-1 conv is `y[n] = W · x[n]` with `W` `[Cout, Cin]` and `x[n]` `[Cin, H·W]`. Run as
//! burn's broadcast matmul it cost, per training step, a zeroed-then-realigned output buffer per
//! product (`FlexTensor::empty` zero-fills a byte vector and then copies it into an aligned
//! allocation, serially on the calling thread: ≈ 9 % of a MobileNet-v2 step), plus a materialised
//! `[N, Cout, Cin]` weight gradient summed afterwards. Here each sample's three products (forward,
//! input gradient `Wᵀ·dy[n]`, weight gradient `dy[n]·x[n]ᵀ`) are single-threaded `gemm` calls run in
//! parallel over samples, writing straight into new, unfilled outputs ([`crate::matmul`]), and the weight gradient is
//! accumulated over fixed chunks of samples and the chunks summed in order (deterministic).
//!
//! It is a burn backend extension for `Flex` and `Autodiff<Flex>`; on other devices (wgpu, CUDA)
//! [`pointwise_conv2d`] is burn's `Conv2d::forward`.

use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ConvOptions, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use crate::flex_ext::{GRAIN, add_channel_bias, f32_shapes, f32_slice, f32_tensor, is_flex};
use crate::graph::{Grads, KernelOp, flex_and_autodiff, sum_in_order, wanted};
use crate::matmul::{Mat, Parallelism, Product, gemm_into, gemm_out};

/// The 1 × 1 convolution as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait PointwiseBackend: Backend {
    /// `x` `[N, Cin, H, W]`, `weight` `[Cout, Cin, 1, 1]`; stride 1, no padding, no bias. Output
    /// `[N, Cout, H, W]`.
    fn pointwise_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn options() -> ConvOptions<2> {
    ConvOptions::new([1, 1], [0, 0], [1, 1], 1)
}

/// Sizes of one 1 × 1 conv: `n` samples, `cin` → `cout` channels, `m = H·W` pixels.
#[derive(Debug, Clone, Copy)]
struct Dims {
    n: usize,
    cin: usize,
    cout: usize,
    m: usize,
}

impl Dims {
    /// The sizes, when both tensors are f32 and their shapes agree.
    fn of(x: &FlexTensor, w: &FlexTensor) -> Option<Self> {
        let (xs, ws) = f32_shapes(x, w, 4)?;
        if ws[1] != xs[1] || ws[2] != 1 || ws[3] != 1 {
            return None;
        }
        let d = Self { n: xs[0], cin: xs[1], cout: ws[0], m: xs[2] * xs[3] };
        (d.n * d.cin * d.cout * d.m > 0).then_some(d)
    }

    /// Samples per rayon task: at least [`GRAIN`] output values.
    fn min_len(&self) -> usize {
        (GRAIN / (self.cout.max(self.cin) * self.m).max(1)).max(1)
    }
}

impl Dims {
    /// `y[n] = W · x[n]`.
    fn forward(&self, x: &[f32], w: &[f32]) -> Vec<f32> {
        let (xin, yout) = (self.cin * self.m, self.cout * self.m);
        let wm = Mat { data: w, rs: self.cin, cs: 1 };
        gemm_out(self.n * yout, yout, self.min_len(), Parallelism::None, |i| Product {
            lhs: wm,
            rhs: Mat { data: &x[i * xin..(i + 1) * xin], rs: self.m, cs: 1 },
            rows: self.cout,
            inner: self.cin,
            cols: self.m,
        })
    }

    /// `dx[n] = Wᵀ · dy[n]` (when `want_dx`) and `dW = Σₙ dy[n] · x[n]ᵀ` (when `want_dw`).
    fn backward(&self, x: &[f32], w: &[f32], g: &[f32], want_dx: bool, want_dw: bool) -> (Vec<f32>, Vec<f32>) {
        let (xin, yout) = (self.cin * self.m, self.cout * self.m);
        let dx = if want_dx {
            let wt = Mat { data: w, rs: 1, cs: self.cin };
            gemm_out(self.n * xin, xin, self.min_len(), Parallelism::None, |i| Product {
                lhs: wt,
                rhs: Mat { data: &g[i * yout..(i + 1) * yout], rs: self.m, cs: 1 },
                rows: self.cin,
                inner: self.cout,
                cols: self.m,
            })
        } else {
            Vec::new()
        };
        let dw = if want_dw {
            // Fixed chunks of samples, each its own partial sum, added in chunk order: the result does
            // not depend on how rayon schedules the chunks (seeded runs stay bit-reproducible).
            let wlen = self.cout * self.cin;
            let per = self.min_len().max(4);
            let partials: Vec<Vec<f32>> = (0..self.n.div_ceil(per))
                .into_par_iter()
                .map(|k| {
                    let mut acc = vec![0.0f32; wlen];
                    for (j, i) in (k * per..((k + 1) * per).min(self.n)).enumerate() {
                        let gm = Mat { data: &g[i * yout..(i + 1) * yout], rs: self.m, cs: 1 };
                        // x[n]ᵀ: element (k, j) = x[n][j, k].
                        let xt = Mat { data: &x[i * xin..(i + 1) * xin], rs: 1, cs: self.m };
                        gemm_into(&mut acc, Product { lhs: gm, rhs: xt, rows: self.cout, inner: self.m, cols: self.cin }, j > 0);
                    }
                    acc
                })
                .collect();
            sum_in_order(wlen, partials.iter().map(Vec::as_slice))
        } else {
            Vec::new()
        };
        (dx, dw)
    }
}

/// The 1 × 1 convolution as a [`KernelOp`].
#[derive(Debug)]
struct Pointwise;

impl KernelOp for Pointwise {
    type Params = ();

    fn forward(x: FlexTensor, weight: FlexTensor, (): ()) -> FlexTensor {
        let (x, weight) = (x.to_contiguous(), weight.to_contiguous());
        match Dims::of(&x, &weight) {
            Some(d) => {
                let s = x.layout().shape();
                let shape = [d.n, d.cout, s[2], s[3]];
                f32_tensor(d.forward(f32_slice(&x), f32_slice(&weight)), shape)
            }
            None => Flex::conv2d(x, weight, None, options()),
        }
    }

    fn backward(x: &FlexTensor, w: &FlexTensor, grad: &FlexTensor, (): (), want: [bool; 2]) -> Grads {
        match Dims::of(x, w).filter(|_| grad.dtype() == DType::F32) {
            Some(d) => {
                let (dx, dw) = d.backward(f32_slice(x), f32_slice(w), f32_slice(grad), want[0], want[1]);
                wanted(want, || f32_tensor(dx, x.layout().shape().clone()), || f32_tensor(dw, w.layout().shape().clone()))
            }
            None => wanted(
                want,
                || Flex::conv2d_x_backward(x.clone(), w.clone(), grad.clone(), options()),
                || Flex::conv2d_weight_backward(x.clone(), w.clone(), grad.clone(), options()),
            ),
        }
    }
}

flex_and_autodiff!(PointwiseBackend::pointwise_conv2d => Pointwise);

/// Whether `conv` is a 1 × 1, stride-1, ungrouped, undilated, unpadded conv.
pub(crate) fn is_pointwise(c: &Conv2d) -> bool {
    c.kernel_size == [1, 1]
        && c.stride == [1, 1]
        && c.groups == 1
        && c.dilation == [1, 1]
        && matches!(c.padding, PaddingConfig2d::Valid | PaddingConfig2d::Explicit(0, 0, 0, 0))
}

/// Applies a 1 × 1 `conv` ([`is_pointwise`]) to `x`: the extension on the CPU backend (bias, if any,
/// added after), `conv.forward` on other devices and for any conv this does not describe.
pub fn pointwise_conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if !(is_pointwise(conv) && is_flex(x.device().as_dispatch())) {
        return conv.forward(x);
    }
    let y = Tensor::<4>::from_dispatch(<burn::backend::Dispatch as PointwiseBackend>::pointwise_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
    ));
    add_channel_bias(y, conv.bias.as_ref())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::flex_ext::testing::{bias_diff, grad_diff, max_abs, same_as_burn};
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Device, Distribution};

    #[test]
    fn forward_and_gradients_equal_burns_conv() {
        let dev = Device::flex().autodiff();
        // Batch 1 and 5, one pixel and a plane, with and without bias, more and fewer outputs.
        for &(n, cin, cout, h, w, bias) in &[(1, 3, 5, 1, 1, false), (5, 4, 2, 6, 7, false), (3, 8, 16, 4, 4, true), (2, 1, 1, 3, 2, false)]
        {
            let conv = Conv2dConfig::new([cin, cout], [1, 1]).with_bias(bias).init(&dev);
            let x = Tensor::<4>::random([n, cin, h, w], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let what = format!("{n} {cin} {cout} {h} {w} bias {bias}");
            let g = same_as_burn(&what, &x, pointwise_conv2d(&conv, x.clone()), conv.forward(x.clone()), 1e-5);
            let (dw, db) = (grad_diff(&conv.weight, &g), bias_diff(conv.bias.as_ref(), &g));
            assert!(dw < 1e-4 && db < 1e-4, "{what}: parameter gradients differ (w {dw}, b {db})");
        }
    }

    #[test]
    fn other_convs_fall_through() {
        let dev = Device::flex();
        let conv = Conv2dConfig::new([4, 8], [1, 1]).with_stride([2, 2]).init(&dev);
        let x = Tensor::<4>::random([1, 4, 5, 5], Distribution::Uniform(-1.0, 1.0), &dev);
        assert_eq!(max_abs(pointwise_conv2d(&conv, x.clone()) - conv.forward(x)), 0.0);
    }
}

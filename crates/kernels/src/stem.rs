//! The first convolution on the RGB raster (MobileNet-v2's 3 × 3 / 2 stem, ResNet-50's 7 × 7 / 2,
//! VGG's and AlexNet's first layers): an ungrouped conv with few input channels, on burn's CPU
//! backend, forward and weight gradient.
//!
//! burn 0.22 runs it with a small-channel kernel that checks each tap's valid output range per row,
//! and its backward through the generic conv backward's transposing copies: ≈ 5 % of a 64 px
//! MobileNet-v2 training step for a layer with 1 % of its multiply-adds. Here each sample's input
//! channels are copied once into the zero-padded phase planes of [`crate::depthwise`], and then
//! every (output channel, input channel, tap) is one contiguous multiply-add (forward) or one dot
//! product (weight gradient) over a run of a phase plane, parallel over samples; the per-sample weight
//! gradients are summed in sample order (deterministic). The input gradient, which no model here
//! needs (the raster is not a parameter), is burn's.
//!
//! It is a burn backend extension for `Flex` and `Autodiff<Flex>`; on other devices (wgpu, CUDA)
//! [`stem_conv2d`] is burn's `Conv2d::forward`.

use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ConvOptions, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use crate::depthwise::{Geometry, Phases, axpy, dot};
use crate::flex_ext::{add_channel_bias, f32_shapes, f32_slice, f32_tensor, is_flex, par_fill};
use crate::graph::{Grads, KernelOp, flex_and_autodiff, sum_in_order, wanted};

/// Input channels up to which a conv counts as a stem conv (RGB rasters have 3).
pub(crate) const MAX_STEM_CHANNELS: usize = 4;

/// The stem convolution as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait StemBackend: Backend {
    /// `x` `[N, Cin, H, W]`, `weight` `[Cout, Cin, kh, kw]`; square stride, symmetric padding, no
    /// bias, no dilation, no groups. Output `[N, Cout, (H + 2p − kh)/s + 1, (W + 2p − kw)/s + 1]`.
    fn stem_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, stride: usize, padding: usize) -> FloatTensor<Self>;
}

fn options(stride: usize, padding: usize) -> ConvOptions<2> {
    ConvOptions::new([stride, stride], [padding, padding], [1, 1], 1)
}

/// Sizes of one stem conv: the per-plane geometry (its `c` = input channels) and the output channels.
#[derive(Debug, Clone, Copy)]
struct Dims {
    geo: Geometry,
    cout: usize,
}

impl Dims {
    /// The sizes, when both tensors are f32 and their shapes agree.
    fn of(x: &FlexTensor, w: &FlexTensor, s: usize, p: usize) -> Option<Self> {
        let (xs, ws) = f32_shapes(x, w, 4)?;
        if s == 0 || ws[1] != xs[1] || ws[2] == 0 || ws[3] == 0 {
            return None;
        }
        let (h, wd, kh, kw) = (xs[2], xs[3], ws[2], ws[3]);
        if h + 2 * p < kh || wd + 2 * p < kw || xs[0] * xs[1] * ws[0] == 0 {
            return None;
        }
        let geo = Geometry { n: xs[0], c: xs[1], h, w: wd, kh, kw, oh: (h + 2 * p - kh) / s + 1, ow: (wd + 2 * p - kw) / s + 1, s, p };
        Some(Self { geo, cout: ws[0] })
    }

    fn taps(&self) -> usize {
        self.geo.kh * self.geo.kw
    }

    /// Sample `n`'s input channels scattered into consecutive phase-plane sets.
    #[inline(always)]
    fn scatter(&self, ph: &Phases, x: &[f32], n: usize, phases: &mut [f32]) {
        let g = &self.geo;
        let plane_in = g.h * g.w;
        for (ci, dst) in phases.chunks_exact_mut(ph.len).enumerate() {
            let o = (n * g.c + ci) * plane_in;
            g.scatter(ph, &x[o..o + plane_in], dst);
        }
    }

    /// The output: per sample, each output channel accumulates one multiply-add per (input channel,
    /// tap) over a phase-plane run at row stride `C`, whose first `ow` columns are its rows.
    fn forward(&self, x: &[f32], w: &[f32]) -> Vec<f32> {
        let g = self.geo;
        let ph = Phases::of(&g);
        let (taps, plane_out, run) = (self.taps(), g.oh * g.ow, g.oh * ph.stride);
        par_fill(g.n * self.cout * plane_out, self.cout * plane_out, 1, |n, out| {
            let mut phases = vec![0.0f32; g.c * ph.len];
            let mut acc = vec![0.0f32; run];
            pulp::Arch::new().dispatch(
                #[inline(always)]
                || {
                    self.scatter(&ph, x, n, &mut phases);
                    for co in 0..self.cout {
                        acc.fill(0.0);
                        for (ci, plane) in phases.chunks_exact(ph.len).enumerate() {
                            let wk = &w[(co * g.c + ci) * taps..(co * g.c + ci + 1) * taps];
                            for ky in 0..g.kh {
                                for kx in 0..g.kw {
                                    let start = ph.tap(ky, kx);
                                    axpy(&mut acc, &plane[start..start + run], wk[ky * g.kw + kx]);
                                }
                            }
                        }
                        for row in acc.chunks_exact(ph.stride) {
                            out.extend(row[..g.ow].iter().copied());
                        }
                    }
                },
            );
        })
    }

    /// dL/dW `[Cout, Cin, kh, kw]`: per sample, one dot product per (output channel, input channel,
    /// tap) of the output-gradient plane (at row stride `C`) with a phase-plane run; samples summed
    /// in order.
    fn grad_w(&self, x: &[f32], grad: &[f32]) -> Vec<f32> {
        let g = self.geo;
        let ph = Phases::of(&g);
        let (taps, plane_out, run) = (self.taps(), g.oh * g.ow, g.oh * ph.stride);
        let wlen = self.cout * g.c * taps;
        let mut partial = vec![0.0f32; g.n * wlen];
        partial.par_chunks_mut(wlen).enumerate().for_each(|(n, part)| {
            let mut phases = vec![0.0f32; g.c * ph.len];
            let mut gs = vec![0.0f32; run];
            pulp::Arch::new().dispatch(
                #[inline(always)]
                || {
                    self.scatter(&ph, x, n, &mut phases);
                    for co in 0..self.cout {
                        let o = (n * self.cout + co) * plane_out;
                        for (dst, src) in gs.chunks_exact_mut(ph.stride).zip(grad[o..o + plane_out].chunks_exact(g.ow)) {
                            dst[..g.ow].copy_from_slice(src);
                        }
                        for (ci, plane) in phases.chunks_exact(ph.len).enumerate() {
                            let pk = &mut part[(co * g.c + ci) * taps..(co * g.c + ci + 1) * taps];
                            for ky in 0..g.kh {
                                for kx in 0..g.kw {
                                    let start = ph.tap(ky, kx);
                                    pk[ky * g.kw + kx] = dot(&gs, &plane[start..start + run]);
                                }
                            }
                        }
                    }
                },
            );
        });
        sum_in_order(wlen, partial.chunks_exact(wlen))
    }
}

/// The stem convolution as a [`KernelOp`]; its parameters are the stride and the padding.
#[derive(Debug)]
struct Stem;

impl KernelOp for Stem {
    type Params = (usize, usize);

    fn forward(x: FlexTensor, weight: FlexTensor, (stride, padding): (usize, usize)) -> FlexTensor {
        let (x, weight) = (x.to_contiguous(), weight.to_contiguous());
        match Dims::of(&x, &weight, stride, padding) {
            Some(d) => f32_tensor(d.forward(f32_slice(&x), f32_slice(&weight)), [d.geo.n, d.cout, d.geo.oh, d.geo.ow]),
            None => Flex::conv2d(x, weight, None, options(stride, padding)),
        }
    }

    /// The weight gradient is this crate's; the input gradient (the raster's, which nothing uses in
    /// training) is burn's.
    fn backward(x: &FlexTensor, w: &FlexTensor, grad: &FlexTensor, (stride, padding): (usize, usize), want: [bool; 2]) -> Grads {
        let opt = options(stride, padding);
        let dw = || {
            let ours = Dims::of(x, w, stride, padding)
                .filter(|d| grad.dtype() == DType::F32 && f32_slice(grad).len() == d.geo.n * d.cout * d.geo.oh * d.geo.ow);
            match ours {
                Some(d) => f32_tensor(d.grad_w(f32_slice(x), f32_slice(grad)), w.layout().shape().clone()),
                None => Flex::conv2d_weight_backward(x.clone(), w.clone(), grad.clone(), opt.clone()),
            }
        };
        wanted(want, || Flex::conv2d_x_backward(x.clone(), w.clone(), grad.clone(), opt.clone()), dw)
    }
}

flex_and_autodiff!(StemBackend::stem_conv2d => Stem, stride: usize, padding: usize);

/// Whether `conv` is a stem conv: ungrouped, undilated, square stride, symmetric explicit padding,
/// a kernel larger than 1 × 1 and at most [`MAX_STEM_CHANNELS`] input channels.
pub(crate) fn is_stem(c: &Conv2d) -> bool {
    let [_, cin, kh, kw] = c.weight.dims();
    let symmetric = match c.padding {
        PaddingConfig2d::Explicit(t, l, b, r) => t == l && l == b && b == r,
        PaddingConfig2d::Valid => true,
        _ => false,
    };
    c.groups == 1 && c.dilation == [1, 1] && c.stride[0] == c.stride[1] && symmetric && kh * kw > 1 && cin <= MAX_STEM_CHANNELS
}

/// Applies a stem `conv` ([`is_stem`]) to `x`: the extension on the CPU backend (bias, if any, added
/// after), `conv.forward` on other devices and for any conv this does not describe.
pub fn stem_conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let pad = match conv.padding {
        PaddingConfig2d::Explicit(t, ..) => t,
        _ => 0,
    };
    if !(is_stem(conv) && is_flex(x.device().as_dispatch()) && x.dims()[1] == conv.weight.dims()[1]) {
        return conv.forward(x);
    }
    let y = Tensor::<4>::from_dispatch(<burn::backend::Dispatch as StemBackend>::stem_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        conv.stride[0],
        pad,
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
        // MobileNet-v2's 3 × 3 / 2 stem, ResNet's 7 × 7 / 2 pad 3, VGG's 3 × 3 / 1 with bias,
        // AlexNet-like 11 × 11 / 4 pad 2, odd sizes, one input channel, tiny inputs.
        for &(n, cin, cout, k, s, p, h, w, bias) in &[
            (2, 3, 5, 3, 2, 1, 9, 8, false),
            (2, 3, 4, 7, 2, 3, 11, 10, false),
            (1, 3, 6, 3, 1, 1, 6, 7, true),
            (2, 3, 3, 11, 4, 2, 23, 23, true),
            (3, 1, 2, 3, 2, 0, 5, 7, false),
            (1, 2, 2, 3, 2, 1, 1, 1, false),
        ] {
            let conv = Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([s, s])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(bias)
                .init(&dev);
            assert!(is_stem(&conv));
            let x = Tensor::<4>::random([n, cin, h, w], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let what = format!("{n} {cin} {cout} {k} {s} {p} {h} {w} bias {bias}");
            let g = same_as_burn(&what, &x, stem_conv2d(&conv, x.clone()), conv.forward(x.clone()), 1e-4);
            // Sums over up to 32 × 32 output pixels: a looser bound for the weight and bias.
            let (dw, db) = (grad_diff(&conv.weight, &g), bias_diff(conv.bias.as_ref(), &g));
            assert!(dw < 1e-3 && db < 1e-3, "{what}: parameter gradients differ (w {dw}, b {db})");
        }
    }

    #[test]
    fn other_convs_are_not_stems_and_fall_through() {
        let dev = Device::flex();
        let wide = Conv2dConfig::new([8, 4], [3, 3]).init(&dev);
        let grouped = Conv2dConfig::new([4, 4], [3, 3]).with_groups(2).init(&dev);
        let pointwise = Conv2dConfig::new([3, 4], [1, 1]).init(&dev);
        for c in [&wide, &grouped, &pointwise] {
            assert!(!is_stem(c));
        }
        let x = Tensor::<4>::random([1, 8, 5, 5], Distribution::Uniform(-1.0, 1.0), &dev);
        assert_eq!(max_abs(stem_conv2d(&wide, x.clone()) - wide.forward(x)), 0.0);
    }
}

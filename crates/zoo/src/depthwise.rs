//! Depthwise convolution (MobileNet-v2's 3 × 3 per-channel filters, Sandler et al. §3.2) with its own
//! backward pass on burn's CPU backend.
//!
//! burn 0.22 differentiates a grouped convolution's weight by looping over the groups: for a depthwise
//! layer that is one slice, one transposing copy and one small convolution per channel, which took
//! ≈ 20 % of a MobileNet-v2 training step on `Device::flex()`. Here the forward pass is burn's own
//! depthwise kernel and the backward pass is two direct loops, parallel over channels (weight gradient)
//! and over (sample, channel) planes (input gradient), each the forward pass's multiply-adds once.
//!
//! It is a burn backend extension (`#[backend_extension]`) implemented for `Flex` and
//! `Autodiff<Flex>`; on other devices (wgpu, CUDA) [`depthwise_conv2d`] is burn's `conv2d` with
//! `groups = channels`, so results do not depend on the device beyond rounding.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ConvOptions, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use crate::flex_ext::{GRAIN, f32_slice, f32_tensor, is_flex};

/// The depthwise convolution as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait DepthwiseBackend: Backend {
    /// `x` `[N, C, H, W]`, `weight` `[C, 1, kh, kw]`, square stride and symmetric padding; no bias, no
    /// dilation. Output `[N, C, (H + 2p − kh)/s + 1, (W + 2p − kw)/s + 1]`.
    fn depthwise_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, stride: usize, padding: usize) -> FloatTensor<Self>;
}

fn options(channels: usize, stride: usize, padding: usize) -> ConvOptions<2> {
    ConvOptions::new([stride, stride], [padding, padding], [1, 1], channels)
}

impl DepthwiseBackend for Flex {
    fn depthwise_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, stride: usize, padding: usize) -> FloatTensor<Self> {
        let c = weight.layout().shape()[0];
        Flex::conv2d(x, weight, None, options(c, stride, padding))
    }
}

#[derive(Debug)]
struct DepthwiseBackward;

impl Backward<Flex, 2> for DepthwiseBackward {
    type State = (NodeId, NodeId, usize, usize);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, w_state, stride, padding) = ops.state;
        let x = checkpointer.retrieve_node_output::<FlexTensor>(x_state);
        let w = checkpointer.retrieve_node_output::<FlexTensor>(w_state);
        let geo = Geometry::of(&x, &w, &grad, stride, padding);
        match geo {
            Some(g) => {
                let (x, w, grad) = (x.to_contiguous(), w.to_contiguous(), grad.to_contiguous());
                let (xs, ws, gs) = (f32_slice(&x), f32_slice(&w), f32_slice(&grad));
                if let Some(node) = node_x {
                    grads.register::<Flex>(node.id, f32_tensor(g.input_grad(gs, ws), [g.n, g.c, g.h, g.w]));
                }
                if let Some(node) = node_w {
                    grads.register::<Flex>(node.id, f32_tensor(g.weight_grad(xs, gs), [g.c, 1, g.kh, g.kw]));
                }
            }
            None => {
                // Not f32 (or an unexpected shape): burn's generic backward.
                let c = w.layout().shape()[0];
                let opt = options(c, stride, padding);
                if let Some(node) = node_x {
                    grads.register::<Flex>(node.id, Flex::conv2d_x_backward(x.clone(), w.clone(), grad.clone(), opt.clone()));
                }
                if let Some(node) = node_w {
                    grads.register::<Flex>(node.id, Flex::conv2d_weight_backward(x, w, grad, opt));
                }
            }
        }
    }
}

impl<C: CheckpointStrategy> DepthwiseBackend for Autodiff<Flex, C> {
    fn depthwise_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, stride: usize, padding: usize) -> FloatTensor<Self> {
        match DepthwiseBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let xs = prep.checkpoint(&x);
                let ws = prep.checkpoint(&weight);
                let out = Flex::depthwise_conv2d(x.into_primitive(), weight.into_primitive(), stride, padding);
                prep.finish((xs, ws, stride, padding), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::depthwise_conv2d(x.into_primitive(), weight.into_primitive(), stride, padding)),
        }
    }
}

/// Sizes of one depthwise layer.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
    kh: usize,
    kw: usize,
    oh: usize,
    ow: usize,
    s: usize,
    p: usize,
}

impl Geometry {
    /// The sizes, when all three tensors are f32 and their shapes agree.
    fn of(x: &FlexTensor, w: &FlexTensor, g: &FlexTensor, s: usize, p: usize) -> Option<Self> {
        if [x.dtype(), w.dtype(), g.dtype()].iter().any(|d| *d != DType::F32) || s == 0 {
            return None;
        }
        let (xs, ws, gs) = (x.layout().shape(), w.layout().shape(), g.layout().shape());
        if xs.num_dims() != 4 || ws.num_dims() != 4 || gs.num_dims() != 4 {
            return None;
        }
        let geo = Self { n: xs[0], c: xs[1], h: xs[2], w: xs[3], kh: ws[2], kw: ws[3], oh: gs[2], ow: gs[3], s, p };
        let ok = ws[0] == geo.c
            && ws[1] == 1
            && gs[0] == geo.n
            && gs[1] == geo.c
            && geo.h + 2 * p >= geo.kh
            && geo.w + 2 * p >= geo.kw
            && geo.oh == (geo.h + 2 * p - geo.kh) / s + 1
            && geo.ow == (geo.w + 2 * p - geo.kw) / s + 1;
        ok.then_some(geo)
    }

    /// Output columns `ox` whose input column `ox·s + k − p` lies in `[0, w)`.
    fn valid(&self, k: usize, out: usize, inp: usize) -> std::ops::Range<usize> {
        // ox·s + k ≥ p  and  ox·s + k − p ≤ inp − 1.
        let lo = if k >= self.p { 0 } else { (self.p - k).div_ceil(self.s) };
        let hi = if inp + self.p > k { ((inp + self.p - k - 1) / self.s + 1).min(out) } else { 0 };
        lo..hi.max(lo)
    }

    /// dL/dx: every output gradient scattered back through the filter taps.
    fn input_grad(&self, g: &[f32], w: &[f32]) -> Vec<f32> {
        let (plane_in, plane_out, taps) = (self.h * self.w, self.oh * self.ow, self.kh * self.kw);
        let mut dx = vec![0.0f32; self.n * self.c * plane_in];
        dx.par_chunks_mut(plane_in).with_min_len((GRAIN / plane_in.max(1)).max(1)).enumerate().for_each(|(nc, dxp)| {
            let c = nc % self.c;
            let gp = &g[nc * plane_out..(nc + 1) * plane_out];
            let wc = &w[c * taps..(c + 1) * taps];
            for ky in 0..self.kh {
                let rows = self.valid(ky, self.oh, self.h);
                for kx in 0..self.kw {
                    let wk = wc[ky * self.kw + kx];
                    let cols = self.valid(kx, self.ow, self.w);
                    if cols.is_empty() {
                        continue;
                    }
                    let x0 = cols.start * self.s + kx - self.p;
                    for oy in rows.clone() {
                        let iy = oy * self.s + ky - self.p;
                        let grow = &gp[oy * self.ow + cols.start..oy * self.ow + cols.end];
                        let drow = &mut dxp[iy * self.w + x0..(iy + 1) * self.w];
                        axpy_strided(drow, grow, wk, self.s);
                    }
                }
            }
        });
        dx
    }

    /// dL/dw: per channel and tap, the sum over samples and output positions of gradient × input.
    fn weight_grad(&self, x: &[f32], g: &[f32]) -> Vec<f32> {
        let (plane_in, plane_out, taps) = (self.h * self.w, self.oh * self.ow, self.kh * self.kw);
        let mut dw = vec![0.0f32; self.c * taps];
        dw.par_chunks_mut(taps).with_min_len((GRAIN / (self.n * plane_in).max(1)).max(1)).enumerate().for_each(|(c, dwc)| {
            for n in 0..self.n {
                let nc = n * self.c + c;
                let xp = &x[nc * plane_in..(nc + 1) * plane_in];
                let gp = &g[nc * plane_out..(nc + 1) * plane_out];
                for ky in 0..self.kh {
                    let rows = self.valid(ky, self.oh, self.h);
                    for kx in 0..self.kw {
                        let cols = self.valid(kx, self.ow, self.w);
                        if cols.is_empty() {
                            continue;
                        }
                        let x0 = cols.start * self.s + kx - self.p;
                        let mut acc = 0.0f32;
                        for oy in rows.clone() {
                            let iy = oy * self.s + ky - self.p;
                            let grow = &gp[oy * self.ow + cols.start..oy * self.ow + cols.end];
                            let xrow = &xp[iy * self.w + x0..(iy + 1) * self.w];
                            acc += dot_strided(grow, xrow, self.s);
                        }
                        dwc[ky * self.kw + kx] += acc;
                    }
                }
            }
        });
        dw
    }
}

/// `dst[i·s] += a · src[i]` for every `i` of `src` (`dst` long enough). Stride 1 is a plain zip, which
/// the compiler vectorises.
#[inline]
fn axpy_strided(dst: &mut [f32], src: &[f32], a: f32, s: usize) {
    if s == 1 {
        for (d, x) in dst.iter_mut().zip(src) {
            *d += a * x;
        }
    } else {
        for (d, x) in dst.iter_mut().step_by(s).zip(src) {
            *d += a * x;
        }
    }
}

/// `Σ a[i] · b[i·s]`, with eight partial sums (so stride 1 vectorises despite f32 ordering).
#[inline]
fn dot_strided(a: &[f32], b: &[f32], s: usize) -> f32 {
    let mut acc = [0.0f32; 8];
    if s == 1 {
        let n = a.len().min(b.len());
        let (a, b) = (&a[..n], &b[..n]);
        let mut ca = a.chunks_exact(8);
        let mut cb = b.chunks_exact(8);
        for (x, y) in (&mut ca).zip(&mut cb) {
            for l in 0..8 {
                acc[l] += x[l] * y[l];
            }
        }
        let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
        acc.iter().sum::<f32>() + tail
    } else {
        for (i, (x, y)) in a.iter().zip(b.iter().step_by(s)).enumerate() {
            acc[i & 7] += x * y;
        }
        acc.iter().sum()
    }
}

/// Applies a depthwise `conv` (groups = in = out channels, square stride, symmetric explicit padding,
/// no dilation, no bias) to `x`: the extension on the CPU backend, `conv.forward` otherwise (and for
/// any conv this does not describe).
pub fn depthwise_conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [cout, cin_per_group, kh, kw] = conv.weight.dims();
    let pad = match conv.padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => Some(t),
        PaddingConfig2d::Valid => Some(0),
        _ => None,
    };
    let depthwise = conv.groups == cout && cin_per_group == 1 && x.dims()[1] == cout && conv.stride[0] == conv.stride[1];
    let plain = conv.bias.is_none() && conv.dilation == [1, 1] && kh > 0 && kw > 0;
    match pad {
        Some(p) if depthwise && plain && is_flex(x.device().as_dispatch()) => {
            let out = <burn::backend::Dispatch as DepthwiseBackend>::depthwise_conv2d(
                x.into_dispatch(),
                conv.weight.val().into_dispatch(),
                conv.stride[0],
                p,
            );
            Tensor::from_dispatch(out)
        }
        _ => conv.forward(x),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Device, Distribution};

    fn dw(c: usize, k: usize, s: usize, p: usize, dev: &Device) -> Conv2d {
        Conv2dConfig::new([c, c], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_groups(c)
            .with_bias(false)
            .init(dev)
    }

    fn max_abs(t: Tensor<4>) -> f32 {
        t.abs().max().into_scalar()
    }

    #[test]
    fn forward_and_gradients_equal_burns_grouped_conv() {
        let dev = Device::flex().autodiff();
        // Stride 1 and 2, padding 0 and 1, odd and even sizes, a 5 × 5 filter.
        for &(c, k, s, p, h, w) in &[(3, 3, 1, 1, 7, 6), (4, 3, 2, 1, 9, 8), (2, 3, 2, 0, 8, 7), (3, 5, 1, 2, 6, 6), (2, 3, 1, 0, 3, 3)] {
            let conv = dw(c, k, s, p, &dev);
            let x = Tensor::<4>::random([2, c, h, w], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let ours = depthwise_conv2d(&conv, x.clone());
            let theirs = conv.forward(x.clone());
            assert_eq!(ours.dims(), theirs.dims());
            let d = max_abs(ours.clone() - theirs.clone());
            assert!(d < 1e-5, "forward {d} for {c} {k} {s} {p} {h} {w}");
            // A non-uniform upstream gradient.
            let up = Tensor::<4>::random(ours.dims(), Distribution::Uniform(-1.0, 1.0), &dev);
            let g1 = (ours * up.clone()).sum().backward();
            let g2 = (theirs * up).sum().backward();
            let dx = max_abs(x.grad(&g1).unwrap() - x.grad(&g2).unwrap());
            let dwt = max_abs(conv.weight.grad(&g1).unwrap() - conv.weight.grad(&g2).unwrap());
            assert!(dx < 1e-4 && dwt < 1e-4, "gradients differ (x {dx}, w {dwt}) for {c} {k} {s} {p} {h} {w}");
        }
    }

    #[test]
    fn non_depthwise_convs_fall_through() {
        let dev = Device::flex();
        let conv = Conv2dConfig::new([4, 8], [3, 3]).with_groups(2).init(&dev);
        let x = Tensor::<4>::random([1, 4, 5, 5], Distribution::Uniform(-1.0, 1.0), &dev);
        let d = max_abs(depthwise_conv2d(&conv, x.clone()) - conv.forward(x));
        assert_eq!(d, 0.0);
    }
}

//! Depthwise convolution (MobileNet-v2's 3 × 3 per-channel filters, Sandler et al. §3.2) with its own
//! backward pass on burn's CPU backend.
//!
//! burn 0.22 differentiates a grouped convolution's weight by looping over the groups: for a depthwise
//! layer that is one slice, one transposing copy and one small convolution per channel, which took
//! ≈ 20 % of a MobileNet-v2 training step on `Device::flex()`. Here both passes run over zero-padded
//! phase planes (see [`Geometry::backward`]), parallel over (sample, channel) planes: the forward pass
//! is one multiply-add per filter tap over a contiguous run, the backward pass one dot product (weight
//! gradient) and one multiply-add (input gradient) per tap. burn's own depthwise forward kernel
//! checks each tap's valid output range per row and took ≈ 10 % of a 64 px training step, more than
//! the whole backward pass does here.
//!
//! It is a burn backend extension (`#[backend_extension]`) implemented for `Flex` and
//! `Autodiff<Flex>`; on other devices (wgpu, CUDA) [`depthwise_conv2d`] is burn's `conv2d` with
//! `groups = channels`, so results do not depend on the device beyond rounding.

use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ConvOptions, ModuleOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use crate::flex_ext::{Filler, GRAIN, f32_shapes, f32_slice, f32_tensor, is_flex, par_fill, par_zeros};
use crate::graph::{Grads, KernelOp, flex_and_autodiff, wanted};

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

/// The depthwise convolution as a [`KernelOp`]; its parameters are the stride and the padding.
#[derive(Debug)]
struct Depthwise;

impl KernelOp for Depthwise {
    type Params = (usize, usize);

    fn forward(x: FlexTensor, weight: FlexTensor, (stride, padding): (usize, usize)) -> FlexTensor {
        match Geometry::new(&x, &weight, stride, padding) {
            Some(g) => {
                let (x, weight) = (x.to_contiguous(), weight.to_contiguous());
                let y = g.forward(f32_slice(&x), f32_slice(&weight));
                f32_tensor(y, [g.n, g.c, g.oh, g.ow])
            }
            None => {
                let c = weight.layout().shape()[0];
                Flex::conv2d(x, weight, None, options(c, stride, padding))
            }
        }
    }

    fn backward(x: &FlexTensor, w: &FlexTensor, grad: &FlexTensor, (stride, padding): (usize, usize), want: [bool; 2]) -> Grads {
        match Geometry::of(x, w, grad, stride, padding) {
            Some(g) => {
                let (dx, dw) = g.backward(f32_slice(x), f32_slice(grad), f32_slice(w), want[0]);
                wanted(want, || f32_tensor(dx, [g.n, g.c, g.h, g.w]), || f32_tensor(dw, [g.c, 1, g.kh, g.kw]))
            }
            None => {
                // Not f32 (or an unexpected shape): burn's generic backward.
                let opt = options(w.layout().shape()[0], stride, padding);
                wanted(
                    want,
                    || Flex::conv2d_x_backward(x.clone(), w.clone(), grad.clone(), opt.clone()),
                    || Flex::conv2d_weight_backward(x.clone(), w.clone(), grad.clone(), opt.clone()),
                )
            }
        }
    }
}

flex_and_autodiff!(DepthwiseBackend::depthwise_conv2d => Depthwise, stride: usize, padding: usize);

/// Sizes of one depthwise layer.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Geometry {
    pub(crate) n: usize,
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) kh: usize,
    pub(crate) kw: usize,
    pub(crate) oh: usize,
    pub(crate) ow: usize,
    pub(crate) s: usize,
    pub(crate) p: usize,
}

impl Geometry {
    /// The sizes of a depthwise conv of `x` `[N, C, H, W]` by `w` `[C, 1, kh, kw]`, when both are f32
    /// and their shapes agree.
    pub(crate) fn new(x: &FlexTensor, w: &FlexTensor, s: usize, p: usize) -> Option<Self> {
        let (xs, ws) = f32_shapes(x, w, 4)?;
        if s == 0 {
            return None;
        }
        let (h, wd, kh, kw) = (xs[2], xs[3], ws[2], ws[3]);
        let ok = ws[0] == xs[1] && ws[1] == 1 && kh > 0 && kw > 0 && h + 2 * p >= kh && wd + 2 * p >= kw;
        ok.then(|| Self { n: xs[0], c: xs[1], h, w: wd, kh, kw, oh: (h + 2 * p - kh) / s + 1, ow: (wd + 2 * p - kw) / s + 1, s, p })
    }

    /// [`Self::new`], when the output gradient `g` also has the output's f32 shape.
    fn of(x: &FlexTensor, w: &FlexTensor, g: &FlexTensor, s: usize, p: usize) -> Option<Self> {
        let geo = Self::new(x, w, s, p)?;
        let gs = g.layout().shape();
        let ok = g.dtype() == DType::F32 && gs.num_dims() == 4 && gs[0] == geo.n && gs[1] == geo.c && gs[2] == geo.oh && gs[3] == geo.ow;
        ok.then_some(geo)
    }

    /// The output `[N, C, oh, ow]`: per (sample, channel) plane, the input is scattered into its phase
    /// planes (as in [`Self::backward`]) and each filter tap adds its weight times one contiguous run
    /// of a phase plane into an accumulator at row stride `C`, whose first `ow` columns are the
    /// output rows.
    fn forward(&self, x: &[f32], w: &[f32]) -> Vec<f32> {
        let (plane_in, plane_out, taps) = (self.h * self.w, self.oh * self.ow, self.kh * self.kw);
        let ph = Phases::of(self);
        let min_len = (GRAIN / plane_in.max(1)).max(1);
        par_fill(self.n * self.c * plane_out, plane_out, min_len, |nc, out| {
            let c = nc % self.c;
            let xp = &x[nc * plane_in..(nc + 1) * plane_in];
            let wc = &w[c * taps..(c + 1) * taps];
            Scratch::with(&ph, |mut sc| {
                pulp::Arch::new().dispatch(
                    #[inline(always)]
                    || self.plane_forward(&ph, xp, wc, out, &mut sc),
                )
            });
        })
    }

    /// One (sample, channel) plane of [`Self::forward`]: input `xp`, filter `wc`, output rows to `out`.
    #[inline(always)]
    fn plane_forward(&self, ph: &Phases, xp: &[f32], wc: &[f32], out: &mut Filler<'_>, sc: &mut Bufs<'_>) {
        let stride = ph.stride;
        let run = self.oh * stride;
        self.scatter(ph, xp, sc.phases);
        let acc = &mut sc.grad[..run];
        acc.fill(0.0);
        for ky in 0..self.kh {
            for kx in 0..self.kw {
                let start = ph.tap(ky, kx);
                axpy(acc, &sc.phases[start..start + run], wc[ky * self.kw + kx]);
            }
        }
        for row in acc.chunks_exact(stride) {
            out.extend(row[..self.ow].iter().copied());
        }
    }

    /// Scatters input plane `xp` into the zero-padded phase planes `phases` (layout `ph`).
    #[inline(always)]
    pub(crate) fn scatter(&self, ph: &Phases, xp: &[f32], phases: &mut [f32]) {
        let (s, p, stride) = (self.s, self.p, ph.stride);
        phases.fill(0.0);
        for iy in 0..self.h.min(ph.rows_total.saturating_sub(p)) {
            let r = iy + p;
            let xrow = &xp[iy * self.w..(iy + 1) * self.w];
            for b in 0..s {
                let Some((j0, j1, first)) = ph.span(b, p, self.w) else { continue };
                let base = ph.offset(r % s, b) + (r / s) * stride;
                let dst = &mut phases[base + j0..base + j1];
                if s == 1 {
                    dst.copy_from_slice(&xrow[first..first + (j1 - j0)]);
                } else {
                    for (d, &v) in dst.iter_mut().zip(xrow[first..].iter().step_by(s)) {
                        *d = v;
                    }
                }
            }
        }
    }

    /// dL/dx (when `want_dx`) and dL/dw in one pass over the (sample, channel) planes.
    ///
    /// Each plane's input is copied once into `s × s` zero-padded phase planes (phase `(a, b)` holds the
    /// padded input's rows `≡ a` and columns `≡ b` mod `s`), all with one row stride `C`, and its output
    /// gradient into a plane with that same row stride (zeros past column `ow`). Filter tap `(ky, kx)`
    /// then pairs the gradient plane, as one contiguous run of `oh·C` values, with the run of phase
    /// `(ky mod s, kx mod s)` starting at row `ky/s`, column `kx/s`: the tap's weight gradient is one
    /// dot product and its input gradient one multiply-add over that run (the gradient's zero columns
    /// contribute nothing). The loops are compiled for the machine's widest SIMD (`pulp` runtime
    /// dispatch). The per-plane weight-gradient sums are reduced over samples afterwards.
    fn backward(&self, x: &[f32], g: &[f32], w: &[f32], want_dx: bool) -> (Vec<f32>, Vec<f32>) {
        let (plane_in, plane_out, taps) = (self.h * self.w, self.oh * self.ow, self.kh * self.kw);
        let planes = self.n * self.c;
        let mut dx = if want_dx { par_zeros(planes * plane_in) } else { Vec::new() };
        let mut partial = vec![0.0f32; planes * taps];
        let ph = Phases::of(self);
        let min_len = (GRAIN / plane_in.max(1)).max(1);
        let work = |nc: usize, dxp: Option<&mut [f32]>, part: &mut [f32]| {
            let c = nc % self.c;
            let xp = &x[nc * plane_in..(nc + 1) * plane_in];
            let gp = &g[nc * plane_out..(nc + 1) * plane_out];
            let wc = &w[c * taps..(c + 1) * taps];
            Scratch::with(&ph, |mut sc| {
                pulp::Arch::new().dispatch(
                    #[inline(always)]
                    || self.plane(&ph, xp, gp, wc, dxp, part, &mut sc),
                )
            });
        };
        if want_dx {
            dx.par_chunks_mut(plane_in.max(1))
                .zip(partial.par_chunks_mut(taps))
                .with_min_len(min_len)
                .enumerate()
                .for_each(|(nc, (dxp, part))| work(nc, Some(dxp), part));
        } else {
            partial.par_chunks_mut(taps).with_min_len(min_len).enumerate().for_each(|(nc, part)| work(nc, None, part));
        }
        let mut dw = vec![0.0f32; self.c * taps];
        for n in 0..self.n {
            for (d, p) in dw.iter_mut().zip(&partial[n * self.c * taps..(n + 1) * self.c * taps]) {
                *d += p;
            }
        }
        (dx, dw)
    }

    /// One (sample, channel) plane: input `xp`, output gradient `gp`, filter `wc`; writes the plane's
    /// weight-gradient sums into `part` and its input gradient into `dxp` (zeroed).
    #[inline(always)]
    fn plane(&self, ph: &Phases, xp: &[f32], gp: &[f32], wc: &[f32], dxp: Option<&mut [f32]>, part: &mut [f32], sc: &mut Bufs<'_>) {
        let (s, p, ow, stride) = (self.s, self.p, self.ow, ph.stride);
        let run = self.oh * stride;
        self.scatter(ph, xp, sc.phases);
        // The output gradient at row stride C.
        sc.grad.fill(0.0);
        for (dst, src) in sc.grad.chunks_exact_mut(stride).zip(gp.chunks_exact(ow)) {
            dst[..ow].copy_from_slice(src);
        }
        let grad = &sc.grad[..run];
        for ky in 0..self.kh {
            for kx in 0..self.kw {
                let start = ph.tap(ky, kx);
                part[ky * self.kw + kx] = dot(grad, &sc.phases[start..start + run]);
            }
        }
        let Some(dxp) = dxp else { return };
        sc.dphases.fill(0.0);
        for ky in 0..self.kh {
            for kx in 0..self.kw {
                let start = ph.tap(ky, kx);
                axpy(&mut sc.dphases[start..start + run], grad, wc[ky * self.kw + kx]);
            }
        }
        // Gather the interior back (input pixels no output reads keep 0).
        for iy in 0..self.h.min(ph.rows_total.saturating_sub(p)) {
            let r = iy + p;
            let drow = &mut dxp[iy * self.w..(iy + 1) * self.w];
            for b in 0..s {
                let Some((j0, j1, first)) = ph.span(b, p, self.w) else { continue };
                let base = ph.offset(r % s, b) + (r / s) * stride;
                let src = &sc.dphases[base + j0..base + j1];
                if s == 1 {
                    drow[first..first + (j1 - j0)].copy_from_slice(src);
                } else {
                    for (d, &v) in drow[first..].iter_mut().step_by(s).zip(src) {
                        *d = v;
                    }
                }
            }
        }
    }
}

/// `Σ a[i]·b[i]` with sixteen partial sums, so that it vectorises despite f32 ordering.
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `dst[i] += a·src[i]`.
#[inline(always)]
pub(crate) fn axpy(dst: &mut [f32], src: &[f32], a: f32) {
    for (d, &v) in dst.iter_mut().zip(src) {
        *d += v * a;
    }
}

/// Each rayon thread's scratch planes for [`Geometry::plane`] and [`Geometry::plane_forward`], kept
/// between planes and layers (grown, never shrunk): fresh zeroed planes per rayon task were ≈ 6 % of
/// a 64 px training step.
#[derive(Default)]
struct Scratch {
    phases: Vec<f32>,
    dphases: Vec<f32>,
    grad: Vec<f32>,
}

/// One plane's views of a [`Scratch`], sized for its layer (contents unspecified: each use fills them).
struct Bufs<'a> {
    phases: &'a mut [f32],
    dphases: &'a mut [f32],
    grad: &'a mut [f32],
}

impl Scratch {
    /// Runs `f` on this thread's scratch, sized for layout `ph`.
    fn with<R>(ph: &Phases, f: impl FnOnce(Bufs<'_>) -> R) -> R {
        thread_local! {
            static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
        }
        SCRATCH.with_borrow_mut(|sc| {
            for (v, len) in [(&mut sc.phases, ph.len), (&mut sc.dphases, ph.len), (&mut sc.grad, ph.grad_len)] {
                if v.len() < len {
                    v.resize(len, 0.0);
                }
            }
            f(Bufs { phases: &mut sc.phases[..ph.len], dphases: &mut sc.dphases[..ph.len], grad: &mut sc.grad[..ph.grad_len] })
        })
    }
}

/// The layout of the `s × s` phase planes of one zero-padded input plane. Only the padded rows and
/// columns some output reads are kept: `(oh − 1)·s + kh` by `(ow − 1)·s + kw`. Every phase plane has
/// the row stride of the widest, `C`, and one spare row, so that a tap's run of `oh·C` values never
/// leaves its plane.
#[derive(Debug)]
pub(crate) struct Phases {
    s: usize,
    rows_total: usize,
    /// Columns of phase column-class `b`.
    cols: Vec<usize>,
    /// The common row stride `C`.
    pub(crate) stride: usize,
    /// Start of phase `(a, b)` at index `a·s + b`.
    starts: Vec<usize>,
    pub(crate) len: usize,
    /// Length of the output-gradient plane at stride `C`.
    pub(crate) grad_len: usize,
}

impl Phases {
    pub(crate) fn of(g: &Geometry) -> Self {
        let s = g.s;
        let rows_total = (g.oh - 1) * s + g.kh;
        let cols_total = (g.ow - 1) * s + g.kw;
        let rows: Vec<usize> = (0..s).map(|a| rows_total.saturating_sub(a).div_ceil(s)).collect();
        let cols: Vec<usize> = (0..s).map(|b| cols_total.saturating_sub(b).div_ceil(s)).collect();
        let stride = cols[0];
        let mut starts = Vec::with_capacity(s * s);
        let mut len = 0;
        for &r in &rows {
            for _ in 0..s {
                starts.push(len);
                len += (r + 1) * stride;
            }
        }
        Self { s, rows_total, cols, stride, starts, len, grad_len: g.oh * stride }
    }

    /// For column class `b`: the phase columns `j0..j1` that hold input columns (padding `p`, input
    /// width `w`), and the input column of `j0`; `None` when there are none.
    #[inline(always)]
    fn span(&self, b: usize, p: usize, w: usize) -> Option<(usize, usize, usize)> {
        let s = self.s;
        // Phase column j is padded column s·j + b, input column s·j + b − p ∈ [0, w).
        let j0 = p.saturating_sub(b).div_ceil(s);
        let j1 = (w + p).saturating_sub(b).div_ceil(s).min(self.cols[b]);
        (j0 < j1).then(|| (j0, j1, s * j0 + b - p))
    }

    /// Where filter tap `(ky, kx)`'s run of `oh·C` values starts.
    #[inline(always)]
    pub(crate) fn tap(&self, ky: usize, kx: usize) -> usize {
        let s = self.s;
        self.offset(ky % s, kx % s) + (ky / s) * self.stride + kx / s
    }

    #[inline(always)]
    pub(crate) fn offset(&self, a: usize, b: usize) -> usize {
        self.starts[a * self.s + b]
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
    use crate::flex_ext::testing::{grad_diff, max_abs, same_as_burn};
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

    #[test]
    fn forward_and_gradients_equal_burns_grouped_conv() {
        let dev = Device::flex().autodiff();
        // Stride 1, 2 and 3, padding 0 to 2, odd and even sizes down to 1 × 1, a 5 × 5 filter.
        for &(c, k, s, p, h, w) in &[
            (3, 3, 1, 1, 7, 6),
            (4, 3, 2, 1, 9, 8),
            (2, 3, 2, 0, 8, 7),
            (3, 5, 1, 2, 6, 6),
            (2, 3, 1, 0, 3, 3),
            (3, 3, 2, 1, 4, 4),
            (2, 3, 2, 1, 5, 7),
            (2, 3, 2, 1, 1, 1),
            (2, 3, 3, 1, 8, 7),
        ] {
            let conv = dw(c, k, s, p, &dev);
            let x = Tensor::<4>::random([2, c, h, w], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let what = format!("{c} {k} {s} {p} {h} {w}");
            let g = same_as_burn(&what, &x, depthwise_conv2d(&conv, x.clone()), conv.forward(x.clone()), 1e-5);
            let dwt = grad_diff(&conv.weight, &g);
            assert!(dwt < 1e-4, "{what}: weight gradients differ by {dwt}");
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

//! Channels-last inference with batch norm folded into the convolutions: what onboard inference runs
//! on burn's CPU backend (burn's CPU convolutions are NCHW, one pass per layer for the conv, one for
//! batch norm + activation, and one for a residual add).
//!
//! In inference batch norm is an affine map per channel, `BN(z) = γ (z − μ) / √(σ² + ε) + β` with the
//! running statistics, so it folds into the convolution before it: weights `w · s` and bias
//! `(b − μ) s + β` with `s = γ / √(σ² + ε)`. A [`FoldedConv`] is that folded convolution with its
//! activation (and an optional residual added after it) applied while each output block is still in
//! the cache: one pass over memory per layer instead of three.
//!
//! The layout is channels-last ([`Nhwc`]): a 1 × 1 convolution is then one GEMM over every pixel of the
//! batch (`[pixels, C_in] · [C_in, C_out]`, in blocks of rows on rayon's pool), and a depthwise or
//! small-input convolution runs over contiguous channel vectors (SIMD versions picked at run time by
//! `multiversion`). Results equal burn's NCHW layers to rounding (summation order
//! differs); the zoo's MobileNet-v2 inference test holds them to it.

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, PaddingConfig2d};
use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::batchnorm::Activation;
use crate::flex_ext::GRAIN;
use crate::matmul::{Mat, Product, gemm_into, gemm_uninit};

/// A batch of feature maps in channels-last order: value `(b, y, x, ch)` at `((b·h + y)·w + x)·c + ch`.
#[derive(Debug, Clone, PartialEq)]
pub struct Nhwc {
    /// Batch size.
    pub n: usize,
    /// Height in pixels.
    pub h: usize,
    /// Width in pixels.
    pub w: usize,
    /// Channels.
    pub c: usize,
    /// `n · h · w · c` values.
    pub data: Vec<f32>,
}

impl Nhwc {
    /// Transposes planar `[n, c, h, w]` values (a raster batch) to channels-last; `None` when `x`
    /// does not hold `n · c · h · w` values.
    pub fn from_nchw(x: &[f32], n: usize, c: usize, h: usize, w: usize) -> Option<Self> {
        let plane = h * w;
        if x.len() != n * c * plane || plane == 0 || c == 0 {
            return (x.is_empty() && n * c * plane == 0).then(|| Self { n, h, w, c, data: Vec::new() });
        }
        let mut data = vec![0.0f32; x.len()];
        data.par_chunks_mut(plane * c).zip(x.par_chunks(plane * c)).for_each(|(dst, src)| {
            for (ch, plane_src) in src.chunks_exact(plane).enumerate() {
                for (p, &v) in plane_src.iter().enumerate() {
                    dst[p * c + ch] = v;
                }
            }
        });
        Some(Self { n, h, w, c, data })
    }

    /// The mean over each sample's pixels per channel (global average pooling): `[n, c]`.
    pub fn mean_over_pixels(&self) -> Vec<f32> {
        let (c, pixels) = (self.c, self.h * self.w);
        let mut out = vec![0.0f32; self.n * c];
        if pixels == 0 || c == 0 {
            return out;
        }
        out.par_chunks_mut(c).zip(self.data.par_chunks(pixels * c)).for_each(|(mean, sample)| {
            for px in sample.chunks_exact(c) {
                for (m, v) in mean.iter_mut().zip(px) {
                    *m += v;
                }
            }
            let inv = 1.0 / pixels as f32;
            for m in mean.iter_mut() {
                *m *= inv;
            }
        });
        out
    }
}

/// How a [`FoldedConv`] is computed, with its weight layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// 1 × 1, stride 1, no padding: one GEMM; weight `[C_in, C_out]`.
    Pointwise,
    /// Depthwise (groups = channels): weight `[k·k, C]`.
    Depthwise,
    /// Any other ungrouped conv (the stems): weight `[k, k, C_in, C_out]`.
    Dense,
}

/// An inference convolution with its batch norm folded in, then an activation: `act(conv(x) + bias)`.
#[derive(Debug, Clone)]
pub struct FoldedConv {
    pub(crate) kind: Kind,
    pub(crate) cin: usize,
    pub(crate) cout: usize,
    pub(crate) k: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
    pub(crate) weight: Vec<f32>,
    bias: Vec<f32>,
    lo: f32,
    hi: f32,
}

/// Values of a float tensor on the host, as f32 (a layer's weights copied once for inference);
/// `what` names the tensor in the error.
pub(crate) fn host<const D: usize>(t: burn::tensor::Tensor<D>, what: &str) -> Result<Vec<f32>, String> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| format!("{what}: {e:?}"))
}

impl FoldedConv {
    /// `conv` followed by `bn` in inference (its running statistics, when given) and `act`. `conv`
    /// must have a square kernel, one stride for both axes, the same padding on every side (or none),
    /// no dilation, and groups 1 or one per channel (depthwise); anything else is an error naming
    /// what differs.
    pub fn new(conv: &Conv2d, bn: Option<&BatchNorm>, act: Activation) -> Result<Self, String> {
        let [cout, cin_g, kh, kw] = conv.weight.dims();
        let pad = match conv.padding {
            PaddingConfig2d::Valid => 0,
            PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => t,
            ref p => return Err(format!("padding {p:?} is not the same on every side")),
        };
        if kh != kw || conv.stride[0] != conv.stride[1] || conv.dilation != [1, 1] {
            return Err(format!("kernel {kh}×{kw}, stride {:?}, dilation {:?}: not square and undilated", conv.stride, conv.dilation));
        }
        let (k, stride) = (kh, conv.stride[0]);
        let kind = match conv.groups {
            1 if k == 1 && stride == 1 && pad == 0 => Kind::Pointwise,
            1 => Kind::Dense,
            g if g == cout && cin_g == 1 && k <= MAX_DEPTHWISE_K => Kind::Depthwise,
            g => return Err(format!("{g} groups over {cout} outputs: neither ungrouped nor depthwise")),
        };
        let cin = if kind == Kind::Depthwise { cout } else { cin_g };
        let w = host(conv.weight.val(), "conv weight")?;
        let b0 = match &conv.bias {
            Some(b) => host(b.val(), "conv bias")?,
            None => vec![0.0; cout],
        };
        let (scale, shift) = match bn {
            Some(bn) => {
                let (gamma, beta) = (host(bn.gamma.val(), "batch norm γ")?, host(bn.beta.val(), "batch norm β")?);
                let (mean, var) = (host(bn.running_mean.value(), "running mean")?, host(bn.running_var.value(), "running variance")?);
                if [gamma.len(), beta.len(), mean.len(), var.len()] != [cout; 4] {
                    return Err(format!("batch norm over {} channels after a conv with {cout} outputs", gamma.len()));
                }
                let s: Vec<f32> = gamma.iter().zip(&var).map(|(g, v)| g / (v + bn.epsilon as f32).sqrt()).collect();
                let shift = beta.iter().zip(&mean).zip(&s).map(|((b, m), s)| b - m * s).collect();
                (s, shift)
            }
            None => (vec![1.0; cout], vec![0.0; cout]),
        };
        let bias = (0..cout).map(|o| b0[o] * scale[o] + shift[o]).collect();
        let taps = k * k;
        let mut weight = vec![0.0f32; w.len()];
        for o in 0..cout {
            for i in 0..cin_g {
                for t in 0..taps {
                    let v = w[(o * cin_g + i) * taps + t] * scale[o];
                    let at = match kind {
                        Kind::Pointwise => i * cout + o,
                        Kind::Depthwise => t * cout + o,
                        Kind::Dense => (t * cin + i) * cout + o,
                    };
                    weight[at] = v;
                }
            }
        }
        let (lo, hi) = act.bounds();
        Ok(Self { kind, cin, cout, k, stride, pad, weight, bias, lo: lo as f32, hi: hi as f32 })
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.cout
    }

    /// The output's height and width for an `h × w` input.
    pub fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        let o = |s: usize| (s + 2 * self.pad).saturating_sub(self.k) / self.stride + 1;
        (o(h), o(w))
    }

    /// `act(conv(x) + bias)`, plus `residual` (same shape as the output) after the activation when
    /// given (MobileNet-v2's linear bottleneck). An input with other channels than the conv's, a
    /// residual of another shape, or an input smaller than the kernel is an error.
    pub fn forward(&self, x: &Nhwc, residual: Option<&Nhwc>) -> Result<Nhwc, String> {
        let mut out = Nhwc { n: 0, h: 0, w: 0, c: 0, data: Vec::new() };
        self.forward_into(x, residual, &mut out)?;
        Ok(out)
    }

    /// [`forward`](Self::forward) into `out`, reusing its buffer (a network's layers ping-pong between
    /// a few buffers instead of asking the allocator for fresh, page-faulting memory per layer).
    pub fn forward_into(&self, x: &Nhwc, residual: Option<&Nhwc>, out: &mut Nhwc) -> Result<(), String> {
        if x.c != self.cin {
            return Err(format!("input has {} channels, the conv takes {}", x.c, self.cin));
        }
        if x.h + 2 * self.pad < self.k || x.w + 2 * self.pad < self.k {
            return Err(format!("input {}×{} is smaller than the {}×{} kernel", x.h, x.w, self.k, self.k));
        }
        let (oh, ow) = self.out_size(x.h, x.w);
        if let Some(r) = residual
            && (r.n, r.h, r.w, r.c) != (x.n, oh, ow, self.cout)
        {
            return Err(format!("residual {}×{}×{}×{} for an output {}×{oh}×{ow}×{}", r.n, r.h, r.w, r.c, x.n, self.cout));
        }
        let len = x.n * oh * ow * self.cout;
        // The kernels write every value (the GEMM in full, the spatial rows after zeroing each row
        // in the cache), so the buffer is reused without a clearing pass over it.
        out.data.clear();
        out.data.reserve(len);
        let slots = &mut out.data.spare_capacity_mut()[..len];
        if len > 0 {
            match self.kind {
                Kind::Pointwise => self.pointwise(x, residual, slots),
                Kind::Depthwise | Kind::Dense => self.spatial(x, oh, ow, residual, slots),
            }
        }
        // SAFETY: `pointwise` and `spatial` partition `slots` into chunks and initialise each in full
        // (`gemm_uninit`, `zeroed`) before anything reads it; a panic in any chunk propagates before
        // this line, leaving `out.data` empty.
        #[allow(unsafe_code)]
        unsafe {
            out.data.set_len(len)
        };
        (out.n, out.h, out.w, out.c) = (x.n, oh, ow, self.cout);
        Ok(())
    }

    /// Bias, activation and residual (the same block of the residual map) on a block of output
    /// pixels, in place.
    #[inline(always)]
    pub(crate) fn finish(&self, out: &mut [f32], residual: Option<&[f32]>) {
        let (lo, hi) = (self.lo, self.hi);
        match residual {
            Some(r) => {
                for (px, rp) in out.chunks_exact_mut(self.cout).zip(r.chunks_exact(self.cout)) {
                    for ((o, b), r) in px.iter_mut().zip(&self.bias).zip(rp) {
                        *o = (*o + b).max(lo).min(hi) + r;
                    }
                }
            }
            None => {
                for px in out.chunks_exact_mut(self.cout) {
                    for (o, b) in px.iter_mut().zip(&self.bias) {
                        *o = (*o + b).max(lo).min(hi);
                    }
                }
            }
        }
    }

    /// A 1 × 1 conv: `[pixels, C_in] · [C_in, C_out]` in blocks of rows, each finished in the cache.
    fn pointwise(&self, x: &Nhwc, residual: Option<&Nhwc>, out: &mut [MaybeUninit<f32>]) {
        let (cin, cout) = (self.cin, self.cout);
        let rows = (32_768 / cin.max(cout)).clamp(16, 1024);
        out.par_chunks_mut(rows * cout).enumerate().for_each(|(k, slots)| {
            let (r0, r) = (k * rows, slots.len() / cout);
            let lhs = Mat { data: &x.data[r0 * cin..(r0 + r) * cin], rs: cin, cs: 1 };
            let rhs = Mat { data: &self.weight, rs: cout, cs: 1 };
            let dst = gemm_uninit(slots, Product { lhs, rhs, rows: r, inner: cin, cols: cout });
            finish_block(self, dst, residual.map(|m| &m.data[r0 * cout..(r0 + r) * cout]));
        });
    }

    /// A depthwise or dense `k × k` conv, one output row per task (several when rows are short):
    /// tap by tap over the whole output row, which stays in the L1/L2 cache meanwhile.
    fn spatial(&self, x: &Nhwc, oh: usize, ow: usize, residual: Option<&Nhwc>, out: &mut [MaybeUninit<f32>]) {
        let row_len = ow * self.cout;
        let min_len = (GRAIN / row_len.max(1)).max(1);
        out.par_chunks_mut(row_len).with_min_len(min_len).enumerate().for_each(|(row, slots)| {
            let dst = zeroed(slots);
            spatial_row(self, x, row / oh, row % oh, dst, residual.map(|m| &m.data[row * row_len..(row + 1) * row_len]));
        });
    }

    /// The input column under output column `ox` for kernel column `kx` (`None`: in the padding).
    #[inline(always)]
    fn column(&self, ox: usize, kx: usize, w: usize) -> Option<usize> {
        (ox * self.stride + kx).checked_sub(self.pad).filter(|&ix| ix < w)
    }

    /// One output row of a depthwise conv from its input rows inside the image (with their kernel
    /// rows): per
    /// pixel and block of [`DW_LANES`] channels, every tap summed in registers and the block stored
    /// once (a tap-by-tap sweep reads and writes the output row once per tap).
    #[inline(always)]
    pub(crate) fn depthwise_row(&self, rows: &[(usize, &[f32])], w: usize, dst: &mut [f32]) {
        let (c, k, s, p) = (self.cout, self.k, self.stride, self.pad);
        let ow = dst.len() / c;
        // Kernel columns inside the image for output column ox: ox·s + kx − p in [0, w).
        let span = |ox: usize| (p.saturating_sub(ox * s), (w + p).saturating_sub(ox * s).min(k));
        let full = c - c % DW_LANES;
        if k == 3 {
            // MobileNet-v2's 3 × 3: per block of channels, the nine weight vectors stay in registers
            // while the row is swept.
            for cb in (0..full).step_by(DW_LANES) {
                let mut wk = [[0.0f32; DW_LANES]; 9];
                for (t, wt) in wk.iter_mut().enumerate() {
                    *wt = *lanes(&self.weight, t * c + cb);
                }
                for ox in 0..ow {
                    let (lo, hi) = span(ox);
                    let x0 = (ox * s + lo).saturating_sub(p) * c + cb;
                    let mut acc = [0.0f32; DW_LANES];
                    for &(ky, r) in rows {
                        for (j, kx) in (lo..hi).enumerate() {
                            let xs = lanes(r, x0 + j * c);
                            for ((a, xv), wv) in acc.iter_mut().zip(xs).zip(&wk[ky * 3 + kx]) {
                                *a += xv * wv;
                            }
                        }
                    }
                    dst[ox * c + cb..ox * c + cb + DW_LANES].copy_from_slice(&acc);
                }
            }
        } else {
            for ox in 0..ow {
                let (lo, hi) = span(ox);
                let x0 = (ox * s + lo).saturating_sub(p) * c;
                for cb in (0..full).step_by(DW_LANES) {
                    let mut acc = [0.0f32; DW_LANES];
                    for &(ky, r) in rows {
                        for (j, kx) in (lo..hi).enumerate() {
                            let xs = lanes(r, x0 + j * c + cb);
                            let ws = lanes(&self.weight, (ky * k + kx) * c + cb);
                            for ((a, xv), wv) in acc.iter_mut().zip(xs).zip(ws) {
                                *a += xv * wv;
                            }
                        }
                    }
                    dst[ox * c + cb..ox * c + cb + DW_LANES].copy_from_slice(&acc);
                }
            }
        }
        if full < c {
            // The channels after the last full block (MobileNet-v2's counts are multiples of 8).
            for ox in 0..ow {
                let (lo, hi) = span(ox);
                let x0 = (ox * s + lo).saturating_sub(p) * c;
                let o = &mut dst[ox * c + full..(ox + 1) * c];
                o.fill(0.0);
                for &(ky, r) in rows {
                    for (j, kx) in (lo..hi).enumerate() {
                        let xs = &r[x0 + j * c + full..x0 + (j + 1) * c];
                        let ws = &self.weight[(ky * k + kx) * c + full..(ky * k + kx + 1) * c];
                        for ((a, xv), wv) in o.iter_mut().zip(xs).zip(ws) {
                            *a += xv * wv;
                        }
                    }
                }
            }
        }
    }

    /// One output row of a dense conv as one GEMM: the row's input patches (`k · k · C_in` values
    /// per output pixel, zeros in the padding, in the weight's `(ky, kx, c)` order) times the
    /// `[k · k · C_in, C_out]` weight.
    #[inline(always)]
    fn dense_row<'a>(&self, row: &impl Fn(usize) -> Option<&'a [f32]>, w: usize, dst: &mut [f32]) {
        let (k, cin, cout) = (self.k, self.cin, self.cout);
        let (patch, ow) = (k * k * cin, dst.len() / cout);
        PATCHES.with_borrow_mut(|buf| {
            buf.clear();
            buf.resize(ow * patch, 0.0);
            for ky in 0..k {
                let Some(in_row) = row(ky) else { continue };
                for (ox, p) in buf.chunks_exact_mut(patch).enumerate() {
                    for kx in 0..k {
                        let Some(ix) = self.column(ox, kx, w) else { continue };
                        let at = (ky * k + kx) * cin;
                        p[at..at + cin].copy_from_slice(&in_row[ix * cin..(ix + 1) * cin]);
                    }
                }
            }
            let lhs = Mat { data: buf, rs: patch, cs: 1 };
            let rhs = Mat { data: &self.weight, rs: cout, cs: 1 };
            gemm_into(dst, Product { lhs, rhs, rows: ow, inner: patch, cols: cout }, false);
        });
    }
}

std::thread_local! {
    /// The input patches of one dense-conv output row ([`FoldedConv::dense_row`]), reused per thread.
    static PATCHES: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The largest depthwise kernel side [`FoldedConv`] takes (MobileNet-v2's is 3).
pub(crate) const MAX_DEPTHWISE_K: usize = 16;

/// Channels per register block of the depthwise kernel (one AVX-512 vector, two AVX2 ones);
/// MobileNet-v2's channel counts are multiples of 8, so a remainder block is rare and short.
const DW_LANES: usize = 16;

/// The [`DW_LANES`] values of `v` from `at` (a fixed-size view the compiler keeps in registers).
#[inline(always)]
fn lanes(v: &[f32], at: usize) -> &[f32; DW_LANES] {
    match v[at..at + DW_LANES].try_into() {
        Ok(a) => a,
        Err(_) => unreachable!("a slice of DW_LANES values"),
    }
}

/// `slots` filled with zeros, as initialised values.
#[allow(unsafe_code)]
fn zeroed(slots: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    for s in slots.iter_mut() {
        s.write(0.0);
    }
    // SAFETY: every slot was just written; `MaybeUninit<f32>` and `f32` have the same layout.
    unsafe { &mut *(std::ptr::from_mut::<[MaybeUninit<f32>]>(slots) as *mut [f32]) }
}

/// The SIMD targets the row kernels are compiled for (the best one the CPU has is picked at run
/// time; others run the portable build). The loops are written for auto-vectorization over
/// contiguous channels: their `#[inline(always)]` helpers are compiled inside each version.
/// (`pulp`'s closure dispatch, which the training kernels use, left these loops in SSE2: the
/// closure was not inlined into its target-feature function.)
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn spatial_row(conv: &FoldedConv, x: &Nhwc, b: usize, oy: usize, dst: &mut [f32], residual: Option<&[f32]>) {
    let row = |ky: usize| {
        let iy = (oy * conv.stride + ky).checked_sub(conv.pad).filter(|&iy| iy < x.h)?;
        Some(&x.data[(b * x.h + iy) * x.w * x.c..(b * x.h + iy + 1) * x.w * x.c])
    };
    if conv.kind == Kind::Depthwise {
        // The input rows inside the image, with their kernel row (no allocation per output row).
        let mut rows: [(usize, &[f32]); MAX_DEPTHWISE_K] = [(0, &[]); MAX_DEPTHWISE_K];
        let mut n = 0;
        for ky in 0..conv.k {
            if let Some(r) = row(ky) {
                rows[n] = (ky, r);
                n += 1;
            }
        }
        conv.depthwise_row(&rows[..n], x.w, dst);
    } else {
        conv.dense_row(&row, x.w, dst);
    }
    conv.finish(dst, residual);
}

/// Bias, activation and residual on a block of a 1 × 1 conv's output (see [`spatial_row`] for the
/// targets).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma", "aarch64+neon"))]
pub(crate) fn finish_block(conv: &FoldedConv, dst: &mut [f32], residual: Option<&[f32]>) {
    conv.finish(dst, residual);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) mod tests {
    use super::*;
    use crate::SquareConvConfig;
    use burn::nn::BatchNormConfig;
    use burn::tensor::{Device, Distribution, Tensor};

    fn nchw(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// A batch norm whose running statistics are those of a random batch (not 0 and 1).
    pub(crate) fn trained_bn(c: usize) -> BatchNorm {
        let ad = Device::flex().autodiff();
        let bn = BatchNormConfig::new(c).with_momentum(1.0).init(&ad);
        let z = Tensor::<4>::random([3, c, 4, 5], Distribution::Uniform(-2.0, 3.0), &ad);
        let _ = bn.forward(z);
        let _ = (bn.running_mean.value_sync(), bn.running_var.value_sync());
        burn::module::Module::valid(&bn)
    }

    #[test]
    fn folded_convs_equal_burns_conv_then_batch_norm_then_activation() {
        let dev = Device::flex();
        // 1 × 1, depthwise 3 × 3 / 1 and / 2 (channels below, above and at multiples of the register
        // block; a 5 × 5 / 2 one), a 3-channel stem 3 × 3 / 2 with bias, an odd 5 × 5 / 1.
        for &(cin, cout, k, s, p, g, bias, act) in &[
            (8, 12, 1, 1, 0, 1, false, Activation::Relu6),
            (6, 6, 3, 1, 1, 6, false, Activation::Relu6),
            (6, 6, 3, 2, 1, 6, false, Activation::Identity),
            (24, 24, 3, 2, 1, 24, false, Activation::Relu6),
            (32, 32, 3, 1, 1, 32, false, Activation::Relu6),
            (20, 20, 5, 2, 2, 20, false, Activation::Relu),
            (3, 16, 3, 2, 1, 1, true, Activation::Relu),
            (4, 5, 5, 1, 2, 1, false, Activation::Identity),
        ] {
            let conv = SquareConvConfig::new([cin, cout], k).with_stride(s).with_padding(p).with_groups(g).with_bias(bias).init(&dev);
            let bn = trained_bn(cout);
            let (n, h, w) = (2, 9, 7);
            let x = Tensor::<4>::random([n, cin, h, w], Distribution::Uniform(-1.0, 1.0), &dev);
            let want = act.apply(bn.forward(conv.forward(x.clone())));
            let [_, _, oh, ow] = want.dims();
            let want = Nhwc::from_nchw(&nchw(want), n, cout, oh, ow).unwrap();
            let f = FoldedConv::new(&conv, Some(&bn), act).unwrap();
            let got = f.forward(&Nhwc::from_nchw(&nchw(x), n, cin, h, w).unwrap(), None).unwrap();
            assert_eq!((got.n, got.h, got.w, got.c), (want.n, want.h, want.w, want.c), "{cin} {cout} {k} {s}");
            let d = got.data.iter().zip(&want.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(d < 1e-4, "conv {cin}→{cout} k{k} s{s} g{g}: differs by {d}");
        }
    }

    #[test]
    fn a_residual_is_added_after_the_activation_and_bad_shapes_are_named_errors() {
        let dev = Device::flex();
        let conv = SquareConvConfig::new([4, 4], 1).init(&dev);
        let f = FoldedConv::new(&conv, None, Activation::Relu6).unwrap();
        let x = Nhwc { n: 1, h: 2, w: 3, c: 4, data: (0..24).map(|v| v as f32 * 0.1 - 1.0).collect() };
        let plain = f.forward(&x, None).unwrap();
        let with = f.forward(&x, Some(&x)).unwrap();
        for ((p, w), r) in plain.data.iter().zip(&with.data).zip(&x.data) {
            assert!((p + r - w).abs() < 1e-6);
        }
        let e = f.forward(&Nhwc { c: 3, data: vec![0.0; 18], ..x.clone() }, None).unwrap_err();
        assert!(e.contains("3 channels"), "{e}");
        let e = f.forward(&x, Some(&Nhwc { h: 1, data: vec![0.0; 12], ..x.clone() })).unwrap_err();
        assert!(e.contains("residual"), "{e}");
        let grouped = SquareConvConfig::new([4, 8], 3).with_groups(2).init(&dev);
        assert!(FoldedConv::new(&grouped, None, Activation::Identity).unwrap_err().contains("groups"));
    }

    #[test]
    fn layout_changes_and_pooling_are_exact() {
        let (n, c, h, w) = (2, 3, 4, 5);
        let x: Vec<f32> = (0..n * c * h * w).map(|v| v as f32).collect();
        let t = Nhwc::from_nchw(&x, n, c, h, w).unwrap();
        assert_eq!(t.data[((h + 2) * w + 3) * c + 1], x[((n - 1) * c + 1) * h * w + 2 * w + 3]);
        let mean = t.mean_over_pixels();
        let plane = (h * w) as f32;
        assert_eq!(mean[c + 2], ((5 * h * w)..(6 * h * w)).map(|v| v as f32).sum::<f32>() / plane);
        assert!(Nhwc::from_nchw(&x[1..], n, c, h, w).is_none());
    }
}

//! MobileNet-v2's inverted residual block for inference, fused across its three convolutions
//! ([`InvertedResidual`]): expansion 1 × 1 → depthwise 3 × 3 → projection 1 × 1 (Sandler et al. 2018,
//! the paper's MobileNet-v2 backbone), computed band by band of output rows so that the expanded
//! rows (6 × the block's channels) and the depthwise output never leave the cache.
//!
//! Unfused, every block writes its expanded map and its depthwise output to memory and reads them
//! back: at the paper's 300 px raster that is ≈ 60 MB per sample, most of the CNN's memory traffic.
//! Here each band keeps a sliding window of expanded input rows (rows shared with the next band stay
//! in the window, so no row is expanded twice within a task), runs the depthwise conv row by row
//! into a band buffer, and projects the band with one GEMM straight into the output, bias,
//! activation and residual fused into each step. Results equal the three [`FoldedConv`]s run one
//! after the other to rounding (the same sums in the same order per value; a test checks it).

use std::cell::RefCell;
use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::matmul::{Mat, Product, gemm_into, gemm_uninit};
use crate::nhwc::{FoldedConv, Kind, MAX_DEPTHWISE_K, Nhwc, finish_block};

/// Floats one band's window of expanded rows may take: 64 Ki floats (256 KiB), half of a 512 KiB
/// L2 cache, the rest for the band's depthwise output and the weights.
const BAND_FLOATS: usize = 1 << 16;

std::thread_local! {
    /// A task's window of expanded rows and its band of depthwise output, reused per thread.
    static SCRATCH: RefCell<(Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// An inverted residual block with its batch norms folded ([`FoldedConv`]s), run fused: see the
/// module docs. Built from the block's optional 1 × 1 expansion (MobileNet-v2's first block has
/// none), its depthwise conv and its 1 × 1 linear projection, and whether the block adds its input
/// (stride 1 and as many output as input channels).
#[derive(Debug, Clone)]
pub struct InvertedResidual {
    expand: Option<FoldedConv>,
    dw: FoldedConv,
    project: FoldedConv,
    residual: bool,
}

impl InvertedResidual {
    /// The block from its convolutions; an error names the part that does not fit (an expansion or
    /// projection that is not 1 × 1, a spatial conv that is not depthwise, channel counts that do
    /// not chain, a residual over a strided or channel-changing block).
    pub fn new(expand: Option<FoldedConv>, dw: FoldedConv, project: FoldedConv, residual: bool) -> Result<Self, String> {
        if let Some(e) = &expand {
            if e.kind != Kind::Pointwise {
                return Err("the expansion is not a 1 × 1 conv".into());
            }
            if e.cout != dw.cin {
                return Err(format!("the expansion gives {} channels, the depthwise conv takes {}", e.cout, dw.cin));
            }
        }
        if dw.kind != Kind::Depthwise {
            return Err("the spatial conv is not depthwise".into());
        }
        if project.kind != Kind::Pointwise {
            return Err("the projection is not a 1 × 1 conv".into());
        }
        if project.cin != dw.cout {
            return Err(format!("the depthwise conv gives {} channels, the projection takes {}", dw.cout, project.cin));
        }
        let cin = expand.as_ref().map_or(dw.cin, |e| e.cin);
        if residual && (dw.stride != 1 || project.cout != cin || dw.k != 2 * dw.pad + 1) {
            return Err(format!(
                "a residual needs the output's shape: stride {}, kernel {} with padding {}, {cin} → {} channels",
                dw.stride, dw.k, dw.pad, project.cout
            ));
        }
        Ok(Self { expand, dw, project, residual })
    }

    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.expand.as_ref().map_or(self.dw.cin, |e| e.cin)
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.project.cout
    }

    /// The output's height and width for an `h × w` input.
    pub fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        self.dw.out_size(h, w)
    }

    /// The block on `x` into `out`, reusing its buffer. Work is split over samples, and over bands
    /// of rows within a sample when the batch is smaller than twice the thread count. An input with
    /// other channels than the block's, or smaller than its kernel, is an error.
    pub fn forward_into(&self, x: &Nhwc, out: &mut Nhwc) -> Result<(), String> {
        if x.c != self.in_channels() {
            return Err(format!("input has {} channels, the block takes {}", x.c, self.in_channels()));
        }
        let (k, p) = (self.dw.k, self.dw.pad);
        if x.h + 2 * p < k || x.w + 2 * p < k {
            return Err(format!("input {}×{} is smaller than the {k}×{k} kernel", x.h, x.w));
        }
        let (oh, ow) = self.out_size(x.h, x.w);
        let cout = self.project.cout;
        let len = x.n * oh * ow * cout;
        out.data.clear();
        out.data.reserve(len);
        let slots = &mut out.data.spare_capacity_mut()[..len];
        if len > 0 {
            let spans = (2 * rayon::current_num_threads()).div_ceil(x.n).clamp(1, oh);
            slots.par_chunks_mut(oh * ow * cout).enumerate().for_each(|(b, sample)| {
                if spans == 1 {
                    self.span(x, b, 0, oh, sample);
                    return;
                }
                let mut parts = Vec::with_capacity(spans);
                let (mut rest, mut y0) = (sample, 0);
                for i in 1..=spans {
                    let y1 = i * oh / spans;
                    let (head, tail) = std::mem::take(&mut rest).split_at_mut((y1 - y0) * ow * cout);
                    parts.push((y0, y1, head));
                    (rest, y0) = (tail, y1);
                }
                parts.into_par_iter().for_each(|(y0, y1, dst)| self.span(x, b, y0, y1, dst));
            });
        }
        // SAFETY: `span` initialises every slot of its part (`gemm_uninit` writes each band of the
        // output in full), and the parts partition `slots`; a panic in any part propagates before
        // this line, leaving `out.data` empty.
        #[allow(unsafe_code)]
        unsafe {
            out.data.set_len(len)
        };
        (out.n, out.h, out.w, out.c) = (x.n, oh, ow, cout);
        Ok(())
    }

    /// Output rows `y0..y1` of sample `b` into `dst` (exactly their values), band by band, inside
    /// one thread (no rayon call, so the thread's scratch is never borrowed twice).
    fn span(&self, x: &Nhwc, b: usize, y0: usize, y1: usize, dst: &mut [MaybeUninit<f32>]) {
        let (dw, pj) = (&self.dw, &self.project);
        let (ce, cout) = (dw.cout, pj.cout);
        let (s, k, p) = (dw.stride, dw.k, dw.pad);
        let ow = dw.out_size(x.h, x.w).1;
        let (in_row, e_row) = (x.w * x.c, x.w * ce);
        let sample = &x.data[b * x.h * in_row..(b + 1) * x.h * in_row];
        // Output rows per band: its input window, (rows − 1)·s + k rows, within BAND_FLOATS.
        let band = ((BAND_FLOATS / e_row.max(1)).saturating_sub(k) / s + 1).min(y1 - y0).max(1);
        SCRATCH.with_borrow_mut(|(win, dwb)| {
            // The window holds the expanded input rows lo..lo + held.
            let (mut lo, mut held) = (0, 0);
            let (mut oy, mut off) = (y0, 0);
            while oy < y1 {
                let r = band.min(y1 - oy);
                let need_lo = (oy * s).saturating_sub(p);
                let need_hi = ((oy + r - 1) * s + k).saturating_sub(p).min(x.h);
                // Where the depthwise conv reads input row iy: `src[(iy − base)·row ..]`.
                let (src, base, row_len): (&[f32], usize, usize) = match &self.expand {
                    Some(e) => {
                        let kept = if need_lo < lo + held { (lo + held).min(need_hi) - need_lo } else { 0 };
                        if kept > 0 && need_lo > lo {
                            win.copy_within((need_lo - lo) * e_row..(need_lo - lo + kept) * e_row, 0);
                        }
                        if win.len() < (need_hi - need_lo) * e_row {
                            win.resize((need_hi - need_lo) * e_row, 0.0);
                        }
                        let first = need_lo + kept;
                        if first < need_hi {
                            let fresh = &mut win[(first - need_lo) * e_row..(need_hi - need_lo) * e_row];
                            let lhs = Mat { data: &sample[first * in_row..need_hi * in_row], rs: x.c, cs: 1 };
                            let rhs = Mat { data: &e.weight, rs: ce, cs: 1 };
                            gemm_into(fresh, Product { lhs, rhs, rows: (need_hi - first) * x.w, inner: x.c, cols: ce }, false);
                            finish_block(e, fresh, None);
                        }
                        (lo, held) = (need_lo, need_hi - need_lo);
                        (&win[..], need_lo, e_row)
                    }
                    None => (sample, 0, in_row),
                };
                let band_len = r * ow * ce;
                if dwb.len() < band_len {
                    dwb.resize(band_len, 0.0);
                }
                for (j, dst_row) in dwb[..band_len].chunks_exact_mut(ow * ce).enumerate() {
                    let y = oy + j;
                    let mut rows: [(usize, &[f32]); MAX_DEPTHWISE_K] = [(0, &[]); MAX_DEPTHWISE_K];
                    let mut n = 0;
                    for ky in 0..k {
                        if let Some(iy) = (y * s + ky).checked_sub(p).filter(|&iy| iy < x.h) {
                            rows[n] = (ky, &src[(iy - base) * row_len..(iy - base + 1) * row_len]);
                            n += 1;
                        }
                    }
                    depthwise_rows(dw, &rows[..n], x.w, dst_row);
                }
                let out_len = r * ow * cout;
                let lhs = Mat { data: &dwb[..band_len], rs: ce, cs: 1 };
                let rhs = Mat { data: &pj.weight, rs: cout, cs: 1 };
                let o = gemm_uninit(&mut dst[off..off + out_len], Product { lhs, rhs, rows: r * ow, inner: ce, cols: cout });
                // A residual block keeps the shape: input row y is output row y, `cout` = `x.c`.
                finish_block(pj, o, self.residual.then(|| &sample[oy * in_row..(oy + r) * in_row]));
                (oy, off) = (oy + r, off + out_len);
            }
        });
    }
}

/// One depthwise output row with its bias and activation (the SIMD targets of the `nhwc` row kernels).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn depthwise_rows(conv: &FoldedConv, rows: &[(usize, &[f32])], w: usize, dst: &mut [f32]) {
    conv.depthwise_row(rows, w, dst);
    conv.finish(dst, None);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::nhwc::tests::trained_bn;
    use crate::{Activation, SquareConvConfig};
    use burn::tensor::Device;

    fn folded(cin: usize, cout: usize, k: usize, stride: usize, groups: usize, act: Activation, device: &Device) -> FoldedConv {
        let conv = SquareConvConfig::new([cin, cout], k).with_stride(stride).with_padding(k / 2).with_groups(groups).init(device);
        FoldedConv::new(&conv, Some(&trained_bn(cout)), act).unwrap()
    }

    fn input(n: usize, h: usize, w: usize, c: usize) -> Nhwc {
        let data = (0..n * h * w * c).map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5).collect();
        Nhwc { n, h, w, c, data }
    }

    /// The three convs one after the other, as `FoldedConv::forward` runs them.
    fn unfused(e: Option<&FoldedConv>, dw: &FoldedConv, pj: &FoldedConv, residual: bool, x: &Nhwc) -> Nhwc {
        let ex = e.map(|e| e.forward(x, None).unwrap());
        let d = dw.forward(ex.as_ref().unwrap_or(x), None).unwrap();
        pj.forward(&d, residual.then_some(x)).unwrap()
    }

    #[test]
    fn the_fused_block_equals_its_three_convs_one_after_the_other() {
        let device = Device::flex();
        // (input channels, expansion, output channels, stride, residual, h, w): MobileNet-v2's
        // first block (no expansion), strided and residual blocks, channels off the 16-lane
        // blocks, odd sizes, and a map wide enough to need several bands per sample.
        let cases = [
            (16, None, 8, 1, false, 9, 7),
            (8, Some(48), 12, 2, false, 11, 13),
            (12, Some(72), 12, 1, true, 10, 9),
            (24, Some(144), 24, 1, true, 40, 37),
            (24, Some(144), 32, 2, false, 41, 40),
        ];
        for (cin, exp, cout, stride, residual, h, w) in cases {
            let ce = exp.unwrap_or(cin);
            let e = exp.map(|ce| folded(cin, ce, 1, 1, 1, Activation::Relu6, &device));
            let dw = folded(ce, ce, 3, stride, ce, Activation::Relu6, &device);
            let pj = folded(ce, cout, 1, 1, 1, Activation::Identity, &device);
            let block = InvertedResidual::new(e.clone(), dw.clone(), pj.clone(), residual).unwrap();
            for n in [1, 5] {
                let x = input(n, h, w, cin);
                let want = unfused(e.as_ref(), &dw, &pj, residual, &x);
                let mut got = Nhwc { n: 0, h: 0, w: 0, c: 0, data: vec![1.0; 3] };
                block.forward_into(&x, &mut got).unwrap();
                assert_eq!((got.n, got.h, got.w, got.c), (want.n, want.h, want.w, want.c), "case {cin}/{exp:?}/{cout} s{stride} n{n}");
                let worst = got.data.iter().zip(&want.data).map(|(a, b)| (a - b).abs() / (1.0 + b.abs())).fold(0.0f32, f32::max);
                assert!(worst < 1e-5, "case {cin}/{exp:?}/{cout} s{stride} {h}×{w} n{n}: worst relative difference {worst}");
            }
        }
    }

    #[test]
    fn blocks_that_do_not_chain_are_named_errors() {
        let device = Device::flex();
        let e = folded(8, 48, 1, 1, 1, Activation::Relu6, &device);
        let dw = folded(48, 48, 3, 1, 48, Activation::Relu6, &device);
        let pj = folded(48, 8, 1, 1, 1, Activation::Identity, &device);
        let strided = folded(48, 48, 3, 2, 48, Activation::Relu6, &device);
        let wrong = folded(40, 40, 3, 1, 40, Activation::Relu6, &device);
        let e_of = |r: Result<InvertedResidual, String>| r.expect_err("refused");
        assert!(
            e_of(InvertedResidual::new(Some(e.clone()), wrong, pj.clone(), false)).contains("48 channels, the depthwise conv takes 40")
        );
        assert!(e_of(InvertedResidual::new(Some(e.clone()), pj.clone(), pj.clone(), false)).contains("not depthwise"));
        assert!(e_of(InvertedResidual::new(Some(e.clone()), strided, pj.clone(), true)).contains("a residual needs"));
        let block = InvertedResidual::new(Some(e), dw, pj, true).unwrap();
        let mut out = input(1, 1, 1, 1);
        assert!(block.forward_into(&input(1, 5, 5, 6), &mut out).unwrap_err().contains("6 channels, the block takes 8"));
    }
}

//! Fully connected layers (§3.3's FC 4,096 head and output layer, the LSTM decoder's layers) as
//! GEMMs on burn's CPU backend, forward and backward.
//!
//! burn 0.22's matmul allocates each product's output as a zero-filled byte vector and then copies
//! it into an aligned allocation, serially on the thread that records the graph: for the head's
//! weight gradient (1,283 × 4,096 values at MobileNet-v2's width) that is a 21 MB fill and a 21 MB
//! copy per step while the other cores wait, ≈ 3 % of a 64 px training step. Here `x · W` and the
//! input gradient `dy · Wᵀ` are one `gemm` each on rayon's pool, and the weight gradient `xᵀ · dy`
//! is computed in blocks of its rows in parallel, all written into new, unfilled outputs
//! ([`crate::matmul`]). Each output value is one product's sum in a fixed order, so results do not
//! depend on scheduling.
//!
//! It is a burn backend extension for `Flex` and `Autodiff<Flex>`; on other devices (wgpu, CUDA)
//! [`linear`] is burn's `Linear::forward`.

use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Flex, backend_extension};
use burn::nn::Linear;
use burn::tensor::{DType, Tensor};

use crate::flex_ext::{f32_shapes, f32_slice, f32_tensor, is_flex};
use crate::graph::{Grads, KernelOp, flex_and_autodiff, wanted};
use crate::matmul::{Mat, Parallelism, Product, gemm_out};

/// The matrix product of a fully connected layer as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait DenseBackend: Backend {
    /// `x` `[N, in]` · `weight` `[in, out]` → `[N, out]`.
    fn dense_matmul(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// Products of at least this many multiply-adds use gemm's own threads (rayon's pool).
const PARALLEL_MACS: usize = 1 << 20;

/// Rows of the weight gradient per rayon task.
const DW_ROWS: usize = 32;

/// Sizes of one product: `n` rows of `din` inputs, `dout` outputs.
#[derive(Debug, Clone, Copy)]
struct Dims {
    n: usize,
    din: usize,
    dout: usize,
}

impl Dims {
    /// The sizes, when both tensors are 2-D f32 and agree.
    fn of(x: &FlexTensor, w: &FlexTensor) -> Option<Self> {
        let (xs, ws) = f32_shapes(x, w, 2)?;
        if xs[1] != ws[0] {
            return None;
        }
        let d = Self { n: xs[0], din: xs[1], dout: ws[1] };
        (d.n * d.din * d.dout > 0).then_some(d)
    }

    fn par(&self) -> Parallelism {
        if self.n * self.din * self.dout >= PARALLEL_MACS { Parallelism::Rayon(0) } else { Parallelism::None }
    }

    /// `y = x · W`.
    fn forward(&self, x: &[f32], w: &[f32]) -> Vec<f32> {
        let p = Product {
            lhs: Mat { data: x, rs: self.din, cs: 1 },
            rhs: Mat { data: w, rs: self.dout, cs: 1 },
            rows: self.n,
            inner: self.din,
            cols: self.dout,
        };
        gemm_out(self.n * self.dout, self.n * self.dout, 1, self.par(), |_| p)
    }

    /// `dx = dy · Wᵀ`.
    fn grad_x(&self, g: &[f32], w: &[f32]) -> Vec<f32> {
        let p = Product {
            lhs: Mat { data: g, rs: self.dout, cs: 1 },
            // Wᵀ: element (k, j) = W[j, k].
            rhs: Mat { data: w, rs: 1, cs: self.dout },
            rows: self.n,
            inner: self.dout,
            cols: self.din,
        };
        gemm_out(self.n * self.din, self.n * self.din, 1, self.par(), |_| p)
    }

    /// `dW = xᵀ · dy`, in blocks of [`DW_ROWS`] rows.
    fn grad_w(&self, x: &[f32], g: &[f32]) -> Vec<f32> {
        let chunk = DW_ROWS * self.dout;
        let par = self.par();
        let min_len = if matches!(par, Parallelism::None) { usize::MAX } else { 1 };
        gemm_out(self.din * self.dout, chunk, min_len, Parallelism::None, |k| {
            let r0 = k * DW_ROWS;
            Product {
                // Rows r0.. of xᵀ: element (i, s) = x[s, r0 + i].
                lhs: Mat { data: &x[r0..], rs: 1, cs: self.din },
                rhs: Mat { data: g, rs: self.dout, cs: 1 },
                rows: DW_ROWS.min(self.din - r0),
                inner: self.n,
                cols: self.dout,
            }
        })
    }
}

/// The dense product as a [`KernelOp`].
#[derive(Debug)]
struct Dense;

impl KernelOp for Dense {
    type Params = ();

    fn forward(x: FlexTensor, weight: FlexTensor, (): ()) -> FlexTensor {
        let (x, weight) = (x.to_contiguous(), weight.to_contiguous());
        match Dims::of(&x, &weight) {
            Some(d) => f32_tensor(d.forward(f32_slice(&x), f32_slice(&weight)), [d.n, d.dout]),
            None => Flex::float_matmul(x, weight),
        }
    }

    fn backward(x: &FlexTensor, w: &FlexTensor, grad: &FlexTensor, (): (), want: [bool; 2]) -> Grads {
        match Dims::of(x, w).filter(|_| grad.dtype() == DType::F32) {
            Some(d) => {
                let (xs, ws, gs) = (f32_slice(x), f32_slice(w), f32_slice(grad));
                wanted(want, || f32_tensor(d.grad_x(gs, ws), [d.n, d.din]), || f32_tensor(d.grad_w(xs, gs), [d.din, d.dout]))
            }
            None => wanted(
                want,
                || Flex::float_matmul(grad.clone(), Flex::float_swap_dims(w.clone(), 0, 1)),
                || Flex::float_matmul(Flex::float_swap_dims(x.clone(), 0, 1), grad.clone()),
            ),
        }
    }
}

flex_and_autodiff!(DenseBackend::dense_matmul => Dense);

/// Applies `layer` (`x · W + b`) to `x` `[..., in]`: the extension on the CPU backend (leading
/// dimensions flattened into rows, the bias added after), `layer.forward` on other devices.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    if !is_flex(x.device().as_dispatch()) {
        return layer.forward(x);
    }
    let dims = x.dims();
    let [din, dout] = layer.weight.dims();
    if dims[D - 1] != din {
        // burn's layer reports the shape mismatch.
        return layer.forward(x);
    }
    let rows = dims[..D - 1].iter().product::<usize>();
    let y = Tensor::<2>::from_dispatch(<burn::backend::Dispatch as DenseBackend>::dense_matmul(
        x.reshape([rows, din]).into_dispatch(),
        layer.weight.val().into_dispatch(),
    ));
    let y = match &layer.bias {
        Some(b) => y + b.val().reshape([1, dout]),
        None => y,
    };
    let mut out = dims;
    out[D - 1] = dout;
    y.reshape(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::flex_ext::testing::{bias_diff, grad_diff, max_abs, same_as_burn};
    use burn::nn::LinearConfig;
    use burn::tensor::{Device, Distribution};

    #[test]
    fn forward_and_gradients_equal_burns_linear() {
        let dev = Device::flex().autodiff();
        // One row and several, with and without bias, a weight gradient of several row blocks
        // (din > 32), and one large enough for gemm's threads.
        for &(n, din, dout, bias) in &[(1, 3, 5, true), (7, 70, 9, false), (4, 33, 2, true), (64, 200, 128, true)] {
            let layer = LinearConfig::new(din, dout).with_bias(bias).init(&dev);
            let x = Tensor::<2>::random([n, din], Distribution::Uniform(-1.0, 1.0), &dev).require_grad();
            let what = format!("{n} {din} {dout} bias {bias}");
            let g = same_as_burn(&what, &x, linear(&layer, x.clone()), layer.forward(x.clone()), 1e-4);
            let (dw, db) = (grad_diff(&layer.weight, &g), bias_diff(layer.bias.as_ref(), &g));
            assert!(dw < 1e-4 && db < 1e-4, "{what}: parameter gradients differ (w {dw}, b {db})");
        }
    }

    #[test]
    fn three_dimensional_inputs_apply_the_layer_to_the_last_axis() {
        let dev = Device::flex();
        let layer = LinearConfig::new(6, 4).init(&dev);
        let x = Tensor::<3>::random([2, 5, 6], Distribution::Uniform(-1.0, 1.0), &dev);
        let (a, b) = (linear(&layer, x.clone()), layer.forward(x));
        assert_eq!(a.dims(), [2, 5, 4]);
        assert!(max_abs(a - b) < 1e-5);
    }
}

//! Fully connected layers on host slices, for inference: `y = x · W + b` as one `gemm` per call on
//! the calling thread, with the weights copied out of burn's [`Linear`] once; and the pointwise half of
//! an LSTM step ([`lstm_cell`]) in SIMD lanes.
//!
//! A trained network's head and decoder (§3.3's FC layer, the LSTM decoder's 30 steps of small
//! products, Fig. 3) run on a few dozen rows per tracker frame. Through burn's ops each of those
//! products, gate activations and slices is a separate op with its own dispatch, allocation and
//! rayon wake-up (≈ 10 % of a 50-actor quick-preset frame for the decoder's ops alone); on host
//! slices the same arithmetic runs in one pass per row block, and a caller splits the rows over
//! threads once per frame instead of once per op.

use burn::nn::Linear;

use crate::matmul::{Mat, Product, gemm_into};
use crate::nhwc::host;

/// A fully connected layer's weights on the host: `W` `[inputs, outputs]` row-major (burn's
/// `Linear` layout) and the bias (zeros when the layer has none).
#[derive(Debug, Clone, PartialEq)]
pub struct HostDense {
    inputs: usize,
    outputs: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl HostDense {
    /// Copies `layer`'s weight and bias to the host.
    pub fn new(layer: &Linear) -> Result<Self, String> {
        let [inputs, outputs] = layer.weight.dims();
        let weight = host(layer.weight.val(), "FC weight")?;
        let bias = match &layer.bias {
            Some(b) => host(b.val(), "FC bias")?,
            None => vec![0.0; outputs],
        };
        Self::from_parts(inputs, outputs, weight, bias)
    }

    /// A layer from its parts: `weight` `[inputs, outputs]` row-major, `bias` `[outputs]`. Sizes that
    /// disagree, or an empty layer, are an error.
    pub fn from_parts(inputs: usize, outputs: usize, weight: Vec<f32>, bias: Vec<f32>) -> Result<Self, String> {
        if inputs == 0 || outputs == 0 {
            return Err(format!("an FC layer of {inputs} inputs and {outputs} outputs is empty"));
        }
        if weight.len() != inputs * outputs {
            return Err(format!("{} weight values for {inputs} inputs × {outputs} outputs", weight.len()));
        }
        if bias.len() != outputs {
            return Err(format!("{} bias values for {outputs} outputs", bias.len()));
        }
        Ok(Self { inputs, outputs, weight, bias })
    }

    /// The layer `x ↦ self(x) + other(x)` (weights and biases summed): e.g. an LSTM's input and
    /// recurrent gate layers when its input is its own last hidden state. Layers of other sizes are
    /// an error.
    pub fn plus(&self, other: &HostDense) -> Result<Self, String> {
        if (self.inputs, self.outputs) != (other.inputs, other.outputs) {
            return Err(format!("summing an FC layer {}→{} with one {}→{}", self.inputs, self.outputs, other.inputs, other.outputs));
        }
        let add = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x + y).collect();
        Ok(Self {
            inputs: self.inputs,
            outputs: self.outputs,
            weight: add(&self.weight, &other.weight),
            bias: add(&self.bias, &other.bias),
        })
    }

    /// Inputs per row.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Outputs per row.
    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// `out = x · W + b` for the `rows` rows of `x` (row-major `rows × inputs`), on this thread;
    /// `out` must be `rows × outputs` long. Slices of other lengths are an error.
    pub fn forward_into(&self, x: &[f32], rows: usize, out: &mut [f32]) -> Result<(), String> {
        if x.len() != rows * self.inputs {
            return Err(format!("{} input values for {rows} rows of {}", x.len(), self.inputs));
        }
        if out.len() != rows * self.outputs {
            return Err(format!("an output of {} values for {rows} rows of {}", out.len(), self.outputs));
        }
        if rows == 0 {
            return Ok(());
        }
        for row in out.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.bias);
        }
        let p = Product {
            lhs: Mat { data: x, rs: self.inputs, cs: 1 },
            rhs: Mat { data: &self.weight, rs: self.outputs, cs: 1 },
            rows,
            inner: self.inputs,
            cols: self.outputs,
        };
        gemm_into(out, p, true);
        Ok(())
    }
}

/// The pointwise half of an LSTM step (PyTorch's gate order i, f, g, o), in place over `rows` rows:
/// c ← σ(f)·c + σ(i)·tanh(g), h ← σ(o)·tanh(c), from the gate pre-activations `gates`
/// `[rows, 4·hidden]` (the step's two products summed, bias included); `c` and `h` are `[rows,
/// hidden]`. σ and tanh come from one branch-free e^x (absolute error below 10⁻⁶ against libm's, tested)
/// so the loop runs in SIMD lanes: libm's scalar `tanhf` and `expf` were ≈ 17 % of a 50-actor
/// quick-preset frame's CPU time. Slices of disagreeing lengths are an error.
pub fn lstm_cell(gates: &[f32], hidden: usize, c: &mut [f32], h: &mut [f32]) -> Result<(), String> {
    if hidden == 0 || !c.len().is_multiple_of(hidden) || h.len() != c.len() || gates.len() != 4 * c.len() {
        return Err(format!(
            "LSTM cell of hidden size {hidden}: {} gate, {} cell and {} hidden values do not make whole rows",
            gates.len(),
            c.len(),
            h.len()
        ));
    }
    lstm_rows(gates, hidden, c, h);
    Ok(())
}

#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma", "aarch64+neon"))]
fn lstm_rows(gates: &[f32], hidden: usize, c: &mut [f32], h: &mut [f32]) {
    for ((g, c), h) in gates.chunks_exact(4 * hidden).zip(c.chunks_exact_mut(hidden)).zip(h.chunks_exact_mut(hidden)) {
        let (i, rest) = g.split_at(hidden);
        let (f, rest) = rest.split_at(hidden);
        let (gg, o) = rest.split_at(hidden);
        for (((((c, h), &i), &f), &gg), &o) in c.iter_mut().zip(h.iter_mut()).zip(i).zip(f).zip(gg).zip(o) {
            *c = sigmoid(f) * *c + sigmoid(i) * tanh(gg);
            *h = sigmoid(o) * tanh(*c);
        }
    }
}

/// e^x, branch-free: x = n·ln 2 + r with n rounded to nearest by the 1.5·2²³ shift, e^r by the
/// degree-7 polynomial of Cephes' `expf` (relative error ≈ 2·10⁻⁷), times 2ⁿ built in the exponent
/// bits; x clamped to [−87, 88] (e^x stays a normal f32).
#[inline(always)]
fn exp(x: f32) -> f32 {
    const SHIFT: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + SHIFT) - SHIFT;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(((n as i32 + 127) << 23) as u32)
}

/// The logistic function 1 / (1 + e^−x).
#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh x = 1 − 2 / (e^2x + 1).
#[inline(always)]
fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::{Device, Distribution, Tensor};

    #[test]
    fn forward_equals_burns_linear_with_and_without_bias() {
        let device = Device::flex();
        for bias in [true, false] {
            let layer = LinearConfig::new(7, 5).with_bias(bias).init(&device);
            let x = Tensor::<2>::random([4, 7], Distribution::Uniform(-1.0, 1.0), &device);
            let want = layer.forward(x.clone()).into_data().try_to_vec::<f32>().unwrap();
            let host = HostDense::new(&layer).unwrap();
            let mut out = vec![f32::NAN; 4 * 5];
            host.forward_into(&x.into_data().try_to_vec::<f32>().unwrap(), 4, &mut out).unwrap();
            for (g, w) in out.iter().zip(&want) {
                assert!((g - w).abs() < 1e-5, "{g} vs {w}");
            }
        }
    }

    #[test]
    fn plus_is_the_sum_of_both_layers_outputs() {
        let a = HostDense::from_parts(2, 2, vec![1.0, 2.0, 3.0, 4.0], vec![0.5, -0.5]).unwrap();
        let b = HostDense::from_parts(2, 2, vec![-1.0, 0.0, 1.0, 1.0], vec![1.0, 1.0]).unwrap();
        let x = [1.0, 2.0];
        let (mut ya, mut yb, mut ys) = ([0.0; 2], [0.0; 2], [0.0; 2]);
        a.forward_into(&x, 1, &mut ya).unwrap();
        b.forward_into(&x, 1, &mut yb).unwrap();
        a.plus(&b).unwrap().forward_into(&x, 1, &mut ys).unwrap();
        assert_eq!(ya, [7.5, 9.5]);
        assert_eq!(ys, [ya[0] + yb[0], ya[1] + yb[1]]);
        assert!(a.plus(&HostDense::from_parts(2, 1, vec![1.0, 1.0], vec![0.0]).unwrap()).unwrap_err().contains("2→1"));
    }

    #[test]
    fn wrong_sizes_are_errors_naming_them() {
        assert!(HostDense::from_parts(2, 2, vec![1.0; 3], vec![0.0; 2]).unwrap_err().contains("3 weight values"));
        assert!(HostDense::from_parts(2, 2, vec![1.0; 4], vec![0.0; 1]).unwrap_err().contains("1 bias values"));
        assert!(HostDense::from_parts(0, 2, vec![], vec![0.0; 2]).unwrap_err().contains("empty"));
        let l = HostDense::from_parts(2, 3, vec![1.0; 6], vec![0.0; 3]).unwrap();
        assert!(l.forward_into(&[1.0; 5], 2, &mut [0.0; 6]).unwrap_err().contains("5 input values"));
        assert!(l.forward_into(&[1.0; 4], 2, &mut [0.0; 5]).unwrap_err().contains("output of 5"));
        l.forward_into(&[], 0, &mut []).unwrap();
    }

    #[test]
    fn exp_sigmoid_and_tanh_follow_libm() {
        let mut worst = (0.0f64, 0.0f64, 0.0f64);
        for k in -20_000..=20_000 {
            let x = k as f32 * 0.004;
            let e = exp(x) as f64;
            let want = (x as f64).exp();
            worst.0 = worst.0.max(((e - want) / want).abs());
            worst.1 = worst.1.max((sigmoid(x) as f64 - 1.0 / (1.0 + (-(x as f64)).exp())).abs());
            worst.2 = worst.2.max((tanh(x) as f64 - (x as f64).tanh()).abs());
        }
        assert!(worst.0 < 1e-6 && worst.1 < 1e-6 && worst.2 < 1e-6, "relative exp, absolute σ and tanh errors {worst:?}");
        // Far tails saturate instead of overflowing.
        assert_eq!((sigmoid(-200.0), sigmoid(200.0), tanh(-50.0), tanh(50.0)), (sigmoid(-88.0), 1.0, -1.0, 1.0));
        assert!(exp(100.0).is_finite() && exp(-100.0) > 0.0);
    }

    #[test]
    fn lstm_cell_is_the_gate_formula_row_by_row() {
        let (rows, hidden) = (3, 5);
        let gates: Vec<f32> = (0..rows * 4 * hidden).map(|i| ((i * 37 % 23) as f32 - 11.0) / 3.0).collect();
        let c0: Vec<f32> = (0..rows * hidden).map(|i| ((i * 11 % 7) as f32 - 3.0) / 2.0).collect();
        let (mut c, mut h) = (c0.clone(), vec![f32::NAN; rows * hidden]);
        lstm_cell(&gates, hidden, &mut c, &mut h).unwrap();
        let s = |x: f32| 1.0 / (1.0 + (-x as f64).exp());
        for r in 0..rows {
            for j in 0..hidden {
                let g = |k: usize| gates[r * 4 * hidden + k * hidden + j];
                let cw = s(g(1)) * c0[r * hidden + j] as f64 + s(g(0)) * (g(2) as f64).tanh();
                let hw = s(g(3)) * cw.tanh();
                assert!((c[r * hidden + j] as f64 - cw).abs() < 1e-5 && (h[r * hidden + j] as f64 - hw).abs() < 1e-5);
            }
        }
        let e = lstm_cell(&gates[1..], hidden, &mut c, &mut h).unwrap_err();
        assert!(e.contains("59 gate"), "{e}");
        assert!(lstm_cell(&gates, 0, &mut c, &mut h).is_err());
    }
}

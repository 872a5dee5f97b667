//! The LSTM decoder of Fig. 3 (hidden size 128 in the paper), PyTorch's gate order i, f, g, o.

use actorcast_kernels::linear;
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

use super::layers::Dropout;

/// The LSTM decoder of Fig. 3, unrolled by hand: x₁ = FC(features) (size `hidden`), h₀ = c₀ = 0,
/// x_t = h_{t−1} for t > 1, and one shared output FC per step.
#[derive(Module, Debug)]
pub struct LstmDecoder {
    pub(crate) input: Linear,
    pub(crate) gates_x: Linear,
    pub(crate) gates_h: Linear,
    pub(crate) output: Linear,
    /// Outputs are per-step displacements (see [`Decoder::Lstm`](crate::Decoder::Lstm)).
    #[module(skip)]
    pub(crate) increments: bool,
}

/// An [`LstmDecoder`]: the head's feature size in, the LSTM's `hidden` size (128 in the paper), the
/// outputs per step (2 positions + the σ outputs) and whether they are displacements.
#[derive(Config, Debug)]
pub struct LstmDecoderConfig {
    /// The features it reads (the head's size).
    pub head: usize,
    /// The LSTM's hidden and cell size.
    pub hidden: usize,
    /// Outputs per time step.
    pub per_step: usize,
    /// Outputs are per-step displacements, summed into positions.
    #[config(default = false)]
    pub increments: bool,
}

impl LstmDecoderConfig {
    /// The decoder on `device` (its layers' weights drawn in the order input, gates, output).
    pub fn init(&self, device: &Device) -> LstmDecoder {
        let (head, hidden) = (self.head, self.hidden);
        LstmDecoder {
            increments: self.increments,
            input: LinearConfig::new(head, hidden).init(device),
            gates_x: LinearConfig::new(hidden, 4 * hidden).init(device),
            gates_h: LinearConfig::new(hidden, 4 * hidden).with_bias(false).init(device),
            output: LinearConfig::new(hidden, self.per_step).init(device),
        }
    }
}

impl LstmDecoder {
    /// The per-step outputs `[n, horizon, per]`; with `probe`, the columns after x, y (the σ) are
    /// computed from a stop-gradient copy of the states (see [`crate::ModelConfig::sigma_probe`]).
    pub(crate) fn forward(&self, f: Tensor<2>, horizon: usize, drop: Dropout, probe: bool) -> Tensor<3> {
        let [n, _] = f.dims();
        let hidden = self.gates_h.weight.shape().dims::<2>()[0];
        let mut x = drop.apply(linear(&self.input, f), 1);
        let mut h: Tensor<2> = Tensor::zeros([n, hidden], &x.device());
        let mut c: Tensor<2> = Tensor::zeros([n, hidden], &x.device());
        let mut hs = Vec::with_capacity(horizon);
        for _ in 0..horizon {
            let g = linear(&self.gates_x, x) + linear(&self.gates_h, h);
            let gate = |k: usize| g.clone().narrow(1, k * hidden, hidden);
            let (i, fg, gg, o) = (gate(0), gate(1), gate(2), gate(3));
            c = sigmoid(fg) * c + sigmoid(i) * gg.tanh();
            h = sigmoid(o) * c.clone().tanh();
            hs.push(h.clone().reshape([n, 1, hidden]));
            x = h.clone();
        }
        let states = Tensor::cat(hs, 1);
        let out = if probe { probe_columns(&self.output, states) } else { linear(&self.output, states) };
        if !self.increments {
            return out;
        }
        let [_, _, per] = out.dims();
        let xy = out.clone().narrow(2, 0, 2).cumsum(1);
        if per > 2 { Tensor::cat(vec![xy, out.narrow(2, 2, per - 2)], 2) } else { xy }
    }
}

/// `layer(x)` `[.., per]` with its columns after the first two (the σ outputs) computed from
/// `x.detach()`: the same values, but the σ loss reaches only the layer's σ rows.
pub(crate) fn probe_columns<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let full = linear(layer, x.clone());
    let per = full.dims()[D - 1];
    if per <= 2 {
        return full;
    }
    let sigma = linear(layer, x.detach()).narrow(D - 1, 2, per - 2);
    Tensor::cat(vec![full.narrow(D - 1, 0, 2), sigma], D - 1)
}

//! The full network of §3.3 (Fig. 2 / Fig. 3): base CNN → [features ‖ state] → FC → output layer or
//! LSTM decoder.

use actorcast_kernels::linear;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use super::config::{Decoder, ModelConfig, STEP_S};
use super::features::{Features, FeaturesConfig};
use super::layers::Dropout;
use super::lstm::{LstmDecoder, LstmDecoderConfig};

/// How dropout behaves in one forward pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DropoutMode {
    /// No dropout (evaluation).
    Off,
    /// Training: the config's `dropout` p on the outputs of the head's hidden FC layers, only when the
    /// input lives on an autodiff device; masks drawn from `seed` ([`Dropout`]).
    Train {
        /// Seed of this pass's masks.
        seed: u64,
    },
    /// Monte-Carlo dropout (§4 case studies: "dropping out 50 % of randomly selected nodes in the
    /// fully-connected layers"): probability `p` on every hidden FC output, on any device; masks
    /// drawn from `seed`.
    MonteCarlo {
        /// Probability of dropping a value.
        p: f64,
        /// Seed of this pass's masks.
        seed: u64,
    },
}

/// The network's prediction for a batch, in metres in each sample's actor frame.
#[derive(Debug, Clone)]
pub struct NetOutput {
    /// `[N, H, 2]` positions, metres.
    pub xy: Tensor<3>,
    /// `[N, H]` σ̂, metres (Eq. 5 models only). For a model with along/cross σ, their radial-equivalent
    /// scale √(σ_along² + σ_cross²) (see [`actorcast_scene::AlongCrossSigma::radial`]).
    pub sigma: Option<Tensor<2>>,
    /// `[N, H, 2]` (σ_along, σ_cross), metres, along / across the predicted direction of travel
    /// ([`crate::loss::travel_directions`]); models with [`crate::SigmaKind::AlongCross`] only.
    pub sigma_along_cross: Option<Tensor<3>>,
}

/// The decoder after the FC layer.
// One value per network: the stack size of the variants does not matter (and burn derives
// `Module` for plain variants, not boxed ones).
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum DecoderNet {
    /// One output layer of size 2H or 3H.
    Fc(Linear),
    /// The LSTM decoder.
    Lstm(LstmDecoder),
}

/// The trajectory network: [`Features`] + head + decoder.
#[derive(Module, Debug)]
pub struct TrajectoryNet {
    /// Base CNN.
    pub features: Features,
    /// FC layer after the concatenation (paper: 4,096, ReLU).
    pub fc: Linear,
    /// Output layer or LSTM decoder.
    pub decoder: DecoderNet,
    #[module(skip)]
    cfg: ModelConfig,
}

/// Numerically stable softplus: max(s, 0) + log1p(exp(−|s|)) (never overflows, gradient finite).
pub(crate) fn softplus_stable<const D: usize>(s: Tensor<D>) -> Tensor<D> {
    relu(s.clone()) + s.abs().neg().exp().log1p()
}

impl ModelConfig {
    /// A freshly initialised network of this configuration on `device` (call [`ModelConfig::validate`]
    /// first).
    pub fn init(&self, device: &Device) -> TrajectoryNet {
        let cfg = self;
        let features = FeaturesConfig::new(cfg.backbone, cfg.width).init(device);
        let fin = features.out_features() + if cfg.use_state { cfg.state_dim() } else { 0 };
        let fc = LinearConfig::new(fin, cfg.head_size).init(device);
        let per = cfg.per_step();
        let decoder = match cfg.decoder {
            Decoder::Fc => DecoderNet::Fc(LinearConfig::new(cfg.head_size, cfg.horizon * per).init(device)),
            Decoder::Lstm { hidden, increments } => {
                DecoderNet::Lstm(LstmDecoderConfig::new(cfg.head_size, hidden, per).with_increments(increments).init(device))
            }
        };
        TrajectoryNet { features, fc, decoder, cfg: cfg.clone() }
    }
}

impl TrajectoryNet {
    /// The configuration this network was built from.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Forward pass. `image`: `[N, 3, n, n]` in [0, 1]; `state`: `[N, D]` scaled state, D =
    /// [`ModelConfig::state_dim`] (ignored when the config has `use_state = false`).
    pub fn forward(&self, image: Tensor<4>, state: Tensor<2>, mode: DropoutMode) -> NetOutput {
        self.forward_features(self.features.forward(image), state, mode)
    }

    /// [`forward`](Self::forward) from the base CNN's features `[N, F]` (computed elsewhere, e.g. by
    /// the CPU inference path of [`TrainedModel`](crate::TrainedModel)).
    pub fn forward_features(&self, features: Tensor<2>, state: Tensor<2>, mode: DropoutMode) -> NetOutput {
        let drop = match mode {
            DropoutMode::Off => Dropout::OFF,
            DropoutMode::Train { seed } if features.device().is_autodiff() => Dropout::new(self.cfg.dropout, seed),
            DropoutMode::Train { .. } => Dropout::OFF,
            DropoutMode::MonteCarlo { p, seed } => Dropout::new(p, seed),
        };
        let prior = self.kinematic_prior(&state);
        let f = if self.cfg.use_state { Tensor::cat(vec![features, state], 1) } else { features };
        let mut out = self.decode(f, drop);
        if let Some(offset) = prior {
            out.xy = self.add_prior(out.xy, offset);
        }
        out
    }

    /// Positions from the network's residual `xy` and its prior `offset` (both `[N, H, 2]`):
    /// prior + α · residual, α = [`ModelConfig::residual_scale`].
    pub fn add_prior(&self, xy: Tensor<3>, offset: Tensor<3>) -> Tensor<3> {
        let a = self.cfg.residual_scale;
        if a == 1.0 { xy + offset } else { xy.mul_scalar(a) + offset }
    }

    /// The prior `[N, H, 2]` (metres, actor frame) that a network adds to its output: the
    /// constant-velocity rollout ([`ModelConfig::kinematic_prior`]) or the fitted linear model
    /// ([`ModelConfig::linear_prior`]); `None` without either. `state`: `[N, D]` scaled.
    pub fn kinematic_prior(&self, state: &Tensor<2>) -> Option<Tensor<3>> {
        let [n, _] = state.dims();
        let h = self.cfg.horizon;
        let device = state.device();
        if let Some(rows) = &self.cfg.linear_prior {
            let (w, b) = linear_prior_weights(&self.cfg, rows);
            let w = Tensor::<2>::from_data(TensorData::new(w, [self.cfg.state_dim(), 2 * h]), &device);
            let b = Tensor::<2>::from_data(TensorData::new(b, [1, 2 * h]), &device);
            return Some(state.clone().matmul(w).add(b.expand([n, 2 * h])).reshape([n, h, 2]));
        }
        if !self.cfg.kinematic_prior {
            return None;
        }
        let speed = state.clone().narrow(1, 0, 1).mul_scalar(self.cfg.scales.speed); // [N, 1], m/s
        let times: Vec<f32> = (1..=h).map(|k| k as f32 * STEP_S as f32).collect();
        let t = Tensor::<2>::from_data(TensorData::new(times, [1, h]), &device);
        let x = speed.mul(t).reshape([n, h, 1]);
        Some(Tensor::cat(vec![x, Tensor::zeros([n, h, 1], &device)], 2))
    }

    /// The base CNN's features, concatenated with the state when the config uses it: `[N, F (+D)]`.
    pub fn encode(&self, image: Tensor<4>, state: Tensor<2>) -> Tensor<2> {
        let f = self.features.forward(image);
        if self.cfg.use_state { Tensor::cat(vec![f, state], 1) } else { f }
    }

    /// The head on encoded features, with `drop` on the hidden FC outputs ([`Dropout::OFF`] for none).
    pub fn decode(&self, f: Tensor<2>, drop: Dropout) -> NetOutput {
        let [n, _] = f.dims();
        let f = drop.apply(relu(linear(&self.fc, f)), 0);
        let h = self.cfg.horizon;
        let per = self.cfg.per_step();
        let probe = self.cfg.sigma_probe.is_some();
        let out: Tensor<3> = match &self.decoder {
            DecoderNet::Fc(l) if probe && per > 2 => {
                // σ columns from a stop-gradient copy of the features (`ModelConfig::sigma_probe`).
                let full = linear(l, f.clone()).reshape([n, h, per]);
                let sigma = linear(l, f.detach()).reshape([n, h, per]).narrow(2, 2, per - 2);
                Tensor::cat(vec![full.narrow(2, 0, 2), sigma], 2)
            }
            DecoderNet::Fc(l) => linear(l, f).reshape([n, h, per]),
            DecoderNet::Lstm(d) => d.forward(f, h, drop, probe),
        };
        let scale = self.cfg.scales.position_m;
        let xy = out.clone().narrow(2, 0, 2).mul_scalar(scale);
        let device = xy.device();
        // σ = σ_min + scale_h · softplus(raw), scale_h = the per-step prior or the position scale.
        let gain = self.cfg.sigma_probe;
        let sigma_of = |raw: Tensor<2>, prior: Option<&Vec<f64>>| {
            let raw = softplus_stable(match gain {
                Some(g) => raw.mul_scalar(g),
                None => raw,
            });
            let scaled = match prior {
                Some(prior) => {
                    let p: Vec<f32> = prior.iter().map(|&v| v as f32).collect();
                    raw.mul(Tensor::<2>::from_data(TensorData::new(p, [1, h]), &device))
                }
                None => raw.mul_scalar(scale),
            };
            scaled.add_scalar(self.cfg.sigma_min)
        };
        let column = |k: usize| out.clone().narrow(2, k, 1).reshape([n, h]);
        match per {
            3 => NetOutput { xy, sigma: Some(sigma_of(column(2), self.cfg.sigma_prior.as_ref())), sigma_along_cross: None },
            4 => {
                let along = sigma_of(column(2), self.cfg.sigma_prior.as_ref());
                let cross = sigma_of(column(3), self.cfg.sigma_prior_cross.as_ref());
                let radial = (along.clone().powi_scalar(2) + cross.clone().powi_scalar(2)).sqrt();
                let ac = Tensor::cat(vec![along.reshape([n, h, 1]), cross.reshape([n, h, 1])], 2);
                NetOutput { xy, sigma: Some(radial), sigma_along_cross: Some(ac) }
            }
            _ => NetOutput { xy, sigma: None, sigma_along_cross: None },
        }
    }

    /// Replaces the configuration's dropout p (used when fine-tuning with other settings).
    pub(crate) fn set_config(&mut self, cfg: ModelConfig) {
        self.cfg = cfg;
    }
}

/// The linear prior on the *scaled* state input: `W` `[D, 2H]` row-major (input i, output o:
/// `c_o,i · scale_i`, D = [`ModelConfig::state_dim`]) and the bias `[2H]`, so that prior = state · W + b.
pub(crate) fn linear_prior_weights(cfg: &ModelConfig, rows: &[Vec<f64>]) -> (Vec<f32>, Vec<f32>) {
    let scale = cfg.state_scales();
    let w = scale.iter().enumerate().flat_map(|(i, sc)| rows.iter().map(move |r| (r[i + 1] * sc) as f32)).collect();
    let b = rows.iter().map(|r| r[0] as f32).collect();
    (w, b)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::models::{Backbone, LossKind};
    use actorcast_raster::RasterConfig;
    use burn::tensor::Distribution;

    fn cfg(decoder: Decoder, probe: Option<f64>) -> ModelConfig {
        ModelConfig {
            backbone: Backbone::MobilenetV2,
            width: 0.25,
            head_size: 16,
            horizon: 5,
            decoder,
            loss: LossKind::Nll,
            sigma_probe: probe,
            raster: RasterConfig::with_size_same_view(32),
            ..ModelConfig::default()
        }
    }

    fn abs_sum(t: Option<Tensor<2>>) -> Option<f32> {
        t.map(|t| t.abs().sum().into_data().try_to_vec::<f32>().unwrap()[0])
    }

    /// ∂(Σσ̂)/∂ of the head FC layer's weights and of the output layer's.
    fn sigma_grads(net: &TrajectoryNet, device: &Device) -> (Option<f32>, Option<f32>) {
        let img = Tensor::<4>::random([3, 3, 32, 32], Distribution::Uniform(0.0, 1.0), device);
        let st = Tensor::<2>::random([3, 3], Distribution::Uniform(-1.0, 1.0), device);
        let g = net.forward(img, st, DropoutMode::Off).sigma.unwrap().sum().backward();
        let out = match &net.decoder {
            DecoderNet::Fc(l) => l.weight.grad(&g),
            DecoderNet::Lstm(d) => d.output.weight.grad(&g),
        };
        (abs_sum(net.fc.weight.grad(&g)), abs_sum(out))
    }

    #[test]
    fn a_sigma_probe_trains_only_the_output_rows_and_keeps_the_values() {
        let device = Device::flex().autodiff();
        for decoder in [Decoder::Fc, Decoder::Lstm { hidden: 8, increments: true }] {
            device.seed(3);
            let shared = cfg(decoder, None).init(&device);
            let (fc, out) = sigma_grads(&shared, &device);
            assert!(fc.is_some_and(|g| g > 0.0) && out.is_some_and(|g| g > 0.0), "{decoder:?}: the shared head trains all");
            // The same weights as a probe with gain 1: the same values, and σ̂'s gradient stops at the output layer.
            let mut probe = shared.clone();
            probe.set_config(cfg(decoder, Some(1.0)));
            let (fc, out) = sigma_grads(&probe, &device);
            assert!(fc.is_none_or(|g| g == 0.0), "{decoder:?}: the probe's σ̂ reaches the head FC layer ({fc:?})");
            assert!(out.is_some_and(|g| g > 0.0), "{decoder:?}: the probe's σ rows get no gradient");
            let img = Tensor::<4>::random([2, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &device);
            let st = Tensor::<2>::random([2, 3], Distribution::Uniform(-1.0, 1.0), &device);
            let a = shared.forward(img.clone(), st.clone(), DropoutMode::Off);
            let b = probe.forward(img, st, DropoutMode::Off);
            assert_eq!(a.xy.into_data().try_to_vec::<f32>().unwrap(), b.xy.into_data().try_to_vec::<f32>().unwrap());
            assert_eq!(
                a.sigma.unwrap().into_data().try_to_vec::<f32>().unwrap(),
                b.sigma.unwrap().into_data().try_to_vec::<f32>().unwrap()
            );
        }
    }

    #[test]
    fn the_linear_prior_is_the_fitted_linear_model_on_the_raw_state() {
        let device = Device::flex();
        let h = 5;
        let rows: Vec<Vec<f64>> =
            (0..2 * h).map(|o| vec![0.5 * o as f64, 0.1 * (o + 1) as f64, -0.3, if o % 2 == 1 { 2.0 } else { 0.0 }]).collect();
        let c = ModelConfig { linear_prior: Some(rows.clone()), ..cfg(Decoder::Fc, None) };
        c.validate().unwrap();
        let net = c.init(&device);
        let raw = [[8.0, 0.5, 0.1], [0.0, -1.0, -0.2]];
        let sc = &c.scales;
        let scaled: Vec<f32> =
            raw.iter().flat_map(|r| [(r[0] / sc.speed) as f32, (r[1] / sc.acceleration) as f32, (r[2] / sc.yaw_rate) as f32]).collect();
        let st = Tensor::<2>::from_data(TensorData::new(scaled, [2, 3]), &device);
        let got = net.kinematic_prior(&st).unwrap().into_data().try_to_vec::<f32>().unwrap();
        for (n, r) in raw.iter().enumerate() {
            for o in 0..2 * h {
                let want = rows[o][0] + rows[o][1] * r[0] + rows[o][2] * r[1] + rows[o][3] * r[2];
                assert!((got[n * 2 * h + o] as f64 - want).abs() < 1e-4, "sample {n} output {o}: {} vs {want}", got[n * 2 * h + o]);
                let host = c.prior_points(r).unwrap()[o / 2];
                assert!(((if o % 2 == 0 { host.x } else { host.y }) - want).abs() < 1e-9, "host prior, output {o}");
            }
        }
        let cv = ModelConfig { kinematic_prior: true, ..cfg(Decoder::Fc, None) };
        let p = cv.prior_points(&[5.0, 1.0, 0.2]).unwrap()[4];
        assert!((p.x - 2.5).abs() < 1e-12 && p.y == 0.0, "v · 0.5 s along x: {p}");
        assert!(cfg(Decoder::Fc, None).prior_points(&[5.0, 0.0, 0.0]).is_none());
        assert!(c.prior_points(&[5.0, 0.0]).is_none(), "a state of the wrong width has no prior");
        // The residual's scale: in [0, 1], and only on a residual to a prior.
        for (bad, field) in [
            (ModelConfig { residual_scale: 1.5, ..c.clone() }, "[0, 1]"),
            (ModelConfig { residual_scale: 0.5, ..cfg(Decoder::Fc, None) }, "needs"),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains("residual_scale") && e.contains(field), "{e}");
        }
        // Scaled by α, the output moves toward the prior by 1 − α of the residual.
        let img = Tensor::<4>::random([2, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &device);
        let full = net.forward(img.clone(), st.clone(), DropoutMode::Off).xy.into_data().try_to_vec::<f32>().unwrap();
        let mut shrunk = net.clone();
        shrunk.set_config(ModelConfig { residual_scale: 0.25, ..c.clone() });
        let part = shrunk.forward(img, st, DropoutMode::Off).xy.into_data().try_to_vec::<f32>().unwrap();
        for ((f, p), g) in full.iter().zip(&part).zip(&got) {
            assert!((p - (g + 0.25 * (f - g))).abs() < 1e-4, "{p} vs {g} + 0.25 · ({f} − {g})");
        }
        // One prior at a time, on the state input, one row per output.
        for bad in [
            ModelConfig { kinematic_prior: true, ..c.clone() },
            ModelConfig { use_state: false, ..c.clone() },
            ModelConfig { linear_prior: Some(rows[1..].to_vec()), ..c.clone() },
            ModelConfig { linear_prior: Some(vec![vec![f64::NAN, 0.0, 0.0, 0.0]; 2 * h]), ..c.clone() },
            ModelConfig { linear_prior: Some(vec![vec![0.0; 6]; 2 * h]), ..c.clone() },
            ModelConfig { state_history: 1, ..c.clone() },
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains("linear_prior"), "{e}");
        }
    }

    #[test]
    fn past_positions_widen_the_state_input_and_the_linear_prior_reads_them_in_metres() {
        let device = Device::flex();
        let (h, k) = (4, 2);
        let d = 3 + 2 * k;
        let rows: Vec<Vec<f64>> = (0..2 * h).map(|o| (0..=d).map(|i| 0.1 * (o + 1) as f64 - 0.05 * i as f64).collect()).collect();
        let c = ModelConfig { linear_prior: Some(rows.clone()), state_history: k, horizon: h, ..cfg(Decoder::Fc, None) };
        c.validate().unwrap();
        assert_eq!((c.state_dim(), c.min_sample_history()), (7, 3));
        let sc = c.state_scales();
        assert_eq!(sc.len(), d);
        assert!(sc[3..].iter().all(|&v| v == c.scales.position_m), "past positions are scaled as positions: {sc:?}");
        let raw = [6.0, 0.3, -0.1, -0.6, 0.02, -1.2, 0.05];
        let scaled: Vec<f32> = raw.iter().zip(&sc).map(|(x, s)| (x / s) as f32).collect();
        let st = Tensor::<2>::from_data(TensorData::new(scaled, [1, d]), &device);
        let net = c.init(&device);
        let got = net.kinematic_prior(&st).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let host = c.prior_points(&raw).unwrap();
        for o in 0..2 * h {
            let want = rows[o][0] + rows[o][1..].iter().zip(&raw).map(|(c, x)| c * x).sum::<f64>();
            assert!((got[o] as f64 - want).abs() < 1e-4, "output {o}: {} vs {want}", got[o]);
            let p = host[o / 2];
            assert!(((if o % 2 == 0 { p.x } else { p.y }) - want).abs() < 1e-9, "host prior, output {o}");
        }
        // The network reads all D values: a forward pass takes the wider state.
        let img = Tensor::<4>::random([1, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &device);
        let out = net.forward(img, st, DropoutMode::Off);
        assert_eq!(out.xy.dims(), [1, h, 2]);
        let e = ModelConfig { state_history: 51, ..c.clone() }.validate().unwrap_err().to_string();
        assert!(e.contains("state_history"), "{e}");
        // The paper's model.json has no state_history field and reads as 0.
        let plain = serde_json::to_string(&cfg(Decoder::Fc, None)).unwrap();
        assert!(!plain.contains("state_history"), "{plain}");
        assert!(serde_json::to_string(&c).unwrap().contains("\"state_history\":2"));
    }
}

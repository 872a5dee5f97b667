//! The network's head and decoder (§3.3: [features ‖ state] → FC + ReLU → output layer or the LSTM
//! decoder of Fig. 3) for inference on host slices ([`actorcast_kernels::HostDense`]), the same
//! arithmetic as [`TrajectoryNet::decode`] without dropout.
//!
//! Through burn's ops the LSTM decoder is ≈ 12 ops per step for 30 steps, each a dispatch, an
//! allocation and a rayon wake-up on a few dozen rows; here the rows (actors) are split over the CPU
//! pool's threads once, and each thread runs the FC layer, all 30 steps and the output layer on its
//! rows with its gate values in the cache. Rows are independent, so the split does not change a
//! value.

use actorcast_kernels::{HostDense, lstm_cell};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::ZooError;
use crate::infer::prediction::BatchPrediction;
use crate::models::config::STEP_S;
use crate::models::{Decoder, DecoderNet, TrajectoryNet};
use crate::seed::mix;

/// Rows per thread below which a batch is not split (a task's start costs more than its rows).
const MIN_ROWS_PER_TASK: usize = 4;

/// How the head's FC output becomes the per-step outputs.
// One value per model: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum HostDecoder {
    /// One output layer of `H · per` values.
    Fc(HostDense),
    /// The LSTM decoder: `input` (FC → x₁), `first` (the gates of step 1, from x₁ with h₀ = 0),
    /// `recurrent` (the gates of the later steps, whose input x_t = h_{t−1}: both gate layers
    /// summed), and the per-step `output` layer.
    Lstm { input: HostDense, first: HostDense, recurrent: HostDense, output: HostDense, hidden: usize, increments: bool },
}

/// A network's head and decoder on the host (weights copied at build time: build it again after the
/// network's weights change).
#[derive(Debug)]
pub(crate) struct FusedHead {
    fc: HostDense,
    decoder: HostDecoder,
    horizon: usize,
    per: usize,
    use_state: bool,
    /// Width D of a state row ([`crate::ModelConfig::state_dim`]).
    state_dim: usize,
    position_m: f32,
    sigma_min: f32,
    /// The per-step σ scales (the σ prior, or the position scale at every step).
    sigma_scale: Vec<f32>,
    sigma_scale_cross: Vec<f32>,
    /// The σ pre-activation gain ([`crate::ModelConfig::sigma_probe`]; 1 without a probe).
    sigma_gain: f32,
    /// The speed scale of a network with the constant-velocity prior (`None`: no prior).
    prior_speed: Option<f32>,
    /// The linear prior on the scaled state (`W` `[3, 2H]`, bias `[2H]`; `None`: no linear prior).
    prior_linear: Option<(Vec<f32>, Vec<f32>)>,
    /// The factor on the residual to the prior ([`crate::ModelConfig::residual_scale`]; 1 without a prior).
    residual_scale: f32,
}

/// The dropout of a [`FusedHead::forward_mc`] batch: probability `p`; `n` rows per pass, the first
/// of which is row `first` of the caller's set; masks seeded by `seed`.
struct Dropout {
    p: f32,
    seed: u64,
    n: usize,
    first: usize,
}

impl Dropout {
    /// The mask stream of batch row `j` (pass `j / n` of row `first + j % n`).
    fn stream(&self, j: usize) -> ChaCha8Rng {
        let (pass, row) = ((j / self.n.max(1)) as u64, (self.first + j % self.n.max(1)) as u64);
        ChaCha8Rng::seed_from_u64(mix(mix(self.seed, pass), row))
    }

    /// Drops each value of `values` (`rngs.len()` rows) with probability `p` (its row's stream) and
    /// scales the kept ones by 1/(1 − p).
    fn apply(&self, values: &mut [f32], rngs: &mut [ChaCha8Rng]) {
        let width = values.len() / rngs.len().max(1);
        let keep = 1.0 - self.p;
        for (row, rng) in values.chunks_exact_mut(width.max(1)).zip(rngs.iter_mut()) {
            for v in row {
                *v = if rng.random::<f32>() < keep { *v / keep } else { 0.0 };
            }
        }
    }
}

/// A host-slice error of the head, as a [`ZooError`].
fn err(e: String) -> ZooError {
    ZooError::Output(format!("head and decoder: {e}"))
}

fn host(what: &str, l: &burn::nn::Linear) -> Result<HostDense, ZooError> {
    HostDense::new(l).map_err(|e| ZooError::Output(format!("copying the {what}: {e}")))
}

/// Numerically stable softplus, as `softplus_stable` computes it.
#[inline]
fn softplus(s: f32) -> f32 {
    s.max(0.0) + (-s.abs()).exp().ln_1p()
}

impl FusedHead {
    /// Copies `net`'s head and decoder.
    pub(crate) fn new(net: &TrajectoryNet) -> Result<Self, ZooError> {
        let cfg = net.config();
        let per = cfg.per_step();
        let decoder = match (&net.decoder, cfg.decoder) {
            (DecoderNet::Fc(l), _) => HostDecoder::Fc(host("output layer", l)?),
            (DecoderNet::Lstm(d), Decoder::Lstm { hidden, increments }) => {
                let gates_x = host("LSTM input gates", &d.gates_x)?;
                HostDecoder::Lstm {
                    input: host("LSTM input layer", &d.input)?,
                    recurrent: gates_x.plus(&host("LSTM recurrent gates", &d.gates_h)?).map_err(ZooError::Output)?,
                    first: gates_x,
                    output: host("LSTM output layer", &d.output)?,
                    hidden,
                    increments,
                }
            }
            (DecoderNet::Lstm(_), Decoder::Fc) => {
                return Err(ZooError::Output("an LSTM decoder in a network configured with an FC one".into()));
            }
        };
        let scale = |prior: Option<&Vec<f64>>| match prior {
            Some(p) => p.iter().map(|&v| v as f32).collect(),
            None => vec![cfg.scales.position_m as f32; cfg.horizon],
        };
        let head = Self {
            fc: host("head FC layer", &net.fc)?,
            decoder,
            horizon: cfg.horizon,
            per,
            use_state: cfg.use_state,
            state_dim: cfg.state_dim(),
            position_m: cfg.scales.position_m as f32,
            sigma_min: cfg.sigma_min as f32,
            sigma_scale: scale(cfg.sigma_prior.as_ref()),
            sigma_scale_cross: scale(cfg.sigma_prior_cross.as_ref()),
            sigma_gain: cfg.sigma_probe.unwrap_or(1.0) as f32,
            prior_speed: cfg.kinematic_prior.then_some(cfg.scales.speed as f32),
            prior_linear: cfg.linear_prior.as_ref().map(|rows| crate::models::trajectory::linear_prior_weights(cfg, rows)),
            residual_scale: if cfg.has_prior() { cfg.residual_scale as f32 } else { 1.0 },
        };
        let outputs = match &head.decoder {
            HostDecoder::Fc(l) => l.outputs(),
            HostDecoder::Lstm { output, .. } => output.outputs() * head.horizon,
        };
        if outputs != head.horizon * per || head.sigma_scale.len() != head.horizon || head.sigma_scale_cross.len() != head.horizon {
            return Err(ZooError::Output(format!("a decoder of {outputs} outputs for H = {} × {per}", head.horizon)));
        }
        Ok(head)
    }

    /// The head's input width: the CNN's features plus the state when the network reads it.
    pub(crate) fn inputs(&self) -> usize {
        self.fc.inputs()
    }

    /// The predictions of `n` rows: `features` `[n, F]` (the base CNN's), `states` `[n, D]` scaled.
    pub(crate) fn forward(&self, features: &[f32], states: &[f32], n: usize) -> Result<BatchPrediction, ZooError> {
        self.check_rows(features, states, n)?;
        Ok(self.finish(self.decode_all(features, states, n, None)?, states, n))
    }

    /// Monte-Carlo dropout passes over `n` rows ([`crate::mc_dropout`]): `passes · n` predictions,
    /// pass-major (row `k·n + i` is pass k of row i), with dropout at probability `p` where
    /// [`TrajectoryNet::decode`] applies it (the head FC layer's outputs; the LSTM decoder's input
    /// x₁) and kept values scaled by 1/(1 − p), as burn's dropout does. The masks are drawn from a
    /// ChaCha8 stream per (pass, row) seeded by `seed` and `first + i`, the row's index in the
    /// caller's whole set, so they do not depend on how the caller batches rows or on the threads.
    pub(crate) fn forward_mc(
        &self,
        features: &[f32],
        states: &[f32],
        n: usize,
        passes: usize,
        p: f32,
        seed: u64,
        first: usize,
    ) -> Result<BatchPrediction, ZooError> {
        self.check_rows(features, states, n)?;
        let f = features.len() / n.max(1);
        let mut rep_f = Vec::with_capacity(passes * n * f);
        let d = self.state_dim;
        let mut rep_s = Vec::with_capacity(passes * n * d);
        for _ in 0..passes {
            rep_f.extend_from_slice(features);
            rep_s.extend_from_slice(&states[..n * d]);
        }
        let drop = Dropout { p, seed, n, first };
        Ok(self.finish(self.decode_all(&rep_f, &rep_s, passes * n, Some(&drop))?, &rep_s, passes * n))
    }

    fn check_rows(&self, features: &[f32], states: &[f32], n: usize) -> Result<(), ZooError> {
        let f = self.inputs() - if self.use_state { self.state_dim } else { 0 };
        if features.len() != n * f || states.len() < n * self.state_dim {
            return Err(err(format!("{} feature and {} state values for {n} rows of {f} features", features.len(), states.len())));
        }
        Ok(())
    }

    /// The raw outputs `[n, H, per]` of `n` checked rows, split over the CPU pool.
    fn decode_all(&self, features: &[f32], states: &[f32], n: usize, drop: Option<&Dropout>) -> Result<Vec<f32>, ZooError> {
        let f = features.len() / n.max(1);
        let (h, per) = (self.horizon, self.per);
        let mut raw = vec![0.0f32; n * h * per];
        let threads = rayon::current_num_threads().max(1);
        let rows = n.div_ceil(threads).max(MIN_ROWS_PER_TASK);
        raw.par_chunks_mut(rows * h * per).enumerate().try_for_each(|(k, out)| {
            let (r0, m) = (k * rows, out.len() / (h * per));
            let sd = self.state_dim;
            self.decode_rows(&features[r0 * f..(r0 + m) * f], &states[r0 * sd..(r0 + m) * sd], m, out, drop.map(|d| (d, r0)))
        })?;
        Ok(raw)
    }

    /// The raw per-step outputs `[m, H, per]` of `m` rows, on this thread; with `drop`, the rows
    /// are rows `r0..r0 + m` of a [`FusedHead::forward_mc`] batch.
    fn decode_rows(
        &self,
        features: &[f32],
        states: &[f32],
        m: usize,
        out: &mut [f32],
        drop: Option<(&Dropout, usize)>,
    ) -> Result<(), ZooError> {
        let input = if self.use_state {
            let f = features.len() / m.max(1);
            let mut x = Vec::with_capacity(m * (f + self.state_dim));
            for (row, s) in features.chunks_exact(f).zip(states.chunks_exact(self.state_dim)) {
                x.extend_from_slice(row);
                x.extend_from_slice(s);
            }
            x
        } else {
            features.to_vec()
        };
        let mut head = vec![0.0f32; m * self.fc.outputs()];
        self.fc.forward_into(&input, m, &mut head).map_err(err)?;
        for v in &mut head {
            *v = v.max(0.0);
        }
        // One mask stream per row: the head's outputs, then (LSTM) the decoder's input x₁.
        let mut rngs: Vec<ChaCha8Rng> = match drop {
            Some((d, r0)) => (r0..r0 + m).map(|j| d.stream(j)).collect(),
            None => Vec::new(),
        };
        if let Some((d, _)) = drop {
            d.apply(&mut head, &mut rngs);
        }
        match &self.decoder {
            HostDecoder::Fc(l) => l.forward_into(&head, m, out).map_err(err),
            HostDecoder::Lstm { input, first, recurrent, output, hidden, increments } => {
                let (hd, h, per) = (*hidden, self.horizon, self.per);
                let mut x = vec![0.0f32; m * hd];
                input.forward_into(&head, m, &mut x).map_err(err)?;
                if let Some((d, _)) = drop {
                    d.apply(&mut x, &mut rngs);
                }
                let mut gates = vec![0.0f32; m * 4 * hd];
                let mut c = vec![0.0f32; m * hd];
                let mut step_out = vec![0.0f32; m * per];
                for t in 0..h {
                    // Step 1 reads x₁ with h₀ = 0; later steps read x_t = h_{t−1} through both layers.
                    let layer = if t == 0 { first } else { recurrent };
                    layer.forward_into(&x, m, &mut gates).map_err(err)?;
                    lstm_cell(&gates, hd, &mut c, &mut x).map_err(err)?;
                    output.forward_into(&x, m, &mut step_out).map_err(err)?;
                    for (r, v) in step_out.chunks_exact(per).enumerate() {
                        out[(r * h + t) * per..(r * h + t + 1) * per].copy_from_slice(v);
                    }
                }
                if *increments {
                    for row in out.chunks_exact_mut(h * per) {
                        for t in 1..h {
                            for k in 0..2 {
                                row[t * per + k] += row[(t - 1) * per + k];
                            }
                        }
                    }
                }
                Ok(())
            }
        }
    }

    /// Positions in metres (plus the constant-velocity prior) and σ from the raw outputs, as
    /// [`TrajectoryNet::decode`] computes them.
    fn finish(&self, raw: Vec<f32>, states: &[f32], n: usize) -> BatchPrediction {
        let (h, per) = (self.horizon, self.per);
        let mut xy = Vec::with_capacity(n * h * 2);
        for (r, row) in raw.chunks_exact(h * per).enumerate() {
            let d = self.state_dim;
            let speed = self.prior_speed.map(|s| states[r * d] * s);
            for t in 0..h {
                let a = self.residual_scale;
                let (mut x, mut y) = (row[t * per] * self.position_m * a, row[t * per + 1] * self.position_m * a);
                if let Some(v) = speed {
                    x += v * ((t + 1) as f32 * STEP_S as f32);
                }
                if let Some((w, b)) = &self.prior_linear {
                    let st = &states[r * d..(r + 1) * d];
                    let out = |o: usize| b[o] + (0..d).map(|i| st[i] * w[i * 2 * h + o]).sum::<f32>();
                    x += out(2 * t);
                    y += out(2 * t + 1);
                }
                xy.extend([x, y]);
            }
        }
        let gain = self.sigma_gain;
        let sigma_of = |raw: f32, scale: f32| self.sigma_min + scale * softplus(gain * raw);
        let column = |k: usize, scales: &[f32]| -> Vec<f32> {
            raw.chunks_exact(per).enumerate().map(|(i, v)| sigma_of(v[k], scales[i % h])).collect()
        };
        let (sigma, sigma_along_cross) = match per {
            3 => (Some(column(2, &self.sigma_scale)), None),
            4 => {
                let (along, cross) = (column(2, &self.sigma_scale), column(3, &self.sigma_scale_cross));
                let radial = along.iter().zip(&cross).map(|(a, c)| (a * a + c * c).sqrt()).collect();
                let ac = along.iter().zip(&cross).flat_map(|(&a, &c)| [a, c]).collect();
                (Some(radial), Some(ac))
            }
            _ => (None, None),
        };
        BatchPrediction { len: n, horizon: h, xy, sigma, sigma_along_cross }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::models::{Backbone, DropoutMode, LossKind, ModelConfig, SigmaKind};
    use actorcast_raster::RasterConfig;
    use burn::tensor::{Device, Distribution, Tensor};

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// The host head's outputs against `TrajectoryNet::forward_features` for one configuration.
    fn check(cfg: ModelConfig) {
        let device = Device::flex();
        let net = cfg.init(&device);
        let head = FusedHead::new(&net).unwrap();
        let n = 9;
        let f = net.features.out_features();
        let features = Tensor::<2>::random([n, f], Distribution::Uniform(0.0, 2.0), &device);
        let states = Tensor::<2>::random([n, cfg.state_dim()], Distribution::Uniform(-1.0, 1.5), &device);
        let want = net.forward_features(features.clone(), states.clone(), DropoutMode::Off);
        let got = head.forward(&values(features), &values(states), n).unwrap();
        let close = |what: &str, g: &[f32], w: Vec<f32>| {
            assert_eq!(g.len(), w.len(), "{what}");
            for (i, (g, w)) in g.iter().zip(&w).enumerate() {
                assert!((g - w).abs() <= 1e-4 * (1.0 + w.abs()), "{what}[{i}]: {g} vs {w} ({cfg:?})");
            }
        };
        close("xy", &got.xy, want.xy.into_data().try_to_vec::<f32>().unwrap());
        match (got.sigma, want.sigma) {
            (Some(g), Some(w)) => close("σ", &g, values(w)),
            (None, None) => {}
            (g, w) => panic!("σ present: host {} burn {}", g.is_some(), w.is_some()),
        }
        match (got.sigma_along_cross, want.sigma_along_cross) {
            (Some(g), Some(w)) => close("along/cross σ", &g, w.into_data().try_to_vec::<f32>().unwrap()),
            (None, None) => {}
            (g, w) => panic!("along/cross σ present: host {} burn {}", g.is_some(), w.is_some()),
        }
    }

    fn base() -> ModelConfig {
        ModelConfig {
            backbone: Backbone::MobilenetV2,
            width: 0.25,
            head_size: 16,
            horizon: 6,
            raster: RasterConfig::with_size_same_view(32),
            ..ModelConfig::default()
        }
    }

    #[test]
    fn equals_burns_head_for_every_decoder_and_output() {
        for decoder in [Decoder::Fc, Decoder::Lstm { hidden: 8, increments: true }, Decoder::Lstm { hidden: 8, increments: false }] {
            for loss in [LossKind::Mse, LossKind::Nll] {
                check(ModelConfig { decoder, loss, ..base() });
            }
            check(ModelConfig { decoder, loss: LossKind::Nll, sigma: SigmaKind::AlongCross, ..base() });
        }
        check(ModelConfig { use_state: false, ..base() });
        check(ModelConfig { kinematic_prior: true, loss: LossKind::Nll, ..base() });
        let rows: Vec<Vec<f64>> = (0..12).map(|o| vec![0.1 * o as f64, 0.3 + 0.01 * o as f64, -0.2, 0.05 * (o % 3) as f64]).collect();
        check(ModelConfig { linear_prior: Some(rows.clone()), ..base() });
        // Past positions in the state input, read by the head and by the linear prior.
        let wide: Vec<Vec<f64>> = (0..12).map(|o| (0..8).map(|i| 0.02 * (o + i) as f64 - 0.1).collect()).collect();
        check(ModelConfig { state_history: 2, linear_prior: Some(wide), loss: LossKind::Nll, ..base() });
        check(ModelConfig { state_history: 3, decoder: Decoder::Lstm { hidden: 8, increments: true }, ..base() });
        check(ModelConfig {
            linear_prior: Some(rows),
            loss: LossKind::Nll,
            decoder: Decoder::Lstm { hidden: 8, increments: true },
            ..base()
        });
        check(ModelConfig { loss: LossKind::Nll, sigma_probe: Some(30.0), ..base() });
        check(ModelConfig {
            decoder: Decoder::Lstm { hidden: 8, increments: true },
            loss: LossKind::Nll,
            sigma: SigmaKind::AlongCross,
            sigma_probe: Some(10.0),
            ..base()
        });
        let prior = Some((1..=6).map(|k| 0.2 * k as f64).collect());
        check(ModelConfig {
            loss: LossKind::Nll,
            sigma: SigmaKind::AlongCross,
            sigma_prior: prior.clone(),
            sigma_prior_cross: prior.map(|p: Vec<f64>| p.iter().map(|v| v / 2.0).collect()),
            decoder: Decoder::Lstm { hidden: 8, increments: true },
            ..base()
        });
    }

    #[test]
    fn dropout_passes_are_independent_of_batching_and_none_at_p_zero() {
        let cfg = ModelConfig { decoder: Decoder::Lstm { hidden: 8, increments: true }, loss: LossKind::Nll, ..base() };
        let device = Device::flex();
        let net = cfg.init(&device);
        let head = FusedHead::new(&net).unwrap();
        let (n, passes, f) = (6, 3, net.features.out_features());
        let features = values(Tensor::<2>::random([n, f], Distribution::Uniform(0.0, 2.0), &device));
        let states = values(Tensor::<2>::random([n, 3], Distribution::Uniform(-1.0, 1.5), &device));
        // p = 0: every pass is the deterministic forward pass.
        let det = head.forward(&features, &states, n).unwrap();
        let mc0 = head.forward_mc(&features, &states, n, passes, 0.0, 1, 0).unwrap();
        assert_eq!(mc0.len, passes * n);
        for k in 0..passes {
            assert_eq!(&mc0.xy[k * det.xy.len()..(k + 1) * det.xy.len()], &det.xy[..]);
        }
        // p = 0.5: the passes differ, and rows 4..6 of the whole set as a batch of their own (first = 4)
        // get the masks they get in the whole set.
        let all = head.forward_mc(&features, &states, n, passes, 0.5, 9, 0).unwrap();
        assert_ne!(&all.xy[..det.xy.len()], &all.xy[det.xy.len()..2 * det.xy.len()]);
        let per_row = cfg.horizon * 2;
        let tail = head.forward_mc(&features[4 * f..], &states[4 * 3..], 2, passes, 0.5, 9, 4).unwrap();
        for k in 0..passes {
            for r in 0..2 {
                let whole = &all.xy[(k * n + 4 + r) * per_row..(k * n + 5 + r) * per_row];
                assert_eq!(&tail.xy[(k * 2 + r) * per_row..(k * 2 + r + 1) * per_row], whole, "pass {k} row {r}");
            }
        }
    }

    #[test]
    fn short_inputs_are_errors() {
        let device = Device::flex();
        let net = base().init(&device);
        let head = FusedHead::new(&net).unwrap();
        let f = net.features.out_features();
        let e = head.forward(&vec![0.0; 2 * f - 1], &[0.0; 6], 2).err().unwrap();
        assert!(e.to_string().contains("for 2 rows"), "{e}");
    }
}

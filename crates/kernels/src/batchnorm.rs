//! Training-mode batch normalisation (Ioffe & Szegedy 2015) with direct kernels on burn's CPU backend.
//!
//! burn 0.22 computes a training batch norm's statistics and gradients from generic tensor ops that
//! move the channel axis to the front (`swap_dims` + `reshape`, each a full transposing copy) — about
//! 18 % of a MobileNet-v2 training step on `Device::flex()`. Here the forward pass is one statistics
//! pass (shared with the running-statistics update and kept for the backward pass) and one normalising
//! pass per channel plane, and the backward pass two, all on the `[N, C, H·W]`
//! layout as it is, parallel over channels or planes.
//!
//! Same function as burn's `BatchNorm` in training: biased batch variance, `ε` inside the root, running
//! statistics updated with the module's momentum. Inference on the CPU backend runs the same one-pass
//! kernel with the running statistics; other devices (and a frozen layer in training) use burn's own layer.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::nn::BatchNorm;
use burn::tensor::{DType, Shape, Tensor};
use rayon::prelude::*;

use crate::flex_ext::{GRAIN, exact, f32_slice, f32_tensor, is_flex, par_fill};

/// Batch-norm kernels as backend operations.
#[backend_extension(Flex, Autodiff)]
pub trait BatchNormBackend: Backend {
    /// `x` `[N, C, …]` normalised per channel with the batch's mean and biased variance (`stats`, from
    /// [`channel_stats`](Self::channel_stats) of this `x`; a constant to autodiff), then scaled by
    /// `gamma` `[C]`, shifted by `beta` `[C]` and clamped to `[lo, hi]` (the activation: ±∞ for none,
    /// `[0, ∞)` for ReLU, `[0, 6]` for ReLU6; gradient 1 strictly inside, 0 outside): see [`Norm`].
    fn batch_norm_train_direct(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        p: Norm,
    ) -> FloatTensor<Self>;
    /// Per-channel batch mean and biased variance of `x` `[N, C, …]`, as `[2, C]` (not differentiated).
    fn channel_stats(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The scalars of one training-mode batch norm: `epsilon` in the variance, and the fused
/// activation's clamp `[lo, hi]`.
#[derive(Debug, Clone, Copy)]
pub struct Norm {
    /// Added to the variance (burn's default 1e-5).
    pub epsilon: f64,
    /// The activation's lower bound (−∞: none).
    pub lo: f64,
    /// The activation's upper bound (+∞: none).
    pub hi: f64,
}

/// `x` viewed as `[N, C, M]`.
#[derive(Debug, Clone, Copy)]
struct Dims {
    n: usize,
    c: usize,
    m: usize,
}

impl Dims {
    fn of(x: &FlexTensor) -> Option<Self> {
        let s = x.layout().shape();
        if x.dtype() != DType::F32 || s.num_dims() < 2 || s[1] == 0 {
            return None;
        }
        let n = s[0];
        let c = s[1];
        Some(Self { n, c, m: s.num_elements() / (n * c).max(1) })
    }
}

fn values(t: &FlexTensor) -> FlexTensor {
    t.to_contiguous()
}

/// Sixteen-lane partial sums of `f(a[i], b[i])` (two sums at once), so the loops vectorise despite
/// f32 ordering.
#[inline(always)]
fn lanes_sum2(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> (f32, f32)) -> (f32, f32) {
    let (mut s, mut t) = ([0.0f32; 16], [0.0f32; 16]);
    let (ca, ra) = a.as_chunks::<16>();
    let (cb, rb) = b.as_chunks::<16>();
    for (xa, xb) in ca.iter().zip(cb) {
        for l in 0..16 {
            let (u, v) = f(xa[l], xb[l]);
            s[l] += u;
            t[l] += v;
        }
    }
    let (mut u, mut v) = (s.iter().sum::<f32>(), t.iter().sum::<f32>());
    for (&xa, &xb) in ra.iter().zip(rb) {
        let (du, dv) = f(xa, xb);
        u += du;
        v += dv;
    }
    (u, v)
}

/// Per-channel (mean, biased variance); per-plane sums in f32 lanes, accumulated over planes in f64.
fn stats(x: &[f32], d: Dims) -> Vec<(f64, f64)> {
    (0..d.c)
        .into_par_iter()
        .with_min_len((GRAIN / (d.n * d.m).max(1)).max(1))
        .map(|c| {
            pulp::Arch::new().dispatch(
                #[inline(always)]
                || {
                    let (mut s, mut s2) = (0.0f64, 0.0f64);
                    for n in 0..d.n {
                        let p = &x[(n * d.c + c) * d.m..(n * d.c + c + 1) * d.m];
                        let (a, b) = lanes_sum2(p, p, |v, _| (v, v * v));
                        s += a as f64;
                        s2 += b as f64;
                    }
                    let cnt = (d.n * d.m).max(1) as f64;
                    let mean = s / cnt;
                    (mean, (s2 / cnt - mean * mean).max(0.0))
                },
            )
        })
        .collect()
}

/// Per channel: (mean, 1/√(var + ε)) from a `[2, C]` statistics tensor's values, and the map
/// `(x − mean)·scale + β` that normalises, scales by γ and shifts by β (subtracting the mean first
/// keeps it exact to rounding when the batch variance is 0 and `scale` is huge).
#[derive(Debug, Clone, Copy)]
struct Channel {
    mean: f32,
    inv: f32,
    scale: f32,
    beta: f32,
}

fn channels(stats: &[f32], gamma: &[f32], beta: &[f32], c: usize, eps: f64) -> Vec<Channel> {
    (0..c)
        .map(|i| {
            let (mean, inv) = (stats[i], (1.0 / (stats[c + i] as f64 + eps).sqrt()) as f32);
            Channel { mean, inv, scale: inv * gamma[i], beta: beta[i] }
        })
        .collect()
}

/// The activation's clamp bounds as f32.
#[derive(Debug, Clone, Copy)]
struct Clamp {
    lo: f32,
    hi: f32,
}

impl Clamp {
    /// 1 where the pre-activation `z` is strictly inside the bounds (the gradient passes), else 0.
    #[inline(always)]
    fn pass(self, z: f32) -> f32 {
        if z > self.lo && z < self.hi { 1.0 } else { 0.0 }
    }
}

fn forward(x: &[f32], d: Dims, ch: &[Channel], act: Clamp) -> Vec<f32> {
    let m = d.m.max(1);
    par_fill(x.len(), m, (GRAIN / m).max(1), |nc, out| {
        let Channel { mean, scale, beta, .. } = ch[nc % d.c];
        let xp = &x[nc * m..((nc + 1) * m).min(x.len())];
        pulp::Arch::new().dispatch(
            #[inline(always)]
            || out.extend(xp.iter().map(|&v| ((v - mean) * scale + beta).max(act.lo).min(act.hi))),
        );
    })
}

/// [`forward`], overwriting `x`.
fn forward_in_place(x: &mut [f32], d: Dims, ch: &[Channel], act: Clamp) {
    let m = d.m.max(1);
    x.par_chunks_mut(m).with_min_len((GRAIN / m).max(1)).enumerate().for_each(|(nc, xp)| {
        let Channel { mean, scale, beta, .. } = ch[nc % d.c];
        pulp::Arch::new().dispatch(
            #[inline(always)]
            || {
                for v in xp.iter_mut() {
                    *v = ((*v - mean) * scale + beta).max(act.lo).min(act.hi);
                }
            },
        );
    });
}

/// (dx, dγ, dβ) for upstream gradient `g` (through the activation's mask).
fn backward(x: &[f32], gamma: &[f32], g: &[f32], d: Dims, ch: &[Channel], act: Clamp) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    // With g' = g·mask: dβ = Σ g', dγ = Σ g'·x̂ per channel.
    let sums: Vec<(f32, f32)> = (0..d.c)
        .into_par_iter()
        .with_min_len((GRAIN / (d.n * d.m).max(1)).max(1))
        .map(|c| {
            let Channel { mean, inv, scale, beta } = ch[c];
            pulp::Arch::new().dispatch(
                #[inline(always)]
                || {
                    let (mut sg, mut sgx) = (0.0f64, 0.0f64);
                    for n in 0..d.n {
                        let o = (n * d.c + c) * d.m;
                        let (gp, xp) = (&g[o..o + d.m], &x[o..o + d.m]);
                        let (a, b) = lanes_sum2(gp, xp, |gv, xv| {
                            let gm = gv * act.pass((xv - mean) * scale + beta);
                            (gm, gm * (xv - mean))
                        });
                        sg += a as f64;
                        sgx += b as f64 * inv as f64;
                    }
                    (sg as f32, sgx as f32)
                },
            )
        })
        .collect();
    let cnt = (d.n * d.m).max(1) as f32;
    let m = d.m.max(1);
    let dx = par_fill(x.len(), m, (GRAIN / m).max(1), |nc, out| {
        let c = nc % d.c;
        let Channel { mean, inv, scale, beta } = ch[c];
        let (sg, sgx) = sums[c];
        let o = nc * m;
        let (gp, xp) = (&g[o..(o + m).min(g.len())], &x[o..(o + m).min(x.len())]);
        // dx = γ·inv/M · (M·g' − Σg' − x̂·Σ(g'·x̂)).
        let k = gamma[c] * inv / cnt;
        pulp::Arch::new().dispatch(
            #[inline(always)]
            || {
                out.extend(gp.iter().zip(xp).map(|(&gv, &xv)| {
                    let xhat = (xv - mean) * inv;
                    let gm = gv * act.pass((xv - mean) * scale + beta);
                    k * (cnt * gm - sg - xhat * sgx)
                }))
            },
        );
    });
    let dgamma = sums.iter().map(|s| s.1).collect();
    let dbeta = sums.iter().map(|s| s.0).collect();
    (dx, dgamma, dbeta)
}

fn stats_tensor(x: &FlexTensor) -> FlexTensor {
    let x = values(x);
    let Some(d) = Dims::of(&x) else { return FlexTensor::zeros(Shape::new([2, 0]), DType::F32) };
    let st = stats(f32_slice(&x), d);
    let mut v: Vec<f32> = st.iter().map(|s| s.0 as f32).collect();
    v.extend(st.iter().map(|s| s.1 as f32));
    f32_tensor(v, Shape::new([2, d.c]))
}

impl BatchNormBackend for Flex {
    fn batch_norm_train_direct(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        p: Norm,
    ) -> FloatTensor<Self> {
        let Norm { epsilon, lo, hi } = p;
        let (mut x, gamma, beta, stats) = (exact(x), values(&gamma), values(&beta), values(&stats));
        let shape = x.layout().shape().clone();
        match Dims::of(&x).filter(|d| f32_slice(&stats).len() == 2 * d.c) {
            Some(d) => {
                let ch = channels(f32_slice(&stats), f32_slice(&gamma), f32_slice(&beta), d.c, epsilon);
                let act = Clamp { lo: lo as f32, hi: hi as f32 };
                // In place when `x` is this op's alone (inference: the conv output it follows); in
                // training the autodiff graph keeps `x` for the backward pass.
                match x.try_storage_mut::<f32>() {
                    Some(xs) => {
                        forward_in_place(xs, d, &ch, act);
                        x
                    }
                    None => f32_tensor(forward(f32_slice(&x), d, &ch, act), shape),
                }
            }
            // Not f32: burn's generic kernels.
            None => {
                use burn::backend::ops::{FloatTensorOps, ModuleOps};
                let y = Flex::batch_norm_train(x, gamma, beta, epsilon).output;
                let y = if lo > f64::NEG_INFINITY { Flex::float_clamp_min(y, lo.into()) } else { y };
                if hi < f64::INFINITY { Flex::float_clamp_max(y, hi.into()) } else { y }
            }
        }
    }

    fn channel_stats(x: FloatTensor<Self>) -> FloatTensor<Self> {
        stats_tensor(&x)
    }
}

#[derive(Debug)]
struct BatchNormDirectBackward;

impl Backward<Flex, 3> for BatchNormDirectBackward {
    /// (x, γ, β, the forward pass's `[2, C]` statistics, ε and the clamp bounds).
    type State = (NodeId, NodeId, NodeId, FlexTensor, Norm);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, gamma_state, beta_state, stats, Norm { epsilon: eps, lo, hi }) = ops.state;
        let x = values(&checkpointer.retrieve_node_output::<FlexTensor>(x_state));
        let gamma = values(&checkpointer.retrieve_node_output::<FlexTensor>(gamma_state));
        let beta = values(&checkpointer.retrieve_node_output::<FlexTensor>(beta_state));
        let grad = values(&grad);
        let stats = values(&stats);
        let Some(d) = Dims::of(&x).filter(|d| f32_slice(&stats).len() == 2 * d.c) else { return };
        let ch = channels(f32_slice(&stats), f32_slice(&gamma), f32_slice(&beta), d.c, eps);
        let act = Clamp { lo: lo as f32, hi: hi as f32 };
        let (dx, dgamma, dbeta) = backward(f32_slice(&x), f32_slice(&gamma), f32_slice(&grad), d, &ch, act);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, f32_tensor(dx, x.layout().shape().clone()));
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, f32_tensor(dgamma, Shape::new([d.c])));
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, f32_tensor(dbeta, Shape::new([d.c])));
        }
    }
}

impl<C: CheckpointStrategy> BatchNormBackend for Autodiff<Flex, C> {
    fn batch_norm_train_direct(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        p: Norm,
    ) -> FloatTensor<Self> {
        let stats = stats.into_primitive();
        let run = |x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>| {
            Flex::batch_norm_train_direct(x.into_primitive(), gamma.into_primitive(), beta.into_primitive(), stats.clone(), p)
        };
        match BatchNormDirectBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let (xs, gs, bs) = (prep.checkpoint(&x), prep.checkpoint(&gamma), prep.checkpoint(&beta));
                let out = run(x, gamma, beta);
                prep.finish((xs, gs, bs, stats.clone(), p), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(run(x, gamma, beta)),
        }
    }

    fn channel_stats(x: FloatTensor<Self>) -> FloatTensor<Self> {
        // Statistics are constants to autodiff.
        FloatTensor::<Self>::new(stats_tensor(x.primitive()))
    }
}

/// ReLU6, `min(max(x, 0), 6)` (Sandler et al.), written as `relu(x) − relu(x − 6)`: the same function
/// (exactly for x ≤ 12, to an f32 rounding of 6 above), but built from burn's vectorised ReLU and its
/// backward, where `clamp` lowers to two compare + masked-fill passes whose branchy in-place loop took
/// ≈ 18 % of a MobileNet-v2 training step on the CPU backend. Gradient: 1 on (0, 6], 0 elsewhere.
pub fn relu6<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    use burn::tensor::activation::relu;
    relu(x.clone()) - relu(x - 6.0)
}

/// The activation that follows a batch norm, fused into its training kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// None (MobileNet-v2's linear bottleneck, ResNet's last BN of a block).
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// `min(max(x, 0), 6)` (MobileNet-v2).
    Relu6,
}

impl Activation {
    /// The clamp bounds `[lo, hi]`.
    pub(crate) fn bounds(self) -> (f64, f64) {
        match self {
            Self::Identity => (f64::NEG_INFINITY, f64::INFINITY),
            Self::Relu => (0.0, f64::INFINITY),
            Self::Relu6 => (0.0, 6.0),
        }
    }

    /// Applies the activation with burn's tensor ops.
    pub fn apply(self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Self::Identity => x,
            Self::Relu => burn::tensor::activation::relu(x),
            Self::Relu6 => relu6(x),
        }
    }
}

/// `bn.forward(x)`; see [`batch_norm_act`].
pub fn batch_norm(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    batch_norm_act(bn, x, Activation::Identity)
}

/// `act(bn.forward(x))`, with the training path (autodiff device, layer not frozen, `[N, C, H, W]` f32
/// on the CPU backend) on the direct kernels, the activation fused into them (its gradient mask is
/// recomputed from `x` in the backward pass instead of stored); the running statistics are updated
/// exactly as burn's layer does (`running ← (1 − momentum)·running + momentum·batch`, biased batch
/// variance). Elsewhere burn's layer, then [`Activation::apply`].
pub fn batch_norm_act(bn: &BatchNorm, x: Tensor<4>, act: Activation) -> Tensor<4> {
    use burn::backend::Dispatch;
    let device = x.device();
    if !is_flex(device.as_dispatch()) {
        return act.apply(bn.forward(x));
    }
    let c = bn.gamma.dims()[0];
    if !device.is_autodiff() {
        // Inference: the same one-pass kernel, normalising with the running statistics.
        if x.dims()[1] != c {
            return act.apply(bn.forward(x));
        }
        let running = Tensor::cat(vec![bn.running_mean.value_sync().reshape([1, c]), bn.running_var.value_sync().reshape([1, c])], 0);
        let (lo, hi) = act.bounds();
        return Tensor::from_dispatch(<Dispatch as BatchNormBackend>::batch_norm_train_direct(
            x.into_dispatch(),
            bn.gamma.val().into_dispatch(),
            bn.beta.val().into_dispatch(),
            running.into_dispatch(),
            Norm { epsilon: bn.epsilon, lo, hi },
        ));
    }
    if !bn.training.is_enabled() {
        return act.apply(bn.forward(x));
    }
    let st = Tensor::<2>::from_dispatch(<Dispatch as BatchNormBackend>::channel_stats(x.clone().detach().into_dispatch()));
    if st.dims() != [2, c] {
        return act.apply(bn.forward(x));
    }
    let (lo, hi) = act.bounds();
    let out = <Dispatch as BatchNormBackend>::batch_norm_train_direct(
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        st.clone().into_dispatch(),
        Norm { epsilon: bn.epsilon, lo, hi },
    );
    let mean = st.clone().narrow(0, 0, 1).reshape([c]);
    let var = st.narrow(0, 1, 1).reshape([c]);
    let running_mean = bn.running_mean.value_sync().to_device(&device);
    let running_var = bn.running_var.value_sync().to_device(&device);
    bn.running_mean.update(running_mean.mul_scalar(1.0 - bn.momentum).add(mean.mul_scalar(bn.momentum)).detach());
    bn.running_var.update(running_var.mul_scalar(1.0 - bn.momentum).add(var.mul_scalar(bn.momentum)).detach());
    // burn's `RunningState` keys updates by thread: `value_sync` on a thread without a pending update
    // of its own returns the value from before another thread's update, and the pending updates of
    // several threads are averaged at the next sync. Steps run on whichever rayon thread is free
    // (`on_cpu_pool`), so settle this update now, on this thread: the statistics follow one chain of
    // updates (and seeded runs stay reproducible) whichever threads run the steps.
    let _ = (bn.running_mean.value_sync(), bn.running_var.value_sync());
    Tensor::from_dispatch(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::BatchNormConfig;
    use burn::tensor::{Device, Distribution};

    fn max_abs<const D: usize>(t: Tensor<D>) -> f32 {
        t.abs().max().into_scalar()
    }

    #[test]
    fn equals_burns_batch_norm_forward_backward_and_running_stats() {
        let dev = Device::flex().autodiff();
        for act in [Activation::Identity, Activation::Relu, Activation::Relu6] {
            for &(n, c, h, w) in &[(4, 3, 5, 6), (1, 2, 1, 1), (3, 8, 4, 4), (2, 3, 9, 9)] {
                let mut ours = BatchNormConfig::new(c).init(&dev);
                let mut theirs = BatchNormConfig::new(c).init(&dev);
                // γ = 4 and β = 1 put outputs on both sides of ReLU6's bounds.
                for bn in [&mut ours, &mut theirs] {
                    bn.gamma = Param::from_tensor(Tensor::full([c], 4.0, &dev));
                    bn.beta = Param::from_tensor(Tensor::full([c], 1.0, &dev));
                }
                let x = Tensor::<4>::random([n, c, h, w], Distribution::Uniform(-2.0, 3.0), &dev).require_grad();
                let a = batch_norm_act(&ours, x.clone(), act);
                let b = act.apply(theirs.forward(x.clone()));
                let fd = max_abs(a.clone() - b.clone());
                assert!(fd < 1e-4, "forward {act:?} {n}×{c}×{h}×{w}: {fd}");
                let up = Tensor::<4>::random([n, c, h, w], Distribution::Uniform(-1.0, 1.0), &dev);
                let ga = (a * up.clone()).sum().backward();
                let gb = (b * up).sum().backward();
                let dx = max_abs(x.grad(&ga).unwrap() - x.grad(&gb).unwrap());
                let dg = max_abs(ours.gamma.grad(&ga).unwrap() - theirs.gamma.grad(&gb).unwrap());
                let db = max_abs(ours.beta.grad(&ga).unwrap() - theirs.beta.grad(&gb).unwrap());
                assert!(dx < 1e-3 && dg < 1e-3 && db < 1e-3, "gradients x {dx}, γ {dg}, β {db} for {act:?} {n}×{c}×{h}×{w}");
                // (`value_sync`: burn's layer leaves its update pending, ours settles it.)
                let rm = max_abs(ours.running_mean.value_sync() - theirs.running_mean.value_sync());
                let rv = max_abs(ours.running_var.value_sync() - theirs.running_var.value_sync());
                assert!(rm < 1e-5 && rv < 1e-4, "running stats differ: {rm} {rv}");
            }
        }
    }

    #[test]
    fn running_statistics_chain_across_the_threads_that_run_the_steps() {
        let dev = Device::flex().autodiff();
        let bn = BatchNormConfig::new(2).init(&dev);
        let batches: Vec<Tensor<4>> =
            (0..3).map(|i| Tensor::<4>::random([4, 2, 3, 3], Distribution::Uniform(-1.0 + i as f64, 2.0 + i as f64), &dev)).collect();
        // Each step on its own thread, as rayon's pool may schedule them.
        for x in &batches {
            std::thread::scope(|s| {
                s.spawn(|| batch_norm_act(&bn, x.clone(), Activation::Relu));
            });
        }
        // The same three updates chained by hand: running ← 0.9·running + 0.1·batch mean.
        let mut want = Tensor::<1>::zeros([2], &dev);
        for x in &batches {
            let mean = x.clone().swap_dims(0, 1).reshape([2, 36]).mean_dim(1).reshape([2]);
            want = want.mul_scalar(1.0 - bn.momentum) + mean.mul_scalar(bn.momentum);
        }
        let got = bn.running_mean.value_sync();
        let d = max_abs(got - want);
        assert!(d < 1e-5, "running mean is off the single chain by {d}");
    }

    #[test]
    fn inference_normalises_with_the_running_statistics_as_burns_layer() {
        let dev = Device::flex();
        let mut bn = BatchNormConfig::new(3).init(&dev);
        bn.gamma = Param::from_tensor(Tensor::from_floats([4.0, -2.0, 1.0], &dev));
        bn.beta = Param::from_tensor(Tensor::from_floats([1.0, 0.5, -0.5], &dev));
        bn.running_mean.update(Tensor::from_floats([0.3, -0.2, 0.0], &dev));
        bn.running_var.update(Tensor::from_floats([2.0, 0.5, 1e-3], &dev));
        // burn's layer reads `value()`, which sees an update only once it has been synced.
        let _ = (bn.running_mean.value_sync(), bn.running_var.value_sync());
        let x = Tensor::<4>::random([2, 3, 4, 5], Distribution::Uniform(-3.0, 3.0), &dev);
        let before = x.to_data();
        for act in [Activation::Identity, Activation::Relu, Activation::Relu6] {
            let want = act.apply(bn.forward(x.clone()));
            // `x` shared (a new output) and a fresh unshared copy (normalised in place).
            let shared = batch_norm_act(&bn, x.clone(), act);
            let own = batch_norm_act(&bn, Tensor::from_data(x.to_data(), &dev), act);
            for (what, y) in [("shared", shared), ("in place", own)] {
                let d = max_abs(y - want.clone());
                assert!(d < 1e-4, "{act:?} {what}: {d}");
            }
            assert_eq!(x.to_data(), before, "the shared input was written");
        }
    }

    #[test]
    fn relu6_is_clamp_with_its_gradient() {
        let dev = Device::flex().autodiff();
        let v = [-3.0f32, -0.0, 0.5, 5.99, 6.0, 7.0, 11.5, 12.0, 1e3];
        let x = Tensor::<1>::from_floats(v, &dev).require_grad();
        let y = relu6(x.clone());
        let got: Vec<f32> = y.clone().into_data().try_to_vec::<f32>().unwrap();
        for (g, x) in got.iter().zip(v) {
            let want = x.clamp(0.0, 6.0);
            let tol = if x > 12.0 { 1e-3 } else { 0.0 };
            assert!((g - want).abs() <= tol, "relu6({x}) = {g}, want {want}");
        }
        let grads = y.sum().backward();
        let gx: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        // At the kinks (measure zero) ReLU's convention applies: 0 at x = 0, 1 at x = 6.
        assert_eq!(gx, vec![0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    }
}

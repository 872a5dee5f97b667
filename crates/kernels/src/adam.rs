//! Adam (Kingma & Ba 2015), the paper's optimizer, with a one-pass update on burn's CPU backend.
//!
//! burn 0.22's `Adam` updates each parameter through about a dozen tensor ops (scale and add each
//! moment, square, bias corrections, root, divide, scale, subtract), each a pass over the parameter,
//! run serially on the training thread when the op is small and in parallel otherwise: ≈ 8 % of the
//! CPU time of a MobileNet-v2 step at 64 px, most of it with the other core idle. [`FusedAdam`] computes
//! the same update — burn's formula, operation for operation — in one parallel pass that reads the
//! parameter, its gradient and both moments and writes the three back in place. Its state is burn's
//! [`AdamState`], so checkpoints are burn's Adam records; on other devices (and other dtypes) it is
//! burn's `Adam`.

use burn::backend::flex::FlexTensor;
use burn::backend::{BackendTensor, DispatchAutodiffContext, DispatchTensor, DispatchTensorKind};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{Adam, AdamConfig, AdamState, AdaptiveMomentumState, ModuleOptimizer, Optimizer};
use burn::tensor::{DType, Device, Tensor};
use rayon::prelude::*;

use crate::flex_ext::{GRAIN, exact, f32_slice, f32_tensor};

/// Adam with burn's defaults for β₁ = 0.9, β₂ = 0.999 and the given ε (the paper trains with Adam;
/// TensorFlow's ε = 10⁻⁷ is our default), optional gradient-norm clipping; one pass per parameter on
/// the CPU backend.
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    fallback: Adam,
}

impl std::fmt::Debug for FusedAdam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedAdam").field("beta_1", &self.beta_1).field("beta_2", &self.beta_2).field("epsilon", &self.epsilon).finish()
    }
}

impl FusedAdam {
    /// β₁ = 0.9, β₂ = 0.999 and `epsilon`.
    pub fn new(epsilon: f32) -> Self {
        Self { beta_1: 0.9, beta_2: 0.999, epsilon, fallback: AdamConfig::new().with_epsilon(epsilon).build() }
    }
}

/// The optimizer the zoo's trainer uses: [`FusedAdam`] with `epsilon`, gradients clipped to `clip_norm` when set.
pub fn adam_optimizer(epsilon: f32, clip_norm: Option<f32>) -> ModuleOptimizer {
    let optim = ModuleOptimizer::from(FusedAdam::new(epsilon));
    match clip_norm {
        Some(c) => optim.with_grad_clipping(GradientClippingConfig::Norm(c).init()),
        None => optim,
    }
}

/// The f32 CPU tensor behind a plain (non-autodiff) tensor, if it is one.
fn flex_f32<const D: usize>(t: Tensor<D>) -> Option<FlexTensor> {
    match t.into_dispatch() {
        DispatchTensor { kind: DispatchTensorKind::Flex(BackendTensor::Float(f)), autodiff: DispatchAutodiffContext::Disabled }
            if f.dtype() == DType::F32 =>
        {
            Some(f)
        }
        _ => None,
    }
}

fn to_tensor<const D: usize>(f: FlexTensor) -> Tensor<D> {
    Tensor::from_dispatch(DispatchTensor {
        kind: DispatchTensorKind::Flex(BackendTensor::Float(f)),
        autodiff: DispatchAutodiffContext::Disabled,
    })
}

/// Whether one step's tensors are all f32 CPU tensors of one length, and the state not AMSGrad's.
fn fusable<const D: usize>(tensor: &Tensor<D>, grad: &Tensor<D>, state: Option<&AdamState<D>>) -> bool {
    let n = tensor.shape().num_elements();
    let ok = |t: &Tensor<D>| t.shape().num_elements() == n && flex_f32(t.clone()).is_some();
    ok(tensor)
        && ok(grad)
        && state.is_none_or(|s| s.momentum.max_moment_2.is_none() && ok(&s.momentum.moment_1) && ok(&s.momentum.moment_2))
}

/// The parts of one [`fusable`] update: parameter, gradient, both moments (zeros before the first
/// step, which gives burn's first-step formula exactly: `0·β + x = x`) and the step count.
fn parts<const D: usize>(
    tensor: Tensor<D>,
    grad: Tensor<D>,
    state: Option<AdamState<D>>,
) -> (FlexTensor, FlexTensor, FlexTensor, FlexTensor, usize) {
    let shape = tensor.shape();
    let zeros = || f32_tensor(vec![0.0; shape.num_elements()], shape.clone());
    // (`fusable` checked every tensor; the zeros are not reached.)
    let own = |t: Tensor<D>| flex_f32(t).map_or_else(zeros, exact);
    let (m1, m2, time) = match state {
        Some(s) => (own(s.momentum.moment_1), own(s.momentum.moment_2), s.momentum.time),
        None => (zeros(), zeros(), 0),
    };
    (own(tensor), own(grad), m1, m2, time)
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: f64,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        if !fusable(&tensor, &grad, state.as_ref()) {
            return self.fallback.step(lr, tensor, grad, state);
        }
        let (mut p, g, mut m1, mut m2, time) = parts(tensor, grad, state);
        let time = time + 1;
        let (b1, b2) = (self.beta_1, self.beta_2);
        // burn's formula: θ − lr · m·c / (√v + ε·√(1 − β₂ᵗ)), c = √(1 − β₂ᵗ) / (1 − β₁ᵗ).
        let bias2_sqrt = (1.0 - b2.powi(time as i32)).sqrt();
        let combined = bias2_sqrt / (1.0 - b1.powi(time as i32));
        let eps = self.epsilon * bias2_sqrt;
        let lr = lr as f32;
        let gs = f32_slice(&g);
        // In place: the parameter and the moments are normally this step's only owners (burn hands
        // them over by value), so `storage_mut` writes their buffers without a copy; a shared buffer
        // is copied first. New buffers for a large layer's three tensors were ≈ 250 MB of fresh
        // zero pages per 64 px step (FC 4,096 over a 2 × 2 × 1,280 feature map).
        let (ps, m1s, m2s) = (p.storage_mut::<f32>(), m1.storage_mut::<f32>(), m2.storage_mut::<f32>());
        let chunk = GRAIN;
        ps.par_chunks_mut(chunk).zip(m1s.par_chunks_mut(chunk).zip(m2s.par_chunks_mut(chunk))).zip(gs.par_chunks(chunk)).for_each(
            |((pc, (m1c, m2c)), gc)| {
                for (((pv, m1v), m2v), &gv) in pc.iter_mut().zip(m1c.iter_mut()).zip(m2c.iter_mut()).zip(gc) {
                    let m1 = *m1v * b1 + gv * (1.0 - b1);
                    let m2 = *m2v * b2 + gv * gv * (1.0 - b2);
                    *m1v = m1;
                    *m2v = m2;
                    *pv -= (m1 * combined / (m2.sqrt() + eps)) * lr;
                }
            },
        );
        let state = AdamState::new(AdaptiveMomentumState::new(time, to_tensor(m1), to_tensor(m2)));
        (to_tensor(p), Some(state))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        <Adam as Optimizer>::to_device(state, device)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn equals_burns_adam_over_several_steps() {
        let dev = Device::flex();
        let ours = FusedAdam::new(1e-7);
        let theirs = AdamConfig::new().with_epsilon(1e-7).build();
        // Longer than one rayon chunk, and a tiny one.
        for n in [40_000usize, 3] {
            let mut p1 = Tensor::<1>::random([n], Distribution::Uniform(-1.0, 1.0), &dev);
            let mut p2 = p1.clone();
            let (mut s1, mut s2) = (None, None);
            for step in 0..4 {
                let g = Tensor::<1>::random([n], Distribution::Uniform(-1.0, 1.0), &dev);
                let lr = 1e-3 * (step + 1) as f64;
                // A tensor sharing the parameter's buffer keeps its values (the update copies a shared
                // buffer and writes an unshared one in place).
                let kept = p1.clone();
                let kept_values = kept.to_data();
                let (a, sa) = ours.step(lr, p1, g.clone(), s1);
                assert_eq!(kept.to_data(), kept_values, "step {step}: a shared buffer was written");
                let (b, sb) = theirs.step(lr, p2, g, s2);
                let d: f32 = (a.clone() - b.clone()).abs().max().into_scalar();
                assert!(d < 1e-6, "step {step}, n {n}: parameters differ by {d}");
                let (ma, mb) = (sa.clone().unwrap().momentum, sb.clone().unwrap().momentum);
                assert_eq!(ma.time, mb.time);
                let dm: f32 = (ma.moment_2 - mb.moment_2).abs().max().into_scalar();
                assert!(dm < 1e-7, "second moments differ by {dm}");
                (p1, p2, s1, s2) = (a, b, sa, sb);
            }
        }
    }
}

//! Adam (Kingma & Ba 2015), the paper's optimizer, with a one-pass update on burn's CPU backend.
//!
//! burn 0.22's `Adam` updates each parameter through about a dozen tensor ops (scale and add each
//! moment, square, bias corrections, root, divide, scale, subtract), each a pass over the parameter,
//! run serially on the training thread when the op is small and in parallel otherwise: ≈ 8 % of the
//! CPU time of a MobileNet-v2 step at 64 px, most of it with the other core idle. [`FusedAdam`] computes
//! the same update — burn's formula, operation for operation — in one parallel pass that reads the
//! parameter, its gradient and both moments and writes the three new tensors. Its state is burn's
//! [`AdamState`], so checkpoints are burn's Adam records; on other devices (and other dtypes) it is
//! burn's `Adam`.

use burn::backend::flex::FlexTensor;
use burn::backend::{BackendTensor, DispatchAutodiffContext, DispatchTensor, DispatchTensorKind};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{Adam, AdamConfig, AdamState, AdaptiveMomentumState, ModuleOptimizer, Optimizer};
use burn::tensor::{DType, Device, Tensor};
use rayon::prelude::*;

use crate::flex_ext::{GRAIN, f32_slice, f32_tensor, par_zeros};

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

/// The optimizer `train` uses: [`FusedAdam`] with `epsilon`, gradients clipped to `clip_norm` when set.
pub fn adam_optimizer(epsilon: f32, clip_norm: Option<f32>) -> ModuleOptimizer {
    let optim = ModuleOptimizer::from(FusedAdam::new(epsilon));
    match clip_norm {
        Some(c) => optim.with_grad_clipping(GradientClippingConfig::Norm(c).init()),
        None => optim,
    }
}

/// The f32 CPU tensor behind a plain (non-autodiff) tensor, if it is one.
fn flex_f32<const D: usize>(t: &Tensor<D>) -> Option<FlexTensor> {
    match t.clone().into_dispatch() {
        DispatchTensor { kind: DispatchTensorKind::Flex(BackendTensor::Float(f)), autodiff: DispatchAutodiffContext::Disabled }
            if f.dtype() == DType::F32 =>
        {
            Some(f.to_contiguous())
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

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: f64,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let amsgrad = state.as_ref().is_some_and(|s| s.momentum.max_moment_2.is_some());
        let parts = (|| {
            let p = flex_f32(&tensor)?;
            let g = flex_f32(&grad)?;
            let moments = match &state {
                Some(s) => Some((flex_f32(&s.momentum.moment_1)?, flex_f32(&s.momentum.moment_2)?, s.momentum.time)),
                None => None,
            };
            Some((p, g, moments))
        })();
        let Some((p, g, moments)) = parts.filter(|(p, g, m)| {
            let n = f32_slice(p).len();
            !amsgrad && f32_slice(g).len() == n && m.as_ref().is_none_or(|(m1, m2, _)| f32_slice(m1).len() == n && f32_slice(m2).len() == n)
        }) else {
            return self.fallback.step(lr, tensor, grad, state);
        };
        let shape = p.layout().shape().clone();
        let time = moments.as_ref().map_or(0, |m| m.2) + 1;
        let (b1, b2) = (self.beta_1, self.beta_2);
        // burn's formula: θ − lr · m·c / (√v + ε·√(1 − β₂ᵗ)), c = √(1 − β₂ᵗ) / (1 − β₁ᵗ).
        let bias2_sqrt = (1.0 - b2.powi(time as i32)).sqrt();
        let combined = bias2_sqrt / (1.0 - b1.powi(time as i32));
        let eps = self.epsilon * bias2_sqrt;
        let lr = lr as f32;
        let (ps, gs) = (f32_slice(&p), f32_slice(&g));
        let n = ps.len();
        let (mut np, mut nm1, mut nm2) = (par_zeros(n), par_zeros(n), par_zeros(n));
        let update = |o: usize, (np, (nm1, nm2)): (&mut [f32], (&mut [f32], &mut [f32])), m: Option<(&[f32], &[f32])>| {
            let len = np.len();
            let (pc, gc) = (&ps[o..o + len], &gs[o..o + len]);
            for i in 0..len {
                let gv = gc[i];
                let (m1, m2) = match m {
                    Some((m1, m2)) => (m1[o + i] * b1 + gv * (1.0 - b1), m2[o + i] * b2 + gv * gv * (1.0 - b2)),
                    None => (gv * (1.0 - b1), gv * gv * (1.0 - b2)),
                };
                nm1[i] = m1;
                nm2[i] = m2;
                np[i] = pc[i] - (m1 * combined / (m2.sqrt() + eps)) * lr;
            }
        };
        let chunk = GRAIN;
        let m = moments.as_ref().map(|(m1, m2, _)| (f32_slice(m1), f32_slice(m2)));
        np.par_chunks_mut(chunk)
            .zip(nm1.par_chunks_mut(chunk).zip(nm2.par_chunks_mut(chunk)))
            .enumerate()
            .for_each(|(k, out)| update(k * chunk, out, m));
        let state = AdamState::new(AdaptiveMomentumState::new(
            time,
            to_tensor(f32_tensor(nm1, shape.clone())),
            to_tensor(f32_tensor(nm2, shape.clone())),
        ));
        (to_tensor(f32_tensor(np, shape)), Some(state))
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
                let (a, sa) = ours.step(lr, p1, g.clone(), s1);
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

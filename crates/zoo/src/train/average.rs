//! An exponential moving average of the weights ([`TrainConfig::weight_average`](super::TrainConfig::weight_average)):
//! after every step `w̄ ← d_t · w̄ + (1 − d_t) · w`, with `d_t = min(d, (1 + t) / (10 + t))` at step
//! `t` (0-based; the warm-up of TensorFlow's `ExponentialMovingAverage(num_updates = t)`, so the
//! average forgets its first, untrained weights within tens of steps). A fine-tune's average starts
//! at the trained weights it starts from and decays at `d` from the first step. Batch-norm running
//! statistics are averaged the same way, so the averaged network is a whole model.
//!
//! Beyond the paper (which keeps the last weights): the average of the last ≈ 1 / (1 − d) steps is
//! a point between the iterates that SGD noise scatters, so where a run ends, and so its test
//! figures, move less with the data order, dropout masks and the CPU's rounding.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

use crate::models::TrajectoryNet;

/// The decay at step `t` (0-based) for the configured decay `d`: `min(d, (1 + t) / (10 + t))` for a
/// network trained from its initial draw; `d` from the first step for a fine-tune (`fine_tune`),
/// whose average starts at the trained weights it starts from ([`starts_at_init`]).
pub(super) fn decay_at(decay: f64, t: u64, fine_tune: bool) -> f64 {
    if fine_tune {
        return decay;
    }
    let t = t as f64;
    decay.min((1.0 + t) / (10.0 + t))
}

/// Whether a run's average starts at its initial weights: a fine-tune's (`init_from`) are a trained
/// network, a good point to average from, so the average moves away from them at the decay's pace
/// (a 300-step fine-tune at d = 0.99 keeps 5 % of them); a fresh network's are a random draw, which
/// the warm-up forgets within tens of steps.
pub(super) fn starts_at_init(cfg: &super::TrainConfig) -> bool {
    cfg.weight_average.is_some() && cfg.init_from.is_some()
}

/// `average` moved towards `live` by one step of decay `d`: each float tensor (weights and
/// running statistics, paired in visiting order: both networks have one configuration) becomes
/// `d · average + (1 − d) · live`. `live` may be the training (autodiff) network; the result is
/// not.
pub(super) fn blend(average: TrajectoryNet, live: &TrajectoryNet, d: f64) -> TrajectoryNet {
    let mut collect = Collect(Vec::new());
    live.valid().visit(&mut collect);
    let mut mix = Mix { live: collect.0.into_iter(), d };
    average.map(&mut mix)
}

/// Every float tensor of a network, flattened, in visiting order.
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.val().flatten::<1>(0, D - 1));
    }
}

/// Replaces each float tensor `a` with `d · a + (1 − d) · w`, `w` being the next collected one
/// (exact at `d = 0` and `d = 1`).
struct Mix {
    live: std::vec::IntoIter<Tensor<1>>,
    d: f64,
}

impl ModuleMapper for Mix {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(w) = self.live.next() else {
            return param;
        };
        let d = self.d;
        param.map(|a| {
            let w: Tensor<D> = w.reshape(a.shape());
            a.mul_scalar(d) + w.mul_scalar(1.0 - d)
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// Every float of a network, in the visiting order `blend` pairs them in.
    fn floats(net: &TrajectoryNet) -> Vec<f32> {
        let mut all = Collect(Vec::new());
        net.visit(&mut all);
        all.0.into_iter().flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap()).collect()
    }

    #[test]
    fn the_decay_warms_up_then_holds() {
        assert_eq!(decay_at(0.999, 0, false), 0.1);
        assert_eq!(decay_at(0.999, 8, false), 0.5);
        assert!((decay_at(0.999, 1_000, false) - 1001.0 / 1010.0).abs() < 1e-12);
        assert_eq!(decay_at(0.9, 1_000, false), 0.9);
        // A fine-tune averages from its trained start at the decay itself.
        assert_eq!(decay_at(0.99, 0, true), 0.99);
        let ft = super::super::TrainConfig { weight_average: Some(0.99), init_from: Some("m".into()), ..Default::default() };
        assert!(starts_at_init(&ft));
        assert!(!starts_at_init(&super::super::TrainConfig { init_from: None, ..ft.clone() }));
        assert!(!starts_at_init(&super::super::TrainConfig { weight_average: None, ..ft }));
    }

    #[test]
    fn a_blend_moves_every_tensor_by_the_decay_and_keeps_the_shapes() {
        let dev = Device::flex();
        let cfg = crate::train::parallel::tests::mnv2_quarter(16);
        dev.seed(1);
        let a = cfg.init(&dev);
        dev.seed(2);
        let b = cfg.init(&dev);
        let (fa, fb) = (floats(&a), floats(&b));
        assert_eq!(fa.len(), fb.len());
        assert!(fa.iter().zip(&fb).any(|(x, y)| x != y), "two seeds give two networks");
        let m = blend(a.clone(), &b, 0.75);
        let fm = floats(&m);
        assert_eq!(fm.len(), fa.len());
        for ((x, y), z) in fa.iter().zip(&fb).zip(&fm) {
            let want = 0.75 * x + 0.25 * y;
            assert!((z - want).abs() <= 1e-6 * (1.0 + want.abs()), "{z} is not 0.75·{x} + 0.25·{y}");
        }
        // d = 0 is the live network itself, d = 1 leaves the average.
        let same = blend(m.clone(), &b, 0.0);
        assert_eq!(floats(&same), fb);
        let kept = blend(same, &a, 1.0);
        assert_eq!(floats(&kept), fb);
    }
}

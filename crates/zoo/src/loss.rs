//! The paper's two objectives (§3.2), in metres, averaged over the batch.

use burn::tensor::Tensor;

use crate::model::NetOutput;

/// Squared displacement errors d²_{i(j+h)}: `[N, H, 2]` predictions and targets → `[N, H]`.
pub fn squared_displacement(pred: Tensor<3>, target: Tensor<3>) -> Tensor<2> {
    let [n, h, _] = pred.dims();
    (pred - target).powi_scalar(2).sum_dim(2).reshape([n, h])
}

/// Eq. 2: L = (1/H) Σ_h d², averaged over the batch. Returns a one-element tensor.
pub fn mse_loss(pred: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    squared_displacement(pred, target).mean()
}

/// Eq. 5: L = Σ_h ( d² / (2σ̂²) + log σ̂ ), averaged over the batch. `sigma`: `[N, H]`, positive.
///
/// Stable for any σ̂ the network can produce: σ̂ ≥ σ_min (see [`crate::ModelConfig::sigma_min`]) keeps
/// 1/σ̂² bounded and log σ̂ finite, and σ̂ comes from a softplus that never overflows.
pub fn nll_loss(pred: Tensor<3>, sigma: Tensor<2>, target: Tensor<3>) -> Tensor<1> {
    let [n, _, _] = pred.dims();
    let d2 = squared_displacement(pred, target);
    let per_point = d2.div(sigma.clone().powi_scalar(2).mul_scalar(2.0)) + sigma.log();
    per_point.sum_dim(1).reshape([n]).mean()
}

/// The loss of a network output: Eq. 5 when it has σ̂, else Eq. 2.
pub fn loss(out: &NetOutput, target: Tensor<3>) -> Tensor<1> {
    match &out.sigma {
        Some(s) => nll_loss(out.xy.clone(), s.clone(), target),
        None => mse_loss(out.xy.clone(), target),
    }
}

/// Mean displacement error (metres, averaged over points and samples) — the validation metric.
pub fn mean_displacement(pred: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    squared_displacement(pred, target).sqrt().mean()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::model::softplus_stable;
    use burn::tensor::{Device, TensorData};

    fn t3(v: Vec<f32>, s: [usize; 3], d: &Device) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v, s), d)
    }

    fn scalar(t: Tensor<1>) -> f64 {
        t.into_data().try_to_vec::<f32>().unwrap()[0] as f64
    }

    #[test]
    fn eq2_matches_hand_computation() {
        let d = Device::flex();
        // Two samples, H = 2. Sample 0: errors (3,4) → 25 and (0,0) → 0; sample 1: (1,0) → 1 and (0,2) → 4.
        let pred = t3(vec![3.0, 4.0, 1.0, 1.0, 1.0, 0.0, 0.0, 2.0], [2, 2, 2], &d);
        let tgt = t3(vec![0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0], [2, 2, 2], &d);
        // (1/H) Σ d² per sample: 12.5 and 2.5; batch mean 7.5.
        assert!((scalar(mse_loss(pred.clone(), tgt.clone())) - 7.5).abs() < 1e-6);
        // Mean displacement: (5 + 0 + 1 + 2) / 4 = 2.
        assert!((scalar(mean_displacement(pred, tgt)) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn eq5_matches_hand_computation() {
        let d = Device::flex();
        let pred = t3(vec![3.0, 4.0, 0.0, 1.0], [1, 2, 2], &d);
        let tgt = t3(vec![0.0, 0.0, 0.0, 0.0], [1, 2, 2], &d);
        let sigma = Tensor::<2>::from_data(TensorData::new(vec![2.0f32, 0.5], [1, 2]), &d);
        // 25/(2·4) + ln 2 + 1/(2·0.25) + ln 0.5 = 3.125 + 2 + 0 = 5.125.
        assert!((scalar(nll_loss(pred, sigma, tgt)) - 5.125).abs() < 1e-5);
    }

    #[test]
    fn eq5_gradient_is_finite_for_tiny_and_huge_sigma() {
        let d = Device::flex().autodiff();
        for raw in [-1.0e4f32, -50.0, 0.0, 50.0, 1.0e4] {
            let s = Tensor::<2>::from_data(TensorData::new(vec![raw; 4], [2, 2]), &d).require_grad();
            let sigma = softplus_stable(s.clone()).mul_scalar(10.0).add_scalar(0.01);
            let pred = t3(vec![30.0, -40.0, 0.5, 0.0, 1e3, 1e3, 0.0, 0.0], [2, 2, 2], &d).require_grad();
            let tgt = t3(vec![0.0; 8], [2, 2, 2], &d);
            let l = nll_loss(pred.clone(), sigma, tgt);
            let lv = l.clone().into_data().try_to_vec::<f32>().unwrap()[0];
            assert!(lv.is_finite(), "loss {lv} at raw σ {raw}");
            let g = l.backward();
            for v in s
                .grad(&g)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
                .into_iter()
                .chain(pred.grad(&g).unwrap().into_data().try_to_vec::<f32>().unwrap())
            {
                assert!(v.is_finite(), "gradient {v} at raw σ {raw}");
            }
        }
    }
}

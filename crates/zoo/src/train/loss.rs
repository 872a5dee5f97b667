//! The paper's two objectives (§3.2), in metres, averaged over the batch, and the along/cross-track
//! Gaussian NLL of a model with two σ per step (beyond the paper, [`crate::SigmaKind::AlongCross`]).

use actorcast_scene::TANGENT_MIN_STEP_M;
use burn::tensor::{Tensor, TensorData};

use crate::error::ZooError;
use crate::models::NetOutput;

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

/// The predicted direction of travel `[N, H, 2]` (unit vectors, actor frame) of predictions `xy`
/// `[N, H, 2]`: the tangent from point h − 1 to point h (point −1 = the actor's origin); a tangent
/// shorter than [`TANGENT_MIN_STEP_M`] keeps the previous step's direction, the actor frame's x axis
/// before step 0. The same rule as [`actorcast_scene::travel_directions`] (tested to agree), so
/// training and evaluation decompose errors in the same directions.
///
/// Detached from the graph: the direction is the frame the σ are expressed in, not something the
/// positions should move for (with gradients through it, the network could lower the loss by turning
/// its tangents so errors fall into the larger σ).
pub fn travel_directions(xy: Tensor<3>) -> Tensor<3> {
    let [n, h, _] = xy.dims();
    let xy = xy.detach();
    let device = xy.device();
    let origin: Tensor<3> = Tensor::zeros([n, 1, 2], &device);
    let prev = if h > 1 { Tensor::cat(vec![origin.clone(), xy.clone().narrow(1, 0, h - 1)], 1) } else { origin };
    let d = xy - prev;
    let len = d.clone().powi_scalar(2).sum_dim(2).sqrt(); // [N, H, 1]
    let ok = len.clone().greater_equal_elem(TANGENT_MIN_STEP_M);
    let unit = d.div(len.clamp_min(TANGENT_MIN_STEP_M));
    let mut dir: Tensor<3> = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 1, 2]), &device).expand([n, 1, 2]);
    let mut dirs = Vec::with_capacity(h);
    for k in 0..h {
        let mask = ok.clone().narrow(1, k, 1).expand([n, 1, 2]);
        dir = dir.mask_where(mask, unit.clone().narrow(1, k, 1));
        dirs.push(dir.clone());
    }
    Tensor::cat(dirs, 1)
}

/// The residual `target − pred` split along and across `directions` (unit vectors, `[N, H, 2]`):
/// `[N, H, 2]` of (e_along, e_cross), signed as [`actorcast_scene::along_cross_error`].
pub fn along_cross_errors(pred: Tensor<3>, target: Tensor<3>, directions: Tensor<3>) -> Tensor<3> {
    let e = target - pred;
    let ex = e.clone().narrow(2, 0, 1);
    let ey = e.narrow(2, 1, 1);
    let ux = directions.clone().narrow(2, 0, 1);
    let uy = directions.narrow(2, 1, 1);
    let along = ex.clone() * ux.clone() + ey.clone() * uy.clone();
    let cross = ey * ux - ex * uy;
    Tensor::cat(vec![along, cross], 2)
}

/// The along/cross-track Gaussian NLL (beyond the paper): L = Σ_h [ e_a²/(2σ_a²) + e_c²/(2σ_c²) +
/// log σ_a + log σ_c ], averaged over the batch, with (e_a, e_c) the error along and across the
/// prediction's own direction of travel at step h ([`travel_directions`]). `sigma_along_cross`:
/// `[N, H, 2]` (σ_a, σ_c), positive. It is the 2-D Gaussian's −log density up to the constant log 2π;
/// with σ_a = σ_c = σ it is Eq. 5's d²/(2σ²) + 2 log σ. Stable as [`nll_loss`] (σ ≥ σ_min from a
/// softplus that never overflows).
pub fn along_cross_nll_loss(pred: Tensor<3>, sigma_along_cross: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    let [n, _, _] = pred.dims();
    let dirs = travel_directions(pred.clone());
    let e = along_cross_errors(pred, target, dirs);
    let per = e.powi_scalar(2).div(sigma_along_cross.clone().powi_scalar(2).mul_scalar(2.0)) + sigma_along_cross.log();
    per.sum_dims(&[1, 2]).reshape([n]).mean()
}

/// The loss of a network output: the along/cross-track NLL when it has along/cross σ, Eq. 5 when it
/// has σ̂, else Eq. 2.
pub fn loss(out: &NetOutput, target: Tensor<3>) -> Tensor<1> {
    match (&out.sigma_along_cross, &out.sigma) {
        (Some(ac), _) => along_cross_nll_loss(out.xy.clone(), ac.clone(), target),
        (None, Some(s)) => nll_loss(out.xy.clone(), s.clone(), target),
        (None, None) => mse_loss(out.xy.clone(), target),
    }
}

/// Mean displacement error (metres, averaged over points and samples) — the validation metric.
pub fn mean_displacement(pred: Tensor<3>, target: Tensor<3>) -> Tensor<1> {
    squared_displacement(pred, target).sqrt().mean()
}

/// The value of a one-element loss tensor, read back to the host.
pub(crate) fn scalar(t: Tensor<1>) -> Result<f64, ZooError> {
    let v = t.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?;
    v.first().map(|&x| x as f64).ok_or_else(|| ZooError::Output("empty loss tensor".into()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::models::trajectory::softplus_stable;
    use burn::tensor::{Device, TensorData};

    fn t3(v: Vec<f32>, s: [usize; 3], d: &Device) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v, s), d)
    }

    fn scalar(t: Tensor<1>) -> f64 {
        super::scalar(t).unwrap()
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

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn along_cross_nll_matches_hand_computation() {
        let d = Device::flex();
        // One sample, H = 2. Step 0 predicted at (2, 0): tangent +x; truth (3, 4) → e = (1, 4):
        // along 1, cross 4. Step 1 predicted at (2, 2): tangent +y; truth (1, 2) → e = (−1, 0):
        // along 0, cross +1 (left of +y is −x).
        let pred = t3(vec![2.0, 0.0, 2.0, 2.0], [1, 2, 2], &d);
        let tgt = t3(vec![3.0, 4.0, 1.0, 2.0], [1, 2, 2], &d);
        let dirs = travel_directions(pred.clone());
        assert_eq!(values(dirs.clone()), vec![1.0, 0.0, 0.0, 1.0]);
        assert_eq!(values(along_cross_errors(pred.clone(), tgt.clone(), dirs)), vec![1.0, 4.0, 0.0, 1.0]);
        // σ = (1, 2) at step 0, (0.5, 1) at step 1:
        // 1/2 + 16/8 + ln 1 + ln 2 + 0 + 1/2 + ln 0.5 + ln 1 = 3.
        let sig = t3(vec![1.0, 2.0, 0.5, 1.0], [1, 2, 2], &d);
        assert!((scalar(along_cross_nll_loss(pred.clone(), sig, tgt.clone())) - 3.0).abs() < 1e-5);
        // Equal σ: d²/(2σ²) + 2 ln σ per step, i.e. Eq. 5 plus Σ ln σ.
        let sig = t3(vec![2.0, 2.0, 0.5, 0.5], [1, 2, 2], &d);
        let iso = Tensor::<2>::from_data(TensorData::new(vec![2.0f32, 0.5], [1, 2]), &d);
        let want = scalar(nll_loss(pred.clone(), iso, tgt.clone())) + (2.0f64).ln() + (0.5f64).ln();
        assert!((scalar(along_cross_nll_loss(pred, sig, tgt)) - want).abs() < 1e-5);
    }

    #[test]
    fn tensor_directions_agree_with_the_scene_rule() {
        let d = Device::flex();
        // Sample 0: ahead, left, a degenerate 1 cm step (keeps +y), back; sample 1: stopped (x axis).
        let pts = [[1.0, 0.0], [1.0, 1.0], [1.01, 1.0], [0.0, 1.0], [0.0, 0.0], [0.01, 0.0], [0.02, 0.03], [3.0, 4.0]];
        let flat: Vec<f32> = pts.iter().flat_map(|p| [p[0] as f32, p[1] as f32]).collect();
        let got = values(travel_directions(t3(flat, [2, 4, 2], &d)));
        for i in 0..2 {
            let points: Vec<actorcast_scene::DVec2> =
                pts[i * 4..(i + 1) * 4].iter().map(|p| actorcast_scene::DVec2::new(p[0], p[1])).collect();
            for (h, u) in actorcast_scene::travel_directions(&points).iter().enumerate() {
                let k = (i * 4 + h) * 2;
                assert!(
                    (got[k] as f64 - u.x).abs() < 1e-5 && (got[k + 1] as f64 - u.y).abs() < 1e-5,
                    "sample {i} step {h}: {got:?} vs {u}"
                );
            }
        }
        // H = 1 works too.
        assert_eq!(values(travel_directions(t3(vec![0.0, 2.0], [1, 1, 2], &d))), vec![0.0, 1.0]);
    }

    #[test]
    fn along_cross_gradient_is_finite_and_skips_the_direction() {
        let d = Device::flex().autodiff();
        for raw in [-1.0e4f32, 0.0, 1.0e4] {
            let s = Tensor::<3>::from_data(TensorData::new(vec![raw; 8], [2, 2, 2]), &d).require_grad();
            let sigma = softplus_stable(s.clone()).mul_scalar(10.0).add_scalar(0.01);
            let pred = t3(vec![30.0, -40.0, 0.5, 0.0, 1e3, 1e3, 0.0, 0.0], [2, 2, 2], &d).require_grad();
            let l = along_cross_nll_loss(pred.clone(), sigma, t3(vec![0.0; 8], [2, 2, 2], &d));
            assert!(scalar(l.clone()).is_finite(), "loss at raw σ {raw}");
            let g = l.backward();
            for v in values(s.grad(&g).unwrap()).into_iter().chain(values(pred.grad(&g).unwrap())) {
                assert!(v.is_finite(), "gradient {v} at raw σ {raw}");
            }
        }
        // With the direction detached, ∂L/∂pred = −(e_a u / σ_a² + e_c n / σ_c²): one step at (1, 0)
        // (tangent +x), truth (0, 1), σ = (1, 2): e = (−1, 1) → e_a = −1, e_c = 1 → gradient (1, −0.25).
        let pred = t3(vec![1.0, 0.0], [1, 1, 2], &d).require_grad();
        let sig = t3(vec![1.0, 2.0], [1, 1, 2], &d);
        let g = along_cross_nll_loss(pred.clone(), sig, t3(vec![0.0, 1.0], [1, 1, 2], &d)).backward();
        let gp = values(pred.grad(&g).unwrap());
        assert!((gp[0] - 1.0).abs() < 1e-5 && (gp[1] + 0.25).abs() < 1e-5, "{gp:?}");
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

//! A batch's predictions as plain numbers ([`BatchPrediction`]): what the burn forward
//! ([`TrainedModel`](crate::TrainedModel)) and the host head beside the folded CNN both return.

use actorcast_scene::{AlongCrossSigma, DVec2, Prediction};

/// Predictions of a batch as plain numbers, metres, actor frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchPrediction {
    /// Samples N.
    pub len: usize,
    /// Horizon H.
    pub horizon: usize,
    /// `[N, H, 2]` positions.
    pub xy: Vec<f32>,
    /// `[N, H]` σ̂ (Eq. 5 models; the radial-equivalent scale for models with along/cross σ).
    pub sigma: Option<Vec<f32>>,
    /// `[N, H, 2]` (σ_along, σ_cross) along / across each prediction's own direction of travel
    /// (models with [`crate::SigmaKind::AlongCross`]).
    pub sigma_along_cross: Option<Vec<f32>>,
}

impl BatchPrediction {
    /// Point `h` of sample `i`.
    pub fn point(&self, i: usize, h: usize) -> DVec2 {
        let k = (i * self.horizon + h) * 2;
        DVec2::new(self.xy[k] as f64, self.xy[k + 1] as f64)
    }

    /// The shared [`Prediction`] of sample `i`. With along/cross σ, `sigma` is their radial-equivalent
    /// scale computed in `f64` ([`Prediction::with_along_cross`]), so the two always agree exactly.
    pub fn prediction(&self, i: usize) -> Prediction {
        let h = self.horizon;
        let points = (0..h).map(|t| self.point(i, t)).collect();
        match &self.sigma_along_cross {
            Some(ac) => Prediction::with_along_cross(
                points,
                ac[i * h * 2..(i + 1) * h * 2]
                    .chunks_exact(2)
                    .map(|c| AlongCrossSigma { along: c[0] as f64, cross: c[1] as f64 })
                    .collect(),
            ),
            None => Prediction::new(points, self.sigma.as_ref().map(|s| s[i * h..(i + 1) * h].iter().map(|&v| v as f64).collect())),
        }
    }
}

//! Inference: a saved model loaded without the training code ([`trained`]: `model.json` +
//! `weights.bpk` + an optional σ̂ calibration, implementing `actorcast_scene::Predictor`), the §4 case
//! studies ([`analysis`]: MC dropout, occlusion sensitivity), and with feature `wgpu` rasters written
//! straight into the input tensor on the device ([`gpu`]).

pub mod analysis;
mod fused;
mod fused_head;
#[cfg(feature = "wgpu")]
pub mod gpu;
mod map_cache;
mod prediction;
pub(crate) mod trained;

pub use analysis::{
    MC_DROPOUT_SEED, McDropout, OcclusionMap, add_epistemic, mc_dropout, mc_dropout_seeded, occlusion_sensitivity,
    predict_total_uncertainty, render_occlusion_png,
};
pub use prediction::BatchPrediction;
pub use trained::TrainedModel;

//! Reliability diagrams (Fig. 4): the counts, the diagram and its calibration error are
//! `actorcast_scene`'s, the one implementation the σ̂ fits use too; this crate adds the default levels.

pub use actorcast_scene::{ReliabilityCounts, ReliabilityDiagram, half_normal_quantile};

/// The default confidence levels of a diagram: p = 0.05, 0.10, …, 0.95 (19 levels,
/// [`actorcast_scene::calibration_levels`]).
pub fn default_levels() -> Vec<f64> {
    actorcast_scene::calibration_levels().to_vec()
}

//! # actorcast-metrics
//!
//! The paper's evaluation (Djuric et al. 2020, §4 Results): the metrics of Table 1, the reliability
//! diagrams of Fig. 4, the time × horizon error heatmaps of Fig. 5 and the error-vs-horizon curves of
//! Fig. 6, with confidence intervals so that two methods' difference can be judged.
//!
//! * [`step_errors`] / [`sample_errors`]: displacement error d_{i(j+h)} (Eq. 1) and its along-track /
//!   cross-track components (Gong et al. 2004) per horizon step.
//! * [`Evaluation`]: accumulates per-method, per-sample errors over any number of scenes
//!   ([`Evaluation::evaluate`]), then [`Evaluation::report`] gives a [`MetricsReport`] (per method,
//!   per horizon, with bootstrap intervals; paired bootstrap for differences) that
//!   [`MetricsReport::write_json`] saves as `metrics.json` (atomic write).
//! * [`ReliabilityDiagram`]: the fraction of observed displacement errors within the half-normal
//!   p-quantile of the predicted σ̂ (Eq. 4), per confidence level p; [`ReliabilityDiagram::calibration_error`].
//! * [`CalibrationStats`]: streaming per-step calibration error, half-normal NLL, sharpness (mean σ̂)
//!   and 68 % / 95 % coverage; [`CalibrationReport`], [`calibration_table_markdown`].
//! * [`WomdMetrics`]: the Waymo Open Motion metrics for k = 1 (minADE, minFDE, miss rate at 2 Hz,
//!   speed-scaled lateral / longitudinal thresholds), restricted by an [`ActorSelection`];
//!   [`WomdReport`], [`womd_table_markdown`].
//! * [`ErrorHeatmap`]: one actor through an event (Fig. 5).
//! * [`plot_error_vs_horizon`], [`plot_reliability`], [`plot_reliability_panels`],
//!   [`plot_calibration_vs_horizon`], [`plot_heatmap`]: PNG + SVG figures (`plotters`,
//!   with an embedded DejaVu Sans font so text renders without system fonts).

mod bootstrap;
mod calibration;
mod directional;
mod error;
mod errors;
mod evaluation;
mod heatmap;
mod plot;
mod reliability;
mod womd;

pub use bootstrap::{BootstrapConfig, Interval, bootstrap_mean, bootstrap_means, normal_interval};
pub use calibration::{
    COVERAGE_68, COVERAGE_95, CalibrationReport, CalibrationStats, CalibrationStepStats, CalibrationSummary, calibration_table_markdown,
    half_normal_nll,
};
pub use directional::{AlongCrossReport, AlongCrossStats, SigmaSource, along_cross_sigmas, along_cross_table_markdown};
pub use error::MetricsError;
pub use errors::{ErrorKind, SampleErrors, StepErrors, sample_errors, step_errors};
pub use evaluation::{EvalConfig, Evaluation, HorizonMetrics, MethodMetrics, MetricsReport, PairedDifference};
pub use heatmap::ErrorHeatmap;
pub use plot::{
    HeatmapKind, PlotFiles, plot_calibration_vs_horizon, plot_error_vs_horizon, plot_heatmap, plot_reliability, plot_reliability_panels,
};
pub use reliability::{ReliabilityCounts, ReliabilityDiagram, default_levels, half_normal_quantile};
pub use womd::{
    ActorSelection, MissThresholds, SelectionKind, SelectionSummary, WomdConfig, WomdMetrics, WomdObjectMetrics, WomdReport,
    WomdStepConfig, WomdStepMetrics, lateral_longitudinal, womd_table_markdown,
};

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
//! * [`ErrorHeatmap`]: one actor through an event (Fig. 5).
//! * [`plot_error_vs_horizon`], [`plot_reliability`], [`plot_heatmap`]: PNG + SVG figures (`plotters`,
//!   with an embedded DejaVu Sans font so text renders without system fonts).

mod bootstrap;
mod error;
mod errors;
mod evaluation;
mod heatmap;
mod io;
mod plot;
mod reliability;

pub use bootstrap::{BootstrapConfig, Interval, bootstrap_mean, bootstrap_means, normal_interval};
pub use error::MetricsError;
pub use errors::{ErrorKind, SampleErrors, StepErrors, sample_errors, step_errors};
pub use evaluation::{EvalConfig, Evaluation, HorizonMetrics, MethodMetrics, MetricsReport, PairedDifference};
pub use heatmap::ErrorHeatmap;
pub use io::write_atomic;
pub use plot::{HeatmapKind, PlotFiles, plot_error_vs_horizon, plot_heatmap, plot_reliability};
pub use reliability::{ReliabilityCounts, ReliabilityDiagram, default_levels, half_normal_quantile};

//! Step 4: evaluation and the report people read: `metrics.json`, Table 1 with the paper's numbers
//! beside ours, reliability diagrams (Fig. 4), error vs horizon (Fig. 6), case studies (Fig. 3's four
//! columns), a time × horizon heatmap (Fig. 5), an MCAP log with predictions and the run's facts.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocDiagnostics, LaneAssocMode, LinearBaseline};
use actorcast_logs::PredictionSet;
use actorcast_metrics::{
    ActorSelection, AlongCrossReport, AlongCrossStats, BootstrapConfig, CalibrationReport, CalibrationStats, ErrorHeatmap, ErrorKind,
    EvalConfig, Evaluation, HeatmapKind, MetricsReport, SigmaSource,
};
use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget, draw_trajectory, planar_to_png};
use actorcast_scene::{DVec2, Prediction, Predictor, Sample, SampleConfig, Scene, extract_samples};
use actorcast_zoo::TrainedModel;
use anyhow::Context as _;

use super::cache::write_atomic;
use super::data::{Part, Split, write_log};
use super::presets::Preset;
use super::{AllPredictions, TrainedSpec, scene_samples};

/// Everything the report needs.
pub struct Context<'a> {
    /// Run folder.
    pub run_dir: &'a Path,
    /// The preset.
    pub preset: &'a Preset,
    /// Seed.
    pub seed: u64,
    /// Scene split.
    pub split: &'a Split,
    /// Where the scenes came from: `simulated`, or `real (N WOMD, M AV2, …)`.
    pub source: String,
    /// Training part.
    pub train: &'a Part,
    /// Validation part.
    pub val: &'a Part,
    /// Test part.
    pub test: &'a Part,
    /// Methods, baselines first, in table order.
    pub methods: &'a [Box<dyn Predictor>],
    /// `[method][test scene]` predictions.
    pub preds: &'a AllPredictions,
    /// The trained models, in preset order.
    pub models: &'a [Arc<TrainedModel>],
    /// Index (into `models`) of the model the ordering line and case studies use: see [`super::best_model`].
    pub best: usize,
    /// Training facts per model.
    pub trained: &'a [TrainedSpec],
    /// Step log `(name, seconds, ran)`.
    pub steps: &'a [(String, f64, bool)],
    /// When the pipeline started.
    pub started: Instant,
}

/// Table 1 of the paper: (method, displacement, along-track, cross-track), metres.
#[allow(clippy::approx_constant)] // 3.14 m is the paper's number, not π.
const PAPER_TABLE: &[(&str, f64, f64, f64)] = &[
    ("UKF", 1.46, 1.21, 0.57),
    ("Linear", 1.19, 1.03, 0.43),
    ("Lane-assoc", 1.09, 1.09, 0.19),
    ("AlexNet (Eq. 2, no state, no fading)", 3.14, 3.11, 0.35),
    ("AlexNet (Eq. 2, no state)", 1.24, 1.23, 0.22),
    ("AlexNet (Eq. 2, no fading)", 0.97, 0.94, 0.21),
    ("AlexNet (Eq. 2)", 0.86, 0.83, 0.20),
    ("VGG-19 (Eq. 2)", 0.77, 0.75, 0.19),
    ("ResNet-50 (Eq. 2)", 0.76, 0.74, 0.18),
    ("MobileNet-v2 (Eq. 2)", 0.73, 0.70, 0.18),
    ("MobileNet-v2 (Eq. 5)", 0.71, 0.68, 0.18),
    ("MobileNet-v2 LSTM (Eq. 5)", 0.62, 0.60, 0.14),
];

/// The paper's row for one of our methods: width multipliers are dropped; the oracle lane-assoc
/// is the paper's Lane-assoc (it reports the best candidate); our Eq. 2 LSTM has no paper row.
fn paper_row(method: &str) -> Option<(f64, f64, f64)> {
    let key = if method == "Lane-assoc (oracle)" {
        "Lane-assoc".to_string()
    } else if method == "Lane-assoc" {
        return None;
    } else {
        // "MobileNet-v2 ×0.5 LSTM (Eq. 5)" → "MobileNet-v2 LSTM (Eq. 5)".
        let mut parts: Vec<&str> = method.split(' ').filter(|p| !p.starts_with('×')).collect();
        parts.dedup();
        parts.join(" ")
    };
    PAPER_TABLE.iter().find(|(n, ..)| *n == key).map(|&(_, d, a, c)| (d, a, c))
}

fn fmt_interval(i: &actorcast_metrics::Interval) -> String {
    format!("{:.3} [{:.3}, {:.3}]", i.mean, i.lo, i.hi)
}

/// Runs the evaluation and writes every artefact of the report.
pub fn write(ctx: &Context) -> anyhow::Result<()> {
    let t_eval = Instant::now();
    let dir = ctx.run_dir;
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots).with_context(|| format!("creating {}", plots.display()))?;

    // Metrics over identical samples for every method.
    let cfg = EvalConfig {
        bootstrap: BootstrapConfig { resamples: ctx.preset.bootstrap_resamples, seed: ctx.seed, ..BootstrapConfig::default() },
        ..EvalConfig::default()
    };
    let mut eval = Evaluation::new(cfg)?;
    for (mi, m) in ctx.methods.iter().enumerate() {
        for si in 0..ctx.test.scenes.len() {
            let samples = scene_samples(ctx.test, si);
            if !samples.is_empty() {
                // WOMD metrics on the scene's `tracks_to_predict` when it has them, else on every
                // moving vehicle; Table 1 uses every sample either way.
                let selection = ActorSelection::for_scene(&ctx.test.scenes[si].meta);
                eval.evaluate_selected(m.name(), &samples, &ctx.preds[mi][si], &selection)?;
            }
        }
    }
    let metrics = eval.report()?;
    metrics.write_json(&dir.join("metrics.json"))?;
    let raw = raw_calibration(ctx)?;
    let total = total_calibration(ctx)?;
    add_calibration_variants(&dir.join("metrics.json"), &raw, total.as_ref())?;
    let raw_ac = raw_along_cross(ctx)?;
    add_along_cross_raw(&dir.join("metrics.json"), &raw_ac)?;

    let mut md = String::new();
    let best = ctx.models.get(ctx.best).map(|m| m.name().to_string()).unwrap_or_default();
    writeln!(md, "# actorcast report: preset `{:?}`, seed {}\n", ctx.preset.name, ctx.seed)?;
    writeln!(
        md,
        "Djuric et al. (WACV 2020) §4 on our data: every method predicts the same {} test samples ({} scenes) \
         H = 30 steps (3 s at 10 Hz) ahead. Intervals are 95 % bootstrap intervals of the mean over samples. \
         Machine-readable numbers: [`metrics.json`](metrics.json).\n",
        ctx.test.samples.len(),
        ctx.test.scenes.len()
    )?;

    // Table 1.
    writeln!(md, "## Table 1: average prediction errors (m)\n")?;
    writeln!(md, "| Method | Raster | State | Loss | Displacement | Along-track | Cross-track | Paper (D / A / C) |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|")?;
    for m in &metrics.methods {
        let spec = ctx.trained.iter().find(|t| t.spec.method_name() == m.name);
        let (raster, state, loss) = match spec {
            Some(t) => (
                t.spec.raster_label().to_string(),
                if t.spec.model.use_state { "yes" } else { "no" },
                if t.spec.model.along_cross() { "along/cross NLL".to_string() } else { t.spec.model.loss.equation().to_string() },
            ),
            None => ("–".to_string(), "yes", if m.name == "Linear" { "Eq. 2".to_string() } else { "–".to_string() }),
        };
        let paper = paper_row(&m.name).map(|(d, a, c)| format!("{d:.2} / {a:.2} / {c:.2}")).unwrap_or_else(|| "–".into());
        writeln!(
            md,
            "| {} | {raster} | {state} | {loss} | {} | {} | {} | {paper} |",
            m.name,
            fmt_interval(&m.displacement),
            fmt_interval(&m.along_track),
            fmt_interval(&m.cross_track)
        )?;
    }
    writeln!(md)?;
    writeln!(
        md,
        "Lane-assoc is our honest lane follower (best-aligned nearest lane); *Lane-assoc (oracle)* picks, like the \
         paper's Lane-assoc, the candidate path closest to the ground truth, so it sees the future. Both follow the \
         lane with Pure Pursuit for the distance the fitted linear model predicts (the paper names no speed model); \
         *Lane-assoc (constant speed)* holds the tracked speed instead.\n"
    )?;
    ordering_section(&mut md, &metrics, &best)?;

    // Error vs horizon (Fig. 6) and reliability (Fig. 4).
    writeln!(md, "## Error vs horizon (Fig. 6)\n")?;
    for kind in ErrorKind::ALL {
        let stem = plots.join(format!("horizon_{}", kind.label().to_lowercase().replace('-', "_")));
        let files = actorcast_metrics::plot_error_vs_horizon(&metrics, kind, &format!("{} error vs horizon", kind.label()), &stem)?;
        writeln!(md, "![{} vs horizon]({})", kind.label(), rel(dir, &files.png))?;
    }
    writeln!(md)?;
    writeln!(md, "## Reliability of the predicted σ (Fig. 4)\n")?;
    writeln!(
        md,
        "For each confidence level p, the share of observed displacement errors within the half-normal p-quantile of σ̂ (the diagonal is perfect calibration).\n"
    )?;
    let uncertain: Vec<&str> = metrics.methods.iter().filter(|m| m.calibration_error.is_some()).map(|m| m.name.as_str()).collect();
    if uncertain.is_empty() {
        writeln!(md, "No method of this preset predicts σ.\n")?;
    }
    for (h, label) in [(10usize, "1 s"), (30, "3 s")] {
        let diagrams: Vec<(String, actorcast_metrics::ReliabilityDiagram)> =
            uncertain.iter().filter_map(|n| eval.reliability(n, h).map(|d| (n.to_string(), d))).collect();
        if diagrams.is_empty() {
            continue;
        }
        let curves: Vec<(&str, &actorcast_metrics::ReliabilityDiagram)> = diagrams.iter().map(|(n, d)| (n.as_str(), d)).collect();
        let files = actorcast_metrics::plot_reliability(
            &curves,
            &format!("Reliability at {label}"),
            &plots.join(format!("reliability_{}s", h / 10)),
        )?;
        writeln!(md, "![reliability at {label}]({})\n", rel(dir, &files.png))?;
        for (n, d) in &diagrams {
            writeln!(md, "- {n} at {label}: calibration error {:.3}", d.calibration_error())?;
        }
        writeln!(md)?;
    }
    for m in &metrics.methods {
        if let Some(c) = m.calibration_error {
            writeln!(md, "- {}: calibration error averaged over all 30 horizons {c:.3}", m.name)?;
        }
    }
    writeln!(md)?;
    calibration_section(ctx, &mut md, &eval, &metrics, &raw, total.as_ref(), &plots)?;
    along_cross_section(ctx, &mut md, &metrics, &raw_ac, &plots)?;
    womd_section(ctx, &mut md, &metrics)?;
    lane_section(ctx, &mut md)?;
    let eval_secs = t_eval.elapsed().as_secs_f64();

    // Case studies, heatmap, log.
    let t_cases = Instant::now();
    if let Some(model) = ctx.models.get(ctx.best) {
        case_studies(ctx, model, &mut md)?;
        heatmap_section(ctx, model, &mut md)?;
    }
    prediction_log(ctx, &mut md)?;
    let case_secs = t_cases.elapsed().as_secs_f64();

    facts_section(ctx, &mut md, eval_secs, case_secs)?;
    write_atomic(&dir.join("report.md"), md.as_bytes())?;
    Ok(())
}

/// The raw-σ̂ calibration (before the model's recalibration) of every model that has a calibration:
/// `(method name, raw report)`, on the test samples.
fn raw_calibration(ctx: &Context) -> anyhow::Result<Vec<(String, CalibrationStats, CalibrationReport)>> {
    let mut out = Vec::new();
    for m in ctx.models.iter().filter(|m| m.calibration().is_some()) {
        let mut stats = CalibrationStats::with_defaults();
        for (si, scene) in ctx.test.scenes.iter().enumerate() {
            let samples = scene_samples(ctx.test, si);
            if samples.is_empty() {
                continue;
            }
            let p = m.predict_raw(scene, &samples).with_context(|| format!("{} (raw σ̂) on scene {}", m.name(), scene.id))?;
            stats.add_all(&samples, &p)?;
        }
        let report = stats.report(0.95);
        out.push((m.name().to_string(), stats, report));
    }
    Ok(out)
}

/// The raw per-direction calibration (before recalibration) of every model with along/cross-track σ
/// and a calibration, on the test samples.
fn raw_along_cross(ctx: &Context) -> anyhow::Result<Vec<(String, AlongCrossReport)>> {
    let mut out = Vec::new();
    for m in ctx.models.iter().filter(|m| m.calibration().is_some() && m.config().along_cross()) {
        let mut stats = AlongCrossStats::with_defaults();
        for (si, scene) in ctx.test.scenes.iter().enumerate() {
            let samples = scene_samples(ctx.test, si);
            if samples.is_empty() {
                continue;
            }
            let p = m.predict_raw(scene, &samples).with_context(|| format!("{} (raw σ) on scene {}", m.name(), scene.id))?;
            stats.add_all(&samples, &p)?;
        }
        if let Some(r) = stats.report(0.95, &[10, 30]) {
            out.push((m.name().to_string(), r));
        }
    }
    Ok(out)
}

/// Adds each along/cross model's raw per-direction calibration to `metrics.json` as `along_cross_raw`.
fn add_along_cross_raw(path: &Path, raw: &[(String, AlongCrossReport)]) -> anyhow::Result<()> {
    if raw.is_empty() {
        return Ok(());
    }
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(path)?).with_context(|| format!("parsing {}", path.display()))?;
    if let Some(methods) = v.get_mut("methods").and_then(|m| m.as_array_mut()) {
        for m in methods {
            let name = m.get("name").and_then(|n| n.as_str()).unwrap_or_default().to_string();
            if let (Some(obj), Some((_, r))) = (m.as_object_mut(), raw.iter().find(|(n, _)| *n == name)) {
                obj.insert("along_cross_raw".into(), serde_json::to_value(r)?);
            }
        }
    }
    write_atomic(path, &serde_json::to_vec_pretty(&v)?)
}

/// Along/cross-track σ (beyond the paper): per-direction calibration of the models that predict it
/// (raw and recalibrated), beside the judged isotropic Eq. 5 model read as σ̂/√2 per direction, with
/// their reliability diagrams at 1 s and 3 s.
fn along_cross_section(
    ctx: &Context,
    md: &mut String,
    metrics: &MetricsReport,
    raw: &[(String, AlongCrossReport)],
    plots: &Path,
) -> anyhow::Result<()> {
    let predicted: Vec<&actorcast_metrics::MethodMetrics> =
        metrics.methods.iter().filter(|m| m.along_cross.as_ref().is_some_and(|a| a.sigma_source == SigmaSource::Predicted)).collect();
    if predicted.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "## Along/cross-track σ (beyond the paper)
"
    )?;
    writeln!(
        md,
        "Eq. 5 gives one isotropic σ̂ per step, but errors are far from isotropic (the paper's Table 1: along-track \
         0.60 m, cross-track 0.14 m for its best model). The *along/cross σ* model is the same point model fine-tuned \
         with two σ per step, along and across its own predicted direction of travel (the tangent from point h − 1 to \
         h), on the Gaussian NLL Σ_h e_a²/(2σ_a²) + e_c²/(2σ_c²) + log σ_a + log σ_c; its `sigma` everywhere above is \
         the radial-equivalent √(σ_a² + σ_c²). Here each direction is judged on its own, in the prediction's own \
         direction (what a planner has; Table 1's along/cross-track *errors* use the ground-truth heading), against \
         the isotropic Eq. 5 model's σ̂/√2 per direction (the isotropic 2-D Gaussian with the same E[d²]). \
         Recalibration scales both σ by the radial map (ratio kept).\n"
    )?;
    let best = ctx.models.get(ctx.best).map(|m| m.name().to_string()).unwrap_or_default();
    let mut rows: Vec<(String, &AlongCrossReport)> = Vec::new();
    for m in &predicted {
        let Some(rec) = m.along_cross.as_ref() else { continue };
        match raw.iter().find(|(n, _)| *n == m.name) {
            Some((_, r)) => {
                rows.push((format!("{} raw", m.name), r));
                rows.push((format!("{} recalibrated", m.name), rec));
            }
            None => rows.push((m.name.clone(), rec)),
        }
    }
    let iso = metrics.method(&best).and_then(|m| m.along_cross.as_ref()).filter(|a| a.sigma_source == SigmaSource::Isotropic);
    if let Some(a) = iso {
        rows.push((best.clone(), a));
    }
    let table: Vec<(&str, &AlongCrossReport)> = rows.iter().map(|(n, r)| (n.as_str(), *r)).collect();
    writeln!(md, "{}", actorcast_metrics::along_cross_table_markdown(&table, &[1.0, 2.0, 3.0]))?;
    let mut curves: Vec<(String, Vec<actorcast_metrics::ReliabilityDiagram>)> = Vec::new();
    for m in &predicted {
        if let Some(a) = &m.along_cross {
            curves.push((format!("{} along", m.name), a.reliability_along.clone()));
            curves.push((format!("{} cross", m.name), a.reliability_cross.clone()));
        }
    }
    if let Some(a) = iso {
        curves.push((format!("{best} along (σ̂/√2)"), a.reliability_along.clone()));
        curves.push((format!("{best} cross (σ̂/√2)"), a.reliability_cross.clone()));
    }
    let refs: Vec<(&str, &[actorcast_metrics::ReliabilityDiagram])> = curves.iter().map(|(n, d)| (n.as_str(), d.as_slice())).collect();
    let files = actorcast_metrics::plot_reliability_panels(
        &refs,
        &[10, 30],
        "Reliability per direction (predicted direction of travel)",
        &plots.join("reliability_along_cross"),
    )?;
    writeln!(md, "![reliability per direction]({})\n", rel(ctx.run_dir, &files.png))?;
    Ok(())
}

/// MC-dropout passes of the total-uncertainty variant (fewer than the case studies' 100: it runs over
/// every test sample) and their dropout probability (§4: 50 %).
const TOTAL_PASSES: usize = 16;
const TOTAL_DROPOUT: f64 = 0.5;

/// The calibration of the judged model's total uncertainty σ_total² = σ̂² + var_MC
/// (`zoo::predict_total_uncertainty`) on the test samples, when it predicts σ̂.
fn total_calibration(ctx: &Context) -> anyhow::Result<Option<(String, CalibrationStats, CalibrationReport)>> {
    let Some(m) = ctx.models.get(ctx.best).filter(|m| m.config().loss == actorcast_zoo::LossKind::Nll) else { return Ok(None) };
    let mut stats = CalibrationStats::with_defaults();
    for (si, scene) in ctx.test.scenes.iter().enumerate() {
        let samples = scene_samples(ctx.test, si);
        if samples.is_empty() {
            continue;
        }
        let p = actorcast_zoo::predict_total_uncertainty(m, scene, &samples, TOTAL_PASSES, TOTAL_DROPOUT)
            .with_context(|| format!("{} (total uncertainty) on scene {}", m.name(), scene.id))?;
        stats.add_all(&samples, &p)?;
    }
    let report = stats.report(0.95);
    Ok(Some((m.name().to_string(), stats, report)))
}

/// Adds each recalibrated method's raw-σ̂ calibration to `metrics.json` as `calibration_raw`, and the
/// judged model's total-uncertainty calibration as `calibration_total`.
fn add_calibration_variants(
    path: &Path,
    raw: &[(String, CalibrationStats, CalibrationReport)],
    total: Option<&(String, CalibrationStats, CalibrationReport)>,
) -> anyhow::Result<()> {
    if raw.is_empty() && total.is_none() {
        return Ok(());
    }
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(path)?).with_context(|| format!("parsing {}", path.display()))?;
    if let Some(methods) = v.get_mut("methods").and_then(|m| m.as_array_mut()) {
        for m in methods {
            let name = m.get("name").and_then(|n| n.as_str()).unwrap_or_default().to_string();
            let Some(obj) = m.as_object_mut() else { continue };
            if let Some((_, _, r)) = raw.iter().find(|(n, ..)| *n == name) {
                obj.insert("calibration_raw".into(), serde_json::to_value(r)?);
            }
            if let Some((_, _, r)) = total.filter(|(n, ..)| *n == name) {
                obj.insert("calibration_total".into(), serde_json::to_value(r)?);
            }
        }
    }
    write_atomic(path, &serde_json::to_vec_pretty(&v)?)
}

fn calibration_section(
    ctx: &Context,
    md: &mut String,
    eval: &Evaluation,
    metrics: &MetricsReport,
    raw: &[(String, CalibrationStats, CalibrationReport)],
    total: Option<&(String, CalibrationStats, CalibrationReport)>,
    plots: &Path,
) -> anyhow::Result<()> {
    let with_sigma: Vec<&actorcast_metrics::MethodMetrics> = metrics.methods.iter().filter(|m| m.calibration.is_some()).collect();
    if with_sigma.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "## Calibration of σ̂: raw and recalibrated
"
    )?;
    writeln!(
        md,
        "Each Eq. 5 model's σ̂ is recalibrated per horizon step on the *validation* split (temperature scaling by \
         half-normal maximum likelihood, an isotonic map where scaling is not enough; `models/<model>/model/calibration.json`), \
         and every prediction above uses it. *Raw* is the network's own σ̂ on the same test samples. *Total* (beyond the \
         paper) adds the epistemic spread of {TOTAL_PASSES} MC-dropout passes at p = {TOTAL_DROPOUT} to the recalibrated σ̂: \
         σ_total² = σ̂² + var_MC.\n"
    )?;
    let mut rows: Vec<(String, &CalibrationReport)> = Vec::new();
    for m in &with_sigma {
        let Some(rec) = m.calibration.as_ref() else { continue };
        match raw.iter().find(|(n, ..)| *n == m.name) {
            Some((_, _, r)) => {
                rows.push((format!("{} raw", m.name), r));
                rows.push((format!("{} recalibrated", m.name), rec));
            }
            None => rows.push((m.name.clone(), rec)),
        }
        if let Some((_, _, t)) = total.filter(|(n, ..)| *n == m.name) {
            rows.push((format!("{} total (σ̂ ⊕ MC dropout)", m.name), t));
        }
    }
    let table: Vec<(&str, &CalibrationReport)> = rows.iter().map(|(n, r)| (n.as_str(), *r)).collect();
    writeln!(md, "{}", actorcast_metrics::calibration_table_markdown(&table, &[1.0, 2.0, 3.0]))?;
    let files =
        actorcast_metrics::plot_calibration_vs_horizon(&table, "Calibration error vs horizon", &plots.join("calibration_vs_horizon"))?;
    writeln!(md, "![calibration error vs horizon]({})\n", rel(ctx.run_dir, &files.png))?;
    // Raw vs recalibrated reliability at 1 s and 3 s, for the model the run is judged by.
    let best = ctx.models.get(ctx.best).map(|m| m.name().to_string()).unwrap_or_default();
    let mut stats: Vec<(String, Vec<actorcast_metrics::ReliabilityDiagram>)> = Vec::new();
    if let Some((_, r, _)) = raw.iter().find(|(n, ..)| *n == best) {
        stats.push((format!("{best} raw"), r.diagrams(&[10, 30])));
    }
    if let Some(c) = eval.calibration(&best) {
        let label = if stats.is_empty() { best.clone() } else { format!("{best} recalibrated") };
        stats.push((label, c.diagrams(&[10, 30])));
    }
    if let Some((_, t, _)) = total.filter(|(n, ..)| *n == best) {
        stats.push((format!("{best} total"), t.diagrams(&[10, 30])));
    }
    let curves: Vec<(&str, &[actorcast_metrics::ReliabilityDiagram])> = stats.iter().map(|(n, d)| (n.as_str(), d.as_slice())).collect();
    if !curves.is_empty() {
        let files = actorcast_metrics::plot_reliability_panels(
            &curves,
            &[10, 30],
            &format!("{best}: raw vs recalibrated σ̂"),
            &plots.join("reliability_raw_vs_recalibrated"),
        )?;
        writeln!(md, "![raw vs recalibrated reliability]({})\n", rel(ctx.run_dir, &files.png))?;
    }
    Ok(())
}

/// §4 Baselines 3 on this data: what happened to each test sample under the honest lane follower
/// (`baselines::LaneAssoc::diagnose`), as rates; also written to `lane_assoc_diagnostics.json`.
fn lane_section(ctx: &Context, md: &mut String) -> anyhow::Result<()> {
    let linear = LinearBaseline::load(&ctx.run_dir.join("baselines/linear.json"))?;
    let lane = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned)?.with_progress(linear);
    let mut diag = LaneAssocDiagnostics::default();
    for (si, scene) in ctx.test.scenes.iter().enumerate() {
        let samples = scene_samples(ctx.test, si);
        if !samples.is_empty() {
            diag.merge(&lane.diagnose(scene, &samples));
        }
    }
    diag.check().map_err(|e| anyhow::anyhow!("lane-assoc diagnostics are inconsistent: {e}"))?;
    write_atomic(&ctx.run_dir.join("lane_assoc_diagnostics.json"), &serde_json::to_vec_pretty(&diag)?)?;
    writeln!(md, "## Lane follower: what happened to each test sample\n")?;
    writeln!(
        md,
        "Outcomes of the honest Lane-assoc on the {} test samples ([`lane_assoc_diagnostics.json`](lane_assoc_diagnostics.json)): \
         whether it followed a lane or fell back to the kinematic model (and why), splits, dead ends, lanes against the actor's \
         motion, and how often its choice differs from the oracle's.\n",
        ctx.test.samples.len()
    )?;
    writeln!(md, "{}", diag.markdown())?;
    Ok(())
}

fn womd_section(ctx: &Context, md: &mut String, metrics: &MetricsReport) -> anyhow::Result<()> {
    writeln!(
        md,
        "## Waymo Open Motion metrics (k = 1, 3 s)
"
    )?;
    let used = metrics.methods.first().and_then(|m| m.womd.as_ref()).map(|w| w.selection.used()).unwrap_or("none");
    let who = match used {
        "tracks_to_predict" => "the scenes' `tracks_to_predict`",
        "all_moving" => "every moving vehicle (the scenes name no `tracks_to_predict`)",
        "mixed" => "`tracks_to_predict` where a scene names them, every moving vehicle elsewhere",
        _ => "no objects",
    };
    writeln!(
        md,
        "As Waymo's `motion_metrics` defines them, on the 2 Hz points up to 3 s of every test window (t_j every {} steps, not only the source's current step) of {who}: minADE over the points up to the horizon, minFDE at it, and the miss rate with the speed-scaled lateral / longitudinal thresholds (1 m / 2 m at 3 s) in the ground truth's heading.\n",
        ctx.preset.eval_stride
    )?;
    writeln!(md, "{}", metrics.womd_table_markdown())?;
    Ok(())
}

fn rel(dir: &Path, p: &Path) -> String {
    p.strip_prefix(dir).unwrap_or(p).display().to_string()
}

fn ordering_section(md: &mut String, metrics: &MetricsReport, best: &str) -> anyhow::Result<()> {
    let chain = [best, "Lane-assoc", "Linear", "UKF"];
    let found: Vec<_> = chain.iter().filter_map(|n| metrics.method(n)).collect();
    if found.len() != chain.len() {
        return Ok(());
    }
    writeln!(md, "### The paper's ordering\n")?;
    let mut all = true;
    for w in found.windows(2) {
        let (a, b) = (&w[0].displacement, &w[1].displacement);
        let ok = a.hi < b.lo;
        all &= ok;
        writeln!(
            md,
            "- {} ({:.3} m) {} {} ({:.3} m){}",
            w[0].name,
            a.mean,
            if a.mean < b.mean { "<" } else { "≥" },
            w[1].name,
            b.mean,
            if ok { ", intervals do not overlap" } else { ", intervals overlap or order differs" }
        )?;
    }
    writeln!(md, "\n**{}**: {}.\n", if all { "Holds" } else { "Does not hold" }, chain.join(" < "))?;
    if let (Some(b), Some(o)) = (metrics.method(best), metrics.method("Lane-assoc (oracle)")) {
        let d = b.displacement.mean - o.displacement.mean;
        writeln!(
            md,
            "Distance to the oracle lane follower: {best} is {:.3} m {} Lane-assoc (oracle) ({:.3} m); the paper's best model beats its (oracle) Lane-assoc by 0.47 m.\n",
            d.abs(),
            if d < 0.0 { "better than" } else { "worse than" },
            o.displacement.mean
        )?;
    }
    Ok(())
}

/// A display raster config: the paper's 300 px at 0.1 m/px (same field of view as every preset).
fn display_cfg(model_cfg: &RasterConfig) -> RasterConfig {
    RasterConfig { history: model_cfg.history, ..RasterConfig::default() }
}

fn render_display(scene: &Scene, sample: &Sample, cfg: &RasterConfig) -> anyhow::Result<Vec<u8>> {
    let r = CpuRasterizer::new(cfg.clone())?;
    let map = PreparedMap::new(&scene.map, cfg);
    let mut batch = RasterBatch::new(cfg);
    r.render(scene, &map, &[RasterTarget::from(sample)], &mut batch)?;
    Ok(batch.raster(0).to_vec())
}

/// Outlines a circle of `radius_m` around an actor-frame point on a planar raster.
fn draw_ring(raster: &mut [u8], cfg: &RasterConfig, center: DVec2, radius_m: f64, color: [u8; 3]) {
    let n = cfg.size;
    let plane = n * n;
    if raster.len() < 3 * plane || !(radius_m.is_finite() && radius_m > 0.0) {
        return;
    }
    let steps = ((radius_m / cfg.resolution) * 8.0).clamp(16.0, 720.0) as usize;
    for i in 0..steps {
        let a = i as f64 / steps as f64 * std::f64::consts::TAU;
        let (c, r) = cfg.actor_to_pixel(center + DVec2::from_angle(a) * radius_m);
        if c < 0.0 || r < 0.0 || c >= n as f64 || r >= n as f64 {
            continue;
        }
        let idx = r as usize * n + c as usize;
        for (ch, v) in color.iter().enumerate() {
            raster[ch * plane + idx] = *v;
        }
    }
}

const GREEN: [u8; 3] = [0, 220, 0];
const BLUE: [u8; 3] = [40, 110, 255];
const WHITE: [u8; 3] = [255, 255, 255];
const MAGENTA: [u8; 3] = [255, 0, 255];

struct Case {
    title: &'static str,
    why: String,
    scene: usize,
    sample: Sample,
}

/// Picks up to three test samples: a turn, a lane change (or a strong braking / obstacle case) and an
/// actor off the lane network (an off-street entry, when there is one).
fn pick_cases(test: &Part) -> Vec<Case> {
    let mut turn: Option<(f64, usize)> = None;
    let mut lane_change: Option<(f64, usize)> = None;
    let mut off_lane: Option<(f64, usize)> = None;
    let mut brake: Option<(f64, usize)> = None;
    for (k, (si, s)) in test.samples.iter().enumerate() {
        let h = s.future.len();
        if h == 0 {
            continue;
        }
        let end_heading = s.future_headings[h - 1].abs();
        let end = s.future[h - 1];
        if end_heading > 30f64.to_radians() && turn.is_none_or(|(v, _)| end_heading > v) {
            turn = Some((end_heading, k));
        }
        if end_heading < 10f64.to_radians() && end.y.abs() > 2.0 && lane_change.is_none_or(|(v, _)| end.y.abs() > v) {
            lane_change = Some((end.y.abs(), k));
        }
        let speed = s.current.speed();
        let map = &test.scenes[*si].map;
        if speed > 1.0
            && !map.lanes().is_empty()
            && map.lanes_within(s.current.position, 2.5).is_empty()
            && off_lane.is_none_or(|(v, _)| speed > v)
        {
            off_lane = Some((speed, k));
        }
        let dv = s.current.longitudinal_acceleration();
        if dv < -1.5 && brake.is_none_or(|(v, _)| dv < v) {
            brake = Some((dv, k));
        }
    }
    let mut out = Vec::new();
    let mut push = |title, why: String, k: Option<(f64, usize)>| {
        if let Some((_, k)) = k {
            let (si, s) = &test.samples[k];
            out.push(Case { title, why, scene: *si, sample: s.clone() });
        }
    };
    push("Turn", turn.map(|(v, _)| format!("heading changes {:.0}° over 3 s", v.to_degrees())).unwrap_or_default(), turn);
    if lane_change.is_some() {
        push(
            "Lane change / obstacle",
            lane_change.map(|(v, _)| format!("{v:.1} m lateral shift, heading kept")).unwrap_or_default(),
            lane_change,
        );
    } else {
        push("Braking", brake.map(|(v, _)| format!("decelerating at {:.1} m/s²", -v)).unwrap_or_default(), brake);
    }
    push("Off-street entry", off_lane.map(|(v, _)| format!("{v:.1} m/s, no lane within 2.5 m")).unwrap_or_default(), off_lane);
    out
}

fn case_studies(ctx: &Context, model: &TrainedModel, md: &mut String) -> anyhow::Result<()> {
    let dir = ctx.run_dir.join("cases");
    std::fs::create_dir_all(&dir)?;
    let cases = pick_cases(ctx.test);
    writeln!(md, "## Case studies (Fig. 3), model {}\n", model.name())?;
    writeln!(
        md,
        "Columns: (1) ground truth (dotted green) and prediction (dotted blue) over the raster; (2) aleatoric σ̂ as \
         circles (white) every 0.5 s; (3) epistemic spread from MC dropout (p = 0.5 in the FC layers, {} passes): \
         mean (magenta) and √variance circles; (4) occlusion sensitivity: a black box swept over the model's input \
         raster, brighter = larger change of the average displacement.\n",
        ctx.preset.mc_passes
    )?;
    if cases.is_empty() {
        writeln!(md, "No test sample qualified as a case study.\n")?;
        return Ok(());
    }
    writeln!(md, "| Case | State | Prediction | Aleatoric σ̂ | Epistemic (MC dropout) | Occlusion |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    let mcfg = model.config().raster.clone();
    let dcfg = display_cfg(&mcfg);
    for (ci, case) in cases.iter().enumerate() {
        let scene = &ctx.test.scenes[case.scene];
        let pred = model.predict_samples(scene, std::slice::from_ref(&case.sample)).context("case study prediction")?;
        let pred = pred.into_iter().next().context("no prediction")?;
        let base = render_display(scene, &case.sample, &dcfg)?;

        let mut c1 = base.clone();
        draw_trajectory(&mut c1, &dcfg, &case.sample.future, GREEN, true)?;
        draw_trajectory(&mut c1, &dcfg, &pred.points, BLUE, true)?;

        let mut c2 = base.clone();
        draw_trajectory(&mut c2, &dcfg, &pred.points, BLUE, true)?;
        if let Some(sig) = &pred.sigma {
            for h in (4..pred.points.len()).step_by(5) {
                draw_ring(&mut c2, &dcfg, pred.points[h], sig[h], WHITE);
            }
        }

        let mut c3 = base.clone();
        let mc = actorcast_zoo::mc_dropout(model, scene, std::slice::from_ref(&case.sample), ctx.preset.mc_passes.max(2), 0.5)?;
        if let Some(mc) = mc.first() {
            draw_trajectory(&mut c3, &dcfg, &mc.mean, MAGENTA, true)?;
            for h in (4..mc.mean.len()).step_by(5) {
                draw_ring(&mut c3, &dcfg, mc.mean[h], mc.variance[h].sqrt(), WHITE);
            }
        }

        let box_px = ((15.0 * mcfg.size as f64 / 300.0).round() as usize).max(3);
        let occ = actorcast_zoo::occlusion_sensitivity(model, scene, &case.sample, box_px, ctx.preset.occlusion_stride.max(1))?;
        let occ_png = actorcast_zoo::render_occlusion_png(&occ)?;

        let names = ["prediction", "aleatoric", "epistemic"];
        let mut cells = Vec::new();
        for (img, name) in [c1, c2, c3].iter().zip(names) {
            let file = dir.join(format!("case{ci}_{name}.png"));
            write_atomic(&file, &planar_to_png(img, dcfg.size, dcfg.size)?)?;
            cells.push(format!("<img src=\"{}\" width=\"220\">", rel(ctx.run_dir, &file)));
        }
        let occ_file = dir.join(format!("case{ci}_occlusion.png"));
        write_atomic(&occ_file, &occ_png)?;
        cells.push(format!("<img src=\"{}\" width=\"220\">", rel(ctx.run_dir, &occ_file)));
        let [v, a, hcr] = case.sample.state_vector();
        writeln!(
            md,
            "| **{}** ({}; actor {} at t = {:.1} s) | v = {v:.1} m/s, a = {a:.1} m/s², hcr = {:.1} °/s | {} |",
            case.title,
            case.why,
            case.sample.actor,
            case.sample.t,
            hcr.to_degrees(),
            cells.join(" | ")
        )?;
    }
    writeln!(md)?;
    Ok(())
}

/// Fig. 5: one actor through an event (its largest turn in the test split), every step, for the best
/// model and the UKF.
fn heatmap_section(ctx: &Context, model: &TrainedModel, md: &mut String) -> anyhow::Result<()> {
    let Some((si, actor)) = ctx
        .test
        .samples
        .iter()
        .filter(|(_, s)| !s.future_headings.is_empty())
        .max_by(|a, b| {
            let ha = a.1.future_headings.last().map_or(0.0, |h| h.abs());
            let hb = b.1.future_headings.last().map_or(0.0, |h| h.abs());
            ha.total_cmp(&hb)
        })
        .map(|(si, s)| (*si, s.actor))
    else {
        return Ok(());
    };
    let scene = &ctx.test.scenes[si];
    let cfg = SampleConfig { stride: 1, keep_static: true, history: model.config().raster.history.max(1), ..SampleConfig::default() };
    let samples: Vec<Sample> = extract_samples(scene, &cfg)?.into_iter().filter(|s| s.actor == actor).collect();
    if samples.len() < 2 {
        return Ok(());
    }
    writeln!(md, "## Error heatmap through an event (Fig. 5)\n")?;
    writeln!(
        md,
        "Actor {actor} of scene {} (its largest turn in the test split), predicted at every step: x = time, y = horizon, colour = error (m).\n",
        scene.id
    )?;
    let ukf = actorcast_baselines::UkfBaseline::new(actorcast_baselines::UkfBaselineConfig::default());
    let methods: [(&str, &dyn Predictor); 2] = [(model.name(), model), ("UKF", &ukf)];
    let mut vmax: f64 = 0.0;
    let mut maps = Vec::new();
    for (name, m) in methods {
        let p = m.predict_samples(scene, &samples)?;
        let map = ErrorHeatmap::from_samples(name, &samples, &p, scene.grid.dt)?;
        vmax = vmax.max(map.max_error());
        maps.push((name, map));
    }
    let plots = ctx.run_dir.join("plots");
    writeln!(md, "| Method | Cross-track | Along-track |\n|---|---|---|")?;
    for (i, (name, map)) in maps.iter().enumerate() {
        let mut cells = Vec::new();
        for (kind, label) in [(HeatmapKind::CrossTrack, "cross"), (HeatmapKind::AlongTrack, "along")] {
            let files = actorcast_metrics::plot_heatmap(
                map,
                kind,
                &format!("{name}: {label}-track error"),
                Some(vmax),
                &plots.join(format!("heatmap_{i}_{label}")),
            )?;
            cells.push(format!("<img src=\"{}\" width=\"360\">", rel(ctx.run_dir, &files.png)));
        }
        writeln!(md, "| {name} | {} |", cells.join(" | "))?;
    }
    writeln!(md)?;
    Ok(())
}

/// The first test scene as an MCAP log with the best model's and the UKF's predictions (opens in Foxglove).
fn prediction_log(ctx: &Context, md: &mut String) -> anyhow::Result<()> {
    let Some(scene) = ctx.test.scenes.first() else { return Ok(()) };
    let samples = scene_samples(ctx.test, 0);
    let mut sets = Vec::new();
    let n = ctx.methods.len();
    for mi in [0, n.saturating_sub(1)] {
        let Some(m) = ctx.methods.get(mi) else { continue };
        for (s, p) in samples.iter().zip(&ctx.preds[mi][0]) {
            sets.push(to_set(m.name(), s, p));
        }
        if n == 1 {
            break;
        }
    }
    let path = ctx.run_dir.join("test_scene_predictions.mcap");
    write_log(&path, scene, &sets)?;
    writeln!(
        md,
        "## Foxglove\n\n[`test_scene_predictions.mcap`](test_scene_predictions.mcap): test scene {} with map, boxes and the predictions of {} and UKF (`/predictions`, `/scene`).\n",
        scene.id,
        ctx.methods.last().map(|m| m.name()).unwrap_or("-")
    )?;
    Ok(())
}

fn to_set(model: &str, s: &Sample, p: &Prediction) -> PredictionSet {
    PredictionSet {
        model: model.to_string(),
        step: s.step,
        actor: s.actor,
        points_world: p.points.iter().map(|q| s.frame.to_world(*q)).collect(),
        sigma: p.sigma.clone(),
    }
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|s| s.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    format!("{cpu}, {cores} cores available, {} {}", std::env::consts::OS, std::env::consts::ARCH)
}

/// Mean scene length of a part, seconds.
fn mean_seconds(part: &Part) -> f64 {
    let n = part.scenes.len().max(1) as f64;
    part.scenes.iter().map(|s| s.grid.len as f64 * s.grid.dt).sum::<f64>() / n
}

fn facts_section(ctx: &Context, md: &mut String, eval_secs: f64, case_secs: f64) -> anyhow::Result<()> {
    writeln!(md, "## Run facts\n")?;
    writeln!(md, "- Preset `{:?}`, seed {}; machine: {}", ctx.preset.name, ctx.seed, machine())?;
    writeln!(
        md,
        "- Data: {} {} scenes of {:.0} s on average (split by scene {}/{}/{}); samples train {} (every {} steps), validation {}, test {} (every {} steps); static actors removed: {} train, {} test",
        ctx.split.train.len() + ctx.split.val.len() + ctx.split.test.len(),
        ctx.source,
        mean_seconds(ctx.test),
        ctx.split.train.len(),
        ctx.split.val.len(),
        ctx.split.test.len(),
        ctx.train.samples.len(),
        ctx.preset.train_stride,
        ctx.val.samples.len(),
        ctx.test.samples.len(),
        ctx.preset.eval_stride,
        ctx.train.static_removed,
        ctx.test.static_removed
    )?;
    for t in ctx.trained {
        let r = &t.spec.model.raster;
        writeln!(
            md,
            "- {}: raster {} px at {:.3} m/px, K = {}; {} iterations of batch {} (lr {:.0e}{}), {:.1} training samples/s{}{}",
            t.spec.method_name(),
            r.size,
            r.resolution,
            r.history,
            t.report.iterations,
            t.spec.train.batch_size,
            t.spec.train.learning_rate,
            t.spec.init_from.as_ref().map(|p| format!(", fine-tuned from {p}")).unwrap_or_default(),
            t.report.samples_per_sec,
            t.report.best_val.as_ref().map(|v| format!(", best validation ADE {:.3} m", v.displacement_m)).unwrap_or_default(),
            t.report.resumed_from.map(|i| format!(", resumed at iteration {i}")).unwrap_or_default()
        )?;
    }
    writeln!(md, "\n### Validation at each checkpoint\n")?;
    writeln!(
        md,
        "The loss is Eq. 2 (mean squared displacement, m²) or Eq. 5 (the half-normal NLL summed over the horizon); the saved iteration is marked.\n"
    )?;
    for t in ctx.trained {
        if t.report.history.is_empty() {
            continue;
        }
        let best = t.report.best_val.as_ref().map(|v| v.iteration);
        let row = |v: &actorcast_zoo::ValMetrics| {
            format!("{}{} ({:.3}, {:.3} m)", v.iteration, if Some(v.iteration) == best { "*" } else { "" }, v.loss, v.displacement_m)
        };
        let rows: Vec<String> = t.report.history.iter().map(row).collect();
        writeln!(md, "- {} ({}, ADE): {}", t.spec.method_name(), t.spec.model.loss.equation(), rows.join(", "))?;
    }
    writeln!(md, "\n| Step | Seconds | Ran in this invocation |\n|---|---|---|")?;
    for (name, secs, ran) in ctx.steps {
        writeln!(md, "| {name} | {secs:.1} | {} |", if *ran { "yes" } else { "no (up to date)" })?;
    }
    writeln!(md, "| report: evaluation + plots | {eval_secs:.1} | yes |")?;
    writeln!(md, "| report: case studies + heatmap + log | {case_secs:.1} | yes |")?;
    writeln!(md, "\nWall time of this invocation up to the report: {:.1} s.", ctx.started.elapsed().as_secs_f64())?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn paper_rows_match_our_names() {
        assert_eq!(paper_row("UKF"), Some((1.46, 1.21, 0.57)));
        assert_eq!(paper_row("Lane-assoc (oracle)"), Some((1.09, 1.09, 0.19)));
        assert_eq!(paper_row("Lane-assoc"), None);
        assert_eq!(paper_row("MobileNet-v2 ×0.5 LSTM (Eq. 5)"), Some((0.62, 0.60, 0.14)));
        assert_eq!(paper_row("MobileNet-v2 ×0.5 LSTM (Eq. 2)"), None);
    }
}

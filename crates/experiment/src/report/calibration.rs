//! The report's σ sections: reliability diagrams (Fig. 4), raw vs recalibrated vs total
//! calibration, and per-direction calibration of the along/cross-track σ models.

use std::fmt::Write as _;
use std::path::Path;

use actorcast_metrics::{AlongCrossReport, AlongCrossStats, CalibrationReport, CalibrationStats, Evaluation, MetricsReport, SigmaSource};
use actorcast_scene::{
    DeploymentSigma, DeploymentSigmaConfig, OnlineSigma, OnlineSigmaConfig, Prediction, Predictor, Sample, write_atomic,
};
use actorcast_zoo::TrainedModel;
use anyhow::Context as _;

use super::{Context, rel};
use crate::crossfit::{StepErrors, pooled};

/// Fig. 4: reliability diagrams at 1 s and 3 s of every method that predicts σ, and each one's
/// calibration error over the horizon.
pub(super) fn reliability_section(
    ctx: &Context,
    md: &mut String,
    eval: &Evaluation,
    metrics: &MetricsReport,
    plots: &Path,
) -> anyhow::Result<()> {
    let dir = ctx.run_dir;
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
    Ok(())
}

/// One calibration variant per model: `(method name, statistics, report)`.
type Variants = Vec<(String, CalibrationStats, CalibrationReport)>;

/// A calibration variant of every model with a calibration, over the test samples, scene by scene
/// with the predictions `predict(model index, model, scene index, samples)` (`what` names the
/// variant in errors).
fn per_model_calibration(
    ctx: &Context,
    what: &str,
    predict: impl Fn(usize, &TrainedModel, usize, &[Sample]) -> anyhow::Result<Vec<Prediction>>,
) -> anyhow::Result<Variants> {
    let mut out = Vec::new();
    for (k, m) in ctx.models.iter().enumerate().filter(|(_, m)| m.calibration().is_some()) {
        let mut stats = CalibrationStats::with_defaults();
        ctx.test.for_each_scene(|si, scene, samples| {
            if !samples.is_empty() {
                let p = predict(k, m, si, samples).with_context(|| format!("{} ({what}) on scene {}", m.name(), scene.id))?;
                stats.add_all(samples, &p)?;
            }
            Ok(())
        })?;
        let report = stats.report(0.95);
        out.push((m.name().to_string(), stats, report));
    }
    Ok(out)
}

/// The raw-σ̂ calibration (before the model's recalibration) of every model that has a calibration,
/// on the test samples.
fn raw_calibration(ctx: &Context) -> anyhow::Result<Variants> {
    // The evaluation's own raw predictions, not predicted again.
    per_model_calibration(ctx, "raw σ̂", |k, _, si, _| raw_preds(ctx, k, si))
}

/// Model `k`'s raw-σ̂ predictions of test scene `si`, kept by the evaluation
/// ([`crate::evaluate_with_raw`]) for every model with a calibration.
fn raw_preds(ctx: &Context, k: usize, si: usize) -> anyhow::Result<Vec<Prediction>> {
    let name = ctx.models.get(k).map(|m| m.name()).unwrap_or_default();
    ctx.preds.raw(si, k)?.with_context(|| format!("the evaluation kept no raw-σ̂ predictions of {name} on test scene {si}"))
}

/// The index into `ctx.methods` (and `ctx.preds`) of trained model `m`.
fn method_of(ctx: &Context, m: &TrainedModel) -> anyhow::Result<usize> {
    ctx.methods
        .iter()
        .position(|x| x.predictor.name() == m.name())
        .with_context(|| format!("{} is not among the evaluated methods", m.name()))
}

/// The raw per-direction calibration (before recalibration) of every model with along/cross-track σ
/// and a calibration, on the test samples.
pub(super) fn raw_along_cross(ctx: &Context) -> anyhow::Result<Vec<(String, AlongCrossReport)>> {
    let mut out = Vec::new();
    for (k, m) in ctx.models.iter().enumerate().filter(|(_, m)| m.calibration().is_some() && m.config().along_cross()) {
        let mut stats = AlongCrossStats::with_defaults();
        ctx.test.for_each_scene(|si, _, samples| {
            if !samples.is_empty() {
                stats.add_all(samples, &raw_preds(ctx, k, si)?)?;
            }
            Ok(())
        })?;
        if let Some(r) = stats.report(0.95, &[10, 30]) {
            out.push((m.name().to_string(), r));
        }
    }
    Ok(out)
}

/// Adds each along/cross model's raw per-direction calibration to `metrics.json` as `along_cross_raw`.
pub(super) fn add_along_cross_raw(path: &Path, raw: &[(String, AlongCrossReport)]) -> anyhow::Result<()> {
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
    Ok(write_atomic(path, &serde_json::to_vec_pretty(&v)?)?)
}

/// Along/cross-track σ (beyond the paper): per-direction calibration of the models that predict it
/// (raw and recalibrated), beside the judged isotropic Eq. 5 model read as σ̂/√2 per direction, with
/// their reliability diagrams at 1 s and 3 s.
pub(super) fn along_cross_section(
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
/// (`zoo::predict_total_uncertainty`) on the test samples, when it predicts σ̂: the evaluation's own
/// (recalibrated, dropout-off) predictions combined with the dropout passes (`zoo::add_epistemic`).
fn total_calibration(ctx: &Context) -> anyhow::Result<Option<(String, CalibrationStats, CalibrationReport)>> {
    let Some(m) = ctx.models.get(ctx.best).filter(|m| m.config().loss == actorcast_zoo::LossKind::Nll) else { return Ok(None) };
    let mi = method_of(ctx, m)?;
    let mut stats = CalibrationStats::with_defaults();
    ctx.test.for_each_scene(|si, scene, samples| {
        if samples.is_empty() {
            return Ok(());
        }
        let what = || format!("{} (total uncertainty) on scene {}", m.name(), scene.id);
        // Masks seeded per scene from the run's seed: the figures do not depend on what ran before.
        let seed = ctx.seed ^ (si as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mc = actorcast_zoo::mc_dropout_seeded(m, scene, samples, TOTAL_PASSES, TOTAL_DROPOUT, seed).with_context(what)?;
        let mut p = ctx.preds.method(si, mi)?;
        actorcast_zoo::add_epistemic(&mut p, &mc).with_context(what)?;
        stats.add_all(samples, &p)?;
        Ok(())
    })?;
    let report = stats.report(0.95);
    Ok(Some((m.name().to_string(), stats, report)))
}

/// The [`crate::CalibrationFloor`] of every model with a calibration on the test samples: the best
/// of our σ̂ maps fitted on the model's raw test errors themselves (a bound on what any
/// recalibration of its σ̂ could reach there, not a result).
fn calibration_floors(ctx: &Context) -> anyhow::Result<Vec<(String, crate::CalibrationFloor)>> {
    let mut out = Vec::new();
    // On about `CALIBRATION_MAX_SAMPLES` test samples at most (every k-th of a larger split).
    let stride = crate::crossfit::fit_stride(ctx.test.len());
    for (k, m) in ctx.models.iter().enumerate().filter(|(_, m)| m.calibration().is_some()) {
        let mut scenes = Vec::with_capacity(ctx.test.scene_count());
        let mut seen = 0;
        ctx.test.for_each_scene(|si, scene, samples| {
            let kept = crate::crossfit::every_kth(&mut seen, samples.len(), stride);
            if !kept.is_empty() {
                let raw = raw_preds(ctx, k, si)?;
                let (s, p): (Vec<Sample>, Vec<Prediction>) = kept.iter().map(|&i| (samples[i].clone(), raw[i].clone())).unzip();
                scenes.push(StepErrors::of_scene(scene, &s, &p, &m.name())?);
            }
            Ok(())
        })?;
        if scenes.is_empty() {
            continue;
        }
        let all = pooled(scenes.iter());
        let floor =
            crate::calibration_floor(&all.steps, &all.covariates).with_context(|| format!("the calibration floor of {}", m.name()))?;
        out.push((m.name().to_string(), floor));
    }
    Ok(out)
}

/// The calibration of every recalibrated model's σ made scene-adaptive online
/// ([`OnlineSigma::replay`] with the default [`OnlineSigmaConfig`]: each step's own errors shrunk
/// toward the scene's) on the test samples: each test scene replayed in time order, each prediction's recalibrated σ scaled by the
/// errors of the model's own earlier predictions in that scene that were known by then.
fn online_calibration(ctx: &Context) -> anyhow::Result<Variants> {
    // The recalibrated predictions are the evaluation's own (`ctx.preds`), replayed, not predicted again.
    per_model_calibration(ctx, "online σ", |_, m, si, samples| {
        Ok(OnlineSigma::replay(samples, &ctx.preds.method(si, method_of(ctx, m)?)?, OnlineSigmaConfig::default())?)
    })
}

/// The calibration of every recalibrated model's σ made adaptive over the test split as one
/// deployment ([`DeploymentSigma::replay_scene`], default [`DeploymentSigmaConfig`] and
/// [`OnlineSigmaConfig`]): the test scenes replayed one after another in the split's order, each
/// prediction's recalibrated σ scaled by the per-step factors of the scenes replayed before it, then
/// by the online factor of its own scene; a scene's errors join the deployment's once it has ended.
fn deployment_calibration(ctx: &Context) -> anyhow::Result<Variants> {
    let deployments: std::cell::RefCell<Vec<Option<DeploymentSigma>>> = std::cell::RefCell::new(vec![None; ctx.models.len()]);
    per_model_calibration(ctx, "σ over the deployment", |k, m, si, samples| {
        let preds = ctx.preds.method(si, method_of(ctx, m)?)?;
        let horizon = preds.iter().filter_map(|p| p.sigma.as_ref().map(Vec::len)).max().unwrap_or(0);
        if horizon == 0 {
            return Ok(preds);
        }
        let mut deployments = deployments.borrow_mut();
        let slot = deployments.get_mut(k).with_context(|| format!("model {k} of {}", ctx.models.len()))?;
        let deployment = match slot {
            Some(d) => d,
            None => slot.insert(DeploymentSigma::new(horizon, DeploymentSigmaConfig::default())?),
        };
        Ok(deployment.replay_scene(samples, &preds, OnlineSigmaConfig::default())?)
    })
}

/// The calibrations beside each model's recalibrated σ, computed once for `metrics.json` and
/// `report.md`.
pub(super) struct CalibrationVariants {
    /// Each recalibrated model's raw σ̂.
    pub raw: Variants,
    /// The judged model's total uncertainty (σ̂ ⊕ MC dropout).
    pub total: Option<(String, CalibrationStats, CalibrationReport)>,
    /// Each recalibrated model's scene-adaptive σ.
    pub online: Variants,
    /// Each recalibrated model's σ adapted over the test split as one deployment.
    pub deployment: Variants,
    /// How each model's map was fitted, by method name.
    pub fits: Vec<(String, crate::CalibrationFitReport)>,
    /// Each recalibrated model's calibration floor on the test samples, by method name.
    pub floors: Vec<(String, crate::CalibrationFloor)>,
}

impl CalibrationVariants {
    /// Computes (and reads) all of them.
    pub fn of(ctx: &Context) -> anyhow::Result<Self> {
        Ok(Self {
            raw: raw_calibration(ctx)?,
            total: total_calibration(ctx)?,
            online: online_calibration(ctx)?,
            deployment: deployment_calibration(ctx)?,
            fits: calibration_fits(ctx)?,
            floors: calibration_floors(ctx)?,
        })
    }
}

/// How each recalibrated model's map was fitted (`models/<model>/calibration_fit.json`), by method
/// name.
fn calibration_fits(ctx: &Context) -> anyhow::Result<Vec<(String, crate::CalibrationFitReport)>> {
    let mut out = Vec::new();
    for t in ctx.trained {
        let path = ctx.run_dir.join("models").join(&t.spec.key).join(crate::CALIBRATION_FIT_FILE);
        if let Some(r) = crate::CalibrationFitReport::load(&path)? {
            out.push((t.spec.method_name(), r));
        }
    }
    Ok(out)
}

/// The map of a method in `metrics.json` (`calibration_map`): where and how it was fitted and what
/// the held-out folds measured.
#[derive(serde::Serialize)]
struct MapSummary<'a> {
    fit: crate::CalibrationFit,
    method: &'a str,
    covariates: bool,
    held_out_calibration_error: Option<f64>,
    held_out_nll: Option<f64>,
}

/// Adds each recalibrated method's raw-σ̂ calibration to `metrics.json` as `calibration_raw`, its
/// scene-adaptive one as `calibration_online`, the one adapted over the test split as a deployment
/// as `calibration_deployment`, the judged model's total-uncertainty calibration as
/// `calibration_total`, how each map was fitted as `calibration_map`, and its calibration floor on
/// the test samples as `calibration_floor`.
pub(super) fn add_calibration_variants(path: &Path, v: &CalibrationVariants) -> anyhow::Result<()> {
    let CalibrationVariants { raw, total, online, deployment, fits, floors } = v;
    let total = total.as_ref();
    if raw.is_empty() && total.is_none() && online.is_empty() && deployment.is_empty() && fits.is_empty() && floors.is_empty() {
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
            if let Some((_, _, r)) = online.iter().find(|(n, ..)| *n == name) {
                obj.insert("calibration_online".into(), serde_json::to_value(r)?);
            }
            if let Some((_, _, r)) = deployment.iter().find(|(n, ..)| *n == name) {
                obj.insert("calibration_deployment".into(), serde_json::to_value(r)?);
            }
            if let Some((_, r)) = fits.iter().find(|(n, _)| *n == name) {
                let map = MapSummary {
                    fit: r.fit,
                    method: crate::crossfit::method_label(r.method),
                    covariates: r.covariates,
                    held_out_calibration_error: r.held_out_calibration_error,
                    held_out_nll: r.held_out_nll,
                };
                obj.insert("calibration_map".into(), serde_json::to_value(map)?);
            }
            if let Some((_, f)) = floors.iter().find(|(n, _)| *n == name) {
                obj.insert("calibration_floor".into(), serde_json::to_value(f)?);
            }
        }
    }
    Ok(write_atomic(path, &serde_json::to_vec_pretty(&v)?)?)
}

pub(super) fn calibration_section(
    ctx: &Context,
    md: &mut String,
    eval: &Evaluation,
    metrics: &MetricsReport,
    variants: &CalibrationVariants,
    plots: &Path,
) -> anyhow::Result<()> {
    let CalibrationVariants { raw, total, online, deployment, fits, floors } = variants;
    let total = total.as_ref();
    let with_sigma: Vec<&actorcast_metrics::MethodMetrics> = metrics.methods.iter().filter(|m| m.calibration.is_some()).collect();
    if with_sigma.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "## Calibration of σ̂: raw and recalibrated
"
    )?;
    let fitted_on = match ctx.preset.calibration {
        crate::CalibrationFit::Validation => format!(
            "on the *validation* split (the map family chosen on {} folds of its scenes when it has that many)",
            crate::CROSS_FIT_FOLDS
        ),
        crate::CalibrationFit::CrossFit => format!(
            "*cross-fitted* over the training and validation scenes (never the test scenes): the validation split is \
             fold 0, the training scenes are cut into {} more folds, each fold's Eq. 5 chain is trained again without it \
             (`models/folds/`), and the map is fitted on every fold's out-of-fold predictions",
            crate::CROSS_FIT_FOLDS - 1
        ),
    };
    let (n0, n1) = (OnlineSigmaConfig::default().prior_weight, OnlineSigmaConfig::default().step_prior_weight);
    writeln!(
        md,
        "Each Eq. 5 model's σ̂ is recalibrated per horizon step {fitted_on} (temperature scaling by \
         half-normal maximum likelihood, quantile scaling fitted to the diagram's levels, or an isotonic map of σ̂; \
         `models/<model>/model/calibration.json`), \
         and every prediction above uses it. *Raw* is the network's own σ̂ on the same test samples. *Total* (beyond the \
         paper) adds the epistemic spread of {TOTAL_PASSES} MC-dropout passes at p = {TOTAL_DROPOUT} to the recalibrated σ̂: \
         σ_total² = σ̂² + var_MC. *Online* (beyond the paper; `scene::OnlineSigma`) is what a vehicle can do on top: \
         each test scene is replayed in time order, and each prediction's recalibrated σ at step h is scaled by the \
         quantile scale of the ratios d/σ of the model's own step-h errors in that scene known by then, weighted \
         n_h/(n_h + {n1}) in log space against the scene's factor for n_h such errors; the scene's factor is the quantile \
         scale of every step's errors pooled, raised to the power n/(n + {n0}) for n of them (step h of a prediction \
         made at t_j is scored at t_j + h·0.1 s, so the short steps' errors come first and the 3 s σ adapts before \
         any 3 s error is known). It follows the scene-to-scene changes of the error scale that one map fitted on \
         other scenes cannot. *Deployment* (beyond the paper; `scene::DeploymentSigma`) replays the test scenes one \
         after another in the split's order, as a vehicle meets them: each σ at step h is first scaled by the quantile \
         scale of the ratios d/σ of every step-h error in the scenes replayed before it, raised to the power \
         n_h/(n_h + {ng}) for n_h of them, then made online as above; so the first test scene has no deployment factor \
         and the later ones correct the map's level and profile over the horizon on this data, from errors that were \
         known before they began.\n",
        ng = DeploymentSigmaConfig::default().prior_weight
    )?;
    fit_table(fits, md)?;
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
        if let Some((_, _, o)) = online.iter().find(|(n, ..)| *n == m.name) {
            rows.push((format!("{} recalibrated + online", m.name), o));
        }
        if let Some((_, _, o)) = deployment.iter().find(|(n, ..)| *n == m.name) {
            rows.push((format!("{} recalibrated + online + deployment", m.name), o));
        }
        if let Some((_, _, t)) = total.filter(|(n, ..)| *n == m.name) {
            rows.push((format!("{} total (σ̂ ⊕ MC dropout)", m.name), t));
        }
    }
    let table: Vec<(&str, &CalibrationReport)> = rows.iter().map(|(n, r)| (n.as_str(), *r)).collect();
    writeln!(md, "{}", actorcast_metrics::calibration_table_markdown(&table, &[1.0, 2.0, 3.0]))?;
    floor_table(&with_sigma, floors, md)?;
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
    if let Some((_, o, _)) = online.iter().find(|(n, ..)| *n == best) {
        stats.push((format!("{best} online"), o.diagrams(&[10, 30])));
    }
    if let Some((_, o, _)) = deployment.iter().find(|(n, ..)| *n == best) {
        stats.push((format!("{best} deployment"), o.diagrams(&[10, 30])));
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

/// Each recalibrated model's test calibration error beside its floor ([`crate::CalibrationFloor`]).
fn floor_table(
    with_sigma: &[&actorcast_metrics::MethodMetrics],
    floors: &[(String, crate::CalibrationFloor)],
    md: &mut String,
) -> anyhow::Result<()> {
    if floors.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "| model | CE recalibrated (test) | CE floor (test, in-sample) | floor's map | NLL at the floor |\n\
         |---|---:|---:|---|---:|"
    )?;
    for (name, f) in floors {
        let ce = with_sigma
            .iter()
            .find(|m| m.name == *name)
            .and_then(|m| m.calibration_error)
            .map(|e| format!("{e:.3}"))
            .unwrap_or_else(|| "—".into());
        writeln!(
            md,
            "| {name} | {ce} | {:.3} | {} | {:.3} |",
            f.calibration_error,
            crate::crossfit::map_label(f.method, f.covariates),
            f.nll
        )?;
    }
    writeln!(
        md,
        "\nThe *floor* (beyond the paper) is an estimate of the best any recalibration of this σ̂ can do here, not a \
         result: every map family above, without and with the covariates, fitted on the model's raw σ̂ and errors of \
         these test samples themselves and scored on them, the lowest error kept. A map fitted on other scenes is not \
         expected to beat it, so a floor above a target says recalibration alone will not reach it; the gap to the \
         recalibrated error is what fitting the map on other scenes cost. The floor is the shape of the errors under Eq. 4's half-normal model: with one σ̂ per step their \
         distribution over actors must itself be half-normal (the magnitudes of 2-D Gaussian errors score 0.074 at \
         the error-minimising scale), and a σ that resolves actors better can raise it while it lowers the NLL.\n"
    )?;
    Ok(())
}

/// How each σ̂ map was fitted (`models/<model>/calibration_fit.json`): its data, its error on that
/// data, and (with several folds) its error on folds it was not fitted on.
fn fit_table(rows: &[(String, crate::CalibrationFitReport)], md: &mut String) -> anyhow::Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "| model | fitted on | map | folds | scenes | samples | CE raw (fit data) | CE recalibrated (fit data) | CE on held-out folds | NLL on held-out folds |\n\
         |---|---|---|---:|---:|---:|---:|---:|---:|---:|"
    )?;
    for (name, r) in rows {
        let (scenes, samples) = r.totals();
        let held = r.held_out_calibration_error.map(|e| format!("{e:.3}")).unwrap_or_else(|| "—".into());
        let held_nll = r.held_out_nll.map(|e| format!("{e:.3}")).unwrap_or_else(|| "—".into());
        writeln!(
            md,
            "| {name} | {} | {} | {} | {scenes} | {samples} | {:.3} | {:.3} | {held} | {held_nll} |",
            r.fit.id(),
            crate::crossfit::map_label(r.method, r.covariates),
            r.folds.len(),
            r.raw_calibration_error,
            r.recalibrated_calibration_error
        )?;
    }
    writeln!(
        md,
        "\nCE is the mean calibration error over the horizon. The held-out column fits the map on all folds but one and \
         scores it on that one, fold by fold: what to expect on scenes the map has not seen. With several folds the map \
         family (auto: likelihood scaling, isotonic where scaling leaves the error above 0.02; scaling: likelihood \
         scaling; quantile: quantile scaling; isotonic) is the one with the lowest held-out error. Each family is also \
         tried with *covariates* (beyond the paper): σ̂ is first scaled by a per-step log-linear model of the actor's \
         speed, acceleration, yaw rate and neighbours within 20 m (`scene::ActorCovariates`), fitted by half-normal \
         likelihood, which gives σ a per-actor resolution the network's σ̂ lacks; it is chosen when it lowers the \
         held-out NLL (nats per error) by at least {:.2} for at most {:.3} more held-out error.\n",
        crate::COVARIATE_MIN_NLL_GAIN,
        crate::COVARIATE_MAX_CE_LOSS
    )?;
    Ok(())
}

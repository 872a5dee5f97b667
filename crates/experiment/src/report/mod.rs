//! Step 4: evaluation and the report people read: `metrics.json`, Table 1 with the paper's numbers
//! beside ours, reliability diagrams (Fig. 4), error vs horizon (Fig. 6), case studies (Fig. 3's four
//! columns), a time × horizon heatmap (Fig. 5), an MCAP log with predictions and the run's facts.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

mod calibration;
mod cases;
mod tables;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocDiagnostics, LaneAssocMode, LinearBaseline};
use actorcast_logs::PredictionSet;
use actorcast_metrics::{ActorSelection, BootstrapConfig, ErrorKind, EvalConfig, Evaluation};
use actorcast_scene::{Prediction, Predictor, Sample, write_atomic};
use actorcast_zoo::TrainedModel;
use anyhow::Context as _;

pub use tables::{PAPER_TABLE, PaperRow, paper_row};

use crate::data::{Part, Split, write_log};
use crate::eval::{Method, Predictions};
use crate::presets::Preset;
use crate::training::TrainedSpec;

/// Everything the report needs.
pub struct Context<'a> {
    /// Run folder.
    pub run_dir: &'a Path,
    /// The report's first line (`# actorcast report: …`).
    pub heading: String,
    /// The models were trained by another run and are evaluated here (`cargo xtask evaluate`): the
    /// training and validation parts are not loaded (empty), the split names their scenes.
    pub trained_elsewhere: bool,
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
    pub methods: &'a [Method],
    /// Every method's predictions of every test scene, and each trained model's (aligned with
    /// `models`) with the raw σ̂ when it has a σ̂ calibration ([`crate::evaluate_with_raw`]).
    pub preds: &'a Predictions,
    /// The trained models, in preset order.
    pub models: &'a [Arc<TrainedModel>],
    /// Index (into `models`) of the model the ordering line and case studies use: see [`crate::best_model`].
    pub best: usize,
    /// Training facts per model.
    pub trained: &'a [TrainedSpec],
    /// Step log `(name, seconds, ran)`.
    pub steps: &'a [(String, f64, bool)],
    /// When the pipeline started.
    pub started: Instant,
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
    ctx.test.for_each_scene(|si, scene, samples| {
        if !samples.is_empty() {
            // WOMD metrics on the scene's `tracks_to_predict` when it has them, else on every
            // moving vehicle; Table 1 uses every sample either way.
            let selection = ActorSelection::for_scene(&scene.meta);
            let preds = ctx.preds.scene(si)?;
            for (m, p) in ctx.methods.iter().zip(&preds.methods) {
                eval.evaluate_selected(m.name(), samples, p, &selection)?;
            }
        }
        Ok(())
    })?;
    let metrics = eval.report()?;
    metrics.write_json(&dir.join("metrics.json"))?;
    let variants = calibration::CalibrationVariants::of(ctx)?;
    calibration::add_calibration_variants(&dir.join("metrics.json"), &variants)?;
    let raw_ac = calibration::raw_along_cross(ctx)?;
    calibration::add_along_cross_raw(&dir.join("metrics.json"), &raw_ac)?;

    let mut md = String::new();
    let best = ctx.models.get(ctx.best).map(|m| m.name().to_string()).unwrap_or_default();
    writeln!(md, "{}\n", ctx.heading)?;
    writeln!(
        md,
        "Djuric et al. (WACV 2020) §4 on our data: every method predicts the same {} test samples ({} scenes) \
         H = 30 steps (3 s at 10 Hz) ahead. Intervals are 95 % bootstrap intervals of the mean over samples. \
         Machine-readable numbers: [`metrics.json`](metrics.json).\n",
        ctx.test.len(),
        ctx.test.scene_count()
    )?;

    tables::table1_section(ctx, &mut md, &metrics)?;
    tables::ordering_section(&mut md, &metrics, &best)?;

    // Error vs horizon (Fig. 6) and reliability (Fig. 4).
    writeln!(md, "## Error vs horizon (Fig. 6)\n")?;
    for kind in ErrorKind::ALL {
        let stem = plots.join(format!("horizon_{}", kind.label().to_lowercase().replace('-', "_")));
        let files = actorcast_metrics::plot_error_vs_horizon(&metrics, kind, &format!("{} error vs horizon", kind.label()), &stem)?;
        writeln!(md, "![{} vs horizon]({})", kind.label(), rel(dir, &files.png))?;
    }
    writeln!(md)?;
    calibration::reliability_section(ctx, &mut md, &eval, &metrics, &plots)?;
    calibration::calibration_section(ctx, &mut md, &eval, &metrics, &variants, &plots)?;
    calibration::along_cross_section(ctx, &mut md, &metrics, &raw_ac, &plots)?;
    tables::womd_section(ctx, &mut md, &metrics)?;
    lane_section(ctx, &mut md)?;
    let eval_secs = t_eval.elapsed().as_secs_f64();

    // Case studies, heatmap, log.
    let t_cases = Instant::now();
    if let Some(model) = ctx.models.get(ctx.best) {
        cases::case_studies(ctx, model, &mut md)?;
        cases::heatmap_section(ctx, model, &mut md)?;
    }
    prediction_log(ctx, &mut md)?;
    let case_secs = t_cases.elapsed().as_secs_f64();

    facts_section(ctx, &mut md, eval_secs, case_secs)?;
    write_atomic(&dir.join("report.md"), md.as_bytes())?;
    Ok(())
}

/// §4 Baselines 3 on this data: what happened to each test sample under the honest lane follower
/// (`baselines::LaneAssoc::diagnose`), as rates; also written to `lane_assoc_diagnostics.json`.
fn lane_section(ctx: &Context, md: &mut String) -> anyhow::Result<()> {
    let linear = LinearBaseline::load(&ctx.run_dir.join("baselines/linear.json"))?;
    let lane = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned)?.with_progress(linear);
    let mut diag = LaneAssocDiagnostics::default();
    ctx.test.for_each_scene(|_, scene, samples| {
        if !samples.is_empty() {
            diag.merge(&lane.diagnose(scene, samples));
        }
        Ok(())
    })?;
    diag.check().map_err(|e| anyhow::anyhow!("lane-assoc diagnostics are inconsistent: {e}"))?;
    write_atomic(&ctx.run_dir.join("lane_assoc_diagnostics.json"), &serde_json::to_vec_pretty(&diag)?)?;
    writeln!(md, "## Lane follower: what happened to each test sample\n")?;
    writeln!(
        md,
        "Outcomes of the honest Lane-assoc on the {} test samples ([`lane_assoc_diagnostics.json`](lane_assoc_diagnostics.json)): \
         whether it followed a lane or fell back to the kinematic model (and why), splits, dead ends, lanes against the actor's \
         motion, and how often its choice differs from the oracle's.\n",
        ctx.test.len()
    )?;
    writeln!(md, "{}", diag.markdown())?;
    Ok(())
}

fn rel(dir: &Path, p: &Path) -> String {
    p.strip_prefix(dir).unwrap_or(p).display().to_string()
}

/// The first test scene as an MCAP log with the best model's and the UKF's predictions (opens in Foxglove).
fn prediction_log(ctx: &Context, md: &mut String) -> anyhow::Result<()> {
    if ctx.test.scene_count() == 0 {
        return Ok(());
    }
    let (scene, samples) = ctx.test.scene(0)?;
    let mut sets = Vec::new();
    let n = ctx.methods.len();
    let preds = ctx.preds.scene(0)?;
    for mi in [0, n.saturating_sub(1)] {
        let (Some(m), Some(p)) = (ctx.methods.get(mi), preds.methods.get(mi)) else { continue };
        for (s, p) in samples.iter().zip(p) {
            sets.push(to_set(m.name(), s, p));
        }
        if n == 1 {
            break;
        }
    }
    let path = ctx.run_dir.join("test_scene_predictions.mcap");
    write_log(&path, &scene, &sets)?;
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
    let n = part.scene_count().max(1) as f64;
    part.info().iter().map(|s| s.seconds).sum::<f64>() / n
}

fn facts_section(ctx: &Context, md: &mut String, eval_secs: f64, case_secs: f64) -> anyhow::Result<()> {
    writeln!(md, "## Run facts\n")?;
    writeln!(md, "- Preset `{:?}`, seed {}; machine: {}", ctx.preset.name, ctx.seed, machine())?;
    if ctx.trained_elsewhere {
        writeln!(
            md,
            "- Data: {} {} test scenes of {:.0} s on average, none of them seen by the models (their training split had {} scenes, \
             their validation split {}: `provenance.json` in each model directory); test samples {} (every {} steps); static actors removed: {}",
            ctx.split.test.len(),
            ctx.source,
            mean_seconds(ctx.test),
            ctx.split.train.len(),
            ctx.split.val.len(),
            ctx.test.len(),
            ctx.preset.eval_stride,
            ctx.test.static_removed()
        )?;
    } else {
        writeln!(
            md,
            "- Data: {} {} scenes of {:.0} s on average (split by scene {}/{}/{}); samples train {} (every {} steps), validation {}, test {} (every {} steps); static actors removed: {} train, {} test",
            ctx.split.train.len() + ctx.split.val.len() + ctx.split.test.len(),
            ctx.source,
            mean_seconds(ctx.test),
            ctx.split.train.len(),
            ctx.split.val.len(),
            ctx.split.test.len(),
            ctx.train.len(),
            ctx.preset.train_stride,
            ctx.val.len(),
            ctx.test.len(),
            ctx.preset.eval_stride,
            ctx.train.static_removed(),
            ctx.test.static_removed()
        )?;
    }
    for (i, t) in ctx.trained.iter().enumerate() {
        let r = &t.spec.model.raster;
        let prior = ctx.models.get(i).map(|m| m.config()).filter(|c| c.has_prior()).map(|c| {
            let kind = if c.linear_prior.is_some() { "the fitted linear model" } else { "constant velocity" };
            format!("; residual to {kind} × {:.1} (chosen on validation)", c.residual_scale)
        });
        writeln!(
            md,
            "- {}: raster {} px at {:.3} m/px, K = {}; {} iterations of batch {} (lr {:.0e}{}), {:.1} training samples/s{}{}{}",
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
            t.report.resumed_from.map(|i| format!(", resumed at iteration {i}")).unwrap_or_default(),
            prior.unwrap_or_default()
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

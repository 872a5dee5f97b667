//! Step 4's data: where each Eq. 5 model's σ̂ recalibration is fitted (beyond the paper).
//!
//! With [`CalibrationFit::Validation`] the map is fitted on the model's raw predictions on the
//! validation split. With [`CalibrationFit::CrossFit`] (real runs) the validation split is fold 0 and
//! the training split is cut into [`CROSS_FIT_FOLDS`]` − 1` more folds ([`cross_fit_folds`]); for each,
//! the Eq. 5 chains are trained again without it ([`Preset::cross_fit_models`]) and predict it. The map
//! is fitted on the out-of-fold predictions of all folds pooled, and each fold's *held-out* calibration
//! error (the map fitted on the other folds, applied to it) estimates what the map does on scenes it
//! has not seen, without touching the test split. Both are in [`CalibrationFitReport`], written beside
//! the model as [`CALIBRATION_FIT_FILE`].

use std::fmt::Display;
use std::path::{Path, PathBuf};

use actorcast_scene::{
    ActorCovariates, CalibrationMethod, CovariateModel, Prediction, Sample, Scene, SigmaCalibration, calibration_error, step_errors,
};
use actorcast_zoo::{DeviceKind, TrainedModel};
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::data::{Part, Split};
use crate::presets::{CROSS_FIT_FOLDS, CalibrationFit};
use crate::progress::progress_bar;

/// One fold's fit data: per-step (d, σ̂) pairs (`steps[h]` holds those of horizon step h) and the
/// actor covariates of each pair's sample (`steps[h][i]` belongs to `covariates[i]`).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct StepErrors {
    pub(crate) steps: Vec<Vec<(f64, f64)>>,
    pub(crate) covariates: Vec<ActorCovariates>,
}

impl StepErrors {
    fn is_empty(&self) -> bool {
        self.covariates.is_empty()
    }

    /// The raw errors of `preds` (with σ̂) on `samples` of `scene`, with each sample's covariates;
    /// `who` names the model in errors.
    pub(crate) fn of_scene(scene: &Scene, samples: &[Sample], preds: &[Prediction], who: &dyn Display) -> anyhow::Result<Self> {
        let steps = step_errors(samples.iter().zip(preds)).with_context(|| format!("errors of {who} on scene {}", scene.id))?;
        let covariates = samples.iter().map(|s| ActorCovariates::of(scene, &s.input)).collect();
        Ok(Self { steps, covariates })
    }
}

/// The report of one model's σ̂ calibration fit, saved as `models/<model>/`[`CALIBRATION_FIT_FILE`].
pub const CALIBRATION_FIT_FILE: &str = "calibration_fit.json";

/// One fold of [`CalibrationFit::CrossFit`] beyond the validation split (fold 0).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CrossFitFold {
    /// 1 … [`CROSS_FIT_FOLDS`]` − 1`.
    pub index: usize,
    /// Log files (relative to the run folder) its models train on: the other training folds and the
    /// validation split.
    pub train: Vec<String>,
    /// The training scenes it holds out, which its models predict.
    pub held_out: Vec<String>,
}

/// Folds 1 … [`CROSS_FIT_FOLDS`]` − 1` of a split: the training scenes (already shuffled by
/// [`crate::split_by_scene`]) cut into that many contiguous, near-equal chunks; each fold trains on
/// the rest of the training scenes plus the validation scenes, so on as many scenes as the run's own
/// model when the split is 3:1:1. Needs at least one validation scene and
/// [`CROSS_FIT_FOLDS`]` − 1` training scenes.
pub fn cross_fit_folds(split: &Split) -> anyhow::Result<Vec<CrossFitFold>> {
    let k = CROSS_FIT_FOLDS - 1;
    if split.val.is_empty() {
        bail!("cross-fitted calibration needs validation scenes (fold 0); the split has none");
    }
    let n = split.train.len();
    if n < k {
        bail!("cross-fitted calibration cuts the training scenes into {k} folds; the split has {n} training scenes");
    }
    Ok((0..k)
        .map(|f| {
            let (lo, hi) = (f * n / k, (f + 1) * n / k);
            let train = split.train[..lo].iter().chain(&split.train[hi..]).chain(&split.val).cloned().collect();
            CrossFitFold { index: f + 1, train, held_out: split.train[lo..hi].to_vec() }
        })
        .collect())
}

/// One fold's part in a [`CalibrationFitReport`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldFit {
    /// 0 for the validation split (the run's own model), 1 … for the cross-fit folds; with a
    /// validation-only fit, 0 … for the folds of the validation split's scenes.
    pub fold: usize,
    /// The model that predicted the fold, relative to the run folder.
    pub model: String,
    /// Scenes of the fold.
    pub scenes: usize,
    /// Samples of the fold.
    pub samples: usize,
    /// Mean calibration error over the horizon of the raw σ̂ on the fold.
    pub raw_calibration_error: f64,
    /// … of σ̂ mapped by the calibration fitted on the *other* folds (`None` with one fold).
    pub held_out_calibration_error: Option<f64>,
}

/// A map family scored by its held-out-fold error (see [`fit_calibration_pooled`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateFit {
    /// The family.
    pub method: CalibrationMethod,
    /// Whether σ̂ is first scaled by the actor covariates ([`actorcast_scene::CovariateModel`]).
    #[serde(default)]
    pub covariates: bool,
    /// Its mean held-out-fold calibration error.
    pub held_out_calibration_error: f64,
    /// Its mean held-out-fold negative log-likelihood per error (half-normal, nats).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_nll: Option<f64>,
}

/// How one model's σ̂ recalibration was fitted, and how well it does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFitReport {
    /// Validation split or cross-fit.
    pub fit: CalibrationFit,
    /// The per-step map family fitted (with several folds, chosen as [`fit_calibration_pooled`] says).
    pub method: CalibrationMethod,
    /// Whether the map scales σ̂ by the actor covariates first.
    #[serde(default)]
    pub covariates: bool,
    /// With several folds: every candidate family and its mean held-out-fold error.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<CandidateFit>,
    /// The folds pooled for the fit.
    pub folds: Vec<FoldFit>,
    /// Mean calibration error over the horizon of the raw σ̂, on the pooled fit data.
    pub raw_calibration_error: f64,
    /// … after the fitted map, on the same data (optimistic: the map saw it).
    pub recalibrated_calibration_error: f64,
    /// The mean over folds of [`FoldFit::held_out_calibration_error`]: the map's error on scenes it
    /// was not fitted on (`None` with one fold).
    pub held_out_calibration_error: Option<f64>,
    /// The chosen candidate's mean held-out-fold negative log-likelihood (`None` with one fold).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_nll: Option<f64>,
}

impl CalibrationFitReport {
    /// Scenes and samples of the fit data.
    pub fn totals(&self) -> (usize, usize) {
        (self.folds.iter().map(|f| f.scenes).sum(), self.folds.iter().map(|f| f.samples).sum())
    }

    /// Reads a report written by the pipeline (`None` when the file does not exist).
    pub fn load(path: &Path) -> anyhow::Result<Option<Self>> {
        match std::fs::read(path) {
            Ok(b) => Ok(Some(serde_json::from_slice(&b).with_context(|| format!("parsing {}", path.display()))?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
        }
    }
}

/// Mean calibration error over the horizon of per-step (d, σ) pairs.
fn mean_ce(steps: &[Vec<(f64, f64)>]) -> f64 {
    steps.iter().map(|e| calibration_error(e)).sum::<f64>() / steps.len().max(1) as f64
}

/// Mean half-normal negative log-likelihood ([`actorcast_metrics::half_normal_nll`]) over every
/// (d, σ) pair of every step, nats (each step weighted by its pairs).
fn mean_nll(steps: &[Vec<(f64, f64)>]) -> f64 {
    let (sum, n) = steps.iter().flatten().fold((0.0, 0usize), |(acc, n), &(d, s)| (acc + actorcast_metrics::half_normal_nll(d, s), n + 1));
    sum / n.max(1) as f64
}

/// The raw (uncalibrated) per-step errors of the model in `dir` on every `stride`-th sample of
/// `part` (in order, counted across scenes), with their actor covariates, one set per scene (in
/// scene order; a scene without kept samples gives an empty set).
fn raw_scene_errors(dir: &Path, device: DeviceKind, part: &Part, stride: usize) -> anyhow::Result<Vec<StepErrors>> {
    let model = TrainedModel::load_with(dir, device)?;
    let pb = progress_bar(part.len() as u64, "calibrate");
    let mut out = Vec::with_capacity(part.scene_count());
    let mut seen = 0usize;
    part.for_each_scene(|_, scene, samples| {
        let kept: Vec<Sample> = every_kth(&mut seen, samples.len(), stride).into_iter().map(|k| samples[k].clone()).collect();
        pb.inc(samples.len() as u64);
        if kept.is_empty() {
            out.push(StepErrors::default());
            return Ok(());
        }
        let p = model.predict_raw(scene, &kept).with_context(|| format!("{} predicting scene {}", dir.display(), scene.id))?;
        out.push(StepErrors::of_scene(scene, &kept, &p, &dir.display())?);
        Ok(())
    })?;
    pb.finish_and_clear();
    Ok(out)
}

/// The indices into a scene's `n` samples that are every `stride`-th sample counted across scenes,
/// `seen` samples having come before (updated).
pub(crate) fn every_kth(seen: &mut usize, n: usize, stride: usize) -> Vec<usize> {
    let kept = (0..n).filter(|k| (*seen + k).is_multiple_of(stride.max(1))).collect();
    *seen += n;
    kept
}

/// The stride that keeps about [`CALIBRATION_MAX_SAMPLES`] of `samples`.
pub(crate) fn fit_stride(samples: usize) -> usize {
    samples.div_ceil(CALIBRATION_MAX_SAMPLES).max(1)
}

/// The folds of a calibration fit from each source's per-scene errors (`per_source[i][scene]`):
/// one fold per source; a single source (the validation split) with at least [`CROSS_FIT_FOLDS`]
/// scenes with samples is cut into that many folds of whole scenes (every k-th scene), so the map
/// family is still chosen on scenes it was not fitted on. Each fold: (source index, scenes, errors);
/// a source's scenes without samples count in its scenes when it is one fold, and are left out of a
/// cut.
fn fit_folds(per_source: Vec<Vec<StepErrors>>) -> Vec<(usize, usize, StepErrors)> {
    let single = per_source.len() == 1;
    let mut out = Vec::new();
    for (src, scenes) in per_source.into_iter().enumerate() {
        let all = scenes.len();
        let with_samples: Vec<StepErrors> = scenes.into_iter().filter(|s| !s.is_empty()).collect();
        let k = if single && with_samples.len() >= CROSS_FIT_FOLDS { CROSS_FIT_FOLDS } else { 1 };
        for f in 0..k {
            let group: Vec<&StepErrors> = with_samples.iter().skip(f).step_by(k).collect();
            out.push((src, if k == 1 { all } else { group.len() }, pooled(group.into_iter())));
        }
    }
    out
}

/// Concatenates the errors (and covariates) of several folds.
pub(crate) fn pooled<'a>(folds: impl Iterator<Item = &'a StepErrors>) -> StepErrors {
    let mut out = StepErrors::default();
    for f in folds {
        if out.steps.is_empty() {
            out.steps = vec![Vec::new(); f.steps.len()];
        }
        for (o, s) in out.steps.iter_mut().zip(&f.steps) {
            o.extend_from_slice(s);
        }
        out.covariates.extend_from_slice(&f.covariates);
    }
    out
}

/// Maps every σ of per-step pairs through `cal` (with each pair's covariates, `covariates[i]` of
/// `steps[h][i]`).
fn mapped(cal: &SigmaCalibration, steps: &[Vec<(f64, f64)>], covariates: &[ActorCovariates]) -> anyhow::Result<Vec<Vec<(f64, f64)>>> {
    steps
        .iter()
        .enumerate()
        .map(|(h, pairs)| pairs.iter().zip(covariates).map(|(&(d, s), x)| Ok((d, cal.sigma_for(h, s, Some(x))?))).collect())
        .collect()
}

/// A σ̂ map is fitted on about this many samples at most (beyond the paper): with more fit data
/// (a run larger than memory) [`fit_calibration_pooled`] keeps every k-th sample of each fold,
/// k = ⌈samples / this⌉, so its memory is bounded whatever the data (the report's
/// [`CalibrationFloor`] on a larger test split likewise). The maps have a few dozen
/// parameters per step; at 100,000 samples a step's empirical coverage is within ±0.003 (95 %) at
/// any level, a tenth of the 0.03 calibration target.
pub const CALIBRATION_MAX_SAMPLES: usize = 100_000;

/// The map families [`fit_calibration_pooled`] chooses among with several folds, the default first
/// (it is kept on ties). Each is tried without and with the actor covariates.
pub const CALIBRATION_CANDIDATES: [CalibrationMethod; 4] = [
    CalibrationMethod::Auto { threshold: actorcast_scene::DEFAULT_CALIBRATION_THRESHOLD },
    CalibrationMethod::Scaling,
    CalibrationMethod::Quantile,
    CalibrationMethod::Isotonic,
];

/// The covariate map is chosen over the best map without covariates when its held-out negative
/// log-likelihood is lower by at least this much (nats per error) …
pub const COVARIATE_MIN_NLL_GAIN: f64 = 0.02;

/// … and its held-out calibration error is at most this much higher (the fold-to-fold spread of the
/// held-out error on real runs is about 0.01, so 0.005 is within its noise).
pub const COVARIATE_MAX_CE_LOSS: f64 = 0.005;

/// The short name of a map family in messages and the report (`auto`, `scaling`, `quantile`,
/// `isotonic`).
pub fn method_label(method: CalibrationMethod) -> &'static str {
    match method {
        CalibrationMethod::Scaling => "scaling",
        CalibrationMethod::Quantile => "quantile",
        CalibrationMethod::Isotonic => "isotonic",
        CalibrationMethod::Auto { .. } => "auto",
    }
}

/// The label of a fitted map: its family, and `+ covariates` when it has them.
pub fn map_label(method: CalibrationMethod, covariates: bool) -> String {
    if covariates { format!("{} + covariates", method_label(method)) } else { method_label(method).to_string() }
}

/// Fits `method` (with or without covariates) on `e`.
fn fit_map(e: &StepErrors, method: CalibrationMethod, covariates: bool) -> Result<SigmaCalibration, actorcast_scene::SceneError> {
    if covariates {
        SigmaCalibration::fit_errors_with_covariates(&e.steps, &e.covariates, method)
    } else {
        SigmaCalibration::fit_errors(&e.steps, method)
    }
}

/// (calibration error, NLL) of every candidate (the [`CALIBRATION_CANDIDATES`] without, then with
/// covariates) on every fold, fitted on the other folds: `out[c][i]` for candidate c, fold i. Each
/// fold's complement is pooled, and its covariate model fitted, once for all candidates.
fn held_out_scores(dir: &Path, errors: &[StepErrors]) -> anyhow::Result<Vec<Vec<(f64, f64)>>> {
    let n = CALIBRATION_CANDIDATES.len();
    let mut out = vec![Vec::with_capacity(errors.len()); 2 * n];
    for i in 0..errors.len() {
        let what = || format!("fitting the σ̂ calibration of {} without fold {i}", dir.display());
        let others = pooled(errors.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, e)| e));
        let model = CovariateModel::fit(&others.steps, &others.covariates).with_context(what)?;
        for (c, scores) in out.iter_mut().enumerate() {
            let method = CALIBRATION_CANDIDATES[c % n];
            let cal = if c < n {
                SigmaCalibration::fit_errors(&others.steps, method)
            } else {
                SigmaCalibration::fit_errors_with_covariate_model(&others.steps, &others.covariates, &model, method)
            }
            .with_context(what)?;
            let m = mapped(&cal, &errors[i].steps, &errors[i].covariates)?;
            scores.push((mean_ce(&m), mean_nll(&m)));
        }
    }
    Ok(out)
}

/// A candidate map and its held-out scores.
#[derive(Debug, Clone, PartialEq)]
struct Choice {
    method: CalibrationMethod,
    covariates: bool,
    /// Per-fold held-out calibration errors.
    held: Vec<f64>,
    /// Their mean.
    ce: f64,
    /// The mean held-out NLL.
    nll: f64,
}

/// The chosen candidate with its held-out scores, and every candidate's score. Without covariates:
/// the lowest mean held-out calibration error (the first on ties). The best covariate candidate (by
/// the same rule) replaces it when its held-out NLL is lower by at least [`COVARIATE_MIN_NLL_GAIN`]
/// and its calibration error is at most [`COVARIATE_MAX_CE_LOSS`] higher: the covariates must buy
/// resolution (a sharper σ where the actor is predictable, a wider one where not) without giving up
/// calibration.
fn choose_method(dir: &Path, errors: &[StepErrors]) -> anyhow::Result<(Choice, Vec<CandidateFit>)> {
    let mut candidates = Vec::new();
    let mut best: [Option<Choice>; 2] = [None, None];
    let scores = held_out_scores(dir, errors)?;
    for (c, h) in scores.iter().enumerate() {
        let (method, covariates) = (CALIBRATION_CANDIDATES[c % CALIBRATION_CANDIDATES.len()], c >= CALIBRATION_CANDIDATES.len());
        let n = h.len().max(1) as f64;
        let ce = h.iter().map(|v| v.0).sum::<f64>() / n;
        let nll = h.iter().map(|v| v.1).sum::<f64>() / n;
        candidates.push(CandidateFit { method, covariates, held_out_calibration_error: ce, held_out_nll: Some(nll) });
        let slot = &mut best[usize::from(covariates)];
        if slot.as_ref().is_none_or(|b| ce < b.ce) {
            *slot = Some(Choice { method, covariates, held: h.iter().map(|v| v.0).collect(), ce, nll });
        }
    }
    let [Some(plain), with] = best else { bail!("no calibration candidates") };
    let chosen = match with {
        Some(c) if c.nll <= plain.nll - COVARIATE_MIN_NLL_GAIN && c.ce <= plain.ce + COVARIATE_MAX_CE_LOSS => c,
        _ => plain,
    };
    Ok((chosen, candidates))
}

/// Fits the σ̂ calibration of the model in `dir` on the pooled raw predictions of `sources` (each a
/// model folder and the part it predicts: the model's own validation split, and with a cross-fit each
/// fold model's held-out fold), saves it into `dir` (`calibration.json`, applied by `TrainedModel`
/// from then on) and returns the report. Paths in the report are relative to `run_dir`.
///
/// Each source is a fold; a single source with at least [`CROSS_FIT_FOLDS`] scenes with samples is
/// cut into that many folds of whole scenes (every k-th scene). Each of the [`CALIBRATION_CANDIDATES`],
/// without and with the actor covariates, is scored by its mean held-out-fold calibration error and
/// negative log-likelihood (fitted on all folds but one, scored on that one); the choice
/// (`choose_method`: the lowest error, with covariates when they lower the NLL by
/// [`COVARIATE_MIN_NLL_GAIN`] for at most [`COVARIATE_MAX_CE_LOSS`] more error) is fitted on all
/// folds: it never sees the scenes it is scored on, and never a test scene. With one fold (a source of
/// fewer scenes) the map is [`CalibrationMethod::default`] without covariates.
pub fn fit_calibration_pooled(
    dir: &Path,
    device: DeviceKind,
    sources: &[(PathBuf, &Part)],
    fit: CalibrationFit,
    run_dir: &Path,
) -> anyhow::Result<CalibrationFitReport> {
    let mut per_source = Vec::with_capacity(sources.len());
    let stride = fit_stride(sources.iter().map(|(_, p)| p.len()).sum());
    if stride > 1 {
        eprintln!("[calibrate] every {stride}th sample of the fit data ({} samples at most)", CALIBRATION_MAX_SAMPLES);
    }
    for (model_dir, part) in sources {
        let scenes = raw_scene_errors(model_dir, device, part, stride)?;
        if scenes.iter().all(StepErrors::is_empty) {
            bail!("{} has no samples to fit the calibration of {} on", model_dir.display(), dir.display());
        }
        per_source.push(scenes);
    }
    // (source, scenes) and the errors of each fold.
    let (units, errors): (Vec<(usize, usize)>, Vec<StepErrors>) =
        fit_folds(per_source).into_iter().map(|(src, scenes, e)| ((src, scenes), e)).unzip();
    let ((method, covariates), held, held_nll, candidates) = if errors.len() > 1 {
        let (c, all) = choose_method(dir, &errors)?;
        ((c.method, c.covariates), c.held.into_iter().map(Some).collect::<Vec<_>>(), Some(c.nll), all)
    } else {
        ((CalibrationMethod::default(), false), vec![None; errors.len()], None, Vec::new())
    };
    let all = pooled(errors.iter());
    let cal = fit_map(&all, method, covariates).with_context(|| format!("fitting the σ̂ calibration of {}", dir.display()))?;
    let folds: Vec<FoldFit> = units
        .iter()
        .zip(&errors)
        .zip(held)
        .enumerate()
        .map(|(i, ((&(src, scenes), e), held_out))| {
            let model_dir = &sources[src].0;
            FoldFit {
                fold: i,
                model: model_dir.strip_prefix(run_dir).unwrap_or(model_dir).display().to_string(),
                scenes,
                samples: e.covariates.len(),
                raw_calibration_error: mean_ce(&e.steps),
                held_out_calibration_error: held_out,
            }
        })
        .collect();
    let held: Vec<f64> = folds.iter().filter_map(|f| f.held_out_calibration_error).collect();
    let report = CalibrationFitReport {
        fit,
        method,
        covariates,
        candidates,
        raw_calibration_error: mean_ce(&all.steps),
        recalibrated_calibration_error: mean_ce(&mapped(&cal, &all.steps, &all.covariates)?),
        held_out_calibration_error: (!held.is_empty()).then(|| held.iter().sum::<f64>() / held.len() as f64),
        held_out_nll: held_nll,
        folds,
    };
    actorcast_zoo::save_calibration(dir, &cal)?;
    Ok(report)
}

/// The lowest calibration error a σ̂ map of ours can reach on a set of errors: every one of the
/// [`CALIBRATION_CANDIDATES`], without and with the actor covariates, fitted on those very errors
/// and scored on them (beyond the paper).
///
/// It is an estimate of the best any recalibration of this σ̂ can do on these errors, not a result:
/// a map of these families fitted on other scenes is not expected to beat it, so a floor above the
/// target says recalibration alone will not reach it, and the gap between a model's recalibrated
/// error and its floor is what the map lost by being fitted on other scenes. The floor
/// comes from the shape of the errors under Eq. 4's half-normal model of the displacement: with
/// one σ̂ per step the errors' distribution over actors must itself be half-normal, and a 2-D
/// isotropic Gaussian error (Rayleigh magnitudes) scores 0.074 at the error-minimising scale (about
/// 0.087 with our maps) whatever its σ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFloor {
    /// The mean calibration error over the horizon of the best candidate, in-sample.
    pub calibration_error: f64,
    /// Its mean half-normal negative log-likelihood per error, nats.
    pub nll: f64,
    /// Its map family.
    pub method: CalibrationMethod,
    /// Whether it scales σ̂ by the actor covariates.
    pub covariates: bool,
    /// Errors per step it was fitted and scored on.
    pub samples: usize,
}

/// The [`CalibrationFloor`] of per-step (d, σ̂) pairs (`steps[h][i]` of the sample with covariates
/// `covariates[i]`): the candidate with the lowest in-sample calibration error, the first on ties.
pub fn calibration_floor(steps: &[Vec<(f64, f64)>], covariates: &[ActorCovariates]) -> anyhow::Result<CalibrationFloor> {
    if covariates.is_empty() || steps.iter().any(|s| s.len() != covariates.len()) {
        bail!("the calibration floor needs one (d, σ̂) pair per step for each of the {} samples", covariates.len());
    }
    let model = CovariateModel::fit(steps, covariates).context("fitting the covariates of the calibration floor")?;
    let mut best: Option<CalibrationFloor> = None;
    for with in [false, true] {
        for method in CALIBRATION_CANDIDATES {
            let cal = if with {
                SigmaCalibration::fit_errors_with_covariate_model(steps, covariates, &model, method)
            } else {
                SigmaCalibration::fit_errors(steps, method)
            }
            .with_context(|| format!("fitting the {} map of the calibration floor", map_label(method, with)))?;
            let m = mapped(&cal, steps, covariates)?;
            let ce = mean_ce(&m);
            if best.as_ref().is_none_or(|b| ce < b.calibration_error) {
                best = Some(CalibrationFloor {
                    calibration_error: ce,
                    nll: mean_nll(&m),
                    method,
                    covariates: with,
                    samples: covariates.len(),
                });
            }
        }
    }
    best.context("no calibration candidates")
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Fit data of per-step pairs whose actors all have the same covariates.
    fn errs(steps: Vec<Vec<(f64, f64)>>) -> StepErrors {
        let n = steps.first().map_or(0, Vec::len);
        StepErrors { steps, covariates: vec![ActorCovariates::from_values([1.0, 0.5, 0.2, 1.0]).unwrap(); n] }
    }

    /// A fixed pseudo-random sequence in [0, 1) (xorshift).
    fn uniforms(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// |N(0, 1)| by Box–Muller.
    fn half_normal(u: &mut impl FnMut() -> f64) -> f64 {
        let (a, b) = (u().max(1e-12), u());
        ((-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()).abs().max(1e-9)
    }

    fn split(train: usize, val: usize) -> Split {
        let names = |p: &str, n: usize| (0..n).map(|i| format!("{p}{i}")).collect::<Vec<_>>();
        Split { train: names("t", train), val: names("v", val), test: names("x", 2) }
    }

    #[test]
    fn folds_cover_the_training_scenes_once_and_train_on_as_many_scenes_as_the_run() {
        let s = split(33, 11);
        let folds = cross_fit_folds(&s).unwrap();
        assert_eq!(folds.len(), CROSS_FIT_FOLDS - 1);
        let mut held: Vec<String> = folds.iter().flat_map(|f| f.held_out.clone()).collect();
        held.sort();
        let mut want = s.train.clone();
        want.sort();
        assert_eq!(held, want, "every training scene is held out exactly once");
        for f in &folds {
            assert_eq!((f.held_out.len(), f.train.len()), (11, 33), "fold {}", f.index);
            assert!(f.held_out.iter().all(|h| !f.train.contains(h)), "a fold never trains on what it predicts");
            assert!(s.val.iter().all(|v| f.train.contains(v)), "the validation scenes train every fold");
            assert!(f.train.iter().all(|t| !s.test.contains(t)), "no test scene anywhere");
        }
        assert_eq!(folds.iter().map(|f| f.index).collect::<Vec<_>>(), [1, 2, 3]);
        // Uneven counts stay near-equal.
        let sizes: Vec<usize> = cross_fit_folds(&split(11, 3)).unwrap().iter().map(|f| f.held_out.len()).collect();
        assert_eq!(sizes, [3, 4, 4]);
        assert!(cross_fit_folds(&split(2, 1)).unwrap_err().to_string().contains("2 training scenes"));
        assert!(cross_fit_folds(&split(5, 0)).unwrap_err().to_string().contains("validation"));
    }

    #[test]
    fn a_single_source_is_cut_into_folds_of_whole_scenes() {
        // Scene i has i + 1 errors per step, all equal to i, over two steps.
        let scene = |i: usize| errs((0..2).map(|_| vec![(i as f64, 1.0); i + 1]).collect());
        let empty = StepErrors::default;
        // Nine scenes with samples and one without: four folds, every fourth scene.
        let mut one: Vec<_> = (0..9).map(scene).collect();
        one.insert(4, empty());
        let folds = fit_folds(vec![one]);
        assert_eq!(folds.len(), CROSS_FIT_FOLDS);
        let scenes_of = |e: &StepErrors| {
            let mut v: Vec<u64> = e.steps[0].iter().map(|p| p.0 as u64).collect();
            v.dedup();
            v
        };
        let got: Vec<(usize, usize, Vec<u64>)> = folds.iter().map(|(s, n, e)| (*s, *n, scenes_of(e))).collect();
        assert_eq!(got, vec![(0, 3, vec![0, 4, 8]), (0, 2, vec![1, 5]), (0, 2, vec![2, 6]), (0, 2, vec![3, 7])]);
        assert!(folds.iter().all(|(_, _, e)| e.steps.len() == 2 && e.steps[0] == e.steps[1] && e.covariates.len() == e.steps[0].len()));
        // Fewer scenes than folds: one fold.
        let few = fit_folds(vec![vec![scene(0), empty(), scene(1), scene(2)]]);
        assert_eq!(few.iter().map(|(s, n, e)| (*s, *n, e.steps[0].len())).collect::<Vec<_>>(), vec![(0, 4, 6)]);
        // Several sources (a cross-fit): one fold each, whatever their scene counts.
        let cross = fit_folds(vec![(0..5).map(scene).collect(), (0..2).map(scene).collect()]);
        assert_eq!(cross.iter().map(|(s, n, _)| (*s, *n)).collect::<Vec<_>>(), vec![(0, 5), (1, 2)]);
    }

    #[test]
    fn a_fit_on_more_than_its_maximum_keeps_every_kth_sample_across_scenes() {
        let sims = actorcast_sim::World::generate(&actorcast_sim::SimConfig { scenes: 3, seconds: 6.0, ..Default::default() }, 4).unwrap();
        let cfg = actorcast_zoo::ModelConfig {
            backbone: actorcast_zoo::Backbone::MobilenetV2,
            width: 0.25,
            head_size: 16,
            horizon: 4,
            decoder: actorcast_zoo::Decoder::Fc,
            loss: actorcast_zoo::LossKind::Nll,
            raster: actorcast_raster::RasterConfig::with_size_same_view(32),
            ..Default::default()
        };
        let sample_cfg = actorcast_scene::SampleConfig { horizon: 4, stride: 9, ..Default::default() };
        let part = Part::from_scenes(sims.into_iter().map(|s| std::sync::Arc::new(s.scene)).collect(), &sample_cfg).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let device = DeviceKind::Cpu.device().unwrap();
        device.seed(3);
        actorcast_zoo::save_model_dir(&cfg.init(&device), dir.path()).unwrap();
        let flat = |stride| -> Vec<(f64, f64)> {
            raw_scene_errors(dir.path(), DeviceKind::Cpu, &part, stride)
                .unwrap()
                .iter()
                .flat_map(|e| e.steps.first().cloned().unwrap_or_default())
                .collect()
        };
        let all = flat(1);
        assert_eq!(all.len(), part.len());
        assert!(all.len() > 10, "{}", all.len());
        let third = flat(3);
        assert_eq!(third, all.iter().step_by(3).copied().collect::<Vec<_>>(), "every third sample, counted across scenes");
    }

    #[test]
    fn held_out_error_sees_a_fold_the_pooled_fit_hides() {
        // Three folds calibrated alike and one whose errors are twice as large: the pooled fit looks
        // fine on its own data, but the held-out error of the odd fold shows the shift.
        let fold = |scale: f64| errs((0..2).map(|_| (1..=400).map(|i| (scale * (i as f64 / 400.0 * 2.5), 1.0)).collect()).collect());
        let errors = [fold(1.0), fold(1.0), fold(1.0), fold(2.0)];
        let all = pooled(errors.iter());
        assert_eq!((all.steps.len(), all.steps[0].len(), all.covariates.len()), (2, 1600, 1600));
        let cal = SigmaCalibration::fit_errors(&all.steps, CalibrationMethod::default()).unwrap();
        let odd = pooled(errors[..3].iter());
        let c = SigmaCalibration::fit_errors(&odd.steps, CalibrationMethod::default()).unwrap();
        let held = mean_ce(&mapped(&c, &errors[3].steps, &errors[3].covariates).unwrap());
        let own = mean_ce(&mapped(&cal, &all.steps, &all.covariates).unwrap());
        assert!(held > own + 0.1, "held-out {held} vs on the fit data {own}");
    }

    #[test]
    fn the_floor_is_near_zero_for_half_normal_errors_and_high_for_rayleigh_ones() {
        // Half-normal errors of scale 2 with σ̂ = 1: a scale map reaches them (sampling noise only).
        let mut u = uniforms(11);
        let n = 4000;
        let hn: Vec<(f64, f64)> = (0..n).map(|_| (2.0 * half_normal(&mut u), 1.0)).collect();
        let cov = vec![ActorCovariates::from_values([0.5, 0.1, 0.2, 1.0]).unwrap(); n];
        let f = calibration_floor(&[hn.clone(), hn], &cov).unwrap();
        assert!(f.calibration_error < 0.01, "{f:?}");
        assert_eq!(f.samples, n);
        // The magnitudes of 2-D isotropic Gaussian errors (Rayleigh) with one σ̂ per step: no map of
        // σ̂ gives them a half-normal shape: the error-minimising scale leaves 0.074 in theory, and
        // our maps (fitted by likelihood or to the diagram's quantiles) about 0.087.
        let ray: Vec<(f64, f64)> = (0..n).map(|_| ((-2.0 * (1.0 - u()).ln()).sqrt(), 1.0)).collect();
        let f = calibration_floor(&[ray], &cov).unwrap();
        assert!((0.072..0.1).contains(&f.calibration_error), "{f:?}");
        assert!(calibration_floor(&[vec![(1.0, 1.0)]], &cov).is_err(), "pairs and covariates must align");
    }

    #[test]
    fn the_map_family_is_the_one_with_the_lowest_held_out_error() {
        // Four folds of half-normal errors whose σ̂ is 1.5× too small; every actor alike.
        let mut u = uniforms(0x2545_f491_4f6c_dd1d);
        let errors: Vec<StepErrors> =
            (0..4).map(|_| errs((0..3).map(|_| (0..300).map(|_| (1.5 * half_normal(&mut u), 1.0)).collect()).collect())).collect();
        let dir = Path::new("model");
        let (Choice { method, covariates, held, nll, .. }, candidates) = choose_method(dir, &errors).unwrap();
        assert_eq!(candidates.len(), 2 * CALIBRATION_CANDIDATES.len());
        assert!(!covariates, "identical actors: the covariates add nothing");
        let plain: Vec<&CandidateFit> = candidates.iter().filter(|c| !c.covariates).collect();
        let min = plain.iter().map(|c| c.held_out_calibration_error).fold(f64::INFINITY, f64::min);
        let chosen = plain.iter().find(|c| c.method == method).unwrap();
        assert_eq!(chosen.held_out_calibration_error, min, "{candidates:?}");
        assert_eq!(chosen.held_out_nll, Some(nll));
        assert_eq!(held.len(), 4);
        assert!((held.iter().sum::<f64>() / 4.0 - min).abs() < 1e-12);
        // A pure scale error is what scaling fixes: its held-out error is small, the raw one is not.
        let scaling = plain.iter().find(|c| c.method == CalibrationMethod::Scaling).unwrap();
        assert!(scaling.held_out_calibration_error < 0.05, "{candidates:?}");
        assert!(mean_ce(&errors[0].steps) > 0.1, "raw {}", mean_ce(&errors[0].steps));
    }

    #[test]
    fn covariates_are_chosen_when_the_error_scale_follows_them() {
        // The error scale grows with speed (σ_true = 0.5·e^{speed/4}) while σ̂ is one number: one map
        // per step is calibrated on the pool but tells no actor apart; the covariate map is sharper.
        let fold = |seed: u64, depends: bool| {
            let mut u = uniforms(seed);
            let mut steps = vec![Vec::new(); 2];
            let mut covariates = Vec::new();
            for _ in 0..400 {
                let speed = 12.0 * u();
                let x = ActorCovariates::from_values([speed.ln_1p(), 0.2, 0.1, (3.0 * u()).floor().ln_1p()]).unwrap();
                let scale = if depends { 0.5 * (speed / 4.0).exp() } else { 1.5 };
                for st in &mut steps {
                    st.push((scale * half_normal(&mut u), 2.0));
                }
                covariates.push(x);
            }
            StepErrors { steps, covariates }
        };
        let dir = Path::new("model");
        let errors: Vec<StepErrors> = (1..=4).map(|k| fold(0x9e37_79b9_7f4a_7c15 ^ k, true)).collect();
        let (Choice { covariates, nll, .. }, candidates) = choose_method(dir, &errors).unwrap();
        assert!(covariates, "{candidates:?}");
        let best_plain = candidates.iter().filter(|c| !c.covariates).filter_map(|c| c.held_out_nll).fold(f64::INFINITY, f64::min);
        assert!(nll < best_plain - 0.2, "NLL {nll} vs {best_plain} without covariates");
        // The fitted map widens σ for fast actors and keeps its calibration on the pool.
        let all = pooled(errors.iter());
        let cal = fit_map(&all, CalibrationMethod::Quantile, true).unwrap();
        let slow = ActorCovariates::from_values([1.0f64.ln_1p(), 0.2, 0.1, 1.0f64.ln_1p()]).unwrap();
        let fast = ActorCovariates::from_values([11.0f64.ln_1p(), 0.2, 0.1, 1.0f64.ln_1p()]).unwrap();
        let (s_slow, s_fast) = (cal.sigma_for(0, 2.0, Some(&slow)).unwrap(), cal.sigma_for(0, 2.0, Some(&fast)).unwrap());
        assert!(s_fast > 4.0 * s_slow, "σ slow {s_slow}, fast {s_fast}");
        assert!(mean_ce(&mapped(&cal, &all.steps, &all.covariates).unwrap()) < 0.03);
        assert!(cal.sigma(0, 2.0).unwrap_err().to_string().contains("covariates"), "a covariate map needs them");
        // The same folds without the dependence: no covariates.
        let flat: Vec<StepErrors> = (1..=4).map(|k| fold(0x9e37_79b9_7f4a_7c15 ^ k, false)).collect();
        let (chosen, _) = choose_method(dir, &flat).unwrap();
        assert!(!chosen.covariates);
    }
}

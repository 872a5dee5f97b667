//! Evaluation: the methods of a run (baselines and trained models, each with a stable [`MethodId`])
//! and their predictions on the same test samples.

use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, LinearBaseline, UkfBaseline, UkfBaselineConfig};
use actorcast_scene::{Prediction, Predictor, Sample};
use actorcast_zoo::TrainedModel;
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::data::Part;
use crate::progress::progress_bar;

/// The stable id of an evaluated method. Tables that relate our methods to the paper's (Table 1) are
/// keyed by it, never by display names, which may change (width multipliers, variants).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(into = "String", from = "String")]
pub enum MethodId {
    /// The unscented Kalman filter baseline (`ukf`).
    Ukf,
    /// The fitted linear baseline (`linear`).
    Linear,
    /// The linear model on the state and its past positions (`linear-past`, beyond the paper): the
    /// prior of the real-data networks, shown beside them.
    LinearPast,
    /// The honest lane follower, best-aligned nearest lane (`lane-assoc`).
    LaneAssoc,
    /// The oracle lane follower that picks the candidate closest to the ground truth, the paper's
    /// Lane-assoc (`lane-assoc-oracle`).
    LaneAssocOracle,
    /// The honest lane follower holding the tracked speed (`lane-assoc-constant-speed`).
    LaneAssocConstantSpeed,
    /// A trained model: its preset key (`mnv2-lstm-eq5`, `alexnet-fade-state`, …).
    Model(String),
}

impl MethodId {
    /// The id as a string: the baselines' fixed ids, a model's preset key.
    pub fn as_str(&self) -> &str {
        match self {
            MethodId::Ukf => "ukf",
            MethodId::Linear => "linear",
            MethodId::LinearPast => "linear-past",
            MethodId::LaneAssoc => "lane-assoc",
            MethodId::LaneAssocOracle => "lane-assoc-oracle",
            MethodId::LaneAssocConstantSpeed => "lane-assoc-constant-speed",
            MethodId::Model(key) => key,
        }
    }
}

impl From<&str> for MethodId {
    fn from(s: &str) -> Self {
        match s {
            "ukf" => MethodId::Ukf,
            "linear" => MethodId::Linear,
            "linear-past" => MethodId::LinearPast,
            "lane-assoc" => MethodId::LaneAssoc,
            "lane-assoc-oracle" => MethodId::LaneAssocOracle,
            "lane-assoc-constant-speed" => MethodId::LaneAssocConstantSpeed,
            key => MethodId::Model(key.to_string()),
        }
    }
}

impl From<String> for MethodId {
    fn from(s: String) -> Self {
        MethodId::from(s.as_str())
    }
}

impl From<MethodId> for String {
    fn from(id: MethodId) -> Self {
        id.as_str().to_string()
    }
}

impl std::fmt::Display for MethodId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One evaluated method: its id and the predictor (whose `name()` is the display name).
pub struct Method {
    /// Stable id.
    pub id: MethodId,
    /// The predictor.
    pub predictor: Box<dyn Predictor>,
}

impl Method {
    /// A method from its id and predictor.
    pub fn new(id: MethodId, predictor: impl Predictor + 'static) -> Self {
        Self { id, predictor: Box::new(predictor) }
    }

    /// The display name (tables, plots, `metrics.json`).
    pub fn name(&self) -> &str {
        self.predictor.name()
    }
}

/// The baselines in table order: UKF, linear, the linear model on past positions when the run has
/// one (`past`: the prior of networks that read past positions), lane-assoc (best-aligned and
/// oracle, both following the lane for the distance the fitted linear model predicts), lane-assoc
/// at constant speed.
pub fn baseline_methods(linear: &LinearBaseline, past: Option<&LinearBaseline>) -> anyhow::Result<Vec<Method>> {
    let lane = |mode| LaneAssoc::new(LaneAssocConfig::default(), mode);
    Ok([Method::new(MethodId::Ukf, UkfBaseline::new(UkfBaselineConfig::default())), Method::new(MethodId::Linear, linear.clone())]
        .into_iter()
        .chain(past.map(|p| Method::new(MethodId::LinearPast, p.clone())))
        .chain([
            Method::new(MethodId::LaneAssoc, lane(LaneAssocMode::BestAligned)?.with_progress(linear.clone())),
            Method::new(MethodId::LaneAssocOracle, lane(LaneAssocMode::Oracle)?.with_progress(linear.clone())),
            Method::new(MethodId::LaneAssocConstantSpeed, lane(LaneAssocMode::BestAligned)?.with_label("Lane-assoc (constant speed)")),
        ])
        .collect())
}

/// A trained model as a method (id: its preset key).
pub fn model_method(key: &str, model: &Arc<TrainedModel>) -> Method {
    Method::new(MethodId::Model(key.to_string()), Arc::clone(model))
}

/// Predictions of every method for every test scene: `[method][scene]`, aligned with that scene's samples.
pub type AllPredictions = Vec<Vec<Vec<Prediction>>>;

/// The test samples of scene `si`.
pub fn scene_samples(part: &Part, si: usize) -> Vec<Sample> {
    part.samples.iter().filter(|(i, _)| *i == si).map(|(_, s)| s.clone()).collect()
}

/// Every method's predictions on every sample of `test`, scene by scene.
pub fn evaluate_all(methods: &[Method], test: &Part) -> anyhow::Result<AllPredictions> {
    Ok(evaluate_with_raw(methods, &[], test)?.preds)
}

/// [`evaluate_with_raw`]'s result.
pub struct Evaluated {
    /// `[method][test scene]` predictions, as [`evaluate_all`] gives them.
    pub preds: AllPredictions,
    /// Per model (aligned with the `models` passed in): its `[test scene]` predictions with the
    /// network's raw σ̂, for a model with a σ̂ calibration that is one of the methods; else `None`.
    pub raw: Vec<Option<Vec<Vec<Prediction>>>>,
}

/// Every method's predictions on every sample of `test` (as [`evaluate_all`]), and the raw-σ̂
/// predictions of each model of `models` that has a σ̂ calibration and is one of the methods (same
/// name): such a model predicts each scene once, with [`TrainedModel::predict_raw`], and its
/// method's predictions are those mapped by [`TrainedModel::calibrate`], which is exactly what its
/// own [`Predictor`] gives (`predict_batch`), at half the cost of predicting both.
pub fn evaluate_with_raw(methods: &[Method], models: &[Arc<TrainedModel>], test: &Part) -> anyhow::Result<Evaluated> {
    let by_scene: Vec<Vec<Sample>> = (0..test.scenes.len()).map(|si| scene_samples(test, si)).collect();
    let mut preds = Vec::with_capacity(methods.len());
    let mut raw: Vec<Option<Vec<Vec<Prediction>>>> = vec![None; models.len()];
    for m in methods.iter().map(|m| &m.predictor) {
        let pb = progress_bar(test.samples.len() as u64, "evaluate");
        pb.set_message(m.name().to_string());
        let t = Instant::now();
        let calibrated = models.iter().position(|x| x.calibration().is_some() && x.name() == m.name());
        let mut per_scene = Vec::with_capacity(by_scene.len());
        let mut raw_per_scene = Vec::new();
        for (si, samples) in by_scene.iter().enumerate() {
            let scene = &test.scenes[si];
            let what = || format!("{} on scene {}", m.name(), scene.id);
            let p = if samples.is_empty() {
                if calibrated.is_some() {
                    raw_per_scene.push(Vec::new());
                }
                Vec::new()
            } else if let Some(k) = calibrated {
                let r = models[k].predict_raw(scene, samples).with_context(what)?;
                let mut p = r.clone();
                models[k].calibrate(scene, samples, &mut p).with_context(what)?;
                raw_per_scene.push(r);
                p
            } else {
                m.predict_samples(scene, samples).with_context(what)?
            };
            if p.len() != samples.len() {
                bail!("{} returned {} predictions for {} samples", m.name(), p.len(), samples.len());
            }
            pb.inc(samples.len() as u64);
            per_scene.push(p);
        }
        pb.finish_and_clear();
        eprintln!("[evaluate] {}: {} samples in {:.1} s", m.name(), test.samples.len(), t.elapsed().as_secs_f64());
        preds.push(per_scene);
        if let Some(k) = calibrated {
            raw[k] = Some(raw_per_scene);
        }
    }
    Ok(Evaluated { preds, raw })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use actorcast_scene::{SampleConfig, SigmaCalibration, extract_samples};
    use actorcast_sim::{SimConfig, World};
    use actorcast_zoo::{Backbone, Decoder, DeviceKind, LossKind, ModelConfig};

    #[test]
    fn a_calibrated_model_predicts_once_and_gives_its_predictors_values_and_the_raw_ones() {
        let sims = World::generate(&SimConfig { scenes: 2, seconds: 6.0, ..SimConfig::default() }, 5).unwrap();
        let cfg = ModelConfig {
            backbone: Backbone::MobilenetV2,
            width: 0.25,
            head_size: 16,
            horizon: 4,
            decoder: Decoder::Lstm { hidden: 8, increments: true },
            loss: LossKind::Nll,
            raster: actorcast_raster::RasterConfig::with_size_same_view(32),
            ..ModelConfig::default()
        };
        let sample_cfg = SampleConfig { horizon: cfg.horizon, ..SampleConfig::default() };
        let mut test = Part { scenes: Vec::new(), samples: Vec::new(), static_removed: 0 };
        for (si, sim) in sims.into_iter().enumerate() {
            let samples = extract_samples(&sim.scene, &sample_cfg).unwrap();
            test.samples.extend(samples.into_iter().take(5).map(|s| (si, s)));
            test.scenes.push(Arc::new(sim.scene));
        }
        let device = DeviceKind::Cpu.device().unwrap();
        let net = cfg.init(&device);
        let calibrated = TrainedModel::from_net(net.clone(), &device)
            .unwrap()
            .with_name("calibrated")
            .with_calibration(SigmaCalibration::from_scales(&[2.0, 2.0, 3.0, 4.0]).unwrap())
            .unwrap();
        let plain = TrainedModel::from_net(net, &device).unwrap().with_name("plain");
        let models = vec![Arc::new(calibrated), Arc::new(plain)];
        let methods: Vec<Method> = models.iter().map(|m| model_method(m.name(), m)).collect();
        let got = evaluate_with_raw(&methods, &models, &test).unwrap();
        assert_eq!(got.preds, evaluate_all(&methods, &test).unwrap(), "the predictors' own values");
        assert!(got.raw[1].is_none(), "a model without a calibration has no raw copy");
        let raw = got.raw[0].as_ref().unwrap();
        for (si, scene) in test.scenes.iter().enumerate() {
            let samples = scene_samples(&test, si);
            assert_eq!(raw[si], models[0].predict_raw(scene, &samples).unwrap());
            let (r, c) = (raw[si][0].sigma.as_ref().unwrap(), got.preds[0][si][0].sigma.as_ref().unwrap());
            assert!((c[3] / r[3] - 4.0).abs() < 1e-9, "step 4 scaled ×4: {} vs {}", c[3], r[3]);
        }
    }

    #[test]
    fn method_ids_round_trip_through_strings() {
        for id in [
            MethodId::Ukf,
            MethodId::Linear,
            MethodId::LaneAssoc,
            MethodId::LaneAssocOracle,
            MethodId::LaneAssocConstantSpeed,
            MethodId::Model("mnv2-lstm-eq5".into()),
        ] {
            assert_eq!(MethodId::from(id.as_str()), id);
            let json = serde_json::to_string(&id).unwrap();
            assert_eq!(serde_json::from_str::<MethodId>(&json).unwrap(), id);
        }
    }
}

//! Evaluation: the methods of a run (baselines and trained models, each with a stable [`MethodId`])
//! and their predictions on the same test samples.

use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, LinearBaseline, UkfBaseline, UkfBaselineConfig};
use actorcast_scene::{Prediction, Predictor};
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
    let mut preds: AllPredictions = vec![Vec::with_capacity(test.scene_count()); methods.len()];
    let calibrated: Vec<Option<usize>> =
        methods.iter().map(|m| models.iter().position(|x| x.calibration().is_some() && x.name() == m.name())).collect();
    let mut raw: Vec<Option<Vec<Vec<Prediction>>>> =
        (0..models.len()).map(|k| calibrated.contains(&Some(k)).then(|| Vec::with_capacity(test.scene_count()))).collect();
    let mut seconds = vec![0.0; methods.len()];
    let pb = progress_bar(test.len() as u64, "evaluate");
    // Scene by scene, every method on each: a part that streams is read once.
    test.for_each_scene(|_, scene, samples| {
        for (mi, m) in methods.iter().map(|m| &m.predictor).enumerate() {
            let t = Instant::now();
            let what = || format!("{} on scene {}", m.name(), scene.id);
            let p = if samples.is_empty() {
                if let Some(Some(kept)) = calibrated[mi].map(|k| raw[k].as_mut()) {
                    kept.push(Vec::new());
                }
                Vec::new()
            } else if let Some(k) = calibrated[mi] {
                let r = models[k].predict_raw(scene, samples).with_context(what)?;
                let mut p = r.clone();
                models[k].calibrate(scene, samples, &mut p).with_context(what)?;
                if let Some(kept) = &mut raw[k] {
                    kept.push(r);
                }
                p
            } else {
                m.predict_samples(scene, samples).with_context(what)?
            };
            if p.len() != samples.len() {
                bail!("{} returned {} predictions for {} samples", m.name(), p.len(), samples.len());
            }
            seconds[mi] += t.elapsed().as_secs_f64();
            preds[mi].push(p);
        }
        pb.inc(samples.len() as u64);
        Ok(())
    })?;
    pb.finish_and_clear();
    for (m, secs) in methods.iter().zip(&seconds) {
        eprintln!("[evaluate] {}: {} samples in {secs:.1} s", m.name(), test.len());
    }
    Ok(Evaluated { preds, raw })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use actorcast_scene::{SampleConfig, SigmaCalibration};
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
        let sample_cfg = SampleConfig { horizon: cfg.horizon, stride: 20, ..SampleConfig::default() };
        let test = Part::from_scenes(sims.into_iter().map(|s| Arc::new(s.scene)).collect(), &sample_cfg).unwrap();
        assert!(test.len() >= 4 && test.info().iter().all(|i| i.samples > 0), "{:?}", test.info());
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
        test.for_each_scene(|si, scene, samples| {
            assert_eq!(raw[si], models[0].predict_raw(scene, samples).unwrap());
            let (r, c) = (raw[si][0].sigma.as_ref().unwrap(), got.preds[0][si][0].sigma.as_ref().unwrap());
            assert!((c[3] / r[3] - 4.0).abs() < 1e-9, "step 4 scaled ×4: {} vs {}", c[3], r[3]);
            Ok(())
        })
        .unwrap();
    }

    #[test]
    fn a_part_read_from_its_logs_gives_the_same_samples_and_predictions_as_one_in_memory() {
        let sims = World::generate(&SimConfig { scenes: 5, seconds: 6.0, ..SimConfig::default() }, 8).unwrap();
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("data")).unwrap();
        let mut files = Vec::new();
        for (i, s) in sims.iter().enumerate() {
            let name = format!("data/s{i}.mcap");
            crate::data::write_log(&dir.path().join(&name), &s.scene, &[]).unwrap();
            files.push(name);
        }
        let sample_cfg = SampleConfig { horizon: 4, stride: 7, ..SampleConfig::default() };
        let resident = Part::load(dir.path(), &files, &sample_cfg, 5).unwrap();
        let streamed = Part::load(dir.path(), &files, &sample_cfg, 4).unwrap();
        assert!(resident.is_resident() && !streamed.is_resident());
        assert_eq!(resident.info(), streamed.info());
        assert_eq!((resident.len(), resident.static_removed()), (streamed.len(), streamed.static_removed()));
        assert!(resident.len() > 10, "{}", resident.len());
        let linear = resident.fit_linear(&actorcast_baselines::LinearConfig::default()).unwrap();
        assert_eq!(linear, streamed.fit_linear(&actorcast_baselines::LinearConfig::default()).unwrap());
        let methods = baseline_methods(&linear, None).unwrap();
        assert_eq!(evaluate_all(&methods, &resident).unwrap(), evaluate_all(&methods, &streamed).unwrap());
        for i in [0, 4] {
            assert_eq!(resident.scene(i).unwrap().1, streamed.scene(i).unwrap().1);
        }
        let kept = streamed.retain(|s| s.id != resident.info()[1].id);
        assert_eq!(kept.scene_count(), 4);
        assert_eq!(kept.scene(1).unwrap().0.id, resident.info()[2].id, "the scenes after a dropped one move up");

        // A log rewritten with another scene after the part was loaded is named, not read as the old one.
        let again = Part::load(dir.path(), &files, &sample_cfg, 0).unwrap();
        crate::data::write_log(&dir.path().join(&files[3]), &sims[0].scene, &[]).unwrap();
        let err = again.for_each_scene(|_, _, _| Ok(())).unwrap_err().to_string();
        assert!(err.contains("s3.mcap") && err.contains("a log changed during the run"), "{err}");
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

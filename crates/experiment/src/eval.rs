//! Evaluation: the methods of a run (baselines and trained models, each with a stable [`MethodId`])
//! and their predictions on the same test samples.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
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

/// One test scene's predictions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenePredictions {
    /// `[method]`, aligned with the scene's samples.
    pub methods: Vec<Vec<Prediction>>,
    /// Per model (aligned with the `models` given to [`evaluate_with_raw`]): its predictions with
    /// the network's raw σ̂, for a model with a σ̂ calibration that is one of the methods; else `None`.
    pub raw: Vec<Option<Vec<Prediction>>>,
}

/// Every method's predictions on every scene of a test part, as [`evaluate_with_raw`] made them:
/// in memory for a part in memory; for a part that streams from its logs, one CBOR file per scene
/// in a folder of the run, read back scene by scene ([`Predictions::scene`]) and removed with
/// this value, so the evaluation's memory does not grow with the test split either.
#[derive(Debug)]
pub struct Predictions {
    scenes: usize,
    store: PredictionStore,
}

#[derive(Debug)]
enum PredictionStore {
    Memory(Vec<ScenePredictions>),
    Spilled(PathBuf),
}

impl Predictions {
    /// Number of scenes.
    pub fn scene_count(&self) -> usize {
        self.scenes
    }

    /// Scene `si`'s predictions.
    pub fn scene(&self, si: usize) -> anyhow::Result<Cow<'_, ScenePredictions>> {
        if si >= self.scenes {
            bail!("test scene {si} of {} has no predictions", self.scenes);
        }
        Ok(match &self.store {
            PredictionStore::Memory(v) => Cow::Borrowed(&v[si]),
            PredictionStore::Spilled(dir) => {
                let p = spill_file(dir, si);
                let f = std::fs::File::open(&p).with_context(|| format!("opening {}", p.display()))?;
                Cow::Owned(ciborium::from_reader(std::io::BufReader::new(f)).with_context(|| format!("reading {}", p.display()))?)
            }
        })
    }

    /// Method `mi`'s predictions of scene `si`.
    pub fn method(&self, si: usize, mi: usize) -> anyhow::Result<Vec<Prediction>> {
        let n = |s: &ScenePredictions| s.methods.len();
        match self.scene(si)? {
            Cow::Borrowed(s) => s.methods.get(mi).cloned(),
            Cow::Owned(mut s) => (mi < n(&s)).then(|| s.methods.swap_remove(mi)),
        }
        .with_context(|| format!("no method {mi} among the predictions of test scene {si}"))
    }

    /// Model `k`'s raw-σ̂ predictions of scene `si` (`None` for a model without a calibration).
    pub fn raw(&self, si: usize, k: usize) -> anyhow::Result<Option<Vec<Prediction>>> {
        Ok(match self.scene(si)? {
            Cow::Borrowed(s) => s.raw.get(k).cloned().flatten(),
            Cow::Owned(mut s) => (k < s.raw.len()).then(|| s.raw.swap_remove(k)).flatten(),
        })
    }

    /// Every scene's predictions as `[method][scene]` (read back into memory when spilled).
    pub fn all(&self) -> anyhow::Result<AllPredictions> {
        let mut out: AllPredictions = Vec::new();
        for si in 0..self.scenes {
            let s = self.scene(si)?.into_owned();
            out.resize_with(s.methods.len(), Vec::new);
            for (m, p) in out.iter_mut().zip(s.methods) {
                m.push(p);
            }
        }
        Ok(out)
    }
}

impl Drop for Predictions {
    fn drop(&mut self) {
        if let PredictionStore::Spilled(dir) = &self.store {
            // A leftover folder would be removed by the next evaluation into the same run.
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

fn spill_file(dir: &Path, si: usize) -> PathBuf {
    dir.join(format!("scene-{si:06}.cbor"))
}

/// Every method's predictions on every sample of `test`, scene by scene (`[method][scene]`).
pub fn evaluate_all(methods: &[Method], test: &Part, work_dir: &Path) -> anyhow::Result<AllPredictions> {
    evaluate_with_raw(methods, &[], test, work_dir)?.all()
}

/// Every method's predictions on every sample of `test` (as [`evaluate_all`]), and the raw-σ̂
/// predictions of each model of `models` that has a σ̂ calibration and is one of the methods (same
/// name): such a model predicts each scene once, with [`TrainedModel::predict_raw`], and its
/// method's predictions are those mapped by [`TrainedModel::calibrate`], which is exactly what its
/// own [`Predictor`] gives (`predict_batch`), at half the cost of predicting both. A part that
/// streams from its logs is read once, and its predictions are spilled under
/// `work_dir/predictions/` ([`Predictions`]).
pub fn evaluate_with_raw(methods: &[Method], models: &[Arc<TrainedModel>], test: &Part, work_dir: &Path) -> anyhow::Result<Predictions> {
    let calibrated: Vec<Option<usize>> =
        methods.iter().map(|m| models.iter().position(|x| x.calibration().is_some() && x.name() == m.name())).collect();
    let spill = (!test.is_resident()).then(|| work_dir.join("predictions"));
    if let Some(dir) = &spill {
        if dir.exists() {
            std::fs::remove_dir_all(dir).with_context(|| format!("removing the stale {}", dir.display()))?;
        }
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut kept = Vec::new();
    let mut seconds = vec![0.0; methods.len()];
    let pb = progress_bar(test.len() as u64, "evaluate");
    // Scene by scene, every method on each: a part that streams is read once.
    test.for_each_scene(|si, scene, samples| {
        let mut sp = ScenePredictions { methods: Vec::with_capacity(methods.len()), raw: vec![None; models.len()] };
        for (mi, m) in methods.iter().map(|m| &m.predictor).enumerate() {
            let t = Instant::now();
            let what = || format!("{} on scene {}", m.name(), scene.id);
            let p = if samples.is_empty() {
                if let Some(k) = calibrated[mi] {
                    sp.raw[k] = Some(Vec::new());
                }
                Vec::new()
            } else if let Some(k) = calibrated[mi] {
                let r = models[k].predict_raw(scene, samples).with_context(what)?;
                let mut p = r.clone();
                models[k].calibrate(scene, samples, &mut p).with_context(what)?;
                sp.raw[k] = Some(r);
                p
            } else {
                m.predict_samples(scene, samples).with_context(what)?
            };
            if p.len() != samples.len() {
                bail!("{} returned {} predictions for {} samples", m.name(), p.len(), samples.len());
            }
            seconds[mi] += t.elapsed().as_secs_f64();
            sp.methods.push(p);
        }
        match &spill {
            Some(dir) => {
                let p = spill_file(dir, si);
                let f = std::fs::File::create(&p).with_context(|| format!("creating {}", p.display()))?;
                let mut w = std::io::BufWriter::new(f);
                ciborium::into_writer(&sp, &mut w).with_context(|| format!("writing {}", p.display()))?;
                std::io::Write::flush(&mut w).with_context(|| format!("writing {}", p.display()))?;
            }
            None => kept.push(sp),
        }
        pb.inc(samples.len() as u64);
        Ok(())
    })?;
    pb.finish_and_clear();
    for (m, secs) in methods.iter().zip(&seconds) {
        eprintln!("[evaluate] {}: {} samples in {secs:.1} s", m.name(), test.len());
    }
    let store = match spill {
        Some(dir) => PredictionStore::Spilled(dir),
        None => PredictionStore::Memory(kept),
    };
    Ok(Predictions { scenes: test.scene_count(), store })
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
        let work = tempfile::tempdir().unwrap();
        let got = evaluate_with_raw(&methods, &models, &test, work.path()).unwrap();
        assert_eq!(got.all().unwrap(), evaluate_all(&methods, &test, work.path()).unwrap(), "the predictors' own values");
        assert!(!work.path().join("predictions").exists(), "a part in memory keeps its predictions in memory");
        test.for_each_scene(|si, scene, samples| {
            assert!(got.raw(si, 1).unwrap().is_none(), "a model without a calibration has no raw copy");
            let raw = got.raw(si, 0).unwrap().unwrap();
            assert_eq!(raw, models[0].predict_raw(scene, samples).unwrap());
            let (r, c) = (raw[0].sigma.as_ref().unwrap(), got.method(si, 0).unwrap()[0].sigma.clone().unwrap());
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
        let resident = Part::load(dir.path(), &files, &sample_cfg, true).unwrap();
        let streamed = Part::load(dir.path(), &files, &sample_cfg, false).unwrap();
        assert!(resident.is_resident() && !streamed.is_resident());
        assert_eq!(resident.info(), streamed.info());
        assert_eq!((resident.len(), resident.static_removed()), (streamed.len(), streamed.static_removed()));
        assert!(resident.len() > 10, "{}", resident.len());
        let linear = resident.fit_linear(&actorcast_baselines::LinearConfig::default()).unwrap();
        assert_eq!(linear, streamed.fit_linear(&actorcast_baselines::LinearConfig::default()).unwrap());
        let methods = baseline_methods(&linear, None).unwrap();
        let in_memory = evaluate_with_raw(&methods, &[], &resident, dir.path()).unwrap();
        let spilled = evaluate_with_raw(&methods, &[], &streamed, dir.path()).unwrap();
        // The streamed part's predictions wait on disk, one file per scene, until they are dropped.
        let spill = dir.path().join("predictions");
        assert_eq!(std::fs::read_dir(&spill).unwrap().count(), 5);
        assert_eq!((in_memory.scene_count(), spilled.scene_count()), (5, 5));
        assert_eq!(in_memory.all().unwrap(), spilled.all().unwrap());
        assert_eq!(in_memory.method(3, 1).unwrap(), spilled.method(3, 1).unwrap());
        assert!(spilled.scene(5).is_err());
        drop(spilled);
        assert!(!spill.exists(), "the spilled predictions are removed with them");
        for i in [0, 4] {
            assert_eq!(resident.scene(i).unwrap().1, streamed.scene(i).unwrap().1);
        }
        let kept = streamed.retain(|s| s.id != resident.info()[1].id);
        assert_eq!(kept.scene_count(), 4);
        assert_eq!(kept.scene(1).unwrap().0.id, resident.info()[2].id, "the scenes after a dropped one move up");

        // A log rewritten with another scene after the part was loaded is named, not read as the old one.
        let again = Part::load(dir.path(), &files, &sample_cfg, false).unwrap();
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

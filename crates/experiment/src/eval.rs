//! Evaluation: the methods of a run (baselines and trained models, each with a stable [`MethodId`])
//! and their predictions on the same test samples.

use std::sync::Arc;
use std::time::Instant;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, LinearBaseline, UkfBaseline, UkfBaselineConfig};
use actorcast_scene::{Prediction, Predictor, Sample};
use actorcast_zoo::TrainedModel;
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::data::{Part, bar};

/// The stable id of an evaluated method. Tables that relate our methods to the paper's (Table 1) are
/// keyed by it, never by display names, which may change (width multipliers, variants).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(into = "String", from = "String")]
pub enum MethodId {
    /// The unscented Kalman filter baseline (`ukf`).
    Ukf,
    /// The fitted linear baseline (`linear`).
    Linear,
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

/// The baselines in table order: UKF, linear, lane-assoc (best-aligned and oracle, both following
/// the lane for the distance the fitted linear model predicts), lane-assoc at constant speed.
pub fn baseline_methods(linear: &LinearBaseline) -> anyhow::Result<Vec<Method>> {
    let lane = |mode| LaneAssoc::new(LaneAssocConfig::default(), mode);
    Ok(vec![
        Method::new(MethodId::Ukf, UkfBaseline::new(UkfBaselineConfig::default())),
        Method::new(MethodId::Linear, linear.clone()),
        Method::new(MethodId::LaneAssoc, lane(LaneAssocMode::BestAligned)?.with_progress(linear.clone())),
        Method::new(MethodId::LaneAssocOracle, lane(LaneAssocMode::Oracle)?.with_progress(linear.clone())),
        Method::new(MethodId::LaneAssocConstantSpeed, lane(LaneAssocMode::BestAligned)?.with_label("Lane-assoc (constant speed)")),
    ])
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
    let by_scene: Vec<Vec<Sample>> = (0..test.scenes.len()).map(|si| scene_samples(test, si)).collect();
    let mut out = Vec::with_capacity(methods.len());
    for m in methods.iter().map(|m| &m.predictor) {
        let pb = bar(test.samples.len() as u64, "evaluate");
        pb.set_message(m.name().to_string());
        let t = Instant::now();
        let mut per_scene = Vec::with_capacity(by_scene.len());
        for (si, samples) in by_scene.iter().enumerate() {
            let p = if samples.is_empty() {
                Vec::new()
            } else {
                m.predict_samples(&test.scenes[si], samples).with_context(|| format!("{} on scene {}", m.name(), test.scenes[si].id))?
            };
            if p.len() != samples.len() {
                bail!("{} returned {} predictions for {} samples", m.name(), p.len(), samples.len());
            }
            pb.inc(samples.len() as u64);
            per_scene.push(p);
        }
        pb.finish_and_clear();
        eprintln!("[evaluate] {}: {} samples in {:.1} s", m.name(), test.samples.len(), t.elapsed().as_secs_f64());
        out.push(per_scene);
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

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

use actorcast_scene::{DVec2, LaneId, Map, PredictError, Prediction, Predictor, PredictorInput, Sample, Scene, normalize_angle};
use actorcast_tracking::propagate;
use serde::{Deserialize, Serialize};

use crate::error::BaselineError;
use crate::linear::LinearBaseline;
use crate::pursuit::{ArcPath, PurePursuitConfig, follow_path, follow_path_distances, travel};
use crate::ukf::propagate_stopping;

/// Which candidate path the lane-association baseline reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LaneAssocMode {
    /// "Lane-assoc (oracle)": the candidate with the lowest average displacement error against the
    /// ground truth — what the paper reports ("If there are multiple associated lanes, the one with
    /// the lowest error was reported"). It looks at the future: an upper bound, not a predictor.
    Oracle,
    /// "Lane-assoc": the honest choice made without the future — the candidate whose lane is best
    /// aligned with the current pose (lowest lateral-distance + heading-difference cost), ties broken
    /// by the straightest path.
    BestAligned,
}

/// How the speed evolves along the followed path ("speed from the current state").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SpeedProfile {
    /// The current speed, held (default: on tracked data the acceleration estimate is the noisiest
    /// state, and extrapolating it for 3 s costs more along-track error than it saves).
    Constant,
    /// The current longitudinal acceleration applied, speed clamped at ≥ 0 (a braking vehicle stops).
    ConstantAcceleration,
}

/// How [`LaneAssocMode::BestAligned`] picks among the candidate paths (without the future).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HonestChoice {
    /// The lowest association cost (`lateral / radius + heading_weight · |Δheading| / max_heading_diff`);
    /// among candidates within `tie_tolerance` of it (the branches of one lane share its cost), the
    /// straightest path. Blind at splits: a turning actor is sent straight on.
    Straightest,
    /// (default) The candidate whose first [`LaneAssocConfig::choice_steps`] predicted points lie
    /// closest to the actor's own kinematic extrapolation (the progress model's prediction with
    /// [`LaneAssoc::with_progress`], otherwise CTRA; both use the current yaw rate), plus
    /// `choice_cost_weight` × the association cost: at a split the branch the actor has started to
    /// turn into wins.
    Kinematic,
}

/// What the baseline does when it cannot follow a lane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LaneFallback {
    /// The tracker's CTRA propagation (the UKF baseline's prediction; stopping at zero speed under
    /// [`SpeedProfile::ConstantAcceleration`]).
    Ctra,
    /// Constant velocity along the current heading.
    ConstantVelocity,
}

/// Settings of the lane-association baseline (§4 Baselines 3). Defaults follow the paper where it
/// gives a number (the 5 m radius) and common practice otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LaneAssocConfig {
    /// Association radius: lanes whose centerline passes within this distance, metres (default 5, §4).
    pub radius: f64,
    /// Largest heading difference between the actor and the lane direction at its nearest point,
    /// degrees (default 45°): lanes beyond it (e.g. the opposite direction, crossing lanes) are not
    /// associated.
    pub max_heading_diff_deg: f64,
    /// Most candidate paths per associated lane (branches through successors, default 6).
    pub max_paths_per_lane: usize,
    /// Most candidate paths in total (default 24).
    pub max_paths: usize,
    /// Most lanes chained in one path (default 12; also guards against cycles).
    pub max_path_lanes: usize,
    /// Pure Pursuit settings.
    pub pursuit: PurePursuitConfig,
    /// Speed profile (default [`SpeedProfile::Constant`]).
    pub speed: SpeedProfile,
    /// Below this speed (m/s) an actor that is not accelerating is predicted stationary (default 0.1).
    pub min_speed: f64,
    /// What to do without an associated lane, or for an actor driving backwards (default CTRA).
    pub fallback: LaneFallback,
    /// Best-aligned cost weights: cost = lateral / radius + w·|Δheading| / max_heading_diff
    /// (default w = 1).
    pub heading_weight: f64,
    /// Candidates whose cost is within this of the best count as tied and are split by straightness
    /// (default 0.05).
    pub tie_tolerance: f64,
    /// Follow a path parallel to the lane centerline at the actor's current signed lateral offset
    /// instead of converging onto the centerline (default `true`: on real WOMD maps a vehicle's
    /// offset from the mapped centerline mostly persists over 3 s — a lane missing from the map, a
    /// parked row, a wide lane — and snapping onto the centerline cost 0.12 m of the oracle's
    /// cross-track error, see `docs/crates/baselines.md`).
    pub keep_lateral_offset: bool,
    /// With `keep_lateral_offset`, the offset decays as exp(−t/τ) along the path (t = distance /
    /// mean speed); τ in seconds, 0 = the offset is kept unchanged (default 0).
    pub lateral_offset_decay_s: f64,
    /// How the honest mode chooses among candidates (default [`HonestChoice::Kinematic`]).
    pub choice: HonestChoice,
    /// Steps of the kinematic extrapolation compared with each candidate (default 20 = 2 s).
    pub choice_steps: usize,
    /// Weight of the association cost (≤ 2) in metres added to the kinematic distance (default 0.5).
    pub choice_cost_weight: f64,
    /// Poor association: when even the candidate closest to the kinematic extrapolation is on
    /// average farther than this from it over `choice_steps`, metres, no lane explains the motion and
    /// the baseline falls back ([`FallbackReason::PoorAssociation`]; both modes, decided without the
    /// future). 0 disables it (default 0.7 m).
    pub max_kinematic_distance: f64,
    /// H for samples without a ground-truth future (default 30).
    pub horizon: usize,
}

impl Default for LaneAssocConfig {
    fn default() -> Self {
        Self {
            radius: 5.0,
            max_heading_diff_deg: 45.0,
            max_paths_per_lane: 6,
            max_paths: 24,
            max_path_lanes: 12,
            pursuit: PurePursuitConfig::default(),
            speed: SpeedProfile::Constant,
            min_speed: 0.1,
            fallback: LaneFallback::Ctra,
            heading_weight: 1.0,
            tie_tolerance: 0.05,
            keep_lateral_offset: true,
            lateral_offset_decay_s: 0.0,
            choice: HonestChoice::Kinematic,
            choice_steps: 20,
            choice_cost_weight: 0.5,
            max_kinematic_distance: 0.7,
            horizon: 30,
        }
    }
}

impl LaneAssocConfig {
    /// Checks the numbers make sense.
    pub fn validate(&self) -> Result<(), BaselineError> {
        let bad = |field, reason: String| Err(BaselineError::Invalid { record: "lane-assoc config".into(), field, reason });
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return bad("radius", format!("{} m is not positive", self.radius));
        }
        if !(self.max_heading_diff_deg > 0.0 && self.max_heading_diff_deg <= 180.0) {
            return bad("max_heading_diff_deg", format!("{}° is not in (0, 180]", self.max_heading_diff_deg));
        }
        if self.max_paths_per_lane == 0 || self.max_paths == 0 || self.max_path_lanes == 0 {
            return bad("max_paths", "path limits must be at least 1".into());
        }
        if !(self.min_speed.is_finite() && self.min_speed >= 0.0) {
            return bad("min_speed", format!("{} m/s is not ≥ 0", self.min_speed));
        }
        if !(self.heading_weight.is_finite() && self.heading_weight >= 0.0 && self.tie_tolerance.is_finite() && self.tie_tolerance >= 0.0) {
            return bad("heading_weight", "weights must be finite and ≥ 0".into());
        }
        if !(self.lateral_offset_decay_s.is_finite() && self.lateral_offset_decay_s >= 0.0) {
            return bad("lateral_offset_decay_s", format!("{} s is not ≥ 0", self.lateral_offset_decay_s));
        }
        if self.choice_steps == 0 {
            return bad("choice_steps", "must be at least 1".into());
        }
        if !(self.choice_cost_weight.is_finite() && self.choice_cost_weight >= 0.0) {
            return bad("choice_cost_weight", format!("{} is not ≥ 0", self.choice_cost_weight));
        }
        if !(self.max_kinematic_distance.is_finite() && self.max_kinematic_distance >= 0.0) {
            return bad("max_kinematic_distance", format!("{} m is not ≥ 0", self.max_kinematic_distance));
        }
        self.pursuit.validate()
    }
}

/// How one lane-assoc prediction was made (for reports: association and fallback rates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaneAssocInfo {
    /// The lane whose path was chosen (its first lane), when one was followed.
    pub lane: Option<LaneId>,
    /// Number of candidate paths considered.
    pub candidates: usize,
    /// Why no lane was followed, when none was.
    pub fallback: Option<FallbackReason>,
}

/// Why lane-assoc did not follow a lane for a sample (see [`LaneAssocInfo::fallback`] and
/// [`crate::LaneAssocDiagnostics`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FallbackReason {
    /// The state (or the grid step) is not finite: predicted stationary.
    NonFinite,
    /// Standing still (speed below [`LaneAssocConfig::min_speed`] without acceleration, or a progress
    /// model predicting < 1 mm of travel): predicted stationary.
    Stationary,
    /// Driving backwards (v < 0): the fallback prediction.
    Reversing,
    /// No lane centerline within [`LaneAssocConfig::radius`]: the fallback prediction.
    NoLaneInRadius,
    /// Lanes within the radius, but none within [`LaneAssocConfig::max_heading_diff_deg`] of the
    /// actor's heading (opposite or crossing lanes only): the fallback prediction.
    HeadingGate,
    /// Candidates exist, but none agrees with the actor's kinematic extrapolation within
    /// [`LaneAssocConfig::max_kinematic_distance`] (a lane change, a turn into a driveway, a lane
    /// missing from the map): the fallback prediction.
    PoorAssociation,
    /// Pure pursuit on the chosen path gave a non-finite point: the fallback prediction.
    NonFinitePath,
}

impl FallbackReason {
    /// Every reason, in a stable order (the order of [`crate::LaneAssocDiagnostics`]'s fields).
    pub const ALL: [FallbackReason; 7] = [
        FallbackReason::NonFinite,
        FallbackReason::Stationary,
        FallbackReason::Reversing,
        FallbackReason::NoLaneInRadius,
        FallbackReason::HeadingGate,
        FallbackReason::PoorAssociation,
        FallbackReason::NonFinitePath,
    ];

    /// A short stable label (`"non-finite"`, `"stationary"`, `"reversing"`, `"no lane in radius"`,
    /// `"heading gate"`, `"poor association"`, `"non-finite path"`).
    pub fn as_str(self) -> &'static str {
        match self {
            FallbackReason::NonFinite => "non-finite",
            FallbackReason::Stationary => "stationary",
            FallbackReason::Reversing => "reversing",
            FallbackReason::NoLaneInRadius => "no lane in radius",
            FallbackReason::HeadingGate => "heading gate",
            FallbackReason::PoorAssociation => "poor association",
            FallbackReason::NonFinitePath => "non-finite path",
        }
    }

    /// Whether the prediction is the stationary one (all points at the actor-frame origin) rather
    /// than the fallback model's.
    pub fn is_stationary(self) -> bool {
        matches!(self, FallbackReason::NonFinite | FallbackReason::Stationary)
    }
}

impl std::fmt::Display for FallbackReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// "Lane-assoc" (§4 Baselines 3; Bertha 2015 lane association, Coulter 1992 Pure Pursuit, Chen & Tan
/// 1999 dynamic lookahead): associate the actor with compatible lanes within 5 m, follow each lane and
/// its successors (a bounded set of branching candidate paths) with Pure Pursuit on a kinematic
/// vehicle, and report one candidate per [`LaneAssocMode`].
///
/// How far along the lane the vehicle gets is either [`LaneAssocConfig::speed`] applied to the current
/// state, or, with [`LaneAssoc::with_progress`], the path length of a fitted [`LinearBaseline`]'s
/// prediction: the lane gives the shape of the path, the learned state model the distance covered (the
/// paper names no speed model; its lane-assoc's along-track error, 1.09 m, is close to its linear
/// model's 1.03 m and well below the UKF's 1.21 m, which a constant-speed profile does not reach on
/// stop-and-go traffic).
#[derive(Debug, Clone)]
pub struct LaneAssoc {
    config: LaneAssocConfig,
    mode: LaneAssocMode,
    progress: Option<LinearBaseline>,
    label: Option<String>,
}

/// One candidate path: a lane from the actor's projection on, continued through successors.
pub(crate) struct Candidate {
    /// The associated (first) lane.
    pub(crate) lane: LaneId,
    /// Best-aligned cost of the associated lane.
    pub(crate) cost: f64,
    /// The path (world frame, ≥ 2 points).
    pub(crate) path: Vec<DVec2>,
    /// Its length, metres.
    pub(crate) length: f64,
    /// Whether it ended at a lane without successors before the needed length.
    pub(crate) dead_end: bool,
    /// Direction of the associated lane at the actor's projection, radians.
    pub(crate) lane_heading: f64,
}

/// Everything decided about one sample before a path is chosen.
pub(crate) struct Plan {
    /// Number of points to predict.
    pub(crate) h: usize,
    /// Cumulative distance per step from the progress model, when there is one.
    pub(crate) learned: Option<Vec<f64>>,
    /// Distance the actor covers over the horizon, metres.
    pub(crate) travel: f64,
    /// Path length wanted (travel + the last lookahead + 1 m).
    pub(crate) need: f64,
    /// Lanes within the radius (before the heading gate).
    pub(crate) lanes_in_radius: usize,
    /// Whether the nearest lane within the radius runs against the actor's heading (> 135°).
    pub(crate) nearest_opposite: bool,
    /// Candidate paths (empty when falling back).
    pub(crate) cands: Vec<Candidate>,
    /// Why no lane is followed, when none is.
    pub(crate) fallback: Option<FallbackReason>,
}

/// The candidates' predictions and the honest choice among them.
pub(crate) struct Decision {
    /// Pure pursuit along each candidate, actor frame.
    pub(crate) runs: Vec<Vec<DVec2>>,
    /// The honest choice.
    pub(crate) honest: Option<usize>,
    /// No candidate agrees with the kinematic extrapolation ([`FallbackReason::PoorAssociation`]).
    pub(crate) poor: bool,
}

impl Decision {
    /// The oracle choice: the candidate with the lowest average displacement against `truth`.
    pub(crate) fn oracle(&self, truth: &[DVec2]) -> Option<usize> {
        self.runs
            .iter()
            .map(|r| mean_displacement(r, truth))
            .enumerate()
            .filter(|x| x.1.is_finite())
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|x| x.0)
    }
}

impl LaneAssoc {
    /// A baseline with these settings (validated).
    pub fn new(config: LaneAssocConfig, mode: LaneAssocMode) -> Result<Self, BaselineError> {
        config.validate()?;
        Ok(Self { config, mode, progress: None, label: None })
    }

    /// Takes the distance travelled along the followed path at each step from `model`'s prediction for
    /// the sample's state (the length of the polyline through its predicted points); when no lane can be
    /// followed, or the actor reverses, the prediction is `model`'s own.
    pub fn with_progress(mut self, model: LinearBaseline) -> Self {
        self.progress = Some(model);
        self
    }

    /// Reports under `label` instead of the mode's name (e.g. to show two speed profiles side by side).
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = Some(label.into());
        self
    }

    /// The learned progress model, if any.
    pub fn progress(&self) -> Option<&LinearBaseline> {
        self.progress.as_ref()
    }

    /// The settings.
    pub fn config(&self) -> &LaneAssocConfig {
        &self.config
    }

    /// The mode.
    pub fn mode(&self) -> LaneAssocMode {
        self.mode
    }

    /// Predicts one labelled sample on `map` with grid step `dt`, with how it was done. The oracle
    /// mode picks its candidate with the sample's ground truth; the honest mode ignores it.
    pub fn predict_one(&self, map: &Map, sample: &Sample, dt: f64) -> (Prediction, LaneAssocInfo) {
        self.predict_with(map, &sample.input, Some(&sample.future), dt)
    }

    /// Predicts one input (no labels: online use) on `map` with grid step `dt`, with how it was
    /// done. With no ground truth the oracle mode chooses as the honest one does.
    pub fn predict_input(&self, map: &Map, input: &PredictorInput, dt: f64) -> (Prediction, LaneAssocInfo) {
        self.predict_with(map, input, None, dt)
    }

    fn predict_with(&self, map: &Map, sample: &PredictorInput, truth: Option<&[DVec2]>, dt: f64) -> (Prediction, LaneAssocInfo) {
        let plan = self.plan(map, sample, dt);
        let done = |points: Vec<DVec2>, lane, fallback| {
            (Prediction { points, sigma: None, sigma_along_cross: None }, LaneAssocInfo { lane, candidates: plan.cands.len(), fallback })
        };
        if let Some(reason) = plan.fallback {
            return done(self.fallback_points(sample, &plan, reason, dt), None, Some(reason));
        }
        let dec = self.decide(&plan, sample, dt);
        if dec.poor {
            let r = FallbackReason::PoorAssociation;
            return done(self.fallback_points(sample, &plan, r, dt), None, Some(r));
        }
        let chosen = match self.mode {
            LaneAssocMode::Oracle => match truth {
                Some(future) if future.len() == plan.h => dec.oracle(future),
                _ => dec.honest,
            },
            _ => dec.honest,
        };
        match chosen.map(|i| (i, &dec.runs[i])) {
            Some((i, pts)) if pts.iter().all(|p| p.is_finite()) => done(pts.clone(), Some(plan.cands[i].lane), None),
            _ => {
                let r = FallbackReason::NonFinitePath;
                done(self.fallback_points(sample, &plan, r, dt), None, Some(r))
            }
        }
    }

    /// Runs every candidate and makes the honest choice (and the poor-association decision).
    pub(crate) fn decide(&self, plan: &Plan, sample: &PredictorInput, dt: f64) -> Decision {
        let cfg = &self.config;
        let runs: Vec<Vec<DVec2>> = plan.cands.iter().map(|c| self.run(plan, c, sample, dt)).collect();
        match cfg.choice {
            HonestChoice::Straightest => {
                let best_cost = plan.cands.iter().map(|c| c.cost).fold(f64::INFINITY, f64::min);
                let honest = plan
                    .cands
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.cost <= best_cost + cfg.tie_tolerance)
                    .map(|(i, c)| (i, ArcPath::new(&c.path).turning(plan.need), c.cost))
                    .min_by(|x, y| x.1.total_cmp(&y.1).then(x.2.total_cmp(&y.2)))
                    .map(|(i, _, _)| i);
                Decision { runs, honest, poor: false }
            }
            HonestChoice::Kinematic => {
                let reference = self.fallback(sample, plan.h, dt);
                let n = cfg.choice_steps.min(plan.h).min(reference.len());
                let scored = runs.iter().enumerate().map(|(i, r)| {
                    let kin = mean_displacement(&r[..n.min(r.len())], &reference[..n]);
                    (i, kin, kin + cfg.choice_cost_weight * plan.cands[i].cost)
                });
                let best = scored.filter(|x| x.2.is_finite()).min_by(|x, y| x.2.total_cmp(&y.2));
                let poor = cfg.max_kinematic_distance > 0.0 && best.is_none_or(|b| b.1 > cfg.max_kinematic_distance);
                Decision { runs, honest: best.map(|b| b.0), poor }
            }
        }
    }

    /// Association, candidate paths and the fallback decision for one sample.
    pub(crate) fn plan(&self, map: &Map, sample: &PredictorInput, dt: f64) -> Plan {
        let cfg = &self.config;
        let h = cfg.horizon;
        let st = &sample.current;
        let v = st.speed();
        let a = self.accel(sample);
        let mut plan = Plan {
            h,
            learned: None,
            travel: 0.0,
            need: 0.0,
            lanes_in_radius: 0,
            nearest_opposite: false,
            cands: Vec::new(),
            fallback: None,
        };
        let finite = v.is_finite() && a.is_finite() && st.position.is_finite() && st.heading.is_finite() && dt.is_finite() && dt > 0.0;
        if !finite {
            plan.fallback = Some(FallbackReason::NonFinite);
            return plan;
        }
        plan.learned = self.progress.as_ref().and_then(|m| progress_profile(m, sample, h));
        let stopped = match &plan.learned {
            Some(d) => d.last().is_none_or(|&s| s < 1e-3),
            None => v.abs() < cfg.min_speed && a <= 0.0,
        };
        if stopped {
            plan.fallback = Some(FallbackReason::Stationary);
            return plan;
        }
        if v < 0.0 {
            plan.fallback = Some(FallbackReason::Reversing);
            return plan;
        }
        // Distance the vehicle covers over the horizon, plus room for the last lookahead.
        plan.travel = match &plan.learned {
            Some(d) => d.last().copied().unwrap_or(0.0),
            None => (0..h).map(|k| travel(v, a, k as f64 * dt, dt).0).sum(),
        };
        plan.need = plan.travel + cfg.pursuit.lookahead_max + 1.0;
        // Length over which a kept lateral offset decays by 1/e (∞: kept).
        let mean_speed = plan.travel / (h.max(1) as f64 * dt);
        let decay = if cfg.lateral_offset_decay_s > 0.0 { mean_speed.max(1.0) * cfg.lateral_offset_decay_s } else { f64::INFINITY };
        let (cands, in_radius, opposite) = self.candidates(map, st.position, st.heading, plan.need, decay);
        plan.lanes_in_radius = in_radius;
        plan.nearest_opposite = opposite;
        plan.cands = cands;
        if plan.cands.is_empty() {
            plan.fallback = Some(if in_radius == 0 { FallbackReason::NoLaneInRadius } else { FallbackReason::HeadingGate });
        }
        plan
    }

    fn accel(&self, sample: &PredictorInput) -> f64 {
        match self.config.speed {
            SpeedProfile::Constant => 0.0,
            SpeedProfile::ConstantAcceleration => sample.current.longitudinal_acceleration(),
        }
    }

    /// Pure pursuit along candidate `c`, actor frame.
    pub(crate) fn run(&self, plan: &Plan, c: &Candidate, sample: &PredictorInput, dt: f64) -> Vec<DVec2> {
        let cfg = &self.config;
        let st = &sample.current;
        let world = match &plan.learned {
            Some(d) => follow_path_distances(&c.path, st.position, st.heading, d, dt, &cfg.pursuit),
            None => follow_path(&c.path, st.position, st.heading, st.speed(), self.accel(sample), plan.h, dt, &cfg.pursuit),
        };
        world.into_iter().map(|p| sample.frame.to_actor(p)).collect()
    }

    /// The prediction used when no lane is followed.
    pub(crate) fn fallback_points(&self, sample: &PredictorInput, plan: &Plan, reason: FallbackReason, dt: f64) -> Vec<DVec2> {
        if reason.is_stationary() {
            return vec![DVec2::ZERO; plan.h];
        }
        self.fallback(sample, plan.h, dt)
    }

    fn fallback(&self, sample: &PredictorInput, h: usize, dt: f64) -> Vec<DVec2> {
        let st = &sample.current;
        if let Some(m) = &self.progress
            && let Ok(mut pts) = m.predict_input(sample)
        {
            let last = pts.last().copied().unwrap_or(DVec2::ZERO);
            pts.resize(h, last);
            if pts.iter().all(|p| p.is_finite()) {
                return pts;
            }
        }
        let pts: Vec<DVec2> = match self.config.fallback {
            LaneFallback::Ctra => match self.config.speed {
                SpeedProfile::ConstantAcceleration => propagate_stopping(st, h, dt),
                SpeedProfile::Constant => propagate(st, h, dt).into_iter().map(|s| s.position).collect(),
            },
            LaneFallback::ConstantVelocity => {
                let vel = DVec2::from_angle(st.heading) * st.speed();
                (1..=h).map(|k| st.position + vel * (k as f64 * dt)).collect()
            }
        };
        let pts: Vec<DVec2> = pts.into_iter().map(|p| sample.frame.to_actor(p)).collect();
        if pts.iter().all(|p| p.is_finite()) { pts } else { vec![DVec2::ZERO; h] }
    }

    /// Candidate paths: for every compatible lane within the radius, the lane from the actor's
    /// projection on, continued through successors (depth-first, bounded) until `need` metres.
    /// Also returns the number of lanes within the radius (before the heading gate) and whether the
    /// nearest of them runs against `heading` (by more than 135°).
    fn candidates(&self, map: &Map, pos: DVec2, heading: f64, need: f64, decay: f64) -> (Vec<Candidate>, usize, bool) {
        let cfg = &self.config;
        let max_dh = cfg.max_heading_diff_deg.to_radians();
        let mut out = Vec::new();
        let near = map.lanes_within(pos, cfg.radius);
        let mut nearest_opposite = false;
        for (k, &(li, dist)) in near.iter().enumerate() {
            if out.len() >= cfg.max_paths {
                break;
            }
            let lane = &map.lanes()[li];
            let Some((seg, proj)) = nearest_on(&lane.centerline, pos) else { continue };
            let dir = lane.centerline[seg + 1] - lane.centerline[seg];
            let lane_heading = dir.y.atan2(dir.x);
            let dh = normalize_angle(lane_heading - heading).abs();
            if k == 0 {
                nearest_opposite = dh > OPPOSITE_RAD;
            }
            if dh > max_dh {
                continue;
            }
            let cost = dist / cfg.radius + cfg.heading_weight * dh / max_dh;
            let lateral = if cfg.keep_lateral_offset { (pos - proj).dot(dir.normalize_or(DVec2::X).perp()) } else { 0.0 };
            let mut start = vec![proj];
            start.extend(lane.centerline[seg + 1..].iter().copied().filter(|p| p.distance_squared(proj) > 1e-12));
            if start.len() < 2 {
                start.push(lane.centerline[seg + 1] + dir.normalize_or(DVec2::X));
            }
            let len0 = polyline_len(&start);
            let budget = cfg.max_paths_per_lane.min(cfg.max_paths - out.len());
            let mut paths = Vec::new();
            // Depth-first over successors: (points, length, last lane index, lanes used).
            let mut stack = vec![(start, len0, li, vec![lane.id])];
            while let Some((pts, len, last, used)) = stack.pop() {
                if paths.len() >= budget {
                    break;
                }
                let succ: Vec<usize> =
                    map.lanes()[last].successors.iter().filter(|id| !used.contains(id)).filter_map(|id| map.lane_position(*id)).collect();
                if len >= need || succ.is_empty() || used.len() >= cfg.max_path_lanes {
                    let dead_end = len < need && succ.is_empty();
                    paths.push((pts, len, dead_end));
                    continue;
                }
                // Push in reverse so the first successor is explored first.
                for &si in succ.iter().rev() {
                    let next = &map.lanes()[si];
                    let mut p = pts.clone();
                    let mut l = len;
                    for q in &next.centerline {
                        if let Some(&prev) = p.last() {
                            let d = prev.distance(*q);
                            if d > 1e-6 {
                                l += d;
                                p.push(*q);
                            }
                        }
                    }
                    let mut u = used.clone();
                    u.push(next.id);
                    stack.push((p, l, si, u));
                }
            }
            out.extend(paths.into_iter().filter(|p| p.0.len() >= 2).map(|(path, length, dead_end)| Candidate {
                lane: lane.id,
                cost,
                path: if lateral != 0.0 { offset_polyline(&path, lateral, decay) } else { path },
                length,
                dead_end,
                lane_heading,
            }));
        }
        (out, near.len(), nearest_opposite)
    }
}

/// A lane runs "against" an actor when its direction differs from the actor's heading by more than
/// this (135°).
const OPPOSITE_RAD: f64 = 0.75 * std::f64::consts::PI;

/// Mean distance between corresponding points (the average displacement error).
pub(crate) fn mean_displacement(pred: &[DVec2], truth: &[DVec2]) -> f64 {
    let n = pred.len().min(truth.len());
    if n == 0 {
        return 0.0;
    }
    pred.iter().zip(truth).map(|(p, g)| p.distance(*g)).sum::<f64>() / n as f64
}
/// `line` shifted to its left by `d · exp(−s / decay)` metres at arc length `s` (vertex normals
/// averaged over adjacent segments; `decay = ∞` keeps the offset). With a finite decay, segments are
/// first split to at most 1 m over the first six decay lengths, so the offset decays smoothly.
fn offset_polyline(line: &[DVec2], d: f64, decay: f64) -> Vec<DVec2> {
    let dense: Vec<DVec2>;
    let line = if decay.is_finite() {
        let mut out = Vec::with_capacity(line.len());
        let mut s = 0.0;
        for w in line.windows(2) {
            out.push(w[0]);
            let len = w[0].distance(w[1]);
            if s < 6.0 * decay && len > 1.0 {
                let k = (len.ceil() as usize).min(10_000);
                out.extend((1..k).map(|j| w[0].lerp(w[1], j as f64 / k as f64)));
            }
            s += len;
        }
        out.extend(line.last().copied());
        dense = out;
        &dense[..]
    } else {
        line
    };
    let n = line.len();
    let seg_normal = |i: usize| (line[i + 1] - line[i]).normalize_or_zero().perp();
    let mut s = 0.0;
    (0..n)
        .map(|i| {
            if i > 0 {
                s += line[i].distance(line[i - 1]);
            }
            let a = if i > 0 { seg_normal(i - 1) } else { DVec2::ZERO };
            let b = if i + 1 < n { seg_normal(i) } else { DVec2::ZERO };
            let di = if decay.is_finite() { d * (-s / decay).exp() } else { d };
            line[i] + (a + b).normalize_or_zero() * di
        })
        .collect()
}

fn polyline_len(p: &[DVec2]) -> f64 {
    p.windows(2).map(|w| w[0].distance(w[1])).sum()
}

/// The segment index and the point of `line` nearest to `p` (None for fewer than 2 points or
/// only degenerate segments).
fn nearest_on(line: &[DVec2], p: DVec2) -> Option<(usize, DVec2)> {
    let mut best: Option<(f64, usize, DVec2)> = None;
    for (i, w) in line.windows(2).enumerate() {
        let ab = w[1] - w[0];
        let len2 = ab.length_squared();
        if len2 < 1e-12 {
            continue;
        }
        let u = ((p - w[0]).dot(ab) / len2).clamp(0.0, 1.0);
        let q = w[0] + ab * u;
        let d2 = q.distance_squared(p);
        if best.is_none_or(|b| d2 < b.0) {
            best = Some((d2, i, q));
        }
    }
    best.map(|(_, i, q)| (i, q))
}

impl Predictor for LaneAssoc {
    fn name(&self) -> &str {
        if let Some(l) = &self.label {
            return l;
        }
        match self.mode {
            LaneAssocMode::Oracle => "Lane-assoc (oracle)",
            LaneAssocMode::BestAligned => "Lane-assoc",
        }
    }

    fn predict(&self, scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        Ok(inputs.iter().map(|s| self.predict_input(&scene.map, s, scene.grid.dt).0).collect())
    }

    fn predict_samples(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError> {
        Ok(samples.iter().map(|s| self.predict_one(&scene.map, s, scene.grid.dt).0).collect())
    }

    fn is_causal(&self) -> bool {
        self.mode != LaneAssocMode::Oracle
    }
}

/// Cumulative path length of `model`'s prediction through its first `h` points (from the actor's
/// position), continued at the last step's increment when the model's horizon is shorter; `None`
/// when the model cannot read this input (a history shorter than its features need).
fn progress_profile(model: &LinearBaseline, sample: &PredictorInput, h: usize) -> Option<Vec<f64>> {
    let pts = model.predict_input(sample).ok()?;
    let mut out = Vec::with_capacity(h);
    let (mut prev, mut s, mut inc) = (DVec2::ZERO, 0.0f64, 0.0f64);
    for k in 0..h {
        if let Some(&p) = pts.get(k) {
            inc = p.distance(prev);
            prev = p;
        }
        s += if inc.is_finite() { inc } else { 0.0 };
        out.push(s);
    }
    Some(out)
}

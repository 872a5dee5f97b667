use actorcast_scene::{DVec2, LaneId, Map, PredictError, Prediction, Predictor, Sample, Scene, normalize_angle};
use actorcast_tracking::propagate;
use serde::{Deserialize, Serialize};

use crate::error::BaselineError;
use crate::horizon_of;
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
    /// instead of converging onto the centerline (default `false`).
    pub keep_lateral_offset: bool,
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
            keep_lateral_offset: false,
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
    /// Why no lane was followed, when none was: `"stationary"`, `"no lane"`, `"reversing"`.
    pub fallback: Option<&'static str>,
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

struct Candidate {
    lane: LaneId,
    cost: f64,
    path: Vec<DVec2>,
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

    /// Predicts one sample on `map` with grid step `dt`, with how it was done.
    pub fn predict_one(&self, map: &Map, sample: &Sample, dt: f64) -> (Prediction, LaneAssocInfo) {
        let cfg = &self.config;
        let h = horizon_of(sample, cfg.horizon);
        let st = &sample.current;
        let v = st.speed();
        let a = match cfg.speed {
            SpeedProfile::Constant => 0.0,
            SpeedProfile::ConstantAcceleration => st.longitudinal_acceleration(),
        };
        let done = |points: Vec<DVec2>, lane, candidates, fallback| {
            (Prediction { points, sigma: None }, LaneAssocInfo { lane, candidates, fallback })
        };
        let finite = v.is_finite() && a.is_finite() && st.position.is_finite() && st.heading.is_finite() && dt.is_finite() && dt > 0.0;
        // Cumulative distance per step from the learned model, when there is one.
        let learned = self.progress.as_ref().map(|m| progress_profile(m, sample, h));
        let stopped = match &learned {
            Some(d) => d.last().is_none_or(|&s| s < 1e-3),
            None => v.abs() < cfg.min_speed && a <= 0.0,
        };
        if !finite || stopped {
            return done(vec![DVec2::ZERO; h], None, 0, Some("stationary"));
        }
        if v < 0.0 {
            return done(self.fallback(sample, h, dt), None, 0, Some("reversing"));
        }
        // Distance the vehicle covers over the horizon, plus room for the last lookahead.
        let travel_len: f64 = match &learned {
            Some(d) => d.last().copied().unwrap_or(0.0),
            None => (0..h).map(|k| travel(v, a, k as f64 * dt, dt).0).sum(),
        };
        let need = travel_len + cfg.pursuit.lookahead_max + 1.0;
        let cands = self.candidates(map, st.position, st.heading, need);
        if cands.is_empty() {
            return done(self.fallback(sample, h, dt), None, 0, Some("no lane"));
        }
        let run = |c: &Candidate| -> Vec<DVec2> {
            let world = match &learned {
                Some(d) => follow_path_distances(&c.path, st.position, st.heading, d, dt, &cfg.pursuit),
                None => follow_path(&c.path, st.position, st.heading, v, a, h, dt, &cfg.pursuit),
            };
            world.into_iter().map(|p| sample.frame.to_actor(p)).collect()
        };
        let n = cands.len();
        let chosen = match self.mode {
            LaneAssocMode::Oracle if sample.future.len() == h => {
                let mut best: Option<(f64, usize, Vec<DVec2>)> = None;
                for (i, c) in cands.iter().enumerate() {
                    let pts = run(c);
                    let ade = pts.iter().zip(&sample.future).map(|(p, g)| p.distance(*g)).sum::<f64>() / h.max(1) as f64;
                    if best.as_ref().is_none_or(|b| ade < b.0) {
                        best = Some((ade, i, pts));
                    }
                }
                best.map(|(_, i, pts)| (i, pts))
            }
            _ => {
                let best_cost = cands.iter().map(|c| c.cost).fold(f64::INFINITY, f64::min);
                let i = cands
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.cost <= best_cost + cfg.tie_tolerance)
                    .map(|(i, c)| (i, ArcPath::new(&c.path).turning(need), c.cost))
                    .min_by(|x, y| x.1.total_cmp(&y.1).then(x.2.total_cmp(&y.2)))
                    .map(|(i, _, _)| i);
                i.map(|i| (i, run(&cands[i])))
            }
        };
        match chosen {
            Some((i, pts)) if pts.iter().all(|p| p.is_finite()) => done(pts, Some(cands[i].lane), n, None),
            _ => done(self.fallback(sample, h, dt), None, n, Some("no lane")),
        }
    }

    fn fallback(&self, sample: &Sample, h: usize, dt: f64) -> Vec<DVec2> {
        let st = &sample.current;
        if let Some(m) = &self.progress {
            let mut pts = m.predict_state(sample.state_vector());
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
    fn candidates(&self, map: &Map, pos: DVec2, heading: f64, need: f64) -> Vec<Candidate> {
        let cfg = &self.config;
        let max_dh = cfg.max_heading_diff_deg.to_radians();
        let mut out = Vec::new();
        for (li, dist) in map.lanes_within(pos, cfg.radius) {
            if out.len() >= cfg.max_paths {
                break;
            }
            let lane = &map.lanes()[li];
            let Some((seg, proj)) = nearest_on(&lane.centerline, pos) else { continue };
            let dir = lane.centerline[seg + 1] - lane.centerline[seg];
            let dh = normalize_angle(dir.y.atan2(dir.x) - heading).abs();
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
                    paths.push(pts);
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
            out.extend(paths.into_iter().filter(|p| p.len() >= 2).map(|path| Candidate {
                lane: lane.id,
                cost,
                path: if lateral != 0.0 { offset_polyline(&path, lateral) } else { path },
            }));
        }
        out
    }
}

/// `line` shifted by `d` metres to its left (vertex normals averaged over adjacent segments).
fn offset_polyline(line: &[DVec2], d: f64) -> Vec<DVec2> {
    let n = line.len();
    let seg_normal = |i: usize| (line[i + 1] - line[i]).normalize_or_zero().perp();
    (0..n)
        .map(|i| {
            let a = if i > 0 { seg_normal(i - 1) } else { DVec2::ZERO };
            let b = if i + 1 < n { seg_normal(i) } else { DVec2::ZERO };
            line[i] + (a + b).normalize_or_zero() * d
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

    fn predict(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError> {
        Ok(samples.iter().map(|s| self.predict_one(&scene.map, s, scene.grid.dt).0).collect())
    }
}

/// Cumulative path length of `model`'s prediction through its first `h` points (from the actor's
/// position), continued at the last step's increment when the model's horizon is shorter.
fn progress_profile(model: &LinearBaseline, sample: &Sample, h: usize) -> Vec<f64> {
    let pts = model.predict_state(sample.state_vector());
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
    out
}

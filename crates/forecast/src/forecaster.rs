use std::collections::{HashMap, HashSet, VecDeque};
use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use actorcast_scene::{
    ActorClass, ActorFrame, ActorId, DVec2, DeploymentSigma, DeploymentSigmaConfig, Map, OnlineSigma, OnlineSigmaConfig, PredictError,
    Prediction, Predictor, PredictorInput, Scene, SceneError, SceneMeta, TimeGrid, Track, TrackedState,
};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::frame::{TrackedActor, TrackerFrame};

/// Frames more than this many steps after the first are rejected (≈ 3,500 years at 10 Hz): a bound
/// that keeps step arithmetic exact; [`Forecaster::reset`] starts a new grid.
const MAX_STEPS: f64 = (1u64 << 40) as f64;

/// How the forecaster turns frames into predictor inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ForecasterConfig {
    /// The tracker's period, seconds (§3: 0.1 s at 10 Hz).
    pub dt: f64,
    /// A frame's time may miss its grid time, and an object's state time the frame's, by this
    /// fraction of `dt` (0.25: 25 ms at 10 Hz).
    pub time_tolerance: f64,
    /// History K to keep, at least; the forecaster keeps `max(history, predictor.history())` frames
    /// and forecasts an actor once it has K consecutive states (§3.1.1: K = 1 or 5).
    pub history: usize,
    /// Classes to forecast (the paper predicts vehicles).
    pub classes: Vec<ActorClass>,
    /// Skip an actor as static when its speed is at most this, m/s, and …
    pub static_max_speed: f64,
    /// … no state of its history lies farther than this from its position, metres. The offline
    /// rule ([`actorcast_scene::SampleConfig::static_max_displacement`], 1.0 m over the 3.5 s
    /// window, ≈ 0.3 m/s) needs the future; online only the history and the speed are known.
    pub static_max_displacement: f64,
    /// Forecast static actors too.
    pub keep_static: bool,
    /// Scene id given to the predictor (appears in its error messages).
    pub scene_id: String,
    /// Scene-adaptive σ (beyond the paper; `None`, the default: σ as the predictor gives it): each
    /// frame scores the earlier forecasts whose time has come against the actors' tracked positions,
    /// and every new σ at step h is scaled by [`OnlineSigma`]'s factor at step h (by default step h's
    /// own errors shrunk toward the scene's, [`actorcast_scene::OnlinePooling::Partial`]). Replaying
    /// the 40 val40 logs through a recalibrated Eq. 5 model trained on val15, the per-log σ
    /// calibration error (weighted by forecasts) was 0.104 without it, 0.068 with it (0.072 with
    /// per-step factors); the 15 val15 logs through one trained on val40, 0.070 and 0.051 (0.049).
    /// [`Forecaster::reset`] forgets them.
    pub online_sigma: Option<OnlineSigmaConfig>,
    /// σ carried over a deployment (beyond the paper; `None`, the default): a [`DeploymentSigma`]
    /// made with these settings at the first forecast with σ, unless one was given
    /// ([`Forecaster::set_deployment`], e.g. read back from an earlier run). Every σ is scaled by
    /// its per-step factors, learned from the errors of the scenes before this one (they count from
    /// [`Forecaster::reset`] on), before the online factor.
    pub deployment_sigma: Option<DeploymentSigmaConfig>,
}

impl Default for ForecasterConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            time_tolerance: 0.25,
            history: 1,
            classes: vec![ActorClass::Vehicle],
            static_max_speed: 0.3,
            static_max_displacement: 0.3,
            keep_static: false,
            scene_id: "live".into(),
            online_sigma: None,
            deployment_sigma: None,
        }
    }
}

impl ForecasterConfig {
    /// Checks the numbers make sense.
    pub fn validate(&self) -> Result<(), ForecastError> {
        let bad = |field: &'static str, reason: String| Err(ForecastError::Config { field, reason });
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("dt", format!("{} s is not a positive period", self.dt));
        }
        if !(self.time_tolerance.is_finite() && self.time_tolerance >= 0.0 && self.time_tolerance < 0.5) {
            return bad("time_tolerance", format!("{} is not in [0, 0.5) steps", self.time_tolerance));
        }
        if self.history == 0 {
            return bad("history", "must be at least 1 (the current state)".into());
        }
        for (field, v) in [("static_max_speed", self.static_max_speed), ("static_max_displacement", self.static_max_displacement)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("{v} is not a finite non-negative number"));
            }
        }
        if let Some(o) = &self.online_sigma {
            o.validate().map_err(|e| ForecastError::Config { field: "online_sigma", reason: e.to_string() })?;
        }
        if let Some(d) = &self.deployment_sigma {
            d.validate().map_err(|e| ForecastError::Config { field: "deployment_sigma", reason: e.to_string() })?;
        }
        Ok(())
    }
}

/// Why the forecaster did not forecast an actor of a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum SkipReason {
    /// Not a class the forecaster predicts ([`ForecasterConfig::classes`]).
    Class(ActorClass),
    /// Fewer than K consecutive states up to this frame (a new actor, or one after a gap).
    TooLittleHistory {
        /// Consecutive states held, this frame's included.
        have: usize,
        /// States needed (K).
        need: usize,
    },
    /// Static by [`ForecasterConfig::static_max_speed`] and [`ForecasterConfig::static_max_displacement`].
    Static {
        /// Speed, m/s.
        speed: f64,
        /// Largest distance of a history state from the current position, metres.
        displacement: f64,
    },
    /// The state is unusable (a NaN, a non-positive box, a time off the frame's); not stored.
    InvalidState(String),
    /// The frame holds this id more than once; none of its copies is stored.
    DuplicateId,
}

impl SkipReason {
    /// A short name of the reason's kind, for counts: `class`, `history`, `static`, `invalid`,
    /// `duplicate`.
    pub fn kind(&self) -> &'static str {
        match self {
            SkipReason::Class(_) => "class",
            SkipReason::TooLittleHistory { .. } => "history",
            SkipReason::Static { .. } => "static",
            SkipReason::InvalidState(_) => "invalid",
            SkipReason::DuplicateId => "duplicate",
        }
    }
}

impl fmt::Display for SkipReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SkipReason::Class(c) => write!(f, "class {} is not forecast", c.as_str()),
            SkipReason::TooLittleHistory { have, need } => write!(f, "{have} of {need} history states"),
            SkipReason::Static { speed, displacement } => write!(f, "static ({speed:.2} m/s, moved {displacement:.2} m)"),
            SkipReason::InvalidState(r) => write!(f, "invalid state: {r}"),
            SkipReason::DuplicateId => write!(f, "id appears more than once in the frame"),
        }
    }
}

/// An actor of a frame that got no forecast, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    /// The tracker's id.
    pub actor: ActorId,
    /// Why.
    pub reason: SkipReason,
}

/// One actor's forecast made at one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Forecast {
    /// The tracker's id.
    pub actor: ActorId,
    /// The actor's class.
    pub class: ActorClass,
    /// The actor-centric frame at the frame's time (x forward, y left, origin at the box centroid, §3).
    pub frame: ActorFrame,
    /// Predicted positions at t + dt, t + 2·dt, …, world metres.
    pub points_world: Vec<DVec2>,
    /// Per-point σ, metres (the half-normal scale of Eq. 5; calibrated when the model has a
    /// calibration), for predictors that give one.
    pub sigma: Option<Vec<f64>>,
    /// The same prediction in the actor frame, as the predictor returned it.
    pub prediction: Prediction,
}

impl Forecast {
    /// Time of point `h` (0-based) for a frame at `t`: t + (h + 1)·dt.
    pub fn time_of(t: f64, h: usize, dt: f64) -> f64 {
        t + (h + 1) as f64 * dt
    }
}

/// What one frame produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameForecast {
    /// The frame's step on the forecaster's grid (0 = the first frame since the last reset).
    pub step: usize,
    /// The frame's time, seconds.
    pub t: f64,
    /// A forecast for every actor that could be forecast, in frame order.
    pub forecasts: Vec<Forecast>,
    /// Every other actor of the frame, in frame order, with the reason.
    pub skipped: Vec<Skipped>,
    /// Wall time of [`Forecaster::push`] for this frame (ingest, inputs, prediction).
    pub latency: Duration,
}

/// Why a frame was not forecast.
#[derive(Debug, Error)]
pub enum ForecastError {
    /// A configuration field is unusable.
    #[error("forecaster config: field `{field}`: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The predictor reads labels (an oracle) and cannot run online.
    #[error("predictor `{0}` needs the ground-truth future (an oracle) and cannot forecast online")]
    NotCausal(String),
    /// The frame's time is NaN or infinite.
    #[error("frame: field `t` is not finite ({0})")]
    NonFiniteTime(f64),
    /// The frame is not after the last one accepted (a duplicate or out-of-order frame); the
    /// forecaster is unchanged.
    #[error("frame at t = {t} s: not after the last frame (t = {last} s, same grid step or earlier); frames must arrive in time order")]
    OutOfOrder {
        /// The frame's time.
        t: f64,
        /// The last accepted frame's time.
        last: f64,
    },
    /// The frame's time is not on the forecaster's grid (a whole number of `dt` after the first
    /// frame, within the tolerance); the forecaster is unchanged.
    #[error("frame at t = {t} s: field `t` is off the {dt} s grid started at t = {t0} s (nearest grid time {nearest} s)")]
    OffGrid {
        /// The frame's time.
        t: f64,
        /// The first frame's time.
        t0: f64,
        /// The period.
        dt: f64,
        /// The nearest grid time.
        nearest: f64,
    },
    /// The inputs could not be assembled into a scene (should not happen with validated states).
    #[error("frame at t = {t} s: {source}")]
    Scene {
        /// The frame's time.
        t: f64,
        /// The scene's error.
        source: SceneError,
    },
    /// The predictor failed; the frame's states are kept, so later frames can be forecast.
    #[error("frame at t = {t} s: {source}")]
    Predict {
        /// The frame's time.
        t: f64,
        /// The predictor's error.
        source: PredictError,
    },
}

/// The onboard forecaster: holds a map and a predictor (a trained model or any baseline), takes one
/// tracker frame at a time, keeps each actor's last K states, and returns for every forecastable
/// actor of the frame its predicted positions in world coordinates with σ, plus the actors it
/// skipped and why.
///
/// Each frame is one call of [`Predictor::predict`] over every actor to forecast (a learned model
/// rasterizes them as one batch). Nothing on this path holds or needs a ground-truth future.
///
/// Policies (documented, never a panic):
/// * frames must come in time order: a frame at or before the last one's grid step is rejected
///   with [`ForecastError::OutOfOrder`] and changes nothing; a time off the 10 Hz grid gets
///   [`ForecastError::OffGrid`];
/// * a gap (missing frames) is accepted: an actor needs K consecutive states again before it is
///   forecast ([`SkipReason::TooLittleHistory`]);
/// * an actor whose state has a NaN, a non-positive box or a time off the frame's is skipped and not
///   stored ([`SkipReason::InvalidState`]); ids repeated within a frame are skipped
///   ([`SkipReason::DuplicateId`]); an id never seen before starts a new history;
/// * actors missing from a frame are forgotten once they are older than K frames.
pub struct Forecaster<P: Predictor> {
    predictor: P,
    map: Arc<Map>,
    config: ForecasterConfig,
    history: usize,
    /// First frame's time (grid step 0) since the last reset.
    t0: Option<f64>,
    /// The last K accepted frames: (step, states placed on the grid), oldest first.
    window: VecDeque<(usize, Vec<TrackedActor>)>,
    /// With [`ForecasterConfig::online_sigma`]: the adapter (made at the first forecast with σ) and
    /// the forecasts not yet fully scored, per actor.
    online: Option<OnlineSigma>,
    /// With [`Forecaster::set_deployment`]: the per-step factors carried from earlier scenes, fed
    /// this scene's errors.
    deployment: Option<DeploymentSigma>,
    pending: HashMap<ActorId, Vec<Pending>>,
}

/// A forecast with σ waiting for its future: made at grid step `step`, world points, the σ as the
/// predictor gave it (what the deployment's ratios are of) and the σ before the online factor.
#[derive(Debug, Clone)]
struct Pending {
    step: usize,
    points_world: Vec<DVec2>,
    sigma_given: Vec<f64>,
    sigma: Vec<f64>,
}

impl<P: Predictor> fmt::Debug for Forecaster<P> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Forecaster")
            .field("predictor", &self.predictor.name())
            .field("config", &self.config)
            .field("history", &self.history)
            .field("t0", &self.t0)
            .field("frames", &self.window.len())
            .finish()
    }
}

impl<P: Predictor> Forecaster<P> {
    /// A forecaster on `map` with `predictor`. Fails on a bad config or an oracle predictor.
    pub fn new(map: Arc<Map>, predictor: P, config: ForecasterConfig) -> Result<Self, ForecastError> {
        config.validate()?;
        if !predictor.is_causal() {
            return Err(ForecastError::NotCausal(predictor.name().to_string()));
        }
        let history = config.history.max(predictor.history());
        Ok(Self {
            predictor,
            map,
            config,
            history,
            t0: None,
            window: VecDeque::with_capacity(history + 1),
            online: None,
            deployment: None,
            pending: HashMap::new(),
        })
    }

    /// The predictor.
    pub fn predictor(&self) -> &P {
        &self.predictor
    }

    /// The map.
    pub fn map(&self) -> &Arc<Map> {
        &self.map
    }

    /// Replaces the map (e.g. the next tile); histories are kept.
    pub fn set_map(&mut self, map: Arc<Map>) {
        self.map = map;
    }

    /// The configuration.
    pub fn config(&self) -> &ForecasterConfig {
        &self.config
    }

    /// History K in use: `max(config.history, predictor.history())`.
    pub fn history(&self) -> usize {
        self.history
    }

    /// Forgets every frame: the next frame starts a new grid (e.g. after a log restart), and a new
    /// scene: the deployment's scene ends ([`DeploymentSigma::end_scene`]), so this one's errors
    /// count from the next on.
    pub fn reset(&mut self) {
        self.t0 = None;
        self.window.clear();
        self.pending.clear();
        if let Some(o) = &mut self.online {
            o.reset();
        }
        if let Some(d) = &mut self.deployment {
            d.end_scene();
        }
    }

    /// The online σ adapter, once a forecast with σ was made with
    /// [`ForecasterConfig::online_sigma`] set.
    pub fn online_sigma(&self) -> Option<&OnlineSigma> {
        self.online.as_ref()
    }

    /// Carries σ over a deployment (beyond the paper; see [`ForecasterConfig::deployment_sigma`]):
    /// every σ is scaled by `deployment`'s per-step factors (from the scenes before this one) before
    /// the online factor, and this scene's realised errors are fed to it, against σ as the predictor
    /// gave it; they count once the scene ends ([`Forecaster::reset`]). A σ longer than its horizon
    /// is an error at that frame. `None` forgets it (one is made again at the next forecast with σ
    /// when the config asks for it).
    pub fn set_deployment(&mut self, deployment: Option<DeploymentSigma>) {
        self.deployment = deployment;
    }

    /// The deployment's state, with this scene's errors so far (not yet counted).
    pub fn deployment(&self) -> Option<&DeploymentSigma> {
        self.deployment.as_ref()
    }

    /// Ends the scene ([`Forecaster::reset`]) and hands the deployment back, with the scene's errors
    /// counted: what the next scene (or the next run, saved) starts from.
    pub fn take_deployment(&mut self) -> Option<DeploymentSigma> {
        self.reset();
        self.deployment.take()
    }

    /// Scores the pending forecasts against this frame's states (step `step`): step h of a forecast
    /// made at step j is due at j + h + 1. Forecasts whose whole horizon has passed are dropped.
    fn score_pending(&mut self, step: usize, stored: &[TrackedActor]) -> Result<(), SceneError> {
        if self.online.is_none() && self.deployment.is_none() {
            return Ok(());
        }
        for a in stored {
            let Some(list) = self.pending.get(&a.id) else { continue };
            for p in list {
                let Some(h) = step.checked_sub(p.step + 1).filter(|&h| h < p.points_world.len()) else { continue };
                let d = p.points_world[h].distance(a.state.position);
                if let Some(online) = &mut self.online {
                    online.observe(h, d, p.sigma[h])?;
                }
                if let Some(deployment) = &mut self.deployment {
                    deployment.observe(h, d, p.sigma_given[h])?;
                }
            }
        }
        self.pending.retain(|_, list| {
            list.retain(|p| p.step + p.points_world.len() > step);
            !list.is_empty()
        });
        Ok(())
    }

    /// The grid step of a frame at `t`, checked against the grid and the last frame.
    fn step_of(&self, t: f64) -> Result<(usize, f64), ForecastError> {
        if !t.is_finite() {
            return Err(ForecastError::NonFiniteTime(t));
        }
        let dt = self.config.dt;
        let Some(t0) = self.t0 else { return Ok((0, t)) };
        let k = ((t - t0) / dt).round();
        let nearest = t0 + k * dt;
        if k.abs() >= MAX_STEPS || (t - nearest).abs() > self.config.time_tolerance * dt {
            return Err(ForecastError::OffGrid { t, t0, dt, nearest });
        }
        if let Some((last, _)) = self.window.back()
            && k <= *last as f64
        {
            return Err(ForecastError::OutOfOrder { t, last: t0 + *last as f64 * dt });
        }
        Ok((k as usize, t0))
    }

    /// Takes one tracker frame and forecasts its actors (see the type's policies).
    pub fn push(&mut self, frame: &TrackerFrame) -> Result<FrameForecast, ForecastError> {
        let start = Instant::now();
        let (step, t0) = self.step_of(frame.t)?;
        self.t0 = Some(t0);
        let grid_t = t0 + step as f64 * self.config.dt;
        let (stored, mut skipped) = self.admit(frame, grid_t);
        self.score_pending(step, &stored).map_err(|source| ForecastError::Scene { t: frame.t, source })?;
        self.window.push_back((step, stored));
        while self.window.front().is_some_and(|(s, _)| s + self.history <= step) {
            self.window.pop_front();
        }
        let (scene, index) = self.scene(step).map_err(|source| ForecastError::Scene { t: frame.t, source })?;
        let mut inputs = Vec::new();
        let mut classes = Vec::new();
        let current = self.window.back().map(|(_, a)| a.as_slice()).unwrap_or_default();
        for a in current {
            if !self.config.classes.contains(&a.class) {
                skipped.push(Skipped { actor: a.id, reason: SkipReason::Class(a.class) });
                continue;
            }
            let Some(&ti) = index.get(&a.id) else { continue };
            let Some(input) = PredictorInput::at(&scene, ti, step, self.history) else {
                let have = consecutive(&scene.tracks[ti], step);
                skipped.push(Skipped { actor: a.id, reason: SkipReason::TooLittleHistory { have, need: self.history } });
                continue;
            };
            let speed = input.current.velocity.length();
            let displacement = input.history.iter().map(|s| s.position.distance(input.current.position)).fold(0.0, f64::max);
            if !self.config.keep_static && speed <= self.config.static_max_speed && displacement <= self.config.static_max_displacement {
                skipped.push(Skipped { actor: a.id, reason: SkipReason::Static { speed, displacement } });
                continue;
            }
            inputs.push(input);
            classes.push(a.class);
        }
        let preds = if inputs.is_empty() {
            Vec::new()
        } else {
            self.predictor.predict(&scene, &inputs).map_err(|source| ForecastError::Predict { t: frame.t, source })?
        };
        if preds.len() != inputs.len() {
            let msg = format!("{} returned {} predictions for {} inputs", self.predictor.name(), preds.len(), inputs.len());
            return Err(ForecastError::Predict { t: frame.t, source: PredictError::new(msg) });
        }
        let mut forecasts = Vec::with_capacity(inputs.len());
        for ((input, class), mut prediction) in inputs.iter().zip(classes).zip(preds) {
            prediction.validate(prediction.points.len()).map_err(|e| ForecastError::Predict {
                t: frame.t,
                source: PredictError::new(format!("{}: actor {}: {e}", self.predictor.name(), input.actor)),
            })?;
            let points_world: Vec<DVec2> = prediction.points.iter().map(|p| input.frame.to_world(*p)).collect();
            // σ is copied for the pending forecast only when an adapter will score it.
            let adapting = self.config.online_sigma.is_some() || self.config.deployment_sigma.is_some() || self.deployment.is_some();
            if adapting && let Some(sigma_given) = prediction.sigma.clone() {
                let scene_err = |source| ForecastError::Scene { t: frame.t, source };
                if let (None, Some(cfg)) = (&self.deployment, self.config.deployment_sigma) {
                    self.deployment = Some(DeploymentSigma::new(sigma_given.len(), cfg).map_err(scene_err)?);
                }
                if let Some(d) = &self.deployment {
                    d.apply(&mut prediction).map_err(scene_err)?;
                }
                let sigma = prediction.sigma.clone().unwrap_or_default();
                if let Some(cfg) = self.config.online_sigma {
                    let online = match &mut self.online {
                        Some(o) if o.horizon() >= sigma.len() => o,
                        slot => slot.insert(OnlineSigma::new(sigma.len(), cfg).map_err(scene_err)?),
                    };
                    online.apply(&mut prediction).map_err(scene_err)?;
                }
                self.pending.entry(input.actor).or_default().push(Pending { step, points_world: points_world.clone(), sigma_given, sigma });
            }
            forecasts.push(Forecast {
                actor: input.actor,
                class,
                frame: input.frame,
                points_world,
                sigma: prediction.sigma.clone(),
                prediction,
            });
        }
        // Skips in frame order (the invalid and duplicate ones were found first).
        let rank: HashMap<ActorId, usize> = frame.actors.iter().enumerate().rev().map(|(i, a)| (a.id, i)).collect();
        skipped.sort_by_key(|s| rank.get(&s.actor).copied().unwrap_or(usize::MAX));
        Ok(FrameForecast { step, t: frame.t, forecasts, skipped, latency: start.elapsed() })
    }

    /// The frame's valid, unique states placed on the grid time `grid_t`, and the skipped ones.
    fn admit(&self, frame: &TrackerFrame, grid_t: f64) -> (Vec<TrackedActor>, Vec<Skipped>) {
        let mut seen = HashSet::with_capacity(frame.actors.len());
        let duplicated: HashSet<ActorId> = frame.actors.iter().filter(|a| !seen.insert(a.id)).map(|a| a.id).collect();
        let mut stored = Vec::with_capacity(frame.actors.len());
        let mut skipped = Vec::new();
        let mut reported = HashSet::new();
        let tol = self.config.time_tolerance * self.config.dt;
        for a in &frame.actors {
            if duplicated.contains(&a.id) {
                if reported.insert(a.id) {
                    skipped.push(Skipped { actor: a.id, reason: SkipReason::DuplicateId });
                }
                continue;
            }
            if let Err(e) = a.state.validate(|| format!("actor {}", a.id)) {
                skipped.push(Skipped { actor: a.id, reason: SkipReason::InvalidState(e.to_string()) });
                continue;
            }
            if (a.state.t - frame.t).abs() > tol {
                let reason = format!("actor {}: field `t` = {} s differs from the frame's {} s", a.id, a.state.t, frame.t);
                skipped.push(Skipped { actor: a.id, reason: SkipReason::InvalidState(reason) });
                continue;
            }
            stored.push(TrackedActor { state: TrackedState { t: grid_t, ..a.state }, ..*a });
        }
        (stored, skipped)
    }

    /// The window as a scene: one track per id (first-seen order), states at their steps, on a
    /// grid of `step + 1` steps (only the last K hold states); and each id's track index in it.
    fn scene(&self, step: usize) -> Result<(Scene, HashMap<ActorId, usize>), SceneError> {
        let mut tracks: Vec<Track> = Vec::new();
        let mut index: HashMap<ActorId, usize> = HashMap::new();
        for (s, actors) in &self.window {
            for a in actors {
                let ti = *index.entry(a.id).or_insert_with(|| {
                    tracks.push(Track { id: a.id, class: a.class, first_step: *s, states: Vec::new() });
                    tracks.len() - 1
                });
                let tr = &mut tracks[ti];
                let k = s - tr.first_step;
                if tr.states.len() <= k {
                    tr.states.resize(k + 1, None);
                }
                tr.states[k] = Some(a.state);
            }
        }
        let grid = TimeGrid { t0: self.t0.unwrap_or(0.0), dt: self.config.dt, len: step + 1 };
        let meta = SceneMeta { source: "live".into(), ..SceneMeta::default() };
        Ok((Scene::new(self.config.scene_id.clone(), Arc::clone(&self.map), tracks, grid, meta)?, index))
    }
}

/// Consecutive states of `track` ending at `step`.
fn consecutive(track: &Track, step: usize) -> usize {
    (0..=step).rev().take_while(|&s| track.state_at(s).is_some()).count()
}

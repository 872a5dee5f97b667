use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::error::SceneError;
use crate::frame::ActorFrame;
use crate::scene::Scene;
use crate::track::{ActorClass, ActorId, TrackedState};

/// How training / evaluation windows are cut from a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SampleConfig {
    /// History length K: states at t_{j−K+1} … t_j must all be present (§3.1.1: K = 1 or 5).
    pub history: usize,
    /// Horizon H: positions at t_{j+1} … t_{j+H} must all be present (§4: H = 30, 3 s at 10 Hz).
    pub horizon: usize,
    /// Static-actor threshold, metres. An actor is *static* at t_j when no state in its window
    /// (t_{j−K+1} … t_{j+H}) lies farther than this from its position at t_j. The paper trains on
    /// "7.8 million examples after removing static actors" (§4) without defining the cut; 1.0 m over
    /// 3.5 s (≈ 0.3 m/s on average) separates parked and queued vehicles from slow movers.
    pub static_max_displacement: f64,
    /// Keep static actors (for analysis) instead of dropping them.
    pub keep_static: bool,
    /// Classes to keep (the paper predicts vehicles).
    pub classes: Vec<ActorClass>,
    /// Use every `stride`-th grid step as a t_j (1 = every step, as in the paper).
    pub stride: usize,
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self { history: 5, horizon: 30, static_max_displacement: 1.0, keep_static: false, classes: vec![ActorClass::Vehicle], stride: 1 }
    }
}

impl SampleConfig {
    /// Checks the numbers make sense.
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |field, reason: &str| Err(SceneError::Invalid { record: "sample config".into(), field, reason: reason.into() });
        if self.history == 0 {
            return bad("history", "must be at least 1 (the current state)");
        }
        if self.horizon == 0 {
            return bad("horizon", "must be at least 1");
        }
        if self.stride == 0 {
            return bad("stride", "must be at least 1");
        }
        if !(self.static_max_displacement.is_finite() && self.static_max_displacement >= 0.0) {
            return bad("static_max_displacement", "must be a finite non-negative distance");
        }
        Ok(())
    }
}

/// What a predictor sees of one actor i at time t_j (§3): its tracked state, its actor-centric
/// frame and its K-step history, all at or before t_j. Nothing here depends on the future, so the
/// same type serves offline evaluation (inside a [`Sample`]) and online forecasting from live
/// tracker frames; baselines and learned models predict from it ([`crate::Predictor::predict`]).
///
/// The other actors and the map a predictor may look at (the rasterizer draws them) come from the
/// [`Scene`] passed beside the inputs, at steps ≤ `step`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictorInput {
    /// Index of the actor's track in [`Scene::tracks`].
    pub track_index: usize,
    /// The actor's id.
    pub actor: ActorId,
    /// Grid step j.
    pub step: usize,
    /// Time t_j, seconds.
    pub t: f64,
    /// The actor's tracked state at t_j.
    pub current: TrackedState,
    /// The actor-centric frame at t_j.
    pub frame: ActorFrame,
    /// States at t_{j−K+1} … t_j, oldest first (the last is `current`).
    pub history: Vec<TrackedState>,
}

impl PredictorInput {
    /// The input for `track_index` of `scene` at grid step `step` with history K = `history`:
    /// `None` when the track lacks a state at any of t_{j−K+1} … t_j.
    pub fn at(scene: &Scene, track_index: usize, step: usize, history: usize) -> Option<Self> {
        let track = scene.tracks.get(track_index)?;
        if history == 0 || step + 1 < history {
            return None;
        }
        let states: Option<Vec<TrackedState>> = (step + 1 - history..=step).map(|s| track.state_at(s).copied()).collect();
        let states = states?;
        let current = *states.last()?;
        Some(Self {
            track_index,
            actor: track.id,
            step,
            t: scene.grid.time(step),
            current,
            frame: ActorFrame::of(&current),
            history: states,
        })
    }

    /// The paper's 3-D state input (§3.3): velocity, acceleration, heading change rate.
    pub fn state_vector(&self) -> [f64; 3] {
        self.current.state_vector()
    }

    /// The state input with `history_steps` past positions (beyond the paper, whose state is
    /// [`state_vector`](Self::state_vector) alone): `[v, a, ω, x₋₁, y₋₁, …, x₋ₖ, y₋ₖ]`, the actor's
    /// box centre at t_{j−1} … t_{j−k} in its frame at t_j (metres, newest first), k =
    /// `history_steps`; [`state_feature_len`] values. WOMD gives 10 past states at 10 Hz (1 s). On
    /// real logs the tracked velocity, acceleration and heading change rate are noisy estimates, and
    /// the positions they were estimated from carry more of the motion: on the validation splits of
    /// `val15` and `val40` the linear model on 10 past positions is 19 % and 29 % closer than on the
    /// 3-D state. An error names the actor and step when the input holds fewer than
    /// k + 1 states ([`SampleConfig::history`] must be at least k + 1).
    pub fn state_features(&self, history_steps: usize) -> Result<Vec<f64>, crate::PredictError> {
        let n = self.history.len();
        if n < history_steps + 1 {
            return Err(crate::PredictError::new(format!(
                "actor {} at step {}: the state input needs {} past positions, the input holds {} states (set the sample history to at least {})",
                self.actor,
                self.step,
                history_steps,
                n,
                history_steps + 1
            )));
        }
        let mut f = Vec::with_capacity(state_feature_len(history_steps));
        f.extend(self.state_vector());
        for k in 1..=history_steps {
            let p = self.frame.to_actor(self.history[n - 1 - k].position);
            f.extend([p.x, p.y]);
        }
        Ok(f)
    }
}

/// Length of [`PredictorInput::state_features`] with `history_steps` past positions: 3 + 2k.
pub const fn state_feature_len(history_steps: usize) -> usize {
    3 + 2 * history_steps
}

/// One (actor i, time t_j) window: what a predictor sees ([`PredictorInput`], reachable through
/// `Deref`, so `sample.current` reads `sample.input.current`) plus what it is scored against (the
/// ground-truth future, the labels).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// The predictor's view at t_j (no future in it).
    pub input: PredictorInput,
    /// Ground-truth positions at t_{j+1} … t_{j+H}, actor frame, metres (training labels are the
    /// tracked positions, as in the paper).
    pub future: Vec<DVec2>,
    /// Ground-truth headings at t_{j+1} … t_{j+H}, actor frame, radians.
    pub future_headings: Vec<f64>,
    /// Whether the static-actor rule marks this sample static (only kept with `keep_static`).
    pub is_static: bool,
}

impl std::ops::Deref for Sample {
    type Target = PredictorInput;

    fn deref(&self) -> &PredictorInput {
        &self.input
    }
}

impl std::ops::DerefMut for Sample {
    fn deref_mut(&mut self) -> &mut PredictorInput {
        &mut self.input
    }
}

impl AsRef<PredictorInput> for Sample {
    fn as_ref(&self) -> &PredictorInput {
        &self.input
    }
}

impl AsRef<PredictorInput> for PredictorInput {
    fn as_ref(&self) -> &PredictorInput {
        self
    }
}

impl Sample {
    /// The predictor inputs of `samples`, in order (what [`crate::Predictor::predict_samples`]
    /// hands to [`crate::Predictor::predict`]).
    pub fn inputs(samples: &[Sample]) -> Vec<PredictorInput> {
        samples.iter().map(|s| s.input.clone()).collect()
    }
}

/// Why candidate windows were dropped, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SampleStats {
    /// Windows kept.
    pub kept: usize,
    /// Candidate (track, step) pairs of a wrong class.
    pub wrong_class: usize,
    /// Candidates missing part of the history or future.
    pub incomplete: usize,
    /// Candidates removed as static.
    pub static_removed: usize,
}

/// All valid windows of `scene`, ordered by step, then by track order (so samples of one time are
/// contiguous, ready for one raster batch). See [`SampleConfig`] for the rules.
pub fn extract_samples(scene: &Scene, cfg: &SampleConfig) -> Result<Vec<Sample>, SceneError> {
    extract_samples_with_stats(scene, cfg).map(|(s, _)| s)
}

/// [`extract_samples`] plus counts of what was dropped and why.
pub fn extract_samples_with_stats(scene: &Scene, cfg: &SampleConfig) -> Result<(Vec<Sample>, SampleStats), SceneError> {
    cfg.validate()?;
    let (k, h) = (cfg.history, cfg.horizon);
    let mut out = Vec::new();
    let mut stats = SampleStats::default();
    // A window spans K + H steps; none fit when that exceeds the grid (or overflows `usize`).
    if k.checked_add(h).is_none_or(|n| scene.grid.len < n) {
        return Ok((out, stats));
    }
    let r2 = cfg.static_max_displacement * cfg.static_max_displacement;
    // Only steps some track covers can give a sample: walk the sampling grid (k − 1, k − 1 + stride, …)
    // from the first track's start to the last track's end, not the whole time grid (which may be
    // far longer than any track, up to `usize::MAX` steps).
    let (Some(first), Some(end)) = (scene.tracks.iter().map(|t| t.first_step).min(), scene.tracks.iter().map(|t| t.end_step()).max())
    else {
        return Ok((out, stats));
    };
    let lo = k - 1;
    let start = if first > lo { lo.saturating_add((first - lo).div_ceil(cfg.stride).saturating_mul(cfg.stride)) } else { lo };
    for step in (start..(scene.grid.len - h).min(end)).step_by(cfg.stride) {
        for (ti, track) in scene.tracks.iter().enumerate() {
            if step < track.first_step || step >= track.end_step() {
                continue;
            }
            if !cfg.classes.contains(&track.class) {
                stats.wrong_class += 1;
                continue;
            }
            let window: Option<Vec<&TrackedState>> = (step + 1 - k..=step + h).map(|s| track.state_at(s)).collect();
            let Some(window) = window else {
                stats.incomplete += 1;
                continue;
            };
            let current = *window[k - 1];
            let is_static = window.iter().all(|s| s.position.distance_squared(current.position) <= r2);
            if is_static && !cfg.keep_static {
                stats.static_removed += 1;
                continue;
            }
            let frame = ActorFrame::of(&current);
            out.push(Sample {
                input: PredictorInput {
                    track_index: ti,
                    actor: track.id,
                    step,
                    t: scene.grid.time(step),
                    current,
                    frame,
                    history: window[..k].iter().map(|s| **s).collect(),
                },
                future: window[k..].iter().map(|s| frame.to_actor(s.position)).collect(),
                future_headings: window[k..].iter().map(|s| frame.heading_to_actor(s.heading)).collect(),
                is_static,
            });
            stats.kept += 1;
        }
    }
    Ok((out, stats))
}

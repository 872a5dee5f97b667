use std::collections::HashSet;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::SceneError;
use crate::map::Map;
use crate::track::{ActorId, Track};

/// The fixed time grid of a scene: step `k` is at `t0 + k·dt` seconds (§3: 0.1 s at 10 Hz).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeGrid {
    /// Time of step 0, seconds.
    pub t0: f64,
    /// Step length, seconds (0.1 for 10 Hz).
    pub dt: f64,
    /// Number of steps.
    pub len: usize,
}

impl TimeGrid {
    /// A 10 Hz grid (`dt` = 0.1 s) of `len` steps from `t0`.
    pub fn hz10(t0: f64, len: usize) -> Self {
        Self { t0, dt: 0.1, len }
    }

    /// Time of step `k`, seconds.
    pub fn time(&self, k: usize) -> f64 {
        self.t0 + k as f64 * self.dt
    }

    /// The step whose time is `t`, if `t` lies on the grid within 1 ms.
    pub fn step_of(&self, t: f64) -> Option<usize> {
        let k = ((t - self.t0) / self.dt).round();
        if !k.is_finite() || k < 0.0 || (self.time(k as usize) - t).abs() > 1e-3 {
            return None;
        }
        let k = k as usize;
        (k < self.len).then_some(k)
    }
}

/// Where a scene came from and what its source marked.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SceneMeta {
    /// Source identifier (`sim`, `womd`, `av2`, a file name …).
    pub source: String,
    /// The self-driving / observing vehicle's track, when the source names one.
    pub sdc_track: Option<ActorId>,
    /// Tracks the source marks for prediction (WOMD `tracks_to_predict`, AV2 focal/scored).
    pub tracks_to_predict: Vec<ActorId>,
    /// The source's "current" step (WOMD `current_time_index`), when it has one.
    pub current_step: Option<usize>,
}

/// One map, the tracks observed on it, and their time grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Scene identifier (unique within a dataset).
    pub id: String,
    /// The HD map (shared between scenes of one city/world).
    pub map: Arc<Map>,
    /// Tracks, in a deterministic order (as given; ids unique).
    pub tracks: Vec<Track>,
    /// The time grid all states sit on.
    pub grid: TimeGrid,
    /// Source metadata.
    pub meta: SceneMeta,
}

impl Scene {
    /// Builds and validates a scene (see [`Scene::validate`]).
    pub fn new(id: impl Into<String>, map: Arc<Map>, tracks: Vec<Track>, grid: TimeGrid, meta: SceneMeta) -> Result<Self, SceneError> {
        let s = Self { id: id.into(), map, tracks, grid, meta };
        s.validate()?;
        Ok(s)
    }

    /// Checks the grid (`dt` > 0, finite), unique track ids, every state finite with a positive box,
    /// on the grid at its own step, and inside the grid.
    pub fn validate(&self) -> Result<(), SceneError> {
        let g = &self.grid;
        if !g.t0.is_finite() {
            return Err(SceneError::NonFinite { record: format!("scene {}", self.id), field: "grid.t0", value: g.t0 });
        }
        if !(g.dt.is_finite() && g.dt > 0.0) {
            return Err(SceneError::Invalid {
                record: format!("scene {}", self.id),
                field: "grid.dt",
                reason: format!("{} s is not a positive step", g.dt),
            });
        }
        let mut ids = HashSet::with_capacity(self.tracks.len());
        for tr in &self.tracks {
            if !ids.insert(tr.id) {
                return Err(SceneError::DuplicateId { what: "track", id: tr.id });
            }
            if tr.end_step() > g.len {
                return Err(SceneError::Invalid {
                    record: format!("scene {} track {}", self.id, tr.id),
                    field: "states",
                    reason: format!("covers steps {}..{} but the grid has {} steps", tr.first_step, tr.end_step(), g.len),
                });
            }
            for (step, st) in tr.iter() {
                let record = || format!("scene {} track {} step {}", self.id, tr.id, step);
                st.validate(record)?;
                if (g.time(step) - st.t).abs() > 1e-3 {
                    return Err(SceneError::OffGrid { record: record(), t: st.t, t0: g.t0, dt: g.dt });
                }
            }
        }
        Ok(())
    }

    /// The track with this id.
    pub fn track(&self, id: ActorId) -> Option<&Track> {
        self.tracks.iter().find(|t| t.id == id)
    }
}

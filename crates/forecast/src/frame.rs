use actorcast_scene::{ActorClass, ActorId, Scene, TrackedState};
use serde::{Deserialize, Serialize};

/// One object of a tracker frame (the fields of Autoware's `TrackedObject`, as the `/tracks` topic
/// of our logs carries them): id, class, and the tracked state (pose, velocity, acceleration,
/// heading rate, box).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackedActor {
    /// The tracker's id; stable across frames while the tracker follows the object.
    pub id: ActorId,
    /// The object's class.
    pub class: ActorClass,
    /// The tracked state. Its `t` should be the frame's time; the forecaster checks it (within a
    /// quarter step) and then places the state on its 10 Hz grid.
    pub state: TrackedState,
}

/// Everything the tracker publishes at one time (one 10 Hz tick, §3: "gap between consecutive time
/// steps is constant (e.g., gap is equal to 0.1 s for tracker running at the frequency of 10 Hz)").
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackerFrame {
    /// Frame time, seconds.
    pub t: f64,
    /// The tracked objects.
    pub actors: Vec<TrackedActor>,
}

impl TrackerFrame {
    /// The frame of `scene` at grid step `step`: every track with a state at that step, in track
    /// order (what a log's `/tracks` message at that step holds). Only the present is read.
    pub fn of_scene(scene: &Scene, step: usize) -> Self {
        let actors = scene
            .tracks
            .iter()
            .filter_map(|tr| tr.state_at(step).map(|s| TrackedActor { id: tr.id, class: tr.class, state: *s }))
            .collect();
        Self { t: scene.grid.time(step), actors }
    }

    /// Every frame of `scene`, in time order: a recorded scene replayed as a live tracker would
    /// publish it.
    pub fn replay(scene: &Scene) -> impl Iterator<Item = TrackerFrame> + '_ {
        (0..scene.grid.len).map(move |step| Self::of_scene(scene, step))
    }
}

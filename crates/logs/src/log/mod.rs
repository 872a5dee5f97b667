//! The actorcast log: MCAP with protobuf messages and self-describing schemas.
//!
//! # Layout
//! * Every schema record carries the serialized `FileDescriptorSet` of its message (encoding
//!   `protobuf`, as Foxglove and `mcap-protobuf-support` expect); our own messages are defined in
//!   `crates/logs/proto/actorcast.proto` (package `actorcast.v1`), compiled at build time with protox.
//! * zstd-compressed chunks ([`CHUNK_SIZE`]), message indexes, chunk indexes, statistics and a summary,
//!   so readers seek by time and topic ([`LogReader::messages`]).
//! * Log times are nanoseconds: `round(t · 10⁹)` for a scene time `t` in seconds (`t` ≥ 0).
//!
//! # Topics
//! | topic | schema | when |
//! |---|---|---|
//! | [`TOPIC_SCENE_INFO`] `/scene_info` | `actorcast.v1.SceneInfo` | once: id, grid, meta, track extents |
//! | [`TOPIC_MAP`] `/map` | `actorcast.v1.Map` | once |
//! | [`TOPIC_TRACKS`] `/tracks` | `actorcast.v1.TrackedObjects` | one per 10 Hz frame: every tracked object |
//! | [`TOPIC_PREDICTIONS`] `/predictions` | `actorcast.v1.Predictions` | per frame with predictions |
//! | [`TOPIC_SCENE_MAP`] `/scene/map` | `foxglove.SceneUpdate` | once: roads, crosswalks, lane lines |
//! | [`TOPIC_SCENE`] `/scene` | `foxglove.SceneUpdate` | per frame: boxes, predicted trajectories, 1-σ bands |
//! | [`TOPIC_TF`] `/tf` | `foxglove.FrameTransform` | once `world → map`, per frame `world → sdc` |
//! | any ([`LogWriter::write_image`]) | `foxglove.CompressedImage` | PNG rasters |
//!
//! The map is drawn on its own topic because Foxglove back-fills the latest message of each topic when
//! seeking: a once-only map on the per-frame topic would vanish after a seek.

mod foxglove_view;
mod reader;
mod writer;

pub use reader::{LogMessage, LogReader, LogSummary, TopicSummary};
pub use writer::LogWriter;

use std::path::Path;
use std::sync::Arc;

use actorcast_scene::{
    ActorClass, ActorId, DVec2, Lane, LineKind, Map, MapLine, Polygon, Scene, SceneMeta, StateCovariance, TimeGrid, Track, TrackedState,
};

use crate::error::LogError;

/// The prost types generated from `proto/actorcast.proto` (package `actorcast.v1`).
#[allow(missing_docs, clippy::all)]
pub mod pb {
    include!(concat!(env!("OUT_DIR"), "/actorcast.v1.rs"));
}

/// The serialized `FileDescriptorSet` of `actorcast.proto`, as embedded in schema records.
pub const DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/actorcast_descriptor.bin"));

/// Scene id, grid, meta and track extents (once).
pub const TOPIC_SCENE_INFO: &str = "/scene_info";
/// The map (once).
pub const TOPIC_MAP: &str = "/map";
/// One `TrackedObjects` per frame.
pub const TOPIC_TRACKS: &str = "/tracks";
/// One `Predictions` per frame with predictions.
pub const TOPIC_PREDICTIONS: &str = "/predictions";
/// Foxglove view of the map (once).
pub const TOPIC_SCENE_MAP: &str = "/scene/map";
/// Foxglove view of boxes and predictions (per frame).
pub const TOPIC_SCENE: &str = "/scene";
/// Foxglove frame transforms.
pub const TOPIC_TF: &str = "/tf";
/// The world frame id used by every message.
pub const FRAME_WORLD: &str = "world";
/// Uncompressed chunk size the writer aims for, bytes (bounds the writer's memory).
pub const CHUNK_SIZE: u64 = 1 << 20;

/// One actor's predicted trajectory made at one step, in world coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionSet {
    /// The model that made it (a [`actorcast_scene::Predictor::name`]).
    pub model: String,
    /// Grid step the prediction was made at (the current time t_j).
    pub step: usize,
    /// The predicted actor.
    pub actor: ActorId,
    /// Predicted positions at steps `step + 1 …= step + H`, world metres.
    pub points_world: Vec<DVec2>,
    /// Per-point σ, metres, when the model predicts uncertainty (one per point).
    pub sigma: Option<Vec<f64>>,
}

/// Nanosecond log time of a scene time in seconds.
pub(crate) fn log_time(path: &Path, what: &str, t: f64) -> Result<u64, LogError> {
    let ns = (t * 1e9).round();
    if !(ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64) {
        return Err(LogError::invalid(path, what, "t", format!("{t} s cannot be an MCAP log time (must be finite and >= 0)")));
    }
    Ok(ns as u64)
}

fn v2(p: DVec2) -> pb::Vec2 {
    pb::Vec2 { x: p.x, y: p.y }
}

fn from_v2(p: &Option<pb::Vec2>) -> DVec2 {
    p.as_ref().map_or(DVec2::ZERO, |p| DVec2::new(p.x, p.y))
}

fn pts(v: &[DVec2]) -> Vec<pb::Vec2> {
    v.iter().copied().map(v2).collect()
}

fn from_pts(v: &[pb::Vec2]) -> Vec<DVec2> {
    v.iter().map(|p| DVec2::new(p.x, p.y)).collect()
}

pub(crate) fn class_pb(c: ActorClass) -> pb::ActorClass {
    match c {
        ActorClass::Vehicle => pb::ActorClass::Vehicle,
        ActorClass::Pedestrian => pb::ActorClass::Pedestrian,
        ActorClass::Cyclist => pb::ActorClass::Cyclist,
        ActorClass::Other => pb::ActorClass::Other,
    }
}

fn class_from(v: i32) -> ActorClass {
    match pb::ActorClass::try_from(v) {
        Ok(pb::ActorClass::Vehicle) => ActorClass::Vehicle,
        Ok(pb::ActorClass::Pedestrian) => ActorClass::Pedestrian,
        Ok(pb::ActorClass::Cyclist) => ActorClass::Cyclist,
        _ => ActorClass::Other,
    }
}

/// The `/map` message of a map.
pub fn map_to_pb(map: &Map) -> pb::Map {
    pb::Map {
        roads: map.roads().iter().map(|p| pb::Polygon { points: pts(&p.points) }).collect(),
        crosswalks: map.crosswalks().iter().map(|p| pb::Polygon { points: pts(&p.points) }).collect(),
        lanes: map
            .lanes()
            .iter()
            .map(|l| pb::Lane {
                id: l.id,
                centerline: pts(&l.centerline),
                left_boundary: pts(&l.left_boundary),
                right_boundary: pts(&l.right_boundary),
                successors: l.successors.clone(),
                predecessors: l.predecessors.clone(),
                left_neighbors: l.left_neighbors.clone(),
                right_neighbors: l.right_neighbors.clone(),
                speed_limit: l.speed_limit,
                is_intersection: l.is_intersection,
            })
            .collect(),
        lines: map
            .lines()
            .iter()
            .map(|l| pb::MapLine {
                kind: match l.kind {
                    LineKind::LaneMarking => pb::LineKind::LaneMarking,
                    LineKind::RoadEdge => pb::LineKind::RoadEdge,
                    LineKind::StopLine => pb::LineKind::StopLine,
                } as i32,
                points: pts(&l.points),
            })
            .collect(),
    }
}

/// Rebuilds (and validates) a map from its `/map` message.
pub fn map_from_pb(m: &pb::Map) -> Result<Map, actorcast_scene::SceneError> {
    let lanes = m
        .lanes
        .iter()
        .map(|l| Lane {
            id: l.id,
            centerline: from_pts(&l.centerline),
            left_boundary: from_pts(&l.left_boundary),
            right_boundary: from_pts(&l.right_boundary),
            successors: l.successors.clone(),
            predecessors: l.predecessors.clone(),
            left_neighbors: l.left_neighbors.clone(),
            right_neighbors: l.right_neighbors.clone(),
            speed_limit: l.speed_limit,
            is_intersection: l.is_intersection,
        })
        .collect();
    let lines = m
        .lines
        .iter()
        .map(|l| MapLine {
            kind: match pb::LineKind::try_from(l.kind) {
                Ok(pb::LineKind::RoadEdge) => LineKind::RoadEdge,
                Ok(pb::LineKind::StopLine) => LineKind::StopLine,
                _ => LineKind::LaneMarking,
            },
            points: from_pts(&l.points),
        })
        .collect();
    Map::new(
        m.roads.iter().map(|p| Polygon::new(from_pts(&p.points))).collect(),
        m.crosswalks.iter().map(|p| Polygon::new(from_pts(&p.points))).collect(),
        lanes,
        lines,
    )
}

/// The `/scene_info` message of a scene.
pub fn scene_info_pb(scene: &Scene) -> pb::SceneInfo {
    pb::SceneInfo {
        scene_id: scene.id.clone(),
        t0: scene.grid.t0,
        dt: scene.grid.dt,
        steps: scene.grid.len as u64,
        source: scene.meta.source.clone(),
        sdc_track: scene.meta.sdc_track,
        tracks_to_predict: scene.meta.tracks_to_predict.clone(),
        current_step: scene.meta.current_step.map(|s| s as u64),
        tracks: scene
            .tracks
            .iter()
            .map(|t| pb::TrackInfo {
                id: t.id,
                class: class_pb(t.class) as i32,
                first_step: t.first_step as u64,
                len: t.states.len() as u64,
            })
            .collect(),
    }
}

/// One tracked object message.
pub fn tracked_object_pb(id: ActorId, class: ActorClass, s: &TrackedState) -> pb::TrackedObject {
    pb::TrackedObject {
        id,
        class: class_pb(class) as i32,
        t: s.t,
        position: Some(v2(s.position)),
        heading: s.heading,
        velocity: Some(v2(s.velocity)),
        acceleration: Some(v2(s.acceleration)),
        yaw_rate: s.yaw_rate,
        length: s.length,
        width: s.width,
        covariance: s.covariance.map(|c| c.0.iter().flatten().copied().collect()).unwrap_or_default(),
    }
}

/// The state carried by a tracked object message (`None` when the covariance has the wrong size).
pub fn tracked_state_from_pb(o: &pb::TrackedObject) -> Option<TrackedState> {
    let covariance = match o.covariance.len() {
        0 => None,
        36 => {
            let mut c = [[0.0; 6]; 6];
            for (i, v) in o.covariance.iter().enumerate() {
                c[i / 6][i % 6] = *v;
            }
            Some(StateCovariance(c))
        }
        _ => return None,
    };
    Some(TrackedState {
        t: o.t,
        position: from_v2(&o.position),
        velocity: from_v2(&o.velocity),
        acceleration: from_v2(&o.acceleration),
        heading: o.heading,
        yaw_rate: o.yaw_rate,
        length: o.length,
        width: o.width,
        covariance,
    })
}

/// The `/tracks` message of grid step `step` of a scene (every track present at that step, in track order).
pub fn frame_pb(scene: &Scene, step: usize) -> pb::TrackedObjects {
    pb::TrackedObjects {
        step: step as u64,
        t: scene.grid.time(step),
        frame_id: FRAME_WORLD.into(),
        objects: scene.tracks.iter().filter_map(|t| t.state_at(step).map(|s| tracked_object_pb(t.id, t.class, s))).collect(),
    }
}

/// Writes a whole scene as a log: `/scene_info`, `/map`, the Foxglove map view and `/tf` once, then for
/// every grid step `/tracks`, `/scene` and (where any prediction was made at that step) `/predictions`.
///
/// The file is written to a temporary file beside `path` and renamed into place when complete.
pub fn write_scene(path: &Path, scene: &Scene, predictions: &[PredictionSet]) -> Result<(), LogError> {
    let mut w = LogWriter::create(path)?;
    w.write_scene_info(scene)?;
    w.write_map(scene.grid.t0, &scene.map)?;
    let mut by_step: Vec<Vec<&PredictionSet>> = vec![Vec::new(); scene.grid.len];
    for p in predictions {
        match by_step.get_mut(p.step) {
            Some(v) => v.push(p),
            None => {
                return Err(LogError::invalid(
                    path,
                    format!("prediction of actor {} by {}", p.actor, p.model),
                    "step",
                    format!("step {} is outside the {} grid steps", p.step, scene.grid.len),
                ));
            }
        }
    }
    for (step, at_step) in by_step.iter().enumerate() {
        let frame = frame_pb(scene, step);
        let preds: Vec<PredictionSet> = at_step.iter().map(|p| (*p).clone()).collect();
        w.write_frame_pb(&frame, scene.meta.sdc_track)?;
        if !preds.is_empty() {
            w.write_predictions(step, scene.grid.time(step), &preds)?;
        }
        w.write_scene_view(&frame, &preds)?;
    }
    w.finish()
}

/// Reads a log written by [`write_scene`] back into the exact [`Scene`].
pub fn read_scene(path: &Path) -> Result<Scene, LogError> {
    let r = LogReader::open(path)?;
    r.read_scene()
}

/// Reads a log's predictions (all steps), in log order.
pub fn read_predictions(path: &Path) -> Result<Vec<PredictionSet>, LogError> {
    let r = LogReader::open(path)?;
    r.predictions(None)
}

pub(crate) fn scene_from_parts(path: &Path, info: &pb::SceneInfo, map: Map, frames: &[pb::TrackedObjects]) -> Result<Scene, LogError> {
    // `write_scene` writes one `/tracks` frame per grid step; requiring that here also bounds every
    // allocation below by the data actually present (a corrupt step count cannot allocate).
    if info.steps != frames.len() as u64 {
        return Err(LogError::invalid(
            path,
            TOPIC_SCENE_INFO,
            "steps",
            format!("{} grid steps but {} {TOPIC_TRACKS} frames (not a log written by write_scene?)", info.steps, frames.len()),
        ));
    }
    let grid = TimeGrid { t0: info.t0, dt: info.dt, len: frames.len() };
    let mut tracks: Vec<Track> = Vec::with_capacity(info.tracks.len());
    let mut slot = std::collections::HashMap::with_capacity(info.tracks.len());
    for (i, t) in info.tracks.iter().enumerate() {
        let len = usize::try_from(t.len).ok().filter(|&l| l <= grid.len).ok_or_else(|| {
            LogError::invalid(
                path,
                format!("{TOPIC_SCENE_INFO} track {}", t.id),
                "len",
                format!("{} steps exceed the {}-step grid", t.len, grid.len),
            )
        })?;
        let first_step = usize::try_from(t.first_step).unwrap_or(usize::MAX);
        tracks.push(Track { id: t.id, class: class_from(t.class), first_step, states: vec![None; len] });
        slot.insert(t.id, i);
    }
    for f in frames {
        let step = usize::try_from(f.step).unwrap_or(usize::MAX);
        for o in &f.objects {
            let rec = || format!("{TOPIC_TRACKS} step {step} object {}", o.id);
            let &i = slot.get(&o.id).ok_or_else(|| LogError::invalid(path, rec(), "id", "not a track of /scene_info"))?;
            let tr = &mut tracks[i];
            let k = step.checked_sub(tr.first_step).filter(|&k| k < tr.states.len()).ok_or_else(|| {
                LogError::invalid(path, rec(), "step", format!("outside the track's steps {}..{}", tr.first_step, tr.end_step()))
            })?;
            let st = tracked_state_from_pb(o)
                .ok_or_else(|| LogError::invalid(path, rec(), "covariance", format!("{} values, expected 0 or 36", o.covariance.len())))?;
            tr.states[k] = Some(st);
        }
    }
    let meta = SceneMeta {
        source: info.source.clone(),
        sdc_track: info.sdc_track,
        tracks_to_predict: info.tracks_to_predict.clone(),
        current_step: info.current_step.map(|s| usize::try_from(s).unwrap_or(usize::MAX)),
    };
    Scene::new(info.scene_id.clone(), Arc::new(map), tracks, grid, meta).map_err(|e| crate::womd::scene_error(path, "log", e))
}

pub(crate) fn prediction_from_pb(step: usize, p: &pb::PredictedTrajectory) -> PredictionSet {
    PredictionSet {
        model: p.model.clone(),
        step,
        actor: p.actor,
        points_world: from_pts(&p.points),
        sigma: p.has_sigma.then(|| p.sigma.clone()),
    }
}

pub(crate) fn prediction_pb(p: &PredictionSet) -> pb::PredictedTrajectory {
    pb::PredictedTrajectory {
        actor: p.actor,
        model: p.model.clone(),
        points: pts(&p.points_world),
        sigma: p.sigma.clone().unwrap_or_default(),
        has_sigma: p.sigma.is_some(),
    }
}

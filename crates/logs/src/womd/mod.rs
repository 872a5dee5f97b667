//! Waymo Open Motion Dataset importer: `Scenario` TFRecords → [`Scene`].
//!
//! # Framing and decoding
//! Records are read with the TFRecord framing (masked CRC-32C of the length and of the payload are both
//! checked, see [`crate::tfrecord`]); each payload is decoded as a `waymo.open_dataset.Scenario`
//! (proto2) with hand-written `prost` messages ([`proto`]), unknown fields skipped.
//!
//! # Map
//! * **Lanes** (`LaneCenter`): centerline = the polyline's `(x, y)`; `entry_lanes` → predecessors,
//!   `exit_lanes` → successors, `left_neighbors`/`right_neighbors` (`LaneNeighbor.feature_id`) → left/right
//!   neighbours, `speed_limit_mph` × 0.44704 → m/s (`0` or absent = unknown). `is_intersection` is set for
//!   lanes with neither left nor right boundary segments (Waymo: "some lanes do not have any boundaries
//!   (i.e. lane centers in intersections)"). Lanes with fewer than two points are dropped.
//! * **Lane boundaries**: each `BoundarySegment` names a road line / road edge feature and a range
//!   `lane_start_index..=lane_end_index` of the lane's polyline. For every lane point in the range the
//!   boundary point is the closest point of the named feature's polyline; the segments are concatenated in
//!   order of `lane_start_index` into `left_boundary` / `right_boundary`.
//! * **Road lines** → [`LineKind::LaneMarking`], **road edges** → [`LineKind::RoadEdge`] map lines.
//! * **Crosswalks** → crosswalk polygons (a repeated closing vertex is removed).
//! * **Road surface**: WOMD has no drivable-area polygons. One corridor polygon is derived per lane: the
//!   centerline offset to the left by w/2 followed by the centerline offset to the right by w/2, reversed
//!   (per-vertex normals = the averaged directions of the adjacent segments). The lane width w is the
//!   median over centerline points of (distance to the left boundary + distance to the right boundary)
//!   when both boundaries exist, twice the median distance to the one boundary when only one exists, and
//!   [`DEFAULT_LANE_WIDTH`] (3.7 m) otherwise; it is clamped to [`LANE_WIDTH_RANGE`] because a boundary
//!   segment may be a road edge far from the lane (a parking strip, a median).
//! * Stop signs, speed bumps and driveways have no counterpart in the scene model and are not imported.
//! * **Dangling references**: WOMD lanes may refer to feature ids that are no lane of the scenario (or to
//!   boundary features that are no road line / edge, or to polyline indices out of range). Those
//!   references are dropped — [`Map::new`] rejects unknown lane references — and counted in
//!   [`ImportReport`].
//!
//! # Tracks
//! * One [`Track`] per WOMD track, id = `Track.id`, class from `object_type` (1 vehicle, 2 pedestrian,
//!   3 cyclist, anything else [`ActorClass::Other`]).
//! * States with `valid = false` become gaps (`None`); the track spans its first to its last valid step.
//! * Position = `center_x/y`, velocity = `velocity_x/y`, heading normalized to (−π, π], box = `length` ×
//!   `width`.
//! * **Derived kinematics** (WOMD has no acceleration or yaw rate), *causal*: a state may use only the
//!   states at or before its own time (an onboard tracker cannot see the next frame, and a central
//!   difference would hand every predictor 0.1 s of the future it is asked to predict). At step k,
//!   with j = k − 2 when that state is valid (else k − 1), `a_k = (v_k − v_j) / (t_k − t_j)` and
//!   `ω_k = wrap(θ_k − θ_j) / (t_k − t_j)` (the 0.2 s backward difference has the noise of a central
//!   one, delayed by a step; `wrap` unwraps the heading difference into (−π/2, π/2]: a box's heading
//!   is ambiguous by a half turn, and real WOMD tracks flip it by π between two steps — one val40
//!   vehicle at 11 m/s got ω = 15.6 rad/s from a flip, and the linear model's prediction from it was
//!   140 m off; no vehicle turns more than 90° in 0.2 s). A state with no valid predecessor within two
//!   steps (a track's first) gets zero.
//!
//! # Time grid
//! `t0 = timestamps_seconds[0]`, `dt` = 0.1 s (10 Hz), one step per timestamp. Every timestamp must lie
//! within [`GRID_TOLERANCE_S`] of its grid time (real files drift by up to ~0.02 s); states are stored at
//! their grid step's time.
//!
//! # Meta
//! `source = "womd"`, `sdc_track` = the id of `tracks[sdc_track_index]`, `tracks_to_predict` = the ids of
//! `tracks[tracks_to_predict[i].track_index]`, `current_step = current_time_index`, scene id = `scenario_id`.

pub mod proto;

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::sync::Arc;

use actorcast_scene::{
    ActorClass, ActorId, DVec2, Lane, LaneId, LineKind, Map, MapLine, Polygon, Scene, SceneError, SceneMeta, TimeGrid, Track, TrackedState,
    normalize_angle, point_segment_distance,
};
use prost::Message;

use crate::error::LogError;
use crate::tfrecord::{RecordError, TfRecordReader};

/// Lane width used for the road corridor when a lane has no boundaries, m.
pub const DEFAULT_LANE_WIDTH: f64 = 3.7;
/// Range the estimated lane width is clamped to, m.
pub const LANE_WIDTH_RANGE: (f64, f64) = (2.5, 5.0);
/// Largest allowed distance of a timestamp from its 10 Hz grid time, s (half a step).
pub const GRID_TOLERANCE_S: f64 = 0.05;
/// WOMD's step length, s.
pub const WOMD_DT: f64 = 0.1;
const MPH_TO_MPS: f64 = 0.44704;

/// What the importer dropped or derived while converting one scenario (nothing here is an error).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ImportReport {
    /// Lane topology references (entry/exit lanes, neighbours) to ids that are no lane of the scenario.
    pub dropped_lane_refs: usize,
    /// Boundary segments naming a feature that is no road line / road edge, or an index range outside
    /// the lane's polyline.
    pub dropped_boundary_refs: usize,
    /// Lanes with fewer than two polyline points.
    pub dropped_lanes: usize,
    /// Crosswalks with fewer than three vertices.
    pub dropped_crosswalks: usize,
    /// Features without a counterpart in the scene model (stop signs, speed bumps, driveways, unset).
    pub skipped_features: usize,
}

/// One imported scenario with its report.
#[derive(Debug, Clone)]
pub struct Imported {
    /// The scene.
    pub scene: Scene,
    /// What was dropped on the way.
    pub report: ImportReport,
}

/// Reads every scenario of a TFRecord file; the first bad record fails the whole file.
pub fn read_tfrecord(path: &Path) -> Result<Vec<Scene>, LogError> {
    Ok(read_tfrecord_detailed(path)?.into_iter().map(|i| i.scene).collect())
}

/// Like [`read_tfrecord`], keeping each scenario's [`ImportReport`].
pub fn read_tfrecord_detailed(path: &Path) -> Result<Vec<Imported>, LogError> {
    let mut out = Vec::new();
    for (index, rec) in TfRecordReader::open(path)? {
        let payload = rec.map_err(|e| match e {
            RecordError::Fatal(e) | RecordError::Skip(e) => e,
        })?;
        out.push(decode_scenario(&payload, path, index)?);
    }
    Ok(out)
}

/// Reads the good scenarios of a TFRecord file and reports the bad ones.
///
/// A record with a wrong payload CRC or an undecodable / invalid scenario is skipped and reading goes
/// on; broken framing (bad length CRC, truncation) ends the file, since later records cannot be found.
pub fn read_tfrecord_lenient(path: &Path) -> (Vec<Scene>, Vec<LogError>) {
    let (ok, errs) = read_tfrecord_lenient_detailed(path);
    (ok.into_iter().map(|i| i.scene).collect(), errs)
}

/// Like [`read_tfrecord_lenient`], keeping each scenario's [`ImportReport`].
pub fn read_tfrecord_lenient_detailed(path: &Path) -> (Vec<Imported>, Vec<LogError>) {
    match TfRecordReader::open(path) {
        Ok(r) => lenient(path, r),
        Err(e) => (Vec::new(), vec![e]),
    }
}

/// [`read_tfrecord_lenient_detailed`] over the bytes of a TFRecord file held in memory; `path` only
/// names the source in errors.
pub fn read_tfrecord_bytes_lenient(path: &Path, bytes: &[u8]) -> (Vec<Imported>, Vec<LogError>) {
    lenient(path, TfRecordReader::from_reader(path, bytes, bytes.len() as u64))
}

fn lenient<R: std::io::Read>(path: &Path, reader: TfRecordReader<R>) -> (Vec<Imported>, Vec<LogError>) {
    let mut ok = Vec::new();
    let mut errs = Vec::new();
    for (index, rec) in reader {
        match rec {
            Ok(payload) => match decode_scenario(&payload, path, index) {
                Ok(i) => ok.push(i),
                Err(e) => errs.push(e),
            },
            Err(RecordError::Fatal(e) | RecordError::Skip(e)) => errs.push(e),
        }
    }
    (ok, errs)
}

/// Decodes and converts one `Scenario` payload. `path` and `index` only name the record in errors.
pub fn decode_scenario(payload: &[u8], path: &Path, index: usize) -> Result<Imported, LogError> {
    let rec = format!("record {index}");
    let sc = proto::Scenario::decode(payload)
        .map_err(|e| LogError::invalid(path, &rec, "Scenario", format!("not a waymo.open_dataset.Scenario: {e}")))?;
    convert(&sc, path, &rec)
}

fn convert(sc: &proto::Scenario, path: &Path, rec: &str) -> Result<Imported, LogError> {
    let id = match sc.scenario_id.as_deref() {
        Some(s) if !s.is_empty() => s.to_string(),
        _ => return Err(LogError::invalid(path, rec, "scenario_id", "missing or empty")),
    };
    let rec = format!("{rec} (scenario {id})");
    let rec = rec.as_str();
    let grid = time_grid(sc, path, rec)?;
    let mut report = ImportReport::default();
    let map = convert_map(&sc.map_features, path, rec, &mut report)?;
    let tracks = convert_tracks(sc, &grid, path, rec)?;

    let track_id = |i: i32, field: &str| -> Result<ActorId, LogError> {
        usize::try_from(i)
            .ok()
            .and_then(|i| tracks.get(i))
            .map(|t| t.id)
            .ok_or_else(|| LogError::invalid(path, rec, field, format!("track index {i} is outside the {} tracks", tracks.len())))
    };
    let sdc_track = sc.sdc_track_index.map(|i| track_id(i, "sdc_track_index")).transpose()?;
    let tracks_to_predict = sc
        .tracks_to_predict
        .iter()
        .map(|t| match t.track_index {
            Some(i) => track_id(i, "tracks_to_predict.track_index"),
            None => Err(LogError::invalid(path, rec, "tracks_to_predict.track_index", "missing")),
        })
        .collect::<Result<Vec<_>, _>>()?;
    let current_step = match sc.current_time_index {
        None => None,
        Some(c) => match usize::try_from(c) {
            Ok(c) if c < grid.len => Some(c),
            _ => return Err(LogError::invalid(path, rec, "current_time_index", format!("{c} is outside the {} steps", grid.len))),
        },
    };
    let meta = SceneMeta { source: "womd".into(), sdc_track, tracks_to_predict, current_step };
    let scene = Scene::new(id, Arc::new(map), tracks, grid, meta).map_err(|e| scene_error(path, rec, e))?;
    Ok(Imported { scene, report })
}

/// Converts a [`SceneError`] into a [`LogError`] keeping its record and field.
pub(crate) fn scene_error(path: &Path, rec: &str, e: SceneError) -> LogError {
    let (record, field) = match &e {
        SceneError::NonFinite { record, field, .. } | SceneError::Invalid { record, field, .. } => (record.clone(), field.to_string()),
        SceneError::OffGrid { record, .. } => (record.clone(), "t".into()),
        SceneError::UnknownLane { lane, field, .. } => (format!("lane {lane}"), field.to_string()),
        SceneError::DuplicateId { what, .. } => (format!("{what}s"), "id".into()),
    };
    LogError::invalid(path, format!("{rec} {record}"), field, e.to_string())
}

fn time_grid(sc: &proto::Scenario, path: &Path, rec: &str) -> Result<TimeGrid, LogError> {
    let ts = &sc.timestamps_seconds;
    let Some(&t0) = ts.first() else {
        return Err(LogError::invalid(path, rec, "timestamps_seconds", "empty"));
    };
    let grid = TimeGrid { t0, dt: WOMD_DT, len: ts.len() };
    for (k, &t) in ts.iter().enumerate() {
        if !t.is_finite() {
            return Err(LogError::invalid(path, rec, "timestamps_seconds", format!("timestamp {k} is not finite ({t})")));
        }
        let dev = t - grid.time(k);
        if dev.abs() > GRID_TOLERANCE_S {
            return Err(LogError::invalid(
                path,
                rec,
                "timestamps_seconds",
                format!("timestamp {k} = {t} s is {dev:+.3} s off the 10 Hz grid from {t0} s (tolerance {GRID_TOLERANCE_S} s)"),
            ));
        }
    }
    Ok(grid)
}

fn finite(path: &Path, rec: impl Fn() -> String, field: &str, v: f64) -> Result<f64, LogError> {
    if v.is_finite() { Ok(v) } else { Err(LogError::invalid(path, rec(), field, format!("not finite ({v})"))) }
}

fn convert_tracks(sc: &proto::Scenario, grid: &TimeGrid, path: &Path, rec: &str) -> Result<Vec<Track>, LogError> {
    let mut out = Vec::with_capacity(sc.tracks.len());
    for (ti, t) in sc.tracks.iter().enumerate() {
        let trec = || format!("{rec} track {ti}");
        let raw_id = t.id.ok_or_else(|| LogError::invalid(path, trec(), "tracks.id", "missing"))?;
        let id = u64::try_from(raw_id).map_err(|_| LogError::invalid(path, trec(), "tracks.id", format!("{raw_id} is negative")))?;
        let class = match t.object_type.unwrap_or(0) {
            1 => ActorClass::Vehicle,
            2 => ActorClass::Pedestrian,
            3 => ActorClass::Cyclist,
            _ => ActorClass::Other,
        };
        if t.states.len() != grid.len {
            return Err(LogError::invalid(path, trec(), "tracks.states", format!("{} states for {} timestamps", t.states.len(), grid.len)));
        }
        // Raw valid states on the grid.
        let mut raw: Vec<Option<RawState>> = Vec::with_capacity(grid.len);
        for (k, s) in t.states.iter().enumerate() {
            if !s.valid.unwrap_or(false) {
                raw.push(None);
                continue;
            }
            let srec = || format!("{rec} track {ti} (id {id}) step {k}");
            let get = |v: Option<f64>, field: &str| -> Result<f64, LogError> {
                let v = v.ok_or_else(|| LogError::invalid(path, srec(), field, "missing in a valid state"))?;
                finite(path, srec, field, v)
            };
            let x = get(s.center_x, "tracks.states.center_x")?;
            let y = get(s.center_y, "tracks.states.center_y")?;
            let length = get(s.length.map(f64::from), "tracks.states.length")?;
            let width = get(s.width.map(f64::from), "tracks.states.width")?;
            let heading = get(s.heading.map(f64::from), "tracks.states.heading")?;
            let vx = get(s.velocity_x.map(f64::from), "tracks.states.velocity_x")?;
            let vy = get(s.velocity_y.map(f64::from), "tracks.states.velocity_y")?;
            for (field, v) in [("tracks.states.length", length), ("tracks.states.width", width)] {
                if v <= 0.0 {
                    return Err(LogError::invalid(path, srec(), field, format!("{v} m is not a positive box size")));
                }
            }
            raw.push(Some((DVec2::new(x, y), DVec2::new(vx, vy), normalize_angle(heading), length, width)));
        }
        let Some(first) = raw.iter().position(Option::is_some) else {
            out.push(Track { id, class, first_step: 0, states: Vec::new() });
            continue;
        };
        let last = raw.iter().rposition(Option::is_some).unwrap_or(first);
        let states = (first..=last)
            .map(|k| {
                raw[k].map(|(position, velocity, heading, length, width)| {
                    let (acceleration, yaw_rate) = derivatives(&raw, grid, k);
                    TrackedState { t: grid.time(k), position, velocity, acceleration, heading, yaw_rate, length, width, covariance: None }
                })
            })
            .collect();
        out.push(Track { id, class, first_step: first, states });
    }
    Ok(out)
}

/// A valid raw state: position, velocity, heading, length, width.
pub(crate) type RawState = (DVec2, DVec2, f64, f64, f64);

/// Causal finite differences of velocity and unwrapped heading: from the state two steps back (one when that is a gap) to this one.
pub(crate) fn derivatives(raw: &[Option<RawState>], grid: &TimeGrid, k: usize) -> (DVec2, f64) {
    let Some(cur) = raw.get(k).copied().flatten() else { return (DVec2::ZERO, 0.0) };
    let back = |n: usize| k.checked_sub(n).and_then(|j| raw[j].map(|s| (j, s)));
    let Some((j, prev)) = back(2).or_else(|| back(1)) else { return (DVec2::ZERO, 0.0) };
    let dt = grid.time(k) - grid.time(j);
    ((cur.1 - prev.1) / dt, wrap_half_turn(cur.2 - prev.2) / dt)
}

/// `a` wrapped into (−π/2, π/2]: a heading change modulo the half turn by which a box's heading is
/// ambiguous.
pub(crate) fn wrap_half_turn(a: f64) -> f64 {
    let h = std::f64::consts::FRAC_PI_2;
    let w = normalize_angle(a);
    if w > h {
        w - std::f64::consts::PI
    } else if w <= -h {
        w + std::f64::consts::PI
    } else {
        w
    }
}

fn points(pts: &[proto::MapPoint], path: &Path, rec: impl Fn() -> String, field: &str) -> Result<Vec<DVec2>, LogError> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| {
            let x = finite(path, &rec, field, p.x.unwrap_or(0.0))
                .map_err(|_| LogError::invalid(path, rec(), format!("{field}[{i}].x"), format!("not finite ({:?})", p.x)))?;
            let y = finite(path, &rec, field, p.y.unwrap_or(0.0))
                .map_err(|_| LogError::invalid(path, rec(), format!("{field}[{i}].y"), format!("not finite ({:?})", p.y)))?;
            Ok(DVec2::new(x, y))
        })
        .collect()
}

fn convert_map(features: &[proto::MapFeature], path: &Path, rec: &str, report: &mut ImportReport) -> Result<Map, LogError> {
    // Pass 1: geometry of every line-like feature and the lane set.
    let mut line_geom: HashMap<i64, Vec<DVec2>> = HashMap::new();
    let mut lines = Vec::new();
    let mut crosswalks = Vec::new();
    let mut lane_feats: Vec<(i64, &proto::LaneCenter, Vec<DVec2>)> = Vec::new();
    for (fi, f) in features.iter().enumerate() {
        let frec = || format!("{rec} map feature {fi} (id {})", f.id.unwrap_or(-1));
        let fid = f.id.unwrap_or(-1);
        if let Some(lane) = &f.lane {
            let raw_id = f.id.ok_or_else(|| LogError::invalid(path, frec(), "map_features.id", "missing on a lane"))?;
            if raw_id < 0 {
                return Err(LogError::invalid(path, frec(), "map_features.id", format!("{raw_id} is negative")));
            }
            let pts = points(&lane.polyline, path, frec, "lane.polyline")?;
            if pts.len() < 2 {
                report.dropped_lanes += 1;
                continue;
            }
            lane_feats.push((raw_id, lane, pts));
        } else if let Some(l) = &f.road_line {
            let pts = points(&l.polyline, path, frec, "road_line.polyline")?;
            line_geom.insert(fid, pts.clone());
            lines.push(MapLine { kind: LineKind::LaneMarking, points: pts });
        } else if let Some(l) = &f.road_edge {
            let pts = points(&l.polyline, path, frec, "road_edge.polyline")?;
            line_geom.insert(fid, pts.clone());
            lines.push(MapLine { kind: LineKind::RoadEdge, points: pts });
        } else if let Some(c) = &f.crosswalk {
            let mut pts = points(&c.polygon, path, frec, "crosswalk.polygon")?;
            if pts.len() > 3 && pts.first() == pts.last() {
                pts.pop();
            }
            if pts.len() < 3 {
                report.dropped_crosswalks += 1;
            } else {
                crosswalks.push(Polygon::new(pts));
            }
        } else {
            report.skipped_features += 1;
        }
    }
    let lane_ids: HashSet<i64> = lane_feats.iter().map(|(id, _, _)| *id).collect();
    let mut lanes = Vec::with_capacity(lane_feats.len());
    let mut roads = Vec::with_capacity(lane_feats.len());
    for (id, lc, centerline) in lane_feats {
        let lrec = || format!("{rec} lane {id}");
        let mut refs = |ids: &mut dyn Iterator<Item = i64>| -> Vec<LaneId> {
            let mut v = Vec::new();
            for t in ids {
                if lane_ids.contains(&t) && t != id {
                    let t = t as LaneId;
                    if !v.contains(&t) {
                        v.push(t);
                    }
                } else {
                    report.dropped_lane_refs += 1;
                }
            }
            v
        };
        let predecessors = refs(&mut lc.entry_lanes.iter().copied());
        let successors = refs(&mut lc.exit_lanes.iter().copied());
        let left_neighbors = refs(&mut lc.left_neighbors.iter().map(|n| n.feature_id.unwrap_or(-1)));
        let right_neighbors = refs(&mut lc.right_neighbors.iter().map(|n| n.feature_id.unwrap_or(-1)));
        let speed_limit = match lc.speed_limit_mph {
            None => None,
            Some(0.0) => None,
            Some(v) if v.is_finite() && v > 0.0 => Some(v * MPH_TO_MPS),
            Some(v) => {
                return Err(LogError::invalid(path, lrec(), "lane.speed_limit_mph", format!("{v} is not a non-negative finite speed")));
            }
        };
        let left_boundary = boundary(&centerline, &lc.left_boundaries, &line_geom, report);
        let right_boundary = boundary(&centerline, &lc.right_boundaries, &line_geom, report);
        let width = lane_width(&centerline, &left_boundary, &right_boundary);
        if let Some(poly) = corridor(&centerline, width) {
            roads.push(poly);
        }
        lanes.push(Lane {
            id: id as LaneId,
            is_intersection: lc.left_boundaries.is_empty() && lc.right_boundaries.is_empty(),
            centerline,
            left_boundary,
            right_boundary,
            successors,
            predecessors,
            left_neighbors,
            right_neighbors,
            speed_limit,
        });
    }
    Map::new(roads, crosswalks, lanes, lines).map_err(|e| scene_error(path, rec, e))
}

/// The closest point to `p` on a polyline (`pts` non-empty).
fn closest_on_polyline(p: DVec2, pts: &[DVec2]) -> DVec2 {
    if pts.len() == 1 {
        return pts[0];
    }
    let mut best = pts[0];
    let mut best_d = f64::INFINITY;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = b - a;
        let len2 = ab.length_squared();
        let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let q = a + ab * t;
        let d = q.distance_squared(p);
        if d < best_d {
            best_d = d;
            best = q;
        }
    }
    best
}

fn boundary(
    centerline: &[DVec2],
    segs: &[proto::BoundarySegment],
    geom: &HashMap<i64, Vec<DVec2>>,
    report: &mut ImportReport,
) -> Vec<DVec2> {
    let mut segs: Vec<&proto::BoundarySegment> = segs.iter().collect();
    segs.sort_by_key(|s| s.lane_start_index.unwrap_or(0));
    let mut out: Vec<DVec2> = Vec::new();
    for s in segs {
        let Some(line) = s.boundary_feature_id.and_then(|id| geom.get(&id)).filter(|l| !l.is_empty()) else {
            report.dropped_boundary_refs += 1;
            continue;
        };
        let (a, b) = (s.lane_start_index.unwrap_or(0), s.lane_end_index.unwrap_or(0));
        let (Ok(a), Ok(b)) = (usize::try_from(a), usize::try_from(b)) else {
            report.dropped_boundary_refs += 1;
            continue;
        };
        if a > b || b >= centerline.len() {
            report.dropped_boundary_refs += 1;
            continue;
        }
        for &p in &centerline[a..=b] {
            let q = closest_on_polyline(p, line);
            if out.last() != Some(&q) {
                out.push(q);
            }
        }
    }
    out
}

pub(crate) fn median_distance(centerline: &[DVec2], line: &[DVec2]) -> Option<f64> {
    if line.is_empty() {
        return None;
    }
    let mut d: Vec<f64> = centerline
        .iter()
        .map(|&p| match line.len() {
            1 => p.distance(line[0]),
            _ => line.windows(2).map(|w| point_segment_distance(p, w[0], w[1])).fold(f64::INFINITY, f64::min),
        })
        .collect();
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

/// Lane width estimate (see the module docs).
fn lane_width(centerline: &[DVec2], left: &[DVec2], right: &[DVec2]) -> f64 {
    let w = match (median_distance(centerline, left), median_distance(centerline, right)) {
        (Some(l), Some(r)) => l + r,
        (Some(d), None) | (None, Some(d)) => 2.0 * d,
        (None, None) => DEFAULT_LANE_WIDTH,
    };
    w.clamp(LANE_WIDTH_RANGE.0, LANE_WIDTH_RANGE.1)
}

/// The corridor polygon of a centerline offset by `width / 2` to each side, or `None` when the
/// centerline has no length.
pub(crate) fn corridor(centerline: &[DVec2], width: f64) -> Option<Polygon> {
    let mut c: Vec<DVec2> = Vec::with_capacity(centerline.len());
    for &p in centerline {
        if c.last().is_none_or(|q: &DVec2| q.distance(p) > 1e-6) {
            c.push(p);
        }
    }
    if c.len() < 2 {
        return None;
    }
    let n = c.len();
    let dirs: Vec<DVec2> = c.windows(2).map(|w| (w[1] - w[0]).normalize()).collect();
    let half = width / 2.0;
    let normal = |i: usize| -> DVec2 {
        let d = match i {
            0 => dirs[0],
            i if i == n - 1 => dirs[n - 2],
            i => {
                let s = dirs[i - 1] + dirs[i];
                if s.length_squared() > 1e-12 { s.normalize() } else { dirs[i] }
            }
        };
        d.perp()
    };
    let mut pts: Vec<DVec2> = (0..n).map(|i| c[i] + normal(i) * half).collect();
    pts.extend((0..n).rev().map(|i| c[i] - normal(i) * half));
    Some(Polygon::new(pts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corridor_of_straight_lane() {
        let p = corridor(&[DVec2::new(0.0, 0.0), DVec2::new(10.0, 0.0)], 4.0).expect("corridor");
        assert_eq!(p.points, vec![DVec2::new(0.0, 2.0), DVec2::new(10.0, 2.0), DVec2::new(10.0, -2.0), DVec2::new(0.0, -2.0)]);
        assert!((p.signed_area().abs() - 40.0).abs() < 1e-9);
        assert!(corridor(&[DVec2::ONE, DVec2::ONE], 3.0).is_none());
    }

    #[test]
    fn backward_differences_never_look_ahead() {
        let grid = TimeGrid::hz10(0.0, 5);
        let s = |vx: f64, h: f64| Some((DVec2::ZERO, DVec2::new(vx, 0.0), h, 4.0, 2.0));
        // Heading crosses ±π: the difference must be unwrapped.
        let raw = vec![s(1.0, 3.1), s(2.0, -3.1), None, s(5.0, 0.0), s(9.0, 0.1)];
        assert_eq!(derivatives(&raw, &grid, 0), (DVec2::ZERO, 0.0), "a track's first state has no past");
        let (a1, w1) = derivatives(&raw, &grid, 1);
        assert!((a1.x - 10.0).abs() < 1e-9, "one step back");
        let expect = normalize_angle(-3.1 - 3.1) / 0.1;
        assert!((w1 - expect).abs() < 1e-9 && w1 > 0.0);
        let (a3, _) = derivatives(&raw, &grid, 3);
        assert!((a3.x - 15.0).abs() < 1e-9, "two steps back (3 m/s over 0.2 s)");
        let (a4, w4) = derivatives(&raw, &grid, 4);
        assert!((a4.x - 40.0).abs() < 1e-9 && (w4 - 1.0).abs() < 1e-9, "one step back when two steps back is a gap");
        assert_eq!(derivatives(&raw, &grid, 2), (DVec2::ZERO, 0.0), "a gap");
        // A later state never changes an earlier one's derivatives.
        let mut changed = raw.clone();
        changed[4] = s(-50.0, 2.0);
        for k in 0..4 {
            assert_eq!(derivatives(&raw, &grid, k), derivatives(&changed, &grid, k), "step {k}");
        }
        // A box heading flipped by a half turn between two steps (a labelling glitch, not a turn):
        // the yaw rate is the small remainder, not ±π / 0.2 s.
        let raw = vec![s(5.0, 0.30), s(5.0, 0.31 - std::f64::consts::PI), s(5.0, 0.32)];
        let (_, w1) = derivatives(&raw, &grid, 1);
        assert!((w1 - 0.1).abs() < 1e-9, "{w1}");
        let (_, w2) = derivatives(&raw, &grid, 2);
        assert!((w2 - 0.1).abs() < 1e-9, "{w2}");
        assert!((wrap_half_turn(3.0) - (3.0 - std::f64::consts::PI)).abs() < 1e-12);
        assert!((wrap_half_turn(-1.0) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn closest_point() {
        let q = closest_on_polyline(DVec2::new(5.0, 3.0), &[DVec2::new(0.0, 0.0), DVec2::new(10.0, 0.0)]);
        assert_eq!(q, DVec2::new(5.0, 0.0));
    }
}

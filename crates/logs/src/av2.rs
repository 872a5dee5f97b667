//! Argoverse 2 Motion Forecasting importer: one scenario directory (`scenario_<id>.parquet` +
//! `log_map_archive_<id>.json`) → [`Scene`].
//!
//! # Tracks (parquet, one row per track per timestep)
//! * Columns read: `track_id`, `object_type`, `object_category`, `timestep`, `observed`, `position_x`,
//!   `position_y`, `heading`, `velocity_x`, `velocity_y`, and the per-scenario constants `scenario_id`,
//!   `focal_track_id`, `start_timestamp`, `num_timestamps`. A missing column is an error naming it.
//! * Track ids: numeric `track_id`s are kept; non-numeric ones (the ego, `"AV"`) get ids above the largest
//!   numeric id, in order of first appearance.
//! * Class: `vehicle`, `bus` → vehicle; `pedestrian` → pedestrian; `cyclist`, `motorcyclist`,
//!   `riderless_bicycle` → cyclist; everything else (`static`, `background`, `construction`, `unknown`) →
//!   other.
//! * Box size: AV2 has no extents, so every state gets the per-type default of [`default_box`]:
//!
//!   | `object_type` | length × width (m) |
//!   |---|---|
//!   | vehicle | 4.5 × 2.0 |
//!   | bus | 12.0 × 2.6 |
//!   | pedestrian | 0.7 × 0.7 |
//!   | cyclist, riderless_bicycle | 1.8 × 0.7 |
//!   | motorcyclist | 2.2 × 0.8 |
//!   | static, background, construction, unknown, other | 1.0 × 1.0 |
//!
//! * Acceleration and yaw rate: causal (backward) finite differences of velocity and unwrapped heading,
//!   exactly as for WOMD (see [`crate::womd`]).
//! * Grid: 10 Hz, `t0 = start_timestamp` (ns) / 10⁹, `len = num_timestamps`; a row's step is its `timestep`.
//!
//! # Meta
//! `source = "av2"`, `sdc_track` = the `"AV"` track, `tracks_to_predict` = the focal track first, then the
//! scored tracks (`object_category` 2) in id order, `current_step` = the last observed timestep (49 for the
//! standard 50 observed + 60 future split).
//!
//! # Map (JSON)
//! * `lane_segments` → lanes: `centerline` when present (else the mean of the two boundaries resampled to
//!   the same number of points by arc length), `left_lane_boundary` / `right_lane_boundary`, `predecessors`
//!   / `successors`, `left_neighbor_id` / `right_neighbor_id`, `is_intersection`. References to lane ids not
//!   in the archive are dropped and counted ([`ImportReport::dropped_lane_refs`]).
//! * `pedestrian_crossings` → crosswalk polygons `edge1[0], edge1[1], edge2[1], edge2[0]`.
//! * `drivable_areas` → road polygons (`area_boundary`).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use actorcast_scene::{
    ActorClass, ActorId, DVec2, Lane, LaneId, Map, Polygon, Scene, SceneMeta, TimeGrid, Track, TrackedState, normalize_angle,
};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use serde::Deserialize;

use crate::error::LogError;
pub use crate::womd::ImportReport;
use crate::womd::{RawState, derivatives, scene_error};

/// AV2's step length, s.
pub const AV2_DT: f64 = 0.1;

/// Default box `(length, width)` in metres for an AV2 `object_type` (see the module table).
pub fn default_box(object_type: &str) -> (f64, f64) {
    match object_type {
        "vehicle" => (4.5, 2.0),
        "bus" => (12.0, 2.6),
        "pedestrian" => (0.7, 0.7),
        "cyclist" | "riderless_bicycle" => (1.8, 0.7),
        "motorcyclist" => (2.2, 0.8),
        _ => (1.0, 1.0),
    }
}

fn class_of(object_type: &str) -> ActorClass {
    match object_type {
        "vehicle" | "bus" => ActorClass::Vehicle,
        "pedestrian" => ActorClass::Pedestrian,
        "cyclist" | "motorcyclist" | "riderless_bicycle" => ActorClass::Cyclist,
        _ => ActorClass::Other,
    }
}

/// Finds the scenario parquet and map JSON of a scenario directory.
pub fn scenario_files(dir: &Path) -> Result<(PathBuf, PathBuf), LogError> {
    let rd = std::fs::read_dir(dir).map_err(|e| LogError::io(dir, e))?;
    let (mut parquet, mut map) = (None, None);
    let mut names: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    names.sort();
    for p in names {
        let n = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if n.starts_with("scenario_") && n.ends_with(".parquet") && parquet.is_none() {
            parquet = Some(p);
        } else if n.starts_with("log_map_archive_") && n.ends_with(".json") && map.is_none() {
            map = Some(p);
        }
    }
    match (parquet, map) {
        (Some(a), Some(b)) => Ok((a, b)),
        (None, _) => Err(LogError::invalid(dir, "scenario directory", "scenario_*.parquet", "no scenario parquet file")),
        (_, None) => Err(LogError::invalid(dir, "scenario directory", "log_map_archive_*.json", "no map archive")),
    }
}

/// Reads one AV2 scenario directory.
pub fn read_scenario(dir: &Path) -> Result<Scene, LogError> {
    read_scenario_detailed(dir).map(|(s, _)| s)
}

/// Like [`read_scenario`], with what was dropped on the way.
pub fn read_scenario_detailed(dir: &Path) -> Result<(Scene, ImportReport), LogError> {
    let (pq, mj) = scenario_files(dir)?;
    read_files(&pq, &mj)
}

/// Reads a scenario from its parquet and map files.
pub fn read_files(parquet_path: &Path, map_path: &Path) -> Result<(Scene, ImportReport), LogError> {
    let mut report = ImportReport::default();
    let map = read_map(map_path, &mut report)?;
    let rows = read_rows(parquet_path)?;
    let scene = build_scene(parquet_path, rows, map)?;
    Ok((scene, report))
}

// ---------------------------------------------------------------- parquet

struct Rows {
    scenario_id: String,
    focal: String,
    start_timestamp: f64,
    num_timestamps: i64,
    rows: Vec<Row>,
}

struct Row {
    track_id: String,
    object_type: String,
    category: i64,
    timestep: i64,
    observed: bool,
    pos: DVec2,
    heading: f64,
    vel: DVec2,
}

const COLUMNS: [&str; 14] = [
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "observed",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "focal_track_id",
    "start_timestamp",
    "num_timestamps",
];

fn num(path: &Path, row: usize, col: &str, f: &Field) -> Result<f64, LogError> {
    let v = match f {
        Field::Double(v) => *v,
        Field::Float(v) => f64::from(*v),
        Field::Long(v) => *v as f64,
        Field::Int(v) => f64::from(*v),
        Field::ULong(v) => *v as f64,
        Field::UInt(v) => f64::from(*v),
        Field::Short(v) => f64::from(*v),
        Field::Byte(v) => f64::from(*v),
        other => return Err(LogError::invalid(path, format!("row {row}"), col, format!("expected a number, found {other}"))),
    };
    if !v.is_finite() {
        return Err(LogError::invalid(path, format!("row {row}"), col, format!("not finite ({v})")));
    }
    Ok(v)
}

fn int(path: &Path, row: usize, col: &str, f: &Field) -> Result<i64, LogError> {
    match f {
        Field::Long(v) => Ok(*v),
        Field::Int(v) => Ok(i64::from(*v)),
        Field::Short(v) => Ok(i64::from(*v)),
        Field::Byte(v) => Ok(i64::from(*v)),
        Field::UInt(v) => Ok(i64::from(*v)),
        Field::ULong(v) => i64::try_from(*v).map_err(|_| LogError::invalid(path, format!("row {row}"), col, "out of range")),
        other => Err(LogError::invalid(path, format!("row {row}"), col, format!("expected an integer, found {other}"))),
    }
}

fn text(path: &Path, row: usize, col: &str, f: &Field) -> Result<String, LogError> {
    match f {
        Field::Str(s) => Ok(s.clone()),
        Field::Long(v) => Ok(v.to_string()),
        Field::Int(v) => Ok(v.to_string()),
        other => Err(LogError::invalid(path, format!("row {row}"), col, format!("expected a string, found {other}"))),
    }
}

/// [`read_rows_unguarded`], with the parquet decoder's panics on corrupt pages (parquet 56 indexes
/// and asserts on definition levels and page ranges it reads from the file) turned into an error
/// naming the file.
///
/// The panic is not printed either: while the decoder runs, this thread's panics are silenced by a
/// hook installed once that defers to the previous hook for every other panic (other threads, and
/// this thread outside the decoder).
fn read_rows(path: &Path) -> Result<Rows, LogError> {
    install_quiet_hook();
    QUIET_PANICS.with(|q| q.set(true));
    let result = std::panic::catch_unwind(|| read_rows_unguarded(path));
    QUIET_PANICS.with(|q| q.set(false));
    result.unwrap_or_else(|p| {
        let msg = p.downcast_ref::<String>().map(String::as_str).or_else(|| p.downcast_ref::<&str>().copied()).unwrap_or("no message");
        Err(LogError::invalid(path, "row data", "parquet", format!("corrupt column data: the parquet decoder failed ({msg})")))
    })
}

thread_local! {
    /// Set while this thread runs the parquet decoder inside [`read_rows`].
    static QUIET_PANICS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Wraps the process's panic hook (once) so that panics on a thread inside [`read_rows`] print nothing.
fn install_quiet_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET_PANICS.with(|q| q.get()) {
                previous(info);
            }
        }));
    });
}

fn read_rows_unguarded(path: &Path) -> Result<Rows, LogError> {
    let file = File::open(path).map_err(|e| LogError::io(path, e))?;
    let reader = SerializedFileReader::new(file).map_err(|e| LogError::invalid(path, "footer", "parquet metadata", e.to_string()))?;
    let schema = reader.metadata().file_metadata().schema_descr();
    let names: Vec<String> = schema.root_schema().get_fields().iter().map(|f| f.name().to_string()).collect();
    let mut idx = [0usize; COLUMNS.len()];
    for (k, c) in COLUMNS.iter().enumerate() {
        idx[k] = names
            .iter()
            .position(|n| n == c)
            .ok_or_else(|| LogError::invalid(path, "schema", *c, format!("column missing (columns: {})", names.join(", "))))?;
    }
    let iter = reader.get_row_iter(None).map_err(|e| LogError::invalid(path, "row 0", "parquet", e.to_string()))?;
    let mut rows = Vec::new();
    let mut consts: Option<(String, String, f64, i64)> = None;
    for (r, row) in iter.enumerate() {
        let row = row.map_err(|e| LogError::invalid(path, format!("row {r}"), "parquet", e.to_string()))?;
        let f: Vec<&Field> = row.get_column_iter().map(|(_, f)| f).collect();
        let get = |k: usize| -> Result<&Field, LogError> {
            f.get(idx[k]).copied().ok_or_else(|| LogError::invalid(path, format!("row {r}"), COLUMNS[k], "missing in the row"))
        };
        let observed = match get(4)? {
            Field::Bool(b) => *b,
            other => return Err(LogError::invalid(path, format!("row {r}"), "observed", format!("expected a bool, found {other}"))),
        };
        let c = (
            text(path, r, COLUMNS[10], get(10)?)?,
            text(path, r, COLUMNS[11], get(11)?)?,
            num(path, r, COLUMNS[12], get(12)?)?,
            int(path, r, COLUMNS[13], get(13)?)?,
        );
        match &consts {
            None => consts = Some(c),
            Some(prev) if *prev != c => {
                return Err(LogError::invalid(path, format!("row {r}"), "scenario_id", "per-scenario columns change within the file"));
            }
            Some(_) => {}
        }
        rows.push(Row {
            track_id: text(path, r, COLUMNS[0], get(0)?)?,
            object_type: text(path, r, COLUMNS[1], get(1)?)?,
            category: int(path, r, COLUMNS[2], get(2)?)?,
            timestep: int(path, r, COLUMNS[3], get(3)?)?,
            observed,
            pos: DVec2::new(num(path, r, COLUMNS[5], get(5)?)?, num(path, r, COLUMNS[6], get(6)?)?),
            heading: num(path, r, COLUMNS[7], get(7)?)?,
            vel: DVec2::new(num(path, r, COLUMNS[8], get(8)?)?, num(path, r, COLUMNS[9], get(9)?)?),
        });
    }
    let (scenario_id, focal, start_timestamp, num_timestamps) =
        consts.ok_or_else(|| LogError::invalid(path, "row 0", "rows", "the file has no rows"))?;
    Ok(Rows { scenario_id, focal, start_timestamp, num_timestamps, rows })
}

fn build_scene(path: &Path, data: Rows, map: Map) -> Result<Scene, LogError> {
    let len = usize::try_from(data.num_timestamps)
        .ok()
        .filter(|&n| n > 0 && n <= 100_000)
        .ok_or_else(|| LogError::invalid(path, "row 0", "num_timestamps", format!("{} is not a usable step count", data.num_timestamps)))?;
    let t0 = data.start_timestamp * 1e-9;
    if t0 < 0.0 {
        return Err(LogError::invalid(path, "row 0", "start_timestamp", format!("{} ns is negative", data.start_timestamp)));
    }
    let grid = TimeGrid { t0, dt: AV2_DT, len };
    // Id assignment.
    let max_numeric = data.rows.iter().filter_map(|r| r.track_id.parse::<u64>().ok()).max().unwrap_or(0);
    let mut ids: HashMap<String, ActorId> = HashMap::new();
    let mut next = max_numeric + 1;
    let mut order: Vec<String> = Vec::new();
    for r in &data.rows {
        if !ids.contains_key(&r.track_id) {
            let id = match r.track_id.parse::<u64>() {
                Ok(v) => v,
                Err(_) => {
                    next += 1;
                    next - 1
                }
            };
            ids.insert(r.track_id.clone(), id);
            order.push(r.track_id.clone());
        }
    }
    struct Acc {
        object_type: String,
        category: i64,
        raw: Vec<Option<RawState>>,
    }
    let mut acc: HashMap<String, Acc> = HashMap::new();
    let mut current: Option<usize> = None;
    for (i, r) in data.rows.iter().enumerate() {
        let rec = || format!("row {i} (track {})", r.track_id);
        let step = usize::try_from(r.timestep)
            .ok()
            .filter(|&s| s < len)
            .ok_or_else(|| LogError::invalid(path, rec(), "timestep", format!("{} is outside 0..{len}", r.timestep)))?;
        let a = acc.entry(r.track_id.clone()).or_insert_with(|| Acc {
            object_type: r.object_type.clone(),
            category: r.category,
            raw: vec![None; len],
        });
        if a.raw[step].is_some() {
            return Err(LogError::invalid(path, rec(), "timestep", format!("two rows for step {step}")));
        }
        let (l, w) = default_box(&r.object_type);
        a.raw[step] = Some((r.pos, r.vel, normalize_angle(r.heading), l, w));
        a.category = a.category.max(r.category);
        if r.observed {
            current = Some(current.map_or(step, |c: usize| c.max(step)));
        }
    }
    let mut tracks = Vec::with_capacity(order.len());
    for tid in &order {
        let Some(a) = acc.get(tid) else { continue };
        let id = ids[tid];
        let Some(first) = a.raw.iter().position(Option::is_some) else { continue };
        let last = a.raw.iter().rposition(Option::is_some).unwrap_or(first);
        let states = (first..=last)
            .map(|k| {
                a.raw[k].map(|(position, velocity, heading, length, width)| {
                    let (acceleration, yaw_rate) = derivatives(&a.raw, &grid, k);
                    TrackedState { t: grid.time(k), position, velocity, acceleration, heading, yaw_rate, length, width, covariance: None }
                })
            })
            .collect();
        tracks.push(Track { id, class: class_of(&a.object_type), first_step: first, states });
    }
    let focal = *ids
        .get(&data.focal)
        .ok_or_else(|| LogError::invalid(path, "row 0", "focal_track_id", format!("track {} has no rows", data.focal)))?;
    let mut scored: Vec<ActorId> = acc.iter().filter(|(k, a)| a.category == 2 && **k != data.focal).map(|(k, _)| ids[k]).collect();
    scored.sort_unstable();
    let mut tracks_to_predict = vec![focal];
    tracks_to_predict.extend(scored);
    let meta = SceneMeta { source: "av2".into(), sdc_track: ids.get("AV").copied(), tracks_to_predict, current_step: current };
    Scene::new(data.scenario_id.clone(), Arc::new(map), tracks, grid, meta)
        .map_err(|e| scene_error(path, &format!("scenario {}", data.scenario_id), e))
}

// ---------------------------------------------------------------- map JSON

#[derive(Deserialize)]
struct JPoint {
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
struct JLane {
    id: i64,
    #[serde(default)]
    centerline: Vec<JPoint>,
    left_lane_boundary: Vec<JPoint>,
    right_lane_boundary: Vec<JPoint>,
    #[serde(default)]
    is_intersection: bool,
    #[serde(default)]
    left_neighbor_id: Option<i64>,
    #[serde(default)]
    right_neighbor_id: Option<i64>,
    #[serde(default)]
    predecessors: Vec<i64>,
    #[serde(default)]
    successors: Vec<i64>,
}

#[derive(Deserialize)]
struct JCrossing {
    edge1: Vec<JPoint>,
    edge2: Vec<JPoint>,
}

#[derive(Deserialize)]
struct JArea {
    area_boundary: Vec<JPoint>,
}

#[derive(Deserialize)]
struct JMap {
    lane_segments: BTreeMap<String, JLane>,
    #[serde(default)]
    pedestrian_crossings: BTreeMap<String, JCrossing>,
    #[serde(default)]
    drivable_areas: BTreeMap<String, JArea>,
}

fn jpts(path: &Path, rec: &str, field: &str, v: &[JPoint]) -> Result<Vec<DVec2>, LogError> {
    v.iter()
        .enumerate()
        .map(|(i, p)| {
            if p.x.is_finite() && p.y.is_finite() {
                Ok(DVec2::new(p.x, p.y))
            } else {
                Err(LogError::invalid(path, rec, format!("{field}[{i}]"), format!("not finite ({}, {})", p.x, p.y)))
            }
        })
        .collect()
}

/// Resamples a polyline to `n` ≥ 2 points evenly spaced by arc length.
fn resample(pts: &[DVec2], n: usize) -> Vec<DVec2> {
    let total: f64 = pts.windows(2).map(|w| w[0].distance(w[1])).sum();
    if pts.len() < 2 || total <= 0.0 {
        return vec![pts.first().copied().unwrap_or(DVec2::ZERO); n];
    }
    let mut out = Vec::with_capacity(n);
    let mut seg = 0;
    let mut acc = 0.0;
    for k in 0..n {
        let s = total * k as f64 / (n - 1) as f64;
        while seg + 2 < pts.len() && acc + pts[seg].distance(pts[seg + 1]) < s {
            acc += pts[seg].distance(pts[seg + 1]);
            seg += 1;
        }
        let l = pts[seg].distance(pts[seg + 1]);
        let u = if l > 0.0 { ((s - acc) / l).clamp(0.0, 1.0) } else { 0.0 };
        out.push(pts[seg].lerp(pts[seg + 1], u));
    }
    out
}

fn read_map(path: &Path, report: &mut ImportReport) -> Result<Map, LogError> {
    let text = std::fs::read(path).map_err(|e| LogError::io(path, e))?;
    let m: JMap = serde_json::from_slice(&text)
        .map_err(|e| LogError::invalid(path, format!("line {} column {}", e.line(), e.column()), "map archive", e.to_string()))?;
    let ids: HashSet<i64> = m.lane_segments.values().map(|l| l.id).collect();
    let mut lanes = Vec::with_capacity(m.lane_segments.len());
    for (key, l) in &m.lane_segments {
        let rec = format!("lane_segments[{key}]");
        if l.id < 0 {
            return Err(LogError::invalid(path, rec, "id", format!("{} is negative", l.id)));
        }
        let left = jpts(path, &rec, "left_lane_boundary", &l.left_lane_boundary)?;
        let right = jpts(path, &rec, "right_lane_boundary", &l.right_lane_boundary)?;
        let mut centerline = jpts(path, &rec, "centerline", &l.centerline)?;
        if centerline.len() < 2 {
            if left.len() < 2 || right.len() < 2 {
                report.dropped_lanes += 1;
                continue;
            }
            let n = left.len().max(right.len()).max(2);
            centerline = resample(&left, n).iter().zip(resample(&right, n)).map(|(a, b)| (*a + b) * 0.5).collect();
        }
        let mut refs = |v: &mut dyn Iterator<Item = i64>| -> Vec<LaneId> {
            let mut out = Vec::new();
            for t in v {
                if ids.contains(&t) && t != l.id {
                    if !out.contains(&(t as LaneId)) {
                        out.push(t as LaneId);
                    }
                } else {
                    report.dropped_lane_refs += 1;
                }
            }
            out
        };
        let predecessors = refs(&mut l.predecessors.iter().copied());
        let successors = refs(&mut l.successors.iter().copied());
        let left_neighbors = refs(&mut l.left_neighbor_id.into_iter());
        let right_neighbors = refs(&mut l.right_neighbor_id.into_iter());
        lanes.push(Lane {
            id: l.id as LaneId,
            centerline,
            left_boundary: left,
            right_boundary: right,
            successors,
            predecessors,
            left_neighbors,
            right_neighbors,
            speed_limit: None,
            is_intersection: l.is_intersection,
        });
    }
    let mut crosswalks = Vec::new();
    for (key, c) in &m.pedestrian_crossings {
        let rec = format!("pedestrian_crossings[{key}]");
        let e1 = jpts(path, &rec, "edge1", &c.edge1)?;
        let e2 = jpts(path, &rec, "edge2", &c.edge2)?;
        let mut pts = e1;
        pts.extend(e2.into_iter().rev());
        if pts.len() < 3 {
            report.dropped_crosswalks += 1;
        } else {
            crosswalks.push(Polygon::new(pts));
        }
    }
    let mut roads = Vec::new();
    for (key, a) in &m.drivable_areas {
        let rec = format!("drivable_areas[{key}]");
        let mut pts = jpts(path, &rec, "area_boundary", &a.area_boundary)?;
        if pts.len() > 3 && pts.first() == pts.last() {
            pts.pop();
        }
        if pts.len() >= 3 {
            roads.push(Polygon::new(pts));
        }
    }
    Map::new(roads, crosswalks, lanes, Vec::new()).map_err(|e| scene_error(path, "map", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_straight_line() {
        let r = resample(&[DVec2::ZERO, DVec2::new(1.0, 0.0), DVec2::new(4.0, 0.0)], 5);
        assert_eq!(r, vec![DVec2::ZERO, DVec2::new(1.0, 0.0), DVec2::new(2.0, 0.0), DVec2::new(3.0, 0.0), DVec2::new(4.0, 0.0)]);
    }

    #[test]
    fn box_table() {
        assert_eq!(default_box("bus"), (12.0, 2.6));
        assert_eq!(default_box("something-new"), (1.0, 1.0));
        assert_eq!(class_of("motorcyclist"), ActorClass::Cyclist);
    }
}

use std::collections::HashMap;

use glam::DVec2;
use rstar::{AABB, RTree, primitives::GeomWithData, primitives::Rectangle};
use serde::{Deserialize, Serialize};

use crate::error::{SceneError, finite};
use crate::geometry::{OrientedRect, Polygon, bounds_of, point_segment_distance};

/// A lane's identifier, unique within one [`Map`].
pub type LaneId = u64;

/// One lane: a directed centerline with its boundaries and topology.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Lane {
    /// Unique id within the map.
    pub id: LaneId,
    /// Centerline in driving direction, world metres (at least two points).
    pub centerline: Vec<DVec2>,
    /// Left boundary polyline (may be empty when the source has none).
    pub left_boundary: Vec<DVec2>,
    /// Right boundary polyline (may be empty when the source has none).
    pub right_boundary: Vec<DVec2>,
    /// Lanes this one flows into.
    pub successors: Vec<LaneId>,
    /// Lanes that flow into this one.
    pub predecessors: Vec<LaneId>,
    /// Neighbours on the left (same direction), for lane changes.
    pub left_neighbors: Vec<LaneId>,
    /// Neighbours on the right (same direction), for lane changes.
    pub right_neighbors: Vec<LaneId>,
    /// Speed limit, m/s, when known.
    pub speed_limit: Option<f64>,
    /// Whether the lane lies inside an intersection (a connector).
    pub is_intersection: bool,
}

/// What a free-standing map line is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LineKind {
    /// A painted lane marking (e.g. WOMD `RoadLine`).
    LaneMarking,
    /// The edge of the drivable surface (curb, e.g. WOMD `RoadEdge`).
    RoadEdge,
    /// A stop line.
    StopLine,
}

/// A map line that belongs to no single lane (road lines, road edges).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapLine {
    /// What the line marks.
    pub kind: LineKind,
    /// Polyline, world metres.
    pub points: Vec<DVec2>,
}

/// A reference to one element of a [`Map`], as returned by spatial queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum MapElement {
    /// Index into [`Map::roads`].
    Road(usize),
    /// Index into [`Map::crosswalks`].
    Crosswalk(usize),
    /// Index into [`Map::lanes`].
    Lane(usize),
    /// Index into [`Map::lines`].
    Line(usize),
}

type IndexEntry = GeomWithData<Rectangle<[f64; 2]>, MapElement>;

/// An HD map: road polygons (drivable surface), crosswalk polygons, lanes and map lines, all in metres
/// in one world frame, with an R-tree over the elements' bounds (`rstar`).
///
/// The map is immutable once built so that the index always matches the data.
#[derive(Debug, Clone)]
pub struct Map {
    roads: Vec<Polygon>,
    crosswalks: Vec<Polygon>,
    lanes: Vec<Lane>,
    lines: Vec<MapLine>,
    lane_index: HashMap<LaneId, usize>,
    index: RTree<IndexEntry>,
}

impl Map {
    /// Validates the parts and builds the spatial index.
    ///
    /// Rejects non-finite coordinates, lanes with fewer than two centerline points, duplicate lane ids
    /// and topology references to lanes that are not in the map. Polygons with fewer than three
    /// vertices are rejected too.
    pub fn new(roads: Vec<Polygon>, crosswalks: Vec<Polygon>, lanes: Vec<Lane>, lines: Vec<MapLine>) -> Result<Self, SceneError> {
        for (what, polys) in [("road", &roads), ("crosswalk", &crosswalks)] {
            for (i, p) in polys.iter().enumerate() {
                if p.points.len() < 3 {
                    return Err(SceneError::Invalid {
                        record: format!("{what} polygon {i}"),
                        field: "points",
                        reason: format!("{} vertices, need at least 3", p.points.len()),
                    });
                }
                check_points(|| format!("{what} polygon {i}"), &p.points)?;
            }
        }
        let mut lane_index = HashMap::with_capacity(lanes.len());
        for (i, lane) in lanes.iter().enumerate() {
            if lane_index.insert(lane.id, i).is_some() {
                return Err(SceneError::DuplicateId { what: "lane", id: lane.id });
            }
            if lane.centerline.len() < 2 {
                return Err(SceneError::Invalid {
                    record: format!("lane {}", lane.id),
                    field: "centerline",
                    reason: format!("{} points, need at least 2", lane.centerline.len()),
                });
            }
            check_points(|| format!("lane {} centerline", lane.id), &lane.centerline)?;
            check_points(|| format!("lane {} left_boundary", lane.id), &lane.left_boundary)?;
            check_points(|| format!("lane {} right_boundary", lane.id), &lane.right_boundary)?;
            if let Some(v) = lane.speed_limit
                && (!v.is_finite() || v < 0.0)
            {
                return Err(SceneError::Invalid {
                    record: format!("lane {}", lane.id),
                    field: "speed_limit",
                    reason: format!("{v} is not a non-negative finite speed"),
                });
            }
        }
        for lane in &lanes {
            for (field, ids) in [
                ("successors", &lane.successors),
                ("predecessors", &lane.predecessors),
                ("left_neighbors", &lane.left_neighbors),
                ("right_neighbors", &lane.right_neighbors),
            ] {
                if let Some(&target) = ids.iter().find(|id| !lane_index.contains_key(id)) {
                    return Err(SceneError::UnknownLane { lane: lane.id, field, target });
                }
            }
        }
        for (i, l) in lines.iter().enumerate() {
            check_points(|| format!("map line {i}"), &l.points)?;
        }

        let mut entries = Vec::new();
        let mut push = |pts: &[DVec2], e: MapElement| {
            if let Some((lo, hi)) = bounds_of(pts) {
                entries.push(GeomWithData::new(Rectangle::from_corners([lo.x, lo.y], [hi.x, hi.y]), e));
            }
        };
        for (i, p) in roads.iter().enumerate() {
            push(&p.points, MapElement::Road(i));
        }
        for (i, p) in crosswalks.iter().enumerate() {
            push(&p.points, MapElement::Crosswalk(i));
        }
        for (i, l) in lanes.iter().enumerate() {
            let mut all: Vec<DVec2> = l.centerline.clone();
            all.extend_from_slice(&l.left_boundary);
            all.extend_from_slice(&l.right_boundary);
            push(&all, MapElement::Lane(i));
        }
        for (i, l) in lines.iter().enumerate() {
            push(&l.points, MapElement::Line(i));
        }
        let index = RTree::bulk_load(entries);
        Ok(Self { roads, crosswalks, lanes, lines, lane_index, index })
    }

    /// An empty map (no elements).
    pub fn empty() -> Self {
        Self {
            roads: Vec::new(),
            crosswalks: Vec::new(),
            lanes: Vec::new(),
            lines: Vec::new(),
            lane_index: HashMap::new(),
            index: RTree::new(),
        }
    }

    /// Road polygons (the drivable surface).
    pub fn roads(&self) -> &[Polygon] {
        &self.roads
    }
    /// Crosswalk polygons.
    pub fn crosswalks(&self) -> &[Polygon] {
        &self.crosswalks
    }
    /// Lanes.
    pub fn lanes(&self) -> &[Lane] {
        &self.lanes
    }
    /// Free-standing map lines.
    pub fn lines(&self) -> &[MapLine] {
        &self.lines
    }
    /// The lane with this id.
    pub fn lane(&self, id: LaneId) -> Option<&Lane> {
        self.lane_index.get(&id).map(|&i| &self.lanes[i])
    }
    /// Index into [`Map::lanes`] of the lane with this id.
    pub fn lane_position(&self, id: LaneId) -> Option<usize> {
        self.lane_index.get(&id).copied()
    }

    /// Elements whose bounds intersect the axis-aligned box `lo`–`hi` (coarse: bounds only).
    pub fn query_aabb(&self, lo: DVec2, hi: DVec2) -> impl Iterator<Item = MapElement> + '_ {
        self.index.locate_in_envelope_intersecting(&AABB::from_corners([lo.x, lo.y], [hi.x, hi.y])).map(|e| e.data)
    }

    /// Elements whose bounds intersect the oriented rectangle's bounds, sorted by element for a
    /// deterministic order. This is a conservative (superset) query suited to culling before drawing.
    pub fn query_rect(&self, rect: &OrientedRect) -> Vec<MapElement> {
        let (lo, hi) = rect.bounds();
        let mut v: Vec<MapElement> = self.query_aabb(lo, hi).collect();
        v.sort_unstable();
        v
    }

    /// Lanes whose centerline passes within `r` metres of `p` (exact distance to the polyline),
    /// with that distance, sorted by distance then lane index.
    pub fn lanes_within(&self, p: DVec2, r: f64) -> Vec<(usize, f64)> {
        let d = DVec2::splat(r);
        let mut out: Vec<(usize, f64)> = self
            .query_aabb(p - d, p + d)
            .filter_map(|e| match e {
                MapElement::Lane(i) => {
                    let dist = polyline_distance(p, &self.lanes[i].centerline);
                    (dist <= r).then_some((i, dist))
                }
                _ => None,
            })
            .collect();
        out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        out
    }

    /// Elements with any geometry within `r` metres of `p` (exact for polylines; polygons count when
    /// `p` is inside or an edge is within `r`), sorted.
    pub fn query_radius(&self, p: DVec2, r: f64) -> Vec<MapElement> {
        let d = DVec2::splat(r);
        let mut v: Vec<MapElement> = self
            .query_aabb(p - d, p + d)
            .filter(|e| match *e {
                MapElement::Road(i) => polygon_near(&self.roads[i], p, r),
                MapElement::Crosswalk(i) => polygon_near(&self.crosswalks[i], p, r),
                MapElement::Lane(i) => {
                    let l = &self.lanes[i];
                    [&l.centerline, &l.left_boundary, &l.right_boundary].iter().any(|pl| !pl.is_empty() && polyline_distance(p, pl) <= r)
                }
                MapElement::Line(i) => polyline_distance(p, &self.lines[i].points) <= r,
            })
            .collect();
        v.sort_unstable();
        v
    }

    /// Axis-aligned bounds of the whole map, or `None` when empty.
    pub fn bounds(&self) -> Option<(DVec2, DVec2)> {
        let env = self.index.root().envelope();
        if self.index.size() == 0 {
            return None;
        }
        let (lo, hi) = (env.lower(), env.upper());
        Some((DVec2::new(lo[0], lo[1]), DVec2::new(hi[0], hi[1])))
    }
}

impl PartialEq for Map {
    fn eq(&self, other: &Self) -> bool {
        self.roads == other.roads && self.crosswalks == other.crosswalks && self.lanes == other.lanes && self.lines == other.lines
    }
}

/// Serialized as its parts; the index is rebuilt (and the data re-validated) on load.
impl Serialize for Map {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        MapParts { roads: self.roads.clone(), crosswalks: self.crosswalks.clone(), lanes: self.lanes.clone(), lines: self.lines.clone() }
            .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Map {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let p = MapParts::deserialize(d)?;
        Map::new(p.roads, p.crosswalks, p.lanes, p.lines).map_err(serde::de::Error::custom)
    }
}

#[derive(Serialize, Deserialize)]
struct MapParts {
    roads: Vec<Polygon>,
    crosswalks: Vec<Polygon>,
    lanes: Vec<Lane>,
    lines: Vec<MapLine>,
}

fn check_points(record: impl Fn() -> String, pts: &[DVec2]) -> Result<(), SceneError> {
    for p in pts {
        finite(&record, "x", p.x)?;
        finite(&record, "y", p.y)?;
    }
    Ok(())
}

/// Distance from `p` to a polyline (infinite for an empty one; point distance for one point).
pub(crate) fn polyline_distance(p: DVec2, pts: &[DVec2]) -> f64 {
    match pts.len() {
        0 => f64::INFINITY,
        1 => pts[0].distance(p),
        _ => pts.windows(2).map(|w| point_segment_distance(p, w[0], w[1])).fold(f64::INFINITY, f64::min),
    }
}

fn polygon_near(poly: &Polygon, p: DVec2, r: f64) -> bool {
    if poly.contains(p) {
        return true;
    }
    let n = poly.points.len();
    (0..n).any(|i| point_segment_distance(p, poly.points[i], poly.points[(i + 1) % n]) <= r)
}

/// The lanes of a synthetic grid city, for benchmarks and tests of the spatial index at city scale:
/// `n × n` square blocks of `block_m` metres, an eastbound lane along each block's south edge and a
/// northbound one along its west edge (`2 n²` lanes, ids `0..2 n²`), each a 3-point centerline bent
/// by up to 1.6 m at its middle with boundaries ±1.75 m.
pub fn grid_city_lanes(n: usize, block_m: f64) -> Vec<Lane> {
    let b = block_m;
    let mut lanes = Vec::with_capacity(2 * n * n);
    for i in 0..n {
        for j in 0..n {
            let o = DVec2::new(i as f64 * b, j as f64 * b);
            let bend = ((i * 7 + j * 3) % 5) as f64 * 0.4;
            for (k, (dir, side)) in [(DVec2::X, DVec2::Y), (DVec2::Y, -DVec2::X)].into_iter().enumerate() {
                let c = vec![o, o + dir * (b / 2.0) + side * bend, o + dir * b];
                let off = |s: f64| c.iter().map(|p| *p + side * s).collect::<Vec<_>>();
                lanes.push(Lane {
                    id: (2 * (i * n + j) + k) as u64,
                    left_boundary: off(1.75),
                    right_boundary: off(-1.75),
                    centerline: c,
                    ..Default::default()
                });
            }
        }
    }
    lanes
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn lane(id: u64, a: DVec2, b: DVec2) -> Lane {
        Lane { id, centerline: vec![a, b], ..Default::default() }
    }

    #[test]
    fn rejects_unknown_lane_and_duplicates() {
        let mut l = lane(1, DVec2::ZERO, DVec2::X);
        l.successors.push(7);
        let err = Map::new(vec![], vec![], vec![l], vec![]).unwrap_err();
        assert_eq!(err.to_string(), "lane 1: field `successors` refers to unknown lane 7");
        let err = Map::new(vec![], vec![], vec![lane(1, DVec2::ZERO, DVec2::X), lane(1, DVec2::ZERO, DVec2::Y)], vec![]).unwrap_err();
        assert!(matches!(err, SceneError::DuplicateId { id: 1, .. }));
    }

    #[test]
    fn rejects_nan_vertex() {
        let err = Map::new(vec![], vec![], vec![lane(3, DVec2::ZERO, DVec2::new(f64::NAN, 0.0))], vec![]).unwrap_err();
        assert!(err.to_string().contains("lane 3 centerline"), "{err}");
        assert!(err.to_string().contains("`x`"), "{err}");
    }

    #[test]
    fn radius_and_rect_queries() {
        let lanes = vec![lane(1, DVec2::new(0.0, 0.0), DVec2::new(100.0, 0.0)), lane(2, DVec2::new(0.0, 50.0), DVec2::new(100.0, 50.0))];
        let map = Map::new(vec![], vec![], lanes, vec![]).unwrap();
        let near = map.lanes_within(DVec2::new(50.0, 3.0), 5.0);
        assert_eq!(near.len(), 1);
        assert_eq!(near[0].0, 0);
        assert!((near[0].1 - 3.0).abs() < 1e-12);
        // Bounds reach y = 45 + 10 sin 0.3 + 4 cos 0.3 ≈ 51.8 (past lane 2 at y = 50), down to ≈ 38.2.
        let rect = OrientedRect { center: DVec2::new(50.0, 45.0), heading: 0.3, half_length: 10.0, half_width: 4.0 };
        assert_eq!(map.query_rect(&rect), vec![MapElement::Lane(1)]);
        assert!(map.query_radius(DVec2::new(50.0, 25.0), 5.0).is_empty());
    }

    #[test]
    fn serde_round_trip_rebuilds_index() {
        let map = Map::new(vec![], vec![], vec![lane(1, DVec2::ZERO, DVec2::new(10.0, 0.0))], vec![]).unwrap();
        let json = serde_json::to_string(&map).unwrap();
        let back: Map = serde_json::from_str(&json).unwrap();
        assert_eq!(map, back);
        assert_eq!(back.lanes_within(DVec2::new(5.0, 1.0), 2.0).len(), 1);
    }
}

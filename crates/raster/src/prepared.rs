use actorcast_scene::{DVec2, Map};
use rstar::{AABB, RTree, primitives::GeomWithData, primitives::Rectangle};

use crate::config::RasterConfig;

/// A map vector layer, in drawing order (§3.1.1: "from layers that represent larger areas such as road
/// polygons towards layers that represent finer structures such as lanes").
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum MapLayer {
    /// Road polygons.
    Road,
    /// Crosswalk polygons.
    Crosswalk,
    /// Lane boundaries and free-standing map lines.
    LaneBoundary,
    /// Lane centerlines (direction hue).
    Centerline,
}

/// A thick line segment as a convex quad in world metres, with the segment's world direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Quad {
    /// Corners in order around the quad.
    pub corners: [DVec2; 4],
    /// World direction of the segment, radians (used by the centerline layer).
    pub angle: f64,
}

/// A drawable unit of the map: one polygon, or a run of up to [`CHUNK`] consecutive segment quads of one
/// polyline. Items are stored in drawing order (layer, then element order), so drawing the visible items
/// sorted by index reproduces the layer order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Item {
    /// Polygon vertices `poly_points[start..end]`.
    Polygon { layer: MapLayer, start: u32, end: u32 },
    /// Quads `quads[start..end]`.
    Quads { layer: MapLayer, start: u32, end: u32 },
}

/// Segments per culling unit.
const CHUNK: usize = 16;

type Entry = GeomWithData<Rectangle<[f64; 2]>, u32>;

/// Map geometry prepared once per map and config (validated polygons, lane and line segments as thick
/// quads with precomputed directions, an R-tree over small drawing units), reused across rasters and
/// time steps. Degenerate elements (polygons with fewer than 3 distinct vertices or no area,
/// self-intersecting polygons, polylines with fewer than 2 points, zero-length segments) and non-finite
/// ones are skipped and counted ([`PreparedMap::skipped`]).
#[derive(Debug, Clone)]
pub struct PreparedMap {
    pub(crate) poly_points: Vec<DVec2>,
    pub(crate) quads: Vec<Quad>,
    pub(crate) items: Vec<Item>,
    tree: RTree<Entry>,
    skipped: usize,
    /// (boundary, centerline) widths in px the quads were built with.
    pub(crate) widths_px: (f64, f64),
    /// A world point near the map's centre (for f32 GPU coordinates).
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    pub(crate) origin: DVec2,
}

impl PreparedMap {
    /// Prepares `map` for rasters of `cfg` (line widths are baked into the quads).
    pub fn new(map: &Map, cfg: &RasterConfig) -> Self {
        let mut b = Builder::default();
        let boundary_w = cfg.line_px(cfg.lane_boundary_width) * cfg.resolution;
        let centerline_w = cfg.line_px(cfg.centerline_width) * cfg.resolution;
        for p in map.roads() {
            b.polygon(MapLayer::Road, &p.points);
        }
        for p in map.crosswalks() {
            b.polygon(MapLayer::Crosswalk, &p.points);
        }
        for lane in map.lanes() {
            for side in [&lane.left_boundary, &lane.right_boundary] {
                if !side.is_empty() {
                    b.polyline(MapLayer::LaneBoundary, side, boundary_w);
                }
            }
        }
        for line in map.lines() {
            b.polyline(MapLayer::LaneBoundary, &line.points, boundary_w);
        }
        for lane in map.lanes() {
            b.polyline(MapLayer::Centerline, &lane.centerline, centerline_w);
        }
        let origin = map.bounds().map(|(lo, hi)| (lo + hi) * 0.5).unwrap_or(DVec2::ZERO);
        let origin = if origin.is_finite() { origin } else { DVec2::ZERO };
        let tree = RTree::bulk_load(b.entries);
        Self {
            poly_points: b.poly_points,
            quads: b.quads,
            items: b.items,
            tree,
            skipped: b.skipped,
            widths_px: (cfg.line_px(cfg.lane_boundary_width), cfg.line_px(cfg.centerline_width)),
            origin,
        }
    }

    /// Number of degenerate or non-finite map elements (polygons, polylines, segments) skipped.
    pub fn skipped(&self) -> usize {
        self.skipped
    }

    /// Number of drawable polygons.
    pub fn polygon_count(&self) -> usize {
        self.items.iter().filter(|i| matches!(i, Item::Polygon { .. })).count()
    }

    /// Number of drawable line segments (boundaries, map lines and centerlines).
    pub fn segment_count(&self) -> usize {
        self.quads.len()
    }

    /// Indices of the items whose bounds intersect the world box `lo`–`hi`, appended to `out` in drawing order.
    pub(crate) fn query(&self, lo: DVec2, hi: DVec2, out: &mut Vec<u32>) {
        out.clear();
        let env = AABB::from_corners([lo.x, lo.y], [hi.x, hi.y]);
        out.extend(self.tree.locate_in_envelope_intersecting(&env).map(|e| e.data));
        out.sort_unstable();
    }
}

#[derive(Default)]
struct Builder {
    poly_points: Vec<DVec2>,
    quads: Vec<Quad>,
    items: Vec<Item>,
    entries: Vec<Entry>,
    skipped: usize,
}

impl Builder {
    fn push_item(&mut self, item: Item, lo: DVec2, hi: DVec2) {
        let Ok(id) = u32::try_from(self.items.len()) else {
            self.skipped += 1;
            return;
        };
        self.items.push(item);
        self.entries.push(GeomWithData::new(Rectangle::from_corners([lo.x, lo.y], [hi.x, hi.y]), id));
    }

    fn polygon(&mut self, layer: MapLayer, pts: &[DVec2]) {
        let Some(clean) = clean_polygon(pts) else {
            self.skipped += 1;
            return;
        };
        let (lo, hi) = bounds(&clean);
        let start = self.poly_points.len();
        self.poly_points.extend_from_slice(&clean);
        let (Ok(s), Ok(e)) = (u32::try_from(start), u32::try_from(self.poly_points.len())) else {
            self.poly_points.truncate(start);
            self.skipped += 1;
            return;
        };
        self.push_item(Item::Polygon { layer, start: s, end: e }, lo, hi);
    }

    fn polyline(&mut self, layer: MapLayer, pts: &[DVec2], width: f64) {
        if pts.len() < 2 || pts.iter().any(|p| !p.is_finite()) {
            self.skipped += 1;
            return;
        }
        let hw = 0.5 * width;
        let mut run_start = self.quads.len();
        for w in pts.windows(2) {
            let d = w[1] - w[0];
            let len = d.length();
            if !(len > 1e-9 && len.is_finite()) {
                self.skipped += 1;
                continue;
            }
            let f = d / len;
            let n = f.perp() * hw;
            // Square caps (extended by half the width) close the joins of a polyline.
            let (a, b) = (w[0] - f * hw, w[1] + f * hw);
            self.quads.push(Quad { corners: [a + n, a - n, b - n, b + n], angle: d.y.atan2(d.x) });
            if self.quads.len() - run_start == CHUNK {
                self.flush_quads(layer, run_start);
                run_start = self.quads.len();
            }
        }
        if self.quads.len() > run_start {
            self.flush_quads(layer, run_start);
        }
    }

    fn flush_quads(&mut self, layer: MapLayer, start: usize) {
        let (lo, hi) = self.quads[start..]
            .iter()
            .flat_map(|q| q.corners)
            .fold((DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY)), |(lo, hi), p| (lo.min(p), hi.max(p)));
        let (Ok(s), Ok(e)) = (u32::try_from(start), u32::try_from(self.quads.len())) else {
            self.skipped += self.quads.len() - start;
            self.quads.truncate(start);
            return;
        };
        self.push_item(Item::Quads { layer, start: s, end: e }, lo, hi);
    }
}

fn bounds(pts: &[DVec2]) -> (DVec2, DVec2) {
    pts.iter().fold((DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY)), |(lo, hi), p| (lo.min(*p), hi.max(*p)))
}

/// Drops repeated consecutive vertices (and a closing repeat of the first); `None` when the polygon is
/// non-finite, has fewer than 3 distinct vertices, no area, or intersects itself.
pub(crate) fn clean_polygon(pts: &[DVec2]) -> Option<Vec<DVec2>> {
    if pts.iter().any(|p| !p.is_finite()) {
        return None;
    }
    let mut v: Vec<DVec2> = Vec::with_capacity(pts.len());
    for &p in pts {
        if v.last().is_none_or(|q| q.distance_squared(p) > 1e-18) {
            v.push(p);
        }
    }
    while v.len() > 1 && v[0].distance_squared(v[v.len() - 1]) <= 1e-18 {
        v.pop();
    }
    if v.len() < 3 {
        return None;
    }
    let n = v.len();
    let area2: f64 = (0..n).map(|i| v[i].perp_dot(v[(i + 1) % n])).sum();
    if area2.is_nan() || area2.abs() <= 1e-12 {
        return None;
    }
    if self_intersects(&v) {
        return None;
    }
    Some(v)
}

/// Whether two non-adjacent edges of the ring touch or cross (O(n²) with a bounds pre-check; run once per map).
pub(crate) fn self_intersects(v: &[DVec2]) -> bool {
    let n = v.len();
    let edge = |i: usize| (v[i], v[(i + 1) % n]);
    for i in 0..n {
        let (a, b) = edge(i);
        let (alo, ahi) = (a.min(b), a.max(b));
        for j in i + 1..n {
            // Adjacent edges share a vertex: skip (i, i+1) and (0, n-1).
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let (c, d) = edge(j);
            let (clo, chi) = (c.min(d), c.max(d));
            if clo.x > ahi.x || chi.x < alo.x || clo.y > ahi.y || chi.y < alo.y {
                continue;
            }
            if segments_intersect(a, b, c, d) {
                return true;
            }
        }
    }
    false
}

fn orient(a: DVec2, b: DVec2, c: DVec2) -> f64 {
    (b - a).perp_dot(c - a)
}

fn on_segment(a: DVec2, b: DVec2, p: DVec2) -> bool {
    p.x >= a.x.min(b.x) && p.x <= a.x.max(b.x) && p.y >= a.y.min(b.y) && p.y <= a.y.max(b.y)
}

fn segments_intersect(a: DVec2, b: DVec2, c: DVec2, d: DVec2) -> bool {
    let (d1, d2, d3, d4) = (orient(c, d, a), orient(c, d, b), orient(a, b, c), orient(a, b, d));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)) {
        return true;
    }
    (d1 == 0.0 && on_segment(c, d, a))
        || (d2 == 0.0 && on_segment(c, d, b))
        || (d3 == 0.0 && on_segment(a, b, c))
        || (d4 == 0.0 && on_segment(a, b, d))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn v(pts: &[(f64, f64)]) -> Vec<DVec2> {
        pts.iter().map(|&(x, y)| DVec2::new(x, y)).collect()
    }

    #[test]
    fn polygon_cleaning() {
        assert!(clean_polygon(&v(&[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])).is_some());
        // Closing repeat and duplicate vertices removed.
        let c = clean_polygon(&v(&[(0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 0.0)])).unwrap();
        assert_eq!(c.len(), 3);
        // Bow tie.
        assert!(clean_polygon(&v(&[(0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)])).is_none());
        // Collinear.
        assert!(clean_polygon(&v(&[(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)])).is_none());
        assert!(clean_polygon(&v(&[(0.0, 0.0), (f64::NAN, 0.0), (2.0, 1.0)])).is_none());
        // Non-convex but simple (an L) is kept.
        assert!(clean_polygon(&v(&[(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)])).is_some());
    }
}

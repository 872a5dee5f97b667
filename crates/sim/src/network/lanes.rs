//! Stage 3: street lanes (cut into sections at driveway joins), street polygons, road edges,
//! crosswalks, stop lines, curb parking spots.

use actorcast_scene::{LineKind, MapLine, Polygon};
use glam::DVec2;

use super::{
    CROSSWALK, DirRoad, EndControl, FAR_T, NEAR_T, NetworkBuilder, PARK_PITCH, PARK_W, ParkSpot, Role, STOP_SETBACK, SimLane, offset,
};
use crate::geom::Path;

/// A street must keep at least this length between its trimmed ends, m (else the map is redrawn).
const MIN_STREET_LENGTH: f64 = 20.0;
/// Section cuts and lane sample stations closer than this are merged, m.
const STATION_MERGE: f64 = 0.4;
/// Street polygons and road edges are sampled about every this many metres.
const SURFACE_STEP: f64 = 5.0;
/// The crosswalk starts this far from the trimmed street end, m (and is 0.8 m narrower than
/// [`CROSSWALK`]).
const CROSSWALK_INSET: f64 = 0.7;
/// The first parking spot is this far from the trimmed street's start, m.
const PARK_START: f64 = 16.0;
/// The last parking spot ends at least this far before the trimmed street's end, m.
const PARK_END: f64 = 14.0;
/// Longest vehicle a parking spot fits, m.
const PARK_MAX_LEN: f64 = 6.2;
/// No parking spot within this distance of a driveway on the same side, m.
const PARK_DRIVEWAY_CLEARANCE: f64 = 12.0;

impl NetworkBuilder<'_> {
    /// Stage 3. Produces, per edge, two directions (`dirs`, `edge_dirs`) with their lanes (`lanes`:
    /// sections split at the stop-line setback and at driveway joins, successor/predecessor and
    /// left/right links, end control), and the street's `roads` polygon, `lines` (road edges, stop
    /// lines), `crosswalks`, `node_corners` and `parking`. Fails for a street shorter than
    /// [`MIN_STREET_LENGTH`] between its trims.
    pub(super) fn lanes(&mut self) -> Result<(), String> {
        self.edge_dirs = vec![[0usize; 2]; self.edges.len()];
        self.node_corners = vec![Vec::new(); self.nodes.len()];
        for k in 0..self.edges.len() {
            let r = &self.refs[k];
            let (s0, s1) = (self.trims[k][0], r.len - self.trims[k][1]);
            if s1 - s0 < MIN_STREET_LENGTH {
                return Err(format!("street {k} is too short ({:.1} m between intersections)", s1 - s0));
            }
            self.street_lanes(k, s0, s1);
            self.street_surface(k, s0, s1);
            self.curb_parking(k, s0, s1);
        }
        Ok(())
    }

    /// Section cuts per direction (0: a→b, 1: b→a) in reference stations, sorted along each
    /// direction, and the sample stations of the street (cuts included).
    fn cuts_and_stations(&self, k: usize, s0: f64, s1: f64) -> ([Vec<f64>; 2], Vec<f64>) {
        let e = &self.edges[k];
        // Stop lines are set back from the intersection so turning vehicles clear waiting ones.
        let sb = |v: usize| if self.is_stub(v) { 0.0 } else { STOP_SETBACK };
        let mut cuts: [Vec<f64>; 2] = [vec![s0, s1 - sb(e.b)], vec![s0 + sb(e.a), s1]];
        for &(s, side) in &self.driveway_plan[k] {
            // side 0: driveway right of a→b; near dir 0 joins at s + NEAR_T, far dir 1 at s − FAR_T.
            if side == 0 {
                cuts[0].push(s + NEAR_T);
                cuts[1].push(s - FAR_T);
            } else {
                cuts[1].push(s - NEAR_T);
                cuts[0].push(s + FAR_T);
            }
        }
        let step = if e.ctrl.is_some() { 1.0 } else { 2.0 };
        let mut stations: Vec<f64> = Vec::new();
        let n_st = ((s1 - s0) / step).ceil() as usize;
        for i in 0..=n_st {
            stations.push(s0 + (s1 - s0) * i as f64 / n_st as f64);
        }
        for c in cuts.iter().flatten() {
            stations.push(*c);
        }
        stations.sort_by(|a, b| a.total_cmp(b));
        stations.dedup_by(|a, b| (*a - *b).abs() < STATION_MERGE);
        for (d, cut) in cuts.iter_mut().enumerate() {
            cut.sort_by(|a, b| if d == 0 { a.total_cmp(b) } else { b.total_cmp(a) });
        }
        (cuts, stations)
    }

    /// The lanes of both directions of edge `k` and their `dirs` entries.
    fn street_lanes(&mut self, k: usize, s0: f64, s1: f64) {
        let (cuts, stations) = self.cuts_and_stations(k, s0, s1);
        let snap = |c: f64| stations.iter().enumerate().min_by(|a, b| (a.1 - c).abs().total_cmp(&(b.1 - c).abs())).map_or(0, |x| x.0);
        for (d, cut) in cuts.iter().enumerate() {
            let mut cut_idx: Vec<usize> = cut.iter().map(|c| snap(*c)).collect();
            cut_idx.dedup();
            self.direction(k, d, &stations, &cut_idx);
        }
    }

    /// Direction `d` (0: a→b, 1: b→a) of edge `k`: one section between consecutive cut indices
    /// (into `stations`), `n` lanes per section offset from the reference, linked along and across.
    fn direction(&mut self, k: usize, d: usize, stations: &[f64], cut_idx: &[usize]) {
        let e = &self.edges[k];
        let r = &self.refs[k];
        let w = self.cfg.lane_width;
        let di = self.dirs.len();
        self.edge_dirs[k][d] = di;
        let lanes = &mut self.lanes;
        let mut sections = Vec::new();
        for sec in 0..cut_idx.len() - 1 {
            let (i0, i1) = (cut_idx[sec], cut_idx[sec + 1]);
            let idxs: Vec<usize> = if d == 0 { (i0..=i1).collect() } else { (i1..=i0).rev().collect() };
            let mut sec_lanes = Vec::new();
            for li in 0..e.n {
                // Offset along the reference's left normal.
                let sign = if d == 0 { -1.0 } else { 1.0 };
                let at = |o: f64| idxs.iter().map(|&i| offset(r, stations[i], sign * o)).collect::<Vec<_>>();
                let center = at((li as f64 + 0.5) * w);
                let lb = at(li as f64 * w);
                let rb = at((li as f64 + 1.0) * w);
                let id = lanes.len();
                let path = Path::new(center);
                self.lane_len_total += path.len;
                lanes.push(SimLane {
                    path,
                    role: Role::Road { dir: di, section: sec, idx: li },
                    succ: vec![],
                    pred: vec![],
                    left: None,
                    right: None,
                    limit: e.limit,
                    end: EndControl::Free,
                    conflicts: vec![],
                    conflicts_wide: vec![],
                    left_boundary: lb,
                    right_boundary: rb,
                });
                sec_lanes.push(id);
            }
            for li in 0..e.n {
                if li > 0 {
                    lanes[sec_lanes[li]].left = Some(sec_lanes[li - 1]);
                }
                if li + 1 < e.n {
                    lanes[sec_lanes[li]].right = Some(sec_lanes[li + 1]);
                }
            }
            sections.push(sec_lanes);
        }
        for pair in sections.windows(2) {
            for (&p, &q) in pair[0].iter().zip(&pair[1]) {
                lanes[p].succ.push(q);
                lanes[q].pred.push(p);
            }
        }
        let end_v = if d == 0 { e.b } else { e.a };
        let exit = end_v >= self.n_grid;
        let end_node = (!exit).then_some(end_v);
        for &l in sections.last().into_iter().flatten() {
            lanes[l].end = if exit { EndControl::Exit } else { EndControl::Node(end_v) };
        }
        self.dirs.push(DirRoad { n: e.n, sections, end_node, exit, exits: vec![], phase: 0, major: false });
    }

    /// Street polygon of edge `k` (with its parking strips), road edges, and at each end at a
    /// real intersection its corners, crosswalk and stop line.
    fn street_surface(&mut self, k: usize, s0: f64, s1: f64) {
        let e = &self.edges[k];
        let r = &self.refs[k];
        let w = self.cfg.lane_width;
        // Road polygon (with parking strips).
        let (hr, hl) = (e.half_width(0, w), e.half_width(1, w));
        let poly_st: Vec<f64> = {
            let n = (((s1 - s0) / SURFACE_STEP).ceil() as usize).max(1);
            (0..=n).map(|i| s0 + (s1 - s0) * i as f64 / n as f64).collect()
        };
        let mut ring: Vec<DVec2> = poly_st.iter().map(|&s| offset(r, s, -hr)).collect();
        ring.extend(poly_st.iter().rev().map(|&s| offset(r, s, hl)));
        self.roads.push(Polygon::new(ring));
        // Centre line (double yellow) and road edges as map lines.
        self.lines.push(MapLine { kind: LineKind::RoadEdge, points: poly_st.iter().map(|&s| offset(r, s, -hr)).collect() });
        self.lines.push(MapLine { kind: LineKind::RoadEdge, points: poly_st.iter().map(|&s| offset(r, s, hl)).collect() });
        // Corners, crosswalks, stop lines at real intersections.
        for (end, v, s) in [(0usize, e.a, s0), (1usize, e.b, s1)] {
            if v >= self.n_grid {
                continue;
            }
            if end == 0 {
                self.node_corners[v].push((r.tangent_at(s), offset(r, s, -hr), offset(r, s, hl)));
            } else {
                self.node_corners[v].push((-r.tangent_at(s), offset(r, s, hl), offset(r, s, -hr)));
            }
            let toward = if end == 0 { -1.0 } else { 1.0 };
            let (c0, c1) = (s + toward * CROSSWALK_INSET, s + toward * (CROSSWALK_INSET + CROSSWALK - 0.8));
            self.crosswalks.push(Polygon::new(vec![offset(r, c0, -hr), offset(r, c1, -hr), offset(r, c1, hl), offset(r, c0, hl)]));
            // Stop line across the incoming direction (a→b ends at b: right half; b→a ends at a: left half).
            let pts = if end == 1 {
                vec![offset(r, s - STOP_SETBACK, 0.0), offset(r, s - STOP_SETBACK, -(e.n as f64) * w)]
            } else {
                vec![offset(r, s + STOP_SETBACK, 0.0), offset(r, s + STOP_SETBACK, e.n as f64 * w)]
            };
            self.lines.push(MapLine { kind: LineKind::StopLine, points: pts });
        }
    }

    /// Parking spots every [`PARK_PITCH`] along edge `k`'s parking strips, clear of driveways.
    fn curb_parking(&mut self, k: usize, s0: f64, s1: f64) {
        let e = &self.edges[k];
        let r = &self.refs[k];
        let w = self.cfg.lane_width;
        for side in 0..2 {
            if !e.park[side] {
                continue;
            }
            let o = if side == 0 { -(e.n as f64 * w + 0.5 * PARK_W) } else { e.n as f64 * w + 0.5 * PARK_W };
            let mut s = s0 + PARK_START;
            while s + PARK_END < s1 {
                let near_dw = self.driveway_plan[k].iter().any(|&(t, sd)| sd == side && (t - s).abs() < PARK_DRIVEWAY_CLEARANCE);
                if !near_dw {
                    let h = r.tangent_at(s);
                    let heading = if side == 0 { h.y.atan2(h.x) } else { (-h.y).atan2(-h.x) };
                    self.parking.push(ParkSpot { pos: offset(r, s, o), heading, max_len: PARK_MAX_LEN });
                }
                s += PARK_PITCH;
            }
        }
    }
}

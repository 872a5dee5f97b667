//! Stage 4: driveways — a short off-street lane at each planned station and its links into the
//! street (a right turn into the near curb lane, a left turn across the near lanes into the far
//! direction).

use actorcast_scene::Polygon;
use glam::DVec2;

use super::{Driveway, EndControl, FAR_T, NEAR_T, NetworkBuilder, Role, SimLane, boundaries, offset};
use crate::geom::{Path, cubic};

/// Length of a driveway lane (sampled every 1 m), m.
const DRIVEWAY_LENGTH: usize = 14;
/// Driveway surface: it overlaps the street by this much, m.
const SURFACE_OVERLAP: f64 = 0.5;
/// Half width of the driveway surface at the curb (flared), m.
const SURFACE_HALF_WIDTH_CURB: f64 = 3.5;
/// Half width of the driveway surface at its outer end, m.
const SURFACE_HALF_WIDTH_OUTER: f64 = 2.2;
/// Half width of the driveway lane (its boundaries), m.
const LANE_HALF_WIDTH: f64 = 1.8;
/// Speed limit on the driveway lane, m/s.
const DRIVEWAY_LIMIT: f64 = 4.0;
/// Speed limit on a driveway link, m/s.
const LINK_LIMIT: f64 = 6.0;

impl NetworkBuilder<'_> {
    /// Stage 4. Produces `driveways` (one per planned station) with their lanes (`Role::Driveway`,
    /// ending in `EndControl::Driveway`) and link lanes (`Role::DrivewayLink`) pushed to `lanes`,
    /// linked as successors/predecessors, and each driveway's surface polygon in `roads`.
    pub(super) fn driveways(&mut self) {
        for k in 0..self.edges.len() {
            for i in 0..self.driveway_plan[k].len() {
                let (s, side) = self.driveway_plan[k][i];
                self.driveway(k, s, side);
            }
        }
    }

    /// The driveway at station `s` on `side` of edge `k`: surface, lane and links.
    fn driveway(&mut self, k: usize, s: f64, side: usize) {
        let e = &self.edges[k];
        let r = &self.refs[k];
        let near = if side == 0 { self.edge_dirs[k][0] } else { self.edge_dirs[k][1] };
        let sign = if side == 0 { -1.0 } else { 1.0 };
        let curb = sign * e.half_width(side, self.cfg.lane_width);
        let outer = curb + sign * DRIVEWAY_LENGTH as f64;
        let dw_pts: Vec<DVec2> =
            (0..=DRIVEWAY_LENGTH).map(|i| offset(r, s, outer + (curb - outer) * i as f64 / DRIVEWAY_LENGTH as f64)).collect();
        let dw_dir = (dw_pts[DRIVEWAY_LENGTH] - dw_pts[DRIVEWAY_LENGTH - 1]).normalize();
        // Driveway surface (4 m wide), overlapping the street by 0.5 m.
        let t = r.tangent_at(s);
        let p_in = offset(r, s, curb - sign * SURFACE_OVERLAP);
        let p_out = offset(r, s, outer);
        self.roads.push(Polygon::new(vec![
            p_out - t * SURFACE_HALF_WIDTH_OUTER,
            p_in - t * SURFACE_HALF_WIDTH_CURB,
            p_in + t * SURFACE_HALF_WIDTH_CURB,
            p_out + t * SURFACE_HALF_WIDTH_OUTER,
        ]));
        let dw_lane = self.lanes.len();
        let d_pts = dw_pts.clone();
        self.lanes.push(SimLane {
            path: Path::new(d_pts.clone()),
            role: Role::Driveway { dw: self.driveways.len() },
            succ: vec![],
            pred: vec![],
            left: None,
            right: None,
            limit: DRIVEWAY_LIMIT,
            end: EndControl::Driveway(self.driveways.len()),
            conflicts: vec![],
            conflicts_wide: vec![],
            left_boundary: d_pts.iter().map(|p| *p + dw_dir.perp() * LANE_HALF_WIDTH).collect(),
            right_boundary: d_pts.iter().map(|p| *p - dw_dir.perp() * LANE_HALF_WIDTH).collect(),
        });
        let p0 = *dw_pts.last().unwrap_or(&p_in);
        let far = if side == 0 { self.edge_dirs[k][1] } else { self.edge_dirs[k][0] };
        let n_near = self.dirs[near].n;
        let mut links = Vec::new();
        for (dir, target_idx, cross_lanes) in [(near, n_near - 1, vec![]), (far, 0usize, (0..n_near).collect::<Vec<_>>())] {
            if let Some(link) = self.driveway_link(k, s, side, dw_lane, dw_dir, p0, (dir, target_idx, &cross_lanes)) {
                links.push(link);
            }
        }
        self.driveways.push(Driveway { lane: dw_lane, links });
    }

    /// The link from driveway lane `dw_lane` (curb end `p0`, direction `dw_dir`) into lane index
    /// `target_idx` of direction `dir` of edge `k`, with the near-direction lanes `cross_lanes` it
    /// crosses: (link lane, [(crossed or joined lane, station of the crossing)]). `None` when no
    /// section of `dir` starts at the join station.
    fn driveway_link(
        &mut self,
        k: usize,
        s: f64,
        side: usize,
        dw_lane: usize,
        dw_dir: DVec2,
        p0: DVec2,
        (dir, target_idx, cross_lanes): (usize, usize, &[usize]),
    ) -> Option<(usize, Vec<(usize, f64)>)> {
        let r = &self.refs[k];
        let w = self.cfg.lane_width;
        let near = if side == 0 { self.edge_dirs[k][0] } else { self.edge_dirs[k][1] };
        let sign = if side == 0 { -1.0 } else { 1.0 };
        // Target section: the first section whose start is at the join station.
        let join = if dir == near {
            if side == 0 { s + NEAR_T } else { s - NEAR_T }
        } else if side == 0 {
            s - FAR_T
        } else {
            s + FAR_T
        };
        let target_point = offset(r, join, if dir == self.edge_dirs[k][0] { -1.0 } else { 1.0 } * (target_idx as f64 + 0.5) * w);
        let lanes = &mut self.lanes;
        let dirs = &self.dirs;
        let target = dirs[dir].sections.iter().map(|sec| sec[target_idx]).find(|&l| lanes[l].path.pts[0].distance(target_point) < 1.0)?;
        let th = lanes[target].path.tangent_at(0.0);
        // Keep the swing out of the curb short: the first control point may not reach past
        // the target lane's centre (else a right turn on a narrow street crosses the centre line).
        let p1 = lanes[target].path.pts[0];
        let lateral = (p1 - p0).dot(dw_dir).abs();
        let d = p0.distance(p1);
        let pts = cubic(p0, p0 + dw_dir * (0.39 * d).min(0.6 * lateral), p1 - th * (0.45 * d), p1, 1.0);
        let link = lanes.len();
        let path = Path::new(pts);
        let crossings: Vec<(usize, f64)> = cross_lanes
            .iter()
            .filter_map(|&li| {
                // The near-direction lane section at the driveway station.
                let probe = offset(r, s, sign * (li as f64 + 0.5) * w);
                dirs[near].sections.iter().map(|sec| sec[li]).find_map(|l| {
                    let (ps, lat) = lanes[l].path.project(probe);
                    (lat.abs() < 0.5 && ps >= 0.0 && ps <= lanes[l].path.len).then_some((l, ps))
                })
            })
            .chain(std::iter::once((target, 0.0)))
            .collect();
        let (lb, rb) = boundaries(&path, w);
        lanes.push(SimLane {
            path,
            role: Role::DrivewayLink { dw: self.driveways.len() },
            succ: vec![target],
            pred: vec![dw_lane],
            left: None,
            right: None,
            limit: LINK_LIMIT,
            end: EndControl::Free,
            conflicts: vec![],
            conflicts_wide: vec![],
            left_boundary: lb,
            right_boundary: rb,
        });
        lanes[target].pred.push(link);
        lanes[dw_lane].succ.push(link);
        Some((link, crossings))
    }
}

//! Stage 5: intersections — signals, the allowed movements and their connector lanes, stop
//! control at unsignalised nodes, and the intersection surface.

use actorcast_scene::{Polygon, normalize_angle};
use glam::DVec2;
use rand::Rng;

use super::{EndControl, Movement, NetworkBuilder, Role, Signal, SimLane, Turn, boundaries};
use crate::geom::{Path, connector, convex_hull};

/// Signal green time per phase is drawn from this range, s.
const GREEN: std::ops::Range<f64> = 12.0..22.0;
/// Signal amber time, s.
const AMBER: f64 = 3.0;
/// Signal all-red time between phases, s.
const ALL_RED: f64 = 2.0;
/// Signal cycle offset is drawn from this range, s.
const SIGNAL_OFFSET: std::ops::Range<f64> = 0.0..60.0;
/// Movements turning more than this (|heading change|, rad) are not offered (no U-turns).
const MAX_TURN_ANGLE: f64 = 2.6;
/// Movements turning less than this (|heading change|, rad) are straight.
const STRAIGHT_ANGLE: f64 = 0.6;
/// Share of unsignalised 4-way nodes that are two-way stops (the rest: all-way stops).
const TWO_WAY_SHARE_4WAY: f64 = 0.5;

impl NetworkBuilder<'_> {
    /// Stage 5. Per grid node with incoming streets: a `Signal` for `signal_share` of the 4-way
    /// nodes; per approach its signal `phase`, its movements (`DirRoad::exits`) with one connector
    /// lane (`Role::Connector`, a cubic Bézier) per lane pair, listed in `connectors_at`;
    /// two-way-stop priority (`Node::two_way`, `DirRoad::major`); and the intersection surface in
    /// `roads`.
    pub(super) fn intersections(&mut self) {
        self.connectors_at = vec![Vec::new(); self.nodes.len()];
        for v in 0..self.n_grid {
            let incoming: Vec<usize> = (0..self.dirs.len()).filter(|&d| self.dirs[d].end_node == Some(v)).collect();
            let outgoing: Vec<usize> = self
                .edges
                .iter()
                .enumerate()
                .filter_map(|(k, e)| {
                    if e.a == v {
                        Some((k, self.edge_dirs[k][0]))
                    } else if e.b == v {
                        Some((k, self.edge_dirs[k][1]))
                    } else {
                        None
                    }
                })
                .map(|x| x.1)
                .collect();
            if incoming.is_empty() {
                continue;
            }
            // Signals: 4-way intersections by share.
            if incoming.len() >= 4 && self.rng.random::<f64>() < self.cfg.signal_share {
                let rng = &mut *self.rng;
                self.nodes[v].signal = Some(Signal {
                    green: [rng.random_range(GREEN), rng.random_range(GREEN)],
                    amber: AMBER,
                    all_red: ALL_RED,
                    offset: rng.random_range(SIGNAL_OFFSET),
                });
            }
            let axis = {
                let l = *self.dirs[incoming[0]].sections.last().and_then(|s| s.first()).unwrap_or(&0);
                self.lanes[l].path.tangent_at(self.lanes[l].path.len)
            };
            for &din in &incoming {
                self.approach(v, din, &outgoing, axis);
            }
            self.stop_control(v, &incoming);
            self.surface(v);
        }
    }

    /// Approach `din` into node `v`: its signal phase (by angle to `axis`), its movements to the
    /// `outgoing` directions, and their connectors.
    fn approach(&mut self, v: usize, din: usize, outgoing: &[usize], axis: DVec2) {
        let Some(last) = self.dirs[din].sections.last().cloned() else { return };
        let h_in = self.lanes[last[0]].path.tangent_at(self.lanes[last[0]].path.len);
        self.dirs[din].phase = usize::from(h_in.perp_dot(axis).abs() > std::f64::consts::FRAC_1_SQRT_2);
        let plans = self.movements(din, outgoing, h_in);
        let w = self.cfg.lane_width;
        let mut exits = Vec::new();
        for (turn, dout, pairs) in plans {
            let mut conns = Vec::new();
            for (i, j) in pairs {
                let lanes = &mut self.lanes;
                let (from, to) = (last[i], self.dirs[dout].sections[0][j]);
                let (fp, tp) = (&lanes[from].path, &lanes[to].path);
                let pts = connector(*fp.pts.last().unwrap_or(&DVec2::ZERO), fp.tangent_at(fp.len), tp.pts[0], tp.tangent_at(0.0));
                let path = Path::new(pts);
                let (lb, rb) = boundaries(&path, w);
                let id = lanes.len();
                let limit = lanes[from].limit.min(lanes[to].limit);
                lanes.push(SimLane {
                    path,
                    role: Role::Connector { node: v, turn },
                    succ: vec![to],
                    pred: vec![from],
                    left: None,
                    right: None,
                    limit,
                    end: EndControl::Free,
                    conflicts: vec![],
                    conflicts_wide: vec![],
                    left_boundary: lb,
                    right_boundary: rb,
                });
                lanes[from].succ.push(id);
                lanes[to].pred.push(id);
                self.connectors_at[v].push(id);
                conns.push((i, id));
            }
            exits.push((turn, dout, conns));
        }
        self.dirs[din].exits = exits;
    }

    /// The movements of approach `din` (heading `h_in`): (turn, out direction, [(in lane index,
    /// out lane index)]). Straight from every lane (except a left-turn-only lane, drawn by
    /// `turn_lane_share` on multi-lane approaches), left from the leftmost, right from the
    /// rightmost; lanes left without a movement join the nearer turn.
    fn movements(&mut self, din: usize, outgoing: &[usize], h_in: DVec2) -> Vec<Movement> {
        let in_edge_dirs: Vec<usize> = self.edge_dirs.iter().find(|d| d.contains(&din)).map(|d| d.to_vec()).unwrap_or_default();
        let mut options = Vec::new();
        for &dout in outgoing {
            if in_edge_dirs.contains(&dout) {
                continue;
            }
            let first = &self.dirs[dout].sections[0];
            let h_out = self.lanes[first[0]].path.tangent_at(0.0);
            let delta = normalize_angle(h_out.y.atan2(h_out.x) - h_in.y.atan2(h_in.x));
            if delta.abs() > MAX_TURN_ANGLE {
                continue;
            }
            let turn = if delta.abs() < STRAIGHT_ANGLE {
                Turn::Straight
            } else if delta > 0.0 {
                Turn::Left
            } else {
                Turn::Right
            };
            options.push((turn, dout));
        }
        let n_in = self.dirs[din].n;
        let has_straight = options.iter().any(|o| o.0 == Turn::Straight);
        let turn_lane = n_in >= 2 && has_straight && self.rng.random::<f64>() < self.cfg.turn_lane_share;
        let mut served = vec![false; n_in];
        let mut plans: Vec<Movement> = Vec::new();
        for &(turn, dout) in &options {
            let n_out = self.dirs[dout].n;
            let pairs: Vec<(usize, usize)> = match turn {
                Turn::Straight => {
                    let off = usize::from(turn_lane);
                    (off..n_in).map(|i| (i, (i - off).min(n_out - 1))).collect()
                }
                Turn::Left => vec![(0, 0)],
                Turn::Right => vec![(n_in - 1, n_out - 1)],
            };
            for p in &pairs {
                served[p.0] = true;
            }
            plans.push((turn, dout, pairs));
        }
        // Lanes without a movement (3-lane T stems) join the nearer turn.
        for (i, s) in served.iter().enumerate() {
            if !*s {
                let want = if 2 * i < n_in { Turn::Left } else { Turn::Right };
                if let Some(p) = plans.iter_mut().find(|p| p.0 == want) {
                    let n_out = self.dirs[p.1].n;
                    p.2.push((i, i.min(n_out - 1)));
                } else if let Some(p) = plans.first_mut() {
                    let n_out = self.dirs[p.1].n;
                    p.2.push((i, i.min(n_out - 1)));
                }
            }
        }
        plans
    }

    /// Unsignalised node `v`: T junctions give the through street priority (two-way stop); 4-way
    /// ones are all-way stops or, [`TWO_WAY_SHARE_4WAY`] of them, two-way stops with the phase-0
    /// street as priority.
    fn stop_control(&mut self, v: usize, incoming: &[usize]) {
        if self.nodes[v].signal.is_some() {
            return;
        }
        let dirs = &mut self.dirs;
        let straight = |dirs: &[super::DirRoad], d: usize| dirs[d].exits.iter().any(|e| e.0 == Turn::Straight);
        let two_way =
            if incoming.len() == 3 { incoming.iter().any(|&d| straight(dirs, d)) } else { self.rng.random::<f64>() < TWO_WAY_SHARE_4WAY };
        if two_way {
            self.nodes[v].two_way = true;
            let majors: Vec<bool> =
                incoming.iter().map(|&d| if incoming.len() == 3 { straight(dirs, d) } else { dirs[d].phase == 0 }).collect();
            for (&d, m) in incoming.iter().zip(majors) {
                dirs[d].major = m;
            }
        }
    }

    /// The surface of node `v`: the square-cornered ring, plus the lane strip of every connector
    /// that leaves it (acute corners).
    fn surface(&mut self, v: usize) {
        let ring = Polygon::new(intersection_ring(self.nodes[v].pos, &self.node_corners[v]));
        // Where a connector leaves the square-cornered surface (acute corners), its lane strip is
        // drivable surface too.
        for &c in &self.connectors_at[v] {
            let l = &self.lanes[c];
            if l.path.pts.iter().any(|p| !ring.contains(*p)) {
                let mut strip = l.left_boundary.clone();
                strip.extend(l.right_boundary.iter().rev());
                self.roads.push(Polygon::new(strip));
            }
        }
        if ring.points.len() >= 3 {
            self.roads.push(ring);
        }
    }
}

/// The intersection surface: street-end corners in counter-clockwise order, joined at the points
/// where neighbouring curbs meet (square corners), falling back to the convex hull.
fn intersection_ring(center: DVec2, ends: &[(DVec2, DVec2, DVec2)]) -> Vec<DVec2> {
    let mut order: Vec<&(DVec2, DVec2, DVec2)> = ends.iter().collect();
    order.sort_by(|a, b| a.0.y.atan2(a.0.x).total_cmp(&b.0.y.atan2(b.0.x)));
    let mut ring = Vec::new();
    for (i, a) in order.iter().enumerate() {
        let b = order[(i + 1) % order.len()];
        ring.push(a.1);
        ring.push(a.2);
        // Curb of `a`'s left side (towards b) and of `b`'s right side, both running away from the node.
        let (p, d) = (a.2, a.0);
        let (q, e) = (b.1, b.0);
        let den = d.perp_dot(e);
        if den.abs() > 0.3 {
            // p − d·t = q − e·u  (walking back towards the node from the corners).
            let t = (q - p).perp_dot(-e) / (-d).perp_dot(-e);
            let u = (p - q).perp_dot(-d) / (-e).perp_dot(-d);
            let x = p - d * t;
            if t > 0.0 && u > 0.0 && x.distance(center) < 3.0 * p.distance(center) {
                ring.push(x);
            }
        }
    }
    let poly = Polygon::new(ring.clone());
    if poly.signed_area() > 0.0 && order.iter().all(|e| poly.contains(center + (e.1 + e.2 - 2.0 * center) * 0.25)) {
        ring
    } else {
        convex_hull(order.iter().flat_map(|e| [e.1, e.2]).collect())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn square_corners_for_a_plus_crossing() {
        let (t, h) = (10.0, 4.0);
        let ends = [
            (DVec2::X, DVec2::new(t, -h), DVec2::new(t, h)),
            (DVec2::Y, DVec2::new(h, t), DVec2::new(-h, t)),
            (-DVec2::X, DVec2::new(-t, h), DVec2::new(-t, -h)),
            (-DVec2::Y, DVec2::new(-h, -t), DVec2::new(h, -t)),
        ];
        let ring = intersection_ring(DVec2::ZERO, &ends);
        assert_eq!(ring.len(), 12, "{ring:?}");
        assert!(ring.iter().any(|p| p.distance(DVec2::new(h, h)) < 1e-9));
    }
}

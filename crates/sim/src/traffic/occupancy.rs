//! Lane occupancy: which vehicles cover which lanes at which station, rebuilt every control step —
//! the source of leaders, followers and claimed lanes — and the queries on it.

use super::Traffic;
use crate::network::Role;

/// A vehicle on a driveway link keeps claiming the street lanes it crosses until its centre is
/// this far (plus half its length and [`CROSS_CLEAR_MARGIN`]) left of their centerline: half a
/// lane width, m.
const CROSS_CLEAR_HALF_LANE: f64 = 1.75;
/// Extra clearance on the far side of a crossed lane, m.
const CROSS_CLEAR_MARGIN: f64 = 0.5;
/// Search window when projecting a crossing vehicle onto a crossed lane, m.
const CROSS_PROJECT_WINDOW: f64 = 12.0;
/// [`Traffic::approaching`] also lists vehicles up to this far past the station, m.
const APPROACH_AHEAD: f64 = 12.0;
/// [`Traffic::approaching`] follows predecessors at most this many lanes back.
const APPROACH_DEPTH: usize = 4;

impl Traffic<'_> {
    fn occupy(&mut self, lane: usize, s: f64, k: usize) {
        if self.occupancy[lane].is_empty() {
            self.touched.push(lane);
        }
        self.occupancy[lane].push((s, k as u32));
    }

    /// Adds a vehicle to an already sorted occupancy list (spawns between rebuilds).
    pub(super) fn occupy_sorted(&mut self, lane: usize, s: f64, k: usize) {
        if self.occupancy[lane].is_empty() {
            self.touched.push(lane);
        }
        let at = self.occupancy[lane].partition_point(|x| x.0 <= s);
        self.occupancy[lane].insert(at, (s, k as u32));
    }

    /// Rebuilds the occupancy lists and the connector reservations. A vehicle covers its lane;
    /// the previous lane while its rear is still on it; the lane it is leaving during a lane
    /// change; a granted driveway vehicle the lanes it will cross and join; a vehicle on a
    /// driveway link its target lane (just before its start) and the crossed lanes until clear.
    /// A connector is reserved by every vehicle granted it or on it.
    pub(super) fn build_occupancy(&mut self) {
        for &l in &self.touched {
            self.occupancy[l].clear();
        }
        self.touched.clear();
        self.reserved.iter_mut().for_each(|r| *r = 0);
        self.reserved_heavy.iter_mut().for_each(|r| *r = 0);
        for k in 0..self.vehicles.len() {
            let v = &self.vehicles[k];
            if !v.active() {
                continue;
            }
            let (lane, s, half) = (v.route.lane, v.route.station, 0.5 * v.body.length);
            let prev = v.route.previous;
            let lc = v.lane_change;
            let grant = v.right_of_way.grant;
            self.occupy(lane, s, k);
            if let Some(p) = prev
                && s - half < 0.0
            {
                let pl = self.lane_len(p);
                self.occupy(p, pl + s, k);
            }
            if let Some(lc) = lc {
                let f = s * self.lane_len(lc.from_lane) / self.lane_len(lane).max(1e-6);
                self.occupy(lc.from_lane, f, k);
            }
            let heavy = u16::from(self.vehicles[k].body.is_heavy());
            if let Some(g) = grant {
                self.reserved[g] += 1;
                self.reserved_heavy[g] += heavy;
            }
            if matches!(self.net.lanes[lane].role, Role::Connector { .. }) && grant != Some(lane) {
                self.reserved[lane] += 1;
                self.reserved_heavy[lane] += heavy;
            }
            // A driveway vehicle cleared to go already claims the lanes it will cross and join.
            if let (Role::Driveway { dw }, Some(g)) = (self.net.lanes[lane].role, grant)
                && let Some((_, cross)) = self.net.driveways[dw].links.iter().find(|x| x.0 == g)
            {
                let to_go = self.lane_len(lane) - s + self.lane_len(g);
                for &(cl, st) in cross {
                    let at = if Some(&cl) == self.net.lanes[g].succ.first() { -to_go } else { st };
                    self.occupy(cl, at, k);
                }
            }
            if let Role::DrivewayLink { dw } = self.net.lanes[lane].role {
                self.occupy_from_link(k, lane, s, dw);
            }
        }
        for &l in &self.touched {
            self.occupancy[l].sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
    }

    /// Vehicle `k` at station `s` on link `lane` of driveway `dw`: its target lane and the
    /// crossed lanes it has not yet cleared.
    fn occupy_from_link(&mut self, k: usize, lane: usize, s: f64, dw: usize) {
        let pos = self.center(k);
        let reach = 0.5 * self.vehicles[k].body.length;
        // A merging vehicle counts as already in its target lane, just before its start.
        if let Some(&target) = self.net.lanes[lane].succ.first() {
            self.occupy(target, s - self.lane_len(lane), k);
        }
        if let Some((_, cross)) = self.net.driveways[dw].links.iter().find(|x| x.0 == lane) {
            for &(cl, st) in cross.iter().filter(|c| Some(&c.0) != self.net.lanes[lane].succ.first()) {
                let (ps, lat) = self.net.lanes[cl].path.project_near(pos, st, CROSS_PROJECT_WINDOW);
                // The driveway lies right of the crossed lanes (lat < 0): claim until the
                // vehicle is clear on their far side.
                if lat < CROSS_CLEAR_HALF_LANE + reach + CROSS_CLEAR_MARGIN {
                    self.occupy(cl, ps, k);
                }
            }
        }
    }

    /// Nearest leader along `path` from station `s` on `path[0]`: (bumper gap, leader speed, leader index).
    pub(super) fn leader_on(&self, k: usize, path: &[usize], s: f64, max: f64) -> Option<(f64, f64, usize)> {
        let me = &self.vehicles[k];
        let mut base = -s;
        for (i, &l) in path.iter().enumerate() {
            let list = &self.occupancy[l];
            let from = if i == 0 { list.partition_point(|x| x.0 <= s) } else { 0 };
            if let Some(&(sj, j)) = list[from..].iter().find(|x| x.1 as usize != k) {
                let o = &self.vehicles[j as usize];
                let gap = base + sj - 0.5 * (me.body.length + o.body.length);
                return Some((gap, o.kinematics.speed.max(0.0), j as usize));
            }
            // Also anything behind the start on later lanes (negative stations).
            base += self.lane_len(l);
            if base > max {
                break;
            }
        }
        None
    }

    /// Vehicles at most `window` behind station `s` on `lane` (and its predecessors): (distance, speed).
    pub(super) fn approaching(&self, lane: usize, s: f64, window: f64, out: &mut Vec<(f64, f64)>, depth: usize) {
        for &(sj, j) in &self.occupancy[lane] {
            if sj <= s + APPROACH_AHEAD && sj >= s - window {
                out.push((s - sj, self.vehicles[j as usize].kinematics.speed));
            }
        }
        if s < window && depth < APPROACH_DEPTH {
            for &p in &self.net.lanes[lane].pred {
                self.approaching(p, s + self.lane_len(p), window, out, depth + 1);
            }
        }
    }
}

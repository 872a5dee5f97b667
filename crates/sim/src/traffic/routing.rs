//! Routing: the turn each vehicle takes at each street end (stable per vehicle and direction),
//! the lanes serving it, the planned lane path ahead, and the next controlled stop line on it.

use super::{Head, LOOK, Traffic};
use crate::network::{EndControl, Role, Turn};

/// Route weight of going straight at a street end (left and right: [`TURN_WEIGHT`] each).
const STRAIGHT_WEIGHT: f64 = 0.26;
/// Route weight of a left or a right turn (trucks and buses: 0, straight where they can).
const TURN_WEIGHT: f64 = 0.37;
/// Multiplier hashing a direction index into a vehicle's route seed.
const DIRECTION_HASH: u64 = 0x1234_5678_9abc;
/// The planned path extends this far beyond [`LOOK`], m …
const PATH_BEYOND_LOOK: f64 = 20.0;
/// … over at most this many lanes.
const PATH_MAX_LANES: usize = 8;
/// Only vehicles faster than this count for the arrival times at connectors, m/s.
const TTC_MIN_SPEED: f64 = 1.0;

/// SplitMix64 finaliser: a well-mixed hash of `x`.
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The top 53 bits of a hash as a number in [0, 1).
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

impl Traffic<'_> {
    /// The exit (out direction) vehicle `k` takes at the end of direction `dir`.
    pub(super) fn exit_of(&self, k: usize, dir: usize) -> Option<usize> {
        let v = &self.vehicles[k];
        if let Some((d, o)) = v.route.exit_override
            && d == dir
        {
            return Some(o);
        }
        let exits = &self.net.dirs[dir].exits;
        if exits.is_empty() {
            return None;
        }
        let heavy = v.body.is_heavy();
        let weight = |t: Turn, out: usize| {
            let base = match t {
                Turn::Straight => STRAIGHT_WEIGHT,
                Turn::Left | Turn::Right if heavy => 0.0,
                Turn::Left | Turn::Right => TURN_WEIGHT,
            };
            // The ego stays on the map.
            if v.ego && self.net.dirs[out].exit { 0.0 } else { base }
        };
        let total: f64 = exits.iter().map(|e| weight(e.0, e.1)).sum();
        let mut x = unit(splitmix(v.driver.route_seed ^ (dir as u64).wrapping_mul(DIRECTION_HASH))) * total;
        for e in exits {
            let w = weight(e.0, e.1);
            if x < w {
                return Some(e.1);
            }
            x -= w;
        }
        exits.last().map(|e| e.1)
    }

    /// Lane indices of `dir` that can take vehicle `k`'s exit.
    pub(super) fn wanted_idx(&self, k: usize, dir: usize) -> Vec<usize> {
        match self.exit_of(k, dir) {
            None => Vec::new(),
            Some(out) => self.net.dirs[dir].exits.iter().filter(|e| e.1 == out).flat_map(|e| e.2.iter().map(|p| p.0)).collect(),
        }
    }

    /// The lane after `lane` on vehicle `k`'s route.
    fn route_next(&self, k: usize, lane: usize) -> Option<usize> {
        let net = self.net;
        let l = &net.lanes[lane];
        match l.role {
            Role::Road { dir, section, idx } => {
                if let Some(n) = net.next_section(dir, section, idx) {
                    return Some(n);
                }
                let d = &net.dirs[dir];
                if d.exit {
                    return None;
                }
                if let Some(out) = self.exit_of(k, dir)
                    && let Some(c) = d.exits.iter().filter(|e| e.1 == out).flat_map(|e| e.2.iter()).find(|p| p.0 == idx).map(|p| p.1)
                {
                    return Some(c);
                }
                // The lane does not serve the exit (no lane change in time): any connector.
                let succ = &l.succ;
                let leaves_map = |c: &usize| {
                    net.lanes[*c].succ.first().is_some_and(|&to| matches!(net.lanes[to].role, Role::Road { dir, .. } if net.dirs[dir].exit))
                };
                if self.vehicles[k].ego
                    && let Some(&c) = succ.iter().find(|c| !leaves_map(c))
                {
                    return Some(c);
                }
                (!succ.is_empty()).then(|| succ[(self.vehicles[k].driver.route_seed % succ.len() as u64) as usize])
            }
            Role::Connector { .. } | Role::DrivewayLink { .. } => l.succ.first().copied(),
            Role::Driveway { .. } => self.vehicles[k].route.driveway_link.or_else(|| l.succ.first().copied()),
        }
    }

    /// Vehicle `k`'s planned lanes from its current one, [`LOOK`] + [`PATH_BEYOND_LOOK`] ahead
    /// (at most [`PATH_MAX_LANES`]).
    pub(super) fn build_path(&self, k: usize) -> Vec<usize> {
        let route = &self.vehicles[k].route;
        let mut path = vec![route.lane];
        let mut d = self.lane_len(route.lane) - route.station;
        while d < LOOK + PATH_BEYOND_LOOK && path.len() < PATH_MAX_LANES {
            let Some(&last) = path.last() else { break };
            match self.route_next(k, last) {
                Some(n) => {
                    d += self.lane_len(n);
                    path.push(n);
                }
                None => break,
            }
        }
        path
    }

    /// Rebuilds the first `n` vehicles' paths and finds the stop line each heads for (the first
    /// signal / stop / driveway curb on the path within [`LOOK`], unless another vehicle is in
    /// between). Also: per lane after such a line, the earliest arrival time (distance / speed)
    /// of a vehicle heading for it, s.
    #[allow(clippy::needless_range_loop)] // vehicles are addressed by index while `self` is borrowed mutably
    pub(super) fn plan_paths(&mut self, n: usize) -> (Vec<Head>, Vec<f64>) {
        let mut heads: Vec<Head> = vec![None; n];
        let mut approach_ttc = vec![f64::INFINITY; self.net.lanes.len()];
        for k in 0..n {
            if !self.vehicles[k].active() {
                continue;
            }
            let path = self.build_path(k);
            let s = self.vehicles[k].route.station;
            let mut base = -s;
            for (i, &l) in path.iter().enumerate() {
                let lane = &self.net.lanes[l];
                let list = &self.occupancy[l];
                let from = if i == 0 { list.partition_point(|x| x.0 <= s) } else { 0 };
                let blocked = list[from..].iter().any(|x| x.1 as usize != k && (x.0 < lane.path.len));
                base += lane.path.len;
                if blocked {
                    break;
                }
                if matches!(lane.end, EndControl::Node(_) | EndControl::Driveway(_)) {
                    if let Some(&next) = path.get(i + 1) {
                        let dist = base - 0.5 * self.vehicles[k].body.length;
                        heads[k] = Some((l, next, dist));
                        let v = self.vehicles[k].kinematics.speed;
                        if v > TTC_MIN_SPEED {
                            approach_ttc[next] = approach_ttc[next].min(dist / v);
                        }
                    }
                    break;
                }
                if base > LOOK {
                    break;
                }
            }
            self.vehicles[k].route.path = path;
        }
        (heads, approach_ttc)
    }
}

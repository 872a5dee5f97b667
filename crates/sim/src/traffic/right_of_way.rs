//! Right of way: who may enter a connector or leave a driveway. Vehicles request a grant at a
//! signal (green, or amber when they cannot stop), a stop sign (after a full stop, in arrival
//! order), on the priority street of a two-way stop, or at a driveway curb; a request is granted
//! when no conflicting connector is reserved, the exit has room and (where they must yield) no
//! conflicting vehicle arrives soon. This keeps intersections collision-free by construction.

use super::{Head, STOPPED_SPEED, Traffic};
use crate::network::{Aspect, EndControl, Role, Turn};

/// A vehicle within this distance of its stop line (front bumper) and slower than
/// [`STOPPED_SPEED`] is stopped at the line, m.
const AT_LINE: f64 = 3.5;
/// On green, a vehicle requests its connector within its braking distance at 2 m/s² plus this, m.
const GREEN_REQUEST_MARGIN: f64 = 25.0;
/// On the priority street of a two-way stop: braking distance at 2 m/s² plus this, m.
const MAJOR_REQUEST_MARGIN: f64 = 15.0;
/// Deceleration of the request distance v²/(2·2) on green and on priority streets, m/s².
const REQUEST_DECEL: f64 = 2.0;
/// On amber a vehicle goes only if it cannot stop at this deceleration, m/s² …
const AMBER_STOP_DECEL: f64 = 3.0;
/// … and is faster than this, m/s.
const AMBER_MIN_SPEED: f64 = 2.0;
/// Slack on the amber stopping distance, m.
const AMBER_SLACK: f64 = 0.5;
/// A stop sign requires a full stop of this long before requesting, s.
const STOP_SIGN_WAIT: f64 = 0.8;
/// A driveway vehicle waits at the curb this long before requesting, s.
const DRIVEWAY_WAIT: f64 = 1.0;
/// A minor-street vehicle waiting longer than this makes conflicting priority movements stop, s.
const FAIRNESS_WAIT: f64 = 10.0;
/// Requests are ordered by the arrival time at the line, with speeds floored at this, m/s.
const ARRIVAL_MIN_SPEED: f64 = 1.0;
/// The exit lane must have this much room beyond the vehicle's length behind its last vehicle
/// (when that one is slower than [`EXIT_SLOW_SPEED`]), m.
const EXIT_ROOM: f64 = 3.0;
const EXIT_SLOW_SPEED: f64 = 3.0;
/// Yielding movements wait while a conflicting vehicle arrives within this time, s.
const YIELD_TTC: f64 = 5.0;
/// A driveway vehicle looks this far up the lanes it crosses or joins, m …
const DRIVEWAY_LOOK: f64 = 90.0;
/// … and goes only if every vehicle there is further than this, m …
const DRIVEWAY_MIN_DISTANCE: f64 = 12.0;
/// … and arrives later than this (speeds floored at 0.1 m/s), s.
const DRIVEWAY_MIN_TTC: f64 = 8.0;

impl Traffic<'_> {
    /// Collects the requests of vehicles at their `heads` and grants them in arrival order
    /// (two-way-stop fairness first holds back priority claims against long-waiting minor
    /// vehicles). `approach_ttc` is the earliest arrival per lane, from [`Traffic::plan_paths`].
    pub(super) fn grant_right_of_way(&mut self, heads: &[Head], approach_ttc: &[f64]) {
        let mut reqs = self.requests(heads);
        reqs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // Fairness at two-way stops: a minor-street vehicle that has waited 10 s makes the
        // conflicting priority movements stop (no new claims) until it has gone.
        let mut held = std::mem::take(&mut self.held);
        held.iter_mut().for_each(|h| *h = false);
        for &(since, k) in &reqs {
            let Some((stop_lane, next, _)) = heads[k] else { continue };
            if self.vehicles[k].right_of_way.stopped_since.is_some()
                && self.t - since > FAIRNESS_WAIT
                && matches!(self.net.lanes[stop_lane].end, EndControl::Node(_))
            {
                for &c in &self.net.lanes[next].conflicts {
                    held[c] = true;
                }
            }
        }
        for (_, k) in reqs {
            let Some((stop_lane, next, _)) = heads[k] else { continue };
            let major = matches!(self.net.lanes[stop_lane].role, Role::Road { dir, .. } if self.net.dirs[dir].major);
            if major && held[next] {
                continue;
            }
            if self.can_grant(k, stop_lane, next, approach_ttc) {
                let row = &mut self.vehicles[k].right_of_way;
                row.grant = Some(next);
                row.stopped_since = None;
                self.reserved[next] += 1;
                self.reserved_heavy[next] += u16::from(self.vehicles[k].body.is_heavy());
            }
        }
        self.held = held;
    }

    /// The requests of this step: (arrival or stop time, vehicle).
    #[allow(clippy::needless_range_loop)] // vehicles are addressed by index while `self` is borrowed mutably
    fn requests(&mut self, heads: &[Head]) -> Vec<(f64, usize)> {
        let mut reqs: Vec<(f64, usize)> = Vec::new();
        for k in 0..heads.len() {
            let Some((stop_lane, next, dist)) = heads[k] else { continue };
            let v = &self.vehicles[k];
            if v.right_of_way.grant == Some(next) {
                continue;
            }
            let speed = v.kinematics.speed;
            let stopped_at_line = speed < STOPPED_SPEED && dist < AT_LINE;
            match self.net.lanes[stop_lane].end {
                EndControl::Node(node) => {
                    if let Some(sig) = &self.net.nodes[node].signal {
                        let phase = match self.net.lanes[stop_lane].role {
                            Role::Road { dir, .. } => self.net.dirs[dir].phase,
                            _ => 0,
                        };
                        let (asp, _) = sig.aspect(phase, self.t);
                        let ok = match asp {
                            Aspect::Green => dist < speed * speed / (2.0 * REQUEST_DECEL) + GREEN_REQUEST_MARGIN,
                            Aspect::Amber => speed * speed / (2.0 * AMBER_STOP_DECEL) > dist - AMBER_SLACK && speed > AMBER_MIN_SPEED,
                            Aspect::Red => false,
                        };
                        if ok {
                            reqs.push((self.t + dist / speed.max(ARRIVAL_MIN_SPEED), k));
                        }
                    } else if matches!(self.net.lanes[stop_lane].role, Role::Road { dir, .. } if self.net.dirs[dir].major) {
                        // Priority street of a two-way stop: no stop, claim the conflict zone in time.
                        if dist < speed * speed / (2.0 * REQUEST_DECEL) + MAJOR_REQUEST_MARGIN {
                            reqs.push((self.t + dist / speed.max(ARRIVAL_MIN_SPEED), k));
                        }
                    } else if stopped_at_line {
                        let since = *self.vehicles[k].right_of_way.stopped_since.get_or_insert(self.t);
                        if self.t - since >= STOP_SIGN_WAIT {
                            reqs.push((since, k));
                        }
                    }
                }
                EndControl::Driveway(_) if stopped_at_line => {
                    let since = *self.vehicles[k].right_of_way.stopped_since.get_or_insert(self.t);
                    if self.t - since >= DRIVEWAY_WAIT {
                        reqs.push((since, k));
                    }
                }
                _ => {}
            }
        }
        reqs
    }

    /// Whether vehicle `k`, at the end of `stop_lane`, may enter `next` now.
    fn can_grant(&self, k: usize, stop_lane: usize, next: usize, approach_ttc: &[f64]) -> bool {
        let net = self.net;
        let me = &self.vehicles[k];
        match net.lanes[next].role {
            Role::Connector { turn, node } => {
                if net.lanes[next].conflicts.iter().any(|&c| self.reserved[c] > 0) {
                    return false;
                }
                // Trucks and buses sweep wider: keep clear of (and from) near-conflicting movements.
                let wide = &net.lanes[next].conflicts_wide;
                if wide.iter().any(|&c| self.reserved_heavy[c] > 0) || me.body.is_heavy() && wide.iter().any(|&c| self.reserved[c] > 0) {
                    return false;
                }
                // Exit space.
                if let Some(&to) = net.lanes[next].succ.first()
                    && let Some(&(sj, j)) = self.occupancy[to].first()
                {
                    let o = &self.vehicles[j as usize];
                    if sj - 0.5 * o.body.length < me.body.length + EXIT_ROOM && o.kinematics.speed < EXIT_SLOW_SPEED {
                        return false;
                    }
                }
                // Left turns yield to oncoming traffic that is about to arrive; so does every movement
                // from the minor street of a two-way stop.
                let (phase, major) = match net.lanes[stop_lane].role {
                    Role::Road { dir, .. } => (net.dirs[dir].phase, net.dirs[dir].major),
                    _ => (0, false),
                };
                let must_yield = match &net.nodes[node].signal {
                    Some(sig) => turn == Turn::Left && sig.aspect(phase, self.t).0 == Aspect::Green,
                    None => net.nodes[node].two_way && (!major || turn == Turn::Left),
                };
                if must_yield && net.lanes[next].conflicts.iter().any(|&c| approach_ttc[c] < YIELD_TTC) {
                    return false;
                }
                true
            }
            Role::DrivewayLink { dw } => {
                let Some((_, cross)) = net.driveways[dw].links.iter().find(|x| x.0 == next) else { return false };
                let mut near = Vec::new();
                for &(cl, st) in cross {
                    near.clear();
                    self.approaching(cl, st, DRIVEWAY_LOOK, &mut near, 0);
                    for &(d, v) in &near {
                        if d < DRIVEWAY_MIN_DISTANCE || d / v.max(0.1) < DRIVEWAY_MIN_TTC {
                            return false;
                        }
                    }
                }
                // Nobody else on this driveway's links.
                net.driveways[dw].links.iter().all(|x| self.occupancy[x.0].is_empty())
            }
            _ => true,
        }
    }
}

//! Lane changes: MOBIL (incentive = own acceleration gain + politeness × followers' gain) with
//! gap acceptance, a keep-right bias, and mandatory changes towards the lanes that serve the
//! vehicle's turn, more urgent nearer the stop line. A change starts on the target lane with the
//! current lateral offset, which the steering then smooths away (see [`super::kinematics`]).

use super::idm::idm;
use super::vehicle::LaneChange;
use super::{LOOK, Traffic};
use crate::network::Role;

/// Vehicles consider a lane change every this many control steps (staggered by id).
pub(super) const EVERY_STEPS: u64 = 5;
/// The ego does not change lanes below this speed, m/s.
const EGO_MIN_SPEED: f64 = 1.0;
/// A change needs the distance driven during it plus this before the end of the direction, m.
const END_MARGIN: f64 = 12.0;
/// Below this speed a vehicle changes lanes only behind a standing leader within
/// [`STANDING_LOOK`] (not in a moving queue), m/s.
const SLOW_SPEED: f64 = 0.5;
const STANDING_LOOK: f64 = 30.0;
/// Mandatory changes become fully urgent this far before the last point they fit, m.
const URGENCY_DISTANCE: f64 = 150.0;
/// Minimum bumper gaps to the new leader and the new follower, m.
const MIN_GAP: f64 = 2.0;
/// The new follower may have to brake at most this hard, m/s².
const MAX_FOLLOWER_DECEL: f64 = -2.0;
/// Followers are evaluated with a desired speed of at least this, m/s.
const FOLLOWER_MIN_DESIRED: f64 = 5.0;
/// Incentive towards the wanted lanes: this plus [`TOWARD_URGENCY`] × urgency, m/s².
const TOWARD_BONUS: f64 = 0.6;
const TOWARD_URGENCY: f64 = 3.0;
/// Penalty for leaving the wanted lanes: this plus [`AWAY_URGENCY`] × urgency, m/s².
const AWAY_PENALTY: f64 = 0.4;
const AWAY_URGENCY: f64 = 4.0;
/// Keep-right bias, m/s².
const KEEP_RIGHT: f64 = 0.1;
/// MOBIL threshold: the incentive must exceed this, m/s².
const THRESHOLD: f64 = 0.35;
/// Projection window onto the target lane, m.
const PROJECT_WINDOW: f64 = 6.0;
/// Lanes of the target path looked at (the same direction's sections).
const TARGET_PATH_LANES: usize = 4;

impl Traffic<'_> {
    /// Starts a lane change of vehicle `k` (current IDM acceleration `a_cur`) to the neighbour
    /// with the best incentive above [`THRESHOLD`], if any.
    pub(super) fn maybe_change_lane(&mut self, k: usize, a_cur: f64) {
        let net = self.net;
        let me = &self.vehicles[k];
        let (route, driver) = (&me.route, &me.driver);
        let speed = me.kinematics.speed;
        if me.lane_change.is_some() || me.right_of_way.grant.is_some() || me.temporary_stop.is_some() || me.ego && speed < EGO_MIN_SPEED {
            return;
        }
        let Role::Road { dir, idx, .. } = net.lanes[route.lane].role else { return };
        let to_end = net.dist_to_dir_end(route.lane, route.station);
        let need = speed * driver.lane_change_duration + END_MARGIN;
        if to_end < need
            || speed < SLOW_SPEED
                && self
                    .leader_on(k, &route.path, route.station, STANDING_LOOK)
                    .is_none_or(|l| self.vehicles[l.2].kinematics.speed > SLOW_SPEED)
        {
            return;
        }
        let wanted = self.wanted_idx(k, dir);
        let urgency = (1.0 - (to_end - need) / URGENCY_DISTANCE).clamp(0.0, 1.0);
        let v0 = self.desired_speed(k);
        let mut best: Option<(f64, usize)> = None;
        for (nb, tidx) in [(net.lanes[route.lane].left, idx.wrapping_sub(1)), (net.lanes[route.lane].right, idx + 1)] {
            let Some(nb) = nb else { continue };
            let Some(incentive) = self.incentive(k, a_cur, v0, nb, (idx, tidx, &wanted, urgency)) else { continue };
            if incentive > THRESHOLD && best.is_none_or(|b| incentive > b.0) {
                best = Some((incentive, nb));
            }
        }
        if let Some((_, nb)) = best {
            self.start_lane_change(k, nb, idx);
        }
    }

    /// The MOBIL incentive of vehicle `k` for neighbour lane `nb` (lane index `tidx`, from `idx`),
    /// or `None` when a gap is not accepted.
    fn incentive(
        &self,
        k: usize,
        a_cur: f64,
        v0: f64,
        nb: usize,
        (idx, tidx, wanted, urgency): (usize, usize, &[usize], f64),
    ) -> Option<f64> {
        let net = self.net;
        let me = &self.vehicles[k];
        let (route, driver) = (&me.route, &me.driver);
        let (speed, length) = (me.kinematics.speed, me.body.length);
        let f = route.station * self.lane_len(nb) / self.lane_len(route.lane).max(1e-6);
        // Path in the target lane: the same sections.
        let mut tpath = vec![nb];
        let mut l = nb;
        while tpath.len() < TARGET_PATH_LANES {
            let Role::Road { dir: d2, section, idx: i2 } = net.lanes[l].role else { break };
            match net.next_section(d2, section, i2) {
                Some(x) => {
                    tpath.push(x);
                    l = x;
                }
                None => break,
            }
        }
        let lead = self.leader_on(k, &tpath, f, LOOK);
        if let Some((g, _, _)) = lead
            && g < MIN_GAP
        {
            return None;
        }
        // Follower in the target lane (and its predecessor section).
        let mut follower: Option<(f64, usize)> = None;
        let list = &self.occupancy[nb];
        let pos = list.partition_point(|x| x.0 < f);
        if let Some(&(sj, j)) = list[..pos].iter().rev().find(|x| x.1 as usize != k) {
            follower = Some((f - sj, j as usize));
        } else {
            for &p in &net.lanes[nb].pred {
                if let Some(&(sj, j)) = self.occupancy[p].iter().rev().find(|x| x.1 as usize != k) {
                    let d = f + self.lane_len(p) - sj;
                    if follower.is_none_or(|x| d < x.0) {
                        follower = Some((d, j as usize));
                    }
                }
            }
        }
        let mut a_f_new = 0.0;
        let mut a_f_old = 0.0;
        if let Some((d, j)) = follower {
            let o = &self.vehicles[j];
            let (ov, od) = (o.kinematics.speed, &o.driver);
            let gap = d - 0.5 * (length + o.body.length);
            if gap < MIN_GAP {
                return None;
            }
            a_f_new =
                idm(ov, ov.max(FOLLOWER_MIN_DESIRED), od.max_accel, od.comfortable_decel, od.min_gap, od.time_gap, Some((gap, speed)));
            if a_f_new < MAX_FOLLOWER_DECEL {
                return None;
            }
            a_f_old = idm(
                ov,
                ov.max(FOLLOWER_MIN_DESIRED),
                od.max_accel,
                od.comfortable_decel,
                od.min_gap,
                od.time_gap,
                lead.map(|l| (l.0 + d, l.1)),
            );
        }
        let a_new = idm(speed, v0, driver.max_accel, driver.comfortable_decel, driver.min_gap, driver.time_gap, lead.map(|l| (l.0, l.1)));
        let mut incentive = a_new - a_cur + driver.politeness * (a_f_new - a_f_old);
        if !wanted.is_empty() {
            let cur_ok = wanted.contains(&idx);
            let tgt_ok = wanted.contains(&tidx);
            let toward = wanted.iter().map(|&w| w.abs_diff(tidx)).min() < wanted.iter().map(|&w| w.abs_diff(idx)).min();
            if !cur_ok && toward {
                incentive += TOWARD_BONUS + TOWARD_URGENCY * urgency;
            } else if cur_ok && !tgt_ok {
                incentive -= AWAY_PENALTY + AWAY_URGENCY * urgency;
            }
        }
        if tidx > idx {
            incentive += KEEP_RIGHT;
        }
        Some(incentive)
    }

    /// Moves vehicle `k` onto neighbour lane `nb` (from lane index `idx`) with its current
    /// lateral offset, and replans its path.
    fn start_lane_change(&mut self, k: usize, nb: usize, idx: usize) {
        let net = self.net;
        let pos = self.center(k);
        let me = &self.vehicles[k];
        let (ns, lat) = net.lanes[nb].path.project_near(pos, me.route.station, PROJECT_WINDOW);
        let duration = me.driver.lane_change_duration;
        let from_lane = me.route.lane;
        let start_time = self.t;
        let v = &mut self.vehicles[k];
        v.lane_change = Some(LaneChange { from_lane, from_index: idx, start_time, duration, initial_offset: lat });
        v.route.lane = nb;
        v.route.station = ns;
        v.route.lateral = lat;
        v.route.previous = None;
        v.history.lane_changes += 1;
        if self.recording() {
            self.stats.lane_changes += 1;
        }
        self.vehicles[k].route.path = self.build_path(k);
    }
}

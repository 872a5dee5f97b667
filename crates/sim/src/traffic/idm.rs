//! Car following: the Intelligent Driver Model towards the nearest obstacle ahead — the leader
//! on the planned path (and, early in a lane change, on the lane being left), an ungranted stop
//! line, the vehicle's own temporary stop point — at a desired speed from the speed limits and
//! the curves ahead.

use super::{B_PLAN, DT, Head, LOOK, Traffic};
use crate::network::Role;

/// Smallest desired speed IDM is evaluated with, m/s.
const MIN_DESIRED_SPEED: f64 = 0.1;
/// Smallest bumper gap IDM is evaluated with, m.
const MIN_IDM_GAP: f64 = 0.05;
/// Leader gaps up to this count for the gap statistics, m.
const GAP_STAT_RANGE: f64 = 60.0;
/// The curve-speed horizon is the braking distance at [`B_PLAN`] plus this, m.
const CURVE_HORIZON_MARGIN: f64 = 12.0;
/// Curvature below this is straight, 1/m.
const STRAIGHT_KAPPA: f64 = 1e-4;
/// During a lane change the leader on the lane being left counts while the vehicle is still
/// more than this far from the new centerline, m …
const FROM_LANE_OFFSET: f64 = 0.9;
/// … looking this far ahead on it, m …
const FROM_LANE_LOOK: f64 = 40.0;
/// … over at most this many of its sections.
const FROM_LANE_PATH_LANES: usize = 4;
/// Vehicles stop this far short of an ungranted stop line (front bumper), m.
const STOP_LINE_MARGIN: f64 = 0.7;
/// At its temporary stop point a vehicle stops its standstill gap less this short, m.
const STOP_POINT_SLACK: f64 = 0.3;

/// IDM acceleration at speed `v` with desired speed `v0`, maximum acceleration `a_max`,
/// comfortable deceleration `b`, standstill gap `s0`, time gap `t_gap`, and the leader as
/// (bumper gap, speed) if any. Above `v0` the free-road term brakes at most at `b`.
pub(super) fn idm(v: f64, v0: f64, a_max: f64, b: f64, s0: f64, t_gap: f64, lead: Option<(f64, f64)>) -> f64 {
    let v0 = v0.max(MIN_DESIRED_SPEED);
    let free = if v <= v0 { a_max * (1.0 - (v / v0).powi(4)) } else { (a_max * (1.0 - (v / v0).powi(4))).max(-b) };
    match lead {
        None => free,
        Some((gap, vl)) => {
            let dv = v - vl;
            let s_star = s0 + (v * t_gap + v * dv / (2.0 * (a_max * b).sqrt())).max(0.0);
            let g = gap.max(MIN_IDM_GAP);
            free - a_max * (s_star / g).powi(2)
        }
    }
}

impl Traffic<'_> {
    /// Every active vehicle's IDM acceleration for this step (the stop line from `heads`), with
    /// the vehicle-km and leader-gap statistics.
    #[allow(clippy::needless_range_loop)] // vehicles are addressed by index while `self` is borrowed mutably
    pub(super) fn longitudinal(&mut self, heads: &[Head]) -> Vec<f64> {
        let n = heads.len();
        let mut acc = vec![0.0; n];
        for k in 0..n {
            if !self.vehicles[k].active() {
                continue;
            }
            let (a, gap) = self.accel(k, heads[k]);
            acc[k] = a;
            if self.recording() {
                self.stats.vehicle_km += self.vehicles[k].kinematics.speed * DT / 1000.0;
                if let Some(g) = gap {
                    self.stats.gap_sum += g;
                    self.stats.gap_count += 1;
                }
            }
        }
        acc
    }

    /// Desired speed from limits and curves ahead along the path: the speed limit times the
    /// driver's factor, and for every other path point within the braking horizon the speed
    /// from which the curve speed √(a_lat / κ) is reached at [`B_PLAN`].
    pub(super) fn desired_speed(&self, k: usize) -> f64 {
        let v = &self.vehicles[k];
        let (speed, factor) = (v.kinematics.speed, v.driver.speed_factor);
        let mut v0 = self.net.lanes[v.route.lane].limit * factor;
        let horizon = speed * speed / (2.0 * B_PLAN) + CURVE_HORIZON_MARGIN;
        let mut base = -v.route.station;
        for &l in &v.route.path {
            let lane = &self.net.lanes[l];
            let p = &lane.path;
            let lim = lane.limit * factor;
            for (i, (&c, &kap)) in p.cum.iter().zip(&p.kappa).enumerate() {
                if i % 2 == 1 {
                    continue;
                }
                let d = base + c;
                if d < -1.0 {
                    continue;
                }
                if d > horizon {
                    return v0;
                }
                let vc = if kap > STRAIGHT_KAPPA { (v.driver.lateral_accel / kap).sqrt().min(lim) } else { lim };
                let allow = (vc * vc + 2.0 * B_PLAN * d.max(0.0)).sqrt();
                v0 = v0.min(allow);
            }
            base += p.len;
        }
        v0
    }

    /// Vehicle `k`'s IDM acceleration towards the nearest obstacle, and its gap to the vehicle
    /// leader (if within [`GAP_STAT_RANGE`]).
    fn accel(&self, k: usize, head: Head) -> (f64, Option<f64>) {
        let v0 = self.desired_speed(k);
        let me = &self.vehicles[k];
        let (route, driver) = (&me.route, &me.driver);
        let path = &route.path;
        let mut lead = self.leader_on(k, path, route.station, LOOK).map(|x| (x.0, x.1));
        let veh_gap = lead.map(|l| l.0).filter(|g| *g < GAP_STAT_RANGE);
        let mut consider = |gap: f64, vl: f64| {
            if lead.is_none_or(|l| gap < l.0) {
                lead = Some((gap, vl));
            }
        };
        // From-lane leader during the first half of a lane change.
        if let Some(lc) = me.lane_change
            && route.lateral.abs() > FROM_LANE_OFFSET
        {
            let f = route.station * self.lane_len(lc.from_lane) / self.lane_len(route.lane).max(1e-6);
            let mut fpath = vec![lc.from_lane];
            while fpath.len() < FROM_LANE_PATH_LANES {
                let last = fpath[fpath.len() - 1];
                let Role::Road { dir, section, idx } = self.net.lanes[last].role else { break };
                match self.net.next_section(dir, section, idx) {
                    Some(x) => fpath.push(x),
                    None => break,
                }
            }
            if let Some((g, vl, _)) = self.leader_on(k, &fpath, f, FROM_LANE_LOOK) {
                consider(g, vl);
            }
        }
        // Stop line / driveway curb without a grant.
        if let Some((_, next, dist)) = head
            && me.right_of_way.grant != Some(next)
        {
            consider(dist - STOP_LINE_MARGIN, 0.0);
        }
        // Own temporary stop.
        if let Some(h) = me.temporary_stop {
            let mut base = -route.station;
            for &l in path {
                if l == h.lane {
                    consider(base + h.station - driver.min_gap + STOP_POINT_SLACK, 0.0);
                    break;
                }
                base += self.lane_len(l);
            }
        }
        let speed = me.kinematics.speed;
        (idm(speed, v0, driver.max_accel, driver.comfortable_decel, driver.min_gap, driver.time_gap, lead), veh_gap)
    }
}

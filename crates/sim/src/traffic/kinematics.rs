//! Motion: the controller's acceleration clamped and jerk-limited, then a kinematic bicycle
//! model (rear-axle reference) steered by pure pursuit along the planned lanes (offset by the
//! lane-change profile), integrated in substeps; the vehicle's station is tracked along its lanes.

use glam::DVec2;

use super::{DT, STOPPED_SPEED, Traffic};
use crate::geom::smoothstep;
use crate::network::{EndControl, Role};

/// Hard braking limit, m/s² (the realism bound is 4).
const A_MIN: f64 = -4.0;
/// Jerk limit when accelerating more (or braking less), m/s³.
const JERK_UP: f64 = 5.0;
/// Jerk limit when braking more, m/s³.
const JERK_DOWN: f64 = 10.0;
/// Below this speed braking is softened so that standstill is reached in about
/// [`SOFT_STOP_TIME`], m/s.
const SOFT_STOP_SPEED: f64 = 2.0;
/// Time to standstill near it, s.
const SOFT_STOP_TIME: f64 = 0.6;
/// At or below this speed a braking vehicle is held at standstill, m/s.
const STANDSTILL: f64 = 0.02;
/// Steering angle limit, rad.
const MAX_STEER: f64 = 0.7;
/// Steering rate limit, rad/s.
const STEER_RATE: f64 = 0.8;
/// Pure-pursuit lookahead from the rear axle: 0.5 s × speed + this + half a wheelbase, m …
const LOOKAHEAD_BASE: f64 = 3.0;
/// … clamped to at least this, m …
const LOOKAHEAD_MIN: f64 = 3.5;
/// … and at most this, m.
const LOOKAHEAD_MAX: f64 = 12.0;
/// Lateral-acceleration cap on steering (the realism bound is 4): v²·tanδ / wheelbase ≤ this, m/s².
const MAX_LATERAL_ACCEL: f64 = 3.5;
/// The lane-change profile is evaluated where the vehicle will be after the lookahead, at
/// speeds floored at this, m/s.
const PREVIEW_MIN_SPEED: f64 = 1.0;
/// The pure-pursuit target distance is floored at this, m.
const MIN_PURSUIT_DISTANCE: f64 = 1.0;
/// The lateral-acceleration cap applies above this speed, m/s.
const STEER_CAP_MIN_SPEED: f64 = 1.0;
/// Window for tracking the station along the lane after a substep, m.
const PROJECT_WINDOW: f64 = 3.0;
/// A lane change ends (after its duration) once the vehicle is this close to the new centerline, m.
const LANE_CHANGE_DONE_OFFSET: f64 = 0.25;

fn normalize(a: f64) -> f64 {
    actorcast_scene::normalize_angle(a)
}

impl Traffic<'_> {
    /// Moves every active vehicle one control step with the accelerations `acc` (counting stops).
    #[allow(clippy::needless_range_loop)] // vehicles are addressed by index while `self` is borrowed mutably
    pub(super) fn move_vehicles(&mut self, acc: &[f64]) {
        let dtp = DT / self.substeps as f64;
        for k in 0..acc.len() {
            if !self.vehicles[k].active() {
                continue;
            }
            let v = &mut self.vehicles[k];
            let kin = &mut v.kinematics;
            let mut target = acc[k].clamp(A_MIN, v.driver.max_accel);
            // Smooth stop: never brake harder than needed to reach zero in ~0.6 s near standstill.
            if target < 0.0 && kin.speed < SOFT_STOP_SPEED {
                target = target.max(-(kin.speed / SOFT_STOP_TIME)).min(0.0);
            }
            let da = (target - kin.accel).clamp(-JERK_DOWN * DT, JERK_UP * DT);
            kin.accel += da;
            if kin.speed <= STANDSTILL && kin.accel <= 0.0 {
                kin.accel = 0.0;
            }
            for _ in 0..self.substeps {
                self.integrate(k, dtp);
                if self.vehicles[k].done {
                    break;
                }
            }
            let v = &mut self.vehicles[k];
            let stopped = v.kinematics.speed < STOPPED_SPEED;
            if stopped && !v.history.was_stopped {
                v.history.stops += 1;
                if self.step >= self.record_from {
                    self.stats.stops += 1;
                }
            }
            v.history.was_stopped = stopped;
        }
    }

    /// A point `d` metres ahead of station `s` on the path (extrapolating at the end), plus the path
    /// tangent there.
    fn path_point(&self, path: &[usize], s: f64, d: f64) -> (DVec2, DVec2) {
        let mut x = s + d;
        for (i, &l) in path.iter().enumerate() {
            let p = &self.net.lanes[l].path;
            if x <= p.len || i + 1 == path.len() {
                return (p.point_at(x), p.tangent_at(x));
            }
            x -= p.len;
        }
        (DVec2::ZERO, DVec2::X)
    }

    /// The steering angle pure pursuit wants for vehicle `k` at time `t` (limited in angle and
    /// by the lateral-acceleration cap).
    fn pure_pursuit(&self, k: usize, t: f64) -> f64 {
        let me = &self.vehicles[k];
        let (kin, wheelbase) = (&me.kinematics, me.body.wheelbase);
        // Pure pursuit from the rear axle towards a point on the (offset) path ahead.
        // Short lookahead: pure pursuit cuts the entry and exit of tight turns by roughly L²κ/8.
        let ld = (0.5 * kin.speed + LOOKAHEAD_BASE + 0.5 * wheelbase).clamp(LOOKAHEAD_MIN, LOOKAHEAD_MAX);
        let ahead = ld - 0.5 * wheelbase;
        let path: &[usize] = if me.route.path.is_empty() { std::slice::from_ref(&me.route.lane) } else { &me.route.path };
        let (mut tp, tan) = self.path_point(path, me.route.station, ahead);
        if let Some(lc) = me.lane_change {
            let tau = (t + ld / kin.speed.max(PREVIEW_MIN_SPEED) - lc.start_time) / lc.duration;
            tp += tan.perp() * (lc.initial_offset * (1.0 - smoothstep(tau)));
        }
        let to = tp - kin.rear_axle;
        let alpha = normalize(to.y.atan2(to.x) - kin.heading);
        let dist = to.length().max(MIN_PURSUIT_DISTANCE);
        let want = (2.0 * wheelbase * alpha.sin() / dist).atan().clamp(-MAX_STEER, MAX_STEER);
        // Lateral-acceleration cap on steering (4 m/s² bound): v²·tanδ/wb ≤ 3.5.
        let cap =
            if kin.speed > STEER_CAP_MIN_SPEED { (MAX_LATERAL_ACCEL * wheelbase / (kin.speed * kin.speed)).atan() } else { MAX_STEER };
        want.clamp(-cap, cap)
    }

    /// One bicycle-model substep of `dt` for vehicle `k`: steering, speed, heading and position
    /// (midpoint rule), then the station along its lanes and the end of grants and lane changes.
    fn integrate(&mut self, k: usize, dt: f64) {
        let t = self.t;
        let want = self.pure_pursuit(k, t);
        let v = &mut self.vehicles[k];
        let wheelbase = v.body.wheelbase;
        let kin = &mut v.kinematics;
        kin.steer += (want - kin.steer).clamp(-STEER_RATE * dt, STEER_RATE * dt);
        let v_new = (kin.speed + kin.accel * dt).max(0.0);
        let v_mid = 0.5 * (kin.speed + v_new);
        kin.speed = v_new;
        if kin.speed == 0.0 && kin.accel < 0.0 {
            kin.accel = 0.0;
        }
        let dh = v_mid * kin.steer.tan() / wheelbase * dt;
        let hm = kin.heading + 0.5 * dh;
        kin.rear_axle += DVec2::from_angle(hm) * (v_mid * dt);
        kin.heading = normalize(kin.heading + dh);
        v.history.distance += v_mid * dt;
        self.advance_station(k, v_mid * dt);
        let me = &mut self.vehicles[k];
        let route = &me.route;
        if let Some(g) = me.right_of_way.grant
            && route.lane != g
            && route.previous == Some(g)
            && route.station - 0.5 * me.body.length > 0.0
        {
            me.right_of_way.grant = None;
        }
        if let Some(g) = me.right_of_way.grant
            && route.lane != g
            && route.previous != Some(g)
            && !route.path.contains(&g)
        {
            me.right_of_way.grant = None;
        }
        if let Some(lc) = me.lane_change
            && t - lc.start_time > lc.duration
            && route.lateral.abs() < LANE_CHANGE_DONE_OFFSET
        {
            me.lane_change = None;
        }
    }

    /// Tracks vehicle `k`'s station after moving `ds` along its lane, moving on to the next lane
    /// of its path at the lane's end (counting turns, following the lane being left during a
    /// lane change), and marks it done where it leaves the map.
    fn advance_station(&mut self, k: usize, ds: f64) {
        let c = self.center(k);
        let net = self.net;
        let recording = self.step >= self.record_from;
        loop {
            let me = &self.vehicles[k];
            let p = &net.lanes[me.route.lane].path;
            let (s, lat) = p.project_near(c, me.route.station + ds, PROJECT_WINDOW);
            let me = &mut self.vehicles[k];
            me.route.station = s;
            me.route.lateral = lat;
            if s <= p.len {
                break;
            }
            let next = me.route.path.get(1).copied();
            match next {
                Some(n) => {
                    let old = me.route.lane;
                    me.route.lane = n;
                    me.route.previous = Some(old);
                    if let Role::Connector { turn, .. } = net.lanes[n].role
                        && recording
                    {
                        self.stats.turns[turn as usize] += 1;
                    }
                    me.route.station = s - p.len;
                    me.route.path.remove(0);
                    if let Some(lc) = &mut me.lane_change {
                        match net.lanes[old].role {
                            Role::Road { dir, section, .. } => match net.next_section(dir, section, lc.from_index) {
                                Some(f) => lc.from_lane = f,
                                None => me.lane_change = None,
                            },
                            _ => me.lane_change = None,
                        }
                    }
                    // Leaving the granted connector with the front; the grant is released once the rear is off.
                }
                None => {
                    if matches!(net.lanes[me.route.lane].end, EndControl::Exit) || net.lanes[me.route.lane].succ.is_empty() {
                        me.done = true;
                    }
                    break;
                }
            }
        }
    }
}

//! Temporary in-lane stops (deliveries, pick-ups): vehicles in the curb lane stop in lane for a
//! while; followers queue or change lanes around them.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::Traffic;
use super::vehicle::TemporaryStop;
use crate::network::Role;

/// Control steps per minute (`stop_events_per_vehicle_min` is per minute).
const STEPS_PER_MIN: f64 = 600.0;
/// Only vehicles at least this fast plan a temporary stop, m/s.
const MIN_SPEED: f64 = 4.0;
/// The stop point is the braking distance at this deceleration ahead, m/s² …
const STOP_DECEL: f64 = 1.8;
/// … plus this, m.
const STOP_AHEAD: f64 = 2.0;
/// The stop point keeps this distance from both ends of its lane, m.
const LANE_END_MARGIN: f64 = 6.0;
/// … and at least this distance from the end of its direction (the stop line), m.
const DIRECTION_END_MARGIN: f64 = 10.0;
/// The stop starts once the vehicle is slower than this, m/s …
const ARRIVED_SPEED: f64 = 0.1;
/// … within this distance of the stop point, m.
const ARRIVED_DISTANCE: f64 = 4.0;
/// How long a temporary stop lasts once there, s.
const DURATION: std::ops::Range<f64> = 6.0..18.0;

impl Traffic<'_> {
    /// Vehicle `k`'s temporary stop: starts its clock on arrival, ends it when done (or when
    /// the stop point is no longer on the path); otherwise a moving curb-lane vehicle (not the
    /// ego, not changing lanes) plans one with `stop_events_per_vehicle_min`.
    pub(super) fn maybe_temporary_stop(&mut self, k: usize, rng: &mut ChaCha8Rng) {
        let t = self.t;
        let v = &mut self.vehicles[k];
        let (speed, lane, station) = (v.kinematics.speed, v.route.lane, v.route.station);
        if let Some(h) = &mut v.temporary_stop {
            if h.until.is_none() && speed < ARRIVED_SPEED && lane == h.lane && (h.station - station).abs() < ARRIVED_DISTANCE {
                h.until = Some(t + h.duration);
            }
            if h.until.is_some_and(|u| t >= u) || (h.until.is_none() && lane != h.lane && !v.route.path.contains(&h.lane)) {
                v.temporary_stop = None;
            }
            return;
        }
        if v.ego || speed < MIN_SPEED || v.lane_change.is_some() {
            return;
        }
        let p = self.cfg.stop_events_per_vehicle_min / STEPS_PER_MIN;
        if p <= 0.0 || rng.random::<f64>() >= p {
            return;
        }
        let Role::Road { dir, idx, .. } = self.net.lanes[lane].role else { return };
        let n = self.net.dirs[dir].n;
        if idx + 1 != n {
            return;
        }
        // Stop point: comfortably ahead, on a street lane of the same direction.
        let mut x = station + speed * speed / (2.0 * STOP_DECEL) + STOP_AHEAD;
        let mut target = None;
        for &l in &v.route.path {
            let len = self.net.lanes[l].path.len;
            if x <= len - LANE_END_MARGIN {
                if matches!(self.net.lanes[l].role, Role::Road { dir: d2, .. } if d2 == dir)
                    && self.net.dist_to_dir_end(l, x) > DIRECTION_END_MARGIN
                {
                    target = Some((l, x.max(LANE_END_MARGIN)));
                }
                break;
            }
            x -= len;
        }
        let Some((lane, stop)) = target else { return };
        let duration = rng.random_range(DURATION);
        self.vehicles[k].temporary_stop = Some(TemporaryStop { lane, station: stop, duration, until: None });
        if self.recording() {
            self.stats.temporary_stops += 1;
        }
    }
}

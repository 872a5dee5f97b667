//! Spawning: the size and driver mix of new vehicles, the initial population along every street,
//! parked cars, the ego, border inflow (Poisson per entry lane) and driveway entries.

use std::ops::Range;

use glam::DVec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};

use super::vehicle::{Body, BodyKind, Driver, History, Kinematics, RightOfWay, Route, Vehicle};
use super::{B_PLAN, STOPPED_SPEED, Traffic};
use crate::network::PARK_PITCH;

/// Cumulative shares of the size mix: cars 55 %, SUVs 25 %, vans 11 %, trucks 6 %, buses 3 %.
const CAR_SHARE: f64 = 0.55;
const SUV_CUMULATIVE: f64 = 0.8;
const VAN_CUMULATIVE: f64 = 0.91;
const TRUCK_CUMULATIVE: f64 = 0.97;
/// Box length and width ranges by body type, m (buses: one width).
const CAR_LENGTH: Range<f64> = 4.2..4.9;
const CAR_WIDTH: Range<f64> = 1.75..1.9;
const SUV_LENGTH: Range<f64> = 4.7..5.2;
const SUV_WIDTH: Range<f64> = 1.9..2.05;
const VAN_LENGTH: Range<f64> = 5.1..6.0;
const VAN_WIDTH: Range<f64> = 1.95..2.1;
const TRUCK_LENGTH: Range<f64> = 7.0..9.5;
const TRUCK_WIDTH: Range<f64> = 2.3..2.5;
const BUS_LENGTH: Range<f64> = 10.5..12.2;
const BUS_WIDTH: f64 = 2.55;
/// Wheelbase as a share of the length: cars, SUVs, vans.
const WHEELBASE_SHARE: f64 = 0.6;
/// Wheelbase as a share of the length: trucks and buses.
const WHEELBASE_SHARE_HEAVY: f64 = 0.55;
/// The desired speed factor N(1, sd) is clamped to 1 ± this many sd.
const SPEED_FACTOR_CLAMP_SD: f64 = 2.5;
/// Heavy vehicles drive at most at the limit, times this.
const HEAVY_SPEED_FACTOR: f64 = 0.92;
/// Driver parameter ranges: IDM time gap (s), max acceleration (m/s², light / heavy), comfortable
/// deceleration (m/s², light; heavy is fixed), standstill gap (m), comfortable lateral
/// acceleration (m/s², light; heavy is fixed), MOBIL politeness, lane-change duration (s).
const TIME_GAP: Range<f64> = 1.0..1.8;
const MAX_ACCEL: Range<f64> = 1.2..2.2;
const MAX_ACCEL_HEAVY: Range<f64> = 0.8..1.2;
const COMFORTABLE_DECEL: Range<f64> = 1.6..2.4;
const COMFORTABLE_DECEL_HEAVY: f64 = 1.5;
const MIN_GAP: Range<f64> = 1.6..2.6;
const LATERAL_ACCEL: Range<f64> = 1.8..2.8;
const LATERAL_ACCEL_HEAVY: f64 = 1.6;
const POLITENESS: Range<f64> = 0.1..0.5;
const LANE_CHANGE_DURATION: Range<f64> = 3.0..5.0;

/// Initial population: the last vehicle of a lane is this far (plus a random share of the mean
/// gap, at most [`POPULATE_FIRST_SPREAD`]) from the direction's end, m.
const POPULATE_FIRST_BACK: f64 = 12.0;
const POPULATE_FIRST_SPREAD: f64 = 60.0;
/// No initial vehicle within this distance of a direction's start, m.
const POPULATE_START_MARGIN: f64 = 6.0;
/// Initial speeds are this share of the limit.
const POPULATE_SPEED_SHARE: Range<f64> = 0.5..0.9;
/// Initial vehicles can stop this far before the stop line at [`B_PLAN`], m.
const POPULATE_STOP_MARGIN: f64 = 10.0;
/// Minimum bumper gap between initial vehicles, m (the rest is exponential).
const POPULATE_MIN_GAP: f64 = 8.0;
/// Initial vehicles are at least this far apart beyond their lengths, m.
const POPULATE_MIN_CLEARANCE: f64 = 3.0;
/// A parked car too long for its spot becomes a car of this width, m.
const PARKED_CAR_WIDTH: f64 = 1.85;

/// A border entry spawns with this much clearance behind its rear, m.
const ENTRY_CLEARANCE: f64 = 0.5;
/// Border entries enter at this share of their desired speed (at most).
const ENTRY_SPEED_SHARE: f64 = 0.9;
/// A border entry waits unless its gap exceeds its standstill gap by this much, m …
const ENTRY_EXTRA_GAP: f64 = 3.0;
/// … and it can enter at least this fast, m/s.
const ENTRY_MIN_SPEED: f64 = 2.0;
/// Driveway entries are cars; a truck or bus drawn there becomes one of this length, width and
/// wheelbase, m.
const DRIVEWAY_CAR: (f64, f64, f64) = (4.6, 1.85, 2.76);
/// A driveway vehicle's rear starts this far along the driveway lane, m.
const DRIVEWAY_CLEARANCE: f64 = 0.3;
/// Share of driveway entries that cut across to the far side (the paper's first case study); the
/// rest turn right.
const DRIVEWAY_CUT_ACROSS_SHARE: f64 = 0.5;

impl Traffic<'_> {
    /// The time of the next Poisson arrival at `rate` per second (never for a rate ≤ 0).
    pub(super) fn draw_arrival(&self, rng: &mut ChaCha8Rng, rate: f64) -> f64 {
        if rate <= 0.0 {
            return f64::INFINITY;
        }
        match Exp::new(rate) {
            Ok(e) => self.t + e.sample(rng),
            Err(_) => f64::INFINITY,
        }
    }

    /// A new vehicle at station `s` of `lane`, speed `v`: body from the size mix, driver from the
    /// driver mix (the draws in a fixed order).
    fn new_vehicle(&mut self, rng: &mut ChaCha8Rng, lane: usize, s: f64, v: f64) -> Vehicle {
        let x: f64 = rng.random();
        let (kind, length, width) = if x < CAR_SHARE {
            (BodyKind::Car, rng.random_range(CAR_LENGTH), rng.random_range(CAR_WIDTH))
        } else if x < SUV_CUMULATIVE {
            (BodyKind::Suv, rng.random_range(SUV_LENGTH), rng.random_range(SUV_WIDTH))
        } else if x < VAN_CUMULATIVE {
            (BodyKind::Van, rng.random_range(VAN_LENGTH), rng.random_range(VAN_WIDTH))
        } else if x < TRUCK_CUMULATIVE {
            (BodyKind::Truck, rng.random_range(TRUCK_LENGTH), rng.random_range(TRUCK_WIDTH))
        } else {
            (BodyKind::Bus, rng.random_range(BUS_LENGTH), BUS_WIDTH)
        };
        let heavy = matches!(kind, BodyKind::Truck | BodyKind::Bus);
        let sd = self.cfg.speed_factor_sd;
        let v_fac = Normal::new(1.0, sd.max(1e-9))
            .map(|d| d.sample(rng))
            .unwrap_or(1.0)
            .clamp(1.0 - SPEED_FACTOR_CLAMP_SD * sd, 1.0 + SPEED_FACTOR_CLAMP_SD * sd);
        let p = &self.net.lanes[lane].path;
        let c = p.point_at(s);
        let tan = p.tangent_at(s);
        let wheelbase = if heavy { WHEELBASE_SHARE_HEAVY * length } else { WHEELBASE_SHARE * length };
        let id = self.next_id;
        self.next_id += 1;
        // The driver's draws, in this order.
        let time_gap = rng.random_range(TIME_GAP);
        let max_accel = if heavy { rng.random_range(MAX_ACCEL_HEAVY) } else { rng.random_range(MAX_ACCEL) };
        let comfortable_decel = if heavy { COMFORTABLE_DECEL_HEAVY } else { rng.random_range(COMFORTABLE_DECEL) };
        let min_gap = rng.random_range(MIN_GAP);
        let lateral_accel = if heavy { LATERAL_ACCEL_HEAVY } else { rng.random_range(LATERAL_ACCEL) };
        let politeness = rng.random_range(POLITENESS);
        let lane_change_duration = rng.random_range(LANE_CHANGE_DURATION);
        let route_seed = rng.random();
        Vehicle {
            id,
            body: Body { kind, length, width, wheelbase },
            kinematics: Kinematics {
                rear_axle: c - tan * (0.5 * wheelbase),
                heading: tan.y.atan2(tan.x),
                speed: v,
                accel: 0.0,
                steer: 0.0,
            },
            route: Route { lane, station: s, lateral: 0.0, previous: None, path: Vec::new(), exit_override: None, driveway_link: None },
            driver: Driver {
                speed_factor: if heavy { v_fac.min(1.0) * HEAVY_SPEED_FACTOR } else { v_fac },
                time_gap,
                max_accel,
                comfortable_decel,
                min_gap,
                lateral_accel,
                politeness,
                lane_change_duration,
                route_seed,
            },
            right_of_way: RightOfWay::default(),
            lane_change: None,
            temporary_stop: None,
            parked: false,
            ego: false,
            done: false,
            history: History {
                first_step: self.step,
                trace: Vec::new(),
                lane_changes: 0,
                stops: 0,
                was_stopped: v < STOPPED_SPEED,
                distance: 0.0,
            },
        }
    }

    /// Initial vehicles along every street, parked cars, the ego.
    pub(super) fn populate(&mut self, rng: &mut ChaCha8Rng) {
        self.populate_streets(rng);
        // Ego: the moving vehicle nearest the centre, not heavy.
        let net = self.net;
        if let Some(k) =
            (0..self.vehicles.len()).filter(|&k| matches!(self.vehicles[k].body.kind, BodyKind::Car | BodyKind::Suv)).min_by(|&a, &b| {
                let pa = self.net.lanes[self.vehicles[a].route.lane].path.point_at(self.vehicles[a].route.station);
                let pb = self.net.lanes[self.vehicles[b].route.lane].path.point_at(self.vehicles[b].route.station);
                pa.distance(net.center).total_cmp(&pb.distance(net.center))
            })
        {
            self.vehicles[k].ego = true;
        }
        self.park_cars(rng);
    }

    /// Initial moving vehicles: per lane of every direction, walking back from its end with
    /// exponential gaps (`density_per_lane_km` on average), at speeds that can follow and stop.
    fn populate_streets(&mut self, rng: &mut ChaCha8Rng) {
        let net = self.net;
        let mean_gap = if self.cfg.density_per_lane_km > 0.0 { 1000.0 / self.cfg.density_per_lane_km } else { f64::INFINITY };
        for d in &net.dirs {
            for idx in 0..d.n {
                let secs: Vec<usize> = d.sections.iter().map(|s| s[idx]).collect();
                let total: f64 = secs.iter().map(|&l| net.lanes[l].path.len).sum();
                // Distance from the direction's end, walking backwards.
                let mut back = POPULATE_FIRST_BACK + rng.random_range(0.0..mean_gap.min(POPULATE_FIRST_SPREAD));
                let mut v_ahead = f64::INFINITY;
                let mut gap_ahead = f64::INFINITY;
                while back < total - POPULATE_START_MARGIN && mean_gap.is_finite() {
                    // Locate lane and station.
                    let mut pos = total - back;
                    let mut lane = secs[0];
                    for &l in &secs {
                        let len = net.lanes[l].path.len;
                        if pos <= len {
                            lane = l;
                            break;
                        }
                        pos -= len;
                    }
                    let limit = net.lanes[lane].limit;
                    let mut v = limit * rng.random_range(POPULATE_SPEED_SHARE);
                    if !d.exit {
                        v = v.min((2.0 * B_PLAN * (back - POPULATE_STOP_MARGIN).max(0.0)).sqrt());
                    }
                    let mut veh = self.new_vehicle(rng, lane, pos.clamp(0.0, net.lanes[lane].path.len), 0.0);
                    if gap_ahead.is_finite() {
                        v = v.min(v_ahead + 1.0).min(((gap_ahead - veh.driver.min_gap) / veh.driver.time_gap).max(0.0));
                    }
                    veh.kinematics.speed = v.max(0.0);
                    veh.history.was_stopped = veh.kinematics.speed < STOPPED_SPEED;
                    let l_half = 0.5 * veh.body.length;
                    v_ahead = veh.kinematics.speed;
                    self.vehicles.push(veh);
                    let gap =
                        Exp::new(1.0 / (mean_gap - POPULATE_MIN_GAP).max(1.0)).map(|e| e.sample(rng)).unwrap_or(0.0) + POPULATE_MIN_GAP;
                    let step = gap + 2.0 * l_half;
                    gap_ahead = gap;
                    back += step.max(2.0 * l_half + POPULATE_MIN_CLEARANCE);
                }
            }
        }
    }

    /// Parked cars: each curb spot is taken with the probability that gives `parked_per_km`.
    fn park_cars(&mut self, rng: &mut ChaCha8Rng) {
        let net = self.net;
        let per_spot = (self.cfg.parked_per_km * PARK_PITCH / 1000.0).clamp(0.0, 1.0);
        for spot in &net.parking {
            if rng.random::<f64>() >= per_spot {
                continue;
            }
            let mut veh = self.new_vehicle(rng, 0, 0.0, 0.0);
            if veh.body.length > spot.max_len {
                veh.body.length = rng.random_range(CAR_LENGTH);
                veh.body.width = PARKED_CAR_WIDTH;
                veh.body.kind = BodyKind::Car;
            }
            let dir = DVec2::from_angle(spot.heading);
            veh.kinematics.heading = spot.heading;
            veh.kinematics.rear_axle = spot.pos - dir * (0.5 * veh.body.wheelbase);
            veh.parked = true;
            self.vehicles.push(veh);
        }
    }

    /// Border entries whose arrival is due (when the entry lane has room) and driveway entries.
    pub(super) fn spawn(&mut self, rng: &mut ChaCha8Rng) {
        self.spawn_border(rng);
        self.spawn_driveways(rng);
    }

    fn spawn_border(&mut self, rng: &mut ChaCha8Rng) {
        let net = self.net;
        let rate = self.cfg.inflow_per_lane_hour / 3600.0;
        for i in 0..net.entries.len() {
            if self.next_entry[i] > self.t {
                continue;
            }
            let lane = net.entries[i];
            let (free, v_lead) = match self.occupancy[lane].first() {
                Some(&(sj, j)) => {
                    let o = &self.vehicles[j as usize];
                    (sj - 0.5 * o.body.length, o.kinematics.speed)
                }
                None => (f64::INFINITY, f64::INFINITY),
            };
            let mut veh = self.new_vehicle(rng, lane, 0.0, 0.0);
            let s = 0.5 * veh.body.length + ENTRY_CLEARANCE;
            let gap = free - (s + 0.5 * veh.body.length);
            let v = (net.lanes[lane].limit * veh.driver.speed_factor * ENTRY_SPEED_SHARE)
                .min(v_lead + 1.0)
                .min(((gap - veh.driver.min_gap) / veh.driver.time_gap).max(0.0));
            if gap < veh.driver.min_gap + ENTRY_EXTRA_GAP || v < ENTRY_MIN_SPEED {
                self.next_id -= 1;
                continue; // retry next step
            }
            let p = &net.lanes[lane].path;
            let c = p.point_at(s);
            let tan = p.tangent_at(s);
            veh.route.station = s;
            veh.kinematics.rear_axle = c - tan * (0.5 * veh.body.wheelbase);
            veh.kinematics.speed = v;
            veh.history.was_stopped = false;
            self.vehicles.push(veh);
            self.occupy_sorted(lane, s, self.vehicles.len() - 1);
            self.next_entry[i] = self.draw_arrival(rng, rate);
        }
    }

    fn spawn_driveways(&mut self, rng: &mut ChaCha8Rng) {
        let net = self.net;
        let dw_rate = self.cfg.driveway_entries_per_min / 60.0;
        for i in 0..net.driveways.len() {
            if self.next_driveway_entry[i] > self.t {
                continue;
            }
            let dw = &net.driveways[i];
            if !self.occupancy[dw.lane].is_empty() || dw.links.is_empty() {
                continue;
            }
            let mut veh = self.new_vehicle(rng, dw.lane, 0.0, 0.0);
            if matches!(veh.body.kind, BodyKind::Bus | BodyKind::Truck) {
                (veh.body.length, veh.body.width, veh.body.wheelbase) = DRIVEWAY_CAR;
                veh.body.kind = BodyKind::Car;
            }
            let s = 0.5 * veh.body.length + DRIVEWAY_CLEARANCE;
            let p = &net.lanes[dw.lane].path;
            let c = p.point_at(s);
            let tan = p.tangent_at(s);
            veh.route.station = s;
            veh.kinematics.rear_axle = c - tan * (0.5 * veh.body.wheelbase);
            veh.kinematics.heading = tan.y.atan2(tan.x);
            // Half cut across to the far side (the paper's first case study), half turn right.
            let pick = if dw.links.len() > 1 && rng.random::<f64>() < DRIVEWAY_CUT_ACROSS_SHARE { 1 } else { 0 };
            veh.route.driveway_link = Some(dw.links[pick].0);
            veh.history.was_stopped = true;
            self.vehicles.push(veh);
            self.occupy_sorted(dw.lane, s, self.vehicles.len() - 1);
            if self.recording() {
                self.stats.driveway_entries += 1;
            }
            self.next_driveway_entry[i] = self.draw_arrival(rng, dw_rate);
        }
    }
}

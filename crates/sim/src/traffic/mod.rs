//! Vehicles: IDM car following, MOBIL lane changes, right-of-way at intersections and driveways,
//! curve speeds, temporary stops, parked cars — moved by a kinematic bicycle model steered by pure pursuit.
//!
//! [`Traffic::step_once`] runs the behaviour modules in this order every 10 Hz control step:
//!
//! 1. [`occupancy`]: which vehicles cover which lanes (leaders, followers, claims).
//! 2. [`spawn`]: border inflow and driveway entries (also the initial population and parked cars).
//! 3. [`routing`]: each vehicle's planned lanes and the next controlled stop line on them.
//! 4. [`right_of_way`]: grants at signals, stop signs, two-way stops and driveway curbs.
//! 5. [`idm`]: car following towards the nearest leader, stop line or stop point, at a desired
//!    speed from limits and curves.
//! 6. [`mobil`]: discretionary and mandatory lane changes; [`stops`]: temporary in-lane stops.
//! 7. [`kinematics`]: jerk-limited acceleration, pure pursuit and the bicycle model at 20 Hz.

use glam::DVec2;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::TrafficConfig;
use crate::network::Network;

/// Per-scene traffic counters (over the recorded window).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneStats {
    /// Vehicles that moved in the window (not parked).
    pub moving_vehicles: usize,
    /// Parked vehicles.
    pub parked_vehicles: usize,
    /// Distance driven by all vehicles in the window, km.
    pub vehicle_km: f64,
    /// Lane changes started in the window.
    pub lane_changes: usize,
    /// Transitions from moving to stopped (< 0.3 m/s) in the window.
    pub stops: usize,
    /// Intersection manoeuvres started in the window: straight, left, right.
    pub turns: [usize; 3],
    /// Vehicles entering from driveways in the window (off-street entries).
    pub driveway_entries: usize,
    /// Temporary in-lane stops (double parking) started in the window.
    pub temporary_stops: usize,
    /// Sum and count of bumper gaps to the leader (when one is within 60 m), m, sampled at 10 Hz.
    pub gap_sum: f64,
    /// Number of gap samples.
    pub gap_count: usize,
    /// Street lane length of the map, km.
    pub lane_km: f64,
}

mod idm;
mod kinematics;
mod mobil;
mod occupancy;
mod right_of_way;
mod routing;
mod spawn;
mod stops;
mod vehicle;

pub(crate) use vehicle::Vehicle;

/// Control step (the 10 Hz output grid), s.
pub(crate) const DT: f64 = 0.1;
/// How far ahead along its path a vehicle looks for leaders and stop lines, m.
const LOOK: f64 = 90.0;
/// Below this speed a vehicle counts as stopped (stop counters, stop lines), m/s.
const STOPPED_SPEED: f64 = 0.3;
/// Comfortable deceleration used for curve and stop-line planning, m/s².
const B_PLAN: f64 = 1.6;

/// One recorded true state at a 10 Hz step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TrueRec {
    pub pos: DVec2,
    pub heading: f64,
    pub v: f64,
    pub a: f64,
    pub yaw_rate: f64,
}

/// The stop line a vehicle heads for within [`LOOK`]: (lane ending at it, next lane on the
/// path, distance from the front bumper to the line).
type Head = Option<(usize, usize, f64)>;

/// The traffic of one scene on a network.
pub(crate) struct Traffic<'n> {
    pub net: &'n Network,
    cfg: TrafficConfig,
    pub vehicles: Vec<Vehicle>,
    next_id: u64,
    /// Per lane, the vehicles covering it: (station, vehicle index), sorted by station.
    occupancy: Vec<Vec<(f64, u32)>>,
    /// Lanes with a non-empty occupancy list (cleared at every rebuild).
    touched: Vec<usize>,
    /// Per connector or driveway link: vehicles granted or on it.
    reserved: Vec<u16>,
    /// Per connector or driveway link: trucks and buses granted or on it.
    reserved_heavy: Vec<u16>,
    /// Scratch: connectors whose priority movements may not claim this step (two-way-stop fairness).
    held: Vec<bool>,
    /// Per entry lane, the time of the next border arrival, s.
    next_entry: Vec<f64>,
    /// Per driveway, the time of the next driveway entry, s.
    next_driveway_entry: Vec<f64>,
    /// Simulation time, s.
    pub t: f64,
    /// 10 Hz steps done.
    pub step: usize,
    pub stats: SceneStats,
    /// First step whose events count in `stats` (the end of the warm-up).
    pub record_from: usize,
    /// Bicycle-model substeps per control step.
    substeps: usize,
}

impl<'n> Traffic<'n> {
    /// The traffic at time 0: arrival clocks, initial vehicles, parked cars, the ego.
    pub fn new(net: &'n Network, cfg: &TrafficConfig, rng: &mut ChaCha8Rng) -> Self {
        let n = net.lanes.len();
        let mut t = Self {
            net,
            cfg: cfg.clone(),
            vehicles: Vec::new(),
            next_id: 1,
            occupancy: vec![Vec::new(); n],
            touched: Vec::new(),
            reserved: vec![0; n],
            reserved_heavy: vec![0; n],
            held: vec![false; n],
            next_entry: Vec::new(),
            next_driveway_entry: Vec::new(),
            t: 0.0,
            step: 0,
            stats: SceneStats::default(),
            record_from: 0,
            substeps: cfg.substeps.max(1) as usize,
        };
        let entry_rate = cfg.inflow_per_lane_hour / 3600.0;
        t.next_entry = net.entries.iter().map(|_| t.draw_arrival(rng, entry_rate)).collect();
        let dw_rate = cfg.driveway_entries_per_min / 60.0;
        t.next_driveway_entry = net.driveways.iter().map(|_| t.draw_arrival(rng, dw_rate)).collect();
        t.populate(rng);
        t
    }

    /// One 10 Hz control step: spawn, occupancy, right of way, car following and lane changes,
    /// then the bicycle-model substeps and the true-state record.
    #[allow(clippy::needless_range_loop)] // vehicles are addressed by index while `self` is borrowed mutably
    pub fn step_once(&mut self, rng: &mut ChaCha8Rng) {
        self.build_occupancy();
        // Spawned vehicles enter the occupancy at the next step (each entry spawns at most one per step).
        self.spawn(rng);
        let n = self.vehicles.len();
        let (heads, approach_ttc) = self.plan_paths(n);
        self.grant_right_of_way(&heads, &approach_ttc);
        let acc = self.longitudinal(&heads);
        for k in 0..n {
            if !self.vehicles[k].active() {
                continue;
            }
            if (self.step as u64 + self.vehicles[k].id).is_multiple_of(mobil::EVERY_STEPS) {
                self.maybe_change_lane(k, acc[k]);
            }
            self.maybe_temporary_stop(k, rng);
        }
        self.move_vehicles(&acc);
        self.t += DT;
        self.step += 1;
        for k in 0..n {
            let rec = self.record(k);
            let v = &mut self.vehicles[k];
            if !v.done {
                v.history.trace.push(rec);
            }
        }
    }

    /// Whether events of this step count in `stats` (past the warm-up).
    fn recording(&self) -> bool {
        self.step >= self.record_from
    }

    fn lane_len(&self, l: usize) -> f64 {
        self.net.lanes[l].path.len
    }

    /// Centre of vehicle `k`'s box.
    pub fn center(&self, k: usize) -> DVec2 {
        self.vehicles[k].center()
    }

    /// The true state of vehicle `k` now.
    fn record(&self, k: usize) -> TrueRec {
        let v = &self.vehicles[k];
        let kin = &v.kinematics;
        let yaw_rate = kin.speed * kin.steer.tan() / v.body.wheelbase;
        TrueRec { pos: self.center(k), heading: kin.heading, v: kin.speed, a: kin.accel, yaw_rate }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use actorcast_scene::OrientedRect;
    use rand::SeedableRng;

    fn rect(t: &Traffic, k: usize) -> OrientedRect {
        let v = &t.vehicles[k];
        OrientedRect {
            center: t.center(k),
            heading: v.kinematics.heading,
            half_length: 0.5 * v.body.length - 0.025,
            half_width: 0.5 * v.body.width - 0.025,
        }
    }

    fn overlap(a: &OrientedRect, b: &OrientedRect) -> bool {
        let axes = [
            DVec2::from_angle(a.heading),
            DVec2::from_angle(a.heading).perp(),
            DVec2::from_angle(b.heading),
            DVec2::from_angle(b.heading).perp(),
        ];
        let (ca, cb) = (a.corners(), b.corners());
        axes.iter().all(|ax| {
            let (amin, amax) = ca.iter().map(|c| c.dot(*ax)).fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x), h.max(x)));
            let (bmin, bmax) = cb.iter().map(|c| c.dot(*ax)).fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x), h.max(x)));
            amin <= bmax && bmin <= amax
        })
    }

    fn describe(t: &Traffic, k: usize) -> String {
        let v = &t.vehicles[k];
        let (route, kin) = (&v.route, &v.kinematics);
        format!(
            "id {} {:?} lane {} {:?} s {:.1}/{:.1} v {:.1} a {:.1} grant {:?} lc {:?} prev {:?} parked {} path {:?}",
            v.id,
            v.body.kind,
            route.lane,
            t.net.lanes[route.lane].role,
            route.station,
            t.net.lanes[route.lane].path.len,
            kin.speed,
            kin.accel,
            v.right_of_way.grant,
            v.lane_change.map(|l| l.from_lane),
            route.previous,
            v.parked,
            route.path
        )
    }

    /// Diagnostic twin of the realism test with the vehicles' internal state printed for every
    /// overlapping pair (`SIM_DEBUG_SEED`, `SIM_DEBUG_FIRST`, `SIM_DEBUG_SCENES` pick the scenes).
    #[test]
    #[ignore]
    fn internal_overlap_scan() {
        let cfg = SimConfig::default();
        let mut first = 0;
        let seed: u64 = std::env::var("SIM_DEBUG_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(7);
        let scenes: u64 = std::env::var("SIM_DEBUG_SCENES").ok().and_then(|s| s.parse().ok()).unwrap_or(20);
        let first_scene: u64 = std::env::var("SIM_DEBUG_FIRST").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
        for scene in first_scene..scenes {
            // The same streams as `World`.
            let mut mrng = ChaCha8Rng::seed_from_u64(seed);
            mrng.set_stream(((scene / 4) << 1) | 1);
            let net = loop {
                if let Ok(n) = crate::network::generate(&cfg.map, &mut mrng) {
                    break n;
                }
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(scene << 1);
            let mut tr = Traffic::new(&net, &cfg.traffic, &mut rng);
            let mut seen = std::collections::HashSet::new();
            for _ in 0..260 {
                tr.step_once(&mut rng);
                let live: Vec<usize> = (0..tr.vehicles.len()).filter(|&k| !tr.vehicles[k].done).collect();
                for (x, &i) in live.iter().enumerate() {
                    for &j in &live[x + 1..] {
                        let (a, b) = (rect(&tr, i), rect(&tr, j));
                        if a.center.distance(b.center) < 15.0 && overlap(&a, &b) && seen.insert((i, j)) {
                            first += 1;
                            if first < 25 {
                                println!("scene {scene} t {:.1}\n  {}\n  {}", tr.t, describe(&tr, i), describe(&tr, j));
                            }
                        }
                    }
                }
            }
        }
        println!("{first} overlapping pairs");
        assert_eq!(first, 0, "overlapping vehicle pairs (see the printed states)");
    }
}

//! Vehicles: IDM car following, MOBIL lane changes, right-of-way at intersections and driveways,
//! curve speeds, temporary stops, parked cars — moved by a kinematic bicycle model steered by pure pursuit.

use glam::DVec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};

use crate::config::TrafficConfig;
use crate::geom::smoothstep;
use crate::network::{Aspect, EndControl, Network, Role, Turn};
use crate::world::SceneStats;

/// Control step (the 10 Hz output grid).
pub(crate) const DT: f64 = 0.1;
/// Hard braking limit, m/s² (the realism bound is 4).
const A_MIN: f64 = -4.0;
/// Jerk limits, m/s³.
const JERK_UP: f64 = 5.0;
const JERK_DOWN: f64 = 10.0;
const MAX_STEER: f64 = 0.7;
const STEER_RATE: f64 = 0.8;
/// Comfortable deceleration used for curve and stop-line planning, m/s².
const B_PLAN: f64 = 1.6;
const LOOK: f64 = 90.0;

/// Vehicle body type (the size mix).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Body {
    Car,
    Suv,
    Van,
    Truck,
    Bus,
}

/// One recorded true state at a 10 Hz step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TrueRec {
    pub pos: DVec2,
    pub heading: f64,
    pub v: f64,
    pub a: f64,
    pub yaw_rate: f64,
}

#[derive(Debug, Clone, Copy)]
struct LaneChange {
    from: usize,
    from_idx: usize,
    t0: f64,
    dur: f64,
    e0: f64,
}

#[derive(Debug, Clone, Copy)]
struct Hazard {
    lane: usize,
    s: f64,
    dur: f64,
    until: Option<f64>,
}

impl Veh {
    fn is_heavy(&self) -> bool {
        matches!(self.body, Body::Truck | Body::Bus)
    }
}

pub(crate) struct Veh {
    pub id: u64,
    pub body: Body,
    pub len: f64,
    pub wid: f64,
    wb: f64,
    rear: DVec2,
    pub heading: f64,
    pub v: f64,
    pub a: f64,
    steer: f64,
    pub lane: usize,
    pub s: f64,
    /// Lateral offset of the box centre from the current lane's centerline, m (left positive).
    lat: f64,
    prev: Option<usize>,
    lc: Option<LaneChange>,
    // driver
    v_fac: f64,
    t_gap: f64,
    a_max: f64,
    b_comf: f64,
    s0: f64,
    a_lat: f64,
    polite: f64,
    lc_dur: f64,
    seed: u64,
    override_exit: Option<(usize, usize)>,
    dw_link: Option<usize>,
    pub grant: Option<usize>,
    stop_since: Option<f64>,
    hazard: Option<Hazard>,
    pub parked: bool,
    pub ego: bool,
    pub done: bool,
    /// 10 Hz step (of the full timeline, warm-up included) of `trace[0]`.
    pub first_step: usize,
    pub trace: Vec<TrueRec>,
    pub lane_changes: u32,
    pub stops: u32,
    was_stopped: bool,
    pub dist: f64,
    path: Vec<usize>,
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

pub(crate) struct Traffic<'n> {
    pub net: &'n Network,
    cfg: TrafficConfig,
    pub vehs: Vec<Veh>,
    next_id: u64,
    occ: Vec<Vec<(f64, u32)>>,
    touched: Vec<usize>,
    reserved: Vec<u16>,
    reserved_heavy: Vec<u16>,
    held: Vec<bool>,
    entry_next: Vec<f64>,
    dw_next: Vec<f64>,
    pub t: f64,
    pub step: usize,
    pub stats: SceneStats,
    pub record_from: usize,
    substeps: usize,
}

/// Gap-free IDM acceleration.
fn idm(v: f64, v0: f64, a_max: f64, b: f64, s0: f64, t_gap: f64, lead: Option<(f64, f64)>) -> f64 {
    let v0 = v0.max(0.1);
    let free = if v <= v0 { a_max * (1.0 - (v / v0).powi(4)) } else { (a_max * (1.0 - (v / v0).powi(4))).max(-b) };
    match lead {
        None => free,
        Some((gap, vl)) => {
            let dv = v - vl;
            let s_star = s0 + (v * t_gap + v * dv / (2.0 * (a_max * b).sqrt())).max(0.0);
            let g = gap.max(0.05);
            free - a_max * (s_star / g).powi(2)
        }
    }
}

impl<'n> Traffic<'n> {
    pub fn new(net: &'n Network, cfg: &TrafficConfig, rng: &mut ChaCha8Rng) -> Self {
        let n = net.lanes.len();
        let mut t = Self {
            net,
            cfg: cfg.clone(),
            vehs: Vec::new(),
            next_id: 1,
            occ: vec![Vec::new(); n],
            touched: Vec::new(),
            reserved: vec![0; n],
            reserved_heavy: vec![0; n],
            held: vec![false; n],
            entry_next: Vec::new(),
            dw_next: Vec::new(),
            t: 0.0,
            step: 0,
            stats: SceneStats::default(),
            record_from: 0,
            substeps: cfg.substeps.max(1) as usize,
        };
        let entry_rate = cfg.inflow_per_lane_hour / 3600.0;
        t.entry_next = net.entries.iter().map(|_| t.draw_arrival(rng, entry_rate)).collect();
        let dw_rate = cfg.driveway_entries_per_min / 60.0;
        t.dw_next = net.driveways.iter().map(|_| t.draw_arrival(rng, dw_rate)).collect();
        t.populate(rng);
        t
    }

    fn draw_arrival(&self, rng: &mut ChaCha8Rng, rate: f64) -> f64 {
        if rate <= 0.0 {
            return f64::INFINITY;
        }
        match Exp::new(rate) {
            Ok(e) => self.t + e.sample(rng),
            Err(_) => f64::INFINITY,
        }
    }

    fn new_vehicle(&mut self, rng: &mut ChaCha8Rng, lane: usize, s: f64, v: f64) -> Veh {
        let x: f64 = rng.random();
        let (body, len, wid) = if x < 0.55 {
            (Body::Car, rng.random_range(4.2..4.9), rng.random_range(1.75..1.9))
        } else if x < 0.8 {
            (Body::Suv, rng.random_range(4.7..5.2), rng.random_range(1.9..2.05))
        } else if x < 0.91 {
            (Body::Van, rng.random_range(5.1..6.0), rng.random_range(1.95..2.1))
        } else if x < 0.97 {
            (Body::Truck, rng.random_range(7.0..9.5), rng.random_range(2.3..2.5))
        } else {
            (Body::Bus, rng.random_range(10.5..12.2), 2.55)
        };
        let heavy = matches!(body, Body::Truck | Body::Bus);
        let sd = self.cfg.speed_factor_sd;
        let v_fac = Normal::new(1.0, sd.max(1e-9)).map(|d| d.sample(rng)).unwrap_or(1.0).clamp(1.0 - 2.5 * sd, 1.0 + 2.5 * sd);
        let p = &self.net.lanes[lane].path;
        let c = p.point_at(s);
        let tan = p.tangent_at(s);
        let wb = if heavy { 0.55 * len } else { 0.6 * len };
        let id = self.next_id;
        self.next_id += 1;
        Veh {
            id,
            body,
            len,
            wid,
            wb,
            rear: c - tan * (0.5 * wb),
            heading: tan.y.atan2(tan.x),
            v,
            a: 0.0,
            steer: 0.0,
            lane,
            s,
            lat: 0.0,
            prev: None,
            lc: None,
            v_fac: if heavy { v_fac.min(1.0) * 0.92 } else { v_fac },
            t_gap: rng.random_range(1.0..1.8),
            a_max: if heavy { rng.random_range(0.8..1.2) } else { rng.random_range(1.2..2.2) },
            b_comf: if heavy { 1.5 } else { rng.random_range(1.6..2.4) },
            s0: rng.random_range(1.6..2.6),
            a_lat: if heavy { 1.6 } else { rng.random_range(1.8..2.8) },
            polite: rng.random_range(0.1..0.5),
            lc_dur: rng.random_range(3.0..5.0),
            seed: rng.random(),
            override_exit: None,
            dw_link: None,
            grant: None,
            stop_since: None,
            hazard: None,
            parked: false,
            ego: false,
            done: false,
            first_step: self.step,
            trace: Vec::new(),
            lane_changes: 0,
            stops: 0,
            was_stopped: v < 0.3,
            dist: 0.0,
            path: Vec::new(),
        }
    }

    /// Initial vehicles along every street, parked cars, the ego.
    fn populate(&mut self, rng: &mut ChaCha8Rng) {
        let net = self.net;
        let mean_gap = if self.cfg.density_per_lane_km > 0.0 { 1000.0 / self.cfg.density_per_lane_km } else { f64::INFINITY };
        for (di, d) in net.dirs.iter().enumerate() {
            for idx in 0..d.n {
                let secs: Vec<usize> = d.sections.iter().map(|s| s[idx]).collect();
                let total: f64 = secs.iter().map(|&l| net.lanes[l].path.len).sum();
                // Distance from the direction's end, walking backwards.
                let mut back = 12.0 + rng.random_range(0.0..mean_gap.min(60.0));
                let mut v_ahead = f64::INFINITY;
                let mut gap_ahead = f64::INFINITY;
                while back < total - 6.0 && mean_gap.is_finite() {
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
                    let mut v = limit * rng.random_range(0.5..0.9);
                    if !d.exit {
                        v = v.min((2.0 * B_PLAN * (back - 10.0).max(0.0)).sqrt());
                    }
                    let mut veh = self.new_vehicle(rng, lane, pos.clamp(0.0, net.lanes[lane].path.len), 0.0);
                    if gap_ahead.is_finite() {
                        v = v.min(v_ahead + 1.0).min(((gap_ahead - veh.s0) / veh.t_gap).max(0.0));
                    }
                    veh.v = v.max(0.0);
                    veh.was_stopped = veh.v < 0.3;
                    let l_half = 0.5 * veh.len;
                    v_ahead = veh.v;
                    self.vehs.push(veh);
                    let gap = Exp::new(1.0 / (mean_gap - 8.0).max(1.0)).map(|e| e.sample(rng)).unwrap_or(0.0) + 8.0;
                    let step = gap + 2.0 * l_half;
                    gap_ahead = gap;
                    back += step.max(2.0 * l_half + 3.0);
                }
                let _ = di;
            }
        }
        // Ego: the moving vehicle nearest the centre, not heavy.
        if let Some(k) = (0..self.vehs.len()).filter(|&k| matches!(self.vehs[k].body, Body::Car | Body::Suv)).min_by(|&a, &b| {
            let pa = self.net.lanes[self.vehs[a].lane].path.point_at(self.vehs[a].s);
            let pb = self.net.lanes[self.vehs[b].lane].path.point_at(self.vehs[b].s);
            pa.distance(net.center).total_cmp(&pb.distance(net.center))
        }) {
            self.vehs[k].ego = true;
        }
        // Parked cars.
        let per_spot = (self.cfg.parked_per_km * 6.6 / 1000.0).clamp(0.0, 1.0);
        for spot in &net.parking {
            if rng.random::<f64>() >= per_spot {
                continue;
            }
            let mut veh = self.new_vehicle(rng, 0, 0.0, 0.0);
            if veh.len > spot.max_len {
                veh.len = rng.random_range(4.2..4.9);
                veh.wid = 1.85;
                veh.body = Body::Car;
            }
            let dir = DVec2::from_angle(spot.heading);
            veh.heading = spot.heading;
            veh.rear = spot.pos - dir * (0.5 * veh.wb);
            veh.parked = true;
            self.vehs.push(veh);
        }
    }

    fn lane_len(&self, l: usize) -> f64 {
        self.net.lanes[l].path.len
    }

    /// The exit (out direction) vehicle `k` takes at the end of direction `dir`.
    fn exit_of(&self, k: usize, dir: usize) -> Option<usize> {
        let v = &self.vehs[k];
        if let Some((d, o)) = v.override_exit
            && d == dir
        {
            return Some(o);
        }
        let exits = &self.net.dirs[dir].exits;
        if exits.is_empty() {
            return None;
        }
        let heavy = matches!(v.body, Body::Truck | Body::Bus);
        let weight = |t: Turn, out: usize| {
            let base = match t {
                Turn::Straight => 0.26,
                Turn::Left | Turn::Right if heavy => 0.0,
                Turn::Left | Turn::Right => 0.37,
            };
            if v.ego && self.net.dirs[out].exit { 0.0 } else { base }
        };
        let total: f64 = exits.iter().map(|e| weight(e.0, e.1)).sum();
        let mut x = unit(splitmix(v.seed ^ (dir as u64).wrapping_mul(0x1234_5678_9abc))) * total;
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
    fn wanted_idx(&self, k: usize, dir: usize) -> Vec<usize> {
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
                let succ = &l.succ;
                let leaves_map = |c: &usize| {
                    net.lanes[*c].succ.first().is_some_and(|&to| matches!(net.lanes[to].role, Role::Road { dir, .. } if net.dirs[dir].exit))
                };
                if self.vehs[k].ego
                    && let Some(&c) = succ.iter().find(|c| !leaves_map(c))
                {
                    return Some(c);
                }
                (!succ.is_empty()).then(|| succ[(self.vehs[k].seed % succ.len() as u64) as usize])
            }
            Role::Connector { .. } | Role::DrivewayLink { .. } => l.succ.first().copied(),
            Role::Driveway { .. } => self.vehs[k].dw_link.or_else(|| l.succ.first().copied()),
        }
    }

    fn build_path(&self, k: usize) -> Vec<usize> {
        let mut path = vec![self.vehs[k].lane];
        let mut d = self.lane_len(self.vehs[k].lane) - self.vehs[k].s;
        while d < LOOK + 20.0 && path.len() < 8 {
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

    fn occupy(&mut self, lane: usize, s: f64, k: usize) {
        if self.occ[lane].is_empty() {
            self.touched.push(lane);
        }
        self.occ[lane].push((s, k as u32));
    }

    /// Adds a vehicle to an already sorted occupancy list (spawns between rebuilds).
    fn occupy_sorted(&mut self, lane: usize, s: f64, k: usize) {
        if self.occ[lane].is_empty() {
            self.touched.push(lane);
        }
        let at = self.occ[lane].partition_point(|x| x.0 <= s);
        self.occ[lane].insert(at, (s, k as u32));
    }

    fn build_occupancy(&mut self) {
        for &l in &self.touched {
            self.occ[l].clear();
        }
        self.touched.clear();
        self.reserved.iter_mut().for_each(|r| *r = 0);
        self.reserved_heavy.iter_mut().for_each(|r| *r = 0);
        for k in 0..self.vehs.len() {
            let v = &self.vehs[k];
            if v.parked || v.done {
                continue;
            }
            let (lane, s, half) = (v.lane, v.s, 0.5 * v.len);
            let prev = v.prev;
            let lc = v.lc;
            let grant = v.grant;
            self.occupy(lane, s, k);
            if let Some(p) = prev
                && s - half < 0.0
            {
                let pl = self.lane_len(p);
                self.occupy(p, pl + s, k);
            }
            if let Some(lc) = lc {
                let f = s * self.lane_len(lc.from) / self.lane_len(lane).max(1e-6);
                self.occupy(lc.from, f, k);
            }
            let heavy = u16::from(self.vehs[k].is_heavy());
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
                let pos = self.center(k);
                let reach = 0.5 * self.vehs[k].len;
                // A merging vehicle counts as already in its target lane, just before its start.
                if let Some(&target) = self.net.lanes[lane].succ.first() {
                    self.occupy(target, s - self.lane_len(lane), k);
                }
                if let Some((_, cross)) = self.net.driveways[dw].links.iter().find(|x| x.0 == lane) {
                    for &(cl, st) in cross.iter().filter(|c| Some(&c.0) != self.net.lanes[lane].succ.first()) {
                        let (ps, lat) = self.net.lanes[cl].path.project_near(pos, st, 12.0);
                        // The driveway lies right of the crossed lanes (lat < 0): claim until the
                        // vehicle is clear on their far side.
                        if lat < 1.75 + reach + 0.5 {
                            self.occupy(cl, ps, k);
                        }
                    }
                }
            }
        }
        for &l in &self.touched {
            self.occ[l].sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
    }

    pub fn center(&self, k: usize) -> DVec2 {
        let v = &self.vehs[k];
        v.rear + DVec2::from_angle(v.heading) * (0.5 * v.wb)
    }

    /// Nearest leader along `path` from station `s` on `path[0]`: (bumper gap, leader speed, leader index).
    fn leader_on(&self, k: usize, path: &[usize], s: f64, max: f64) -> Option<(f64, f64, usize)> {
        let me = &self.vehs[k];
        let mut base = -s;
        for (i, &l) in path.iter().enumerate() {
            let list = &self.occ[l];
            let from = if i == 0 { list.partition_point(|x| x.0 <= s) } else { 0 };
            if let Some(&(sj, j)) = list[from..].iter().find(|x| x.1 as usize != k) {
                let o = &self.vehs[j as usize];
                let gap = base + sj - 0.5 * (me.len + o.len);
                return Some((gap, o.v.max(0.0), j as usize));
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
    fn approaching(&self, lane: usize, s: f64, window: f64, out: &mut Vec<(f64, f64)>, depth: usize) {
        for &(sj, j) in &self.occ[lane] {
            if sj <= s + 12.0 && sj >= s - window {
                out.push((s - sj, self.vehs[j as usize].v));
            }
        }
        if s < window && depth < 4 {
            for &p in &self.net.lanes[lane].pred {
                self.approaching(p, s + self.lane_len(p), window, out, depth + 1);
            }
        }
    }

    /// One 10 Hz control step: spawn, occupancy, right of way, car following and lane changes,
    /// then the bicycle-model substeps and the true-state record.
    #[allow(clippy::needless_range_loop)] // vehicles are addressed by index while `self` is borrowed mutably
    pub fn step_once(&mut self, rng: &mut ChaCha8Rng) {
        self.build_occupancy();
        // Spawned vehicles enter the occupancy at the next step (each entry spawns at most one per step).
        self.spawn(rng);
        let n = self.vehs.len();
        // (a) paths and heads
        let mut heads: Vec<Option<(usize, usize, f64)>> = vec![None; n]; // (stop lane, next lane, distance to line)
        let mut approach_ttc = vec![f64::INFINITY; self.net.lanes.len()];
        for k in 0..n {
            if self.vehs[k].parked || self.vehs[k].done {
                continue;
            }
            let path = self.build_path(k);
            let s = self.vehs[k].s;
            let mut base = -s;
            for (i, &l) in path.iter().enumerate() {
                let lane = &self.net.lanes[l];
                let list = &self.occ[l];
                let from = if i == 0 { list.partition_point(|x| x.0 <= s) } else { 0 };
                let blocked = list[from..].iter().any(|x| x.1 as usize != k && (x.0 < lane.path.len));
                base += lane.path.len;
                if blocked {
                    break;
                }
                if matches!(lane.end, EndControl::Node(_) | EndControl::Driveway(_)) {
                    if let Some(&next) = path.get(i + 1) {
                        let dist = base - 0.5 * self.vehs[k].len;
                        heads[k] = Some((l, next, dist));
                        let v = self.vehs[k].v;
                        if v > 1.0 {
                            approach_ttc[next] = approach_ttc[next].min(dist / v);
                        }
                    }
                    break;
                }
                if base > LOOK {
                    break;
                }
            }
            self.vehs[k].path = path;
        }
        // (b) grants
        let mut reqs: Vec<(f64, usize)> = Vec::new();
        for k in 0..n {
            let Some((stop_lane, next, dist)) = heads[k] else { continue };
            let v = &self.vehs[k];
            if v.grant == Some(next) {
                continue;
            }
            let stopped_at_line = v.v < 0.3 && dist < 3.5;
            match self.net.lanes[stop_lane].end {
                EndControl::Node(node) => {
                    if let Some(sig) = &self.net.nodes[node].signal {
                        let phase = match self.net.lanes[stop_lane].role {
                            Role::Road { dir, .. } => self.net.dirs[dir].phase,
                            _ => 0,
                        };
                        let (asp, _) = sig.aspect(phase, self.t);
                        let ok = match asp {
                            Aspect::Green => dist < v.v * v.v / 4.0 + 25.0,
                            Aspect::Amber => v.v * v.v / (2.0 * 3.0) > dist - 0.5 && v.v > 2.0,
                            Aspect::Red => false,
                        };
                        if ok {
                            reqs.push((self.t + dist / v.v.max(1.0), k));
                        }
                    } else if matches!(self.net.lanes[stop_lane].role, Role::Road { dir, .. } if self.net.dirs[dir].major) {
                        // Priority street of a two-way stop: no stop, claim the conflict zone in time.
                        if dist < v.v * v.v / 4.0 + 15.0 {
                            reqs.push((self.t + dist / v.v.max(1.0), k));
                        }
                    } else if stopped_at_line {
                        let since = *self.vehs[k].stop_since.get_or_insert(self.t);
                        if self.t - since >= 0.8 {
                            reqs.push((since, k));
                        }
                    }
                }
                EndControl::Driveway(_) if stopped_at_line => {
                    let since = *self.vehs[k].stop_since.get_or_insert(self.t);
                    if self.t - since >= 1.0 {
                        reqs.push((since, k));
                    }
                }
                _ => {}
            }
        }
        reqs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // Fairness at two-way stops: a minor-street vehicle that has waited 10 s makes the
        // conflicting priority movements stop (no new claims) until it has gone.
        let mut held = std::mem::take(&mut self.held);
        held.iter_mut().for_each(|h| *h = false);
        for &(since, k) in &reqs {
            let Some((stop_lane, next, _)) = heads[k] else { continue };
            if self.vehs[k].stop_since.is_some() && self.t - since > 10.0 && matches!(self.net.lanes[stop_lane].end, EndControl::Node(_)) {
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
            if self.can_grant(k, stop_lane, next, &approach_ttc) {
                self.vehs[k].grant = Some(next);
                self.vehs[k].stop_since = None;
                self.reserved[next] += 1;
                self.reserved_heavy[next] += u16::from(self.vehs[k].is_heavy());
            }
        }
        // (c) longitudinal control and (d) lane changes
        let mut acc = vec![0.0; n];
        for k in 0..n {
            if self.vehs[k].parked || self.vehs[k].done {
                continue;
            }
            let (a, gap) = self.accel(k, heads[k]);
            acc[k] = a;
            if self.step >= self.record_from {
                self.stats.vehicle_km += self.vehs[k].v * DT / 1000.0;
                if let Some(g) = gap {
                    self.stats.gap_sum += g;
                    self.stats.gap_count += 1;
                }
            }
        }
        for k in 0..n {
            if self.vehs[k].parked || self.vehs[k].done {
                continue;
            }
            if (self.step as u64 + self.vehs[k].id).is_multiple_of(5) {
                self.maybe_change_lane(k, acc[k]);
            }
            self.maybe_hazard(k, rng);
        }
        // (e) physics
        let dtp = DT / self.substeps as f64;
        for k in 0..n {
            if self.vehs[k].parked || self.vehs[k].done {
                continue;
            }
            let v = &mut self.vehs[k];
            let mut target = acc[k].clamp(A_MIN, v.a_max);
            // Smooth stop: never brake harder than needed to reach zero in ~0.6 s near standstill.
            if target < 0.0 && v.v < 2.0 {
                target = target.max(-(v.v / 0.6)).min(0.0);
            }
            let da = (target - v.a).clamp(-JERK_DOWN * DT, JERK_UP * DT);
            v.a += da;
            if v.v <= 0.02 && v.a <= 0.0 {
                v.a = 0.0;
            }
            for _ in 0..self.substeps {
                self.integrate(k, dtp);
                if self.vehs[k].done {
                    break;
                }
            }
            let v = &mut self.vehs[k];
            let stopped = v.v < 0.3;
            if stopped && !v.was_stopped {
                v.stops += 1;
                if self.step >= self.record_from {
                    self.stats.stops += 1;
                }
            }
            v.was_stopped = stopped;
        }
        self.t += DT;
        self.step += 1;
        self.held = held;
        for k in 0..n {
            let rec = self.record(k);
            let v = &mut self.vehs[k];
            if !v.done {
                v.trace.push(rec);
            }
        }
    }

    fn recording(&self) -> bool {
        self.step >= self.record_from
    }

    fn record(&self, k: usize) -> TrueRec {
        let v = &self.vehs[k];
        let yaw_rate = v.v * v.steer.tan() / v.wb;
        TrueRec { pos: self.center(k), heading: v.heading, v: v.v, a: v.a, yaw_rate }
    }

    fn can_grant(&self, k: usize, stop_lane: usize, next: usize, approach_ttc: &[f64]) -> bool {
        let net = self.net;
        let me = &self.vehs[k];
        match net.lanes[next].role {
            Role::Connector { turn, node } => {
                if net.lanes[next].conflicts.iter().any(|&c| self.reserved[c] > 0) {
                    return false;
                }
                // Trucks and buses sweep wider: keep clear of (and from) near-conflicting movements.
                let wide = &net.lanes[next].conflicts_wide;
                if wide.iter().any(|&c| self.reserved_heavy[c] > 0) || me.is_heavy() && wide.iter().any(|&c| self.reserved[c] > 0) {
                    return false;
                }
                // Exit space.
                if let Some(&to) = net.lanes[next].succ.first()
                    && let Some(&(sj, j)) = self.occ[to].first()
                {
                    let o = &self.vehs[j as usize];
                    if sj - 0.5 * o.len < me.len + 3.0 && o.v < 3.0 {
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
                if must_yield && net.lanes[next].conflicts.iter().any(|&c| approach_ttc[c] < 5.0) {
                    return false;
                }
                true
            }
            Role::DrivewayLink { dw } => {
                let Some((_, cross)) = net.driveways[dw].links.iter().find(|x| x.0 == next) else { return false };
                let mut near = Vec::new();
                for &(cl, st) in cross {
                    near.clear();
                    self.approaching(cl, st, 90.0, &mut near, 0);
                    for &(d, v) in &near {
                        if d < 12.0 || d / v.max(0.1) < 8.0 {
                            return false;
                        }
                    }
                }
                // Nobody else on this driveway's links.
                net.driveways[dw].links.iter().all(|x| self.occ[x.0].is_empty())
            }
            _ => true,
        }
    }

    /// Desired speed from limits and curves ahead along the path.
    fn desired_speed(&self, k: usize) -> f64 {
        let v = &self.vehs[k];
        let mut v0 = self.net.lanes[v.lane].limit * v.v_fac;
        let horizon = v.v * v.v / (2.0 * B_PLAN) + 12.0;
        let mut base = -v.s;
        for &l in &v.path {
            let lane = &self.net.lanes[l];
            let p = &lane.path;
            let lim = lane.limit * v.v_fac;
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
                let vc = if kap > 1e-4 { (v.a_lat / kap).sqrt().min(lim) } else { lim };
                let allow = (vc * vc + 2.0 * B_PLAN * d.max(0.0)).sqrt();
                v0 = v0.min(allow);
            }
            base += p.len;
        }
        v0
    }

    fn accel(&self, k: usize, head: Option<(usize, usize, f64)>) -> (f64, Option<f64>) {
        let v0 = self.desired_speed(k);
        let me = &self.vehs[k];
        let path = &me.path;
        let mut lead = self.leader_on(k, path, me.s, LOOK).map(|x| (x.0, x.1));
        let veh_gap = lead.map(|l| l.0).filter(|g| *g < 60.0);
        let mut consider = |gap: f64, vl: f64| {
            if lead.is_none_or(|l| gap < l.0) {
                lead = Some((gap, vl));
            }
        };
        // From-lane leader during the first half of a lane change.
        if let Some(lc) = me.lc
            && me.lat.abs() > 0.9
        {
            let f = me.s * self.lane_len(lc.from) / self.lane_len(me.lane).max(1e-6);
            let mut fpath = vec![lc.from];
            while fpath.len() < 4 {
                let last = fpath[fpath.len() - 1];
                let Role::Road { dir, section, idx } = self.net.lanes[last].role else { break };
                match self.net.next_section(dir, section, idx) {
                    Some(x) => fpath.push(x),
                    None => break,
                }
            }
            if let Some((g, vl, _)) = self.leader_on(k, &fpath, f, 40.0) {
                consider(g, vl);
            }
        }
        // Stop line / driveway curb without a grant.
        if let Some((_, next, dist)) = head
            && me.grant != Some(next)
        {
            consider(dist - 0.7, 0.0);
        }
        // Own temporary stop.
        if let Some(h) = me.hazard {
            let mut base = -me.s;
            for &l in path {
                if l == h.lane {
                    consider(base + h.s - me.s0 + 0.3, 0.0);
                    break;
                }
                base += self.lane_len(l);
            }
        }
        (idm(me.v, v0, me.a_max, me.b_comf, me.s0, me.t_gap, lead), veh_gap)
    }

    fn maybe_hazard(&mut self, k: usize, rng: &mut ChaCha8Rng) {
        let t = self.t;
        let v = &mut self.vehs[k];
        if let Some(h) = &mut v.hazard {
            if h.until.is_none() && v.v < 0.1 && v.lane == h.lane && (h.s - v.s).abs() < 4.0 {
                h.until = Some(t + h.dur);
            }
            if h.until.is_some_and(|u| t >= u) || (h.until.is_none() && v.lane != h.lane && !v.path.contains(&h.lane)) {
                v.hazard = None;
            }
            return;
        }
        if v.ego || v.v < 4.0 || v.lc.is_some() {
            return;
        }
        let p = self.cfg.stop_events_per_vehicle_min / 600.0;
        if p <= 0.0 || rng.random::<f64>() >= p {
            return;
        }
        let Role::Road { dir, idx, .. } = self.net.lanes[v.lane].role else { return };
        let n = self.net.dirs[dir].n;
        if idx + 1 != n {
            return;
        }
        // Stop point: comfortably ahead, on a street lane of the same direction.
        let mut x = v.s + v.v * v.v / (2.0 * 1.8) + 2.0;
        let mut target = None;
        for &l in &v.path {
            let len = self.net.lanes[l].path.len;
            if x <= len - 6.0 {
                if matches!(self.net.lanes[l].role, Role::Road { dir: d2, .. } if d2 == dir) && self.net.dist_to_dir_end(l, x) > 10.0 {
                    target = Some((l, x.max(6.0)));
                }
                break;
            }
            x -= len;
        }
        let Some((lane, stop)) = target else { return };
        let dur = rng.random_range(6.0..18.0);
        self.vehs[k].hazard = Some(Hazard { lane, s: stop, dur, until: None });
        if self.recording() {
            self.stats.temporary_stops += 1;
        }
    }

    fn maybe_change_lane(&mut self, k: usize, a_cur: f64) {
        let net = self.net;
        let me = &self.vehs[k];
        if me.lc.is_some() || me.grant.is_some() || me.hazard.is_some() || me.ego && me.v < 1.0 {
            return;
        }
        let Role::Road { dir, idx, .. } = net.lanes[me.lane].role else { return };
        let to_end = net.dist_to_dir_end(me.lane, me.s);
        let need = me.v * me.lc_dur + 12.0;
        if to_end < need || me.v < 0.5 && self.leader_on(k, &me.path, me.s, 30.0).is_none_or(|l| self.vehs[l.2].v > 0.5) {
            return;
        }
        let wanted = self.wanted_idx(k, dir);
        let urgency = (1.0 - (to_end - need) / 150.0).clamp(0.0, 1.0);
        let v0 = self.desired_speed(k);
        let mut best: Option<(f64, usize)> = None;
        for (nb, tidx) in [(net.lanes[me.lane].left, idx.wrapping_sub(1)), (net.lanes[me.lane].right, idx + 1)] {
            let Some(nb) = nb else { continue };
            let f = me.s * self.lane_len(nb) / self.lane_len(me.lane).max(1e-6);
            // Path in the target lane: the same sections.
            let mut tpath = vec![nb];
            let mut l = nb;
            while tpath.len() < 4 {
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
                && g < 2.0
            {
                continue;
            }
            // Follower in the target lane (and its predecessor section).
            let mut follower: Option<(f64, usize)> = None;
            let list = &self.occ[nb];
            let pos = list.partition_point(|x| x.0 < f);
            if let Some(&(sj, j)) = list[..pos].iter().rev().find(|x| x.1 as usize != k) {
                follower = Some((f - sj, j as usize));
            } else {
                for &p in &net.lanes[nb].pred {
                    if let Some(&(sj, j)) = self.occ[p].iter().rev().find(|x| x.1 as usize != k) {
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
                let o = &self.vehs[j];
                let gap = d - 0.5 * (me.len + o.len);
                if gap < 2.0 {
                    continue;
                }
                a_f_new = idm(o.v, o.v.max(5.0), o.a_max, o.b_comf, o.s0, o.t_gap, Some((gap, me.v)));
                if a_f_new < -2.0 {
                    continue;
                }
                a_f_old = idm(o.v, o.v.max(5.0), o.a_max, o.b_comf, o.s0, o.t_gap, lead.map(|l| (l.0 + d, l.1)));
            }
            let a_new = idm(me.v, v0, me.a_max, me.b_comf, me.s0, me.t_gap, lead.map(|l| (l.0, l.1)));
            let mut incentive = a_new - a_cur + me.polite * (a_f_new - a_f_old);
            if !wanted.is_empty() {
                let cur_ok = wanted.contains(&idx);
                let tgt_ok = wanted.contains(&tidx);
                let toward = wanted.iter().map(|&w| w.abs_diff(tidx)).min() < wanted.iter().map(|&w| w.abs_diff(idx)).min();
                if !cur_ok && toward {
                    incentive += 0.6 + 3.0 * urgency;
                } else if cur_ok && !tgt_ok {
                    incentive -= 0.4 + 4.0 * urgency;
                }
            }
            if tidx > idx {
                incentive += 0.1;
            }
            if incentive > 0.35 && best.is_none_or(|b| incentive > b.0) {
                best = Some((incentive, nb));
            }
        }
        if let Some((_, nb)) = best {
            let pos = self.center(k);
            let me = &self.vehs[k];
            let (ns, lat) = net.lanes[nb].path.project_near(pos, me.s, 6.0);
            let dur = me.lc_dur;
            let from = me.lane;
            let v = &mut self.vehs[k];
            v.lc = Some(LaneChange { from, from_idx: idx, t0: self.t, dur, e0: lat });
            v.lane = nb;
            v.s = ns;
            v.lat = lat;
            v.prev = None;
            v.lane_changes += 1;
            if self.step >= self.record_from {
                self.stats.lane_changes += 1;
            }
            self.vehs[k].path = self.build_path(k);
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

    fn integrate(&mut self, k: usize, dt: f64) {
        let t = self.t;
        let center = self.center(k);
        let me = &self.vehs[k];
        // Pure pursuit from the rear axle towards a point on the (offset) path ahead.
        // Short lookahead: pure pursuit cuts the entry and exit of tight turns by roughly L²κ/8.
        let ld = (0.5 * me.v + 3.0 + 0.5 * me.wb).clamp(3.5, 12.0);
        let ahead = ld - 0.5 * me.wb;
        let path: &[usize] = if me.path.is_empty() { std::slice::from_ref(&me.lane) } else { &me.path };
        let (mut tp, tan) = self.path_point(path, me.s, ahead);
        if let Some(lc) = me.lc {
            let tau = (t + ld / me.v.max(1.0) - lc.t0) / lc.dur;
            tp += tan.perp() * (lc.e0 * (1.0 - smoothstep(tau)));
        }
        let to = tp - me.rear;
        let alpha = normalize(to.y.atan2(to.x) - me.heading);
        let dist = to.length().max(1.0);
        let want = (2.0 * me.wb * alpha.sin() / dist).atan().clamp(-MAX_STEER, MAX_STEER);
        // Lateral-acceleration cap on steering (4 m/s² bound): v²·tanδ/wb ≤ 3.5.
        let cap = if me.v > 1.0 { (3.5 * me.wb / (me.v * me.v)).atan() } else { MAX_STEER };
        let want = want.clamp(-cap, cap);
        let v = &mut self.vehs[k];
        v.steer += (want - v.steer).clamp(-STEER_RATE * dt, STEER_RATE * dt);
        let v_new = (v.v + v.a * dt).max(0.0);
        let v_mid = 0.5 * (v.v + v_new);
        v.v = v_new;
        if v.v == 0.0 && v.a < 0.0 {
            v.a = 0.0;
        }
        let dh = v_mid * v.steer.tan() / v.wb * dt;
        let hm = v.heading + 0.5 * dh;
        v.rear += DVec2::from_angle(hm) * (v_mid * dt);
        v.heading = normalize(v.heading + dh);
        v.dist += v_mid * dt;
        let _ = center;
        // Track the station along the current lane, moving on to the next lane at its end.
        let c = self.center(k);
        let net = self.net;
        loop {
            let me = &self.vehs[k];
            let p = &net.lanes[me.lane].path;
            let (s, lat) = p.project_near(c, me.s + v_mid * dt, 3.0);
            let me = &mut self.vehs[k];
            me.s = s;
            me.lat = lat;
            if s <= p.len {
                break;
            }
            let next = me.path.get(1).copied();
            match next {
                Some(n) => {
                    let old = me.lane;
                    me.lane = n;
                    me.prev = Some(old);
                    if let Role::Connector { turn, .. } = net.lanes[n].role
                        && self.step >= self.record_from
                    {
                        self.stats.turns[turn as usize] += 1;
                    }
                    me.s = s - p.len;
                    me.path.remove(0);
                    if let Some(lc) = &mut me.lc {
                        match net.lanes[old].role {
                            Role::Road { dir, section, .. } => match net.next_section(dir, section, lc.from_idx) {
                                Some(f) => lc.from = f,
                                None => me.lc = None,
                            },
                            _ => me.lc = None,
                        }
                    }
                    if me.grant.is_some() && Some(old) == me.grant {
                        // Left the connector with the front; the grant is released once the rear is off.
                    }
                }
                None => {
                    if matches!(net.lanes[me.lane].end, EndControl::Exit) || net.lanes[me.lane].succ.is_empty() {
                        me.done = true;
                    }
                    break;
                }
            }
        }
        let me = &mut self.vehs[k];
        if let Some(g) = me.grant
            && me.lane != g
            && me.prev == Some(g)
            && me.s - 0.5 * me.len > 0.0
        {
            me.grant = None;
        }
        if let Some(g) = me.grant
            && me.lane != g
            && me.prev != Some(g)
            && !me.path.contains(&g)
        {
            me.grant = None;
        }
        if let Some(lc) = me.lc
            && t - lc.t0 > lc.dur
            && me.lat.abs() < 0.25
        {
            me.lc = None;
        }
    }

    fn spawn(&mut self, rng: &mut ChaCha8Rng) {
        let net = self.net;
        // Border entries.
        let rate = self.cfg.inflow_per_lane_hour / 3600.0;
        for i in 0..net.entries.len() {
            if self.entry_next[i] > self.t {
                continue;
            }
            let lane = net.entries[i];
            let (free, v_lead) = match self.occ[lane].first() {
                Some(&(sj, j)) => {
                    let o = &self.vehs[j as usize];
                    (sj - 0.5 * o.len, o.v)
                }
                None => (f64::INFINITY, f64::INFINITY),
            };
            let mut veh = self.new_vehicle(rng, lane, 0.0, 0.0);
            let s = 0.5 * veh.len + 0.5;
            let gap = free - (s + 0.5 * veh.len);
            let v = (net.lanes[lane].limit * veh.v_fac * 0.9).min(v_lead + 1.0).min(((gap - veh.s0) / veh.t_gap).max(0.0));
            if gap < veh.s0 + 3.0 || v < 2.0 {
                self.next_id -= 1;
                continue; // retry next step
            }
            let p = &net.lanes[lane].path;
            let c = p.point_at(s);
            let tan = p.tangent_at(s);
            veh.s = s;
            veh.rear = c - tan * (0.5 * veh.wb);
            veh.v = v;
            veh.was_stopped = false;
            self.vehs.push(veh);
            self.occupy_sorted(lane, s, self.vehs.len() - 1);
            self.entry_next[i] = self.draw_arrival(rng, rate);
        }
        // Driveways.
        let dw_rate = self.cfg.driveway_entries_per_min / 60.0;
        for i in 0..net.driveways.len() {
            if self.dw_next[i] > self.t {
                continue;
            }
            let dw = &net.driveways[i];
            if !self.occ[dw.lane].is_empty() || dw.links.is_empty() {
                continue;
            }
            let mut veh = self.new_vehicle(rng, dw.lane, 0.0, 0.0);
            if matches!(veh.body, Body::Bus | Body::Truck) {
                veh.len = 4.6;
                veh.wid = 1.85;
                veh.wb = 2.76;
                veh.body = Body::Car;
            }
            let s = 0.5 * veh.len + 0.3;
            let p = &net.lanes[dw.lane].path;
            let c = p.point_at(s);
            let tan = p.tangent_at(s);
            veh.s = s;
            veh.rear = c - tan * (0.5 * veh.wb);
            veh.heading = tan.y.atan2(tan.x);
            // Half cut across to the far side (the paper's first case study), half turn right.
            let pick = if dw.links.len() > 1 && rng.random::<f64>() < 0.5 { 1 } else { 0 };
            veh.dw_link = Some(dw.links[pick].0);
            veh.was_stopped = true;
            self.vehs.push(veh);
            self.occupy_sorted(dw.lane, s, self.vehs.len() - 1);
            if self.recording() {
                self.stats.driveway_entries += 1;
            }
            self.dw_next[i] = self.draw_arrival(rng, dw_rate);
        }
    }
}

fn normalize(a: f64) -> f64 {
    actorcast_scene::normalize_angle(a)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use actorcast_scene::OrientedRect;
    use rand::SeedableRng;

    fn rect(t: &Traffic, k: usize) -> OrientedRect {
        let v = &t.vehs[k];
        OrientedRect { center: t.center(k), heading: v.heading, half_length: 0.5 * v.len - 0.025, half_width: 0.5 * v.wid - 0.025 }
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
        let v = &t.vehs[k];
        format!(
            "id {} {:?} lane {} {:?} s {:.1}/{:.1} v {:.1} a {:.1} grant {:?} lc {:?} prev {:?} parked {} path {:?}",
            v.id,
            v.body,
            v.lane,
            t.net.lanes[v.lane].role,
            v.s,
            t.net.lanes[v.lane].path.len,
            v.v,
            v.a,
            v.grant,
            v.lc.map(|l| l.from),
            v.prev,
            v.parked,
            v.path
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
                let live: Vec<usize> = (0..tr.vehs.len()).filter(|&k| !tr.vehs[k].done).collect();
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

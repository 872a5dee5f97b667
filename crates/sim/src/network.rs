//! Procedural street networks: intersections, streets with 1–3 lanes per direction, curved streets,
//! connectors through intersections, crosswalks, curb parking, driveways — and the [`Map`] built from them.

use std::sync::Arc;

use actorcast_scene::{Lane, LineKind, Map, MapLine, Polygon, normalize_angle};
use glam::DVec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::{MPH, MapConfig, MapKind};
use crate::geom::{Path, conflict_distance, connector, convex_hull, cubic, resample};

/// Manoeuvre through an intersection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Turn {
    Straight,
    Left,
    Right,
}

/// What a simulated lane is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Role {
    /// Part of a street: direction index, section index, lane index (0 = leftmost).
    Road { dir: usize, section: usize, idx: usize },
    /// Through an intersection.
    Connector { node: usize, turn: Turn },
    /// Off-street driveway (leads to the curb).
    Driveway { dw: usize },
    /// From a driveway's curb end into a street lane.
    DrivewayLink { dw: usize },
}

/// What happens at a lane's end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum EndControl {
    /// Nothing (flows into its successor).
    Free,
    /// Stop line at an intersection (signal or all-way stop).
    Node(usize),
    /// Curb end of a driveway: yield to street traffic.
    Driveway(usize),
    /// Leaves the map: vehicles despawn.
    Exit,
}

pub(crate) struct SimLane {
    pub path: Path,
    pub role: Role,
    pub succ: Vec<usize>,
    pub pred: Vec<usize>,
    pub left: Option<usize>,
    pub right: Option<usize>,
    pub limit: f64,
    pub end: EndControl,
    /// Connectors at the same node whose paths come too close to share the intersection.
    pub conflicts: Vec<usize>,
    /// Connectors too close to share the intersection with a truck or bus (wider swept path).
    pub conflicts_wide: Vec<usize>,
    pub left_boundary: Vec<DVec2>,
    pub right_boundary: Vec<DVec2>,
}

/// A movement at a street end: turn, out direction, and (lane index, connector lane) pairs.
pub(crate) type Movement = (Turn, usize, Vec<(usize, usize)>);

/// One direction of one street.
pub(crate) struct DirRoad {
    pub n: usize,
    /// Lanes per section, by lane index.
    pub sections: Vec<Vec<usize>>,
    pub end_node: Option<usize>,
    /// Leads off the map.
    pub exit: bool,
    /// Connector options at the end: (turn, out dir, [(lane idx, connector lane)]).
    pub exits: Vec<Movement>,
    /// Signal phase of this approach (0/1).
    pub phase: usize,
    /// Priority approach of a two-way-stop intersection (no stop; the minor approaches yield).
    pub major: bool,
}

pub(crate) struct Signal {
    pub green: [f64; 2],
    pub amber: f64,
    pub all_red: f64,
    pub offset: f64,
}

/// Signal aspect for one phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Aspect {
    Green,
    Amber,
    Red,
}

impl Signal {
    pub fn cycle(&self) -> f64 {
        self.green[0] + self.green[1] + 2.0 * (self.amber + self.all_red)
    }
    /// Aspect of `phase` at time `t`, plus seconds left in that aspect.
    pub fn aspect(&self, phase: usize, t: f64) -> (Aspect, f64) {
        let c = self.cycle();
        let mut x = (t + self.offset).rem_euclid(c);
        // Phase 1's interval starts after phase 0's green + amber + all-red.
        let start1 = self.green[0] + self.amber + self.all_red;
        if phase == 1 {
            x = (x - start1).rem_euclid(c);
        }
        let g = self.green[phase];
        if x < g {
            (Aspect::Green, g - x)
        } else if x < g + self.amber {
            (Aspect::Amber, g + self.amber - x)
        } else {
            (Aspect::Red, c - x)
        }
    }
}

pub(crate) struct Node {
    pub pos: DVec2,
    pub signal: Option<Signal>,
    /// Two-way stop: approaches with `DirRoad::major` have priority.
    pub two_way: bool,
}

pub(crate) struct Driveway {
    pub lane: usize,
    /// Link lanes and, per link, the street lanes it crosses or joins with the station of the crossing.
    pub links: Vec<(usize, Vec<(usize, f64)>)>,
}

/// A parking spot at the curb: centre, heading, and the longest vehicle it fits.
pub(crate) struct ParkSpot {
    pub pos: DVec2,
    pub heading: f64,
    pub max_len: f64,
}

pub(crate) struct Network {
    pub lanes: Vec<SimLane>,
    pub dirs: Vec<DirRoad>,
    pub nodes: Vec<Node>,
    pub driveways: Vec<Driveway>,
    pub parking: Vec<ParkSpot>,
    /// Lanes where border traffic enters.
    pub entries: Vec<usize>,
    /// The central intersection's position (fixed observer).
    pub center: DVec2,
    pub map: Arc<Map>,
    /// Total length of street lanes (not connectors), m.
    pub lane_km: f64,
}

struct Edge {
    a: usize,
    b: usize,
    n: usize,
    limit: f64,
    ctrl: Option<DVec2>,
    park: [bool; 2],
    stub: bool,
}

const CURB_RADIUS: f64 = 5.0;
const CROSSWALK: f64 = 3.5;
const PARK_W: f64 = 3.0;
const STOP_SETBACK: f64 = 5.0;

fn lanes_choice(rng: &mut ChaCha8Rng, cfg: &MapConfig) -> usize {
    let (lo, hi) = (cfg.lanes_min as usize, cfg.lanes_max as usize);
    // Favour 1–2 lanes: weight 1/k.
    let w: Vec<f64> = (lo..=hi).map(|k| 1.0 / k as f64).collect();
    let total: f64 = w.iter().sum();
    let mut x = rng.random::<f64>() * total;
    for (i, wi) in w.iter().enumerate() {
        if x < *wi {
            return lo + i;
        }
        x -= wi;
    }
    hi
}

fn limit_choice(rng: &mut ChaCha8Rng, cfg: &MapConfig) -> f64 {
    let lo = (cfg.speed_limit_min_mph / 5.0).ceil() as i64;
    let hi = (cfg.speed_limit_max_mph / 5.0).floor() as i64;
    if hi < lo {
        return cfg.speed_limit_max_mph * MPH;
    }
    rng.random_range(lo..=hi) as f64 * 5.0 * MPH
}

fn bezier2(a: DVec2, c: DVec2, b: DVec2, step: f64) -> Vec<DVec2> {
    let approx = a.distance(c) + c.distance(b);
    let n = ((approx / step).ceil() as usize * 4).max(8);
    let fine: Vec<DVec2> = (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let u = 1.0 - t;
            a * (u * u) + c * (2.0 * u * t) + b * (t * t)
        })
        .collect();
    resample(&fine, step)
}

fn offset(p: &Path, s: f64, o: f64) -> DVec2 {
    p.point_at(s) + p.tangent_at(s).perp() * o
}

/// Builds a network and its map.
pub(crate) fn generate(cfg: &MapConfig, rng: &mut ChaCha8Rng) -> Result<Network, String> {
    let bx = cfg.blocks_x as usize;
    let by = cfg.blocks_y as usize;
    let bl = cfg.block_length;
    let w = cfg.lane_width;
    let irregular = cfg.kind == MapKind::Irregular;
    // --- nodes
    let mut nodes: Vec<Node> = Vec::new();
    let gid = |i: usize, j: usize| j * (bx + 1) + i;
    for j in 0..=by {
        for i in 0..=bx {
            let mut p = DVec2::new(i as f64 * bl, j as f64 * bl);
            if irregular {
                p += DVec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * (cfg.jitter * bl);
            }
            nodes.push(Node { pos: p, signal: None, two_way: false });
        }
    }
    let n_grid = nodes.len();
    let col_lanes: Vec<usize> = (0..=bx).map(|_| lanes_choice(rng, cfg)).collect();
    let row_lanes: Vec<usize> = (0..=by).map(|_| lanes_choice(rng, cfg)).collect();
    let col_limit: Vec<f64> = (0..=bx).map(|_| limit_choice(rng, cfg)).collect();
    let row_limit: Vec<f64> = (0..=by).map(|_| limit_choice(rng, cfg)).collect();
    let mut edges: Vec<Edge> = Vec::new();
    let park = |rng: &mut ChaCha8Rng| [rng.random::<f64>() < cfg.parking_share, rng.random::<f64>() < cfg.parking_share];
    for j in 0..=by {
        for i in 0..=bx {
            if i < bx {
                let pk = park(rng);
                edges.push(Edge {
                    a: gid(i, j),
                    b: gid(i + 1, j),
                    n: row_lanes[j],
                    limit: row_limit[j],
                    ctrl: None,
                    park: pk,
                    stub: false,
                });
            }
            if j < by {
                let pk = park(rng);
                edges.push(Edge {
                    a: gid(i, j),
                    b: gid(i, j + 1),
                    n: col_lanes[i],
                    limit: col_limit[i],
                    ctrl: None,
                    park: pk,
                    stub: false,
                });
            }
        }
    }
    // Irregular: remove some segments (keeping degree ≥ 3 and connectivity), curve some.
    if irregular {
        let mut order: Vec<usize> = (0..edges.len()).collect();
        for k in (1..order.len()).rev() {
            let r = rng.random_range(0..=k);
            order.swap(k, r);
        }
        let target = (cfg.removed_share * edges.len() as f64).round() as usize;
        let mut removed = vec![false; edges.len()];
        let mut count = 0;
        for &e in &order {
            if count >= target {
                break;
            }
            let deg = |v: usize, removed: &[bool]| {
                edges.iter().enumerate().filter(|(k, x)| !removed[*k] && (x.a == v || x.b == v)).count()
                    + if is_border(v, bx, by) { 1 + usize::from(is_corner(v, bx, by)) } else { 0 }
            };
            removed[e] = true;
            if deg(edges[e].a, &removed) < 3 || deg(edges[e].b, &removed) < 3 || !connected(n_grid, &edges, &removed) {
                removed[e] = false;
            } else {
                count += 1;
            }
        }
        let mut k = 0;
        edges.retain(|_| {
            k += 1;
            !removed[k - 1]
        });
        for e in edges.iter_mut() {
            if rng.random::<f64>() < cfg.curved_share {
                let (pa, pb) = (nodes[e.a].pos, nodes[e.b].pos);
                let bulge = rng.random_range(0.1..0.2) * pa.distance(pb) * if rng.random::<bool>() { 1.0 } else { -1.0 };
                e.ctrl = Some((pa + pb) * 0.5 + (pb - pa).normalize().perp() * bulge);
            }
        }
    }
    // Border stubs.
    let mut stub_nodes = Vec::new();
    for j in 0..=by {
        for i in 0..=bx {
            let v = gid(i, j);
            let mut outs = Vec::new();
            if i == 0 {
                outs.push((-DVec2::X, row_lanes[j], row_limit[j]));
            }
            if i == bx {
                outs.push((DVec2::X, row_lanes[j], row_limit[j]));
            }
            if j == 0 {
                outs.push((-DVec2::Y, col_lanes[i], col_limit[i]));
            }
            if j == by {
                outs.push((DVec2::Y, col_lanes[i], col_limit[i]));
            }
            for (d, n, limit) in outs {
                let s = nodes.len();
                nodes.push(Node { pos: nodes[v].pos + d * cfg.stub_length, signal: None, two_way: false });
                stub_nodes.push(s);
                let pk = park(rng);
                // Stubs point inwards: a = border end, b = grid node.
                edges.push(Edge { a: s, b: v, n, limit, ctrl: None, park: pk, stub: true });
            }
        }
    }
    let is_stub = |v: usize| v >= n_grid;

    // --- reference curves and trims
    let refs: Vec<Path> = edges
        .iter()
        .map(|e| {
            let (pa, pb) = (nodes[e.a].pos, nodes[e.b].pos);
            let pts = match e.ctrl {
                Some(c) => bezier2(pa, c, pb, 1.0),
                None => resample(&[pa, pb], 2.0),
            };
            Path::new(pts)
        })
        .collect();
    let half_width = |e: &Edge, side: usize| e.n as f64 * w + if e.park[side] { PARK_W } else { 0.0 };
    // Edge-end directions away from the node.
    let away = |k: usize, at_a: bool| -> DVec2 { if at_a { refs[k].tangent_at(0.0) } else { -refs[k].tangent_at(refs[k].len) } };
    let mut trims = vec![[0.0f64; 2]; edges.len()];
    for (k, e) in edges.iter().enumerate() {
        for (end, v) in [(0usize, e.a), (1usize, e.b)] {
            if is_stub(v) {
                continue;
            }
            let dk = away(k, end == 0);
            let mut t: f64 = 0.0;
            for (m, f) in edges.iter().enumerate() {
                if m == k || (f.a != v && f.b != v) {
                    continue;
                }
                let df = away(m, f.a == v);
                // Only crossing streets bound the intersection; the collinear continuation does not.
                let sin = dk.perp_dot(df).abs();
                if sin < 0.35 {
                    continue;
                }
                let hw = half_width(f, 0).max(half_width(f, 1));
                t = t.max(hw / sin.max(0.7));
            }
            trims[k][end] = t + CURB_RADIUS + CROSSWALK;
        }
    }

    // --- driveways per edge: (station, side) with side 0 = right of a→b.
    let mut dw_plan: Vec<Vec<(f64, usize)>> = vec![Vec::new(); edges.len()];
    for (k, e) in edges.iter().enumerate() {
        if e.stub {
            continue;
        }
        let (lo, hi) = (trims[k][0] + 24.0, refs[k].len - trims[k][1] - 24.0);
        if hi <= lo {
            continue;
        }
        let expected = cfg.driveways_per_km * (hi - lo + 48.0) / 1000.0;
        let mut count = expected.floor() as usize;
        if rng.random::<f64>() < expected.fract() {
            count += 1;
        }
        for _ in 0..count * 4 {
            if dw_plan[k].len() >= count {
                break;
            }
            let s = rng.random_range(lo..hi);
            if dw_plan[k].iter().all(|(t, _)| (t - s).abs() > 28.0) {
                dw_plan[k].push((s, rng.random_range(0..2)));
            }
        }
        dw_plan[k].sort_by(|a, b| a.0.total_cmp(&b.0));
    }

    // --- lanes along edges
    let mut lanes: Vec<SimLane> = Vec::new();
    let mut dirs: Vec<DirRoad> = Vec::new();
    let mut edge_dirs = vec![[0usize; 2]; edges.len()];
    let mut roads: Vec<Polygon> = Vec::new();
    let mut crosswalks: Vec<Polygon> = Vec::new();
    let mut lines: Vec<MapLine> = Vec::new();
    let mut parking = Vec::new();
    let mut lane_len_total = 0.0;
    // Intersection-corner points per node.
    // Per node, per street end: (away direction, right corner, left corner) seen looking away from the node.
    let mut node_corners: Vec<Vec<(DVec2, DVec2, DVec2)>> = vec![Vec::new(); nodes.len()];
    // Per edge per side: (driveway station, near dir's link target station, far dir's link target station).
    const NEAR_T: f64 = 11.0;
    const FAR_T: f64 = 13.0;
    for (k, e) in edges.iter().enumerate() {
        let r = &refs[k];
        let (s0, s1) = (trims[k][0], r.len - trims[k][1]);
        if s1 - s0 < 20.0 {
            return Err(format!("street {k} is too short ({:.1} m between intersections)", s1 - s0));
        }
        // Cuts in ref stations per direction (0: a→b, 1: b→a).
        // Stop lines are set back from the intersection so turning vehicles clear waiting ones.
        let sb = |v: usize| if is_stub(v) { 0.0 } else { STOP_SETBACK };
        let mut cuts: [Vec<f64>; 2] = [vec![s0, s1 - sb(e.b)], vec![s0 + sb(e.a), s1]];
        for &(s, side) in &dw_plan[k] {
            // side 0: driveway right of a→b; near dir 0 joins at s + NEAR_T, far dir 1 at s − FAR_T.
            if side == 0 {
                cuts[0].push(s + NEAR_T);
                cuts[1].push(s - FAR_T);
            } else {
                cuts[1].push(s - NEAR_T);
                cuts[0].push(s + FAR_T);
            }
        }
        let step = if e.ctrl.is_some() { 1.0 } else { 2.0 };
        let mut stations: Vec<f64> = Vec::new();
        let n_st = ((s1 - s0) / step).ceil() as usize;
        for i in 0..=n_st {
            stations.push(s0 + (s1 - s0) * i as f64 / n_st as f64);
        }
        for c in cuts.iter().flatten() {
            stations.push(*c);
        }
        stations.sort_by(|a, b| a.total_cmp(b));
        stations.dedup_by(|a, b| (*a - *b).abs() < 0.4);
        let snap = |c: f64| stations.iter().enumerate().min_by(|a, b| (a.1 - c).abs().total_cmp(&(b.1 - c).abs())).map_or(0, |x| x.0);
        for (d, cut) in cuts.iter_mut().enumerate() {
            cut.sort_by(|a, b| if d == 0 { a.total_cmp(b) } else { b.total_cmp(a) });
        }
        for d in 0..2 {
            let di = dirs.len();
            edge_dirs[k][d] = di;
            let mut cut_idx: Vec<usize> = cuts[d].iter().map(|c| snap(*c)).collect();
            cut_idx.dedup();
            let mut sections = Vec::new();
            for sec in 0..cut_idx.len() - 1 {
                let (i0, i1) = (cut_idx[sec], cut_idx[sec + 1]);
                let idxs: Vec<usize> = if d == 0 { (i0..=i1).collect() } else { (i1..=i0).rev().collect() };
                let mut sec_lanes = Vec::new();
                for li in 0..e.n {
                    // Offset along the reference's left normal.
                    let sign = if d == 0 { -1.0 } else { 1.0 };
                    let at = |o: f64| idxs.iter().map(|&i| offset(r, stations[i], sign * o)).collect::<Vec<_>>();
                    let center = at((li as f64 + 0.5) * w);
                    let lb = at(li as f64 * w);
                    let rb = at((li as f64 + 1.0) * w);
                    let id = lanes.len();
                    let path = Path::new(center);
                    lane_len_total += path.len;
                    lanes.push(SimLane {
                        path,
                        role: Role::Road { dir: di, section: sec, idx: li },
                        succ: vec![],
                        pred: vec![],
                        left: None,
                        right: None,
                        limit: e.limit,
                        end: EndControl::Free,
                        conflicts: vec![],
                        conflicts_wide: vec![],
                        left_boundary: lb,
                        right_boundary: rb,
                    });
                    sec_lanes.push(id);
                }
                for li in 0..e.n {
                    if li > 0 {
                        lanes[sec_lanes[li]].left = Some(sec_lanes[li - 1]);
                    }
                    if li + 1 < e.n {
                        lanes[sec_lanes[li]].right = Some(sec_lanes[li + 1]);
                    }
                }
                sections.push(sec_lanes);
            }
            for pair in sections.windows(2) {
                for (&p, &q) in pair[0].iter().zip(&pair[1]) {
                    lanes[p].succ.push(q);
                    lanes[q].pred.push(p);
                }
            }
            let (start_v, end_v) = if d == 0 { (e.a, e.b) } else { (e.b, e.a) };
            let exit = is_stub(end_v);
            let end_node = (!is_stub(end_v)).then_some(end_v);
            for &l in sections.last().into_iter().flatten() {
                lanes[l].end = if exit { EndControl::Exit } else { EndControl::Node(end_v) };
            }
            let _ = start_v;
            dirs.push(DirRoad { n: e.n, sections, end_node, exit, exits: vec![], phase: 0, major: false });
        }
        // Road polygon (with parking strips).
        let (hr, hl) = (half_width(e, 0), half_width(e, 1));
        let poly_st: Vec<f64> = {
            let n = (((s1 - s0) / 5.0).ceil() as usize).max(1);
            (0..=n).map(|i| s0 + (s1 - s0) * i as f64 / n as f64).collect()
        };
        let mut ring: Vec<DVec2> = poly_st.iter().map(|&s| offset(r, s, -hr)).collect();
        ring.extend(poly_st.iter().rev().map(|&s| offset(r, s, hl)));
        roads.push(Polygon::new(ring));
        // Centre line (double yellow) and road edges as map lines.
        lines.push(MapLine { kind: LineKind::RoadEdge, points: poly_st.iter().map(|&s| offset(r, s, -hr)).collect() });
        lines.push(MapLine { kind: LineKind::RoadEdge, points: poly_st.iter().map(|&s| offset(r, s, hl)).collect() });
        // Corners, crosswalks, stop lines at real intersections.
        for (end, v, s) in [(0usize, e.a, s0), (1usize, e.b, s1)] {
            if is_stub(v) {
                continue;
            }
            if end == 0 {
                node_corners[v].push((r.tangent_at(s), offset(r, s, -hr), offset(r, s, hl)));
            } else {
                node_corners[v].push((-r.tangent_at(s), offset(r, s, hl), offset(r, s, -hr)));
            }
            let toward = if end == 0 { -1.0 } else { 1.0 };
            let (c0, c1) = (s + toward * 0.7, s + toward * (0.7 + CROSSWALK - 0.8));
            crosswalks.push(Polygon::new(vec![offset(r, c0, -hr), offset(r, c1, -hr), offset(r, c1, hl), offset(r, c0, hl)]));
            // Stop line across the incoming direction (a→b ends at b: right half; b→a ends at a: left half).
            let pts = if end == 1 {
                vec![offset(r, s - STOP_SETBACK, 0.0), offset(r, s - STOP_SETBACK, -(e.n as f64) * w)]
            } else {
                vec![offset(r, s + STOP_SETBACK, 0.0), offset(r, s + STOP_SETBACK, e.n as f64 * w)]
            };
            lines.push(MapLine { kind: LineKind::StopLine, points: pts });
        }
        // Curb parking spots.
        for side in 0..2 {
            if !e.park[side] {
                continue;
            }
            let o = if side == 0 { -(e.n as f64 * w + 0.5 * PARK_W) } else { e.n as f64 * w + 0.5 * PARK_W };
            let mut s = s0 + 16.0;
            while s + 14.0 < s1 {
                let near_dw = dw_plan[k].iter().any(|&(t, sd)| sd == side && (t - s).abs() < 12.0);
                if !near_dw {
                    let h = r.tangent_at(s);
                    let heading = if side == 0 { h.y.atan2(h.x) } else { (-h.y).atan2(-h.x) };
                    parking.push(ParkSpot { pos: offset(r, s, o), heading, max_len: 6.2 });
                }
                s += 6.6;
            }
        }
    }
    let lane_km = lane_len_total / 1000.0;

    // --- driveways
    let mut driveways = Vec::new();
    for (k, e) in edges.iter().enumerate() {
        let r = &refs[k];
        for &(s, side) in &dw_plan[k] {
            let (near, far) = if side == 0 { (edge_dirs[k][0], edge_dirs[k][1]) } else { (edge_dirs[k][1], edge_dirs[k][0]) };
            let sign = if side == 0 { -1.0 } else { 1.0 };
            let curb = sign * half_width(e, side);
            let outer = curb + sign * 14.0;
            let dw_pts: Vec<DVec2> = (0..=14).map(|i| offset(r, s, outer + (curb - outer) * i as f64 / 14.0)).collect();
            let dw_dir = (dw_pts[14] - dw_pts[13]).normalize();
            // Driveway surface (4 m wide), overlapping the street by 0.5 m.
            let t = r.tangent_at(s);
            let p_in = offset(r, s, curb - sign * 0.5);
            let p_out = offset(r, s, outer);
            roads.push(Polygon::new(vec![p_out - t * 2.2, p_in - t * 3.5, p_in + t * 3.5, p_out + t * 2.2]));
            let dw_lane = lanes.len();
            let d_pts = dw_pts.clone();
            lanes.push(SimLane {
                path: Path::new(d_pts.clone()),
                role: Role::Driveway { dw: driveways.len() },
                succ: vec![],
                pred: vec![],
                left: None,
                right: None,
                limit: 4.0,
                end: EndControl::Driveway(driveways.len()),
                conflicts: vec![],
                conflicts_wide: vec![],
                left_boundary: d_pts.iter().map(|p| *p + dw_dir.perp() * 1.8).collect(),
                right_boundary: d_pts.iter().map(|p| *p - dw_dir.perp() * 1.8).collect(),
            });
            let p0 = *dw_pts.last().unwrap_or(&p_in);
            let mut links = Vec::new();
            for (dir, target_idx, cross_lanes) in [(near, dirs[near].n - 1, vec![]), (far, 0usize, (0..dirs[near].n).collect::<Vec<_>>())] {
                // Target section: the first section whose start is at the join station.
                let join = if dir == near {
                    if side == 0 { s + NEAR_T } else { s - NEAR_T }
                } else if side == 0 {
                    s - FAR_T
                } else {
                    s + FAR_T
                };
                let target_point = offset(r, join, if dir == edge_dirs[k][0] { -1.0 } else { 1.0 } * (target_idx as f64 + 0.5) * w);
                let Some(target) =
                    dirs[dir].sections.iter().map(|sec| sec[target_idx]).find(|&l| lanes[l].path.pts[0].distance(target_point) < 1.0)
                else {
                    continue;
                };
                let th = lanes[target].path.tangent_at(0.0);
                // Keep the swing out of the curb short: the first control point may not reach past
                // the target lane's centre (else a right turn on a narrow street crosses the centre line).
                let p1 = lanes[target].path.pts[0];
                let lateral = (p1 - p0).dot(dw_dir).abs();
                let d = p0.distance(p1);
                let pts = cubic(p0, p0 + dw_dir * (0.39 * d).min(0.6 * lateral), p1 - th * (0.45 * d), p1, 1.0);
                let link = lanes.len();
                let path = Path::new(pts);
                let crossings: Vec<(usize, f64)> = cross_lanes
                    .iter()
                    .filter_map(|&li| {
                        // The near-direction lane section at the driveway station.
                        let probe = offset(r, s, sign * (li as f64 + 0.5) * w);
                        dirs[near].sections.iter().map(|sec| sec[li]).find_map(|l| {
                            let (ps, lat) = lanes[l].path.project(probe);
                            (lat.abs() < 0.5 && ps >= 0.0 && ps <= lanes[l].path.len).then_some((l, ps))
                        })
                    })
                    .chain(std::iter::once((target, 0.0)))
                    .collect();
                let (lb, rb) = boundaries(&path, w);
                lanes.push(SimLane {
                    path,
                    role: Role::DrivewayLink { dw: driveways.len() },
                    succ: vec![target],
                    pred: vec![dw_lane],
                    left: None,
                    right: None,
                    limit: 6.0,
                    end: EndControl::Free,
                    conflicts: vec![],
                    conflicts_wide: vec![],
                    left_boundary: lb,
                    right_boundary: rb,
                });
                lanes[target].pred.push(link);
                lanes[dw_lane].succ.push(link);
                links.push((link, crossings));
            }
            driveways.push(Driveway { lane: dw_lane, links });
        }
    }

    // --- intersections
    let mut connectors_at: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    for v in 0..n_grid {
        let incoming: Vec<usize> = (0..dirs.len()).filter(|&d| dirs[d].end_node == Some(v)).collect();
        let outgoing: Vec<usize> = edges
            .iter()
            .enumerate()
            .filter_map(|(k, e)| {
                if e.a == v {
                    Some((k, edge_dirs[k][0]))
                } else if e.b == v {
                    Some((k, edge_dirs[k][1]))
                } else {
                    None
                }
            })
            .map(|x| x.1)
            .collect();
        if incoming.is_empty() {
            continue;
        }
        // Signals: 4-way intersections by share.
        if incoming.len() >= 4 && rng.random::<f64>() < cfg.signal_share {
            nodes[v].signal = Some(Signal {
                green: [rng.random_range(12.0..22.0), rng.random_range(12.0..22.0)],
                amber: 3.0,
                all_red: 2.0,
                offset: rng.random_range(0.0..60.0),
            });
        }
        let axis = {
            let l = *dirs[incoming[0]].sections.last().and_then(|s| s.first()).unwrap_or(&0);
            lanes[l].path.tangent_at(lanes[l].path.len)
        };
        for &din in &incoming {
            let last = match dirs[din].sections.last() {
                Some(s) => s.clone(),
                None => continue,
            };
            let h_in = lanes[last[0]].path.tangent_at(lanes[last[0]].path.len);
            dirs[din].phase = usize::from(h_in.perp_dot(axis).abs() > std::f64::consts::FRAC_1_SQRT_2);
            let in_edge_dirs: Vec<usize> = edge_dirs.iter().find(|d| d.contains(&din)).map(|d| d.to_vec()).unwrap_or_default();
            let mut options = Vec::new();
            for &dout in &outgoing {
                if in_edge_dirs.contains(&dout) {
                    continue;
                }
                let first = &dirs[dout].sections[0];
                let h_out = lanes[first[0]].path.tangent_at(0.0);
                let delta = normalize_angle(h_out.y.atan2(h_out.x) - h_in.y.atan2(h_in.x));
                if delta.abs() > 2.6 {
                    continue;
                }
                let turn = if delta.abs() < 0.6 {
                    Turn::Straight
                } else if delta > 0.0 {
                    Turn::Left
                } else {
                    Turn::Right
                };
                options.push((turn, dout));
            }
            let n_in = dirs[din].n;
            let has_straight = options.iter().any(|o| o.0 == Turn::Straight);
            let turn_lane = n_in >= 2 && has_straight && rng.random::<f64>() < cfg.turn_lane_share;
            let mut exits = Vec::new();
            let mut served = vec![false; n_in];
            let mut plans: Vec<Movement> = Vec::new();
            for &(turn, dout) in &options {
                let n_out = dirs[dout].n;
                let pairs: Vec<(usize, usize)> = match turn {
                    Turn::Straight => {
                        let off = usize::from(turn_lane);
                        (off..n_in).map(|i| (i, (i - off).min(n_out - 1))).collect()
                    }
                    Turn::Left => vec![(0, 0)],
                    Turn::Right => vec![(n_in - 1, n_out - 1)],
                };
                for p in &pairs {
                    served[p.0] = true;
                }
                plans.push((turn, dout, pairs));
            }
            // Lanes without a movement (3-lane T stems) join the nearer turn.
            for (i, s) in served.iter().enumerate() {
                if !*s {
                    let want = if 2 * i < n_in { Turn::Left } else { Turn::Right };
                    if let Some(p) = plans.iter_mut().find(|p| p.0 == want) {
                        let n_out = dirs[p.1].n;
                        p.2.push((i, i.min(n_out - 1)));
                    } else if let Some(p) = plans.first_mut() {
                        let n_out = dirs[p.1].n;
                        p.2.push((i, i.min(n_out - 1)));
                    }
                }
            }
            for (turn, dout, pairs) in plans {
                let mut conns = Vec::new();
                for (i, j) in pairs {
                    let (from, to) = (last[i], dirs[dout].sections[0][j]);
                    let (fp, tp) = (&lanes[from].path, &lanes[to].path);
                    let pts = connector(*fp.pts.last().unwrap_or(&DVec2::ZERO), fp.tangent_at(fp.len), tp.pts[0], tp.tangent_at(0.0));
                    let path = Path::new(pts);
                    let (lb, rb) = boundaries(&path, w);
                    let id = lanes.len();
                    lanes.push(SimLane {
                        path,
                        role: Role::Connector { node: v, turn },
                        succ: vec![to],
                        pred: vec![from],
                        left: None,
                        right: None,
                        limit: lanes[from].limit.min(lanes[to].limit),
                        end: EndControl::Free,
                        conflicts: vec![],
                        conflicts_wide: vec![],
                        left_boundary: lb,
                        right_boundary: rb,
                    });
                    lanes[from].succ.push(id);
                    lanes[to].pred.push(id);
                    connectors_at[v].push(id);
                    conns.push((i, id));
                }
                exits.push((turn, dout, conns));
            }
            dirs[din].exits = exits;
        }
        // Unsignalised: T junctions give the through street priority (two-way stop); 4-way ones
        // are all-way stops or, half of them, two-way stops with the phase-0 street as priority.
        if nodes[v].signal.is_none() {
            let straight = |d: usize| dirs[d].exits.iter().any(|e| e.0 == Turn::Straight);
            let two_way = if incoming.len() == 3 { incoming.iter().any(|&d| straight(d)) } else { rng.random::<f64>() < 0.5 };
            if two_way {
                nodes[v].two_way = true;
                let majors: Vec<bool> =
                    incoming.iter().map(|&d| if incoming.len() == 3 { straight(d) } else { dirs[d].phase == 0 }).collect();
                for (&d, m) in incoming.iter().zip(majors) {
                    dirs[d].major = m;
                }
            }
        }
        // Intersection surface.
        let ring = Polygon::new(intersection_ring(nodes[v].pos, &node_corners[v]));
        // Where a connector leaves the square-cornered surface (acute corners), its lane strip is
        // drivable surface too.
        for &c in &connectors_at[v] {
            let l = &lanes[c];
            if l.path.pts.iter().any(|p| !ring.contains(*p)) {
                let mut strip = l.left_boundary.clone();
                strip.extend(l.right_boundary.iter().rev());
                roads.push(Polygon::new(strip));
            }
        }
        if ring.points.len() >= 3 {
            roads.push(ring);
        }
    }
    // Conflicts between connectors of one node.
    for conns in &connectors_at {
        for (x, &a) in conns.iter().enumerate() {
            for &b in &conns[x + 1..] {
                let d = conflict_distance(&lanes[a].path.pts, &lanes[b].path.pts, 3.4, 5.5);
                if d < 3.4 {
                    lanes[a].conflicts.push(b);
                    lanes[b].conflicts.push(a);
                }
                if d < 5.5 {
                    lanes[a].conflicts_wide.push(b);
                    lanes[b].conflicts_wide.push(a);
                }
            }
        }
    }
    let entries: Vec<usize> = dirs
        .iter()
        .enumerate()
        .filter(|(di, _)| edges.iter().enumerate().any(|(k, e)| e.stub && edge_dirs[k][0] == *di))
        .flat_map(|(_, d)| d.sections[0].clone())
        .collect();
    // Center: the grid node nearest the bounding-box centre.
    let mid = DVec2::new(bx as f64 * bl * 0.5, by as f64 * bl * 0.5);
    let center = nodes[..n_grid].iter().map(|n| n.pos).min_by(|a, b| a.distance(mid).total_cmp(&b.distance(mid))).unwrap_or(mid);

    let map_lanes: Vec<Lane> = lanes
        .iter()
        .enumerate()
        .map(|(i, l)| Lane {
            id: i as u64,
            centerline: l.path.pts.clone(),
            left_boundary: l.left_boundary.clone(),
            right_boundary: l.right_boundary.clone(),
            successors: l.succ.iter().map(|&x| x as u64).collect(),
            predecessors: l.pred.iter().map(|&x| x as u64).collect(),
            left_neighbors: l.left.iter().map(|&x| x as u64).collect(),
            right_neighbors: l.right.iter().map(|&x| x as u64).collect(),
            speed_limit: Some(l.limit),
            is_intersection: matches!(l.role, Role::Connector { .. }),
        })
        .collect();
    let map = Map::new(roads, crosswalks, map_lanes, lines).map_err(|e| e.to_string())?;
    Ok(Network { lanes, dirs, nodes, driveways, parking, entries, center, map: Arc::new(map), lane_km })
}

/// The intersection surface: street-end corners in counter-clockwise order, joined at the points
/// where neighbouring curbs meet (square corners), falling back to the convex hull.
fn intersection_ring(center: DVec2, ends: &[(DVec2, DVec2, DVec2)]) -> Vec<DVec2> {
    let mut order: Vec<&(DVec2, DVec2, DVec2)> = ends.iter().collect();
    order.sort_by(|a, b| a.0.y.atan2(a.0.x).total_cmp(&b.0.y.atan2(b.0.x)));
    let mut ring = Vec::new();
    for (i, a) in order.iter().enumerate() {
        let b = order[(i + 1) % order.len()];
        ring.push(a.1);
        ring.push(a.2);
        // Curb of `a`'s left side (towards b) and of `b`'s right side, both running away from the node.
        let (p, d) = (a.2, a.0);
        let (q, e) = (b.1, b.0);
        let den = d.perp_dot(e);
        if den.abs() > 0.3 {
            // p − d·t = q − e·u  (walking back towards the node from the corners).
            let t = (q - p).perp_dot(-e) / (-d).perp_dot(-e);
            let u = (p - q).perp_dot(-d) / (-e).perp_dot(-d);
            let x = p - d * t;
            if t > 0.0 && u > 0.0 && x.distance(center) < 3.0 * p.distance(center) {
                ring.push(x);
            }
        }
    }
    let poly = Polygon::new(ring.clone());
    if poly.signed_area() > 0.0 && order.iter().all(|e| poly.contains(center + (e.1 + e.2 - 2.0 * center) * 0.25)) {
        ring
    } else {
        convex_hull(order.iter().flat_map(|e| [e.1, e.2]).collect())
    }
}

fn boundaries(p: &Path, w: f64) -> (Vec<DVec2>, Vec<DVec2>) {
    let lb = p.pts.iter().zip(&p.cum).map(|(q, &s)| *q + p.tangent_at(s).perp() * (0.5 * w)).collect();
    let rb = p.pts.iter().zip(&p.cum).map(|(q, &s)| *q - p.tangent_at(s).perp() * (0.5 * w)).collect();
    (lb, rb)
}

fn is_border(v: usize, bx: usize, by: usize) -> bool {
    let (i, j) = (v % (bx + 1), v / (bx + 1));
    i == 0 || j == 0 || i == bx || j == by
}

fn is_corner(v: usize, bx: usize, by: usize) -> bool {
    let (i, j) = (v % (bx + 1), v / (bx + 1));
    (i == 0 || i == bx) && (j == 0 || j == by)
}

fn connected(n: usize, edges: &[Edge], removed: &[bool]) -> bool {
    let mut seen = vec![false; n];
    let mut stack = vec![0];
    seen[0] = true;
    while let Some(v) = stack.pop() {
        for (k, e) in edges.iter().enumerate() {
            if removed[k] {
                continue;
            }
            let o = if e.a == v {
                e.b
            } else if e.b == v {
                e.a
            } else {
                continue;
            };
            if o < n && !seen[o] {
                seen[o] = true;
                stack.push(o);
            }
        }
    }
    seen.iter().all(|s| *s)
}

impl Network {
    /// The lane of direction `dir`, lane index `idx`, in the section after `section` (if any).
    pub fn next_section(&self, dir: usize, section: usize, idx: usize) -> Option<usize> {
        self.dirs[dir].sections.get(section + 1).and_then(|s| s.get(idx)).copied()
    }

    /// Remaining street length from station `s` of road lane `lane` to its direction's end.
    pub fn dist_to_dir_end(&self, lane: usize, s: f64) -> f64 {
        let mut d = self.lanes[lane].path.len - s;
        if let Role::Road { dir, section, idx } = self.lanes[lane].role {
            for sec in &self.dirs[dir].sections[section + 1..] {
                d += self.lanes[sec[idx]].path.len;
            }
        }
        d
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn square_corners_for_a_plus_crossing() {
        let (t, h) = (10.0, 4.0);
        let ends = [
            (DVec2::X, DVec2::new(t, -h), DVec2::new(t, h)),
            (DVec2::Y, DVec2::new(h, t), DVec2::new(-h, t)),
            (-DVec2::X, DVec2::new(-t, h), DVec2::new(-t, -h)),
            (-DVec2::Y, DVec2::new(-h, -t), DVec2::new(h, -t)),
        ];
        let ring = intersection_ring(DVec2::ZERO, &ends);
        assert_eq!(ring.len(), 12, "{ring:?}");
        assert!(ring.iter().any(|p| p.distance(DVec2::new(h, h)) < 1e-9));
    }
}

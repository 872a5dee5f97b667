//! Stage 1: the street graph — grid nodes, streets with lane counts, speed limits and parking
//! sides, removed and curved streets (irregular maps), border stubs.

use glam::DVec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Edge, NetworkBuilder, Node};
use crate::config::{MPH, MapConfig, MapKind};

/// Curved streets bulge sideways by a share of their length drawn from this range.
const BULGE_SHARE: std::ops::Range<f64> = 0.1..0.2;
/// Irregular maps keep at least this many approaches at every node when removing streets (a
/// border node counts its stub, a corner node its two stubs).
const MIN_DEGREE: usize = 3;

/// Lane counts and speed limits shared by every street of a grid column and of a grid row.
struct Axes {
    col_lanes: Vec<usize>,
    row_lanes: Vec<usize>,
    col_limit: Vec<f64>,
    row_limit: Vec<f64>,
}

/// Lanes per direction in `lanes_min..=lanes_max`, favouring 1–2 lanes (weight 1/k).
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

/// A speed limit, a multiple of 5 mph within the configured range, m/s.
fn limit_choice(rng: &mut ChaCha8Rng, cfg: &MapConfig) -> f64 {
    let lo = (cfg.speed_limit_min_mph / 5.0).ceil() as i64;
    let hi = (cfg.speed_limit_max_mph / 5.0).floor() as i64;
    if hi < lo {
        return cfg.speed_limit_max_mph * MPH;
    }
    rng.random_range(lo..=hi) as f64 * 5.0 * MPH
}

/// Curb parking on each side of a street, drawn by `parking_share`.
fn park(rng: &mut ChaCha8Rng, cfg: &MapConfig) -> [bool; 2] {
    [rng.random::<f64>() < cfg.parking_share, rng.random::<f64>() < cfg.parking_share]
}

fn is_border(v: usize, bx: usize, by: usize) -> bool {
    let (i, j) = (v % (bx + 1), v / (bx + 1));
    i == 0 || j == 0 || i == bx || j == by
}

fn is_corner(v: usize, bx: usize, by: usize) -> bool {
    let (i, j) = (v % (bx + 1), v / (bx + 1));
    (i == 0 || i == bx) && (j == 0 || j == by)
}

/// Whether the grid nodes `0..n` are connected by the edges not `removed`.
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

impl NetworkBuilder<'_> {
    /// Stage 1. Produces `nodes` (grid nodes, then stub ends), `n_grid` and `edges` (streets,
    /// then border stubs pointing inwards).
    pub(super) fn nodes(&mut self) {
        let axes = self.grid();
        if self.cfg.kind == MapKind::Irregular {
            self.remove_streets();
            self.curve_streets();
        }
        self.border_stubs(&axes);
    }

    fn gid(&self, i: usize, j: usize) -> usize {
        j * (self.cfg.blocks_x as usize + 1) + i
    }

    /// Grid nodes (jittered on irregular maps), per-row/column lane counts and limits, and the
    /// streets between neighbouring nodes.
    fn grid(&mut self) -> Axes {
        let cfg = self.cfg;
        let bx = cfg.blocks_x as usize;
        let by = cfg.blocks_y as usize;
        let bl = cfg.block_length;
        let irregular = cfg.kind == MapKind::Irregular;
        let rng = &mut *self.rng;
        for j in 0..=by {
            for i in 0..=bx {
                let mut p = DVec2::new(i as f64 * bl, j as f64 * bl);
                if irregular {
                    p += DVec2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * (cfg.jitter * bl);
                }
                self.nodes.push(Node { pos: p, signal: None, two_way: false });
            }
        }
        self.n_grid = self.nodes.len();
        let col_lanes: Vec<usize> = (0..=bx).map(|_| lanes_choice(rng, cfg)).collect();
        let row_lanes: Vec<usize> = (0..=by).map(|_| lanes_choice(rng, cfg)).collect();
        let col_limit: Vec<f64> = (0..=bx).map(|_| limit_choice(rng, cfg)).collect();
        let row_limit: Vec<f64> = (0..=by).map(|_| limit_choice(rng, cfg)).collect();
        let gid = |i: usize, j: usize| j * (bx + 1) + i;
        for j in 0..=by {
            for i in 0..=bx {
                if i < bx {
                    let pk = park(rng, cfg);
                    self.edges.push(Edge {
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
                    let pk = park(rng, cfg);
                    self.edges.push(Edge {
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
        Axes { col_lanes, row_lanes, col_limit, row_limit }
    }

    /// Irregular maps: removes `removed_share` of the streets in a random order where both ends
    /// keep at least [`MIN_DEGREE`] approaches and the grid stays connected (T intersections).
    fn remove_streets(&mut self) {
        let cfg = self.cfg;
        let (bx, by) = (cfg.blocks_x as usize, cfg.blocks_y as usize);
        let n_grid = self.n_grid;
        let rng = &mut *self.rng;
        let edges = &mut self.edges;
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
            if deg(edges[e].a, &removed) < MIN_DEGREE || deg(edges[e].b, &removed) < MIN_DEGREE || !connected(n_grid, edges, &removed) {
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
    }

    /// Irregular maps: bends `curved_share` of the streets into quadratic Bézier curves.
    fn curve_streets(&mut self) {
        let cfg = self.cfg;
        let rng = &mut *self.rng;
        for e in self.edges.iter_mut() {
            if rng.random::<f64>() < cfg.curved_share {
                let (pa, pb) = (self.nodes[e.a].pos, self.nodes[e.b].pos);
                let bulge = rng.random_range(BULGE_SHARE) * pa.distance(pb) * if rng.random::<bool>() { 1.0 } else { -1.0 };
                e.ctrl = Some((pa + pb) * 0.5 + (pb - pa).normalize().perp() * bulge);
            }
        }
    }

    /// Entry/exit stubs of `stub_length` outwards from every border node (two at corners), with
    /// the lane count and limit of their row or column; stubs point inwards (a = border end).
    fn border_stubs(&mut self, axes: &Axes) {
        let cfg = self.cfg;
        let (bx, by) = (cfg.blocks_x as usize, cfg.blocks_y as usize);
        for j in 0..=by {
            for i in 0..=bx {
                let v = self.gid(i, j);
                let mut outs = Vec::new();
                if i == 0 {
                    outs.push((-DVec2::X, axes.row_lanes[j], axes.row_limit[j]));
                }
                if i == bx {
                    outs.push((DVec2::X, axes.row_lanes[j], axes.row_limit[j]));
                }
                if j == 0 {
                    outs.push((-DVec2::Y, axes.col_lanes[i], axes.col_limit[i]));
                }
                if j == by {
                    outs.push((DVec2::Y, axes.col_lanes[i], axes.col_limit[i]));
                }
                for (d, n, limit) in outs {
                    let s = self.nodes.len();
                    self.nodes.push(Node { pos: self.nodes[v].pos + d * cfg.stub_length, signal: None, two_way: false });
                    let pk = park(self.rng, cfg);
                    // Stubs point inwards: a = border end, b = grid node.
                    self.edges.push(Edge { a: s, b: v, n, limit, ctrl: None, park: pk, stub: true });
                }
            }
        }
    }
}

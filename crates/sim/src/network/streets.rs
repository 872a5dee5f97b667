//! Stage 2: each street's reference curve, its trims at the intersections, and where its
//! driveways go.

use glam::DVec2;
use rand::Rng;

use super::{CROSSWALK, CURB_RADIUS, Edge, NetworkBuilder};
use crate::geom::{Path, resample};

/// A crossing street bounds an intersection only if the sine of its angle to this street is at
/// least this (the collinear continuation does not).
const MIN_CROSSING_SIN: f64 = 0.35;
/// The sine used to widen the trim for an oblique crossing is clamped to at least this (so a
/// shallow crossing does not trim a street without bound).
const TRIM_SIN_FLOOR: f64 = 0.7;
/// Driveways keep at least this distance from the trimmed street ends, m.
const DRIVEWAY_END_MARGIN: f64 = 24.0;
/// Driveways of one street are at least this far apart (either side), m.
const DRIVEWAY_SPACING: f64 = 28.0;
/// Tries per planned driveway to find a station respecting [`DRIVEWAY_SPACING`].
const DRIVEWAY_TRIES: usize = 4;

/// A quadratic Bézier `a → b` with control point `c`, sampled finely and resampled every `step` m.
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

impl NetworkBuilder<'_> {
    /// Stage 2. Produces `refs` (each edge's reference curve, a → b, sampled every 1 m when
    /// curved, 2 m when straight), `trims` (per edge end at an intersection: the crossing
    /// streets' half width + curb radius + crosswalk) and `driveway_plan` (stations and sides,
    /// `driveways_per_km` on average, none on stubs).
    pub(super) fn streets(&mut self) {
        self.refs = self
            .edges
            .iter()
            .map(|e| {
                let (pa, pb) = (self.nodes[e.a].pos, self.nodes[e.b].pos);
                let pts = match e.ctrl {
                    Some(c) => bezier2(pa, c, pb, 1.0),
                    None => resample(&[pa, pb], 2.0),
                };
                Path::new(pts)
            })
            .collect();
        self.trims = self.trims();
        self.driveway_plan = self.plan_driveways();
    }

    /// Direction of edge `k` at its `a` end (`at_a`) or `b` end, pointing away from the node.
    fn away(&self, k: usize, at_a: bool) -> DVec2 {
        let refs = &self.refs;
        if at_a { refs[k].tangent_at(0.0) } else { -refs[k].tangent_at(refs[k].len) }
    }

    /// Per edge, the length cut off at its a and b ends (0 at stub ends).
    fn trims(&self) -> Vec<[f64; 2]> {
        let edges = &self.edges;
        let w = self.cfg.lane_width;
        let half_width = |e: &Edge, side: usize| e.half_width(side, w);
        let mut trims = vec![[0.0f64; 2]; edges.len()];
        for (k, e) in edges.iter().enumerate() {
            for (end, v) in [(0usize, e.a), (1usize, e.b)] {
                if self.is_stub(v) {
                    continue;
                }
                let dk = self.away(k, end == 0);
                let mut t: f64 = 0.0;
                for (m, f) in edges.iter().enumerate() {
                    if m == k || (f.a != v && f.b != v) {
                        continue;
                    }
                    let df = self.away(m, f.a == v);
                    // Only crossing streets bound the intersection; the collinear continuation does not.
                    let sin = dk.perp_dot(df).abs();
                    if sin < MIN_CROSSING_SIN {
                        continue;
                    }
                    let hw = half_width(f, 0).max(half_width(f, 1));
                    t = t.max(hw / sin.max(TRIM_SIN_FLOOR));
                }
                trims[k][end] = t + CURB_RADIUS + CROSSWALK;
            }
        }
        trims
    }

    /// Per edge: driveway (station, side) pairs sorted by station, side 0 = right of a→b.
    fn plan_driveways(&mut self) -> Vec<Vec<(f64, usize)>> {
        let cfg = self.cfg;
        let rng = &mut *self.rng;
        let mut dw_plan: Vec<Vec<(f64, usize)>> = vec![Vec::new(); self.edges.len()];
        for (k, e) in self.edges.iter().enumerate() {
            if e.stub {
                continue;
            }
            let (lo, hi) = (self.trims[k][0] + DRIVEWAY_END_MARGIN, self.refs[k].len - self.trims[k][1] - DRIVEWAY_END_MARGIN);
            if hi <= lo {
                continue;
            }
            let expected = cfg.driveways_per_km * (hi - lo + 2.0 * DRIVEWAY_END_MARGIN) / 1000.0;
            let mut count = expected.floor() as usize;
            if rng.random::<f64>() < expected.fract() {
                count += 1;
            }
            for _ in 0..count * DRIVEWAY_TRIES {
                if dw_plan[k].len() >= count {
                    break;
                }
                let s = rng.random_range(lo..hi);
                if dw_plan[k].iter().all(|(t, _)| (t - s).abs() > DRIVEWAY_SPACING) {
                    dw_plan[k].push((s, rng.random_range(0..2)));
                }
            }
            dw_plan[k].sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        dw_plan
    }
}

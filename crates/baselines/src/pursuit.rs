use actorcast_scene::DVec2;
use serde::{Deserialize, Serialize};

use crate::error::BaselineError;

/// Pure Pursuit (Coulter 1992) with dynamic lookahead (Chen & Tan 1999): the lookahead distance grows
/// with speed, L = clamp(k·v, L_min, L_max).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PurePursuitConfig {
    /// k, seconds (default 0.8 s: at 10 m/s the vehicle aims 8 m ahead).
    pub lookahead_gain: f64,
    /// L_min, metres (default 3 m, so slow vehicles do not oscillate).
    pub lookahead_min: f64,
    /// L_max, metres (default 20 m).
    pub lookahead_max: f64,
    /// Largest path curvature the kinematic vehicle can drive, 1/m (default 0.25: 4 m turning
    /// radius, a car's).
    pub max_curvature: f64,
    /// Integration substeps per output step (default 5: 50 Hz at the 10 Hz grid).
    pub substeps: usize,
}

impl Default for PurePursuitConfig {
    fn default() -> Self {
        Self { lookahead_gain: 0.8, lookahead_min: 3.0, lookahead_max: 20.0, max_curvature: 0.25, substeps: 5 }
    }
}

impl PurePursuitConfig {
    /// Checks the numbers make sense.
    pub fn validate(&self) -> Result<(), BaselineError> {
        let bad = |field, reason: String| Err(BaselineError::Invalid { record: "pure pursuit config".into(), field, reason });
        if !(self.lookahead_gain.is_finite() && self.lookahead_gain >= 0.0) {
            return bad("lookahead_gain", format!("{} is not ≥ 0", self.lookahead_gain));
        }
        if !(self.lookahead_min.is_finite() && self.lookahead_min > 0.0) {
            return bad("lookahead_min", format!("{} m is not positive", self.lookahead_min));
        }
        if !(self.lookahead_max.is_finite() && self.lookahead_max >= self.lookahead_min) {
            return bad("lookahead_max", format!("{} m is below lookahead_min", self.lookahead_max));
        }
        if !(self.max_curvature.is_finite() && self.max_curvature > 0.0) {
            return bad("max_curvature", format!("{} 1/m is not positive", self.max_curvature));
        }
        if self.substeps == 0 || self.substeps > 1000 {
            return bad("substeps", format!("{} is not in 1..=1000", self.substeps));
        }
        Ok(())
    }

    /// The lookahead distance at speed `v`.
    pub fn lookahead(&self, v: f64) -> f64 {
        (self.lookahead_gain * v.abs()).clamp(self.lookahead_min, self.lookahead_max)
    }
}

/// A polyline with cumulative arc length, extended straight past its end.
pub(crate) struct ArcPath<'a> {
    pts: &'a [DVec2],
    cum: Vec<f64>,
}

impl<'a> ArcPath<'a> {
    /// `pts` must hold at least two points with a non-degenerate last segment (checked by callers).
    pub(crate) fn new(pts: &'a [DVec2]) -> Self {
        let mut cum = Vec::with_capacity(pts.len());
        let mut s = 0.0;
        cum.push(0.0);
        for w in pts.windows(2) {
            s += w[0].distance(w[1]);
            cum.push(s);
        }
        Self { pts, cum }
    }

    pub(crate) fn length(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    fn end_direction(&self) -> DVec2 {
        let n = self.pts.len();
        (self.pts[n - 1] - self.pts[n - 2]).normalize_or(DVec2::X)
    }

    /// The point at arc length `s` (clamped at 0; linear extrapolation past the end).
    pub(crate) fn point_at(&self, s: f64, hint: usize) -> DVec2 {
        let s = s.max(0.0);
        let total = self.length();
        if s >= total {
            return self.pts[self.pts.len() - 1] + self.end_direction() * (s - total);
        }
        let mut i = hint.min(self.pts.len() - 2);
        while i + 1 < self.cum.len() - 1 && self.cum[i + 1] < s {
            i += 1;
        }
        while i > 0 && self.cum[i] > s {
            i -= 1;
        }
        let len = self.cum[i + 1] - self.cum[i];
        let u = if len > 0.0 { (s - self.cum[i]) / len } else { 0.0 };
        self.pts[i].lerp(self.pts[i + 1], u)
    }

    /// Projection of `p` on the path searched forward from segment `seg` over at most `window`
    /// segments (progress is monotone): (arc length, segment index). Past the end, the projection
    /// onto the straight extension.
    pub(crate) fn project_forward(&self, p: DVec2, seg: usize, window: usize) -> (f64, usize) {
        let last = self.pts.len() - 2;
        let mut best = (f64::INFINITY, self.cum[seg.min(last)], seg.min(last));
        for i in seg.min(last)..=(seg + window).min(last) {
            let (a, b) = (self.pts[i], self.pts[i + 1]);
            let ab = b - a;
            let len2 = ab.length_squared();
            let u = if len2 > 0.0 { ((p - a).dot(ab) / len2).max(0.0) } else { 0.0 };
            // The last segment extends past its end.
            let u = if i == last { u } else { u.min(1.0) };
            let q = a + ab * u;
            let d2 = q.distance_squared(p);
            if d2 < best.0 {
                best = (d2, self.cum[i] + u * len2.sqrt(), i);
            }
        }
        (best.1, best.2)
    }

    /// Total absolute heading change over the first `s_max` metres, radians (straightness).
    pub(crate) fn turning(&self, s_max: f64) -> f64 {
        let mut total = 0.0;
        let mut prev: Option<f64> = None;
        for (i, w) in self.pts.windows(2).enumerate() {
            if self.cum[i] > s_max {
                break;
            }
            let d = w[1] - w[0];
            if d.length_squared() < 1e-12 {
                continue;
            }
            let h = d.y.atan2(d.x);
            if let Some(p) = prev {
                total += actorcast_scene::normalize_angle(h - p).abs();
            }
            prev = Some(h);
        }
        total
    }
}

/// Distance travelled over `[t, t + h]` with speed `max(v0 + a·τ, 0)`, and the speed at `t`.
pub(crate) fn travel(v0: f64, a: f64, t: f64, h: f64) -> (f64, f64) {
    let v_start = (v0 + a * t).max(0.0);
    let v_end = v0 + a * (t + h);
    let ds = if v_end >= 0.0 {
        0.5 * (v_start + v_end) * h
    } else if v_start <= 0.0 {
        0.0
    } else {
        // Stops within the step (a < 0): v²/(2|a|), 0 once stopped.
        v_start * v_start / (2.0 * a.abs())
    };
    (ds.max(0.0), v_start)
}

/// Simulates a kinematic vehicle (position, heading; curvature limited to `max_curvature`) that
/// starts at `start` with `heading` and follows `path` (world polyline, ≥ 2 points) with Pure
/// Pursuit, at speed `max(v0 + accel·t, 0)`. Returns the positions at `dt, 2·dt, …, steps·dt`.
///
/// Each substep aims at the path point one lookahead distance L = clamp(k·v, L_min, L_max) beyond the
/// vehicle's projection on the path, steers with the pure-pursuit curvature κ = 2·sin α / d
/// (α: bearing of the target in the vehicle frame, d: distance to it) and moves along the exact arc.
/// Past the path's end the path continues straight along its last segment (constant heading). On a
/// circle started on it and tangent, κ = 1/R exactly, so the arc is followed without lag.
pub fn follow_path(
    path: &[DVec2],
    start: DVec2,
    heading: f64,
    v0: f64,
    accel: f64,
    steps: usize,
    dt: f64,
    cfg: &PurePursuitConfig,
) -> Vec<DVec2> {
    follow_path_with(path, start, heading, steps, dt, cfg, |_, t, h| travel(v0, accel, t, h))
}

/// [`follow_path`] with a given progress profile: `distance[k]` is the distance travelled along the
/// path from the start to step `k + 1` (non-decreasing; a decrease counts as standing still), covered
/// at uniform speed within each step. Returns `distance.len()` positions.
pub fn follow_path_distances(path: &[DVec2], start: DVec2, heading: f64, distance: &[f64], dt: f64, cfg: &PurePursuitConfig) -> Vec<DVec2> {
    let sub = cfg.substeps.max(1) as f64;
    // Running maximum of the finite distances: never backwards, a non-finite entry stands still.
    let mut reached = 0.0f64;
    let clean: Vec<f64> = distance
        .iter()
        .map(|&d| {
            if d.is_finite() {
                reached = reached.max(d);
            }
            reached
        })
        .collect();
    follow_path_with(path, start, heading, clean.len(), dt, cfg, |k, _, _| {
        let ds = clean[k] - if k == 0 { 0.0 } else { clean[k - 1] };
        (ds / sub, ds / dt)
    })
}

/// The pure-pursuit loop; `step_travel(k, t, h)` gives the distance covered in the substep of length
/// `h` starting at time `t` within step `k`, and the speed used for the lookahead.
fn follow_path_with(
    path: &[DVec2],
    start: DVec2,
    heading: f64,
    steps: usize,
    dt: f64,
    cfg: &PurePursuitConfig,
    mut step_travel: impl FnMut(usize, f64, f64) -> (f64, f64),
) -> Vec<DVec2> {
    let mut out = Vec::with_capacity(steps);
    if path.len() < 2 || !(dt.is_finite() && dt > 0.0) {
        out.resize(steps, start);
        return out;
    }
    let arc = ArcPath::new(path);
    let sub = cfg.substeps.max(1);
    let h = dt / sub as f64;
    let (mut p, mut th) = (start, heading);
    let (_, mut seg) = arc.project_forward(p, 0, path.len());
    let mut t = 0.0;
    for k in 0..steps {
        for _ in 0..sub {
            let (ds, v) = step_travel(k, t, h);
            t += h;
            if ds <= 0.0 {
                continue;
            }
            let (s_proj, new_seg) = arc.project_forward(p, seg, 8);
            seg = new_seg;
            let target = arc.point_at(s_proj + cfg.lookahead(v), seg);
            let d = target - p;
            let d2 = d.length_squared();
            let (sn, cs) = th.sin_cos();
            // Target's lateral offset in the vehicle frame (y left).
            let local_y = -sn * d.x + cs * d.y;
            let kappa = if d2 > 1e-12 { (2.0 * local_y / d2).clamp(-cfg.max_curvature, cfg.max_curvature) } else { 0.0 };
            let dth = kappa * ds;
            let chord = if dth.abs() > 1e-9 { 2.0 * (0.5 * dth).sin() / kappa } else { ds };
            p += DVec2::from_angle(th + 0.5 * dth) * chord;
            th += dth;
        }
        out.push(p);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn travel_profiles() {
        // Constant speed.
        assert!((travel(10.0, 0.0, 0.3, 0.1).0 - 1.0).abs() < 1e-12);
        // Braking to a stop at 2 m/s² from 1 m/s: stops after 0.5 s, 0.25 m.
        let total: f64 = (0..10).map(|k| travel(1.0, -2.0, k as f64 * 0.1, 0.1).0).sum();
        assert!((total - 0.25).abs() < 1e-9, "{total}");
        // Accelerating.
        assert!((travel(0.0, 2.0, 0.0, 1.0).0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn distance_profile_matches_the_speed_profile() {
        // The same travel given as per-step distances reproduces the (v, a) run, and the positions
        // lie at those distances along a straight path.
        let path = [DVec2::new(0.0, 0.0), DVec2::new(300.0, 0.0)];
        let cfg = PurePursuitConfig::default();
        let (v0, a) = (8.0, -1.5);
        let a_run = follow_path(&path, DVec2::ZERO, 0.0, v0, a, 30, 0.1, &cfg);
        let sub = cfg.substeps.max(1);
        let mut d = Vec::new();
        let mut acc = 0.0;
        for k in 0..30 {
            acc += (0..sub).map(|j| travel(v0, a, (k * sub + j) as f64 * 0.1 / sub as f64, 0.1 / sub as f64).0).sum::<f64>();
            d.push(acc);
        }
        let b_run = follow_path_distances(&path, DVec2::ZERO, 0.0, &d, 0.1, &cfg);
        for ((p, q), dk) in a_run.iter().zip(&b_run).zip(&d) {
            assert!(p.distance(*q) < 1e-9 && (q.x - dk).abs() < 1e-9 && q.y.abs() < 1e-9, "{p} {q} {dk}");
        }
        // A decreasing or non-finite profile stands still instead of reversing.
        let still = follow_path_distances(&path, DVec2::ZERO, 0.0, &[1.0, 0.5, f64::NAN, 2.0], 0.1, &cfg);
        assert!((still[1].x - 1.0).abs() < 1e-9 && (still[2].x - 1.0).abs() < 1e-9 && (still[3].x - 2.0).abs() < 1e-9);
    }

    #[test]
    fn converges_onto_an_offset_straight_path() {
        let path = [DVec2::new(0.0, 0.0), DVec2::new(200.0, 0.0)];
        let cfg = PurePursuitConfig::default();
        let pts = follow_path(&path, DVec2::new(0.0, 2.0), 0.0, 10.0, 0.0, 30, 0.1, &cfg);
        let last = pts[29];
        assert!(last.y.abs() < 0.3, "still {} m off the lane after 3 s", last.y);
        assert!((last.x - 30.0).abs() < 0.5, "{last:?}");
        // Monotone progress, no overshoot beyond the lane by more than 10 cm.
        assert!(pts.windows(2).all(|w| w[1].x > w[0].x));
        assert!(pts.iter().all(|p| p.y > -0.1), "overshoot");
    }

    #[test]
    fn past_the_end_goes_straight_and_zero_speed_stays() {
        let path = [DVec2::new(0.0, 0.0), DVec2::new(5.0, 0.0)];
        let pts = follow_path(&path, DVec2::ZERO, 0.0, 10.0, 0.0, 30, 0.1, &PurePursuitConfig::default());
        assert!((pts[29] - DVec2::new(30.0, 0.0)).length() < 1e-6, "{:?}", pts[29]);
        let pts = follow_path(&path, DVec2::new(1.0, 1.0), 0.3, 0.0, 0.0, 5, 0.1, &PurePursuitConfig::default());
        assert!(pts.iter().all(|p| *p == DVec2::new(1.0, 1.0)));
        // Degenerate path or dt: stationary, no panic.
        assert_eq!(follow_path(&path[..1], DVec2::ZERO, 0.0, 5.0, 0.0, 3, 0.1, &PurePursuitConfig::default()).len(), 3);
        assert_eq!(follow_path(&path, DVec2::ZERO, 0.0, 5.0, 0.0, 3, f64::NAN, &PurePursuitConfig::default()), vec![DVec2::ZERO; 3]);
    }
}

//! Polyline paths with arc length, projection and curvature; Bézier sampling.

use glam::DVec2;

/// A polyline with cumulative arc length (the centerline of one simulated lane).
#[derive(Debug, Clone)]
pub(crate) struct Path {
    pub pts: Vec<DVec2>,
    pub cum: Vec<f64>,
    pub len: f64,
    /// Unsigned curvature at each point, 1/m.
    pub kappa: Vec<f64>,
}

impl Path {
    pub fn new(pts: Vec<DVec2>) -> Self {
        let mut cum = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        for (i, p) in pts.iter().enumerate() {
            if i > 0 {
                acc += p.distance(pts[i - 1]);
            }
            cum.push(acc);
        }
        let n = pts.len();
        let mut raw = vec![0.0; n];
        for i in 1..n.saturating_sub(1) {
            raw[i] = menger(pts[i - 1], pts[i], pts[i + 1]);
        }
        if n >= 3 {
            raw[0] = raw[1];
            raw[n - 1] = raw[n - 2];
        }
        // Max over a ±2 point window: conservative for speed planning.
        let kappa = (0..n).map(|i| raw[i.saturating_sub(2)..(i + 3).min(n)].iter().copied().fold(0.0, f64::max)).collect();
        Self { pts, cum, len: acc, kappa }
    }

    /// Segment index `k` with `cum[k] <= s < cum[k+1]` (clamped).
    pub fn seg_of(&self, s: f64) -> usize {
        let n = self.pts.len();
        if n < 2 || s <= 0.0 {
            return 0;
        }
        match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(k) => k.min(n - 2),
            Err(k) => (k.saturating_sub(1)).min(n - 2),
        }
    }

    /// Point at arc length `s`, extrapolated along the end tangents outside `[0, len]`.
    pub fn point_at(&self, s: f64) -> DVec2 {
        let k = self.seg_of(s);
        let (a, b) = (self.pts[k], self.pts[k + 1]);
        let l = self.cum[k + 1] - self.cum[k];
        if l <= 0.0 {
            return a;
        }
        a + (b - a) * ((s - self.cum[k]) / l)
    }

    /// Unit tangent at arc length `s`.
    pub fn tangent_at(&self, s: f64) -> DVec2 {
        let k = self.seg_of(s);
        (self.pts[k + 1] - self.pts[k]).normalize_or(DVec2::X)
    }

    /// Projects `p` onto the path searching segments near `hint` (±`window` m); returns
    /// `(s, lateral)` with lateral positive to the left.
    pub fn project_near(&self, p: DVec2, hint: f64, window: f64) -> (f64, f64) {
        let k0 = self.seg_of(hint - window);
        let k1 = self.seg_of(hint + window);
        self.project_range(p, k0, k1)
    }

    /// Projects `p` onto the whole path.
    pub fn project(&self, p: DVec2) -> (f64, f64) {
        self.project_range(p, 0, self.pts.len().saturating_sub(2))
    }

    fn project_range(&self, p: DVec2, k0: usize, k1: usize) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for k in k0..=k1 {
            let (a, b) = (self.pts[k], self.pts[k + 1]);
            let ab = b - a;
            let l2 = ab.length_squared();
            let last = k + 2 == self.pts.len();
            let mut t = if l2 > 0.0 { (p - a).dot(ab) / l2 } else { 0.0 };
            // Allow extrapolation past the ends.
            if !(k == 0 && t < 0.0 || last && t > 1.0) {
                t = t.clamp(0.0, 1.0);
            }
            let q = a + ab * t;
            let d2 = q.distance_squared(p);
            if d2 < best.0 {
                let l = l2.sqrt();
                let s = self.cum[k] + t * l;
                let lat = if l > 0.0 { ab.perp_dot(p - a) / l } else { 0.0 };
                best = (d2, s, lat);
            }
        }
        (best.1, best.2)
    }
}

fn menger(a: DVec2, b: DVec2, c: DVec2) -> f64 {
    let (ab, bc, ca) = (a.distance(b), b.distance(c), c.distance(a));
    let den = ab * bc * ca;
    if den < 1e-9 {
        return 0.0;
    }
    2.0 * (b - a).perp_dot(c - a).abs() / den
}

/// Samples a cubic Bézier `p0 → p3` with controls `c1`, `c2` at roughly `step` metres.
pub(crate) fn cubic(p0: DVec2, c1: DVec2, c2: DVec2, p3: DVec2, step: f64) -> Vec<DVec2> {
    let approx = p0.distance(c1) + c1.distance(c2) + c2.distance(p3);
    let n = ((approx / step).ceil() as usize).clamp(2, 400);
    let fine: Vec<DVec2> = (0..=4 * n)
        .map(|i| {
            let t = i as f64 / (4 * n) as f64;
            let u = 1.0 - t;
            p0 * (u * u * u) + c1 * (3.0 * u * u * t) + c2 * (3.0 * u * t * t) + p3 * (t * t * t)
        })
        .collect();
    resample(&fine, step)
}

/// Re-samples a dense polyline at (about) equal arc-length spacing, keeping both ends.
pub(crate) fn resample(pts: &[DVec2], step: f64) -> Vec<DVec2> {
    let path = Path::new(pts.to_vec());
    let n = ((path.len / step).round() as usize).max(1);
    (0..=n).map(|i| path.point_at(path.len * i as f64 / n as f64)).collect()
}

/// A cubic-Bézier connector from `p0` heading `h0` to `p1` heading `h1`, sampled every ~1 m.
pub(crate) fn connector(p0: DVec2, h0: DVec2, p1: DVec2, h1: DVec2) -> Vec<DVec2> {
    let d = p0.distance(p1);
    let turn = h0.dot(h1) < 0.9;
    let k = if turn { 0.39 * d } else { d / 3.0 };
    cubic(p0, p0 + h0 * k, p1 - h1 * k, p1, 1.0)
}

/// Minimum vertex distance between two paths sampled at ≤ 1 m, exact below `far` and with an early
/// exit once it is below `near` (the result is then some distance < `near`). Beyond `far` it may
/// return any value ≥ `far`. A coarse pass over every 3rd vertex (each vertex lies within 1.5 m of
/// a coarse one, on both paths) skips pairs that are clearly farther apart than `far`.
pub(crate) fn conflict_distance(a: &[DVec2], b: &[DVec2], near: f64, far: f64) -> f64 {
    let mut coarse = f64::INFINITY;
    for p in a.iter().step_by(3).chain(a.last()) {
        for q in b.iter().step_by(3).chain(b.last()) {
            coarse = coarse.min(p.distance_squared(*q));
        }
    }
    if coarse.sqrt() - 3.0 >= far {
        return coarse.sqrt();
    }
    let near2 = near * near;
    let mut best = f64::INFINITY;
    for p in a {
        for q in b {
            best = best.min(p.distance_squared(*q));
        }
        if best < near2 {
            break;
        }
    }
    best.sqrt()
}

/// Convex hull (counter-clockwise, Andrew's monotone chain).
pub(crate) fn convex_hull(mut pts: Vec<DVec2>) -> Vec<DVec2> {
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup_by(|a, b| a.distance_squared(*b) < 1e-12);
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: DVec2, a: DVec2, b: DVec2| (a - o).perp_dot(b - o);
    let mut lower: Vec<DVec2> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<DVec2> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Quintic smoothstep on [0, 1].
pub(crate) fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn projection_and_arc_length() {
        let p = Path::new(vec![DVec2::ZERO, DVec2::new(10.0, 0.0), DVec2::new(10.0, 10.0)]);
        assert!((p.len - 20.0).abs() < 1e-12);
        let (s, lat) = p.project(DVec2::new(4.0, 1.0));
        assert!((s - 4.0).abs() < 1e-9 && (lat - 1.0).abs() < 1e-9);
        let (s, lat) = p.project_near(DVec2::new(11.0, 5.0), 15.0, 3.0);
        assert!((s - 15.0).abs() < 1e-9 && (lat + 1.0).abs() < 1e-9);
        assert!((p.point_at(12.0) - DVec2::new(10.0, 2.0)).length() < 1e-9);
    }

    #[test]
    fn quarter_turn_connector_has_turn_curvature() {
        let c = connector(DVec2::new(0.0, -10.0), DVec2::Y, DVec2::new(10.0, 0.0), DVec2::X);
        let p = Path::new(c);
        // A quarter circle of radius 10 m has length 15.7 m and curvature 0.1.
        assert!((p.len - 15.7).abs() < 0.3, "{}", p.len);
        let mid = p.kappa[p.seg_of(p.len / 2.0)];
        assert!((mid - 0.1).abs() < 0.03, "{mid}");
    }

    #[test]
    fn hull_of_square_with_inner_point() {
        let h = convex_hull(vec![DVec2::ZERO, DVec2::X, DVec2::ONE, DVec2::Y, DVec2::splat(0.5)]);
        assert_eq!(h.len(), 4);
    }
}

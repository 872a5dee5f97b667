use glam::DVec2;
use serde::{Deserialize, Serialize};

/// An open polyline in world metres.
pub type Polyline = Vec<DVec2>;

/// A simple polygon (one ring, no holes), vertices in order, not repeated at the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Polygon {
    /// The ring's vertices in world metres.
    pub points: Vec<DVec2>,
}

impl Polygon {
    /// Builds a polygon from its vertices.
    pub fn new(points: Vec<DVec2>) -> Self {
        Self { points }
    }

    /// Signed area (positive for counter-clockwise rings), m².
    pub fn signed_area(&self) -> f64 {
        let n = self.points.len();
        if n < 3 {
            return 0.0;
        }
        let mut a = 0.0;
        for i in 0..n {
            let p = self.points[i];
            let q = self.points[(i + 1) % n];
            a += p.x * q.y - q.x * p.y;
        }
        0.5 * a
    }

    /// Even-odd point-in-polygon test.
    pub fn contains(&self, p: DVec2) -> bool {
        let pts = &self.points;
        let n = pts.len();
        if n < 3 {
            return false;
        }
        let mut inside = false;
        let mut j = n - 1;
        for i in 0..n {
            let (a, b) = (pts[i], pts[j]);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
                if p.x < x {
                    inside = !inside;
                }
            }
            j = i;
        }
        inside
    }

    /// Axis-aligned bounds `(min, max)`, or `None` for an empty polygon.
    pub fn bounds(&self) -> Option<(DVec2, DVec2)> {
        bounds_of(&self.points)
    }
}

/// Axis-aligned bounds of a point set.
pub(crate) fn bounds_of(points: &[DVec2]) -> Option<(DVec2, DVec2)> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p))))
}

/// An oriented rectangle: a centre, a heading (radians, of the rectangle's length axis), and half extents
/// along (length) and across (width) that heading. Used for boxes and raster windows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OrientedRect {
    /// Centre in world metres.
    pub center: DVec2,
    /// Heading of the length axis, radians, counter-clockwise from world +x.
    pub heading: f64,
    /// Half of the extent along the heading, m.
    pub half_length: f64,
    /// Half of the extent across the heading, m.
    pub half_width: f64,
}

impl OrientedRect {
    /// Corner points counter-clockwise: front-left, rear-left, rear-right, front-right.
    pub fn corners(&self) -> [DVec2; 4] {
        let f = DVec2::from_angle(self.heading);
        let l = f.perp();
        let (a, b) = (f * self.half_length, l * self.half_width);
        [self.center + a + b, self.center - a + b, self.center - a - b, self.center + a - b]
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> (DVec2, DVec2) {
        let c = self.corners();
        let lo = c[0].min(c[1]).min(c[2]).min(c[3]);
        let hi = c[0].max(c[1]).max(c[2]).max(c[3]);
        (lo, hi)
    }

    /// Whether a point lies inside (or on) the rectangle.
    pub fn contains(&self, p: DVec2) -> bool {
        let d = p - self.center;
        let f = DVec2::from_angle(self.heading);
        d.dot(f).abs() <= self.half_length && d.dot(f.perp()).abs() <= self.half_width
    }

    /// Whether the rectangle intersects a segment (separating-axis test).
    pub fn intersects_segment(&self, a: DVec2, b: DVec2) -> bool {
        let f = DVec2::from_angle(self.heading);
        let l = f.perp();
        let (da, db) = (a - self.center, b - self.center);
        // Axes of the rectangle.
        let overlap = |axis: DVec2, half: f64| {
            let (pa, pb) = (da.dot(axis), db.dot(axis));
            pa.min(pb) <= half && pa.max(pb) >= -half
        };
        if !overlap(f, self.half_length) || !overlap(l, self.half_width) {
            return false;
        }
        // Axis normal to the segment.
        let n = (b - a).perp();
        if n.length_squared() == 0.0 {
            return true;
        }
        let pa = da.dot(n);
        let r = self.half_length * f.dot(n).abs() + self.half_width * l.dot(n).abs();
        pa.abs() <= r
    }
}

/// Distance from `p` to the segment `a`–`b`.
pub fn point_segment_distance(p: DVec2, a: DVec2, b: DVec2) -> f64 {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (a + ab * t).distance(p)
}

/// Total length of a polyline, m.
pub fn polyline_length(points: &[DVec2]) -> f64 {
    points.windows(2).map(|w| w[0].distance(w[1])).sum()
}

/// Wraps an angle to (−π, π].
pub fn normalize_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn polygon_area_and_contains() {
        let sq = Polygon::new(vec![DVec2::new(0.0, 0.0), DVec2::new(2.0, 0.0), DVec2::new(2.0, 2.0), DVec2::new(0.0, 2.0)]);
        assert!((sq.signed_area() - 4.0).abs() < 1e-12);
        assert!(sq.contains(DVec2::new(1.0, 1.0)));
        assert!(!sq.contains(DVec2::new(3.0, 1.0)));
    }

    #[test]
    fn rect_segment_intersection() {
        let r = OrientedRect { center: DVec2::ZERO, heading: 0.5, half_length: 2.0, half_width: 1.0 };
        assert!(r.intersects_segment(DVec2::new(-5.0, 0.0), DVec2::new(5.0, 0.0)));
        assert!(!r.intersects_segment(DVec2::new(-5.0, 4.0), DVec2::new(5.0, 4.0)));
        assert!(r.contains(DVec2::new(0.5, 0.5)));
    }

    #[test]
    fn angle_wrap() {
        assert!((normalize_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((normalize_angle(-0.5) + 0.5).abs() < 1e-12);
    }
}

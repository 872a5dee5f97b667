use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::geometry::{OrientedRect, normalize_angle};
use crate::track::TrackedState;

/// The actor-centric frame at time t_j (§3): origin at the box centroid, x forward along the heading,
/// y to the left. Rotation by −heading, then translation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActorFrame {
    /// Origin (the actor's box centroid), world metres.
    pub origin: DVec2,
    /// The actor's heading, radians, world frame.
    pub heading: f64,
    cos: f64,
    sin: f64,
}

impl ActorFrame {
    /// The frame with origin `origin` and x axis along `heading`.
    pub fn new(origin: DVec2, heading: f64) -> Self {
        let (sin, cos) = heading.sin_cos();
        Self { origin, heading, cos, sin }
    }

    /// The frame of a tracked state.
    pub fn of(state: &TrackedState) -> Self {
        Self::new(state.position, state.heading)
    }

    /// World point → actor frame.
    pub fn to_actor(&self, p: DVec2) -> DVec2 {
        let d = p - self.origin;
        DVec2::new(self.cos * d.x + self.sin * d.y, -self.sin * d.x + self.cos * d.y)
    }

    /// Actor-frame point → world.
    pub fn to_world(&self, p: DVec2) -> DVec2 {
        self.origin + DVec2::new(self.cos * p.x - self.sin * p.y, self.sin * p.x + self.cos * p.y)
    }

    /// World direction vector → actor frame (rotation only).
    pub fn vector_to_actor(&self, v: DVec2) -> DVec2 {
        DVec2::new(self.cos * v.x + self.sin * v.y, -self.sin * v.x + self.cos * v.y)
    }

    /// Actor-frame direction vector → world (rotation only).
    pub fn vector_to_world(&self, v: DVec2) -> DVec2 {
        DVec2::new(self.cos * v.x - self.sin * v.y, self.sin * v.x + self.cos * v.y)
    }

    /// World heading → actor-frame heading in (−π, π].
    pub fn heading_to_actor(&self, h: f64) -> f64 {
        normalize_angle(h - self.heading)
    }

    /// Actor-frame heading → world heading in (−π, π].
    pub fn heading_to_world(&self, h: f64) -> f64 {
        normalize_angle(h + self.heading)
    }

    /// A world box → the same box in actor coordinates.
    pub fn rect_to_actor(&self, r: &OrientedRect) -> OrientedRect {
        OrientedRect { center: self.to_actor(r.center), heading: self.heading_to_actor(r.heading), ..*r }
    }

    /// An actor-frame box → world.
    pub fn rect_to_world(&self, r: &OrientedRect) -> OrientedRect {
        OrientedRect { center: self.to_world(r.center), heading: self.heading_to_world(r.heading), ..*r }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn forward_is_plus_x_and_left_is_plus_y() {
        let f = ActorFrame::new(DVec2::new(10.0, 5.0), std::f64::consts::FRAC_PI_2);
        // Heading +90°: world +y is forward.
        let p = f.to_actor(DVec2::new(10.0, 7.0));
        assert!((p - DVec2::new(2.0, 0.0)).length() < 1e-12);
        // World -x is to the actor's left.
        let q = f.to_actor(DVec2::new(8.0, 5.0));
        assert!((q - DVec2::new(0.0, 2.0)).length() < 1e-12);
    }

    #[test]
    fn round_trip_to_1e9() {
        let f = ActorFrame::new(DVec2::new(1234.5, -987.25), 2.7);
        for i in 0..100 {
            let p = DVec2::new(i as f64 * 13.7 - 500.0, i as f64 * -7.3 + 200.0);
            assert!((f.to_world(f.to_actor(p)) - p).length() < 1e-9);
        }
        let h = 3.1;
        assert!((f.heading_to_world(f.heading_to_actor(h)) - h).abs() < 1e-12);
        let r = OrientedRect { center: DVec2::new(3.0, 4.0), heading: -3.0, half_length: 2.0, half_width: 1.0 };
        let back = f.rect_to_world(&f.rect_to_actor(&r));
        assert!((back.center - r.center).length() < 1e-9);
    }
}

//! ActorFrame: world ↔ actor round trips and the §3 axis convention.
#![allow(clippy::unwrap_used)]

use std::f64::consts::{FRAC_PI_2, PI};

use actorcast_scene::{ActorFrame, DVec2, OrientedRect, TrackedState, normalize_angle};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    /// world → actor → world and actor → world → actor return the point to 1e-9 m, for origins up to
    /// 10 km away (map-scale world coordinates) and any heading.
    #[test]
    fn point_round_trips_to_1e9(
        ox in -1e4..1e4f64, oy in -1e4..1e4f64, h in -10.0..10.0f64,
        px in -1e4..1e4f64, py in -1e4..1e4f64,
    ) {
        let f = ActorFrame::new(DVec2::new(ox, oy), h);
        let p = DVec2::new(px, py);
        prop_assert!((f.to_world(f.to_actor(p)) - p).length() < 1e-9);
        prop_assert!((f.to_actor(f.to_world(p)) - p).length() < 1e-9);
        // Rotation preserves lengths; the origin maps to zero.
        prop_assert!(((f.to_actor(p)).length() - (p - f.origin).length()).abs() < 1e-9);
        prop_assert!(f.to_actor(f.origin).length() < 1e-12);
        let v = DVec2::new(px, py) * 1e-3;
        prop_assert!((f.vector_to_world(f.vector_to_actor(v)) - v).length() < 1e-12);
    }

    /// Headings and boxes round-trip too (headings compared on the circle, results in (−π, π]).
    #[test]
    fn heading_and_rect_round_trip(h in -10.0..10.0f64, g in -10.0..10.0f64, cx in -500.0..500.0f64, cy in -500.0..500.0f64) {
        let f = ActorFrame::new(DVec2::new(3.0, -4.0), h);
        let a = f.heading_to_actor(g);
        prop_assert!(a > -PI && a <= PI);
        prop_assert!(normalize_angle(f.heading_to_world(a) - g).abs() < 1e-12);
        let r = OrientedRect { center: DVec2::new(cx, cy), heading: g, half_length: 2.3, half_width: 0.9 };
        let back = f.rect_to_world(&f.rect_to_actor(&r));
        prop_assert!((back.center - r.center).length() < 1e-9);
        prop_assert!(normalize_angle(back.heading - r.heading).abs() < 1e-12);
        prop_assert_eq!((back.half_length, back.half_width), (2.3, 0.9));
    }

    /// "Heading up": a point d metres ahead along the heading is (d, 0) in the actor frame, and a point
    /// d metres to the left (heading + 90°) is (0, d) (§3: x forward, y left).
    #[test]
    fn forward_is_plus_x_left_is_plus_y(h in -PI..PI, d in 0.1..100.0f64) {
        let o = DVec2::new(250.0, -75.0);
        let f = ActorFrame::new(o, h);
        let ahead = f.to_actor(o + d * DVec2::from_angle(h));
        prop_assert!((ahead - DVec2::new(d, 0.0)).length() < 1e-9);
        let left = f.to_actor(o + d * DVec2::from_angle(h + FRAC_PI_2));
        prop_assert!((left - DVec2::new(0.0, d)).length() < 1e-9);
        // The actor's own heading is 0 in its frame; its box's front-left corner is at (+l/2, +w/2).
        prop_assert!(f.heading_to_actor(h).abs() < 1e-12);
        let st = TrackedState {
            t: 0.0, position: o, velocity: DVec2::ZERO, acceleration: DVec2::ZERO, heading: h, yaw_rate: 0.0,
            length: 4.0, width: 2.0, covariance: None,
        };
        let fl = ActorFrame::of(&st).to_actor(st.rect().corners()[0]);
        prop_assert!((fl - DVec2::new(2.0, 1.0)).length() < 1e-9);
    }
}

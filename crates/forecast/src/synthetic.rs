//! A reproducible frame load for latency measurements: N vehicles on a map's lanes, driving straight
//! at a constant speed. The forecaster bench (`benches/benches/forecast.rs`) and `cargo xtask
//! gpu-check` time a frame of these; nothing here is used on the prediction path.

use actorcast_scene::{ActorClass, DVec2, Map, TrackedState};

use crate::frame::{TrackedActor, TrackerFrame};

/// Where each synthetic vehicle starts: a position on a lane centerline and the lane's heading there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneSpot {
    /// Start position, world metres.
    pub position: DVec2,
    /// Heading of the lane at `position`, radians.
    pub heading: f64,
}

/// Up to `n` centerline points at least `spacing` metres apart, nearest the centre of the map's
/// centerline points first (fewer when the map has no room for `n`).
pub fn lane_spots(map: &Map, n: usize, spacing: f64) -> Vec<LaneSpot> {
    let mut candidates = Vec::new();
    for lane in map.lanes() {
        for w in lane.centerline.windows(2) {
            let d = w[1] - w[0];
            if d.length() > 1e-3 {
                candidates.push(LaneSpot { position: w[0], heading: d.y.atan2(d.x) });
            }
        }
    }
    let centre = candidates.iter().map(|c| c.position).sum::<DVec2>() / candidates.len().max(1) as f64;
    candidates.sort_by(|a, b| a.position.distance(centre).total_cmp(&b.position.distance(centre)));
    let mut out: Vec<LaneSpot> = Vec::new();
    for c in candidates {
        if out.len() == n {
            break;
        }
        if out.iter().all(|o| o.position.distance(c.position) >= spacing) {
            out.push(c);
        }
    }
    out
}

/// The tracker frame at 10 Hz step `step` (t = 0.1 · step s) of vehicles that started at `spots` at
/// t = 0 and drive straight along their headings at `speed` m/s (ids = indices into `spots`; boxes
/// 4.6 m × 1.9 m).
pub fn lane_frame(spots: &[LaneSpot], step: usize, speed: f64) -> TrackerFrame {
    let t = step as f64 * 0.1;
    let actors = spots
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let dir = DVec2::from_angle(s.heading);
            TrackedActor {
                id: i as u64,
                class: ActorClass::Vehicle,
                state: TrackedState {
                    t,
                    position: s.position + dir * speed * t,
                    velocity: dir * speed,
                    acceleration: DVec2::ZERO,
                    heading: s.heading,
                    yaw_rate: 0.0,
                    length: 4.6,
                    width: 1.9,
                    covariance: None,
                },
            }
        })
        .collect();
    TrackerFrame { t, actors }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn spots_keep_their_spacing_and_frames_move_at_the_speed() {
        let lane = actorcast_scene::Lane { centerline: (0..200).map(|i| DVec2::new(i as f64, 0.0)).collect(), ..Default::default() };
        let map = Map::new(Vec::new(), Vec::new(), vec![lane], Vec::new()).unwrap();
        let spots = lane_spots(&map, 5, 8.0);
        assert_eq!(spots.len(), 5);
        for (i, a) in spots.iter().enumerate() {
            for b in &spots[i + 1..] {
                assert!(a.position.distance(b.position) >= 8.0);
            }
        }
        assert!(lane_spots(&map, 1000, 8.0).len() < 1000);
        let f = lane_frame(&spots, 10, 8.0);
        assert_eq!(f.actors.len(), 5);
        assert!((f.t - 1.0).abs() < 1e-12);
        let d = f.actors[0].state.position - spots[0].position;
        assert!((d.length() - 8.0).abs() < 1e-9);
    }
}

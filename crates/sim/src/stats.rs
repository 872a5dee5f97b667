//! Realism figures: sample-level difficulty and per-config traffic statistics.

use std::collections::HashMap;
use std::fmt;

use actorcast_scene::{SampleConfig, SceneError, extract_samples};
use serde::{Deserialize, Serialize};

use crate::world::{SimScene, TRACK_ID_STRIDE};

/// How hard the scenes are to forecast, over the samples of [`extract_samples`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Difficulty {
    /// Number of (non-static) samples.
    pub samples: usize,
    /// Mean over samples of the constant-velocity forecast's average displacement error over the
    /// horizon, against the tracked future (the paper's UKF baseline: 1.46 m over 3 s, Table 1).
    pub cv_ade: f64,
    /// Mean constant-velocity displacement error at the last horizon step, m.
    pub cv_fde: f64,
    /// Share of samples whose heading changes by more than 30° at some step of the horizon.
    pub turn_share: f64,
    /// Share of samples whose tracked speed changes by more than 2 m/s at some step of the horizon.
    pub speed_change_share: f64,
}

/// Computes [`Difficulty`] with the given sample config (default: K = 5, H = 30, static removed).
pub fn difficulty(scenes: &[SimScene], cfg: &SampleConfig) -> Result<Difficulty, SceneError> {
    let (mut n, mut ade, mut fde, mut turns, mut speed) = (0usize, 0.0, 0.0, 0usize, 0usize);
    for sc in scenes {
        let scene = &sc.scene;
        for s in extract_samples(scene, cfg)? {
            let dt = scene.grid.dt;
            let vel = s.frame.vector_to_actor(s.current.velocity);
            let mut sum = 0.0;
            for (h, p) in s.future.iter().enumerate() {
                let e = (vel * ((h + 1) as f64 * dt)).distance(*p);
                sum += e;
                if h + 1 == s.future.len() {
                    fde += e;
                }
            }
            ade += sum / s.future.len().max(1) as f64;
            if s.future_headings.iter().any(|h| h.abs() > 30f64.to_radians()) {
                turns += 1;
            }
            let track = &scene.tracks[s.track_index];
            let v0 = s.current.speed();
            if (1..=cfg.horizon).any(|h| track.state_at(s.step + h).is_some_and(|st| (st.speed() - v0).abs() > 2.0)) {
                speed += 1;
            }
            n += 1;
        }
    }
    let d = n.max(1) as f64;
    Ok(Difficulty { samples: n, cv_ade: ade / d, cv_fde: fde / d, turn_share: turns as f64 / d, speed_change_share: speed as f64 / d })
}

/// Traffic statistics of a set of scenes (`cargo xtask simulate --stats`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimStats {
    /// Scenes.
    pub scenes: usize,
    /// Moving vehicles (summed over scenes).
    pub moving_vehicles: usize,
    /// Parked vehicles.
    pub parked_vehicles: usize,
    /// Observed tracks (tracker output).
    pub tracks: usize,
    /// True speeds of moving vehicles at 10 Hz: counts in 2 m/s bins `[0,2), [2,4), …, [14,∞)`.
    pub speed_histogram: [usize; 8],
    /// Mean true speed of moving vehicles, m/s.
    pub mean_speed: f64,
    /// Shares of intersection manoeuvres: straight, left, right.
    pub turn_shares: [f64; 3],
    /// Intersection manoeuvres counted.
    pub turns: usize,
    /// Lane changes per vehicle-km.
    pub lane_changes_per_km: f64,
    /// Stops (moving → standing) per vehicle-km.
    pub stops_per_km: f64,
    /// Vehicle-km driven.
    pub vehicle_km: f64,
    /// Driveway (off-street) entries.
    pub driveway_entries: usize,
    /// Temporary in-lane stops.
    pub temporary_stops: usize,
    /// Mean bumper gap to the leader (when within 60 m), m.
    pub mean_gap: f64,
    /// Tracker error: RMS distance between tracked and true position, m.
    pub tracker_position_rms: f64,
    /// Tracker error: RMS heading difference, rad.
    pub tracker_heading_rms: f64,
    /// Tracker error: RMS speed difference, m/s.
    pub tracker_speed_rms: f64,
}

/// Computes [`SimStats`].
pub fn sim_stats(scenes: &[SimScene]) -> SimStats {
    let mut st = SimStats { scenes: scenes.len(), ..Default::default() };
    let (mut vsum, mut vn) = (0.0, 0usize);
    let (mut lc, mut stops, mut gap_sum, mut gap_n) = (0usize, 0usize, 0.0, 0usize);
    let mut turns = [0usize; 3];
    let (mut ep, mut eh, mut ev, mut en) = (0.0, 0.0, 0.0, 0usize);
    for sc in scenes {
        let s = &sc.stats;
        st.moving_vehicles += s.moving_vehicles;
        st.parked_vehicles += s.parked_vehicles;
        st.vehicle_km += s.vehicle_km;
        st.driveway_entries += s.driveway_entries;
        st.temporary_stops += s.temporary_stops;
        lc += s.lane_changes;
        stops += s.stops;
        gap_sum += s.gap_sum;
        gap_n += s.gap_count;
        for (t, x) in turns.iter_mut().zip(s.turns) {
            *t += x;
        }
        st.tracks += sc.scene.tracks.len();
        let truth: HashMap<u64, &actorcast_scene::Track> = sc.truth.iter().map(|t| (t.id, t)).collect();
        for t in &sc.truth {
            let moving = t.iter().any(|(_, x)| x.speed() > 0.3);
            if !moving {
                continue;
            }
            for (_, x) in t.iter() {
                let v = x.speed();
                st.speed_histogram[((v / 2.0).floor().max(0.0) as usize).min(7)] += 1;
                vsum += v;
                vn += 1;
            }
        }
        for tr in &sc.scene.tracks {
            if Some(tr.id) == sc.scene.meta.sdc_track {
                continue;
            }
            let Some(t) = truth.get(&(tr.id % TRACK_ID_STRIDE)) else { continue };
            for (step, x) in tr.iter() {
                if let Some(y) = t.state_at(step) {
                    ep += x.position.distance_squared(y.position);
                    eh += actorcast_scene::normalize_angle(x.heading - y.heading).powi(2);
                    ev += (x.speed() - y.speed()).powi(2);
                    en += 1;
                }
            }
        }
    }
    st.mean_speed = vsum / vn.max(1) as f64;
    let nt: usize = turns.iter().sum();
    st.turns = nt;
    st.turn_shares = turns.map(|x| x as f64 / nt.max(1) as f64);
    st.lane_changes_per_km = lc as f64 / st.vehicle_km.max(1e-9);
    st.stops_per_km = stops as f64 / st.vehicle_km.max(1e-9);
    st.mean_gap = gap_sum / gap_n.max(1) as f64;
    let d = en.max(1) as f64;
    st.tracker_position_rms = (ep / d).sqrt();
    st.tracker_heading_rms = (eh / d).sqrt();
    st.tracker_speed_rms = (ev / d).sqrt();
    st
}

impl fmt::Display for SimStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "scenes {}  moving vehicles {}  parked {}  tracks {}",
            self.scenes, self.moving_vehicles, self.parked_vehicles, self.tracks
        )?;
        let total: usize = self.speed_histogram.iter().sum();
        writeln!(f, "speed (moving vehicles, 10 Hz samples), mean {:.2} m/s:", self.mean_speed)?;
        for (i, c) in self.speed_histogram.iter().enumerate() {
            let share = *c as f64 / total.max(1) as f64;
            let label = if i == 7 { "14+   ".to_string() } else { format!("{:>2}-{:<2} ", 2 * i, 2 * i + 2) };
            writeln!(f, "  {label} m/s {:>5.1}% {}", 100.0 * share, "#".repeat((share * 60.0).round() as usize))?;
        }
        writeln!(
            f,
            "turns at intersections: {}  straight {:.1}%  left {:.1}%  right {:.1}%",
            self.turns,
            100.0 * self.turn_shares[0],
            100.0 * self.turn_shares[1],
            100.0 * self.turn_shares[2]
        )?;
        writeln!(
            f,
            "vehicle-km {:.1}  lane changes {:.2}/veh-km  stops {:.2}/veh-km",
            self.vehicle_km, self.lane_changes_per_km, self.stops_per_km
        )?;
        writeln!(
            f,
            "driveway entries {}  temporary stops {}  mean gap to leader {:.1} m",
            self.driveway_entries, self.temporary_stops, self.mean_gap
        )?;
        write!(
            f,
            "tracker error (tracked vs true): position RMS {:.3} m  heading RMS {:.2}°  speed RMS {:.2} m/s",
            self.tracker_position_rms,
            self.tracker_heading_rms.to_degrees(),
            self.tracker_speed_rms
        )
    }
}

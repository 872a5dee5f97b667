//! The world's configuration and its validation.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One mile per hour in m/s.
pub const MPH: f64 = 0.44704;

/// Why a world could not be generated.
#[derive(Debug, Error)]
pub enum SimError {
    /// A configuration field is out of range.
    #[error("sim config: field `{field}` is invalid: {reason}")]
    Config {
        /// Dotted field path, e.g. `map.lanes_min`.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// The generated scene failed the scene model's validation (a bug in the sim; reported, not hidden).
    #[error("sim scene {scene}: {source}")]
    Scene {
        /// Scene index.
        scene: usize,
        /// The validation error.
        source: actorcast_scene::SceneError,
    },
    /// The tracker rejected the detections of one vehicle.
    #[error("sim scene {scene} vehicle {vehicle}: tracker: {reason}")]
    Tracking {
        /// Scene index.
        scene: usize,
        /// Vehicle id.
        vehicle: u64,
        /// The tracker's message.
        reason: String,
    },
    /// Map generation failed (e.g. the grid degenerated).
    #[error("sim map: {0}")]
    Map(String),
}

/// Which kind of street network to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MapKind {
    /// A regular Manhattan grid: straight streets, 4-way intersections (T at the border).
    Grid,
    /// Jittered nodes, some streets removed (T intersections), some streets curved.
    Irregular,
}

/// Who observes the traffic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObserverKind {
    /// A vehicle of the traffic (the self-driving car), `SceneMeta::sdc_track`.
    Vehicle,
    /// A fixed sensor at the map's central intersection.
    Fixed,
}

/// Street network parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MapConfig {
    /// Street network kind.
    pub kind: MapKind,
    /// Blocks along x (the grid has `blocks_x + 1` columns of intersections).
    pub blocks_x: i32,
    /// Blocks along y.
    pub blocks_y: i32,
    /// Mean block edge length (intersection to intersection), m.
    pub block_length: f64,
    /// Node position jitter as a share of `block_length` (irregular maps).
    pub jitter: f64,
    /// Share of interior streets that are curved (irregular maps).
    pub curved_share: f64,
    /// Share of interior street segments removed to make T intersections (irregular maps).
    pub removed_share: f64,
    /// Fewest lanes per direction.
    pub lanes_min: i32,
    /// Most lanes per direction.
    pub lanes_max: i32,
    /// Lane width, m.
    pub lane_width: f64,
    /// Share of 4-way intersections with traffic signals (the rest are all-way stops).
    pub signal_share: f64,
    /// Share of multi-lane intersection approaches whose leftmost lane is a left-turn-only lane.
    pub turn_lane_share: f64,
    /// Driveways (off-street entries) per km of street.
    pub driveways_per_km: f64,
    /// Share of street sides with a curb parking strip.
    pub parking_share: f64,
    /// Lowest street speed limit, mph.
    pub speed_limit_min_mph: f64,
    /// Highest street speed limit, mph (the paper's scope is ≤ 25 mph, §3.1.1).
    pub speed_limit_max_mph: f64,
    /// Length of the entry/exit stubs at the map border, m.
    pub stub_length: f64,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            kind: MapKind::Irregular,
            blocks_x: 2,
            blocks_y: 2,
            block_length: 95.0,
            jitter: 0.12,
            curved_share: 0.4,
            removed_share: 0.12,
            lanes_min: 1,
            lanes_max: 3,
            lane_width: 3.5,
            signal_share: 0.6,
            turn_lane_share: 0.5,
            driveways_per_km: 14.0,
            parking_share: 0.35,
            speed_limit_min_mph: 20.0,
            speed_limit_max_mph: 25.0,
            stub_length: 60.0,
        }
    }
}

/// Traffic parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrafficConfig {
    /// Initial density of moving vehicles, vehicles per lane-km.
    pub density_per_lane_km: f64,
    /// Inflow at each border entry lane, vehicles per hour.
    pub inflow_per_lane_hour: f64,
    /// Parked vehicles per km of curb parking strip.
    pub parked_per_km: f64,
    /// Off-street entries per driveway per minute.
    pub driveway_entries_per_min: f64,
    /// Temporary in-lane stops (double parking, pick-ups) per vehicle-minute.
    pub stop_events_per_vehicle_min: f64,
    /// Standard deviation of the drivers' desired-speed factor (mean 1.0 × limit).
    pub speed_factor_sd: f64,
    /// Seconds simulated before a scene's first step (so queues and platoons form).
    pub warmup_seconds: f64,
    /// Physics substeps per 10 Hz control step (the bicycle model runs at 10·substeps Hz).
    pub substeps: i32,
}

impl Default for TrafficConfig {
    fn default() -> Self {
        Self {
            density_per_lane_km: 18.0,
            inflow_per_lane_hour: 320.0,
            parked_per_km: 60.0,
            driveway_entries_per_min: 0.8,
            stop_events_per_vehicle_min: 0.4,
            speed_factor_sd: 0.1,
            warmup_seconds: 5.0,
            substeps: 2,
        }
    }
}

/// Detector and observer parameters (§4 Data: detections → UKF tracker at 10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SensorConfig {
    /// Who observes.
    pub observer: ObserverKind,
    /// Sensor range around the observer, m.
    pub range: f64,
    /// Detection position noise σ, m (per axis).
    pub position_sigma: f64,
    /// Detection heading noise σ, rad.
    pub heading_sigma: f64,
    /// Detection box length/width noise σ, m.
    pub size_sigma: f64,
    /// Doppler speed noise σ, m/s; `None` = the detector measures no speed (lidar boxes only).
    pub speed_sigma: Option<f64>,
    /// Probability that a vehicle in range is not detected in a frame.
    pub miss_rate: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            observer: ObserverKind::Vehicle,
            range: 60.0,
            position_sigma: 0.15,
            heading_sigma: 0.03,
            size_sigma: 0.1,
            speed_sigma: None,
            miss_rate: 0.03,
        }
    }
}

/// Everything [`crate::World::generate`] needs. `Default` is the documented default world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    /// Number of scenes.
    pub scenes: usize,
    /// Seconds per scene (10 Hz grid: `round(10·seconds)` steps).
    pub seconds: f64,
    /// Scenes sharing one map (`1` = every scene has its own map).
    pub scenes_per_map: usize,
    /// Street network.
    pub map: MapConfig,
    /// Traffic.
    pub traffic: TrafficConfig,
    /// Sensor.
    pub sensor: SensorConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            scenes: 16,
            seconds: 20.0,
            scenes_per_map: 4,
            map: MapConfig::default(),
            traffic: TrafficConfig::default(),
            sensor: SensorConfig::default(),
        }
    }
}

fn bad(field: &'static str, reason: impl Into<String>) -> Result<(), SimError> {
    Err(SimError::Config { field, reason: reason.into() })
}

fn share(field: &'static str, v: f64) -> Result<(), SimError> {
    if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
        return bad(field, format!("{v} is not a share in [0, 1]"));
    }
    Ok(())
}

fn positive(field: &'static str, v: f64) -> Result<(), SimError> {
    if !(v.is_finite() && v > 0.0) {
        return bad(field, format!("{v} is not a positive finite number"));
    }
    Ok(())
}

fn non_negative(field: &'static str, v: f64) -> Result<(), SimError> {
    if !(v.is_finite() && v >= 0.0) {
        return bad(field, format!("{v} is not a non-negative finite number"));
    }
    Ok(())
}

/// The densest possible jam: a 4.2 m car plus 1.5 m standstill gap.
pub const JAM_DENSITY_PER_KM: f64 = 1000.0 / 5.7;

impl SimConfig {
    /// Number of 10 Hz steps per scene.
    pub fn steps(&self) -> usize {
        (self.seconds * 10.0).round() as usize
    }

    /// Checks every field; the error names the field and why.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.scenes_per_map == 0 {
            return bad("scenes_per_map", "must be at least 1");
        }
        if !(self.seconds.is_finite() && self.seconds > 0.0) {
            return bad("seconds", format!("{} s is not a positive duration", self.seconds));
        }
        if self.seconds > 3600.0 {
            return bad("seconds", format!("{} s is longer than one hour per scene", self.seconds));
        }
        if self.steps() < 1 {
            return bad("seconds", format!("{} s gives no 10 Hz step", self.seconds));
        }
        let m = &self.map;
        if m.blocks_x < 1 || m.blocks_y < 1 {
            return bad("map.blocks_x", format!("{}×{} blocks: need at least 1×1", m.blocks_x, m.blocks_y));
        }
        if m.blocks_x > 12 || m.blocks_y > 12 {
            return bad("map.blocks_x", format!("{}×{} blocks: at most 12×12", m.blocks_x, m.blocks_y));
        }
        if !(m.block_length.is_finite() && (50.0..=400.0).contains(&m.block_length)) {
            return bad("map.block_length", format!("{} m is outside 50–400 m", m.block_length));
        }
        if !(m.jitter.is_finite() && (0.0..=0.25).contains(&m.jitter)) {
            return bad("map.jitter", format!("{} is outside 0–0.25", m.jitter));
        }
        share("map.curved_share", m.curved_share)?;
        share("map.removed_share", m.removed_share)?;
        share("map.signal_share", m.signal_share)?;
        share("map.turn_lane_share", m.turn_lane_share)?;
        share("map.parking_share", m.parking_share)?;
        if m.lanes_min < 1 {
            return bad("map.lanes_min", format!("{} lanes per direction: need at least 1", m.lanes_min));
        }
        if m.lanes_max < m.lanes_min {
            return bad("map.lanes_max", format!("{} is below lanes_min {}", m.lanes_max, m.lanes_min));
        }
        if m.lanes_max > 4 {
            return bad("map.lanes_max", format!("{} lanes per direction: at most 4", m.lanes_max));
        }
        if !(m.lane_width.is_finite() && (2.8..=4.5).contains(&m.lane_width)) {
            return bad("map.lane_width", format!("{} m is outside 2.8–4.5 m", m.lane_width));
        }
        non_negative("map.driveways_per_km", m.driveways_per_km)?;
        if m.driveways_per_km > 40.0 {
            return bad("map.driveways_per_km", format!("{} per km: at most 40 fit", m.driveways_per_km));
        }
        positive("map.speed_limit_min_mph", m.speed_limit_min_mph)?;
        positive("map.speed_limit_max_mph", m.speed_limit_max_mph)?;
        if m.speed_limit_max_mph < m.speed_limit_min_mph {
            return bad("map.speed_limit_max_mph", "is below speed_limit_min_mph");
        }
        if m.speed_limit_max_mph > 45.0 {
            return bad("map.speed_limit_max_mph", format!("{} mph: urban streets only (≤ 45 mph)", m.speed_limit_max_mph));
        }
        if !(m.stub_length.is_finite() && (20.0..=300.0).contains(&m.stub_length)) {
            return bad("map.stub_length", format!("{} m is outside 20–300 m", m.stub_length));
        }
        let t = &self.traffic;
        non_negative("traffic.density_per_lane_km", t.density_per_lane_km)?;
        if t.density_per_lane_km > 0.5 * JAM_DENSITY_PER_KM {
            return bad(
                "traffic.density_per_lane_km",
                format!(
                    "{} veh/lane-km is impossible for moving traffic (jam density is {:.0})",
                    t.density_per_lane_km, JAM_DENSITY_PER_KM
                ),
            );
        }
        non_negative("traffic.inflow_per_lane_hour", t.inflow_per_lane_hour)?;
        if t.inflow_per_lane_hour > 1800.0 {
            return bad(
                "traffic.inflow_per_lane_hour",
                format!("{} veh/h exceeds an urban lane's capacity (1800 veh/h)", t.inflow_per_lane_hour),
            );
        }
        non_negative("traffic.parked_per_km", t.parked_per_km)?;
        if t.parked_per_km > 1000.0 / 6.0 {
            return bad("traffic.parked_per_km", format!("{} per km: at most one car per 6 m of curb", t.parked_per_km));
        }
        non_negative("traffic.driveway_entries_per_min", t.driveway_entries_per_min)?;
        if t.driveway_entries_per_min > 10.0 {
            return bad("traffic.driveway_entries_per_min", "at most 10 per minute");
        }
        non_negative("traffic.stop_events_per_vehicle_min", t.stop_events_per_vehicle_min)?;
        if t.stop_events_per_vehicle_min > 1.0 {
            return bad("traffic.stop_events_per_vehicle_min", "at most 1 per vehicle-minute");
        }
        if !(t.speed_factor_sd.is_finite() && (0.0..=0.3).contains(&t.speed_factor_sd)) {
            return bad("traffic.speed_factor_sd", format!("{} is outside 0–0.3", t.speed_factor_sd));
        }
        if !(t.warmup_seconds.is_finite() && (0.0..=600.0).contains(&t.warmup_seconds)) {
            return bad("traffic.warmup_seconds", format!("{} s is outside 0–600 s", t.warmup_seconds));
        }
        if !(1..=10).contains(&t.substeps) {
            return bad("traffic.substeps", format!("{} is outside 1–10", t.substeps));
        }
        let s = &self.sensor;
        if !(s.range.is_finite() && (5.0..=500.0).contains(&s.range)) {
            return bad("sensor.range", format!("{} m is outside 5–500 m", s.range));
        }
        non_negative("sensor.position_sigma", s.position_sigma)?;
        non_negative("sensor.heading_sigma", s.heading_sigma)?;
        non_negative("sensor.size_sigma", s.size_sigma)?;
        if s.position_sigma > 5.0 || s.heading_sigma > 1.0 || s.size_sigma > 1.0 {
            return bad("sensor.position_sigma", "noise too large to track (position ≤ 5 m, heading ≤ 1 rad, size ≤ 1 m)");
        }
        if let Some(v) = s.speed_sigma {
            non_negative("sensor.speed_sigma", v)?;
        }
        if !(s.miss_rate.is_finite() && (0.0..0.9).contains(&s.miss_rate)) {
            return bad("sensor.miss_rate", format!("{} is outside [0, 0.9)", s.miss_rate));
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_bad_fields_are_named() {
        SimConfig::default().validate().unwrap();
        let mut c = SimConfig::default();
        c.map.lanes_min = -1;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("map.lanes_min"), "{e}");
        let c = SimConfig { seconds: 0.0, ..SimConfig::default() };
        assert!(c.validate().unwrap_err().to_string().contains("`seconds`"));
        let mut c = SimConfig::default();
        c.traffic.density_per_lane_km = 500.0;
        assert!(c.validate().unwrap_err().to_string().contains("impossible"));
        let c = SimConfig { seconds: f64::NAN, ..SimConfig::default() };
        assert!(c.validate().is_err());
        let mut c = SimConfig::default();
        c.sensor.miss_rate = 1.0;
        assert!(c.validate().unwrap_err().to_string().contains("sensor.miss_rate"));
    }

    #[test]
    fn serde_round_trip_with_partial_input() {
        let c: SimConfig = serde_json::from_str(r#"{"scenes": 3, "map": {"lanes_max": 2}}"#).unwrap();
        assert_eq!(c.scenes, 3);
        assert_eq!(c.map.lanes_max, 2);
        assert_eq!(c.map.lane_width, 3.5);
        let back: SimConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }
}

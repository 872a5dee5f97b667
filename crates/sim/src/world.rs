//! Scene generation: map → traffic → detector → UKF tracker → [`Scene`].

use std::sync::Arc;

use actorcast_scene::{ActorClass, Map, Scene, SceneMeta, TimeGrid, Track, TrackedState};
use actorcast_tracking::{Detection, UkfConfig, filter_detections};
use glam::DVec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{ObserverKind, SimConfig, SimError};
use crate::network::{self, Network};
use crate::traffic::{SceneStats, Traffic, TrueRec};

/// Offset added to a vehicle id for each re-acquisition of its track (a new tracker id).
pub const TRACK_ID_STRIDE: u64 = 1_000_000;

/// One generated scene: what the models see (tracked states) and the truth behind it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimScene {
    /// The scene as a consumer sees it: every vehicle's track is the UKF output on noisy box
    /// detections (§4 Data: "We ran a state-of-the-art detector and Unscented KF (UKF) tracker …
    /// to produce a set of tracked vehicle detections"). As in the paper, training labels (the
    /// future positions of [`actorcast_scene::Sample`]) are therefore *tracked* positions. The
    /// observer's own track (`meta.sdc_track`) is its true state (ego localisation). A vehicle that
    /// leaves the sensor range and returns gets a new track id `vehicle + k·TRACK_ID_STRIDE`.
    pub scene: Scene,
    /// True states of every vehicle on the map (ids = vehicle ids), on the same grid.
    pub truth: Vec<Track>,
    /// Traffic counters of the window.
    pub stats: SceneStats,
}

/// The built-in traffic world: a configuration and a seed; scenes are generated on demand, each
/// from its own ChaCha8 stream `(seed, scene index)`, so the output is identical for any thread count.
#[derive(Debug, Clone)]
pub struct World {
    config: SimConfig,
    seed: u64,
}

/// The true states of one simulated scene, before observation.
/// One vehicle's recorded window: id, parked, ego, first grid step, true states, length, width.
pub(crate) type VehicleTrace = (u64, bool, bool, usize, Vec<TrueRec>, f64, f64);

pub(crate) struct TruthRun {
    pub center: DVec2,
    pub map: Arc<Map>,
    pub vehicles: Vec<VehicleTrace>,
    pub stats: SceneStats,
    pub ego: Option<u64>,
}

impl World {
    /// Validates the config.
    pub fn new(config: SimConfig, seed: u64) -> Result<Self, SimError> {
        config.validate()?;
        Ok(Self { config, seed })
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Generates all `config.scenes` scenes in parallel (rayon), in scene order.
    pub fn generate(config: &SimConfig, seed: u64) -> Result<Vec<SimScene>, SimError> {
        let w = World::new(config.clone(), seed)?;
        let spm = config.scenes_per_map;
        let groups: Vec<Vec<SimScene>> = (0..config.scenes.div_ceil(spm))
            .into_par_iter()
            .map(|g| {
                let net = w.network(g)?;
                (g * spm..((g + 1) * spm).min(config.scenes)).into_par_iter().map(|i| w.scene_on(&net, i)).collect()
            })
            .collect::<Result<_, SimError>>()?;
        Ok(groups.into_iter().flatten().collect())
    }

    /// The map of scene `index` (scenes `k·scenes_per_map …` share one).
    pub fn map(&self, index: usize) -> Result<Arc<Map>, SimError> {
        Ok(self.network(index / self.config.scenes_per_map)?.map)
    }

    fn network(&self, group: usize) -> Result<Network, SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(((group as u64) << 1) | 1);
        // A jittered draw can squeeze a street below the minimum length; redraw (deterministically).
        let mut last = String::new();
        for _ in 0..16 {
            match network::generate(&self.config.map, &mut rng) {
                Ok(n) => return Ok(n),
                Err(e) => last = e,
            }
        }
        Err(SimError::Map(format!("no valid map in 16 draws: {last}")))
    }

    /// Simulates scene `index`'s traffic (no observation): the throughput-relevant part.
    pub(crate) fn simulate(&self, net: &Network, index: usize) -> Result<TruthRun, SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream((index as u64) << 1);
        let warm = (self.config.traffic.warmup_seconds * 10.0).round() as usize;
        let steps = self.config.steps();
        let (vehicles, stats, ego) = {
            let mut tr = Traffic::new(net, &self.config.traffic, &mut rng);
            tr.record_from = warm;
            for _ in 0..warm + steps {
                tr.step_once(&mut rng);
            }
            let mut stats = tr.stats;
            stats.lane_km = net.lane_km;
            let ego = tr.vehicles.iter().find(|v| v.ego).map(|v| v.id);
            let vehicles: Vec<_> = tr
                .vehicles
                .into_iter()
                .filter_map(|v| {
                    // trace[k] is the state after step first_step + k, i.e. at grid step first_step + k + 1.
                    let first = v.history.first_step + 1;
                    let end = first + v.history.trace.len();
                    if end <= warm || first >= warm + steps {
                        return None;
                    }
                    let lo = warm.max(first);
                    let hi = (warm + steps).min(end);
                    let tr: Vec<TrueRec> = v.history.trace[lo - first..hi - first].to_vec();
                    Some((v.id, v.parked, v.ego, lo - warm, tr, v.body.length, v.body.width))
                })
                .collect();
            (vehicles, stats, ego)
        };
        Ok(TruthRun { center: net.center, map: net.map.clone(), vehicles, stats, ego })
    }

    /// Simulates scene `index`'s traffic only (no detector, no tracker): the true tracks and the
    /// traffic counters. [`World::scene`] gives the same truth plus the observation.
    pub fn simulate_truth(&self, index: usize) -> Result<(Vec<Track>, SceneStats), SimError> {
        let net = self.network(index / self.config.scenes_per_map)?;
        let run = self.simulate(&net, index)?;
        let grid = TimeGrid::hz10(0.0, self.config.steps());
        Ok((truth_tracks(&run, &grid), run.stats))
    }

    /// The id [`World::scene`] gives scene `index` (`sim-<seed as 16 hex digits>-<index>`), known
    /// without generating it.
    pub fn scene_id(&self, index: usize) -> String {
        format!("sim-{:016x}-{index:05}", self.seed)
    }

    /// Generates scene `index` (building its map; [`World::generate`] builds each shared map once).
    pub fn scene(&self, index: usize) -> Result<SimScene, SimError> {
        let net = self.network(index / self.config.scenes_per_map)?;
        self.scene_on(&net, index)
    }

    fn scene_on(&self, net: &Network, index: usize) -> Result<SimScene, SimError> {
        let run = self.simulate(net, index)?;
        let cfg = &self.config;
        let steps = cfg.steps();
        let grid = TimeGrid::hz10(0.0, steps);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x5EED_0B5E_2FED);
        rng.set_stream(index as u64);
        let truth = truth_tracks(&run, &grid);
        // Observer position per step.
        let ego_track = run.ego.and_then(|e| truth.iter().find(|t| t.id == e));
        let observer: Vec<DVec2> = (0..steps)
            .map(|k| match (cfg.sensor.observer, ego_track) {
                (ObserverKind::Vehicle, Some(t)) => t.state_at(k).map_or(run.center, |s| s.position),
                _ => run.center,
            })
            .collect();
        let s = &cfg.sensor;
        let ukf = UkfConfig {
            position_sigma: s.position_sigma.max(0.02),
            heading_sigma: s.heading_sigma.max(0.005),
            speed_sigma: s.speed_sigma.map(|v| v.max(0.05)),
            ..UkfConfig::default()
        };
        let normal = |sd: f64| Normal::new(0.0, sd.max(1e-12)).map_err(|e| SimError::Map(e.to_string()));
        let (np, nh, ns) = (normal(s.position_sigma)?, normal(s.heading_sigma)?, normal(s.size_sigma)?);
        let nv = normal(s.speed_sigma.unwrap_or(0.0))?;
        let mut tracks = Vec::new();
        let is_ego = |id: u64| cfg.sensor.observer == ObserverKind::Vehicle && Some(id) == run.ego;
        for tr in &truth {
            if is_ego(tr.id) {
                tracks.push(tr.clone());
                continue;
            }
            // Visibility runs.
            let mut k = tr.first_step;
            let mut reacq = 0u64;
            while k < tr.end_step() {
                let in_range = |k: usize| tr.state_at(k).is_some_and(|st| st.position.distance(observer[k]) <= s.range);
                if !in_range(k) {
                    k += 1;
                    continue;
                }
                let start = k;
                while k < tr.end_step() && in_range(k) {
                    k += 1;
                }
                let dets: Vec<Option<Detection>> = (start..k)
                    .map(|j| {
                        let st = tr.state_at(j)?;
                        if rng.random::<f64>() < s.miss_rate {
                            return None;
                        }
                        Some(Detection {
                            t: grid.time(j),
                            position: st.position + DVec2::new(np.sample(&mut rng), np.sample(&mut rng)),
                            heading: st.heading + nh.sample(&mut rng),
                            length: (st.length + ns.sample(&mut rng)).max(0.5),
                            width: (st.width + ns.sample(&mut rng)).max(0.3),
                            speed: s.speed_sigma.map(|_| st.speed() + nv.sample(&mut rng)),
                        })
                    })
                    .collect();
                let filtered = filter_detections(&dets, grid.time(start), grid.dt, &ukf).map_err(|e| SimError::Tracking {
                    scene: index,
                    vehicle: tr.id,
                    reason: e.to_string(),
                })?;
                let Some(lo) = filtered.iter().position(Option::is_some) else { continue };
                let hi = filtered.iter().rposition(Option::is_some).map_or(lo, |x| x + 1);
                tracks.push(Track {
                    id: tr.id + reacq * TRACK_ID_STRIDE,
                    class: ActorClass::Vehicle,
                    first_step: start + lo,
                    states: filtered[lo..hi].to_vec(),
                });
                reacq += 1;
            }
        }
        let meta = SceneMeta {
            source: "sim".into(),
            sdc_track: if cfg.sensor.observer == ObserverKind::Vehicle { run.ego } else { None },
            tracks_to_predict: Vec::new(),
            current_step: None,
        };
        let scene = Scene::new(self.scene_id(index), run.map.clone(), tracks, grid, meta)
            .map_err(|e| SimError::Scene { scene: index, source: e })?;
        let mut stats = run.stats;
        stats.parked_vehicles = run.vehicles.iter().filter(|v| v.1).count();
        stats.moving_vehicles = run.vehicles.len() - stats.parked_vehicles;
        Ok(SimScene { scene, truth, stats })
    }
}

fn truth_tracks(run: &TruthRun, grid: &TimeGrid) -> Vec<Track> {
    run.vehicles
        .iter()
        .map(|(id, _, _, first, tr, len, wid)| Track {
            id: *id,
            class: ActorClass::Vehicle,
            first_step: *first,
            states: tr.iter().enumerate().map(|(k, r)| Some(true_state(r, grid.time(first + k), *len, *wid))).collect(),
        })
        .collect()
}

/// A true state in the scene model's terms (velocity / acceleration vectors of the box centre).
fn true_state(r: &TrueRec, t: f64, length: f64, width: f64) -> TrackedState {
    let f = DVec2::from_angle(r.heading);
    TrackedState {
        t,
        position: r.pos,
        velocity: f * r.v,
        acceleration: f * r.a + f.perp() * (r.v * r.yaw_rate),
        heading: actorcast_scene::normalize_angle(r.heading),
        yaw_rate: r.yaw_rate,
        length,
        width,
        covariance: None,
    }
}

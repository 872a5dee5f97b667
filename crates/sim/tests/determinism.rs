//! Determinism, bad configs, and the scene contract (source, sdc track, tracked labels).

#![allow(clippy::unwrap_used)]

use actorcast_sim::{ObserverKind, SimConfig, SimError, World};

fn small() -> SimConfig {
    SimConfig { scenes: 3, seconds: 6.0, ..SimConfig::default() }
}

#[test]
fn same_seed_same_scenes_across_thread_counts() {
    let cfg = small();
    let a = World::generate(&cfg, 11).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let b = pool.install(|| World::generate(&cfg, 11).unwrap());
    assert_eq!(a, b);
    let c = World::generate(&cfg, 12).unwrap();
    assert_ne!(a[0].truth, c[0].truth);
    // Scene i does not depend on how many scenes are generated.
    let one = World::new(cfg.clone(), 11).unwrap().scene(2).unwrap();
    assert_eq!(one, a[2]);
}

#[test]
fn scene_contract() {
    let cfg = small();
    let scenes = World::generate(&cfg, 5).unwrap();
    for s in &scenes {
        assert_eq!(s.scene.meta.source, "sim");
        assert_eq!(s.scene.grid.len, 60);
        let sdc = s.scene.meta.sdc_track.expect("moving observer is a vehicle");
        // The ego's track is its true state; other tracks are UKF output (so they differ from truth).
        let ego = s.scene.track(sdc).unwrap();
        assert_eq!(ego, s.truth.iter().find(|t| t.id == sdc).unwrap());
        let other = s.scene.tracks.iter().find(|t| t.id != sdc && t.len_present() > 10).expect("observed vehicles");
        let truth = s.truth.iter().find(|t| t.id == other.id % actorcast_sim::TRACK_ID_STRIDE).unwrap();
        let (step, st) = other.iter().nth(5).unwrap();
        let tr = truth.state_at(step).unwrap();
        assert!(st.position.distance(tr.position) > 0.0 && st.position.distance(tr.position) < 2.0);
        assert!(st.covariance.is_some(), "tracked states carry the UKF covariance");
        // Sensor range: tracked vehicles are within range of the observer (plus tracker noise).
        for t in &s.scene.tracks {
            for (k, st) in t.iter() {
                let obs = ego.state_at(k).unwrap().position;
                assert!(st.position.distance(obs) < cfg.sensor.range + 5.0);
            }
        }
    }
    let fixed = SimConfig { sensor: actorcast_sim::SensorConfig { observer: ObserverKind::Fixed, ..Default::default() }, ..small() };
    let s = World::generate(&fixed, 5).unwrap();
    assert!(s[0].scene.meta.sdc_track.is_none());
    assert!(!s[0].scene.tracks.is_empty());
}

#[test]
fn bad_configs_are_errors_not_panics() {
    let mut c = small();
    c.map.lanes_min = -2;
    let e = World::generate(&c, 0).unwrap_err();
    assert!(matches!(e, SimError::Config { field: "map.lanes_min", .. }), "{e}");
    let mut c = small();
    c.seconds = 0.0;
    assert!(World::generate(&c, 0).unwrap_err().to_string().contains("seconds"));
    let mut c = small();
    c.traffic.density_per_lane_km = 1000.0;
    assert!(World::generate(&c, 0).unwrap_err().to_string().contains("impossible"));
    let mut c = small();
    c.traffic.inflow_per_lane_hour = 1e9;
    assert!(World::generate(&c, 0).is_err());
}

#[test]
fn other_map_kinds_and_sizes_work() {
    for (kind, bx, lanes) in [(actorcast_sim::MapKind::Grid, 1, 1), (actorcast_sim::MapKind::Irregular, 3, 2)] {
        let mut c = SimConfig { scenes: 1, seconds: 4.0, ..SimConfig::default() };
        c.map.kind = kind;
        c.map.blocks_x = bx;
        c.map.blocks_y = 2;
        c.map.lanes_max = lanes;
        let s = World::generate(&c, 9).unwrap();
        assert!(s[0].truth.len() > 5, "{kind:?}: {} vehicles", s[0].truth.len());
        assert!(s[0].scene.map.lanes().iter().all(|l| l.speed_limit.unwrap() <= 25.0 * actorcast_sim::MPH + 1e-9));
    }
}

#[test]
fn throughput_smoke() {
    // Not a timed assertion: prints the traffic-only rate for the record (the bench measures it properly).
    let w = World::new(SimConfig::default(), 1).unwrap();
    let t = std::time::Instant::now();
    let n = 4;
    for i in 0..n {
        w.simulate_truth(i).unwrap();
    }
    let traffic = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    for i in 0..n {
        w.scene(i).unwrap();
    }
    let full = t.elapsed().as_secs_f64();
    println!("traffic only: {:.0} scene-s/s; with detector + UKF: {:.0} scene-s/s", n as f64 * 20.0 / traffic, n as f64 * 20.0 / full);
}

/// FNV-1a (64 bit) of a byte string: a stable fingerprint with no extra dependency.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Fingerprints of the scenes, truths and maps for a handful of seeds and configs (the ones the
/// other tests use, plus irregular maps for more seeds): `serde_json` writes every f64 with its
/// shortest round-trip form, so equal hashes mean equal values bit for bit.
fn golden_cases() -> Vec<(&'static str, u64)> {
    let mut out = Vec::new();
    let scenes = |cfg: &SimConfig, seed: u64| fnv1a(&serde_json::to_vec(&World::generate(cfg, seed).unwrap()).unwrap());
    out.push(("small seed 11", scenes(&small(), 11)));
    out.push(("small seed 5", scenes(&small(), 5)));
    let fixed = SimConfig { sensor: actorcast_sim::SensorConfig { observer: ObserverKind::Fixed, ..Default::default() }, ..small() };
    out.push(("fixed observer seed 5", scenes(&fixed, 5)));
    for (name, kind, bx, lanes) in [
        ("grid 1x2 1 lane seed 9", actorcast_sim::MapKind::Grid, 1, 1),
        ("irregular 3x2 2 lanes seed 9", actorcast_sim::MapKind::Irregular, 3, 2),
    ] {
        let mut c = SimConfig { scenes: 1, seconds: 4.0, ..SimConfig::default() };
        c.map.kind = kind;
        c.map.blocks_x = bx;
        c.map.blocks_y = 2;
        c.map.lanes_max = lanes;
        out.push((name, scenes(&c, 9)));
    }
    // Default config, full 20 s scenes (two map groups' first scenes), traffic only.
    let w = World::new(SimConfig::default(), 7).unwrap();
    let truth: Vec<_> = [0usize, 5].iter().map(|&i| w.simulate_truth(i).unwrap()).collect();
    out.push(("default seed 7 truth 0,5", fnv1a(&serde_json::to_vec(&truth).unwrap())));
    // Default config with observation: 8 scenes × 20 s over two map groups.
    out.push(("default 8 scenes seed 2020", scenes(&SimConfig { scenes: 8, ..SimConfig::default() }, 2020)));
    // Maps alone: irregular 3-lane maps over several seeds and groups (exercises the redraws).
    let mut c = SimConfig::default();
    c.map.kind = actorcast_sim::MapKind::Irregular;
    c.map.lanes_max = 3;
    let maps: Vec<_> = (0..6u64)
        .flat_map(|seed| {
            let w = World::new(c.clone(), seed).unwrap();
            (0..3).map(move |g| w.map(g * w.config().scenes_per_map).unwrap())
        })
        .collect();
    out.push(("irregular maps seeds 0-5", fnv1a(&serde_json::to_vec(&maps).unwrap())));
    out
}

/// The fingerprints of `golden_cases` as the generator produced them before the network and
/// traffic modules were restructured: a refactor must leave every scene unchanged bit for bit.
const GOLDEN: &[(&str, u64)] = &[
    ("small seed 11", 0x8aad_ffd4_b2fb_6c23),
    ("small seed 5", 0x8578_7261_8c03_b72b),
    ("fixed observer seed 5", 0xb8cf_231b_c042_7ff1),
    ("grid 1x2 1 lane seed 9", 0x1fb5_7b4a_4b27_677c),
    ("irregular 3x2 2 lanes seed 9", 0xc836_163b_7453_6fdd),
    ("default seed 7 truth 0,5", 0x0211_8675_f994_b090),
    ("default 8 scenes seed 2020", 0xaa4d_1d36_3e33_a160),
    ("irregular maps seeds 0-5", 0xf346_8911_b7f6_0eb0),
];

#[test]
fn golden_scenes_are_unchanged() {
    let got = golden_cases();
    for (name, h) in &got {
        println!("(\"{name}\", 0x{h:016x}),");
    }
    assert_eq!(got, GOLDEN.to_vec());
}

//! WOMD importer against the real sample files in `shared/data/womd` (see its README).
//!
//! Expected values were read independently with `tests/python/womd_walk.py` (a stdlib-only protobuf
//! walk, no protobuf library, no Rust code shared).

use std::path::PathBuf;

use actorcast_logs::womd;
use actorcast_scene::{ActorClass, Scene};

fn data(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd")).join(name)
}

fn one(name: &str) -> (Scene, womd::ImportReport) {
    let mut v = womd::read_tfrecord_detailed(&data(name)).expect("import");
    assert_eq!(v.len(), 1);
    let i = v.remove(0);
    (i.scene, i.report)
}

fn count(s: &Scene, c: ActorClass) -> usize {
    s.tracks.iter().filter(|t| t.class == c).count()
}

#[test]
fn motion_data_one_scenario_counts_and_values() {
    let (s, report) = one("motion_data_one_scenario.tfrecord");
    assert_eq!(s.id, "637f20cafde22ff8");
    assert_eq!(s.grid.len, 91);
    assert_eq!(s.grid.dt, 0.1);
    assert_eq!(s.tracks.len(), 83);
    assert_eq!(count(&s, ActorClass::Vehicle), 70);
    assert_eq!(count(&s, ActorClass::Pedestrian), 10);
    assert_eq!(count(&s, ActorClass::Cyclist), 3);
    assert_eq!(s.map.lanes().len() + report.dropped_lanes, 199);
    assert_eq!(s.map.crosswalks().len(), 4);
    let markings = s.map.lines().iter().filter(|l| l.kind == actorcast_scene::LineKind::LaneMarking).count();
    let edges = s.map.lines().iter().filter(|l| l.kind == actorcast_scene::LineKind::RoadEdge).count();
    assert_eq!((markings, edges), (59, 28));
    // 8 stop signs + 3 speed bumps have no scene counterpart.
    assert_eq!(report.skipped_features, 11);
    assert_eq!(s.map.roads().len(), s.map.lanes().len());
    assert_eq!(s.meta.source, "womd");
    assert_eq!(s.meta.current_step, Some(10));
    assert_eq!(s.meta.sdc_track, Some(2406));
    assert_eq!(s.meta.tracks_to_predict, vec![2320, 1676, 1675]);
    // Present states = valid states (4596 of 83 × 91 per the walk).
    assert_eq!(s.tracks.iter().map(|t| t.len_present()).sum::<usize>(), 4596);

    // Spot check: track 0 (id 1580, vehicle) at the current step.
    let t = &s.tracks[0];
    assert_eq!((t.id, t.class), (1580, ActorClass::Vehicle));
    let st = t.state_at(10).expect("valid at current step");
    assert_eq!(st.position.x, -7792.00341796875);
    assert_eq!(st.position.y, -6685.171875);
    assert!((st.length - 4.77667904).abs() < 1e-6);
    assert!((st.width - 2.06968188).abs() < 1e-6);
    assert!((st.heading - -1.54528213).abs() < 1e-6);
    assert!((st.t - 1.0).abs() < 1e-9);
    let sdc = s.track(2406).expect("sdc").state_at(10).expect("sdc state");
    assert!((sdc.position.x - -7785.916487577568).abs() < 1e-9);
    assert!((sdc.position.y - -6683.40586769982).abs() < 1e-9);
    assert!((sdc.heading - -1.54576147).abs() < 1e-6);
}

#[test]
fn womd_scenario_input_counts_and_values() {
    let (s, report) = one("womd_scenario_input.tfrecord");
    assert_eq!(s.id, "ee519cf571686d19");
    assert_eq!(s.tracks.len(), 257);
    assert_eq!(count(&s, ActorClass::Vehicle), 189);
    assert_eq!(count(&s, ActorClass::Pedestrian), 68);
    assert_eq!(s.map.lanes().len() + report.dropped_lanes, 114);
    assert_eq!(s.map.crosswalks().len(), 4);
    assert_eq!(s.meta.sdc_track, Some(2893));
    assert_eq!(s.meta.tracks_to_predict, vec![625, 2694, 2677, 635]);
    assert_eq!(s.tracks.iter().map(|t| t.len_present()).sum::<usize>(), 8568);
    let t = &s.tracks[0];
    assert_eq!((t.id, t.class), (2639, ActorClass::Pedestrian));
    let st = t.state_at(10).expect("valid");
    assert_eq!(st.position.x, 6395.705078125);
    assert_eq!(st.position.y, 753.3480224609375);
    assert!((st.velocity.x - 0.068359375).abs() < 1e-9);
    assert!((st.velocity.y - -1.30126953).abs() < 1e-6);
    // The grid time, not the raw (drifting) timestamp.
    assert!((st.t - 1.0).abs() < 1e-9);
}

#[test]
fn derived_kinematics_are_consistent() {
    let (s, _) = one("motion_data_one_scenario.tfrecord");
    // Where three consecutive states are valid, acceleration is the backward difference over the two
    // steps before (causal: no state looks at a later one).
    let mut checked = 0;
    let mut flips = 0;
    for t in &s.tracks {
        for k in (t.first_step + 1)..t.end_step().saturating_sub(1) {
            if let (Some(a), Some(_), Some(c)) = (t.state_at(k - 1), t.state_at(k), t.state_at(k + 1)) {
                let b = c;
                let acc = (c.velocity - a.velocity) / 0.2;
                assert!((b.acceleration - acc).length() < 1e-9);
                // The heading change is taken modulo the half turn a box's heading is ambiguous by.
                let mut dh = actorcast_scene::normalize_angle(c.heading - a.heading);
                if dh.abs() > std::f64::consts::FRAC_PI_2 {
                    flips += 1;
                    dh -= std::f64::consts::PI.copysign(dh);
                }
                assert!((b.yaw_rate - dh / 0.2).abs() < 1e-9);
                assert!(b.yaw_rate.abs() <= std::f64::consts::FRAC_PI_2 / 0.2 + 1e-9);
                assert!(b.heading > -std::f64::consts::PI && b.heading <= std::f64::consts::PI);
                checked += 1;
            }
        }
    }
    assert!(checked > 3000, "{checked}");
    eprintln!("{flips} half-turn heading flips among {checked} backward differences");
}

#[test]
fn lane_topology_and_boundaries() {
    let (s, report) = one("motion_data_one_scenario.tfrecord");
    let lanes = s.map.lanes();
    assert!(lanes.iter().any(|l| !l.successors.is_empty()));
    assert!(lanes.iter().any(|l| !l.left_neighbors.is_empty() || !l.right_neighbors.is_empty()));
    let with_bounds = lanes.iter().filter(|l| !l.left_boundary.is_empty() || !l.right_boundary.is_empty()).count();
    assert!(with_bounds > 0);
    // Every successor lists this lane as a predecessor wherever both ends are in the map (WOMD is
    // consistent about that).
    for l in lanes {
        for &succ in &l.successors {
            let n = s.map.lane(succ).expect("filtered refs resolve");
            assert!(n.predecessors.contains(&l.id), "lane {} -> {}", l.id, succ);
        }
    }
    eprintln!("report: {report:?}");
}

//! Realism targets of the built-in world (issue "Built-in traffic world"): physical plausibility over
//! every TRUE trajectory, and difficulty like real urban data over the TRACKED states.

#![allow(clippy::unwrap_used)]

use actorcast_scene::{MapElement, OrientedRect, SampleConfig};
use actorcast_sim::{SimConfig, SimScene, World, difficulty, sim_stats};

/// Separating-axis overlap test of two oriented rectangles.
fn overlap(a: &OrientedRect, b: &OrientedRect) -> bool {
    let axes = [
        glam::DVec2::from_angle(a.heading),
        glam::DVec2::from_angle(a.heading).perp(),
        glam::DVec2::from_angle(b.heading),
        glam::DVec2::from_angle(b.heading).perp(),
    ];
    let (ca, cb) = (a.corners(), b.corners());
    axes.iter().all(|ax| {
        let pa = ca.iter().map(|c| c.dot(*ax));
        let pb = cb.iter().map(|c| c.dot(*ax));
        let (amin, amax) = pa.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x), h.max(x)));
        let (bmin, bmax) = pb.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x), h.max(x)));
        amin <= bmax && bmin <= amax
    })
}

#[derive(Debug, Default)]
struct Physics {
    states: usize,
    overlaps: Vec<String>,
    offroad: Vec<String>,
    max_long_acc: f64,
    max_lat_acc: f64,
    max_jerk: f64,
    max_step: f64,
}

fn physics(scenes: &[SimScene]) -> Physics {
    let mut ph = Physics::default();
    for sc in scenes {
        let map = &sc.scene.map;
        for k in 0..sc.scene.grid.len {
            let boxes: Vec<(u64, OrientedRect)> = sc
                .truth
                .iter()
                .filter_map(|t| {
                    t.state_at(k).map(|s| {
                        let mut r = s.rect();
                        // 5 cm slack in total: 2.5 cm per box side.
                        r.half_length -= 0.025;
                        r.half_width -= 0.025;
                        (t.id, r)
                    })
                })
                .collect();
            for i in 0..boxes.len() {
                for j in i + 1..boxes.len() {
                    let (a, b) = (&boxes[i].1, &boxes[j].1);
                    if a.center.distance(b.center) < a.half_length + b.half_length + 0.1 && overlap(a, b) {
                        ph.overlaps.push(format!("{} step {k}: vehicles {} and {}", sc.scene.id, boxes[i].0, boxes[j].0));
                    }
                }
            }
        }
        for t in &sc.truth {
            let mut prev: Option<&actorcast_scene::TrackedState> = None;
            for (step, s) in t.iter() {
                ph.states += 1;
                let on_road = map.query_radius(s.position, 0.0).iter().any(|e| matches!(e, MapElement::Road(_)));
                if !on_road {
                    ph.offroad.push(format!("{} vehicle {} step {step} at {:?}", sc.scene.id, t.id, s.position));
                }
                let f = glam::DVec2::from_angle(s.heading);
                ph.max_long_acc = ph.max_long_acc.max(s.acceleration.dot(f).abs());
                ph.max_lat_acc = ph.max_lat_acc.max(s.acceleration.dot(f.perp()).abs());
                if let Some(p) = prev {
                    let j = (s.acceleration.dot(f) - p.acceleration.dot(glam::DVec2::from_angle(p.heading))) / 0.1;
                    ph.max_jerk = ph.max_jerk.max(j.abs());
                    let moved = s.position.distance(p.position);
                    let allowed = 0.1 * p.speed().max(s.speed()) + 0.05;
                    ph.max_step = ph.max_step.max(moved - allowed);
                }
                prev = Some(s);
            }
        }
    }
    ph
}

fn check(scenes: usize, seed: u64) {
    let cfg = SimConfig { scenes, ..SimConfig::default() };
    let out = World::generate(&cfg, seed).unwrap();
    let ph = physics(&out);
    let d = difficulty(&out, &SampleConfig::default()).unwrap();
    let st = sim_stats(&out);
    println!("{st}");
    println!(
        "physics over {} true states: overlaps {} offroad {} max |a_long| {:.2} max |a_lat| {:.2} max |jerk| {:.1} max excess step {:.3}",
        ph.states,
        ph.overlaps.len(),
        ph.offroad.len(),
        ph.max_long_acc,
        ph.max_lat_acc,
        ph.max_jerk,
        ph.max_step
    );
    println!("difficulty: {d:?}");
    assert!(ph.overlaps.is_empty(), "overlapping boxes: {:?}", &ph.overlaps[..ph.overlaps.len().min(10)]);
    assert!(ph.offroad.is_empty(), "off road: {:?}", &ph.offroad[..ph.offroad.len().min(10)]);
    assert!(ph.max_long_acc <= 4.0 + 1e-9, "longitudinal acceleration {}", ph.max_long_acc);
    assert!(ph.max_lat_acc <= 4.0 + 1e-9, "lateral acceleration {}", ph.max_lat_acc);
    assert!(ph.max_jerk <= 10.5, "jerk {}", ph.max_jerk);
    assert!(ph.max_step <= 0.01, "teleport: {} m beyond v·dt", ph.max_step);
    assert!(d.samples > 1000, "too few samples: {}", d.samples);
    assert!((0.8..=2.5).contains(&d.cv_ade), "CV ADE {}", d.cv_ade);
    assert!(d.turn_share >= 0.15, "turn share {}", d.turn_share);
    assert!(d.speed_change_share >= 0.05, "speed-change share {}", d.speed_change_share);
}

/// The always-on version: 20 scenes of the default config.
#[test]
fn realism_20_scenes() {
    check(20, 7);
}

/// The full check over 200 scenes of 20 s (run with `--ignored`; figures in docs/crates/sim.md).
#[test]
#[ignore]
fn realism_200_scenes() {
    check(200, 2020);
}

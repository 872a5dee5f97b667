//! Linear vs Lane-assoc vs Lane-assoc (oracle) on the real WOMD scenes of `shared/data/womd`
//! (val15 + val40), with the lane-association diagnostics.
//!
//! `cargo run --release -p actorcast-baselines --example womd_lane_assoc [-- --stride 5 --json out.json]`
//!
//! The linear model (also lane-assoc's progress model) is cross-fitted: scenes of val15 are predicted
//! with the model fitted on val40 and the other way round, so no scene is predicted by a model that
//! saw it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocDiagnostics, LaneAssocMode, LinearBaseline, LinearConfig};
use actorcast_metrics::{ErrorKind, sample_errors};
use std::io::Write;

use actorcast_scene::{
    DVec2, Prediction, Predictor, Sample, SampleConfig, Scene, extract_samples, normalize_angle, point_segment_distance,
};

fn data_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd"))
}

fn load(dir: &Path, stride: usize) -> Vec<(Scene, Vec<Sample>)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "tfrecord"))
        .collect();
    files.sort();
    let cfg = SampleConfig { stride, ..Default::default() };
    let mut out = Vec::new();
    for f in files {
        let (scenes, errs) = actorcast_logs::womd::read_tfrecord_lenient(&f);
        for e in errs {
            eprintln!("{}: {e}", f.display());
        }
        for s in scenes {
            let samples = extract_samples(&s, &cfg).expect("samples");
            out.push((s, samples));
        }
    }
    out
}

#[derive(Default, Clone)]
struct Acc {
    n: usize,
    sum: [f64; 3],
}

impl Acc {
    fn add(&mut self, s: &Sample, p: &Prediction) {
        let e = sample_errors(s, p);
        self.n += 1;
        for (i, k) in ErrorKind::ALL.iter().enumerate() {
            self.sum[i] += e.horizon_mean(*k);
        }
    }
    fn mean(&self) -> [f64; 3] {
        self.sum.map(|v| v / self.n.max(1) as f64)
    }
}

/// (distance of the current position to the nearest lane whose direction is within 30° of the
/// heading; mean over the future of the same distance for the truth points): how well the lanes
/// could explain the actor's path at all.
fn truth_to_lanes(scene: &Scene, s: &Sample) -> (f64, f64) {
    let d = |p: DVec2, h: f64| -> f64 {
        let mut best = 9.99f64;
        for (li, _) in scene.map.lanes_within(p, 10.0) {
            let c = &scene.map.lanes()[li].centerline;
            for w in c.windows(2) {
                let ab = w[1] - w[0];
                if ab.length_squared() < 1e-12 || normalize_angle(ab.y.atan2(ab.x) - h).abs() > 30f64.to_radians() {
                    continue;
                }
                best = best.min(point_segment_distance(p, w[0], w[1]));
            }
        }
        best
    };
    let lat0 = d(s.current.position, s.current.heading);
    let n = s.future.len().max(1) as f64;
    let fut = s.future.iter().zip(&s.future_headings).map(|(p, h)| d(s.frame.to_world(*p), s.frame.heading_to_world(*h))).sum::<f64>() / n;
    (lat0, fut)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let stride: usize = arg("--stride").map_or(5, |s| s.parse().expect("--stride"));
    let folds = [load(&data_dir().join("val15"), stride), load(&data_dir().join("val40"), stride)];
    let linear: Vec<LinearBaseline> =
        folds.iter().map(|f| LinearBaseline::fit(f.iter().flat_map(|(_, s)| s.iter()), &LinearConfig::default()).expect("fit")).collect();
    let names = ["Linear", "Lane-assoc", "Lane-assoc (oracle)"];
    let mut acc = vec![Acc::default(); names.len()];
    let mut per_fold = vec![vec![Acc::default(); names.len()]; 2];
    let mut diag = LaneAssocDiagnostics::default();
    // --config JSON: lane-assoc settings over the defaults, e.g. '{"keep_lateral_offset": true}'.
    let cfg: LaneAssocConfig = arg("--config").map_or_else(LaneAssocConfig::default, |j| serde_json::from_str(&j).expect("--config"));
    let t0 = std::time::Instant::now();
    // --pictures FILE: lines "scene,actor,step" → JSON for plotting.
    let picture: Option<Vec<(String, u64, usize)>> = arg("--pictures").map(|p| {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((f.first()?.to_string(), f.get(1)?.parse().ok()?, f.get(2)?.parse().ok()?))
            })
            .collect()
    });
    let mut pics = Vec::new();
    let mut dump = arg("--dump").map(|p| {
        let mut w = std::io::BufWriter::new(std::fs::File::create(p).unwrap());
        writeln!(w, "scene,actor,step,v,a,w,outcome,cands,lane,oracle_lane,lat0,lane_cte,lin_de,lin_cte,hon_de,hon_cte,ora_de,ora_cte,x,y")
            .unwrap();
        w
    });
    for (fi, fold) in folds.iter().enumerate() {
        let model = &linear[1 - fi];
        let honest = LaneAssoc::new(cfg.clone(), LaneAssocMode::BestAligned).unwrap().with_progress(model.clone());
        let oracle = LaneAssoc::new(cfg.clone(), LaneAssocMode::Oracle).unwrap().with_progress(model.clone());
        for (scene, samples) in fold {
            let preds: [Vec<Prediction>; 3] = [
                model.predict_samples(scene, samples).unwrap(),
                honest.predict_samples(scene, samples).unwrap(),
                oracle.predict_samples(scene, samples).unwrap(),
            ];
            for (m, p) in preds.iter().enumerate() {
                for (s, q) in samples.iter().zip(p) {
                    acc[m].add(s, q);
                    per_fold[fi][m].add(s, q);
                }
            }
            diag.merge(&honest.diagnose(scene, samples));
            if let Some(sel) = &picture {
                for (k, s) in samples.iter().enumerate() {
                    if !sel.iter().any(|(id, a, st)| *id == scene.id && *a == s.actor && *st == s.step) {
                        continue;
                    }
                    let world = |pts: &[DVec2]| {
                        pts.iter()
                            .map(|p| {
                                let q = s.frame.to_world(*p);
                                [q.x, q.y]
                            })
                            .collect::<Vec<_>>()
                    };
                    let lanes: Vec<Vec<[f64; 2]>> = scene
                        .map
                        .lanes_within(s.current.position, 40.0)
                        .iter()
                        .map(|(li, _)| scene.map.lanes()[*li].centerline.iter().map(|p| [p.x, p.y]).collect())
                        .collect();
                    let hist: Vec<[f64; 2]> = s.history.iter().map(|h| [h.position.x, h.position.y]).collect();
                    let j = serde_json::json!({
                        "id": format!("{}-{}-{}", scene.id, s.actor, s.step),
                        "lanes": lanes, "history": hist, "truth": world(&s.future),
                        "linear": world(&preds[0][k].points), "honest": world(&preds[1][k].points), "oracle": world(&preds[2][k].points),
                    });
                    pics.push(j);
                }
            }
            if let Some(w) = dump.as_mut() {
                for (k, s) in samples.iter().enumerate() {
                    let (_, hi) = honest.predict_one(&scene.map, s, scene.grid.dt);
                    let (_, oi) = oracle.predict_one(&scene.map, s, scene.grid.dt);
                    let e: Vec<[f64; 3]> = preds
                        .iter()
                        .map(|p| {
                            let e = sample_errors(s, &p[k]);
                            [
                                e.horizon_mean(ErrorKind::Displacement),
                                e.horizon_mean(ErrorKind::AlongTrack),
                                e.horizon_mean(ErrorKind::CrossTrack),
                            ]
                        })
                        .collect();
                    let [v, a, w_] = s.state_vector();
                    let (lat0, lane_cte) = truth_to_lanes(scene, s);
                    writeln!(
                        w,
                        "{},{},{},{v:.3},{a:.3},{w_:.4},{},{},{},{},{lat0:.3},{lane_cte:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.2},{:.2}",
                        scene.id,
                        s.actor,
                        s.step,
                        hi.fallback.map_or("followed", |r| r.as_str()),
                        hi.candidates,
                        hi.lane.unwrap_or(0),
                        oi.lane.unwrap_or(0),
                        e[0][0],
                        e[0][2],
                        e[1][0],
                        e[1][2],
                        e[2][0],
                        e[2][2],
                        s.current.position.x,
                        s.current.position.y,
                    )
                    .unwrap();
                }
            }
        }
    }
    let n_scenes = folds[0].len() + folds[1].len();
    println!("{n_scenes} scenes, {} samples (stride {stride}), {:.1} s", acc[0].n, t0.elapsed().as_secs_f64());
    println!("| method | displacement | along-track | cross-track | val15 DE / CTE | val40 DE / CTE |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (m, name) in names.iter().enumerate() {
        let e = acc[m].mean();
        let (a, b) = (per_fold[0][m].mean(), per_fold[1][m].mean());
        println!("| {name} | {:.3} | {:.3} | {:.3} | {:.3} / {:.3} | {:.3} / {:.3} |", e[0], e[1], e[2], a[0], a[2], b[0], b[2]);
    }
    println!();
    println!("{}", diag.markdown());
    if let Some(p) = arg("--pictures-out") {
        std::fs::write(&p, serde_json::to_string(&pics).unwrap()).unwrap();
    }
    if let Some(p) = arg("--json") {
        std::fs::write(&p, serde_json::to_string_pretty(&diag).unwrap()).unwrap();
    }
}

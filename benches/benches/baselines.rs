//! Baseline benches on the real WOMD scene `637f20cafde22ff8` (`shared/data/womd`): every vehicle
//! sample of one 10 Hz frame (static ones included: a real-time system predicts them all), predicted
//! by UKF, Linear and Lane-assoc (best-aligned and oracle). Throughput is predictions per second on
//! one core. `cargo bench -p actorcast-benches --bench baselines`.

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, LinearBaseline, LinearConfig, UkfBaseline};
use actorcast_scene::{Predictor, Sample, SampleConfig, Scene, extract_samples};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

const WOMD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/womd/motion_data_one_scenario.tfrecord");

fn load() -> Option<(Scene, Vec<Sample>, Vec<Sample>)> {
    let scenes = match actorcast_logs::womd::read_tfrecord(Path::new(WOMD)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("skipping baselines bench: {e}");
            return None;
        }
    };
    let scene = scenes.into_iter().next()?;
    let cfg = SampleConfig { keep_static: true, ..Default::default() };
    let all = extract_samples(&scene, &cfg).ok()?;
    // The frame with the most vehicle samples.
    let mut best = (0, 0);
    for s in &all {
        let n = all.iter().filter(|x| x.step == s.step).count();
        if n > best.1 {
            best = (s.step, n);
        }
    }
    let frame: Vec<Sample> = all.iter().filter(|s| s.step == best.0).cloned().collect();
    eprintln!("WOMD scene {}: {} vehicle samples in frame step {} ({} samples in total)", scene.id, frame.len(), best.0, all.len());
    Some((scene, frame, all))
}

fn bench(c: &mut Criterion) {
    let Some((scene, frame, all)) = load() else { return };
    let linear = match LinearBaseline::fit(&all, &LinearConfig { ridge: 1.0, ..LinearConfig::default() }) {
        Ok(m) => m,
        Err(e) => panic!("fit: {e}"),
    };
    let la = |mode| LaneAssoc::new(LaneAssocConfig::default(), mode).unwrap_or_else(|e| panic!("{e}"));
    let predictors: Vec<Box<dyn Predictor>> = vec![
        Box::new(UkfBaseline::default()),
        Box::new(linear),
        Box::new(la(LaneAssocMode::BestAligned)),
        Box::new(la(LaneAssocMode::Oracle)),
    ];
    report_errors(&scene, &predictors);
    let mut g = c.benchmark_group("baselines_womd_frame");
    g.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(frame.len() as u64));
    for p in &predictors {
        g.bench_function(p.name(), |b| b.iter(|| black_box(p.predict_samples(&scene, black_box(&frame)))));
    }
    g.finish();
}

/// Prints Table 1 for the scene's non-static vehicle samples (a smoke figure on one real scene, not
/// a test-split result: the linear model is fitted on this same scene).
fn report_errors(scene: &Scene, predictors: &[Box<dyn Predictor>]) {
    let Ok(samples) = extract_samples(scene, &SampleConfig::default()) else { return };
    let Ok(mut ev) = actorcast_metrics::Evaluation::new(actorcast_metrics::EvalConfig::default()) else { return };
    for p in predictors {
        match p.predict_samples(scene, &samples) {
            Ok(preds) => {
                if let Err(e) = ev.evaluate(p.name(), &samples, &preds) {
                    eprintln!("{e}");
                }
            }
            Err(e) => eprintln!("{}: {e}", p.name()),
        }
    }
    // The lateral-offset variant, for comparison.
    let keep = LaneAssocConfig { keep_lateral_offset: true, ..Default::default() };
    for mode in [LaneAssocMode::BestAligned, LaneAssocMode::Oracle] {
        if let Ok(la) = LaneAssoc::new(keep.clone(), mode)
            && let Ok(preds) = la.predict_samples(scene, &samples)
        {
            let name = format!("{} keep-offset", la.name());
            if let Err(e) = ev.evaluate(&name, &samples, &preds) {
                eprintln!("{e}");
            }
        }
    }
    if let Ok(r) = ev.report() {
        eprintln!("{}", r.table_markdown());
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);

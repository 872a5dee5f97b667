//! A downstream program: feed tracker frames to a forecaster, get forecasts. Copy it into your
//! crate; replace the simulated frames with your tracker's.
//!
//! ```text
//! cargo run --release -p actorcast-forecast --example downstream              # lane follower
//! cargo run --release -p actorcast-forecast --example downstream -- MODEL_DIR # a trained model
//! ```
//!
//! `MODEL_DIR` is a model directory (`model.json` + `weights.bpk` [+ `calibration.json`]), e.g.
//! `target/actorcast/pipeline/quick-seed42/models/mnv2-lstm-eq5/model` after `cargo xtask pipeline`.

use std::sync::Arc;
use std::time::Duration;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode};
use actorcast_forecast::{Forecaster, ForecasterConfig, TrackerFrame};
use actorcast_scene::Predictor;
use actorcast_sim::{SimConfig, World};
use actorcast_zoo::TrainedModel;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Any `Predictor` works: a trained model (σ calibrated when its directory holds a calibration)
    // or a baseline.
    let predictor: Box<dyn Predictor> = match std::env::args().nth(1) {
        Some(dir) => {
            let mut model = TrainedModel::load(std::path::Path::new(&dir))?;
            // One forward pass per frame, whatever the number of actors.
            model.batch_size = 512;
            Box::new(model)
        }
        None => Box::new(LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned)?),
    };
    // A recorded scene stands in for the live tracker: its frames are replayed one by one, and only
    // the present of each frame reaches the forecaster.
    let scene = World::generate(&SimConfig { scenes: 1, seconds: 8.0, ..SimConfig::default() }, 7)?.remove(0).scene;
    let mut forecaster = Forecaster::new(Arc::clone(&scene.map), predictor, ForecasterConfig::default())?;
    println!("forecaster: {} with history K = {}", forecaster.predictor().name(), forecaster.history());

    let mut latencies: Vec<Duration> = Vec::new();
    for frame in TrackerFrame::replay(&scene) {
        let out = forecaster.push(&frame)?;
        latencies.push(out.latency);
        if out.step % 20 == 0 {
            println!(
                "t = {:5.1} s: {:3} actors forecast, {:3} skipped, {:6.2} ms",
                out.t,
                out.forecasts.len(),
                out.skipped.len(),
                out.latency.as_secs_f64() * 1e3
            );
            if let Some(f) = out.forecasts.first() {
                let last = f.points_world.last().copied().unwrap_or_default();
                let sigma = f.sigma.as_ref().and_then(|s| s.last()).map_or("-".into(), |s| format!("{s:.2} m"));
                println!("    actor {}: at 3 s ({:.1}, {:.1}) m, σ {sigma}", f.actor, last.x, last.y);
            }
            for s in out.skipped.iter().take(2) {
                println!("    skipped actor {}: {}", s.actor, s.reason);
            }
        }
    }
    if latencies.is_empty() {
        return Ok(());
    }
    latencies.sort();
    let pct = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize].as_secs_f64() * 1e3;
    println!("{} frames: latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms", latencies.len(), pct(0.5), pct(0.99), pct(1.0));
    Ok(())
}

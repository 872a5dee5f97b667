//! `cargo xtask inspect`: what an actorcast log holds.

use std::path::PathBuf;

use actorcast_logs::LogReader;
use actorcast_logs::log::{TOPIC_MAP, TOPIC_SCENE_INFO};

/// Print a log's topics, message counts, time span and map summary.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The `.mcap` log.
    pub log: PathBuf,
}

/// Runs the inspection.
pub fn run(args: Args) -> anyhow::Result<()> {
    let r = LogReader::open(&args.log)?;
    let s = r.summary();
    println!("{}", args.log.display());
    println!("  messages: {}  chunks: {}", s.messages, s.chunks);
    if let Some((a, b)) = s.time_span {
        println!("  time span: {:.3} s … {:.3} s ({:.3} s)", a as f64 * 1e-9, b as f64 * 1e-9, (b - a) as f64 * 1e-9);
    }
    println!("  {:<16} {:>9}  schema", "topic", "messages");
    for t in &s.topics {
        println!("  {:<16} {:>9}  {}", t.topic, t.messages, t.schema);
    }
    if s.topics.iter().any(|t| t.topic == TOPIC_SCENE_INFO) {
        let i = r.scene_info()?;
        println!(
            "  scene {} (source {}): {} steps of {} s from t0 = {} s, {} tracks, sdc {:?}, {} to predict, current step {:?}",
            i.scene_id,
            i.source,
            i.steps,
            i.dt,
            i.t0,
            i.tracks.len(),
            i.sdc_track,
            i.tracks_to_predict.len(),
            i.current_step
        );
    }
    if s.topics.iter().any(|t| t.topic == TOPIC_MAP) {
        let m = r.map()?;
        let bounds = m.bounds().map(|(lo, hi)| format!("{:.0} × {:.0} m", hi.x - lo.x, hi.y - lo.y)).unwrap_or_else(|| "empty".into());
        println!(
            "  map: {} lanes, {} road polygons, {} crosswalks, {} map lines; extent {bounds}",
            m.lanes().len(),
            m.roads().len(),
            m.crosswalks().len(),
            m.lines().len()
        );
    }
    Ok(())
}

use std::sync::Arc;
fn rss_mb() -> f64 {
    let s = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: f64 = s.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096.0 / 1e6
}
fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let files: Vec<String> = std::fs::read_dir(&dir)?.map(|e| e.unwrap().file_name().into_string().unwrap()).filter(|f| f.ends_with(".mcap")).collect();
    println!("{} logs, rss {:.0} MB", files.len(), rss_mb());
    let scenes = actorcast_experiment::load_scenes(&dir, &files)?;
    println!("scenes loaded: rss {:.0} MB", rss_mb());
    let model = actorcast_zoo::ModelConfig::default();
    let cfg = actorcast_scene::SampleConfig { history: model.sample_history().max(11), horizon: 30, ..Default::default() };
    let part = actorcast_experiment::part_of(scenes.clone(), &cfg)?;
    println!("samples {}: rss {:.0} MB", part.samples.len(), rss_mb());
    let ds = actorcast_zoo::Dataset::new("x", scenes.clone(), part.samples.clone(), &model)?;
    println!("dataset (prepared maps, raster {} px): rss {:.0} MB", model.raster.size, rss_mb());
    drop(ds);
    drop(part);
    println!("dropped dataset+part: rss {:.0} MB", rss_mb());
    let _ = Arc::strong_count(&scenes[0]);
    Ok(())
}

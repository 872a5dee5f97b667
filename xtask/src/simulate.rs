//! `cargo xtask simulate`: the built-in traffic world → one actorcast MCAP log per scene.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use actorcast_scene::SampleConfig;
use actorcast_sim::{ObserverKind, RenderOptions, SimConfig, SimScene, World, difficulty, render_png, sim_stats};
use anyhow::Context;
use rayon::prelude::*;

/// Observer of the simulated traffic.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Observer {
    /// A vehicle in traffic (the self-driving car; `sdc_track`).
    Vehicle,
    /// A fixed sensor at the central intersection.
    Fixed,
}

/// Simulate the built-in urban traffic world and write `<OUT>/scene-XXXX.mcap` per scene.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Number of scenes.
    #[arg(long, default_value_t = 16)]
    pub scenes: usize,
    /// Seconds per scene (10 Hz).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// World seed (scene i draws from the stream (seed, i)).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// A JSON `SimConfig` (any subset of fields; the rest are the defaults). `--scenes`/`--seconds` override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the observer.
    #[arg(long, value_enum)]
    pub observer: Option<Observer>,
    /// Render a top view of the first scenes (`scene-XXXX.png`, up to 4).
    #[arg(long)]
    pub png: bool,
    /// Print traffic and difficulty statistics of the generated scenes (keeps all scenes in memory).
    #[arg(long)]
    pub stats: bool,
}

/// Runs the simulation.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str::<SimConfig>(&text).with_context(|| format!("parsing sim config {}", p.display()))?
        }
        None => SimConfig::default(),
    };
    cfg.scenes = args.scenes;
    cfg.seconds = args.seconds;
    if let Some(o) = args.observer {
        cfg.sensor.observer = match o {
            Observer::Vehicle => ObserverKind::Vehicle,
            Observer::Fixed => ObserverKind::Fixed,
        };
    }
    let world = World::new(cfg.clone(), args.seed)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = actorcast_experiment::progress_bar(cfg.scenes as u64, "simulate");
    let tracks = AtomicUsize::new(0);
    let t0 = std::time::Instant::now();
    let keep = args.stats || args.png;
    let kept: Vec<Option<SimScene>> = (0..cfg.scenes)
        .into_par_iter()
        .map(|i| -> anyhow::Result<Option<SimScene>> {
            let s = world.scene(i).with_context(|| format!("simulating scene {i}"))?;
            let path = args.out.join(format!("scene-{i:04}.mcap"));
            actorcast_logs::write_scene(&path, &s.scene, &[]).with_context(|| format!("writing {}", path.display()))?;
            tracks.fetch_add(s.scene.tracks.len(), Ordering::Relaxed);
            bar.inc(1);
            Ok((keep && (args.stats || i < 4)).then_some(s))
        })
        .collect::<anyhow::Result<_>>()?;
    bar.finish();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "wrote {} scenes ({} tracks) to {} in {secs:.1} s ({:.0} scene-seconds per second)",
        cfg.scenes,
        tracks.load(Ordering::Relaxed),
        args.out.display(),
        cfg.scenes as f64 * cfg.seconds / secs.max(1e-9)
    );
    let scenes: Vec<SimScene> = kept.into_iter().flatten().collect();
    if args.png {
        for s in scenes.iter().take(4) {
            let step = s.scene.grid.len / 2;
            let png = render_png(s, &RenderOptions { step, ..RenderOptions::default() })?;
            let idx = s.scene.id.rsplit('-').next().unwrap_or("0");
            let path = args.out.join(format!("scene-{idx}.png"));
            actorcast_scene::write_atomic(&path, &png)?;
            println!("rendered {}", path.display());
        }
    }
    if args.stats {
        println!("{}", sim_stats(&scenes));
        let d = difficulty(&scenes, &SampleConfig::default())?;
        println!(
            "samples (K=5, H=30, static removed): {}  constant-velocity ADE {:.2} m  FDE {:.2} m  turning > 30°: {:.1}%  speed change > 2 m/s: {:.1}%",
            d.samples,
            d.cv_ade,
            d.cv_fde,
            100.0 * d.turn_share,
            100.0 * d.speed_change_share
        );
    }
    Ok(())
}

//! `cargo xtask raster`: rasters of a log (§3.1.1) as PNGs plus a contact sheet, for people.

use std::path::{Path, PathBuf};

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget, contact_sheet, draw_trajectory, rgb_to_png};
use actorcast_scene::{ActorClass, ActorFrame, DVec2, Scene, write_atomic};
use anyhow::{Context, bail};

/// Render the paper's rasters of one time step of a log: `<OUT>/actor-<ID>-step-<T>.png` per actor of
/// interest and `<OUT>/contact_sheet.png` (a grid of them).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A WOMD `.tfrecord` (the first scenario, or `--scene`) or an actorcast `.mcap` log.
    pub log: PathBuf,
    /// Grid step t_j (10 Hz index); default: the scene's current step (WOMD `current_time_index`), else 10.
    #[arg(long = "t")]
    pub t: Option<usize>,
    /// The actor of interest's track id.
    #[arg(long, conflicts_with = "all", required_unless_present = "all")]
    pub actor: Option<u64>,
    /// Every actor present at t_j (of `--classes`) as actor of interest.
    #[arg(long)]
    pub all: bool,
    /// Classes for `--all` (comma-separated: vehicle, pedestrian, cyclist, other).
    #[arg(long, value_delimiter = ',', default_value = "vehicle")]
    pub classes: Vec<String>,
    /// Scenario index inside a multi-scenario `.tfrecord`.
    #[arg(long, default_value_t = 0)]
    pub scene: usize,
    /// A JSON `RasterConfig` (any subset of fields; the rest are the paper's defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// History length K (overrides the config).
    #[arg(long)]
    pub history: Option<usize>,
    /// Overlay the ground-truth future t_{j+1} … t_{j+30} as a dotted green trajectory (Fig. 1c).
    #[arg(long)]
    pub future: bool,
    /// Render with the wgpu rasterizer instead of the CPU one.
    #[arg(long)]
    pub gpu: bool,
    /// Rasters per contact-sheet row.
    #[arg(long, default_value_t = 8)]
    pub cols: usize,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

fn load_scene(path: &Path, index: usize) -> anyhow::Result<Scene> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "mcap" => actorcast_logs::read_scene(path).with_context(|| format!("reading {}", path.display())),
        "tfrecord" => {
            let mut scenes = actorcast_logs::womd::read_tfrecord(path).with_context(|| format!("reading {}", path.display()))?;
            if index >= scenes.len() {
                bail!("{}: scenario index {index} out of range ({} scenarios)", path.display(), scenes.len());
            }
            Ok(scenes.swap_remove(index))
        }
        _ => bail!("{}: unknown log type (expected .tfrecord or .mcap)", path.display()),
    }
}

fn parse_class(s: &str) -> anyhow::Result<ActorClass> {
    Ok(match s.trim().to_ascii_lowercase().as_str() {
        "vehicle" => ActorClass::Vehicle,
        "pedestrian" => ActorClass::Pedestrian,
        "cyclist" => ActorClass::Cyclist,
        "other" => ActorClass::Other,
        o => bail!("unknown class `{o}` (vehicle, pedestrian, cyclist, other)"),
    })
}

/// Renders and writes the rasters.
pub fn run(args: Args) -> anyhow::Result<()> {
    let scene = load_scene(&args.log, args.scene)?;
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str::<RasterConfig>(&text).with_context(|| format!("parsing raster config {}", p.display()))?
        }
        None => RasterConfig::default(),
    };
    if let Some(k) = args.history {
        cfg.history = k;
    }
    cfg.validate()?;
    let step = args.t.or(scene.meta.current_step).unwrap_or(10);
    if step >= scene.grid.len {
        bail!("--t {step}: the scene has {} steps", scene.grid.len);
    }
    let classes: Vec<ActorClass> = args.classes.iter().map(|s| parse_class(s)).collect::<anyhow::Result<_>>()?;
    let targets: Vec<RasterTarget> = if let Some(id) = args.actor {
        let i = scene.tracks.iter().position(|t| t.id == id).with_context(|| format!("scene {} has no track {id}", scene.id))?;
        if scene.tracks[i].state_at(step).is_none() {
            bail!("track {id} is not tracked at step {step}");
        }
        vec![RasterTarget { track_index: i, step }]
    } else {
        RasterTarget::tracked_at(&scene, step, &classes)
    };
    if targets.is_empty() {
        bail!("no actor of classes {:?} at step {step}", args.classes);
    }
    let map = PreparedMap::new(&scene.map, &cfg);
    let mut batch = RasterBatch::new(&cfg);
    let t0 = std::time::Instant::now();
    let stats = if args.gpu {
        let g = actorcast_raster::GpuRasterizer::new(cfg.clone())?;
        eprintln!("GPU adapter: {}", g.adapter_name());
        let gm = g.upload_map(&map)?;
        g.render(&scene, &gm, &targets, &mut batch)?
    } else {
        CpuRasterizer::new(cfg.clone())?.render(&scene, &map, &targets, &mut batch)?
    };
    let dt = t0.elapsed();
    if args.future {
        for (i, t) in targets.iter().enumerate() {
            let tr = &scene.tracks[t.track_index];
            let Some(cur) = tr.state_at(step) else { continue };
            let frame = ActorFrame::of(cur);
            let pts: Vec<DVec2> = (step + 1..=step + 30).filter_map(|s| tr.state_at(s)).map(|s| frame.to_actor(s.position)).collect();
            if let Some(r) = batch.raster_mut(i) {
                draw_trajectory(r, &cfg, &pts, [0, 255, 0], true)?;
            }
        }
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    for (i, t) in targets.iter().enumerate() {
        let id = scene.tracks[t.track_index].id;
        write_atomic(&args.out.join(format!("actor-{id}-step-{step}.png")), &batch.to_png(i)?)?;
    }
    let rasters: Vec<&[u8]> = (0..batch.len()).map(|i| batch.raster(i)).collect();
    let (rgb, w, h) = contact_sheet(&rasters, cfg.size, args.cols, 4, [255, 255, 255])?;
    write_atomic(&args.out.join("contact_sheet.png"), &rgb_to_png(&rgb, w, h)?)?;
    println!(
        "scene {} step {step}: {} rasters ({} px, K = {}) in {:.1} ms ({}), {} map items, {} boxes, {} skipped geometry → {}",
        scene.id,
        batch.len(),
        cfg.size,
        cfg.history,
        dt.as_secs_f64() * 1e3,
        if args.gpu { "GPU" } else { "CPU" },
        stats.map_items,
        stats.boxes_drawn,
        stats.skipped_geometry,
        args.out.display()
    );
    Ok(())
}

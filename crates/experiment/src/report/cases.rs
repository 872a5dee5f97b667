//! The report's case studies (Fig. 3's four columns: prediction, aleatoric σ̂, epistemic spread,
//! occlusion sensitivity) and the time × horizon error heatmap (Fig. 5): case selection and raster
//! drawing.

use std::fmt::Write as _;

use actorcast_metrics::{ErrorHeatmap, HeatmapKind};
use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget, draw_trajectory, planar_to_png};
use actorcast_scene::{DVec2, Predictor, Sample, SampleConfig, Scene, extract_samples, write_atomic};
use actorcast_zoo::TrainedModel;
use anyhow::Context as _;

use super::{Context, rel};
use crate::data::Part;

/// A display raster config: the paper's 300 px at 0.1 m/px (same field of view as every preset).
fn display_cfg(model_cfg: &RasterConfig) -> RasterConfig {
    RasterConfig { history: model_cfg.history, ..RasterConfig::default() }
}

fn render_display(scene: &Scene, sample: &Sample, cfg: &RasterConfig) -> anyhow::Result<Vec<u8>> {
    let r = CpuRasterizer::new(cfg.clone())?;
    let map = PreparedMap::new(&scene.map, cfg);
    let mut batch = RasterBatch::new(cfg);
    r.render(scene, &map, &[RasterTarget::from(sample)], &mut batch)?;
    Ok(batch.raster(0).to_vec())
}

/// Outlines a circle of `radius_m` around an actor-frame point on a planar raster.
fn draw_ring(raster: &mut [u8], cfg: &RasterConfig, center: DVec2, radius_m: f64, color: [u8; 3]) {
    let n = cfg.size;
    let plane = n * n;
    if raster.len() < 3 * plane || !(radius_m.is_finite() && radius_m > 0.0) {
        return;
    }
    let steps = ((radius_m / cfg.resolution) * 8.0).clamp(16.0, 720.0) as usize;
    for i in 0..steps {
        let a = i as f64 / steps as f64 * std::f64::consts::TAU;
        let (c, r) = cfg.actor_to_pixel(center + DVec2::from_angle(a) * radius_m);
        if c < 0.0 || r < 0.0 || c >= n as f64 || r >= n as f64 {
            continue;
        }
        let idx = r as usize * n + c as usize;
        for (ch, v) in color.iter().enumerate() {
            raster[ch * plane + idx] = *v;
        }
    }
}

const GREEN: [u8; 3] = [0, 220, 0];
const BLUE: [u8; 3] = [40, 110, 255];
const WHITE: [u8; 3] = [255, 255, 255];
const MAGENTA: [u8; 3] = [255, 0, 255];

struct Case {
    title: &'static str,
    why: String,
    scene: usize,
    sample: Sample,
}

/// Picks up to three test samples: a turn, a lane change (or a strong braking / obstacle case) and an
/// actor off the lane network (an off-street entry, when there is one).
fn pick_cases(test: &Part) -> anyhow::Result<Vec<Case>> {
    // (value, scene, sample) of the best candidate of each kind so far, in sample order.
    type Best = Option<(f64, usize, Sample)>;
    let (mut turn, mut lane_change, mut off_lane, mut brake): (Best, Best, Best, Best) = (None, None, None, None);
    test.for_each_scene(|si, scene, samples| {
        for s in samples {
            let h = s.future.len();
            if h == 0 {
                continue;
            }
            let end_heading = s.future_headings[h - 1].abs();
            let end = s.future[h - 1];
            if end_heading > 30f64.to_radians() && turn.as_ref().is_none_or(|(v, ..)| end_heading > *v) {
                turn = Some((end_heading, si, s.clone()));
            }
            if end_heading < 10f64.to_radians() && end.y.abs() > 2.0 && lane_change.as_ref().is_none_or(|(v, ..)| end.y.abs() > *v) {
                lane_change = Some((end.y.abs(), si, s.clone()));
            }
            let speed = s.current.speed();
            let map = &scene.map;
            if speed > 1.0
                && !map.lanes().is_empty()
                && map.lanes_within(s.current.position, 2.5).is_empty()
                && off_lane.as_ref().is_none_or(|(v, ..)| speed > *v)
            {
                off_lane = Some((speed, si, s.clone()));
            }
            let dv = s.current.longitudinal_acceleration();
            if dv < -1.5 && brake.as_ref().is_none_or(|(v, ..)| dv < *v) {
                brake = Some((dv, si, s.clone()));
            }
        }
        Ok(())
    })?;
    let mut out = Vec::new();
    let mut push = |title, why: String, best: Best| {
        if let Some((_, scene, sample)) = best {
            out.push(Case { title, why, scene, sample });
        }
    };
    let why = |b: &Best, f: &dyn Fn(f64) -> String| b.as_ref().map(|(v, ..)| f(*v)).unwrap_or_default();
    push("Turn", why(&turn, &|v| format!("heading changes {:.0}° over 3 s", v.to_degrees())), turn);
    if lane_change.is_some() {
        push("Lane change / obstacle", why(&lane_change, &|v| format!("{v:.1} m lateral shift, heading kept")), lane_change);
    } else {
        push("Braking", why(&brake, &|v| format!("decelerating at {:.1} m/s²", -v)), brake);
    }
    push("Off-street entry", why(&off_lane, &|v| format!("{v:.1} m/s, no lane within 2.5 m")), off_lane);
    Ok(out)
}

pub(super) fn case_studies(ctx: &Context, model: &TrainedModel, md: &mut String) -> anyhow::Result<()> {
    let dir = ctx.run_dir.join("cases");
    std::fs::create_dir_all(&dir)?;
    let cases = pick_cases(ctx.test)?;
    writeln!(md, "## Case studies (Fig. 3), model {}\n", model.name())?;
    writeln!(
        md,
        "Columns: (1) ground truth (dotted green) and prediction (dotted blue) over the raster; (2) aleatoric σ̂ as \
         circles (white) every 0.5 s; (3) epistemic spread from MC dropout (p = 0.5 in the FC layers, {} passes): \
         mean (magenta) and √variance circles; (4) occlusion sensitivity: a black box swept over the model's input \
         raster, brighter = larger change of the average displacement.\n",
        ctx.preset.mc_passes
    )?;
    if cases.is_empty() {
        writeln!(md, "No test sample qualified as a case study.\n")?;
        return Ok(());
    }
    writeln!(md, "| Case | State | Prediction | Aleatoric σ̂ | Epistemic (MC dropout) | Occlusion |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    let mcfg = model.config().raster.clone();
    let dcfg = display_cfg(&mcfg);
    for (ci, case) in cases.iter().enumerate() {
        let (scene, _) = ctx.test.scene(case.scene)?;
        let scene = &*scene;
        let pred = model.predict_samples(scene, std::slice::from_ref(&case.sample)).context("case study prediction")?;
        let pred = pred.into_iter().next().context("no prediction")?;
        let base = render_display(scene, &case.sample, &dcfg)?;

        let mut c1 = base.clone();
        draw_trajectory(&mut c1, &dcfg, &case.sample.future, GREEN, true)?;
        draw_trajectory(&mut c1, &dcfg, &pred.points, BLUE, true)?;

        let mut c2 = base.clone();
        draw_trajectory(&mut c2, &dcfg, &pred.points, BLUE, true)?;
        if let Some(sig) = &pred.sigma {
            for h in (4..pred.points.len()).step_by(5) {
                draw_ring(&mut c2, &dcfg, pred.points[h], sig[h], WHITE);
            }
        }

        let mut c3 = base.clone();
        let mc =
            actorcast_zoo::mc_dropout_seeded(model, scene, std::slice::from_ref(&case.sample), ctx.preset.mc_passes.max(2), 0.5, ctx.seed)?;
        if let Some(mc) = mc.first() {
            draw_trajectory(&mut c3, &dcfg, &mc.mean, MAGENTA, true)?;
            for h in (4..mc.mean.len()).step_by(5) {
                draw_ring(&mut c3, &dcfg, mc.mean[h], mc.variance[h].sqrt(), WHITE);
            }
        }

        let box_px = ((15.0 * mcfg.size as f64 / 300.0).round() as usize).max(3);
        let occ = actorcast_zoo::occlusion_sensitivity(model, scene, &case.sample, box_px, ctx.preset.occlusion_stride.max(1))?;
        let occ_png = actorcast_zoo::render_occlusion_png(&occ)?;

        let names = ["prediction", "aleatoric", "epistemic"];
        let mut cells = Vec::new();
        for (img, name) in [c1, c2, c3].iter().zip(names) {
            let file = dir.join(format!("case{ci}_{name}.png"));
            write_atomic(&file, &planar_to_png(img, dcfg.size, dcfg.size)?)?;
            cells.push(format!("<img src=\"{}\" width=\"220\">", rel(ctx.run_dir, &file)));
        }
        let occ_file = dir.join(format!("case{ci}_occlusion.png"));
        write_atomic(&occ_file, &occ_png)?;
        cells.push(format!("<img src=\"{}\" width=\"220\">", rel(ctx.run_dir, &occ_file)));
        let [v, a, hcr] = case.sample.state_vector();
        writeln!(
            md,
            "| **{}** ({}; actor {} at t = {:.1} s) | v = {v:.1} m/s, a = {a:.1} m/s², hcr = {:.1} °/s | {} |",
            case.title,
            case.why,
            case.sample.actor,
            case.sample.t,
            hcr.to_degrees(),
            cells.join(" | ")
        )?;
    }
    writeln!(md)?;
    Ok(())
}

/// Fig. 5: one actor through an event (its largest turn in the test split), every step, for the best
/// model and the UKF.
pub(super) fn heatmap_section(ctx: &Context, model: &TrainedModel, md: &mut String) -> anyhow::Result<()> {
    // The sample with the largest final heading change (the last of equals).
    let mut largest: Option<(f64, usize, actorcast_scene::ActorId)> = None;
    ctx.test.for_each_scene(|si, _, samples| {
        for s in samples.iter().filter(|s| !s.future_headings.is_empty()) {
            let h = s.future_headings.last().map_or(0.0, |h| h.abs());
            if largest.is_none_or(|(v, ..)| h.total_cmp(&v).is_ge()) {
                largest = Some((h, si, s.actor));
            }
        }
        Ok(())
    })?;
    let Some((_, si, actor)) = largest else {
        return Ok(());
    };
    let (scene, _) = ctx.test.scene(si)?;
    let scene = &*scene;
    let cfg = SampleConfig { stride: 1, keep_static: true, history: model.config().sample_history(), ..SampleConfig::default() };
    let samples: Vec<Sample> = extract_samples(scene, &cfg)?.into_iter().filter(|s| s.actor == actor).collect();
    if samples.len() < 2 {
        return Ok(());
    }
    writeln!(md, "## Error heatmap through an event (Fig. 5)\n")?;
    writeln!(
        md,
        "Actor {actor} of scene {} (its largest turn in the test split), predicted at every step: x = time, y = horizon, colour = error (m).\n",
        scene.id
    )?;
    let ukf = actorcast_baselines::UkfBaseline::new(actorcast_baselines::UkfBaselineConfig::default());
    let methods: [(&str, &dyn Predictor); 2] = [(model.name(), model), ("UKF", &ukf)];
    let mut vmax: f64 = 0.0;
    let mut maps = Vec::new();
    for (name, m) in methods {
        let p = m.predict_samples(scene, &samples)?;
        let map = ErrorHeatmap::from_samples(name, &samples, &p, scene.grid.dt)?;
        vmax = vmax.max(map.max_error());
        maps.push((name, map));
    }
    let plots = ctx.run_dir.join("plots");
    writeln!(md, "| Method | Cross-track | Along-track |\n|---|---|---|")?;
    for (i, (name, map)) in maps.iter().enumerate() {
        let mut cells = Vec::new();
        for (kind, label) in [(HeatmapKind::CrossTrack, "cross"), (HeatmapKind::AlongTrack, "along")] {
            let files = actorcast_metrics::plot_heatmap(
                map,
                kind,
                &format!("{name}: {label}-track error"),
                Some(vmax),
                &plots.join(format!("heatmap_{i}_{label}")),
            )?;
            cells.push(format!("<img src=\"{}\" width=\"360\">", rel(ctx.run_dir, &files.png)));
        }
        writeln!(md, "| {name} | {} |", cells.join(" | "))?;
    }
    writeln!(md)?;
    Ok(())
}

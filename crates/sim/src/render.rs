//! A top view of a scene for people: roads, crosswalks, lanes, boxes and trajectories (PNG).

use actorcast_scene::{LineKind, OrientedRect};
use glam::DVec2;
use serde::{Deserialize, Serialize};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

use crate::config::SimError;
use crate::world::SimScene;

/// What [`render_png`] draws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RenderOptions {
    /// Output width (and height), pixels.
    pub size_px: u32,
    /// Grid step whose boxes are drawn.
    pub step: usize,
    /// Seconds of true trajectory drawn before and after `step`.
    pub trail_seconds: f64,
    /// Draw the tracked (observed) boxes too, outlined.
    pub tracked: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { size_px: 1400, step: 100, trail_seconds: 4.0, tracked: true }
    }
}

fn color(r: u8, g: u8, b: u8, a: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(r, g, b, a));
    p.anti_alias = true;
    p
}

/// Renders `scene` as a PNG (bytes). The whole map is shown, north up.
pub fn render_png(scene: &SimScene, opts: &RenderOptions) -> Result<Vec<u8>, SimError> {
    let map = &scene.scene.map;
    let Some((lo, hi)) = map.bounds() else { return Err(SimError::Map("cannot render an empty map".into())) };
    let size = opts.size_px.clamp(64, 8192);
    let mut pm = Pixmap::new(size, size).ok_or_else(|| SimError::Map("pixmap allocation failed".into()))?;
    pm.fill(Color::from_rgba8(196, 206, 186, 255));
    let span = (hi - lo).max_element().max(1.0) * 1.02;
    let scale = size as f64 / span;
    let origin = (lo + hi) * 0.5;
    let tf = |p: DVec2| -> (f32, f32) {
        let q = (p - origin) * scale;
        ((size as f64 * 0.5 + q.x) as f32, (size as f64 * 0.5 - q.y) as f32)
    };
    let poly = |pts: &[DVec2], close: bool| {
        let mut pb = PathBuilder::new();
        for (i, p) in pts.iter().enumerate() {
            let (x, y) = tf(*p);
            if i == 0 { pb.move_to(x, y) } else { pb.line_to(x, y) }
        }
        if close {
            pb.close();
        }
        pb.finish()
    };
    let id = Transform::identity();
    let stroke = |w: f64| Stroke { width: (w * scale).max(0.6) as f32, ..Stroke::default() };
    // Roads.
    let road = color(70, 72, 76, 255);
    for r in map.roads() {
        if let Some(p) = poly(&r.points, true) {
            pm.fill_path(&p, &road, FillRule::Winding, id, None);
        }
    }
    // Crosswalks: white stripes (drawn as a light fill with dark gaps).
    let cw = color(235, 235, 235, 230);
    for c in map.crosswalks() {
        if let Some(p) = poly(&c.points, true) {
            pm.fill_path(&p, &cw, FillRule::Winding, id, None);
        }
    }
    // Lane boundaries, then centerlines.
    let bnd = color(230, 230, 230, 150);
    let ctr = color(120, 170, 230, 120);
    for l in map.lanes() {
        if !l.is_intersection {
            for b in [&l.left_boundary, &l.right_boundary] {
                if let Some(p) = poly(b, false) {
                    pm.stroke_path(&p, &bnd, &stroke(0.12), id, None);
                }
            }
        }
        if let Some(p) = poly(&l.centerline, false) {
            pm.stroke_path(&p, &ctr, &stroke(0.1), id, None);
        }
    }
    let stop = color(250, 250, 250, 255);
    let edge = color(40, 40, 40, 255);
    for line in map.lines() {
        let (paint, w) = match line.kind {
            LineKind::StopLine => (&stop, 0.4),
            LineKind::RoadEdge => (&edge, 0.2),
            LineKind::LaneMarking => (&bnd, 0.12),
        };
        if let Some(p) = poly(&line.points, false) {
            pm.stroke_path(&p, paint, &stroke(w), id, None);
        }
    }
    // Trajectories and boxes.
    let k = opts.step.min(scene.scene.grid.len.saturating_sub(1));
    let trail = (opts.trail_seconds * 10.0).round() as usize;
    let past = color(255, 140, 0, 220);
    let fut = color(40, 200, 90, 220);
    for t in &scene.truth {
        let pts: Vec<DVec2> = (k.saturating_sub(trail)..=k).filter_map(|j| t.state_at(j).map(|s| s.position)).collect();
        if pts.len() >= 2
            && let Some(p) = poly(&pts, false)
        {
            pm.stroke_path(&p, &past, &stroke(0.35), id, None);
        }
        let pts: Vec<DVec2> = (k..=k + trail).filter_map(|j| t.state_at(j).map(|s| s.position)).collect();
        if pts.len() >= 2
            && let Some(p) = poly(&pts, false)
        {
            pm.stroke_path(&p, &fut, &stroke(0.35), id, None);
        }
    }
    let sdc = scene.scene.meta.sdc_track;
    for t in &scene.truth {
        let Some(s) = t.state_at(k) else { continue };
        let paint = if Some(t.id) == sdc {
            color(220, 30, 30, 255)
        } else if s.speed().abs() < 0.3 {
            color(150, 150, 160, 255)
        } else {
            color(250, 215, 40, 255)
        };
        let r = OrientedRect { center: s.position, heading: s.heading, half_length: 0.5 * s.length, half_width: 0.5 * s.width };
        if let Some(p) = poly(&r.corners(), true) {
            pm.fill_path(&p, &paint, FillRule::Winding, id, None);
            pm.stroke_path(&p, &color(20, 20, 20, 255), &stroke(0.1), id, None);
        }
    }
    if opts.tracked {
        let outline = color(0, 220, 255, 255);
        for t in &scene.scene.tracks {
            let Some(s) = t.state_at(k) else { continue };
            if let Some(p) = poly(&s.rect().corners(), true) {
                pm.stroke_path(&p, &outline, &stroke(0.15), id, None);
            }
        }
    }
    pm.encode_png().map_err(|e| SimError::Map(format!("png encoding: {e}")))
}

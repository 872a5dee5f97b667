//! Renders a top view of an imported WOMD scenario (road corridors, crosswalks, lane centerlines, road
//! lines and edges, boxes at the current step) with tiny-skia.
//!
//! `cargo run --release -p actorcast-logs --example womd_picture -- IN.tfrecord OUT.png`

use std::path::PathBuf;

use actorcast_logs::womd;
use actorcast_scene::{ActorClass, DVec2, LineKind, OrientedRect};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let input = PathBuf::from(args.next().ok_or("usage: womd_picture IN.tfrecord OUT.png")?);
    let output = PathBuf::from(args.next().ok_or("usage: womd_picture IN.tfrecord OUT.png")?);
    let scene = womd::read_tfrecord(&input)?.into_iter().next().ok_or("no scenario")?;
    let step = scene.meta.current_step.unwrap_or(0);
    let (lo, hi) = scene.map.bounds().ok_or("empty map")?;
    let (w_m, h_m) = (hi.x - lo.x, hi.y - lo.y);
    let scale = (1000.0 / w_m.max(h_m)).min(8.0);
    let (w, h) = ((w_m * scale).ceil() as u32 + 1, (h_m * scale).ceil() as u32 + 1);
    let mut pm = Pixmap::new(w, h).ok_or("pixmap")?;
    pm.fill(Color::from_rgba8(18, 18, 22, 255));
    // World → pixel: x right, y up (row 0 at the top).
    let px = |p: DVec2| ((p.x - lo.x) * scale) as f32;
    let py = |p: DVec2| ((hi.y - p.y) * scale) as f32;
    let path_of = |pts: &[DVec2], close: bool| {
        let mut pb = PathBuilder::new();
        for (i, &p) in pts.iter().enumerate() {
            if i == 0 {
                pb.move_to(px(p), py(p));
            } else {
                pb.line_to(px(p), py(p));
            }
        }
        if close {
            pb.close();
        }
        pb.finish()
    };
    let paint = |r, g, b, a| {
        let mut p = Paint::default();
        p.set_color_rgba8(r, g, b, a);
        p.anti_alias = true;
        p
    };
    for road in scene.map.roads() {
        if let Some(p) = path_of(&road.points, true) {
            pm.fill_path(&p, &paint(70, 70, 78, 255), FillRule::Winding, Transform::identity(), None);
        }
    }
    for c in scene.map.crosswalks() {
        if let Some(p) = path_of(&c.points, true) {
            pm.fill_path(&p, &paint(230, 230, 230, 170), FillRule::Winding, Transform::identity(), None);
        }
    }
    let stroke = |width: f32| Stroke { width, ..Stroke::default() };
    for l in scene.map.lines() {
        let (col, wd) = match l.kind {
            LineKind::RoadEdge => (paint(220, 70, 60, 255), 2.0),
            _ => (paint(240, 240, 200, 200), 1.2),
        };
        if let Some(p) = path_of(&l.points, false) {
            pm.stroke_path(&p, &col, &stroke(wd), Transform::identity(), None);
        }
    }
    for lane in scene.map.lanes() {
        if let Some(p) = path_of(&lane.centerline, false) {
            pm.stroke_path(&p, &paint(80, 190, 255, 200), &stroke(1.0), Transform::identity(), None);
        }
    }
    for t in &scene.tracks {
        let Some(s) = t.state_at(step) else { continue };
        let rect = OrientedRect { center: s.position, heading: s.heading, half_length: s.length / 2.0, half_width: s.width / 2.0 };
        let (r, g, b) = if Some(t.id) == scene.meta.sdc_track {
            (255, 40, 40)
        } else {
            match t.class {
                ActorClass::Vehicle => (60, 130, 255),
                ActorClass::Pedestrian => (255, 160, 30),
                ActorClass::Cyclist => (60, 220, 80),
                ActorClass::Other => (160, 160, 160),
            }
        };
        if let Some(p) = path_of(&rect.corners(), true) {
            pm.fill_path(&p, &paint(r, g, b, 235), FillRule::Winding, Transform::identity(), None);
            if scene.meta.tracks_to_predict.contains(&t.id) {
                pm.stroke_path(&p, &paint(255, 0, 255, 255), &stroke(2.5), Transform::identity(), None);
            }
        }
    }
    pm.save_png(&output)?;
    println!("{}: {} × {} px, {:.2} px/m, scene {} step {step}", output.display(), w, h, scale, scene.id);
    Ok(())
}

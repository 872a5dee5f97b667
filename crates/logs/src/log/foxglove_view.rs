//! Foxglove views of a scene: `foxglove.SceneUpdate` for the map (roads and crosswalks as triangle
//! lists, lanes and map lines as line strips) and per frame (boxes as cubes coloured by class, predicted
//! trajectories as line strips with 1-σ bands as triangle lists), `foxglove.FrameTransform`s.
//!
//! Geometry is expressed relative to a local origin carried in each primitive's pose so that f32
//! tessellation keeps centimetre precision far from the world origin.

use actorcast_scene::{ActorClass, DVec2, Map};
use foxglove::messages::{
    Color, CubePrimitive, FrameTransform, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate, Timestamp,
    TriangleListPrimitive, Vector3, line_primitive,
};
use lyon_tessellation::math::point;
use lyon_tessellation::path::Path as LyonPath;
use lyon_tessellation::{BuffersBuilder, FillOptions, FillTessellator, FillVertex, VertexBuffers};

use super::{FRAME_WORLD, PredictionSet, pb};

/// Foxglove timestamp of a time in seconds (saturating at the representable range).
pub(crate) fn timestamp(t: f64) -> Timestamp {
    let t = t.max(0.0);
    let sec = t.floor().min(u32::MAX as f64) as u32;
    let nsec = (((t - t.floor()) * 1e9).round() as u32).min(999_999_999);
    Timestamp::new(sec, nsec)
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

/// Display colour of a class (boxes): vehicles blue, pedestrians orange, cyclists green, other grey.
pub fn class_color(c: ActorClass) -> (f64, f64, f64) {
    match c {
        ActorClass::Vehicle => (0.2, 0.5, 1.0),
        ActorClass::Pedestrian => (1.0, 0.6, 0.1),
        ActorClass::Cyclist => (0.2, 0.85, 0.3),
        ActorClass::Other => (0.6, 0.6, 0.6),
    }
}

fn class_height(c: ActorClass) -> f64 {
    match c {
        ActorClass::Vehicle => 1.6,
        ActorClass::Pedestrian => 1.8,
        ActorClass::Cyclist => 1.7,
        ActorClass::Other => 1.0,
    }
}

fn pose(origin: DVec2, z: f64, heading: f64) -> Pose {
    let (s, c) = (heading / 2.0).sin_cos();
    Pose { position: Some(Vector3 { x: origin.x, y: origin.y, z }), orientation: Some(Quaternion { x: 0.0, y: 0.0, z: s, w: c }) }
}

fn p3(p: DVec2, origin: DVec2, z: f64) -> Point3 {
    let d = p - origin;
    Point3 { x: d.x, y: d.y, z }
}

fn strip(points: &[DVec2], origin: DVec2, z: f64, thickness: f64, c: Color) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(pose(origin, 0.0, 0.0)),
        thickness,
        scale_invariant: false,
        points: points.iter().map(|&p| p3(p, origin, z)).collect(),
        color: Some(c),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

/// Triangulates a simple polygon (non-zero fill; self-intersections tolerated) into a triangle list.
pub(crate) fn triangulate(points: &[DVec2], origin: DVec2) -> Option<(Vec<DVec2>, Vec<u32>)> {
    let (first, rest) = points.split_first()?;
    let mut b = LyonPath::builder();
    let f = |p: DVec2| point((p.x - origin.x) as f32, (p.y - origin.y) as f32);
    b.begin(f(*first));
    for &p in rest {
        b.line_to(f(p));
    }
    b.end(true);
    let path = b.build();
    let mut geom: VertexBuffers<DVec2, u32> = VertexBuffers::new();
    let opts = FillOptions::default().with_fill_rule(lyon_tessellation::FillRule::NonZero);
    FillTessellator::new()
        .tessellate_path(
            &path,
            &opts,
            &mut BuffersBuilder::new(&mut geom, |v: FillVertex| DVec2::new(v.position().x as f64, v.position().y as f64) + origin),
        )
        .ok()?;
    (!geom.indices.is_empty()).then_some((geom.vertices, geom.indices))
}

fn triangles(points: &[DVec2], origin: DVec2, z: f64, c: Color) -> Option<TriangleListPrimitive> {
    let (v, i) = triangulate(points, origin)?;
    Some(TriangleListPrimitive {
        pose: Some(pose(origin, 0.0, 0.0)),
        points: v.iter().map(|&p| p3(p, origin, z)).collect(),
        color: Some(c),
        colors: Vec::new(),
        indices: i,
    })
}

fn entity(id: &str, t: f64) -> SceneEntity {
    SceneEntity { timestamp: Some(timestamp(t)), frame_id: FRAME_WORLD.into(), id: id.into(), ..Default::default() }
}

/// The map as one `SceneUpdate` (entities `roads`, `crosswalks`, `lanes`, `lines`).
pub fn map_view(map: &Map, t: f64) -> SceneUpdate {
    let origin = map.bounds().map_or(DVec2::ZERO, |(lo, hi)| ((lo + hi) * 0.5).round());
    let mut roads = entity("roads", t);
    roads.triangles = map.roads().iter().filter_map(|p| triangles(&p.points, origin, 0.0, color(0.25, 0.25, 0.28, 1.0))).collect();
    let mut cross = entity("crosswalks", t);
    cross.triangles = map.crosswalks().iter().filter_map(|p| triangles(&p.points, origin, 0.02, color(0.9, 0.9, 0.9, 0.6))).collect();
    let mut lanes = entity("lanes", t);
    for l in map.lanes() {
        lanes.lines.push(strip(&l.centerline, origin, 0.04, 0.15, color(0.3, 0.8, 1.0, 0.8)));
        for b in [&l.left_boundary, &l.right_boundary] {
            if b.len() >= 2 {
                lanes.lines.push(strip(b, origin, 0.03, 0.1, color(0.8, 0.8, 0.8, 0.6)));
            }
        }
    }
    let mut lines = entity("lines", t);
    for l in map.lines().iter().filter(|l| l.points.len() >= 2) {
        let c = match l.kind {
            actorcast_scene::LineKind::LaneMarking => color(1.0, 1.0, 0.9, 0.9),
            actorcast_scene::LineKind::RoadEdge => color(0.9, 0.3, 0.3, 1.0),
            actorcast_scene::LineKind::StopLine => color(1.0, 0.1, 0.1, 1.0),
        };
        lines.lines.push(strip(&l.points, origin, 0.05, 0.15, c));
    }
    SceneUpdate { deletions: Vec::new(), entities: vec![roads, cross, lanes, lines] }
}

/// One frame as a `SceneUpdate`: entity `objects` (one cube per object) and entity `predictions`
/// (a line strip per trajectory and, with σ, a translucent 1-σ band either side).
pub fn frame_view(frame: &pb::TrackedObjects, preds: &[PredictionSet]) -> SceneUpdate {
    let t = frame.t;
    let mut objects = entity("objects", t);
    for o in &frame.objects {
        let class = super::class_from(o.class);
        let (r, g, b) = class_color(class);
        let h = class_height(class);
        let p = o.position.as_ref().map_or(DVec2::ZERO, |p| DVec2::new(p.x, p.y));
        objects.cubes.push(CubePrimitive {
            pose: Some(pose(p, h / 2.0, o.heading)),
            size: Some(Vector3 { x: o.length, y: o.width, z: h }),
            color: Some(color(r, g, b, 0.85)),
        });
    }
    let mut pe = entity("predictions", t);
    for p in preds {
        let Some(&origin) = p.points_world.first() else { continue };
        let origin = origin.round();
        pe.lines.push(strip(&p.points_world, origin, 0.3, 0.2, color(1.0, 0.2, 0.8, 1.0)));
        if let Some(band) = p.sigma.as_ref().and_then(|sig| sigma_band(&p.points_world, sig, origin)) {
            pe.triangles.push(band);
        }
    }
    SceneUpdate { deletions: Vec::new(), entities: vec![objects, pe] }
}

/// The 1-σ band of a trajectory: points offset by ±σ along the local normal, two triangles per segment.
fn sigma_band(pts: &[DVec2], sigma: &[f64], origin: DVec2) -> Option<TriangleListPrimitive> {
    let n = pts.len().min(sigma.len());
    if n < 2 {
        return None;
    }
    let mut v = Vec::with_capacity(2 * n);
    for i in 0..n {
        let d = if i + 1 < n { pts[i + 1] - pts[i] } else { pts[i] - pts[i - 1] };
        let nrm = d.try_normalize().unwrap_or(DVec2::X).perp();
        v.push(p3(pts[i] + nrm * sigma[i], origin, 0.25));
        v.push(p3(pts[i] - nrm * sigma[i], origin, 0.25));
    }
    let mut idx = Vec::with_capacity(6 * (n - 1));
    for i in 0..(n - 1) as u32 {
        let (a, b, c, d) = (2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3);
        idx.extend_from_slice(&[a, b, c, b, d, c]);
    }
    Some(TriangleListPrimitive {
        pose: Some(pose(origin, 0.0, 0.0)),
        points: v,
        color: Some(color(1.0, 0.2, 0.8, 0.25)),
        colors: Vec::new(),
        indices: idx,
    })
}

/// A planar transform `parent → child`: translation `p`, rotation `heading` about z.
pub fn transform(parent: &str, child: &str, t: f64, p: DVec2, heading: f64) -> FrameTransform {
    let pose = pose(p, 0.0, heading);
    FrameTransform {
        timestamp: Some(timestamp(t)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: pose.position,
        rotation: pose.orientation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangulates_a_square_into_two_triangles() {
        let sq = [DVec2::new(100.0, 100.0), DVec2::new(102.0, 100.0), DVec2::new(102.0, 102.0), DVec2::new(100.0, 102.0)];
        let (v, i) = triangulate(&sq, DVec2::new(100.0, 100.0)).expect("triangles");
        assert_eq!(i.len(), 6);
        let area: f64 = i
            .chunks(3)
            .map(|t| {
                let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
                0.5 * ((b - a).perp_dot(c - a)).abs()
            })
            .sum();
        assert!((area - 4.0).abs() < 1e-4, "{area}");
    }

    #[test]
    fn timestamp_split() {
        assert_eq!(timestamp(1.25), Timestamp::new(1, 250_000_000));
    }
}

use std::cell::RefCell;

use actorcast_scene::{ActorClass, ActorFrame, DVec2, PredictorInput, Sample, Scene, TrackedState};
use rayon::prelude::*;

use crate::batch::RasterBatch;
use crate::color::{hue_to_rgb, relative_hue};
use crate::config::{RasterConfig, Rgb};
use crate::error::RasterError;
use crate::fill::{Canvas, FillScratch};
use crate::prepared::{Item, MapLayer, PreparedMap};

/// One raster to draw: the actor of interest (by index into [`Scene::tracks`]) at grid step t_j.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RasterTarget {
    /// Index of the actor of interest's track in [`Scene::tracks`].
    pub track_index: usize,
    /// Grid step j.
    pub step: usize,
}

impl RasterTarget {
    /// One target for every actor of `classes` that `scene` tracks at grid step `step`, in track
    /// order (the actors a frame at `step` rasterizes).
    pub fn tracked_at(scene: &Scene, step: usize, classes: &[ActorClass]) -> Vec<Self> {
        scene
            .tracks
            .iter()
            .enumerate()
            .filter(|(_, t)| classes.contains(&t.class) && t.state_at(step).is_some())
            .map(|(track_index, _)| Self { track_index, step })
            .collect()
    }
}

impl From<&PredictorInput> for RasterTarget {
    fn from(s: &PredictorInput) -> Self {
        Self { track_index: s.track_index, step: s.step }
    }
}

impl From<&Sample> for RasterTarget {
    fn from(s: &Sample) -> Self {
        Self::from(&s.input)
    }
}

/// What a render call drew and skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RasterStats {
    /// Geometry skipped as degenerate or non-finite: the map's [`PreparedMap::skipped`] (counted once per
    /// call) plus the actor boxes skipped in this call.
    pub skipped_geometry: usize,
    /// Actor boxes skipped (non-finite state, non-positive length or width).
    pub skipped_boxes: usize,
    /// Rasters drawn.
    pub rasters: usize,
    /// Map items (polygons, runs of up to 16 segments) inside the raster windows, summed over rasters.
    pub map_items: usize,
    /// Actor boxes that touched a raster, summed over rasters (history steps included).
    pub boxes_drawn: usize,
}

impl std::ops::Add for RasterStats {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            skipped_geometry: self.skipped_geometry + o.skipped_geometry,
            skipped_boxes: self.skipped_boxes + o.skipped_boxes,
            rasters: self.rasters + o.rasters,
            map_items: self.map_items + o.map_items,
            boxes_drawn: self.boxes_drawn + o.boxes_drawn,
        }
    }
}

/// Per-thread reusable buffers: no heap allocation per raster once warm.
#[derive(Default)]
struct Scratch {
    items: Vec<u32>,
    pts: Vec<DVec2>,
    /// `pts` ranges of the polygons of the current layer.
    rings: Vec<(usize, usize)>,
    fill: FillScratch,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The CPU rasterizer (§3.1.1): purpose-built scanline span fills into planar u8 rasters, one raster per
/// rayon task.
#[derive(Debug, Clone)]
pub struct CpuRasterizer {
    cfg: RasterConfig,
}

impl CpuRasterizer {
    /// Validates the config.
    pub fn new(cfg: RasterConfig) -> Result<Self, RasterError> {
        cfg.validate()?;
        Ok(Self { cfg })
    }

    /// The config.
    pub fn config(&self) -> &RasterConfig {
        &self.cfg
    }

    /// Renders one raster per target (all of `scene`) into `out` (resized to `targets.len()`, reusing its
    /// allocation), in parallel with rayon. Fails on the first bad target (see [`RasterError::Target`]).
    pub fn render(
        &self,
        scene: &Scene,
        map: &PreparedMap,
        targets: &[RasterTarget],
        out: &mut RasterBatch,
    ) -> Result<RasterStats, RasterError> {
        self.check_map(map)?;
        let n = self.cfg.size;
        out.resize(n, targets.len());
        let stats = out
            .as_mut_slice()
            .par_chunks_mut(3 * n * n)
            .zip(targets.par_iter())
            .enumerate()
            .map(|(i, (buf, t))| SCRATCH.with(|s| self.draw(scene, map, i, *t, 0.0, buf, &mut s.borrow_mut())))
            .try_reduce(RasterStats::default, |a, b| Ok(a + b))?;
        Ok(RasterStats { skipped_geometry: stats.skipped_geometry + map.skipped(), ..stats })
    }

    /// Single-threaded variant into a caller slice of 3·n·n bytes.
    pub fn render_one(&self, scene: &Scene, map: &PreparedMap, target: RasterTarget, out: &mut [u8]) -> Result<RasterStats, RasterError> {
        self.render_one_turned(scene, map, target, 0.0, out)
    }

    /// [`render_one`](Self::render_one) in the actor frame turned by `rotation` radians
    /// (counter-clockwise): the frame's x axis along the actor's heading + `rotation`, so the scene
    /// appears turned by −`rotation` and the lane hues are taken against the turned axis. Training
    /// augmentation draws small rotations ([`RasterTarget`]s stay the same); 0 is `render_one`.
    pub fn render_one_turned(
        &self,
        scene: &Scene,
        map: &PreparedMap,
        target: RasterTarget,
        rotation: f64,
        out: &mut [u8],
    ) -> Result<RasterStats, RasterError> {
        self.check_map(map)?;
        if !rotation.is_finite() {
            return Err(RasterError::Target {
                index: 0,
                track_index: target.track_index,
                step: target.step,
                scene: scene.id.clone(),
                reason: format!("the frame rotation {rotation} is not finite"),
            });
        }
        let stats = SCRATCH.with(|s| self.draw(scene, map, 0, target, rotation, out, &mut s.borrow_mut()))?;
        Ok(RasterStats { skipped_geometry: stats.skipped_geometry + map.skipped(), ..stats })
    }

    fn check_map(&self, map: &PreparedMap) -> Result<(), RasterError> {
        let cfg_px = (self.cfg.line_px(self.cfg.lane_boundary_width), self.cfg.line_px(self.cfg.centerline_width));
        if (map.widths_px.0 - cfg_px.0).abs() > 1e-9 || (map.widths_px.1 - cfg_px.1).abs() > 1e-9 {
            return Err(RasterError::MapConfig { map_px: map.widths_px, cfg_px });
        }
        Ok(())
    }

    fn draw(
        &self,
        scene: &Scene,
        map: &PreparedMap,
        index: usize,
        target: RasterTarget,
        rotation: f64,
        out: &mut [u8],
        s: &mut Scratch,
    ) -> Result<RasterStats, RasterError> {
        let cfg = &self.cfg;
        let n = cfg.size;
        let got = out.len();
        let mut canvas = Canvas::new(out, n).ok_or(RasterError::Buffer { what: "raster slice", expected: 3 * n * n, got })?;
        let actor = target_state(scene, index, target)?;
        let frame = ActorFrame::new(actor.position, actor.heading + rotation);
        let tf = cfg.transform(&frame);
        let colors = &cfg.colors;
        let mut stats = RasterStats { rasters: 1, ..Default::default() };
        canvas.clear(colors.background);

        // Cull the map to the raster window's world bounds.
        let (lo, hi) = window_bounds(cfg, &frame);
        map.query(lo, hi, &mut s.items);
        stats.map_items = s.items.len();
        // Consecutive polygons of one layer (items come in drawing order) are filled as one union.
        let flush = |canvas: &mut Canvas<'_>, s: &mut Scratch, layer: Option<MapLayer>| {
            if let Some(layer) = layer {
                let c = if layer == MapLayer::Road { colors.road } else { colors.crosswalk };
                canvas.fill_polygons(&s.pts, &s.rings, c, &mut s.fill);
            }
            s.pts.clear();
            s.rings.clear();
        };
        let mut open: Option<MapLayer> = None;
        for i in 0..s.items.len() {
            let id = s.items[i];
            match map.items[id as usize] {
                Item::Polygon { layer, start, end } => {
                    if open != Some(layer) {
                        flush(&mut canvas, s, open);
                        open = Some(layer);
                    }
                    let a = s.pts.len();
                    s.pts.extend(map.poly_points[start as usize..end as usize].iter().map(|p| tf.apply(*p)));
                    s.rings.push((a, s.pts.len()));
                }
                Item::Quads { layer, start, end } => {
                    flush(&mut canvas, s, open.take());
                    for q in &map.quads[start as usize..end as usize] {
                        let v = q.corners.map(|p| tf.apply(p));
                        let c = if layer == MapLayer::Centerline {
                            hue_to_rgb(relative_hue(q.angle, frame.heading))
                        } else {
                            colors.lane_boundary
                        };
                        canvas.fill_parallelogram(&v, c);
                    }
                }
            }
        }

        flush(&mut canvas, s, open);

        // Actor boxes with fading history (§3.1.1): oldest first, other actors below the actor of interest.
        let k_max = cfg.history.min(target.step + 1);
        for k in (0..k_max).rev() {
            let step = target.step - k;
            let c = cfg.faded(colors.other_actor, k);
            for (ti, tr) in scene.tracks.iter().enumerate() {
                if ti == target.track_index {
                    continue;
                }
                if let Some(st) = tr.state_at(step) {
                    draw_box(&mut canvas, &tf, st, c, &mut stats);
                }
            }
        }
        let own = &scene.tracks[target.track_index];
        for k in (0..k_max).rev() {
            if let Some(st) = own.state_at(target.step - k) {
                draw_box(&mut canvas, &tf, st, cfg.faded(colors.actor_of_interest, k), &mut stats);
            }
        }
        stats.skipped_geometry = stats.skipped_boxes;
        Ok(stats)
    }
}

/// The actor of interest's state, or an error naming what is wrong with the target.
pub(crate) fn target_state(scene: &Scene, index: usize, t: RasterTarget) -> Result<&TrackedState, RasterError> {
    let err = |reason: String| RasterError::Target { index, track_index: t.track_index, step: t.step, scene: scene.id.clone(), reason };
    let track = scene.tracks.get(t.track_index).ok_or_else(|| err(format!("no such track: the scene has {}", scene.tracks.len())))?;
    let st = track.state_at(t.step).ok_or_else(|| err(format!("actor {} is not tracked at this step", track.id)))?;
    if !(st.position.is_finite() && st.heading.is_finite()) {
        return Err(err(format!("actor {} has a non-finite position or heading", track.id)));
    }
    Ok(st)
}

/// World-space axis-aligned bounds of the (rotated) raster window, padded by one pixel.
pub(crate) fn window_bounds(cfg: &RasterConfig, frame: &ActorFrame) -> (DVec2, DVec2) {
    let n = cfg.size as f64;
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    for (c, r) in [(-1.0, -1.0), (n + 1.0, -1.0), (-1.0, n + 1.0), (n + 1.0, n + 1.0)] {
        let w = frame.to_world(cfg.pixel_to_actor(c, r));
        lo = lo.min(w);
        hi = hi.max(w);
    }
    (lo, hi)
}

/// Whether a state's box can be drawn (finite, positive size).
pub(crate) fn box_ok(st: &TrackedState) -> bool {
    st.position.is_finite() && st.heading.is_finite() && st.length.is_finite() && st.width.is_finite() && st.length > 0.0 && st.width > 0.0
}

fn draw_box(canvas: &mut Canvas<'_>, tf: &crate::config::PixelTransform, st: &TrackedState, c: Rgb, stats: &mut RasterStats) {
    if !box_ok(st) {
        stats.skipped_boxes += 1;
        return;
    }
    let v = st.rect().corners().map(|p| tf.apply(p));
    if canvas.fill_parallelogram(&v, c) {
        stats.boxes_drawn += 1;
    }
}

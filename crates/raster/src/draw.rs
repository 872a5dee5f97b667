use actorcast_scene::DVec2;

use crate::config::{RasterConfig, Rgb};
use crate::error::RasterError;
use crate::fill::Canvas;

/// Radius of a trajectory dot, pixels.
pub const DOT_RADIUS_PX: f64 = 1.5;
/// Width of a solid trajectory line, pixels.
pub const TRAJECTORY_WIDTH_PX: f64 = 2.0;

/// Overlays a trajectory given in actor-frame metres (x forward, y left; e.g. a [`Sample`]'s `future`
/// or a model's prediction) on one planar raster of `cfg.size`, in `color`: with `dotted`, one dot
/// (an octagon of radius [`DOT_RADIUS_PX`]) per point, as in the paper's Fig. 1c (ground truth dotted
/// green, prediction dotted blue); otherwise a solid polyline [`TRAJECTORY_WIDTH_PX`] wide. Points
/// outside the raster are clipped; non-finite points are skipped.
///
/// [`Sample`]: actorcast_scene::Sample
pub fn draw_trajectory(
    raster: &mut [u8],
    cfg: &RasterConfig,
    points_actor_frame: &[DVec2],
    color: Rgb,
    dotted: bool,
) -> Result<(), RasterError> {
    let n = cfg.size;
    let got = raster.len();
    let mut canvas = Canvas::new(raster, n).ok_or(RasterError::Buffer { what: "raster slice", expected: 3 * n * n, got })?;
    let px: Vec<DVec2> = points_actor_frame
        .iter()
        .filter(|p| p.is_finite())
        .map(|p| {
            let (c, r) = cfg.actor_to_pixel(*p);
            DVec2::new(c, r)
        })
        .collect();
    if dotted || px.len() == 1 {
        for p in &px {
            let oct: [DVec2; 8] = std::array::from_fn(|i| {
                let a = (i as f64 + 0.5) * std::f64::consts::TAU / 8.0;
                *p + DVec2::from_angle(a) * DOT_RADIUS_PX
            });
            canvas.fill_convex(&oct, color);
        }
        return Ok(());
    }
    let hw = 0.5 * TRAJECTORY_WIDTH_PX;
    for w in px.windows(2) {
        let d = w[1] - w[0];
        let len = d.length();
        if len <= 1e-12 {
            continue;
        }
        let f = d / len;
        let nrm = f.perp() * hw;
        let (a, b) = (w[0] - f * hw, w[1] + f * hw);
        canvas.fill_parallelogram(&[a + nrm, a - nrm, b - nrm, b + nrm], color);
    }
    Ok(())
}

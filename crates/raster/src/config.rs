use actorcast_scene::{ActorFrame, DVec2};
use serde::{Deserialize, Serialize};

use crate::error::RasterError;

/// An 8-bit RGB colour.
pub type Rgb = [u8; 3];

/// The colour of every fixed-colour vector layer (§3.1.1: "each vector layer is manually assigned a
/// color from a set of distinct RGB colors"). Lane centerlines have no fixed colour: their hue encodes
/// direction (see [`hue_to_rgb`](crate::hue_to_rgb)).
///
/// Defaults: the fixed map layers are greys (so they cannot be mistaken for a lane hue or an actor
/// colour), actors are saturated: other actors yellow and the actor of interest red, as in the paper's
/// Fig. 1b. Red also is the hue of a lane parallel to the actor of interest (hue 0°); the paper accepts
/// this (boxes and lanes differ in shape and width), and the colour is a config field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct RasterColors {
    /// Everything off the map: black.
    pub background: Rgb,
    /// Road polygons (drivable surface): dark grey.
    pub road: Rgb,
    /// Crosswalk polygons: light grey.
    pub crosswalk: Rgb,
    /// Lane boundaries and free-standing map lines (markings, road edges, stop lines): white.
    pub lane_boundary: Rgb,
    /// Other actors' boxes (all classes), at full brightness: yellow.
    pub other_actor: Rgb,
    /// The actor of interest's box, at full brightness: red.
    pub actor_of_interest: Rgb,
}

impl Default for RasterColors {
    fn default() -> Self {
        Self {
            background: [0, 0, 0],
            road: [80, 80, 80],
            crosswalk: [160, 160, 160],
            lane_boundary: [255, 255, 255],
            other_actor: [255, 255, 0],
            actor_of_interest: [255, 0, 0],
        }
    }
}

/// Every number of the raster (§3.1.1); [`Default`] is the paper's configuration.
///
/// Pixel geometry: pixel `(col, row)` covers `[col, col + 1) × [row, row + 1)` in continuous pixel
/// coordinates, row 0 at the top. The actor of interest's box centroid sits at the *centre* of pixel
/// (`actor_col`, `actor_row_from_bottom` counted from the bottom), i.e. at continuous
/// `(actor_col + 0.5, size − actor_row_from_bottom − 0.5)`, and its heading points up. With the defaults
/// the raster covers 24.95 m ahead, 5.05 m behind, 15.05 m to the left and 14.95 m to the right of the
/// centroid (the paper's "25 m in front of the actor and 5 m from the back", to half a pixel).
/// A pixel is painted by a shape when its centre lies inside the shape (no anti-aliasing: every pixel
/// has one layer's exact colour).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RasterConfig {
    /// Image side n, pixels (paper: 300).
    pub size: usize,
    /// Metres per pixel (paper: 0.1).
    pub resolution: f64,
    /// Column of the actor of interest, from the left (paper: w = 150).
    pub actor_col: usize,
    /// Row of the actor of interest, from the bottom (paper: h = 50).
    pub actor_row_from_bottom: usize,
    /// History length K: boxes at t_{j−K+1} … t_j are drawn (paper: K = 1 or 5; default 5).
    pub history: usize,
    /// Fading step δ: the box at t_{j−k} has brightness max(0, 1 − kδ) (paper: 0.1).
    pub fade_delta: f64,
    /// Layer colours.
    pub colors: RasterColors,
    /// Width of lane boundaries and map lines, metres (default 0.1 m: 1 px at 0.1 m/px).
    pub lane_boundary_width: f64,
    /// Width of lane centerlines, metres (default 0.2 m: 2 px at 0.1 m/px, so the direction hue is
    /// legible next to the boundaries).
    pub centerline_width: f64,
    /// Lines are never drawn thinner than this many pixels (default 1.0), so coarse presets
    /// (e.g. 0.3 m/px) keep their lanes connected.
    pub min_line_px: f64,
}

impl Default for RasterConfig {
    fn default() -> Self {
        Self {
            size: 300,
            resolution: 0.1,
            actor_col: 150,
            actor_row_from_bottom: 50,
            history: 5,
            fade_delta: 0.1,
            colors: RasterColors::default(),
            lane_boundary_width: 0.1,
            centerline_width: 0.2,
            min_line_px: 1.0,
        }
    }
}

/// The largest image side accepted (a 4096² batch entry is 48 MiB).
pub const MAX_SIZE: usize = 4096;
/// The largest history accepted.
pub const MAX_HISTORY: usize = 100;

impl RasterConfig {
    /// A smaller raster with the same field of view (for CPU training presets): `size` pixels covering
    /// what the paper's 300 px cover, i.e. resolution `0.1 · 300 / size` and the actor at the same relative place.
    pub fn with_size_same_view(size: usize) -> Self {
        let d = Self::default();
        let scale = size as f64 / d.size as f64;
        Self {
            size,
            resolution: d.resolution / scale,
            actor_col: ((d.actor_col as f64) * scale).round() as usize,
            actor_row_from_bottom: ((d.actor_row_from_bottom as f64) * scale).round() as usize,
            ..d
        }
    }

    /// Checks every field; the error names the field and what is wrong with it.
    pub fn validate(&self) -> Result<(), RasterError> {
        let bad = |field: &'static str, reason: String| Err(RasterError::Config { field, reason });
        if self.size == 0 || self.size > MAX_SIZE {
            return bad("size", format!("{} px is outside 1..={MAX_SIZE}", self.size));
        }
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return bad("resolution", format!("{} m/px is not a positive finite number", self.resolution));
        }
        if self.actor_col >= self.size {
            return bad("actor_col", format!("{} is outside the {}-px image", self.actor_col, self.size));
        }
        if self.actor_row_from_bottom >= self.size {
            return bad("actor_row_from_bottom", format!("{} is outside the {}-px image", self.actor_row_from_bottom, self.size));
        }
        if self.history == 0 || self.history > MAX_HISTORY {
            return bad("history", format!("{} is outside 1..={MAX_HISTORY}", self.history));
        }
        if !(self.fade_delta.is_finite() && self.fade_delta >= 0.0) {
            return bad("fade_delta", format!("{} is not a non-negative finite number", self.fade_delta));
        }
        for (field, w) in [("lane_boundary_width", self.lane_boundary_width), ("centerline_width", self.centerline_width)] {
            if !(w.is_finite() && w > 0.0) {
                return bad(field, format!("{w} m is not a positive finite width"));
            }
        }
        if !(self.min_line_px.is_finite() && self.min_line_px >= 0.0 && self.min_line_px <= self.size as f64) {
            return bad("min_line_px", format!("{} px is not a finite width in 0..=size", self.min_line_px));
        }
        Ok(())
    }

    /// Brightness of the box at t_{j−k}: max(0, 1 − kδ) (§3.1.1).
    pub fn brightness(&self, k: usize) -> f64 {
        (1.0 - k as f64 * self.fade_delta).max(0.0)
    }

    /// `color` at the brightness of step t_{j−k}: each channel `⌊c · b + 0.5⌋` (round half up; a 1e-9
    /// guard keeps 255 · 0.7 at 179 despite 0.7 not being exact in binary). With the defaults:
    /// 255 → 255, 230, 204, 179, 153 for k = 0 … 4.
    pub fn faded(&self, color: Rgb, k: usize) -> Rgb {
        let b = self.brightness(k);
        // `as` saturates to 0..=255: floor + clamp for these non-negative values.
        color.map(|c| (c as f64 * b + 0.5 + 1e-9) as u8)
    }

    /// Continuous pixel coordinates (column from the left, row from the top) of the actor's centroid.
    pub fn actor_pixel_center(&self) -> (f64, f64) {
        (self.actor_col as f64 + 0.5, self.size as f64 - self.actor_row_from_bottom as f64 - 0.5)
    }

    /// Actor-frame metres (x forward, y left) → continuous pixel coordinates `(column, row)`, row 0 at the
    /// top; pixel `(c, r)` spans `[c, c + 1) × [r, r + 1)`. The origin maps to the centre of the actor's pixel.
    pub fn actor_to_pixel(&self, p: DVec2) -> (f64, f64) {
        let (cu, cv) = self.actor_pixel_center();
        (cu - p.y / self.resolution, cv - p.x / self.resolution)
    }

    /// Continuous pixel coordinates → actor-frame metres (the inverse of [`RasterConfig::actor_to_pixel`]).
    pub fn pixel_to_actor(&self, col: f64, row: f64) -> DVec2 {
        let (cu, cv) = self.actor_pixel_center();
        DVec2::new((cv - row) * self.resolution, (cu - col) * self.resolution)
    }

    /// Line width in pixels for a width in metres, never below [`RasterConfig::min_line_px`].
    pub fn line_px(&self, width_m: f64) -> f64 {
        (width_m / self.resolution).max(self.min_line_px)
    }

    /// The world → pixel transform of a raster centred on `frame`.
    pub fn transform(&self, frame: &ActorFrame) -> PixelTransform {
        let (s, c) = frame.heading.sin_cos();
        let inv = 1.0 / self.resolution;
        let (cu, cv) = self.actor_pixel_center();
        PixelTransform { origin: frame.origin, m: [s * inv, -c * inv, -c * inv, -s * inv], offset: [cu, cv] }
    }
}

/// An affine world → pixel map: `pixel = M · (p − origin) + offset`, with `M` row-major.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelTransform {
    /// World point mapped to `offset` (the actor's centroid).
    pub origin: DVec2,
    /// Row-major 2 × 2 matrix (rotation by the heading, flip to image axes, scale by 1/resolution).
    pub m: [f64; 4],
    /// Pixel coordinates of `origin`.
    pub offset: [f64; 2],
}

impl PixelTransform {
    /// World point → continuous pixel coordinates `(column, row)`.
    #[inline]
    pub fn apply(&self, p: DVec2) -> DVec2 {
        let d = p - self.origin;
        DVec2::new(self.m[0] * d.x + self.m[1] * d.y + self.offset[0], self.m[2] * d.x + self.m[3] * d.y + self.offset[1])
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_paper() {
        let c = RasterConfig::default();
        c.validate().unwrap();
        assert_eq!((c.size, c.actor_col, c.actor_row_from_bottom, c.history), (300, 150, 50, 5));
        assert_eq!(c.resolution, 0.1);
        assert_eq!(c.fade_delta, 0.1);
        // 25 m ahead (to half a pixel), 5 m behind, 15 m each side.
        let top = c.pixel_to_actor(150.5, 0.0);
        let bottom = c.pixel_to_actor(150.5, 300.0);
        assert!((top.x - 24.95).abs() < 1e-9 && (bottom.x + 5.05).abs() < 1e-9);
        let left = c.pixel_to_actor(0.0, 249.5);
        assert!((left.y - 15.05).abs() < 1e-9);
    }

    #[test]
    fn fade_values_exact() {
        let c = RasterConfig::default();
        let v: Vec<u8> = (0..5).map(|k| c.faded([255, 255, 0], k)[0]).collect();
        assert_eq!(v, vec![255, 230, 204, 179, 153]);
        assert_eq!(c.faded([255, 255, 0], 20), [0, 0, 0]);
    }

    #[test]
    fn validate_names_field() {
        let c = RasterConfig { resolution: -1.0, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().contains("resolution"));
        let c = RasterConfig { actor_col: 300, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().contains("actor_col"));
        let c = RasterConfig { history: 0, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().contains("history"));
    }

    #[test]
    fn transform_matches_actor_to_pixel() {
        let c = RasterConfig::default();
        let f = ActorFrame::new(DVec2::new(100.0, -40.0), 0.7);
        let t = c.transform(&f);
        for p in [DVec2::new(103.0, -38.0), DVec2::new(90.0, -50.0)] {
            let a = c.actor_to_pixel(f.to_actor(p));
            let b = t.apply(p);
            assert!((a.0 - b.x).abs() < 1e-9 && (a.1 - b.y).abs() < 1e-9);
        }
    }
}

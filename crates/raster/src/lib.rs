//! # actorcast-raster
//!
//! Vector layers → RGB rasters, exactly as Djuric et al. (WACV 2020) §3.1.1 describe them: an
//! n × n image (n = 300 at 0.1 m/px) centred on the actor of interest at pixel (w, h) = (150, 50) from
//! the bottom-left, rotated so that its heading points up. Layers are drawn one on top of the other,
//! "in the order from layers that represent larger areas such as road polygons towards layers that
//! represent finer structures such as lanes or actor bounding boxes":
//!
//! 1. road polygons, 2. crosswalk polygons, 3. lane boundaries and map lines, 4. lane centerlines —
//!    "we use a direction of each straight line segment as a hue value in HSV color space, with
//!    saturation and value set to maximum", relative to the actor's heading ([`hue_to_rgb`]),
//! 5. other actors' boxes (yellow), 6. the actor of interest (red),
//!
//! with the boxes of t_{j−k}, k = K−1 … 0, drawn oldest first at brightness max(0, 1 − kδ), δ = 0.1,
//! K ∈ {1, 5} ("fading"). Every number is a [`RasterConfig`] field.
//!
//! * [`PreparedMap`]: map geometry prepared once per map (validated polygons, segment quads with their
//!   directions, an R-tree for culling).
//! * [`CpuRasterizer`]: scanline span fills, all cores via rayon, no per-raster heap allocation.
//! * `GpuRasterizer` (feature `gpu`, on by default): wgpu, many rasters per submission, same output.
//! * [`RasterBatch`]: N × 3 × n × n `u8`, planar (CHW), row 0 at the top.
//! * [`draw_trajectory`] / [`RasterConfig::actor_to_pixel`]: overlays for people (Fig. 1c).

mod batch;
mod color;
mod config;
mod cpu;
mod draw;
mod error;
mod fill;
#[cfg(feature = "gpu")]
mod gpu;
mod prepared;

pub use batch::{RasterBatch, contact_sheet, planar_to_interleaved, planar_to_png, rgb_to_png};
pub use color::{hue_to_rgb, relative_hue, unit_to_u8};
pub use config::{MAX_HISTORY, MAX_SIZE, PixelTransform, RasterColors, RasterConfig, Rgb};
pub use cpu::{CpuRasterizer, RasterStats, RasterTarget};
pub use draw::{DOT_RADIUS_PX, TRAJECTORY_WIDTH_PX, draw_trajectory};
pub use error::RasterError;
#[cfg(feature = "gpu")]
pub use gpu::{GpuMap, GpuRasterBatch, GpuRasterizer};
pub use prepared::{MapLayer, PreparedMap};
/// Re-exported so consumers of [`GpuRasterBatch`] use the same wgpu version.
#[cfg(feature = "gpu")]
pub use wgpu;
/// wgpu's device poll mode (re-exported for waiting on [`GpuRasterizer::render_to_buffer`]).
#[cfg(feature = "gpu")]
pub use wgpu::PollType;

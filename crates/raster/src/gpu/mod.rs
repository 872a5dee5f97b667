//! The wgpu rasterizer: the same rasters as [`CpuRasterizer`](crate::CpuRasterizer), many per submission.
//!
//! * Map geometry (road and crosswalk polygons triangulated with `lyon_tessellation`, every boundary and
//!   centerline segment as two triangles) is uploaded once per [`PreparedMap`] ([`GpuRasterizer::upload_map`])
//!   as one vertex buffer in drawing order, so a single draw per raster paints the four map layers in
//!   order (GPUs write overlapping primitives in submission order). Centerline colours are computed
//!   in the vertex shader from the segment direction and the raster's heading, with the CPU's HSV formula.
//! * Actor boxes are instanced quads (one instance buffer per call, oldest first, other actors before the
//!   actor of interest).
//! * Rasters are rendered into layers of an `Rgba8Unorm` texture array (`CHUNK` layers per pass
//!   group), then a compute shader repacks them into the planar N × 3 × n × n `u8` layout of
//!   [`RasterBatch`] inside one storage buffer ([`GpuRasterBatch`]), which a consumer on the same device
//!   can bind directly; [`GpuRasterizer::render`] reads it back.
//!
//! Coordinates are `f32` relative to the map's centre (sub-millimetre over a few km), so rasters agree
//! with the CPU's `f64` path except on shape edges where a pixel centre lies within ~1e-4 px of an edge.

use std::sync::Arc;

use actorcast_scene::{DVec2, Scene};
use lyon_tessellation::{BuffersBuilder, FillOptions, FillRule, FillTessellator, FillVertex, VertexBuffers, math::point, path::Path};
use wgpu::util::DeviceExt;

use crate::batch::RasterBatch;
use crate::config::RasterConfig;
use crate::cpu::{RasterStats, RasterTarget};
use crate::error::RasterError;
use crate::prepared::{Item, MapLayer, PreparedMap};

mod ear_clip;
mod encode;
mod pipelines;
mod shaders;

use ear_clip::ear_clip;
use encode::Output;

/// Texture-array layers rendered before each repack dispatch (a multiple of 4, so every group starts
/// on a 4-byte boundary of the planar output).
const CHUNK: usize = 64;
/// Stride of the per-raster uniform blocks (the WebGPU minimum uniform offset alignment).
const PARAM_STRIDE: usize = 256;

/// Map geometry on the GPU: one vertex buffer, layers in drawing order. Made by [`GpuRasterizer::upload_map`].
#[derive(Debug)]
pub struct GpuMap {
    vertices: Option<wgpu::Buffer>,
    vertex_count: u32,
    origin: DVec2,
    widths_px: (f64, f64),
    skipped: usize,
}

impl GpuMap {
    /// Number of vertices uploaded (3 per triangle).
    pub fn vertex_count(&self) -> u32 {
        self.vertex_count
    }
}

/// A batch of rasters left in GPU memory: `buffer` holds N × 3 × size × size `u8` (planar, the
/// [`RasterBatch`] layout; its byte length is rounded up to a multiple of 4), usable as a storage or
/// copy source by anything on the same device.
#[derive(Debug)]
pub struct GpuRasterBatch {
    /// The planar bytes (`STORAGE | COPY_SRC`).
    pub buffer: wgpu::Buffer,
    /// Number of rasters.
    pub len: usize,
    /// Image side, pixels.
    pub size: usize,
    /// What was drawn.
    pub stats: RasterStats,
}

impl GpuRasterBatch {
    /// Meaningful bytes in `buffer`: len · 3 · size².
    pub fn byte_len(&self) -> usize {
        self.len * 3 * self.size * self.size
    }
}

/// The wgpu rasterizer (headless). Output equals [`CpuRasterizer`](crate::CpuRasterizer)'s except for
/// pixels on shape edges (see the module docs).
#[derive(Debug)]
pub struct GpuRasterizer {
    cfg: RasterConfig,
    device: wgpu::Device,
    queue: wgpu::Queue,
    map_pipeline: wgpu::RenderPipeline,
    box_pipeline: wgpu::RenderPipeline,
    pack_pipeline: wgpu::ComputePipeline,
    pack_f32_pipeline: wgpu::ComputePipeline,
    params_layout: wgpu::BindGroupLayout,
    pack_layout: wgpu::BindGroupLayout,
    texture: wgpu::Texture,
    layer_views: Vec<wgpu::TextureView>,
    array_view: wgpu::TextureView,
    adapter_name: String,
}

fn gpu_err(e: impl std::fmt::Display) -> RasterError {
    RasterError::Gpu(e.to_string())
}

impl GpuRasterizer {
    /// Opens the default adapter (high performance; software adapters such as lavapipe count) and its
    /// own device. Fails with [`RasterError::Gpu`] when no adapter exists.
    pub fn new(cfg: RasterConfig) -> Result<Self, RasterError> {
        cfg.validate()?;
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| RasterError::Gpu(format!("no GPU adapter: {e}")))?;
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("actorcast-raster"),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| RasterError::Gpu(format!("requesting a device from {}: {e}", adapter.get_info().name)))?;
        let name = adapter.get_info().name;
        Self::build(cfg, device, queue, name)
    }

    /// Uses an existing device (e.g. the one a model runs on), so rasters can stay in GPU memory.
    pub fn new_with_device(cfg: RasterConfig, device: wgpu::Device, queue: wgpu::Queue) -> Result<Self, RasterError> {
        cfg.validate()?;
        let name = device.adapter_info().name;
        Self::build(cfg, device, queue, name)
    }

    fn build(cfg: RasterConfig, device: wgpu::Device, queue: wgpu::Queue, adapter_name: String) -> Result<Self, RasterError> {
        let lim = device.limits();
        let n = u32::try_from(cfg.size).map_err(gpu_err)?;
        if n > lim.max_texture_dimension_2d {
            return Err(RasterError::Config {
                field: "size",
                reason: format!("{n} px exceeds the GPU's texture limit {}", lim.max_texture_dimension_2d),
            });
        }
        let layers = (CHUNK as u32).min(lim.max_texture_array_layers / 4 * 4).max(4);
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let p = pipelines::Pipelines::new(&device);
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("raster layers"),
            size: wgpu::Extent3d { width: n, height: n, depth_or_array_layers: layers },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let layer_views = (0..layers)
            .map(|l| {
                texture.create_view(&wgpu::TextureViewDescriptor {
                    dimension: Some(wgpu::TextureViewDimension::D2),
                    base_array_layer: l,
                    array_layer_count: Some(1),
                    ..Default::default()
                })
            })
            .collect();
        let array_view = texture
            .create_view(&wgpu::TextureViewDescriptor { dimension: Some(wgpu::TextureViewDimension::D2Array), ..Default::default() });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_err(format!("creating pipelines: {e}")));
        }
        Ok(Self {
            cfg,
            device,
            queue,
            map_pipeline: p.map,
            box_pipeline: p.boxes,
            pack_pipeline: p.pack,
            pack_f32_pipeline: p.pack_f32,
            params_layout: p.params_layout,
            pack_layout: p.pack_layout,
            texture,
            layer_views,
            array_view,
            adapter_name,
        })
    }

    /// The config.
    pub fn config(&self) -> &RasterConfig {
        &self.cfg
    }

    /// The device (to share with a consumer of [`GpuRasterBatch`]).
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// The adapter's name (e.g. "llvmpipe (LLVM 15.0.7, 256 bits)" for lavapipe).
    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    /// Triangulates and uploads a prepared map (once per map).
    pub fn upload_map(&self, map: &PreparedMap) -> Result<GpuMap, RasterError> {
        let origin = map.origin;
        let mut verts: Vec<[f32; 4]> = Vec::new();
        let mut skipped = map.skipped();
        let mut tess = FillTessellator::new();
        let rel = |p: DVec2| [(p.x - origin.x) as f32, (p.y - origin.y) as f32];
        for item in &map.items {
            match *item {
                Item::Polygon { layer, start, end } => {
                    let kind = if layer == MapLayer::Road { 0.0 } else { 1.0 };
                    let pts = &map.poly_points[start as usize..end as usize];
                    // Ear clipping uses only the polygon's own vertices, so the mesh has no T-junctions
                    // (a GPU then leaves no pixel cracks inside the polygon); lyon is the fallback.
                    if let Some(tris) = ear_clip(pts) {
                        for i in tris {
                            let [x, y] = rel(pts[i as usize]);
                            verts.push([x, y, kind, 0.0]);
                        }
                        continue;
                    }
                    let mut pb = Path::builder();
                    for (i, p) in pts.iter().enumerate() {
                        let [x, y] = rel(*p);
                        if i == 0 {
                            pb.begin(point(x, y));
                        } else {
                            pb.line_to(point(x, y));
                        }
                    }
                    pb.end(true);
                    let path = pb.build();
                    let mut geom: VertexBuffers<[f32; 2], u32> = VertexBuffers::new();
                    let res = tess.tessellate_path(
                        &path,
                        &FillOptions::default().with_fill_rule(FillRule::EvenOdd),
                        &mut BuffersBuilder::new(&mut geom, |v: FillVertex| v.position().to_array()),
                    );
                    if res.is_err() {
                        skipped += 1;
                        continue;
                    }
                    for &i in &geom.indices {
                        let [x, y] = geom.vertices[i as usize];
                        verts.push([x, y, kind, 0.0]);
                    }
                }
                Item::Quads { layer, start, end } => {
                    let kind = if layer == MapLayer::Centerline { 3.0 } else { 2.0 };
                    for q in &map.quads[start as usize..end as usize] {
                        let c = q.corners.map(rel);
                        let a = q.angle as f32;
                        for i in [0, 1, 2, 0, 2, 3] {
                            verts.push([c[i][0], c[i][1], kind, a]);
                        }
                    }
                }
            }
        }
        let vertex_count = u32::try_from(verts.len()).map_err(gpu_err)?;
        let vertices = (!verts.is_empty()).then(|| {
            self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("raster map"),
                contents: bytemuck::cast_slice(&verts),
                usage: wgpu::BufferUsages::VERTEX,
            })
        });
        Ok(GpuMap { vertices, vertex_count, origin, widths_px: map.widths_px, skipped })
    }

    fn check_map(&self, map: &GpuMap) -> Result<(), RasterError> {
        let cfg_px = (self.cfg.line_px(self.cfg.lane_boundary_width), self.cfg.line_px(self.cfg.centerline_width));
        if (map.widths_px.0 - cfg_px.0).abs() > 1e-9 || (map.widths_px.1 - cfg_px.1).abs() > 1e-9 {
            return Err(RasterError::MapConfig { map_px: map.widths_px, cfg_px });
        }
        Ok(())
    }

    /// Renders one raster per target into a new GPU buffer (planar N × 3 × n × n `u8`), one submission.
    pub fn render_to_buffer(&self, scene: &Scene, map: &GpuMap, targets: &[RasterTarget]) -> Result<GpuRasterBatch, RasterError> {
        self.check_map(map)?;
        let n = self.cfg.size;
        let total = targets.len() * 3 * n * n;
        let buf_len = (total.div_ceil(4) * 4).max(4) as u64;
        let lim = self.device.limits();
        if buf_len > lim.max_buffer_size || buf_len > lim.max_storage_buffer_binding_size {
            return Err(RasterError::Buffer {
                what: "GPU raster batch (use fewer targets per call)",
                expected: lim.max_storage_buffer_binding_size as usize,
                got: total,
            });
        }
        let list = self.draw_list(scene, map, targets)?;
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("raster batch"),
            size: buf_len,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        self.encode(map, &list, Output::Packed(&out));
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_err(format!("rendering: {e}")));
        }
        Ok(GpuRasterBatch { buffer: out, len: targets.len(), size: n, stats: list.stats })
    }

    /// Renders one raster per target as the network's input: N × 3 × n × n `f32` (planar, each value
    /// `byte / 255`, bit-identical to the host path's `b as f32 * (1.0 / 255.0)`), written into
    /// `buffer` from byte `offset` on, one submission on this rasterizer's queue. `buffer` is any
    /// `STORAGE` buffer on the same device, e.g. the storage of a tensor that a model on this device
    /// reads next, so rasters reach the forward pass without leaving the GPU. Work submitted to the
    /// same queue afterwards sees the values.
    ///
    /// Errors: `offset` not a multiple of 4, or the rasters not fitting in `buffer` after `offset`
    /// ([`RasterError::Buffer`]); a map prepared for another line width; GPU validation errors.
    pub fn render_to_f32(
        &self,
        scene: &Scene,
        map: &GpuMap,
        targets: &[RasterTarget],
        buffer: &wgpu::Buffer,
        offset: u64,
    ) -> Result<RasterStats, RasterError> {
        self.check_map(map)?;
        let n = self.cfg.size;
        let bytes = (targets.len() * 3 * n * n * 4) as u64;
        if !offset.is_multiple_of(4) {
            return Err(RasterError::Buffer { what: "f32 raster destination offset (a multiple of 4)", expected: 4, got: offset as usize });
        }
        if offset.checked_add(bytes).is_none_or(|end| end > buffer.size()) {
            return Err(RasterError::Buffer {
                what: "f32 raster destination (bytes after the offset)",
                expected: bytes as usize,
                got: buffer.size().saturating_sub(offset) as usize,
            });
        }
        if !buffer.usage().contains(wgpu::BufferUsages::STORAGE) {
            return Err(gpu_err("the f32 raster destination buffer has no STORAGE usage"));
        }
        let list = self.draw_list(scene, map, targets)?;
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.encode(map, &list, Output::Float { buffer, offset });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_err(format!("rendering f32 rasters: {e}")));
        }
        Ok(list.stats)
    }

    /// Renders one raster per target and reads them back into `out` (resized to `targets.len()`).
    pub fn render(&self, scene: &Scene, map: &GpuMap, targets: &[RasterTarget], out: &mut RasterBatch) -> Result<RasterStats, RasterError> {
        let n = self.cfg.size;
        let per = 3 * n * n;
        let lim = self.device.limits();
        let max_batch = (lim.max_storage_buffer_binding_size.min(lim.max_buffer_size) as usize / per / 4 * 4).max(1);
        out.resize(n, targets.len());
        let mut stats = RasterStats::default();
        for (ci, chunk) in targets.chunks(max_batch).enumerate() {
            let g = self.render_to_buffer(scene, map, chunk)?;
            self.read_back(&g, &mut out.as_mut_slice()[ci * max_batch * per..][..chunk.len() * per])?;
            stats = stats + g.stats;
            if ci > 0 {
                stats.skipped_geometry -= map.skipped;
            }
        }
        Ok(stats)
    }

    /// Copies a GPU batch into host memory (`dst` must hold exactly `g.byte_len()` bytes).
    pub fn read_back(&self, g: &GpuRasterBatch, dst: &mut [u8]) -> Result<(), RasterError> {
        let len = g.byte_len();
        if dst.len() != len {
            return Err(RasterError::Buffer { what: "read-back destination", expected: len, got: dst.len() });
        }
        self.read_buffer(&g.buffer, 0, dst)
    }

    /// Copies `dst.len()` bytes of any `COPY_SRC` buffer on this device, from byte `offset` (a multiple
    /// of 4), into host memory, waiting for the work queued before it (e.g. a [`render_to_f32`]
    /// destination).
    ///
    /// [`render_to_f32`]: GpuRasterizer::render_to_f32
    pub fn read_buffer(&self, buffer: &wgpu::Buffer, offset: u64, dst: &mut [u8]) -> Result<(), RasterError> {
        let len = dst.len();
        if len == 0 {
            return Ok(());
        }
        let size = (len as u64).div_ceil(4) * 4;
        if !offset.is_multiple_of(4) || offset.checked_add(size).is_none_or(|end| end > buffer.size()) {
            return Err(RasterError::Buffer {
                what: "read-back source (offset a multiple of 4, range inside the buffer)",
                expected: len,
                got: buffer.size().saturating_sub(offset) as usize,
            });
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("raster read-back"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("raster read-back") });
        enc.copy_buffer_to_buffer(buffer, offset, &staging, 0, size);
        self.queue.submit([enc.finish()]);
        let slice = staging.slice(..);
        let done: Arc<std::sync::Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> = Arc::default();
        let d2 = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            if let Ok(mut g) = d2.lock() {
                *g = Some(r);
            }
        });
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(gpu_err)?;
        let r = done.lock().map_err(gpu_err)?.take();
        match r {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(gpu_err(format!("mapping the read-back buffer: {e}"))),
            None => return Err(gpu_err("the read-back buffer was not mapped after waiting")),
        }
        {
            let view = slice.get_mapped_range().map_err(gpu_err)?;
            dst.copy_from_slice(&view[..len]);
        }
        staging.unmap();
        Ok(())
    }

    /// The texture array the rasters are drawn into before packing (for debugging).
    pub fn layer_texture(&self) -> &wgpu::Texture {
        &self.texture
    }
}

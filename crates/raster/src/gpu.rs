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

use actorcast_scene::{ActorFrame, DVec2, Scene};
use lyon_tessellation::{BuffersBuilder, FillOptions, FillRule, FillTessellator, FillVertex, VertexBuffers, math::point, path::Path};
use wgpu::util::DeviceExt;

use crate::batch::RasterBatch;
use crate::config::RasterConfig;
use crate::cpu::{RasterStats, RasterTarget, box_ok, target_state};
use crate::error::RasterError;
use crate::prepared::{Item, MapLayer, PreparedMap};

/// Texture-array layers rendered before each repack dispatch (a multiple of 4, so every group starts
/// on a 4-byte boundary of the planar output).
const CHUNK: usize = 64;
/// Stride of the per-raster uniform blocks (the WebGPU minimum uniform offset alignment).
const PARAM_STRIDE: usize = 256;

const SHADER: &str = r#"
struct Params {
    m: vec4<f32>,
    anchor_offset: vec4<f32>,
    misc: vec4<f32>,
    colors: array<vec4<f32>, 3>,
};
@group(0) @binding(0) var<uniform> P: Params;

struct VOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) @interpolate(flat) color: vec4<f32>,
};

fn to_clip(p: vec2<f32>) -> vec4<f32> {
    let d = p - P.anchor_offset.xy;
    let px = vec2<f32>(P.m.x * d.x + P.m.y * d.y, P.m.z * d.x + P.m.w * d.y) + P.anchor_offset.zw;
    let n = P.misc.y;
    return vec4<f32>(px.x / n * 2.0 - 1.0, 1.0 - px.y / n * 2.0, 0.0, 1.0);
}

fn unit_u8(x: f32) -> f32 {
    return floor(x * 255.0 + 0.5) / 255.0;
}

fn hue_rgb(hue: f32) -> vec3<f32> {
    var h = hue - 360.0 * floor(hue / 360.0);
    if (!(h < 360.0) || h < 0.0) { h = 0.0; }
    let h6 = h / 60.0;
    let s = floor(h6);
    let f = h6 - s;
    var c = vec3<f32>(1.0, 0.0, 1.0 - f);
    switch (i32(s)) {
        case 0: { c = vec3<f32>(1.0, f, 0.0); }
        case 1: { c = vec3<f32>(1.0 - f, 1.0, 0.0); }
        case 2: { c = vec3<f32>(0.0, 1.0, f); }
        case 3: { c = vec3<f32>(0.0, 1.0 - f, 1.0); }
        case 4: { c = vec3<f32>(f, 0.0, 1.0); }
        default: {}
    }
    return vec3<f32>(unit_u8(c.x), unit_u8(c.y), unit_u8(c.z));
}

@vertex
fn vs_map(@location(0) pos: vec2<f32>, @location(1) kind_angle: vec2<f32>) -> VOut {
    var o: VOut;
    o.pos = to_clip(pos);
    let kind = u32(kind_angle.x);
    if (kind >= 3u) {
        let deg = (kind_angle.y - P.misc.x) * 57.29577951308232;
        o.color = vec4<f32>(hue_rgb(deg), 1.0);
    } else {
        o.color = P.colors[kind];
    }
    return o;
}

@vertex
fn vs_box(@builtin(vertex_index) vi: u32, @location(0) center: vec2<f32>, @location(1) axis: vec2<f32>,
          @location(2) half: vec2<f32>, @location(3) color: vec4<f32>) -> VOut {
    var corners = array<vec2<f32>, 6>(vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0), vec2<f32>(-1.0, -1.0),
                                      vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0));
    let c = corners[vi];
    let left = vec2<f32>(-axis.y, axis.x);
    var o: VOut;
    o.pos = to_clip(center + axis * (half.x * c.x) + left * (half.y * c.y));
    o.color = color;
    return o;
}

@fragment
fn fs_main(i: VOut) -> @location(0) vec4<f32> {
    return i.color;
}

"#;

/// The repack passes, texture array → planar storage: `value(i)` is channel value `i` of the group's
/// layers (layer-major, then channel, then row-major pixel) as its byte.
const PACK_COMMON: &str = r#"
struct Info { n: u32, layers: u32, word_offset: u32, words: u32 };
@group(0) @binding(0) var tex: texture_2d_array<f32>;
@group(0) @binding(2) var<uniform> I: Info;

fn value(i: u32) -> u32 {
    let plane = I.n * I.n;
    let layer = i / (3u * plane);
    let rem = i % (3u * plane);
    let ch = rem / plane;
    let pix = rem % plane;
    let v = textureLoad(tex, vec2<i32>(i32(pix % I.n), i32(pix / I.n)), i32(layer), 0);
    var x = v.x;
    if (ch == 1u) { x = v.y; }
    if (ch == 2u) { x = v.z; }
    return u32(round(x * 255.0)) & 255u;
}
"#;

/// Four bytes per word ([`GpuRasterBatch`]).
const PACK_U8: &str = r#"
@group(0) @binding(1) var<storage, read_write> out_words: array<u32>;

@compute @workgroup_size(64)
fn cs_pack(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let w = gid.x + gid.y * nw.x * 64u;
    if (w >= I.words) { return; }
    let total = 3u * I.n * I.n * I.layers;
    var word = 0u;
    for (var b = 0u; b < 4u; b = b + 1u) {
        let i = w * 4u + b;
        if (i >= total) { break; }
        word = word | (value(i) << (8u * b));
    }
    out_words[I.word_offset + w] = word;
}
"#;

/// One `f32` per channel value, `byte · (1 / 255)` with the constant as the bits of Rust's
/// `1.0f32 / 255.0` (`0x3b808081`), so the values equal the CPU input path's `b as f32 * (1.0 / 255.0)`
/// exactly (Vulkan rounds `f32` multiplication correctly).
const PACK_F32: &str = r#"
@group(0) @binding(1) var<storage, read_write> out_f32: array<f32>;

@compute @workgroup_size(64)
fn cs_pack_f32(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * 64u;
    if (i >= I.words) { return; }
    out_f32[I.word_offset + i] = f32(value(i)) * bitcast<f32>(0x3b808081u);
}
"#;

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

/// Where [`GpuRasterizer::encode`] writes each group of rasters.
#[derive(Clone, Copy)]
enum Output<'a> {
    /// Planar `u8`, four values per word, from byte 0 ([`GpuRasterBatch`]).
    Packed(&'a wgpu::Buffer),
    /// Planar `f32` from byte `offset` ([`GpuRasterizer::render_to_f32`]).
    Float { buffer: &'a wgpu::Buffer, offset: u64 },
}

/// What one submission draws: per raster a uniform block and a range of box instances.
struct DrawList {
    params: Vec<f32>,
    boxes: Vec<[f32; 12]>,
    ranges: Vec<std::ops::Range<u32>>,
    stats: RasterStats,
}

/// An sRGB byte colour as the `[0, 1]` RGBA a colour target stores back as the same bytes.
fn unit_rgba(c: [u8; 3]) -> [f32; 4] {
    [c[0] as f32 / 255.0, c[1] as f32 / 255.0, c[2] as f32 / 255.0, 1.0]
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
        let module = device
            .create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("raster"), source: wgpu::ShaderSource::Wgsl(SHADER.into()) });
        let params_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raster params"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(96),
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("raster"),
            bind_group_layouts: &[Some(&params_layout)],
            immediate_size: 0,
        });
        let target =
            [Some(wgpu::ColorTargetState { format: wgpu::TextureFormat::Rgba8Unorm, blend: None, write_mask: wgpu::ColorWrites::ALL })];
        let primitive = wgpu::PrimitiveState { topology: wgpu::PrimitiveTopology::TriangleList, cull_mode: None, ..Default::default() };
        let map_attrs = wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x2];
        let box_attrs = wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x2, 2 => Float32x2, 3 => Float32x4];
        let mk = |entry: &str, buffers: &[Option<wgpu::VertexBufferLayout<'_>>]| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                vertex: wgpu::VertexState { module: &module, entry_point: Some(entry), compilation_options: Default::default(), buffers },
                primitive,
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &target,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let map_pipeline = mk(
            "vs_map",
            &[Some(wgpu::VertexBufferLayout { array_stride: 16, step_mode: wgpu::VertexStepMode::Vertex, attributes: &map_attrs })],
        );
        let box_pipeline = mk(
            "vs_box",
            &[Some(wgpu::VertexBufferLayout { array_stride: 48, step_mode: wgpu::VertexStepMode::Instance, attributes: &box_attrs })],
        );
        let pack_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raster pack"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: false },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(16),
                    },
                    count: None,
                },
            ],
        });
        let pack_pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("raster pack"),
            bind_group_layouts: &[Some(&pack_layout)],
            immediate_size: 0,
        });
        let module_u8 = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("raster pack"),
            source: wgpu::ShaderSource::Wgsl(format!("{PACK_COMMON}{PACK_U8}").into()),
        });
        let pack_pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("cs_pack"),
            layout: Some(&pack_pl),
            module: &module_u8,
            entry_point: Some("cs_pack"),
            compilation_options: Default::default(),
            cache: None,
        });
        let module_f32 = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("raster f32"),
            source: wgpu::ShaderSource::Wgsl(format!("{PACK_COMMON}{PACK_F32}").into()),
        });
        let pack_f32_pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("cs_pack_f32"),
            layout: Some(&pack_pl),
            module: &module_f32,
            entry_point: Some("cs_pack_f32"),
            compilation_options: Default::default(),
            cache: None,
        });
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
            map_pipeline,
            box_pipeline,
            pack_pipeline,
            pack_f32_pipeline,
            params_layout,
            pack_layout,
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

    /// The per-raster uniform blocks and box instances of `targets` (what one submission draws).
    fn draw_list(&self, scene: &Scene, map: &GpuMap, targets: &[RasterTarget]) -> Result<DrawList, RasterError> {
        let cfg = &self.cfg;
        let n = cfg.size;
        let mut params: Vec<f32> = Vec::with_capacity(targets.len() * PARAM_STRIDE / 4);
        let mut boxes: Vec<[f32; 12]> = Vec::new();
        let mut ranges = Vec::with_capacity(targets.len());
        let mut stats = RasterStats { skipped_geometry: map.skipped, ..Default::default() };
        let o = map.origin;
        for (i, t) in targets.iter().enumerate() {
            let st = target_state(scene, i, *t)?;
            let frame = ActorFrame::of(st);
            let tf = cfg.transform(&frame);
            let anchor = frame.origin - o;
            let mut block = [0f32; PARAM_STRIDE / 4];
            block[..4].copy_from_slice(&tf.m.map(|v| v as f32));
            block[4..8].copy_from_slice(&[anchor.x as f32, anchor.y as f32, tf.offset[0] as f32, tf.offset[1] as f32]);
            block[8..12].copy_from_slice(&[frame.heading as f32, n as f32, 0.0, 0.0]);
            block[12..16].copy_from_slice(&unit_rgba(cfg.colors.road));
            block[16..20].copy_from_slice(&unit_rgba(cfg.colors.crosswalk));
            block[20..24].copy_from_slice(&unit_rgba(cfg.colors.lane_boundary));
            params.extend_from_slice(&block);
            let first = boxes.len();
            let k_max = cfg.history.min(t.step + 1);
            let mut push = |s: &actorcast_scene::TrackedState, c: [u8; 3], stats: &mut RasterStats| {
                if !box_ok(s) {
                    stats.skipped_boxes += 1;
                    stats.skipped_geometry += 1;
                    return;
                }
                let p = s.position - o;
                let (sn, cs) = s.heading.sin_cos();
                let cc = unit_rgba(c);
                boxes.push([
                    p.x as f32,
                    p.y as f32,
                    cs as f32,
                    sn as f32,
                    (0.5 * s.length) as f32,
                    (0.5 * s.width) as f32,
                    cc[0],
                    cc[1],
                    cc[2],
                    1.0,
                    0.0,
                    0.0,
                ]);
            };
            for k in (0..k_max).rev() {
                let c = cfg.faded(cfg.colors.other_actor, k);
                for (ti, tr) in scene.tracks.iter().enumerate() {
                    if ti != t.track_index
                        && let Some(s) = tr.state_at(t.step - k)
                    {
                        push(s, c, &mut stats);
                    }
                }
            }
            let own = &scene.tracks[t.track_index];
            for k in (0..k_max).rev() {
                if let Some(s) = own.state_at(t.step - k) {
                    push(s, cfg.faded(cfg.colors.actor_of_interest, k), &mut stats);
                }
            }
            ranges.push(u32::try_from(first).map_err(gpu_err)?..u32::try_from(boxes.len()).map_err(gpu_err)?);
            stats.rasters += 1;
        }
        stats.boxes_drawn = boxes.len();
        Ok(DrawList { params, boxes, ranges, stats })
    }

    /// Records and submits the render passes of `list` (one texture-array layer per raster, in groups
    /// of the array's depth), each group followed by the repack into `out`.
    fn encode(&self, map: &GpuMap, list: &DrawList, out: Output<'_>) {
        let count_all = list.ranges.len();
        if count_all == 0 {
            return;
        }
        let dev = &self.device;
        let n = self.cfg.size;
        let plane = n * n;
        let lim = dev.limits();
        let mut params = list.params.clone();
        if params.is_empty() {
            params.resize(PARAM_STRIDE / 4, 0.0);
        }
        let param_buf = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("raster params"),
            contents: bytemuck::cast_slice(&params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let params_bg = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("raster params"),
            layout: &self.params_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &param_buf,
                    offset: 0,
                    size: wgpu::BufferSize::new(96),
                }),
            }],
        });
        let box_buf = (!list.boxes.is_empty()).then(|| {
            dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("raster boxes"),
                contents: bytemuck::cast_slice(&list.boxes),
                usage: wgpu::BufferUsages::VERTEX,
            })
        });
        let layers = self.layer_views.len();
        let chunks = count_all.div_ceil(layers);
        // Per group: the uniform `Info` and the binding of the destination it writes.
        let mut info: Vec<u32> = vec![0; chunks * PARAM_STRIDE / 4];
        let mut bindings = Vec::with_capacity(chunks);
        for c in 0..chunks {
            let count = (count_all - c * layers).min(layers);
            let values = count * 3 * plane;
            let base = c * PARAM_STRIDE / 4;
            info[base] = n as u32;
            info[base + 1] = count as u32;
            match out {
                Output::Packed(buffer) => {
                    info[base + 2] = ((c * layers * 3 * plane) / 4) as u32;
                    info[base + 3] = values.div_ceil(4) as u32;
                    bindings.push((buffer, 0, None));
                }
                Output::Float { buffer, offset } => {
                    // Bind only this group's values, from the nearest aligned offset below them
                    // (storage bindings must start on the device's offset alignment).
                    let start = offset + (c * layers * 3 * plane * 4) as u64;
                    let align = u64::from(lim.min_storage_buffer_offset_alignment.max(4));
                    let bound = start / align * align;
                    let size = start - bound + (values * 4) as u64;
                    info[base + 2] = ((start - bound) / 4) as u32;
                    info[base + 3] = values as u32;
                    bindings.push((buffer, bound, wgpu::BufferSize::new(size)));
                }
            }
        }
        let info_buf = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("raster pack info"),
            contents: bytemuck::cast_slice(&info),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let (pipeline, per_invocation) = match out {
            Output::Packed(_) => (&self.pack_pipeline, 4),
            Output::Float { .. } => (&self.pack_f32_pipeline, 1),
        };
        let bgc = self.cfg.colors.background;
        let clear = wgpu::Color { r: bgc[0] as f64 / 255.0, g: bgc[1] as f64 / 255.0, b: bgc[2] as f64 / 255.0, a: 1.0 };
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("raster") });
        for (c, &(buffer, offset, size)) in bindings.iter().enumerate() {
            let count = (count_all - c * layers).min(layers);
            for l in 0..count {
                let i = c * layers + l;
                let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("raster"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &self.layer_views[l],
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations { load: wgpu::LoadOp::Clear(clear), store: wgpu::StoreOp::Store },
                    })],
                    depth_stencil_attachment: None,
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_bind_group(0, &params_bg, &[(i * PARAM_STRIDE) as u32]);
                if let Some(vb) = &map.vertices {
                    pass.set_pipeline(&self.map_pipeline);
                    pass.set_vertex_buffer(0, vb.slice(..));
                    pass.draw(0..map.vertex_count, 0..1);
                }
                if let Some(bb) = &box_buf
                    && !list.ranges[i].is_empty()
                {
                    pass.set_pipeline(&self.box_pipeline);
                    pass.set_vertex_buffer(0, bb.slice(..));
                    pass.draw(0..6, list.ranges[i].clone());
                }
            }
            let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("raster pack"),
                layout: &self.pack_layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&self.array_view) },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer, offset, size }),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                            buffer: &info_buf,
                            offset: (c * PARAM_STRIDE) as u64,
                            size: wgpu::BufferSize::new(16),
                        }),
                    },
                ],
            });
            let mut cp = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("raster pack"), timestamp_writes: None });
            cp.set_pipeline(pipeline);
            cp.set_bind_group(0, &bind, &[]);
            let groups = (count * 3 * plane).div_ceil(per_invocation).div_ceil(64) as u32;
            let gx = groups.min(lim.max_compute_workgroups_per_dimension);
            cp.dispatch_workgroups(gx, groups.div_ceil(gx.max(1)), 1);
        }
        self.queue.submit([enc.finish()]);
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
        if len == 0 {
            return Ok(());
        }
        let size = g.buffer.size();
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("raster read-back"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("raster read-back") });
        enc.copy_buffer_to_buffer(&g.buffer, 0, &staging, 0, size);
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

/// Ear-clipping triangulation of a simple polygon (either winding), as vertex indices, three per
/// triangle; `None` when no ear can be found (numerically degenerate input).
pub(crate) fn ear_clip(pts: &[DVec2]) -> Option<Vec<u32>> {
    let n = pts.len();
    if n < 3 || u32::try_from(n).is_err() {
        return None;
    }
    let area2: f64 = (0..n).map(|i| pts[i].perp_dot(pts[(i + 1) % n])).sum();
    let mut ring: Vec<u32> = (0..n as u32).collect();
    if area2 < 0.0 {
        ring.reverse();
    }
    let mut out = Vec::with_capacity(3 * (n - 2));
    let p = |i: u32| pts[i as usize];
    let mut i = 0usize;
    let mut since_ear = 0usize;
    while ring.len() > 3 {
        let m = ring.len();
        let (a, b, c) = (ring[(i + m - 1) % m], ring[i % m], ring[(i + 1) % m]);
        let (pa, pb, pc) = (p(a), p(b), p(c));
        let cross = (pb - pa).perp_dot(pc - pb);
        let mut ear = false;
        if cross == 0.0 {
            // Collinear (straight or spike) vertex: dropping it leaves the filled area unchanged.
            ring.remove(i % m);
            since_ear = 0;
            i %= ring.len();
            continue;
        }
        if cross > 0.0 {
            ear = ring.iter().all(|&k| {
                if k == a || k == b || k == c {
                    return true;
                }
                let q = p(k);
                if q == pa || q == pb || q == pc {
                    return true;
                }
                let (d1, d2, d3) = ((pb - pa).perp_dot(q - pa), (pc - pb).perp_dot(q - pb), (pa - pc).perp_dot(q - pc));
                !(d1 >= 0.0 && d2 >= 0.0 && d3 >= 0.0)
            });
        }
        if ear {
            out.extend_from_slice(&[a, b, c]);
            ring.remove(i % m);
            since_ear = 0;
            i %= ring.len();
        } else {
            since_ear += 1;
            if since_ear > ring.len() {
                return None;
            }
            i = (i + 1) % m;
        }
    }
    out.extend_from_slice(&ring);
    Some(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn area(pts: &[DVec2], tris: &[u32]) -> f64 {
        tris.chunks(3)
            .map(|t| 0.5 * (pts[t[1] as usize] - pts[t[0] as usize]).perp_dot(pts[t[2] as usize] - pts[t[0] as usize]).abs())
            .sum()
    }

    #[test]
    fn ear_clip_l_shape_both_windings() {
        let mut l: Vec<DVec2> =
            [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)].iter().map(|&(x, y)| DVec2::new(x, y)).collect();
        let t = ear_clip(&l).unwrap();
        assert_eq!(t.len(), 12);
        assert!((area(&l, &t) - 3.0).abs() < 1e-12);
        l.reverse();
        let t = ear_clip(&l).unwrap();
        assert!((area(&l, &t) - 3.0).abs() < 1e-12);
        // A collinear vertex is dropped.
        let sq: Vec<DVec2> = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)].iter().map(|&(x, y)| DVec2::new(x, y)).collect();
        let t = ear_clip(&sq).unwrap();
        assert!((area(&sq, &t) - 4.0).abs() < 1e-12);
    }
}

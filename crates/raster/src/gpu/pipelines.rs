//! The render and compute pipelines of the GPU rasterizer and their bind-group layouts.

use super::shaders::{PACK_COMMON, PACK_F32, PACK_U8, SHADER};

/// Everything [`GpuRasterizer`](super::GpuRasterizer) records its passes with.
pub(super) struct Pipelines {
    /// Map layers: one vertex buffer, colours from the vertex kind (centerline hue from its angle).
    pub(super) map: wgpu::RenderPipeline,
    /// Actor boxes: instanced quads.
    pub(super) boxes: wgpu::RenderPipeline,
    /// Repack into planar `u8`, four per word.
    pub(super) pack: wgpu::ComputePipeline,
    /// Repack into planar `f32` (`byte / 255`).
    pub(super) pack_f32: wgpu::ComputePipeline,
    /// The per-raster uniform block (dynamic offset).
    pub(super) params_layout: wgpu::BindGroupLayout,
    /// Texture array, destination storage, group info.
    pub(super) pack_layout: wgpu::BindGroupLayout,
}

impl Pipelines {
    /// Compiles the shaders and creates the pipelines on `device` (validation errors surface in the
    /// caller's error scope).
    pub(super) fn new(device: &wgpu::Device) -> Self {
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
        Self { map: map_pipeline, boxes: box_pipeline, pack: pack_pipeline, pack_f32: pack_f32_pipeline, params_layout, pack_layout }
    }
}

//! Recording one submission: the per-raster uniforms and box instances ([`DrawList`]), the render
//! passes into the texture array, and the repack of each group into the destination ([`Output`]).

use actorcast_scene::{ActorFrame, Scene};
use wgpu::util::DeviceExt;

use super::{GpuMap, GpuRasterizer, PARAM_STRIDE, gpu_err};
use crate::cpu::{RasterStats, RasterTarget, box_ok, target_state};
use crate::error::RasterError;

/// Where [`GpuRasterizer::encode`] writes each group of rasters.
#[derive(Clone, Copy)]
pub(super) enum Output<'a> {
    /// Planar `u8`, four values per word, from byte 0 ([`GpuRasterBatch`]).
    Packed(&'a wgpu::Buffer),
    /// Planar `f32` from byte `offset` ([`GpuRasterizer::render_to_f32`]).
    Float { buffer: &'a wgpu::Buffer, offset: u64 },
}

/// What one submission draws: per raster a uniform block and a range of box instances.
pub(super) struct DrawList {
    pub(super) params: Vec<f32>,
    pub(super) boxes: Vec<[f32; 12]>,
    pub(super) ranges: Vec<std::ops::Range<u32>>,
    pub(super) stats: RasterStats,
}

/// An sRGB byte colour as the `[0, 1]` RGBA a colour target stores back as the same bytes.
fn unit_rgba(c: [u8; 3]) -> [f32; 4] {
    [c[0] as f32 / 255.0, c[1] as f32 / 255.0, c[2] as f32 / 255.0, 1.0]
}

impl GpuRasterizer {
    /// The per-raster uniform blocks and box instances of `targets` (what one submission draws).
    pub(super) fn draw_list(&self, scene: &Scene, map: &GpuMap, targets: &[RasterTarget]) -> Result<DrawList, RasterError> {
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
    pub(super) fn encode(&self, map: &GpuMap, list: &DrawList, out: Output<'_>) {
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
}

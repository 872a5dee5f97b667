//! The WGSL of the GPU rasterizer: the render pipelines (map layers, actor boxes) and the repack passes
//! from the texture array into planar storage.

pub(super) const SHADER: &str = r#"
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
pub(super) const PACK_COMMON: &str = r#"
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

/// Four bytes per word ([`GpuRasterBatch`](super::GpuRasterBatch)).
pub(super) const PACK_U8: &str = r#"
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
pub(super) const PACK_F32: &str = r#"
@group(0) @binding(1) var<storage, read_write> out_f32: array<f32>;

@compute @workgroup_size(64)
fn cs_pack_f32(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * 64u;
    if (i >= I.words) { return; }
    out_f32[I.word_offset + i] = f32(value(i)) * bitcast<f32>(0x3b808081u);
}
"#;

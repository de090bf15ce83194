// The renderer's shader: filled triangles with interpolated colours, and
// thick lines and points drawn as screen-space quads (wgpu has only
// one-pixel lines and points). Colours arrive tone mapped and linear; the
// sRGB colour target encodes them.

struct Uniforms {
    view_proj: mat4x4<f32>,
    // xyz: the eye (relative to the geometry's origin); w: 1 to cull back faces.
    eye: vec4<f32>,
    // x, y: target size in pixels; z: point size; w: line width (pixels).
    viewport: vec4<f32>,
    // x: fraction of the way towards the eye that lines and points are
    // moved (keeps an outline overlay in front of its own surface).
    overlay: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec3<f32>,
};

// Two triangles of a unit quad: x along the primitive (0 start, 1 end),
// y across it (-1 .. 1).
const QUAD = array<vec2<f32>, 6>(
    vec2<f32>(0.0, -1.0),
    vec2<f32>(1.0, -1.0),
    vec2<f32>(1.0, 1.0),
    vec2<f32>(0.0, -1.0),
    vec2<f32>(1.0, 1.0),
    vec2<f32>(0.0, 1.0),
);

fn hidden() -> VsOut {
    var out: VsOut;
    // Outside the clip volume (z > w): the primitive is dropped.
    out.clip = vec4<f32>(0.0, 0.0, 2.0, 1.0);
    out.color = vec3<f32>(0.0);
    return out;
}

fn faces_away(p: vec3<f32>, n: vec3<f32>) -> bool {
    return u.eye.w > 0.5 && dot(n, u.eye.xyz - p) <= 0.0;
}

fn toward_eye(p: vec3<f32>) -> vec3<f32> {
    return p + (u.eye.xyz - p) * u.overlay.x;
}

@vertex
fn vs_fill(@location(0) position: vec3<f32>, @location(1) color: vec3<f32>) -> VsOut {
    var out: VsOut;
    out.clip = u.view_proj * vec4<f32>(position, 1.0);
    out.color = color;
    return out;
}

@vertex
fn vs_edge(
    @builtin(vertex_index) vertex: u32,
    @location(0) a: vec3<f32>,
    @location(1) b: vec3<f32>,
    @location(2) color_a: vec3<f32>,
    @location(3) color_b: vec3<f32>,
    @location(4) normal: vec3<f32>,
) -> VsOut {
    if faces_away(a, normal) {
        return hidden();
    }
    var pa = u.view_proj * vec4<f32>(toward_eye(a), 1.0);
    var pb = u.view_proj * vec4<f32>(toward_eye(b), 1.0);
    var ca = color_a;
    var cb = color_b;
    // Clip against the near plane (z >= 0) before dividing by w.
    if pa.z < 0.0 && pb.z < 0.0 {
        return hidden();
    }
    if pa.z < 0.0 {
        let t = pa.z / (pa.z - pb.z);
        pa = mix(pa, pb, t);
        ca = mix(ca, cb, t);
    }
    if pb.z < 0.0 {
        let t = pb.z / (pb.z - pa.z);
        pb = mix(pb, pa, t);
        cb = mix(cb, ca, t);
    }
    let half_size = u.viewport.xy * 0.5;
    let sa = pa.xy / pa.w * half_size;
    let sb = pb.xy / pb.w * half_size;
    var direction = vec2<f32>(1.0, 0.0);
    if length(sb - sa) > 1e-6 {
        direction = normalize(sb - sa);
    }
    let side = vec2<f32>(-direction.y, direction.x);
    var quad = QUAD;
    let corner = quad[vertex];
    let half_width = u.viewport.w * 0.5;
    let at_end = corner.x > 0.5;
    let base = select(pa, pb, at_end);
    let screen = select(sa, sb, at_end)
        + side * corner.y * half_width
        + select(-direction, direction, at_end) * half_width;
    var out: VsOut;
    out.clip = vec4<f32>(screen / half_size * base.w, base.z, base.w);
    out.color = select(ca, cb, at_end);
    return out;
}

@vertex
fn vs_point(
    @builtin(vertex_index) vertex: u32,
    @location(0) position: vec3<f32>,
    @location(1) color: vec3<f32>,
    @location(2) normal: vec3<f32>,
) -> VsOut {
    if faces_away(position, normal) {
        return hidden();
    }
    let clip = u.view_proj * vec4<f32>(toward_eye(position), 1.0);
    if clip.z < 0.0 || clip.w <= 0.0 {
        return hidden();
    }
    var quad = QUAD;
    let corner = quad[vertex];
    let offset = vec2<f32>(corner.x * 2.0 - 1.0, corner.y) * (u.viewport.z * 0.5);
    var out: VsOut;
    out.clip = vec4<f32>(clip.xy + offset / (u.viewport.xy * 0.5) * clip.w, clip.z, clip.w);
    out.color = color;
    return out;
}

@fragment
fn fs_main(in: VsOut) -> @location(0) vec4<f32> {
    return vec4<f32>(in.color, 1.0);
}

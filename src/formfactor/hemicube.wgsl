// Hemicube id rendering. The engine draws the mesh's SOURCE triangles; each
// is cut uniformly to `depth` levels of midpoint splits, which is the
// regular triangular grid of K = 2^depth cells per edge. The fragment
// shader finds the grid cell under the pixel from the pixel's barycentric
// coordinates (row i = floor(K b1), column j = floor(K b2), and whether the
// point lies in the lower or the upper triangle of that rhombus) and writes
// the cell's number in the mesh-wide cell table; the CPU reduction maps cell
// numbers to patch ids (the 2007 breadth-first numbering) with one table
// look-up per run of equal pixels. No storage buffer is read per pixel.
//
// The projection is reversed-Z with the far plane at infinity: clip z is
// the near distance and clip w the distance along the face's axis, so depth
// = near / distance, compared with GREATER against a clear of 0.

// The face being drawn: one uniform block per face of the batch, chosen per
// draw by a dynamic offset. (Read from a storage array indexed by
// instance, the matrix cost llvmpipe a gather per vertex and lane, two
// thirds of the front-end's time; a uniform at a constant offset is one
// broadcast load.) The eye-to-clip matrix has no translation: positions
// reach it relative to the eye, from the corner and the eye each split
// into an f32 and its rounding (high + low), so the difference is rounded
// relative to the corner's distance from the eye, not to the scene's size.
struct Face {
    clip_from_eye: mat4x4<f32>,
    eye_high: vec4<f32>,
    eye_low: vec4<f32>,
};
@group(0) @binding(0) var<uniform> face: Face;

// Written for a back face: it occludes but delivers nothing.
const BACK_FACE: u32 = 0xfffffffeu;

struct VertexInput {
    @location(0) position: vec3<f32>,
    // First cell of the source triangle in the mesh-wide cell table.
    @location(1) cell_offset: u32,
    // Subdivision depth of the source (low 8 bits) and corner 0, 1, 2 (bits 8..9).
    @location(2) depth_and_corner: u32,
    // What rounding the corner to `position` left.
    @location(3) position_low: vec3<f32>,
};

struct VertexOutput {
    @builtin(position) clip: vec4<f32>,
    // Barycentric weights of corners 1 and 2, scaled by K.
    @location(0) grid: vec2<f32>,
    @location(1) @interpolate(flat) cell_offset: u32,
    @location(2) @interpolate(flat) cells_per_edge: u32,
};

@vertex
fn vs_main(input: VertexInput) -> VertexOutput {
    var out: VertexOutput;
    let from_eye = (input.position - face.eye_high.xyz) + (input.position_low - face.eye_low.xyz);
    out.clip = face.clip_from_eye * vec4<f32>(from_eye, 1.0);
    let depth = input.depth_and_corner & 0xffu;
    let corner = input.depth_and_corner >> 8u;
    let k = 1u << depth;
    let scale = f32(k);
    out.grid = vec2<f32>(select(0.0, scale, corner == 1u), select(0.0, scale, corner == 2u));
    out.cell_offset = input.cell_offset;
    out.cells_per_edge = k;
    return out;
}

@fragment
fn fs_main(input: VertexOutput, @builtin(front_facing) front: bool) -> @location(0) u32 {
    if (!front) {
        return BACK_FACE;
    }
    let k = input.cells_per_edge;
    let scale = f32(k);
    let x = clamp(input.grid.x, 0.0, scale);
    let y = clamp(input.grid.y, 0.0, scale);
    let i = min(u32(x), k - 1u);
    let j = min(u32(y), k - 1u - i);
    // Upper triangle of the rhombus (i, j) when the fractions sum past 1;
    // on the diagonal edge of the grid only the lower one exists.
    let upper = (x - f32(i)) + (y - f32(j)) > 1.0 && i + j + 1u < k;
    return input.cell_offset + 2u * (i * k + j) + select(0u, 1u, upper);
}

//! The Utah teapot, tessellated from Newell's 1975 Bezier data.
//!
//! The 32 bicubic patches (306 control points, public-domain data, copied
//! from `shared/reference/utah-teapot.txt`) are evaluated on a uniform grid of
//! [`TEAPOT_STEPS_ALONG`] by [`TEAPOT_STEPS_AROUND`] cells per patch and cut
//! into two triangles per cell, 3520 triangles in all (the 2007 program used a
//! fixed 3752-triangle mesh, so only the teapot differs from it). The data is
//! z up; it is turned y up by the proper rotation (x, y, z) -> (x, z, -y), so
//! the base lies on y = 0, the spout points to +x and the teapot spans about
//! x -3..3.43, y 0..3.15, z -2..2. Every patch is checked for its
//! orientation and wound outwards (normal (v1-v0)x(v2-v0) away from the
//! inside), and the collapsed triangles at the lid knob and the base centre,
//! where a whole row of control points coincides, are dropped.
//!
//! Points on a boundary shared by two patches are evaluated bit-identically
//! on both sides (the cubic is summed symmetrically), so the joins are
//! watertight. The teapot as published is not a closed surface: the lid
//! floats in a gap above the rim, the spout is open at its tip, and spout and
//! handle pierce the body.

use glam::DVec3;

/// Grid cells per patch along its rows' direction (the body's profile, the
/// length of the spout and the handle) in [`teapot`].
pub const TEAPOT_STEPS_ALONG: u32 = 7;

/// Grid cells per patch along its columns' direction (around the body's
/// axis, around the spout and the handle) in [`teapot`].
pub const TEAPOT_STEPS_AROUND: u32 = 8;

/// Triangles with an area below this are dropped as degenerate. The
/// collapsed triangles at the poles have an area of exactly zero; every
/// other triangle of the grids used here is many orders of magnitude larger.
const MIN_TRIANGLE_AREA: f64 = 1e-12;

/// The teapot's triangles, y up, base on y = 0, wound outwards: the
/// 32 patches on a [`TEAPOT_STEPS_ALONG`] x [`TEAPOT_STEPS_AROUND`] grid,
/// 3520 triangles.
pub fn teapot() -> Vec<[DVec3; 3]> {
    tessellate_teapot(TEAPOT_STEPS_ALONG, TEAPOT_STEPS_AROUND)
}

/// The teapot on a grid of `steps_along` x `steps_around` cells per patch
/// (at most `64 * steps_along * steps_around` triangles, fewer by the
/// degenerate ones dropped at the poles); a zero step count gives no
/// triangles.
pub fn tessellate_teapot(steps_along: u32, steps_around: u32) -> Vec<[DVec3; 3]> {
    tessellate_patches(&PATCHES, steps_along, steps_around)
}

/// Tessellates the given patches, each oriented outwards, in order.
fn tessellate_patches(
    patches: &[[u16; 16]],
    steps_along: u32,
    steps_around: u32,
) -> Vec<[DVec3; 3]> {
    let mut triangles = Vec::new();
    if steps_along == 0 || steps_around == 0 {
        return triangles;
    }
    for patch in patches {
        let control = control_points(patch);
        let mut cells = grid_triangles(&control, steps_along, steps_around);
        if !faces_outwards(&control, &cells, steps_along, steps_around) {
            for cell in &mut cells {
                cell.vertices.swap(1, 2);
            }
        }
        triangles.extend(cells.into_iter().map(|cell| cell.vertices));
    }
    triangles
}

/// A patch's 4x4 control points, row by row, already turned y up.
type ControlNet = [[DVec3; 4]; 4];

/// One triangle of a patch grid with the grid cell it came from.
struct CellTriangle {
    /// The vertices, y up.
    vertices: [DVec3; 3],
    /// The cell's row (along) index.
    row: u32,
    /// The cell's column (around) index.
    column: u32,
}

/// Turns the data's z-up point y up by the proper rotation (x, y, z) -> (x, z, -y).
fn y_up(point: [f64; 3]) -> DVec3 {
    DVec3::new(point[0], point[2], -point[1])
}

/// The control net of one patch.
fn control_points(patch: &[u16; 16]) -> ControlNet {
    std::array::from_fn(|row| {
        std::array::from_fn(|column| y_up(CONTROL_POINTS[usize::from(patch[row * 4 + column])]))
    })
}

/// A cubic Bezier curve at the parameter whose complement is `s` and value
/// is `t` (s = 1 - t, passed separately so that the reversed curve at the
/// swapped pair gives bit-identical points). Four equal points (a pole of
/// the lid or the base) give that point exactly, whatever the parameter.
fn cubic(points: [DVec3; 4], s: f64, t: f64) -> DVec3 {
    if points[1..].iter().all(|p| *p == points[0]) {
        return points[0];
    }
    let inner_weight = |a: f64, b: f64| 3.0 * (a * a) * b;
    (points[0] * (s * s * s) + points[3] * (t * t * t))
        + (points[1] * inner_weight(s, t) + points[2] * inner_weight(t, s))
}

/// The parameter pair (1 - step/steps, step/steps), each computed exactly
/// from the integers.
fn parameter(step: u32, steps: u32) -> (f64, f64) {
    let steps_f = f64::from(steps);
    (f64::from(steps - step) / steps_f, f64::from(step) / steps_f)
}

/// The patch at a parameter pair along (rows) and around (columns). A
/// negative zero coordinate is made positive, so that equal points are
/// equal bit for bit.
fn evaluate(control: &ControlNet, along: (f64, f64), around: (f64, f64)) -> DVec3 {
    let rows = control.map(|row| cubic(row, around.0, around.1));
    cubic(rows, along.0, along.1) + DVec3::ZERO
}

/// The patch's grid triangles, with the degenerate ones dropped. Cell
/// (i, j) with corners a = P(i, j), b = P(i, j+1), c = P(i+1, j+1),
/// d = P(i+1, j) gives (a, b, c) and (a, c, d).
fn grid_triangles(control: &ControlNet, steps_along: u32, steps_around: u32) -> Vec<CellTriangle> {
    let grid: Vec<Vec<DVec3>> = (0..=steps_along)
        .map(|i| {
            (0..=steps_around)
                .map(|j| {
                    evaluate(
                        control,
                        parameter(i, steps_along),
                        parameter(j, steps_around),
                    )
                })
                .collect()
        })
        .collect();
    let mut triangles = Vec::with_capacity(2 * (steps_along * steps_around) as usize);
    for (i, (upper, lower)) in grid.iter().zip(&grid[1..]).enumerate() {
        for j in 0..steps_around as usize {
            let (a, b, c, d) = (upper[j], upper[j + 1], lower[j + 1], lower[j]);
            for vertices in [[a, b, c], [a, c, d]] {
                if triangle_area(&vertices) >= MIN_TRIANGLE_AREA {
                    triangles.push(CellTriangle {
                        vertices,
                        row: i as u32,
                        column: j as u32,
                    });
                }
            }
        }
    }
    triangles
}

/// Half the length of (v1 - v0) x (v2 - v0).
fn triangle_area(vertices: &[DVec3; 3]) -> f64 {
    0.5 * (vertices[1] - vertices[0])
        .cross(vertices[2] - vertices[0])
        .length()
}

/// Whether the patch's triangles face away from its inside.
///
/// A point inside the body near a triangle is the midpoint of a chord
/// between two opposite boundary curves of its patch at the triangle's
/// parameter: across the columns (the chord through a quarter of the body,
/// or across the spout's or handle's tube) or across the rows (the chord
/// under a bulging profile, which is what decides at the rim's and the
/// spout tip's folded lips, where the other chord lies on the surface). Each
/// triangle votes by the sign of its normal's dot with (centroid - inside
/// point); the chord with the clearer vote decides.
fn faces_outwards(
    control: &ControlNet,
    triangles: &[CellTriangle],
    steps_along: u32,
    steps_around: u32,
) -> bool {
    let (mut vote_across_columns, mut vote_across_rows) = (0i64, 0i64);
    let sign = |x: f64| if x > 0.0 { 1 } else { -1 };
    for triangle in triangles {
        let [v0, v1, v2] = triangle.vertices;
        let normal = (v1 - v0).cross(v2 - v0);
        let centroid = (v0 + v1 + v2) / 3.0;
        let along = parameter_mid(triangle.row, steps_along);
        let around = parameter_mid(triangle.column, steps_around);
        let across_columns =
            0.5 * (evaluate(control, along, (1.0, 0.0)) + evaluate(control, along, (0.0, 1.0)));
        let across_rows =
            0.5 * (evaluate(control, (1.0, 0.0), around) + evaluate(control, (0.0, 1.0), around));
        vote_across_columns += sign(normal.dot(centroid - across_columns));
        vote_across_rows += sign(normal.dot(centroid - across_rows));
    }
    if vote_across_columns.abs() >= vote_across_rows.abs() {
        vote_across_columns > 0
    } else {
        vote_across_rows > 0
    }
}

/// The parameter pair at the middle of grid cell `cell`.
fn parameter_mid(cell: u32, steps: u32) -> (f64, f64) {
    let t = (f64::from(cell) + 0.5) / f64::from(steps);
    (1.0 - t, t)
}

/// The 32 patches: one-based indices in the published data, stored zero-based,
/// 4x4 control points row by row (rows run along the profile, columns around).
const PATCHES: [[u16; 16]; 32] = [
    [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15],
    [3, 16, 17, 18, 7, 19, 20, 21, 11, 22, 23, 24, 15, 25, 26, 27],
    [
        18, 28, 29, 30, 21, 31, 32, 33, 24, 34, 35, 36, 27, 37, 38, 39,
    ],
    [30, 40, 41, 0, 33, 42, 43, 4, 36, 44, 45, 8, 39, 46, 47, 12],
    [
        12, 13, 14, 15, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59,
    ],
    [
        15, 25, 26, 27, 51, 60, 61, 62, 55, 63, 64, 65, 59, 66, 67, 68,
    ],
    [
        27, 37, 38, 39, 62, 69, 70, 71, 65, 72, 73, 74, 68, 75, 76, 77,
    ],
    [
        39, 46, 47, 12, 71, 78, 79, 48, 74, 80, 81, 52, 77, 82, 83, 56,
    ],
    [
        56, 57, 58, 59, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 94, 95,
    ],
    [
        59, 66, 67, 68, 87, 96, 97, 98, 91, 99, 100, 101, 95, 102, 103, 104,
    ],
    [
        68, 75, 76, 77, 98, 105, 106, 107, 101, 108, 109, 110, 104, 111, 112, 113,
    ],
    [
        77, 82, 83, 56, 107, 114, 115, 84, 110, 116, 117, 88, 113, 118, 119, 92,
    ],
    [
        120, 121, 122, 123, 124, 125, 126, 127, 128, 129, 130, 131, 132, 133, 134, 135,
    ],
    [
        123, 136, 137, 120, 127, 138, 139, 124, 131, 140, 141, 128, 135, 142, 143, 132,
    ],
    [
        132, 133, 134, 135, 144, 145, 146, 147, 148, 149, 150, 151, 68, 152, 153, 154,
    ],
    [
        135, 142, 143, 132, 147, 155, 156, 144, 151, 157, 158, 148, 154, 159, 160, 68,
    ],
    [
        161, 162, 163, 164, 165, 166, 167, 168, 169, 170, 171, 172, 173, 174, 175, 176,
    ],
    [
        164, 177, 178, 161, 168, 179, 180, 165, 172, 181, 182, 169, 176, 183, 184, 173,
    ],
    [
        173, 174, 175, 176, 185, 186, 187, 188, 189, 190, 191, 192, 193, 194, 195, 196,
    ],
    [
        176, 183, 184, 173, 188, 197, 198, 185, 192, 199, 200, 189, 196, 201, 202, 193,
    ],
    [
        203, 203, 203, 203, 206, 207, 208, 209, 210, 210, 210, 210, 211, 212, 213, 214,
    ],
    [
        203, 203, 203, 203, 209, 216, 217, 218, 210, 210, 210, 210, 214, 219, 220, 221,
    ],
    [
        203, 203, 203, 203, 218, 223, 224, 225, 210, 210, 210, 210, 221, 226, 227, 228,
    ],
    [
        203, 203, 203, 203, 225, 229, 230, 206, 210, 210, 210, 210, 228, 231, 232, 211,
    ],
    [
        211, 212, 213, 214, 233, 234, 235, 236, 237, 238, 239, 240, 241, 242, 243, 244,
    ],
    [
        214, 219, 220, 221, 236, 245, 246, 247, 240, 248, 249, 250, 244, 251, 252, 253,
    ],
    [
        221, 226, 227, 228, 247, 254, 255, 256, 250, 257, 258, 259, 253, 260, 261, 262,
    ],
    [
        228, 231, 232, 211, 256, 263, 264, 233, 259, 265, 266, 237, 262, 267, 268, 241,
    ],
    [
        269, 269, 269, 269, 278, 279, 280, 281, 274, 275, 276, 277, 270, 271, 272, 273,
    ],
    [
        269, 269, 269, 269, 281, 288, 289, 290, 277, 285, 286, 287, 273, 282, 283, 284,
    ],
    [
        269, 269, 269, 269, 290, 297, 298, 299, 287, 294, 295, 296, 284, 291, 292, 293,
    ],
    [
        269, 269, 269, 269, 299, 304, 305, 278, 296, 302, 303, 274, 293, 300, 301, 270,
    ],
];

/// The 306 control points, z up, as published.
const CONTROL_POINTS: [[f64; 3]; 306] = [
    [1.4, 0.0, 2.4],
    [1.4, -0.784, 2.4],
    [0.784, -1.4, 2.4],
    [0.0, -1.4, 2.4],
    [1.3375, 0.0, 2.53125],
    [1.3375, -0.749, 2.53125],
    [0.749, -1.3375, 2.53125],
    [0.0, -1.3375, 2.53125],
    [1.4375, 0.0, 2.53125],
    [1.4375, -0.805, 2.53125],
    [0.805, -1.4375, 2.53125],
    [0.0, -1.4375, 2.53125],
    [1.5, 0.0, 2.4],
    [1.5, -0.84, 2.4],
    [0.84, -1.5, 2.4],
    [0.0, -1.5, 2.4],
    [-0.784, -1.4, 2.4],
    [-1.4, -0.784, 2.4],
    [-1.4, 0.0, 2.4],
    [-0.749, -1.3375, 2.53125],
    [-1.3375, -0.749, 2.53125],
    [-1.3375, 0.0, 2.53125],
    [-0.805, -1.4375, 2.53125],
    [-1.4375, -0.805, 2.53125],
    [-1.4375, 0.0, 2.53125],
    [-0.84, -1.5, 2.4],
    [-1.5, -0.84, 2.4],
    [-1.5, 0.0, 2.4],
    [-1.4, 0.784, 2.4],
    [-0.784, 1.4, 2.4],
    [0.0, 1.4, 2.4],
    [-1.3375, 0.749, 2.53125],
    [-0.749, 1.3375, 2.53125],
    [0.0, 1.3375, 2.53125],
    [-1.4375, 0.805, 2.53125],
    [-0.805, 1.4375, 2.53125],
    [0.0, 1.4375, 2.53125],
    [-1.5, 0.84, 2.4],
    [-0.84, 1.5, 2.4],
    [0.0, 1.5, 2.4],
    [0.784, 1.4, 2.4],
    [1.4, 0.784, 2.4],
    [0.749, 1.3375, 2.53125],
    [1.3375, 0.749, 2.53125],
    [0.805, 1.4375, 2.53125],
    [1.4375, 0.805, 2.53125],
    [0.84, 1.5, 2.4],
    [1.5, 0.84, 2.4],
    [1.75, 0.0, 1.875],
    [1.75, -0.98, 1.875],
    [0.98, -1.75, 1.875],
    [0.0, -1.75, 1.875],
    [2.0, 0.0, 1.35],
    [2.0, -1.12, 1.35],
    [1.12, -2.0, 1.35],
    [0.0, -2.0, 1.35],
    [2.0, 0.0, 0.9],
    [2.0, -1.12, 0.9],
    [1.12, -2.0, 0.9],
    [0.0, -2.0, 0.9],
    [-0.98, -1.75, 1.875],
    [-1.75, -0.98, 1.875],
    [-1.75, 0.0, 1.875],
    [-1.12, -2.0, 1.35],
    [-2.0, -1.12, 1.35],
    [-2.0, 0.0, 1.35],
    [-1.12, -2.0, 0.9],
    [-2.0, -1.12, 0.9],
    [-2.0, 0.0, 0.9],
    [-1.75, 0.98, 1.875],
    [-0.98, 1.75, 1.875],
    [0.0, 1.75, 1.875],
    [-2.0, 1.12, 1.35],
    [-1.12, 2.0, 1.35],
    [0.0, 2.0, 1.35],
    [-2.0, 1.12, 0.9],
    [-1.12, 2.0, 0.9],
    [0.0, 2.0, 0.9],
    [0.98, 1.75, 1.875],
    [1.75, 0.98, 1.875],
    [1.12, 2.0, 1.35],
    [2.0, 1.12, 1.35],
    [1.12, 2.0, 0.9],
    [2.0, 1.12, 0.9],
    [2.0, 0.0, 0.45],
    [2.0, -1.12, 0.45],
    [1.12, -2.0, 0.45],
    [0.0, -2.0, 0.45],
    [1.5, 0.0, 0.225],
    [1.5, -0.84, 0.225],
    [0.84, -1.5, 0.225],
    [0.0, -1.5, 0.225],
    [1.5, 0.0, 0.15],
    [1.5, -0.84, 0.15],
    [0.84, -1.5, 0.15],
    [0.0, -1.5, 0.15],
    [-1.12, -2.0, 0.45],
    [-2.0, -1.12, 0.45],
    [-2.0, 0.0, 0.45],
    [-0.84, -1.5, 0.225],
    [-1.5, -0.84, 0.225],
    [-1.5, 0.0, 0.225],
    [-0.84, -1.5, 0.15],
    [-1.5, -0.84, 0.15],
    [-1.5, 0.0, 0.15],
    [-2.0, 1.12, 0.45],
    [-1.12, 2.0, 0.45],
    [0.0, 2.0, 0.45],
    [-1.5, 0.84, 0.225],
    [-0.84, 1.5, 0.225],
    [0.0, 1.5, 0.225],
    [-1.5, 0.84, 0.15],
    [-0.84, 1.5, 0.15],
    [0.0, 1.5, 0.15],
    [1.12, 2.0, 0.45],
    [2.0, 1.12, 0.45],
    [0.84, 1.5, 0.225],
    [1.5, 0.84, 0.225],
    [0.84, 1.5, 0.15],
    [1.5, 0.84, 0.15],
    [-1.6, 0.0, 2.025],
    [-1.6, -0.3, 2.025],
    [-1.5, -0.3, 2.25],
    [-1.5, 0.0, 2.25],
    [-2.3, 0.0, 2.025],
    [-2.3, -0.3, 2.025],
    [-2.5, -0.3, 2.25],
    [-2.5, 0.0, 2.25],
    [-2.7, 0.0, 2.025],
    [-2.7, -0.3, 2.025],
    [-3.0, -0.3, 2.25],
    [-3.0, 0.0, 2.25],
    [-2.7, 0.0, 1.8],
    [-2.7, -0.3, 1.8],
    [-3.0, -0.3, 1.8],
    [-3.0, 0.0, 1.8],
    [-1.5, 0.3, 2.25],
    [-1.6, 0.3, 2.025],
    [-2.5, 0.3, 2.25],
    [-2.3, 0.3, 2.025],
    [-3.0, 0.3, 2.25],
    [-2.7, 0.3, 2.025],
    [-3.0, 0.3, 1.8],
    [-2.7, 0.3, 1.8],
    [-2.7, 0.0, 1.575],
    [-2.7, -0.3, 1.575],
    [-3.0, -0.3, 1.35],
    [-3.0, 0.0, 1.35],
    [-2.5, 0.0, 1.125],
    [-2.5, -0.3, 1.125],
    [-2.65, -0.3, 0.9375],
    [-2.65, 0.0, 0.9375],
    [-2.0, -0.3, 0.9],
    [-1.9, -0.3, 0.6],
    [-1.9, 0.0, 0.6],
    [-3.0, 0.3, 1.35],
    [-2.7, 0.3, 1.575],
    [-2.65, 0.3, 0.9375],
    [-2.5, 0.3, 1.125],
    [-1.9, 0.3, 0.6],
    [-2.0, 0.3, 0.9],
    [1.7, 0.0, 1.425],
    [1.7, -0.66, 1.425],
    [1.7, -0.66, 0.6],
    [1.7, 0.0, 0.6],
    [2.6, 0.0, 1.425],
    [2.6, -0.66, 1.425],
    [3.1, -0.66, 0.825],
    [3.1, 0.0, 0.825],
    [2.3, 0.0, 2.1],
    [2.3, -0.25, 2.1],
    [2.4, -0.25, 2.025],
    [2.4, 0.0, 2.025],
    [2.7, 0.0, 2.4],
    [2.7, -0.25, 2.4],
    [3.3, -0.25, 2.4],
    [3.3, 0.0, 2.4],
    [1.7, 0.66, 0.6],
    [1.7, 0.66, 1.425],
    [3.1, 0.66, 0.825],
    [2.6, 0.66, 1.425],
    [2.4, 0.25, 2.025],
    [2.3, 0.25, 2.1],
    [3.3, 0.25, 2.4],
    [2.7, 0.25, 2.4],
    [2.8, 0.0, 2.475],
    [2.8, -0.25, 2.475],
    [3.525, -0.25, 2.49375],
    [3.525, 0.0, 2.49375],
    [2.9, 0.0, 2.475],
    [2.9, -0.15, 2.475],
    [3.45, -0.15, 2.5125],
    [3.45, 0.0, 2.5125],
    [2.8, 0.0, 2.4],
    [2.8, -0.15, 2.4],
    [3.2, -0.15, 2.4],
    [3.2, 0.0, 2.4],
    [3.525, 0.25, 2.49375],
    [2.8, 0.25, 2.475],
    [3.45, 0.15, 2.5125],
    [2.9, 0.15, 2.475],
    [3.2, 0.15, 2.4],
    [2.8, 0.15, 2.4],
    [0.0, 0.0, 3.15],
    [0.0, -0.002, 3.15],
    [0.002, 0.0, 3.15],
    [0.8, 0.0, 3.15],
    [0.8, -0.45, 3.15],
    [0.45, -0.8, 3.15],
    [0.0, -0.8, 3.15],
    [0.0, 0.0, 2.85],
    [0.2, 0.0, 2.7],
    [0.2, -0.112, 2.7],
    [0.112, -0.2, 2.7],
    [0.0, -0.2, 2.7],
    [-0.002, 0.0, 3.15],
    [-0.45, -0.8, 3.15],
    [-0.8, -0.45, 3.15],
    [-0.8, 0.0, 3.15],
    [-0.112, -0.2, 2.7],
    [-0.2, -0.112, 2.7],
    [-0.2, 0.0, 2.7],
    [0.0, 0.002, 3.15],
    [-0.8, 0.45, 3.15],
    [-0.45, 0.8, 3.15],
    [0.0, 0.8, 3.15],
    [-0.2, 0.112, 2.7],
    [-0.112, 0.2, 2.7],
    [0.0, 0.2, 2.7],
    [0.45, 0.8, 3.15],
    [0.8, 0.45, 3.15],
    [0.112, 0.2, 2.7],
    [0.2, 0.112, 2.7],
    [0.4, 0.0, 2.55],
    [0.4, -0.224, 2.55],
    [0.224, -0.4, 2.55],
    [0.0, -0.4, 2.55],
    [1.3, 0.0, 2.55],
    [1.3, -0.728, 2.55],
    [0.728, -1.3, 2.55],
    [0.0, -1.3, 2.55],
    [1.3, 0.0, 2.4],
    [1.3, -0.728, 2.4],
    [0.728, -1.3, 2.4],
    [0.0, -1.3, 2.4],
    [-0.224, -0.4, 2.55],
    [-0.4, -0.224, 2.55],
    [-0.4, 0.0, 2.55],
    [-0.728, -1.3, 2.55],
    [-1.3, -0.728, 2.55],
    [-1.3, 0.0, 2.55],
    [-0.728, -1.3, 2.4],
    [-1.3, -0.728, 2.4],
    [-1.3, 0.0, 2.4],
    [-0.4, 0.224, 2.55],
    [-0.224, 0.4, 2.55],
    [0.0, 0.4, 2.55],
    [-1.3, 0.728, 2.55],
    [-0.728, 1.3, 2.55],
    [0.0, 1.3, 2.55],
    [-1.3, 0.728, 2.4],
    [-0.728, 1.3, 2.4],
    [0.0, 1.3, 2.4],
    [0.224, 0.4, 2.55],
    [0.4, 0.224, 2.55],
    [0.728, 1.3, 2.55],
    [1.3, 0.728, 2.55],
    [0.728, 1.3, 2.4],
    [1.3, 0.728, 2.4],
    [0.0, 0.0, 0.0],
    [1.5, 0.0, 0.15],
    [1.5, 0.84, 0.15],
    [0.84, 1.5, 0.15],
    [0.0, 1.5, 0.15],
    [1.5, 0.0, 0.075],
    [1.5, 0.84, 0.075],
    [0.84, 1.5, 0.075],
    [0.0, 1.5, 0.075],
    [1.425, 0.0, 0.0],
    [1.425, 0.798, 0.0],
    [0.798, 1.425, 0.0],
    [0.0, 1.425, 0.0],
    [-0.84, 1.5, 0.15],
    [-1.5, 0.84, 0.15],
    [-1.5, 0.0, 0.15],
    [-0.84, 1.5, 0.075],
    [-1.5, 0.84, 0.075],
    [-1.5, 0.0, 0.075],
    [-0.798, 1.425, 0.0],
    [-1.425, 0.798, 0.0],
    [-1.425, 0.0, 0.0],
    [-1.5, -0.84, 0.15],
    [-0.84, -1.5, 0.15],
    [0.0, -1.5, 0.15],
    [-1.5, -0.84, 0.075],
    [-0.84, -1.5, 0.075],
    [0.0, -1.5, 0.075],
    [-1.425, -0.798, 0.0],
    [-0.798, -1.425, 0.0],
    [0.0, -1.425, 0.0],
    [0.84, -1.5, 0.15],
    [1.5, -0.84, 0.15],
    [0.84, -1.5, 0.075],
    [1.5, -0.84, 0.075],
    [0.798, -1.425, 0.0],
    [1.425, -0.798, 0.0],
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Patches of the body of revolution: rim, body, lid and base.
    const RIM_AND_BODY: std::ops::Range<usize> = 0..12;
    const HANDLE: std::ops::Range<usize> = 12..16;
    const SPOUT: std::ops::Range<usize> = 16..20;
    const LID: std::ops::Range<usize> = 20..28;
    const BASE: std::ops::Range<usize> = 28..32;

    /// The plane y = 2.4 holds every opening of the teapot (the gap between
    /// lid and rim, the spout's tip), so taking the volume about a point on
    /// it makes the missing caps contribute nothing.
    const OPENING_PLANE_POINT: DVec3 = DVec3::new(0.0, 2.4, 0.0);

    fn signed_volume(triangles: &[[DVec3; 3]], origin: DVec3) -> f64 {
        triangles
            .iter()
            .map(|t| (t[0] - origin).dot((t[1] - origin).cross(t[2] - origin)) / 6.0)
            .sum()
    }

    fn patches(ranges: &[std::ops::Range<usize>]) -> Vec<[u16; 16]> {
        ranges
            .iter()
            .flat_map(|r| PATCHES[r.clone()].iter().copied())
            .collect()
    }

    /// The volume of the solid of revolution of the profile (column 0 of
    /// the rim, body, lid and base patches, in the data's x-z plane), taken
    /// as exact circles about the axis: |closed integral of pi r^2 dz| by
    /// 5-point Gauss-Legendre quadrature (exact for this degree-8 integrand).
    /// The data's quarter circles use the factor 0.56 rather than 0.5523,
    /// so the real surface bulges slightly (about 0.4 %) beyond this.
    fn revolution_volume() -> f64 {
        let nodes = [
            (-0.906_179_845_938_664, 0.236_926_885_056_189),
            (-0.538_469_310_105_683, 0.478_628_670_499_366),
            (0.0, 0.568_888_888_888_889),
            (0.538_469_310_105_683, 0.478_628_670_499_366),
            (0.906_179_845_938_664, 0.236_926_885_056_189),
        ];
        // Lid from the knob down, rim, body down to the base; the base
        // patch runs from the axis outwards, so it is walked reversed. The
        // gap between lid and rim is level (dz = 0) and the axis has r = 0,
        // so neither adds anything.
        let profile = |patch: usize, reversed: bool| {
            let mut points: [(f64, f64); 4] = std::array::from_fn(|row| {
                let p = CONTROL_POINTS[usize::from(PATCHES[patch][row * 4])];
                (p[0], p[2])
            });
            if reversed {
                points.reverse();
            }
            points
        };
        let curves = [
            profile(20, false),
            profile(24, false),
            profile(0, false),
            profile(4, false),
            profile(8, false),
            profile(28, true),
        ];
        let mut integral = 0.0;
        for points in curves {
            for (node, weight) in nodes {
                let t = 0.5 * (node + 1.0);
                let s = 1.0 - t;
                let basis = [s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t];
                let derivative = [
                    -3.0 * s * s,
                    3.0 * s * s - 6.0 * s * t,
                    6.0 * s * t - 3.0 * t * t,
                    3.0 * t * t,
                ];
                let r: f64 = (0..4).map(|k| basis[k] * points[k].0).sum();
                let dz: f64 = (0..4).map(|k| derivative[k] * points[k].1).sum();
                integral += 0.5 * weight * std::f64::consts::PI * r * r * dz;
            }
        }
        integral.abs()
    }

    /// Directed edges (by exact vertex bits) and how often each occurs.
    fn directed_edges(triangles: &[[DVec3; 3]]) -> HashMap<([u64; 3], [u64; 3]), u32> {
        let key = |v: DVec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
        let mut edges = HashMap::new();
        for t in triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((key(a), key(b))).or_insert(0) += 1;
            }
        }
        edges
    }

    /// Edges with no reverse partner, as (start, end) points.
    fn open_edges(triangles: &[[DVec3; 3]]) -> Vec<(DVec3, DVec3)> {
        let edges = directed_edges(triangles);
        let point = |k: [u64; 3]| {
            DVec3::new(
                f64::from_bits(k[0]),
                f64::from_bits(k[1]),
                f64::from_bits(k[2]),
            )
        };
        edges
            .keys()
            .filter(|(a, b)| !edges.contains_key(&(*b, *a)))
            .map(|(a, b)| (point(*a), point(*b)))
            .collect()
    }

    #[test]
    fn the_triangle_count_is_the_grid_less_the_pole_triangles() {
        let triangles = teapot();
        assert!(
            (3000..=4000).contains(&triangles.len()),
            "{}",
            triangles.len()
        );
        // 32 patches of 2 x 7 x 8 triangles; the 4 lid-top and 4 base patches
        // lose the 8 triangles of their collapsed first row each.
        let (along, around) = (TEAPOT_STEPS_ALONG as usize, TEAPOT_STEPS_AROUND as usize);
        assert_eq!(triangles.len(), 32 * 2 * along * around - 8 * around);
        assert_eq!(tessellate_teapot(3, 5).len(), 32 * 2 * 3 * 5 - 8 * 5);
        assert!(tessellate_teapot(0, 8).is_empty());
    }

    #[test]
    fn the_bounding_box_is_y_up_with_the_base_on_zero() {
        let triangles = teapot();
        let (mut min, mut max) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for v in triangles.iter().flatten() {
            assert!(v.is_finite());
            min = min.min(*v);
            max = max.max(*v);
        }
        // The handle's far end, the base, the body's widest ring and the
        // knob's top are grid points; the spout's tip lies inside a cell.
        assert!(
            (min - DVec3::new(-3.0, 0.0, -2.0)).abs().max_element() < 1e-12,
            "{min}"
        );
        assert!(
            (max.y - 3.15).abs() < 1e-12 && (max.z - 2.0).abs() < 1e-12,
            "{max}"
        );
        assert!(max.x > 3.4 && max.x < 3.45, "{max}");
    }

    #[test]
    fn no_triangle_is_degenerate() {
        for t in teapot() {
            let area = triangle_area(&t);
            // The smallest real triangles sit at the knob's pole: about 1e-4.
            assert!(area > 1e-6, "{t:?} has area {area}");
            assert!(t[0] != t[1] && t[1] != t[2] && t[2] != t[0]);
        }
    }

    #[test]
    fn the_signed_volume_is_positive_and_close_to_the_solid_of_revolution() {
        let reference = revolution_volume();
        assert!((reference - 25.137).abs() < 1e-3, "{reference}");
        let body = tessellate_patches(&patches(&[RIM_AND_BODY, LID, BASE]), 7, 8);
        let body_volume = signed_volume(&body, OPENING_PLANE_POINT);
        assert!(
            (body_volume / reference - 1.0).abs() < 0.01,
            "{body_volume} vs {reference}"
        );
        // The whole teapot adds the handle (about 0.4) and spout (about 1.0).
        let whole = signed_volume(&teapot(), OPENING_PLANE_POINT);
        let extra = whole - body_volume;
        assert!(extra > 1.0 && extra < 2.0, "{whole} - {body_volume}");
        // A finer grid converges: 16 times the triangles changes it by < 1 %.
        let fine = signed_volume(&tessellate_teapot(28, 32), OPENING_PLANE_POINT);
        assert!((fine / whole - 1.0).abs() < 0.01, "{fine} vs {whole}");
    }

    #[test]
    fn most_of_the_surface_faces_away_from_the_axis() {
        let (mut away, mut total) = (0.0, 0.0);
        for [v0, v1, v2] in teapot() {
            let normal = (v1 - v0).cross(v2 - v0);
            let centroid = (v0 + v1 + v2) / 3.0;
            let area = 0.5 * normal.length();
            total += area;
            if normal.dot(DVec3::new(centroid.x, 0.0, centroid.z)) > 0.0 {
                away += area;
            }
        }
        // The lid's and base's level parts, the rim's inner lip and the
        // handle's inner side are the rest.
        assert!(away / total > 0.9, "{}", away / total);
    }

    #[test]
    fn the_knob_faces_up_and_the_base_faces_down() {
        let triangles = teapot();
        let (knob, base) = (DVec3::new(0.0, 3.15, 0.0), DVec3::ZERO);
        let (mut at_knob, mut at_base) = (0, 0);
        for [v0, v1, v2] in &triangles {
            let normal = (*v1 - *v0).cross(*v2 - *v0);
            if [v0, v1, v2].iter().any(|v| (**v - knob).length() < 1e-12) {
                assert!(normal.y > 0.0, "knob triangle {normal}");
                at_knob += 1;
            }
            if [v0, v1, v2].iter().any(|v| (**v - base).length() < 1e-12) {
                assert!(normal.y < 0.0, "base triangle {normal}");
                at_base += 1;
            }
        }
        assert_eq!((at_knob, at_base), (4 * 8, 4 * 8));
    }

    #[test]
    fn handle_and_spout_face_outwards_at_their_extremes() {
        // At the point of a part furthest in a direction, the surface faces
        // that way: the handle's back, top and sides; the spout's sides and
        // the top of its tip.
        let x = DVec3::X;
        let (y, z) = (DVec3::Y, DVec3::Z);
        for (range, directions) in [(HANDLE, [-x, y, z, -z]), (SPOUT, [x, y, z, -z])] {
            let triangles = tessellate_patches(&PATCHES[range], 7, 8);
            for direction in directions {
                let extreme = triangles
                    .iter()
                    .flatten()
                    .copied()
                    .max_by(|a, b| a.dot(direction).total_cmp(&b.dot(direction)))
                    .unwrap();
                let mut touching = 0;
                for t in triangles.iter().filter(|t| t.contains(&extreme)) {
                    let normal = (t[1] - t[0]).cross(t[2] - t[0]);
                    assert!(normal.dot(direction) > 0.0, "{direction}: {t:?}");
                    touching += 1;
                }
                assert!(touching > 0);
            }
        }
    }

    #[test]
    fn patch_joins_are_watertight_and_consistently_wound() {
        let triangles = teapot();
        let edges = directed_edges(&triangles);
        assert!(
            edges.values().all(|&n| n == 1),
            "an edge is used twice in one direction"
        );
        // Rim, body and base form one surface open only at the rim's inner
        // edge (r = 1.4 at y = 2.4); the lid is open only at its lower edge
        // (r = 1.3 at y = 2.4); 4 patches x 8 cells each.
        for (ranges, radius) in [(vec![RIM_AND_BODY, BASE], 1.4), (vec![LID], 1.3)] {
            let open = open_edges(&tessellate_patches(&patches(&ranges), 7, 8));
            assert_eq!(open.len(), 32, "{radius}");
            for (a, b) in open {
                for p in [a, b] {
                    assert!((p.y - 2.4).abs() < 1e-12, "{p}");
                    assert!(
                        (DVec3::new(p.x, 0.0, p.z).length() - radius).abs() < 0.01,
                        "{p}"
                    );
                }
            }
        }
    }

    #[test]
    fn reversed_patches_are_turned_outwards_again() {
        // Reversing every row's column order mirrors each patch's
        // parametrisation, which flips the raw winding; the orientation
        // check must undo it for every patch, folded lips included. The
        // vector area (sum of the triangles' (v1-v0)x(v2-v0)/2) depends only
        // on the boundary, which both grids share, so it must be the same.
        let vector_area = |triangles: &[[DVec3; 3]]| -> DVec3 {
            triangles
                .iter()
                .map(|t| 0.5 * (t[1] - t[0]).cross(t[2] - t[0]))
                .sum()
        };
        for patch in PATCHES {
            let reversed: [u16; 16] = std::array::from_fn(|k| patch[(k / 4) * 4 + 3 - k % 4]);
            let original = tessellate_patches(&[patch], 7, 8);
            let mirrored = tessellate_patches(&[reversed], 7, 8);
            let (a, b) = (vector_area(&original), vector_area(&mirrored));
            assert!(a.length() > 0.01, "{patch:?}: {a}");
            assert!(
                (a - b).length() < 1e-9 * a.length(),
                "{patch:?}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn the_output_is_deterministic() {
        assert_eq!(teapot(), teapot());
    }
}

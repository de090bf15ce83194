//! Per hemicube and face, the CPU culling that changes no pixel: the
//! hemicube's frame, clip coordinates of a face, the outcodes of its
//! frustum, and whether a triangle covers any pixel centre.

use super::*;

/// The frame of one hemicube: eye, tangent frame, near distance.
#[derive(Clone, Copy, Debug)]
pub(super) struct HemicubeFrame {
    pub(super) eye: DVec3,
    pub(super) u: DVec3,
    pub(super) v: DVec3,
    pub(super) n: DVec3,
    pub(super) near: f64,
}

impl HemicubeFrame {
    /// (right, up, forward, is_side) of a face.
    pub(super) fn face_axes(&self, face: HemicubeFace) -> (DVec3, DVec3, DVec3, bool) {
        let (u, v, n) = (self.u, self.v, self.n);
        match face {
            HemicubeFace::Top => (-u, v, n, false),
            HemicubeFace::PlusU => (-v, n, u, true),
            HemicubeFace::MinusU => (v, n, -u, true),
            HemicubeFace::PlusV => (u, n, v, true),
            HemicubeFace::MinusV => (-u, n, -v, true),
        }
    }

    /// World-to-clip matrix of a face: clip = (x, y, near, distance), where
    /// a side face maps heights 0..1 above the receiver's plane to face
    /// coordinates -1..1, so only the upper half of its frustum is drawn.
    /// The face's square of coordinates -1..1 is then placed on the pixel
    /// rectangle `rect` (x, y, width, height) of its layer, under the
    /// `viewport` (x, y, width, height) that every layer shares; the
    /// scissor keeps the face (see [`AtlasLayout`]).
    pub(super) fn clip_from_world(
        &self,
        face: HemicubeFace,
        rect: [u32; 4],
        viewport: [f64; 4],
    ) -> DMat4 {
        let (right, up, forward, side) = self.face_axes(face);
        let vertical = if side { 2.0 * up - forward } else { up };
        let row = |axis: DVec3| DVec4::new(axis.x, axis.y, axis.z, -axis.dot(self.eye));
        let [x, y, w, h] = rect.map(|v| v as f64);
        let [vx, vy, width, height] = viewport;
        let (x, y) = (x - vx, y - vy);
        // NDC of the face's left, right, top and bottom edges (NDC y is up,
        // pixel rows go down).
        let (left, right_edge) = (2.0 * x / width - 1.0, 2.0 * (x + w) / width - 1.0);
        let (top, bottom) = (1.0 - 2.0 * y / height, 1.0 - 2.0 * (y + h) / height);
        let distance = row(forward);
        let rows = DMat4::from_cols(
            row(right) * (0.5 * (right_edge - left)) + distance * (0.5 * (right_edge + left)),
            row(vertical) * (0.5 * (top - bottom)) + distance * (0.5 * (top + bottom)),
            DVec4::new(0.0, 0.0, 0.0, self.near),
            row(forward),
        );
        rows.transpose()
    }
}

/// Outcode bits of a clip-space point: outside x>w, x<-w, y>w, y<-w, w<near.
pub(super) fn outcode(x: f64, y: f64, w: f64, near: f64) -> u8 {
    (x > w) as u8
        | ((x < -w) as u8) << 1
        | ((y > w) as u8) << 2
        | ((y < -w) as u8) << 3
        | ((w < near) as u8) << 4
}

/// Clip coordinates (x, y, w) of a point with frame coordinates
/// (a, b, c) = (u, v, n) . (p - eye) in face `face` (the order of
/// [`HemicubeFace::ALL`]), as [`HemicubeFrame::clip_from_world`] maps them
/// before placing the face in the atlas: a side face maps heights 0..1
/// above the receiver's plane to y = -1..1.
pub(super) fn face_clip(face: usize, p: DVec3) -> DVec3 {
    let (a, b, c) = (p.x, p.y, p.z);
    match face {
        0 => DVec3::new(-a, b, c),
        1 => DVec3::new(-b, 2.0 * c - a, a),
        2 => DVec3::new(b, 2.0 * c + a, -a),
        3 => DVec3::new(a, 2.0 * c - b, b),
        _ => DVec3::new(-a, 2.0 * c + b, -b),
    }
}

/// How far, in pixels, a pixel centre may lie outside a triangle and still
/// count as covered by [`covers_a_pixel_centre`]: far more than the
/// rasterizer's snapping of vertices (1/256 pixel on llvmpipe, finer on
/// GPUs) and the f32 rounding of the GPU's transform.
pub(super) const PIXEL_CENTRE_MARGIN: f64 = 1.0 / 16.0;

/// Pixel centres a triangle's box may hold for the exact test of
/// [`covers_a_pixel_centre`]; larger triangles are kept untested.
pub(super) const CENTRES_TESTED: i64 = 6;

/// The largest integer at most `v` (saturating), without a call into libm
/// on targets without a rounding instruction.
pub(super) fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t - 1
    } else {
        t
    }
}

/// Whether the triangle with clip coordinates `clip` (x, y, w; every w
/// positive) may cover a pixel centre of a face `size` = (width, height)
/// pixels across, where x/w and y/w run over -1..1. False only when no
/// centre lies within [`PIXEL_CENTRE_MARGIN`] of the triangle: then the
/// rasterizer writes nothing for it. Seen from afar, a finely tessellated
/// object (the teapot's 3520 triangles) is mostly such triangles.
pub(super) fn covers_a_pixel_centre(clip: &[DVec3; 3], size: (f64, f64)) -> bool {
    let m = PIXEL_CENTRE_MARGIN;
    let p = clip.map(|c| {
        glam::DVec2::new(
            (c.x / c.z + 1.0) * 0.5 * size.0,
            (c.y / c.z + 1.0) * 0.5 * size.1,
        )
    });
    let lo = p[0].min(p[1]).min(p[2]);
    let hi = p[0].max(p[1]).max(p[2]);
    // Centres k + 1/2 within the margin of the box, inside the face.
    let first = |v: f64| (-floor_i64(0.5 + m - v)).max(0);
    let last = |v: f64, extent: f64| floor_i64(v - 0.5 + m).min(extent as i64 - 1);
    let (x0, x1) = (first(lo.x), last(hi.x, size.0));
    let (y0, y1) = (first(lo.y), last(hi.y, size.1));
    if x0 > x1 || y0 > y1 {
        return false;
    }
    if (x1 - x0 + 1) * (y1 - y0 + 1) > CENTRES_TESTED {
        return true;
    }
    let area2 = (p[1] - p[0]).perp_dot(p[2] - p[0]);
    if area2 == 0.0 || !area2.is_finite() {
        return true;
    }
    let sign = area2.signum();
    let edges = [(p[0], p[1]), (p[1], p[2]), (p[2], p[0])];
    let reach = edges.map(|(s, e)| m * (e - s).length());
    for y in y0..=y1 {
        for x in x0..=x1 {
            let c = glam::DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            let inside = edges
                .iter()
                .zip(&reach)
                .all(|((s, e), r)| sign * (*e - *s).perp_dot(c - *s) >= -r);
            if inside {
                return true;
            }
        }
    }
    false
}

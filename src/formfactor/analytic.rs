//! Closed-form form factors: parallel directly opposed rectangles and
//! perpendicular rectangles with a common edge (Howell's catalogue, cases
//! C-11 and C-14), a point on the axis of a parallel disk, and Lambert's
//! differential-area-to-polygon formula (the contour integral behind the
//! CPU reference engine).
//!
//! They are pure functions of the geometry so that tests of both engines can
//! compute their own oracles for any size, and so that the CPU engine's
//! inner loop ([`point_to_polygon_in_front`]) is checked against the
//! catalogue values before it is trusted with whole scenes. A polygon that
//! reaches behind the receiving point's plane is first clipped to the half
//! space in front of it ([`clip_to_front_half_space`], Sutherland-Hodgman):
//! the part behind the plane is invisible to the point, and the contour
//! formula is only valid for a polygon wholly in front.

use glam::DVec3;
use std::f64::consts::PI;

/// The form factor between two parallel, directly opposed, equal
/// rectangles of sides `a` and `b` at distance `c` (Howell C-11). Returns
/// NaN unless all three are positive and finite.
pub fn parallel_rectangles(a: f64, b: f64, c: f64) -> f64 {
    if !(a > 0.0 && b > 0.0 && c > 0.0 && a.is_finite() && b.is_finite() && c.is_finite()) {
        return f64::NAN;
    }
    let x = a / c;
    let y = b / c;
    let (x2, y2) = (x * x, y * y);
    let log_term = (((1.0 + x2) * (1.0 + y2)) / (1.0 + x2 + y2)).sqrt().ln();
    let sy = (1.0 + y2).sqrt();
    let sx = (1.0 + x2).sqrt();
    2.0 / (PI * x * y)
        * (log_term + x * sy * (x / sy).atan() + y * sx * (y / sx).atan()
            - x * x.atan()
            - y * y.atan())
}

/// The form factor from a rectangle of width `w` to a perpendicular
/// rectangle of height `h` sharing an edge of length `l` with it (Howell
/// C-14); `w` and `h` are measured perpendicular to the common edge.
/// Returns NaN unless all three are positive and finite.
pub fn perpendicular_rectangles(w: f64, h: f64, l: f64) -> f64 {
    if !(w > 0.0 && h > 0.0 && l > 0.0 && w.is_finite() && h.is_finite() && l.is_finite()) {
        return f64::NAN;
    }
    let ww = w / l;
    let hh = h / l;
    let (w2, h2) = (ww * ww, hh * hh);
    let s = (w2 + h2).sqrt();
    let a = (1.0 + w2) * (1.0 + h2) / (1.0 + w2 + h2);
    let b = w2 * (1.0 + w2 + h2) / ((1.0 + w2) * (w2 + h2));
    let c = h2 * (1.0 + w2 + h2) / ((1.0 + h2) * (w2 + h2));
    // ln(a * b^(W^2) * c^(H^2)) written as a sum of logarithms, which
    // stays finite for large W or H where the powers would overflow.
    let log_term = a.ln() + w2 * b.ln() + h2 * c.ln();
    1.0 / (PI * ww)
        * (ww * (1.0 / ww).atan() + hh * (1.0 / hh).atan() - s * (1.0 / s).atan() + 0.25 * log_term)
}

/// The form factor from a differential area to a parallel coaxial disk of
/// radius `radius` at height `height` above it: R^2 / (R^2 + h^2).
pub fn point_to_coaxial_disk(radius: f64, height: f64) -> f64 {
    let r2 = radius * radius;
    r2 / (r2 + height * height)
}

/// Clips a planar polygon to the closed half space in front of the plane
/// through `x` with normal `n` (points p with n.(p - x) >= 0), by
/// Sutherland-Hodgman. The result keeps the vertex order; it is empty when
/// nothing lies strictly in front.
pub fn clip_to_front_half_space(x: DVec3, n: DVec3, vertices: &[DVec3]) -> Vec<DVec3> {
    let mut out = Vec::with_capacity(vertices.len() + 2);
    clip_into(x, n, vertices, &mut out);
    out
}

/// [`clip_to_front_half_space`] into a reused buffer (cleared first).
pub(crate) fn clip_into(x: DVec3, n: DVec3, vertices: &[DVec3], out: &mut Vec<DVec3>) {
    out.clear();
    let k = vertices.len();
    if k == 0 {
        return;
    }
    let mut any_in_front = false;
    for i in 0..k {
        let p = vertices[i];
        let q = vertices[(i + 1) % k];
        let dp = n.dot(p - x);
        let dq = n.dot(q - x);
        if dp >= 0.0 {
            out.push(p);
            any_in_front |= dp > 0.0;
        }
        if (dp >= 0.0) != (dq >= 0.0) {
            let t = dp / (dp - dq);
            out.push(p + (q - p) * t);
        }
    }
    if !any_in_front {
        out.clear();
    }
}

/// Lambert's form factor from a differential area at `x` with unit normal
/// `n` to a polygon with the given vertices (in order, either winding),
/// unoccluded: 1/(2 pi) |sum_i beta_i n.(R_i x R_i+1)/|R_i x R_i+1||. The
/// polygon is clipped to the half space in front of the point's plane
/// first, so a polygon partly behind the point contributes only its
/// visible part. A polygon seen from its back counts as well: skipping
/// back faces is the caller's choice.
pub fn point_to_polygon(x: DVec3, n: DVec3, vertices: &[DVec3]) -> f64 {
    let mut clipped = Vec::with_capacity(vertices.len() + 2);
    clip_into(x, n, vertices, &mut clipped);
    point_to_polygon_in_front(x, n, &clipped)
}

/// Lambert's formula for a polygon known to lie wholly in the closed half
/// space in front of the point (no clipping): the inner loop of the CPU
/// engine, which clips each sender once per receiver instead of once per
/// sample point.
pub fn point_to_polygon_in_front(x: DVec3, n: DVec3, vertices: &[DVec3]) -> f64 {
    let k = vertices.len();
    if k < 3 {
        return 0.0;
    }
    let mut sum = 0.0;
    let mut r_prev = vertices[k - 1] - x;
    for &v in vertices {
        let r = v - x;
        sum += edge_term(r_prev, r, n);
        r_prev = r;
    }
    (sum / (2.0 * PI)).abs()
}

/// beta * n.(a x b) / |a x b| for one edge, where beta is the angle between
/// a and b; zero when the point lies on the edge's line (the edge then
/// subtends no solid angle).
#[inline]
pub(crate) fn edge_term(a: DVec3, b: DVec3, n: DVec3) -> f64 {
    let c = a.cross(b);
    let length = c.length();
    if length <= 1e-300 {
        return 0.0;
    }
    let beta = length.atan2(a.dot(b));
    beta * n.dot(c) / length
}

/// [`point_to_polygon_in_front`] for a triangle, without a slice.
#[inline]
pub(crate) fn point_to_triangle_in_front(x: DVec3, n: DVec3, v: &[DVec3; 3]) -> f64 {
    let r0 = v[0] - x;
    let r1 = v[1] - x;
    let r2 = v[2] - x;
    let sum = edge_term(r0, r1, n) + edge_term(r1, r2, n) + edge_term(r2, r0, n);
    (sum / (2.0 * PI)).abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(actual: f64, expected: f64, tolerance: f64) {
        assert!(
            (actual - expected).abs() <= tolerance,
            "got {actual}, expected {expected} within {tolerance}"
        );
    }

    #[test]
    fn parallel_rectangles_match_the_table() {
        close(parallel_rectangles(1.0, 1.0, 1.0), 0.199825, 5e-7);
        close(parallel_rectangles(1.0, 1.0, 0.5), 0.415253, 5e-7);
        close(parallel_rectangles(1.0, 1.0, 2.0), 0.068590, 5e-7);
        close(parallel_rectangles(2.0, 1.0, 1.0), 0.285875, 5e-7);
        assert!(parallel_rectangles(0.0, 1.0, 1.0).is_nan());
        assert!(parallel_rectangles(1.0, 1.0, -1.0).is_nan());
    }

    #[test]
    fn perpendicular_rectangles_match_the_table_and_reciprocity() {
        close(perpendicular_rectangles(1.0, 1.0, 1.0), 0.200044, 5e-7);
        close(perpendicular_rectangles(1.0, 2.0, 1.0), 0.232853, 5e-7);
        close(perpendicular_rectangles(2.0, 1.0, 1.0), 0.116426, 5e-7);
        close(perpendicular_rectangles(0.5, 0.5, 1.0), 0.240636, 5e-7);
        // A_w F_wh = A_h F_hw for any sizes.
        let (w, h, l) = (0.7, 1.9, 1.3);
        close(
            w * l * perpendicular_rectangles(w, h, l),
            h * l * perpendicular_rectangles(h, w, l),
            1e-12,
        );
        assert!(perpendicular_rectangles(1.0, f64::NAN, 1.0).is_nan());
    }

    #[test]
    fn unit_cube_row_sums_to_one() {
        let sum =
            parallel_rectangles(1.0, 1.0, 1.0) + 4.0 * perpendicular_rectangles(1.0, 1.0, 1.0);
        close(sum, 1.0, 1e-12);
    }

    fn square(centre: DVec3, side: f64) -> Vec<DVec3> {
        let h = side / 2.0;
        vec![
            centre + DVec3::new(-h, -h, 0.0),
            centre + DVec3::new(h, -h, 0.0),
            centre + DVec3::new(h, h, 0.0),
            centre + DVec3::new(-h, h, 0.0),
        ]
    }

    #[test]
    fn point_to_square_matches_the_table_in_either_winding() {
        let unit = square(DVec3::Z, 1.0);
        close(
            point_to_polygon(DVec3::ZERO, DVec3::Z, &unit),
            0.239456,
            5e-7,
        );
        let reversed: Vec<DVec3> = unit.iter().rev().copied().collect();
        close(
            point_to_polygon(DVec3::ZERO, DVec3::Z, &reversed),
            0.239456,
            5e-7,
        );
        close(
            point_to_polygon(DVec3::ZERO, DVec3::Z, &square(DVec3::Z, 2.0)),
            0.554126,
            5e-7,
        );
    }

    #[test]
    fn point_to_polygon_approaches_the_disk_formula() {
        for &(radius, height) in &[(1.0, 1.0), (0.5, 2.0), (3.0, 0.25)] {
            let n = 4096;
            let disk: Vec<DVec3> = (0..n)
                .map(|k| {
                    let phi = 2.0 * PI * k as f64 / n as f64;
                    DVec3::new(radius * phi.cos(), radius * phi.sin(), height)
                })
                .collect();
            // An inscribed n-gon misses a fraction of order (2 pi / n)^2 of
            // the disk.
            let expected = point_to_coaxial_disk(radius, height);
            close(
                point_to_polygon(DVec3::ZERO, DVec3::Z, &disk),
                expected,
                1e-5,
            );
        }
        close(point_to_coaxial_disk(1.0, 1.0), 0.5, 1e-15);
    }

    #[test]
    fn a_polygon_behind_the_point_contributes_nothing() {
        let below = square(-DVec3::Z, 1.0);
        assert_eq!(point_to_polygon(DVec3::ZERO, DVec3::Z, &below), 0.0);
        // Lying in the point's plane: no projected solid angle.
        let in_plane = square(DVec3::new(2.0, 0.0, 0.0), 1.0);
        assert_eq!(point_to_polygon(DVec3::ZERO, DVec3::Z, &in_plane), 0.0);
    }

    #[test]
    fn a_polygon_straddling_the_plane_is_clipped() {
        // A vertical square x = 1, y in [-1, 1], z in [-1, 1]: only its
        // upper half (z >= 0) is visible from the origin facing +z, and
        // that half is the perpendicular-rectangle configuration seen from
        // a point: compare with the half built directly.
        let straddling = vec![
            DVec3::new(1.0, -1.0, -1.0),
            DVec3::new(1.0, 1.0, -1.0),
            DVec3::new(1.0, 1.0, 1.0),
            DVec3::new(1.0, -1.0, 1.0),
        ];
        let upper_half = vec![
            DVec3::new(1.0, -1.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(1.0, 1.0, 1.0),
            DVec3::new(1.0, -1.0, 1.0),
        ];
        let clipped = clip_to_front_half_space(DVec3::ZERO, DVec3::Z, &straddling);
        assert_eq!(clipped.len(), 4);
        let f = point_to_polygon(DVec3::ZERO, DVec3::Z, &straddling);
        close(
            f,
            point_to_polygon_in_front(DVec3::ZERO, DVec3::Z, &upper_half),
            1e-14,
        );
        assert!(f > 0.0);
        // The unclipped contour would cancel the two halves to zero.
        close(
            point_to_polygon_in_front(DVec3::ZERO, DVec3::Z, &straddling),
            0.0,
            1e-14,
        );
        // Unit hemisphere check by symmetry: four such walls around the
        // point plus an infinitely far ceiling cover the hemisphere; with a
        // closed box of half-size 1 and height 1 the parts sum to one.
        let ceiling = square(DVec3::Z, 2.0);
        let mut total = point_to_polygon(DVec3::ZERO, DVec3::Z, &ceiling);
        for quarter in 0..4 {
            let angle = quarter as f64 * PI / 2.0;
            let rotate = |p: DVec3| {
                DVec3::new(
                    p.x * angle.cos() - p.y * angle.sin(),
                    p.x * angle.sin() + p.y * angle.cos(),
                    p.z,
                )
            };
            let wall: Vec<DVec3> = straddling.iter().map(|&p| rotate(p)).collect();
            total += point_to_polygon(DVec3::ZERO, DVec3::Z, &wall);
        }
        close(total, 1.0, 1e-12);
    }

    #[test]
    fn the_triangle_kernel_matches_the_polygon_form() {
        let tri = [
            DVec3::new(0.2, -0.3, 1.0),
            DVec3::new(1.1, 0.4, 0.7),
            DVec3::new(-0.4, 0.9, 1.5),
        ];
        let n = DVec3::new(0.1, 0.2, 1.0).normalize();
        let x = DVec3::new(0.05, 0.02, 0.0);
        close(
            point_to_triangle_in_front(x, n, &tri),
            point_to_polygon(x, n, &tri),
            1e-15,
        );
    }
}

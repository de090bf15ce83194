//! Exact visibility from a point for the CPU reference engine: the part of
//! a sending polygon that no occluding triangle hides, found by polygon
//! clipping instead of sampling it with rays.
//!
//! The factor from a point to a polygon depends only on the cone of
//! directions the polygon fills, so an occluder can be replaced by its
//! shadow: its part between the point and the sender's plane, projected
//! from the point onto that plane. The visible part of the sender is the
//! sender minus the union of the shadows, kept as a list of convex pieces
//! (a convex piece minus a convex shadow is cut, edge by edge of the
//! shadow, into the convex parts outside it), and its factor is the sum of
//! Lambert's formula over the pieces. Sixteen rays per point gave every
//! point a visible fraction in steps of 1/16, and rows of closed rooms with
//! occluders summed to 0.97..1.04; clipping leaves only the error of the
//! quadrature over the receiver.

use crate::formfactor::analytic::{clip_into, point_to_polygon_in_front};
use glam::DVec3;

/// The most convex pieces a sender is cut into; past it the caller falls
/// back to sampling (a sender behind a fine lattice of occluders).
pub(crate) const MAX_PIECES: usize = 512;

/// Scratch buffers reused across calls.
#[derive(Default)]
pub(crate) struct ShadowScratch {
    pieces: Vec<Vec<DVec3>>,
    next: Vec<Vec<DVec3>>,
    shadow: Vec<DVec3>,
    clipped: Vec<DVec3>,
    rest: Vec<DVec3>,
    part: Vec<DVec3>,
}

/// The factor from `x` (unit normal `receiver_normal`) to the part of the
/// convex polygon `sender` that none of `occluders` hides, or `None` when
/// the visible part needs more than [`MAX_PIECES`] pieces. `sender` lies in
/// the plane through `sender_point` with unit normal `sender_normal`, in
/// the closed half space in front of `x`'s plane, and `x` in front of the
/// sender's plane; a piece of the sender seen from behind delivers nothing.
pub(crate) fn visible_factor(
    x: DVec3,
    receiver_normal: DVec3,
    sender: &[DVec3],
    sender_normal: DVec3,
    sender_point: DVec3,
    occluders: &[[DVec3; 3]],
    scratch: &mut ShadowScratch,
) -> Option<f64> {
    let height = sender_normal.dot(x - sender_point);
    if height <= 0.0 || sender.len() < 3 {
        return Some(0.0);
    }
    let ShadowScratch {
        pieces,
        next,
        shadow,
        clipped,
        rest,
        part,
    } = scratch;
    pieces.clear();
    pieces.push(sender.to_vec());
    // The sides of the pyramid from x over the sender: a triangle wholly
    // outside one of them casts no shadow on the sender.
    let k = sender.len();
    let centre = sender.iter().sum::<DVec3>() / k as f64;
    let mut sides = [DVec3::ZERO; 8];
    let side_count = k.min(sides.len());
    for (i, side) in sides.iter_mut().enumerate().take(side_count) {
        let c = (sender[i] - x).cross(sender[(i + 1) % k] - x);
        *side = c * c.dot(centre - x).signum();
    }
    for triangle in occluders {
        let outside = sides[..side_count]
            .iter()
            .any(|side| triangle.iter().all(|&v| side.dot(v - x) < 0.0));
        if outside {
            continue;
        }
        if !shadow_of(
            x,
            height,
            sender_normal,
            sender_point,
            triangle,
            clipped,
            shadow,
        ) {
            continue;
        }
        next.clear();
        for piece in pieces.drain(..) {
            subtract(&piece, shadow, sender_normal, next, rest, part);
        }
        std::mem::swap(pieces, next);
        if pieces.is_empty() {
            return Some(0.0);
        }
        if pieces.len() > MAX_PIECES {
            return None;
        }
    }
    Some(
        pieces
            .iter()
            .map(|p| point_to_polygon_in_front(x, receiver_normal, p))
            .sum(),
    )
}

/// The shadow of `triangle` on the sender's plane seen from `x` (at
/// `height` above it), wound counter-clockwise about `normal`, into
/// `shadow`; false when no part of the triangle lies strictly between `x`
/// and the plane, or its shadow has no area.
fn shadow_of(
    x: DVec3,
    height: f64,
    normal: DVec3,
    plane_point: DVec3,
    triangle: &[DVec3; 3],
    clipped: &mut Vec<DVec3>,
    shadow: &mut Vec<DVec3>,
) -> bool {
    // In front of the sender's plane...
    clip_into(plane_point, normal, triangle, shadow);
    if shadow.len() < 3 {
        return false;
    }
    // ...and nearer to it than x (a hair short of x, whose own plane
    // projects to infinity).
    let limit = x - normal * (height * 1e-9);
    clip_into(limit, -normal, shadow, clipped);
    if clipped.len() < 3 {
        return false;
    }
    shadow.clear();
    for &p in clipped.iter() {
        let h = normal.dot(p - plane_point);
        shadow.push(x + (p - x) * (height / (height - h)));
    }
    let mut area = DVec3::ZERO;
    for k in 0..shadow.len() {
        area += shadow[k].cross(shadow[(k + 1) % shadow.len()]);
    }
    let signed = area.dot(normal);
    if signed.abs() <= 1e-300 || !signed.is_finite() {
        return false;
    }
    if signed < 0.0 {
        shadow.reverse();
    }
    true
}

/// Appends to `out` the convex parts of `piece` outside the convex polygon
/// `shadow` (counter-clockwise about `normal`, in the same plane).
fn subtract(
    piece: &[DVec3],
    shadow: &[DVec3],
    normal: DVec3,
    out: &mut Vec<Vec<DVec3>>,
    rest: &mut Vec<DVec3>,
    part: &mut Vec<DVec3>,
) {
    if disjoint(piece, shadow, normal) {
        // Clipping by the shadow's edges would cut the piece for nothing.
        out.push(piece.to_vec());
        return;
    }
    rest.clear();
    rest.extend_from_slice(piece);
    for k in 0..shadow.len() {
        let a = shadow[k];
        let b = shadow[(k + 1) % shadow.len()];
        let outward = (b - a).cross(normal);
        if outward == DVec3::ZERO {
            continue;
        }
        clip_into(a, outward, rest, part);
        if part.len() >= 3 {
            if part == rest {
                // Wholly outside this edge: what is left misses the shadow.
                out.push(part.clone());
                return;
            }
            out.push(part.clone());
        }
        clip_into(a, -outward, rest, part);
        std::mem::swap(rest, part);
        if rest.len() < 3 {
            return;
        }
    }
    // What is left lies inside every edge: in the shadow.
}

/// Whether the convex polygons `a` and `b` (in one plane with unit normal
/// `normal`, `b` counter-clockwise about it, `a` either way) share no
/// area: an edge of either has the other wholly on its outer side (the
/// separating axis theorem in the plane). `a`'s edges separate nothing
/// when it has no area (its winding is then unknown), and such a piece is
/// cut as before.
fn disjoint(a: &[DVec3], b: &[DVec3], normal: DVec3) -> bool {
    let separates = |polygon: &[DVec3], other: &[DVec3], sign: f64| {
        let size = (1..polygon.len())
            .map(|k| polygon[k].distance_squared(polygon[0]))
            .fold(0.0, f64::max);
        (0..polygon.len()).any(|k| {
            let p = polygon[k];
            let edge = polygon[(k + 1) % polygon.len()] - p;
            // Clipping leaves repeated vertices and, by rounding, edges a
            // few ulps long that double back along their neighbour: no
            // such edge may separate (skipping one only keeps a piece that
            // is then cut as before).
            if edge.length_squared() <= 1e-18 * size {
                return false;
            }
            let outward = edge.cross(normal) * sign;
            other.iter().all(|&v| outward.dot(v - p) >= 0.0)
        })
    };
    let winding = |polygon: &[DVec3]| {
        let mut area = DVec3::ZERO;
        for k in 0..polygon.len() {
            area += polygon[k].cross(polygon[(k + 1) % polygon.len()]);
        }
        area.dot(normal).signum()
    };
    separates(b, a, 1.0) || {
        let sign = winding(a);
        sign != 0.0 && separates(a, b, sign)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formfactor::analytic::point_to_polygon;

    /// The visible factor from the origin (normal +y) to `sender` on the
    /// plane y = 1 (facing down) past `occluders`.
    fn seen(sender: &[DVec3], occluders: &[[DVec3; 3]]) -> f64 {
        let mut scratch = ShadowScratch::default();
        visible_factor(
            DVec3::ZERO,
            DVec3::Y,
            sender,
            -DVec3::Y,
            sender[0],
            occluders,
            &mut scratch,
        )
        .unwrap()
    }

    fn square(y: f64, half: f64, facing_down: bool) -> Vec<DVec3> {
        let mut s = vec![
            DVec3::new(-half, y, -half),
            DVec3::new(half, y, -half),
            DVec3::new(half, y, half),
            DVec3::new(-half, y, half),
        ];
        if facing_down {
            s.reverse();
        }
        s
    }

    #[test]
    fn an_occluder_halfway_hides_the_part_it_covers() {
        // A point under a unit square at height 1; a square of half its
        // size halfway up, centred: it hides exactly the middle quarter
        // of the cone, whose factor is the factor of a square of side 1/2
        // at height 1.
        let x = DVec3::ZERO;
        let n = DVec3::Y;
        let sender = square(1.0, 0.5, true);
        let blocker = square(0.5, 0.125, true);
        let occluders = [
            [blocker[0], blocker[1], blocker[2]],
            [blocker[0], blocker[2], blocker[3]],
        ];
        let visible = seen(&sender, &occluders);
        let whole = point_to_polygon(x, n, &sender);
        let hidden = point_to_polygon(x, n, &square(1.0, 0.25, true));
        assert!(
            (visible - (whole - hidden)).abs() < 1e-12,
            "{visible} vs {}",
            whole - hidden
        );
    }

    #[test]
    fn occluders_behind_the_sender_or_the_point_hide_nothing() {
        let x = DVec3::ZERO;
        let sender = square(1.0, 0.5, true);
        let above = square(2.0, 1.0, true);
        let below = square(-0.5, 1.0, true);
        let occluders = [
            [above[0], above[1], above[2]],
            [below[0], below[1], below[2]],
        ];
        let visible = seen(&sender, &occluders);
        let whole = point_to_polygon(x, DVec3::Y, &sender);
        assert!((visible - whole).abs() < 1e-12);
    }

    #[test]
    fn disjoint_pieces_are_told_apart_from_touching_and_overlapping_ones() {
        let normal = DVec3::X;
        // Points of the plane x = 0 by (y, z); counter-clockwise about +x.
        let p = |y: f64, z: f64| DVec3::new(0.0, y, z);
        let unit = [p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(0.0, 1.0)];
        let shifted = |dy: f64, dz: f64| unit.map(|v| v + DVec3::new(0.0, dy, dz));
        assert!(disjoint(&shifted(2.0, 0.0), &unit, normal), "apart");
        assert!(
            disjoint(&shifted(1.0, 0.0), &unit, normal),
            "sharing an edge"
        );
        assert!(!disjoint(&shifted(0.5, 0.5), &unit, normal), "overlapping");
        let mut reversed = shifted(2.0, 0.0);
        reversed.reverse();
        assert!(disjoint(&reversed, &unit, normal), "either winding");
        reversed = shifted(0.5, 0.5);
        reversed.reverse();
        assert!(!disjoint(&reversed, &unit, normal), "either winding");
        // A piece as clipping left it (room for a shadow found in the
        // closed cube with a box): its last edge is a few ulps long and
        // doubles back along the edge before it, so its outward side
        // faces inward; it must not separate the overlapping shadow.
        let piece = [
            p(1.0, 0.49999999999999994),
            p(0.8214285714285714, 0.32142857142857134),
            p(0.8214285714285714, 0.25),
            p(1.0, 0.25),
            p(1.0, 0.5),
        ];
        let shadow = [
            p(0.6250000000000001, 0.125),
            p(1.0, 0.125),
            p(1.0, 0.49999999999999994),
        ];
        assert!(!disjoint(&piece, &shadow, normal));
        // A piece with no area across the square separates nothing by
        // its own edges (with no winding, their outer side is unknown).
        let flat = [p(-1.0, 0.5), p(0.5, 0.5), p(2.0, 0.5)];
        assert!(!disjoint(&flat, &unit, normal));
    }

    #[test]
    fn overlapping_shadows_are_subtracted_once() {
        // Two blockers that overlap in projection hide their union.
        let sender = square(1.0, 0.5, true);
        let a = [
            DVec3::new(-0.25, 0.5, -0.25),
            DVec3::new(0.25, 0.5, -0.25),
            DVec3::new(0.25, 0.5, 0.25),
        ];
        // The same triangle a little lower: the same shadow, larger.
        let b = a.map(|p| p * 0.9);
        let both = seen(&sender, &[a, b]);
        let only_b = seen(&sender, &[b]);
        assert!((both - only_b).abs() < 1e-12, "{both} vs {only_b}");
        // A blocker covering the whole cone hides everything.
        let big = square(0.5, 1.0, true);
        let cover = [[big[0], big[1], big[2]], [big[0], big[2], big[3]]];
        let none = seen(&sender, &cover);
        assert_eq!(none, 0.0);
    }
}

//! Segment occlusion against a set of triangles: is the open segment
//! between two points free of every triangle but two named ones? The CPU
//! reference engine asks it for visibility between a point on the receiving
//! patch and one on the sending patch; [`super::exposure`] asks it whether
//! a patch is pressed against another surface.
//!
//! The hierarchy is built by the `bvh` crate (SAH, over padded patch
//! boxes, in f64 so that rays between nearly touching patches keep their
//! precision); the query walks the crate's public node list itself with a
//! growable stack and stops at the first hit, because the crate's own
//! iterator has a fixed 32-entry stack and no any-hit early exit. The
//! triangle test is Moller-Trumbore without back-face culling: a back face
//! occludes like a front face.

use bvh::aabb::{Aabb, Bounded, IntersectsAabb};
use bvh::bounding_hierarchy::BHShape;
use bvh::bvh::{Bvh, BvhNode};
use glam::DVec3;
use nalgebra::Point3;
use std::ops::ControlFlow;

/// One patch as a BVH leaf.
struct OccluderShape {
    /// The patch's index in the mesh.
    patch: u32,
    /// Its box, padded so that flat patches have volume.
    aabb: Aabb<f64, 3>,
    /// The node the BVH stored it in.
    node_index: usize,
}

impl Bounded<f64, 3> for OccluderShape {
    fn aabb(&self) -> Aabb<f64, 3> {
        self.aabb
    }
}

impl BHShape<f64, 3> for OccluderShape {
    fn set_bh_node_index(&mut self, index: usize) {
        self.node_index = index;
    }

    fn bh_node_index(&self) -> usize {
        self.node_index
    }
}

/// A segment origin + t * delta for t in [0, 1], as an AABB query.
struct SegmentQuery {
    origin: DVec3,
    delta: DVec3,
    inverse: DVec3,
}

impl SegmentQuery {
    fn new(origin: DVec3, end: DVec3) -> SegmentQuery {
        let delta = end - origin;
        SegmentQuery {
            origin,
            delta,
            inverse: DVec3::ONE / delta,
        }
    }
}

impl IntersectsAabb<f64, 3> for SegmentQuery {
    fn intersects_aabb(&self, aabb: &Aabb<f64, 3>) -> bool {
        let mut t_min: f64 = 0.0;
        let mut t_max: f64 = 1.0;
        for axis in 0..3 {
            let o = self.origin[axis];
            let lo = aabb.min[axis];
            let hi = aabb.max[axis];
            if self.delta[axis] == 0.0 {
                if o < lo || o > hi {
                    return false;
                }
                continue;
            }
            let inv = self.inverse[axis];
            let t1 = (lo - o) * inv;
            let t2 = (hi - o) * inv;
            t_min = t_min.max(t1.min(t2));
            t_max = t_max.min(t1.max(t2));
            if t_min > t_max {
                return false;
            }
        }
        true
    }
}

/// Every patch of a mesh in a bounding volume hierarchy, for segment
/// occlusion queries.
pub(crate) struct Occluders {
    bvh: Bvh<f64, 3>,
    shapes: Vec<OccluderShape>,
    triangles: Vec<[DVec3; 3]>,
    /// Per node of `bvh`, the plane its triangles all lie in, when they do
    /// ([`Occluders::with_planes`]; empty until then).
    planes: Vec<Option<NodePlane>>,
}

/// The plane a node's triangles all lie in: its unit normal and offset
/// (`normal . v = offset` on it), and the farthest any of their corners
/// may lie from it (a bound, rounding included).
#[derive(Clone, Copy, Debug, PartialEq)]
struct NodePlane {
    normal: DVec3,
    offset: f64,
    thickness: f64,
}

/// Normals of two nodes' planes closer than this (as unit vectors) are
/// merged into their parent's plane; farther, the parent has none.
const SAME_PLANE_NORMAL: f64 = 1e-9;

impl NodePlane {
    /// The plane of triangle `t`, `None` for a degenerate one.
    fn of_triangle(t: &[DVec3; 3]) -> Option<NodePlane> {
        let normal = (t[1] - t[0]).cross(t[2] - t[0]).try_normalize()?;
        let offset = normal.dot(t[0]);
        let thickness = t
            .iter()
            .map(|v| (normal.dot(*v) - offset).abs())
            .fold(0.0, f64::max);
        Some(NodePlane {
            normal,
            offset,
            thickness,
        })
    }

    /// The plane facing the way `towards` does (the same plane).
    fn facing(self, towards: DVec3) -> NodePlane {
        if self.normal.dot(towards) < 0.0 {
            NodePlane {
                normal: -self.normal,
                offset: -self.offset,
                ..self
            }
        } else {
            self
        }
    }

    /// The plane of a node whose children lie in `self` and in `other`
    /// (`other`'s corners inside the box `other_box`), when the two are
    /// one plane.
    fn merge(self, other: NodePlane, other_box: &Aabb<f64, 3>) -> Option<NodePlane> {
        let other = other.facing(self.normal);
        let dn = self.normal - other.normal;
        if dn.length() > SAME_PLANE_NORMAL {
            return None;
        }
        // |n . v - d| <= |n' . v - d'| + |(n - n') . v - (d - d')|, the
        // second a linear function of v, largest at a corner of the box.
        let dd = self.offset - other.offset;
        let (mut top, mut bottom) = (-dd, -dd);
        for k in 0..3 {
            let (a, b) = (dn[k] * other_box.min[k], dn[k] * other_box.max[k]);
            top += a.max(b);
            bottom += a.min(b);
        }
        let thickness = self
            .thickness
            .max(other.thickness + top.abs().max(bottom.abs()));
        Some(NodePlane { thickness, ..self })
    }

    /// The most any corner in `aabb` on this plane rises over the plane
    /// through `point` of unit normal `normal` (a bound).
    fn highest_over(self, aabb: &Aabb<f64, 3>, (normal, point): (DVec3, DVec3)) -> f64 {
        let own = self.facing(normal);
        // h(v) = n . (v - p) = (own.n . v - own.d) + (own.d - own.n . p)
        //        + (n - own.n) . (v - p), the last largest at a corner.
        let dn = normal - own.normal;
        let mut tilt = 0.0;
        for k in 0..3 {
            let (a, b) = (
                dn[k] * (aabb.min[k] - point[k]),
                dn[k] * (aabb.max[k] - point[k]),
            );
            tilt += a.max(b);
        }
        own.thickness + (own.offset - own.normal.dot(point)) + tilt
    }
}

/// The bytes an [`Occluders`] holds per triangle: the triangle, its leaf
/// shape, two hierarchy nodes (a tree of n leaves has 2n - 1) and the
/// builder's two index lists. The memory guard counts it for every
/// hierarchy an engine builds over the patches.
pub(crate) const OCCLUDER_BYTES_PER_TRIANGLE: usize = std::mem::size_of::<[DVec3; 3]>()
    + std::mem::size_of::<OccluderShape>()
    + 2 * std::mem::size_of::<BvhNode<f64, 3>>()
    + 2 * std::mem::size_of::<usize>();

/// Segment parameters closer than this to either end do not block: the
/// ends lie on the receiving and sending patches themselves.
const END_CLEARANCE: f64 = 1e-7;

impl Occluders {
    /// Builds the hierarchy over `triangles` (indexed by patch id); `extent`
    /// is the scene's size, which sets the box padding.
    pub(crate) fn new(triangles: Vec<[DVec3; 3]>, extent: f64) -> Occluders {
        let pad = (extent * 1e-9).max(1e-300);
        let mut shapes: Vec<OccluderShape> = triangles
            .iter()
            .enumerate()
            .map(|(index, t)| {
                let lo = t[0].min(t[1]).min(t[2]) - DVec3::splat(pad);
                let hi = t[0].max(t[1]).max(t[2]) + DVec3::splat(pad);
                OccluderShape {
                    patch: index as u32,
                    aabb: Aabb::with_bounds(
                        Point3::new(lo.x, lo.y, lo.z),
                        Point3::new(hi.x, hi.y, hi.z),
                    ),
                    node_index: 0,
                }
            })
            .collect();
        let bvh = if shapes.is_empty() {
            Bvh { nodes: Vec::new() }
        } else {
            Bvh::build(&mut shapes)
        };
        Occluders {
            bvh,
            shapes,
            triangles,
            planes: Vec::new(),
        }
    }

    /// The same hierarchy with the plane of every node whose triangles lie
    /// in one (a fan in any plane, a wall cut into slivers), so that
    /// [`Occluders::overlapping_in_slab`] and [`Occluders::blocked`] skip a
    /// node lying in the query's plane, or on one side of its segment,
    /// whatever its box. One pass, children before parents.
    pub(crate) fn with_planes(mut self) -> Occluders {
        let nodes = &self.bvh.nodes;
        let mut planes: Vec<Option<NodePlane>> = vec![None; nodes.len()];
        // Post-order with an explicit stack: (node, children done).
        let mut stack = vec![(0usize, false)];
        if nodes.is_empty() {
            stack.clear();
        }
        while let Some((node, done)) = stack.pop() {
            match &nodes[node] {
                BvhNode::Leaf { shape_index, .. } => {
                    let patch = self.shapes[*shape_index].patch as usize;
                    planes[node] = NodePlane::of_triangle(&self.triangles[patch]);
                }
                BvhNode::Node {
                    child_l_index,
                    child_r_index,
                    child_r_aabb,
                    ..
                } => {
                    if done {
                        planes[node] = match (planes[*child_l_index], planes[*child_r_index]) {
                            (Some(l), Some(r)) => l.merge(r, child_r_aabb),
                            _ => None,
                        };
                    } else {
                        stack.push((node, true));
                        stack.push((*child_l_index, false));
                        stack.push((*child_r_index, false));
                    }
                }
            }
        }
        self.planes = planes;
        self
    }

    /// True when some patch other than `skip_a` and `skip_b` crosses the
    /// open segment from `from` to `to`. `stack` is scratch space.
    pub(crate) fn blocked(
        &self,
        from: DVec3,
        to: DVec3,
        skip_a: u32,
        skip_b: u32,
        stack: &mut Vec<usize>,
    ) -> bool {
        let query = SegmentQuery::new(from, to);
        let hits = |patch: u32| {
            if patch != skip_a
                && patch != skip_b
                && segment_hits_triangle(&query, &self.triangles[patch as usize])
            {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        };
        // The engines' hierarchies keep no planes: their segment queries
        // (the CPU engine's visibility rays) pay for none.
        if self.planes.is_empty() {
            return self.walk(stack, |aabb| query.intersects_aabb(aabb), hits);
        }
        // A node lying in one plane is missed when the part of the segment
        // that may block (past the end clearances) stays on one side of it,
        // whatever its box: a short segment along a fan's normal meets the
        // boxes of most slivers of a fan tilted out of the axes.
        let ends = [
            query.origin + query.delta * END_CLEARANCE,
            query.origin + query.delta * (1.0 - END_CLEARANCE),
        ];
        let margin = 1e-9 * query.delta.length();
        let misses = |node: usize| {
            self.planes[node].is_some_and(|p| {
                let [a, b] = ends.map(|e| p.normal.dot(e) - p.offset);
                let w = p.thickness + margin;
                (a > w && b > w) || (a < -w && b < -w)
            })
        };
        if misses(0) {
            return false;
        }
        self.walk_indexed(
            stack,
            |node, aabb| query.intersects_aabb(aabb) && !misses(node),
            hits,
        )
    }

    /// Walks the hierarchy into every node whose box `enter` accepts and
    /// calls `leaf` with each patch reached, until `leaf` breaks; true when
    /// it broke. Walks the crate's node list with a growable stack
    /// (`stack`, scratch space): the crate's iterator has a fixed 32-entry
    /// stack and no early exit.
    fn walk(
        &self,
        stack: &mut Vec<usize>,
        enter: impl Fn(&Aabb<f64, 3>) -> bool,
        leaf: impl FnMut(u32) -> ControlFlow<()>,
    ) -> bool {
        self.walk_indexed(stack, |_, aabb| enter(aabb), leaf)
    }

    /// [`Occluders::walk`] with the node's index handed to `enter` too.
    fn walk_indexed(
        &self,
        stack: &mut Vec<usize>,
        enter: impl Fn(usize, &Aabb<f64, 3>) -> bool,
        mut leaf: impl FnMut(u32) -> ControlFlow<()>,
    ) -> bool {
        if self.bvh.nodes.is_empty() {
            return false;
        }
        stack.clear();
        stack.push(0);
        while let Some(node) = stack.pop() {
            match &self.bvh.nodes[node] {
                BvhNode::Leaf { shape_index, .. } => {
                    let shape = &self.shapes[*shape_index];
                    if enter(node, &shape.aabb) && leaf(shape.patch).is_break() {
                        return true;
                    }
                }
                BvhNode::Node {
                    child_l_index,
                    child_l_aabb,
                    child_r_index,
                    child_r_aabb,
                    ..
                } => {
                    if enter(*child_l_index, child_l_aabb) {
                        stack.push(*child_l_index);
                    }
                    if enter(*child_r_index, child_r_aabb) {
                        stack.push(*child_r_index);
                    }
                }
            }
        }
        false
    }
}

/// Whether `aabb` overlaps the box `lo..hi` and reaches above `above` and
/// down to `at_most` in height over the plane through `point` of unit
/// normal `normal` ([`Occluders::overlapping_in_slab`]).
fn box_meets_slab(
    aabb: &Aabb<f64, 3>,
    (lo, hi): (DVec3, DVec3),
    (normal, point): (DVec3, DVec3),
    (above, at_most): (f64, f64),
) -> bool {
    if !(0..3).all(|k| aabb.min[k] <= hi[k] && aabb.max[k] >= lo[k]) {
        return false;
    }
    // The box's highest and lowest corners over the plane.
    let (mut top, mut bottom) = (0.0, 0.0);
    for k in 0..3 {
        let (a, b) = (
            normal[k] * (aabb.min[k] - point[k]),
            normal[k] * (aabb.max[k] - point[k]),
        );
        top += a.max(b);
        bottom += a.min(b);
    }
    top > above && bottom <= at_most
}

/// Two patches and the space between them: the triangles that may come
/// between them are those (but the two) whose box overlaps the pair's box
/// `lo..hi` with positive volume (shrunk by `tol`) and that reach in front
/// of both patches' planes `(normal, point)` by more than `tol`. Every
/// segment between the two runs inside the pair's convex hull and in front
/// of both planes, so no such triangle proves the pair fully visible.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PairSpace {
    pub(crate) lo: DVec3,
    pub(crate) hi: DVec3,
    pub(crate) planes: [(DVec3, DVec3); 2],
    pub(crate) pair: [u32; 2],
    pub(crate) tol: f64,
}

impl Occluders {
    /// Calls `found` with every triangle that may come between the pair
    /// (see [`PairSpace`]) until `found` breaks; true when it broke.
    fn for_each_between(
        &self,
        space: &PairSpace,
        stack: &mut Vec<usize>,
        mut found: impl FnMut(u32) -> ControlFlow<()>,
    ) -> bool {
        let PairSpace {
            lo,
            hi,
            planes,
            pair,
            tol,
        } = *space;
        let (lo, hi) = (lo + DVec3::splat(tol), hi - DVec3::splat(tol));
        let overlaps =
            |aabb: &Aabb<f64, 3>| (0..3).all(|k| aabb.min[k] < hi[k] && aabb.max[k] > lo[k]);
        self.walk(stack, overlaps, |patch| {
            if pair.contains(&patch) {
                return ControlFlow::Continue(());
            }
            let t = &self.triangles[patch as usize];
            let in_front = |(n, p): (DVec3, DVec3)| t.iter().any(|&v| n.dot(v - p) > tol);
            if in_front(planes[0]) && in_front(planes[1]) {
                found(patch)
            } else {
                ControlFlow::Continue(())
            }
        })
    }

    /// Every triangle that may come between the pair, into `out` (cleared
    /// first, sorted).
    pub(crate) fn collect_between(
        &self,
        space: &PairSpace,
        stack: &mut Vec<usize>,
        out: &mut Vec<u32>,
    ) {
        out.clear();
        self.for_each_between(space, stack, |t| {
            out.push(t);
            ControlFlow::Continue(())
        });
        out.sort_unstable();
    }

    /// True when some triangle may come between the pair; false proves the
    /// pair fully visible without casting a ray.
    pub(crate) fn may_block(&self, space: &PairSpace, stack: &mut Vec<usize>) -> bool {
        self.for_each_between(space, stack, |_| ControlFlow::Break(()))
    }

    /// Every triangle whose padded box overlaps the box `lo..hi`, into
    /// `out` (cleared first, sorted).
    pub(crate) fn overlapping(
        &self,
        lo: DVec3,
        hi: DVec3,
        stack: &mut Vec<usize>,
        out: &mut Vec<u32>,
    ) {
        out.clear();
        let overlaps =
            |aabb: &Aabb<f64, 3>| (0..3).all(|k| aabb.min[k] <= hi[k] && aabb.max[k] >= lo[k]);
        self.walk(stack, overlaps, |patch| {
            out.push(patch);
            ControlFlow::Continue(())
        });
        out.sort_unstable();
    }

    /// Every triangle whose padded box overlaps the box `lo..hi` and
    /// reaches above `above` and down to `at_most` in height over the
    /// plane through `point` of unit normal `normal`, into `out` (cleared
    /// first, sorted). The heights are tested on the boxes of the
    /// hierarchy's nodes, so that a node whose triangles all lie below the
    /// plane (or in it, as the rest of a flat fan lies in the plane of one
    /// of its slivers) is skipped whole: a sliver's box overlaps the boxes
    /// of most of the others, and [`Occluders::overlapping`] walked into
    /// every one of them; with [`Occluders::with_planes`], a node whose
    /// triangles lie in one plane is skipped when that plane keeps them
    /// below `above`, whatever its box (a fan in a tilted plane). Every
    /// triangle a vertex of which lies above `above` and one at or below
    /// `at_most` is found (and others: the caller tests its vertices).
    /// Returns how many boxes it tested (the work done).
    pub(crate) fn overlapping_in_slab(
        &self,
        (lo, hi): (DVec3, DVec3),
        (normal, point): (DVec3, DVec3),
        (above, at_most): (f64, f64),
        stack: &mut Vec<usize>,
        out: &mut Vec<u32>,
    ) -> usize {
        out.clear();
        // A node lying in one plane rises over the query's plane by at
        // most what its plane allows, whatever its box: a fan tilted out
        // of the axes is skipped at its root.
        let flat_below = |node: usize, aabb: &Aabb<f64, 3>| {
            self.planes
                .get(node)
                .copied()
                .flatten()
                .is_some_and(|p| p.highest_over(aabb, (normal, point)) <= above)
        };
        if let Some(root) = self.bvh.nodes.first() {
            let root_box = match root {
                BvhNode::Leaf { shape_index, .. } => self.shapes[*shape_index].aabb,
                BvhNode::Node {
                    child_l_aabb,
                    child_r_aabb,
                    ..
                } => child_l_aabb.join(child_r_aabb),
            };
            if flat_below(0, &root_box) {
                return 1;
            }
        }
        let tested = std::cell::Cell::new(1);
        let enter = |node: usize, aabb: &Aabb<f64, 3>| {
            tested.set(tested.get() + 1);
            box_meets_slab(aabb, (lo, hi), (normal, point), (above, at_most))
                && !flat_below(node, aabb)
        };
        self.walk_indexed(stack, enter, |patch| {
            out.push(patch);
            ControlFlow::Continue(())
        });
        out.sort_unstable();
        tested.get()
    }

    /// How many of the triangles whose box the segment from `from` to
    /// `to` meets `crosses` accepts (the parity test of
    /// [`super::exposure`] passes its exact ray test). `stack` is scratch.
    pub(crate) fn count_along(
        &self,
        from: DVec3,
        to: DVec3,
        stack: &mut Vec<usize>,
        crosses: impl Fn(&[DVec3; 3]) -> bool,
    ) -> usize {
        let query = SegmentQuery::new(from, to);
        let mut count = 0;
        self.walk(
            stack,
            |aabb| query.intersects_aabb(aabb),
            |patch| {
                if crosses(&self.triangles[patch as usize]) {
                    count += 1;
                }
                ControlFlow::Continue(())
            },
        );
        count
    }

    /// True when some triangle's padded box overlaps the box `lo..hi`.
    pub(crate) fn any_overlapping(&self, lo: DVec3, hi: DVec3, stack: &mut Vec<usize>) -> bool {
        let overlaps =
            |aabb: &Aabb<f64, 3>| (0..3).all(|k| aabb.min[k] <= hi[k] && aabb.max[k] >= lo[k]);
        self.walk(stack, overlaps, |_| ControlFlow::Break(()))
    }

    /// Triangle `index` of the set.
    pub(crate) fn triangle(&self, index: u32) -> [DVec3; 3] {
        self.triangles[index as usize]
    }
}

/// Moller-Trumbore on the segment's parameter range, both faces.
fn segment_hits_triangle(query: &SegmentQuery, t: &[DVec3; 3]) -> bool {
    let e1 = t[1] - t[0];
    let e2 = t[2] - t[0];
    let p = query.delta.cross(e2);
    let det = e1.dot(p);
    let scale = e1.length_squared().max(e2.length_squared()) * query.delta.length();
    if det.abs() <= 1e-14 * scale {
        return false;
    }
    let inv_det = 1.0 / det;
    let s = query.origin - t[0];
    let u = s.dot(p) * inv_det;
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let q = s.cross(e1);
    let v = query.delta.dot(q) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return false;
    }
    let along = e2.dot(q) * inv_det;
    along > END_CLEARANCE && along < 1.0 - END_CLEARANCE
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_square_at(z: f64) -> Vec<[DVec3; 3]> {
        let p = |x: f64, y: f64| DVec3::new(x, y, z);
        vec![
            [p(0., 0.), p(1., 0.), p(1., 1.)],
            [p(0., 0.), p(1., 1.), p(0., 1.)],
        ]
    }

    /// A flat fan of `n` slivers from the origin over a half circle of
    /// radius 100 in the plane z = 0, wound towards +z.
    fn flat_fan(n: usize) -> Vec<[DVec3; 3]> {
        let rim = |k: usize| {
            let a = std::f64::consts::PI * k as f64 / n as f64;
            DVec3::new(100.0 * a.cos(), 100.0 * a.sin(), 0.0)
        };
        (0..n).map(|k| [DVec3::ZERO, rim(k), rim(k + 1)]).collect()
    }

    #[test]
    fn a_slab_over_a_flat_fan_skips_the_fan_at_its_root() {
        let n = 4000;
        let fan = flat_fan(n);
        let occluders = Occluders::new(fan.clone(), 200.0);
        let lift = 200.0 * 1e-7;
        let mut stack = Vec::new();
        let mut found = Vec::new();
        // A sliver at 45 degrees: its box overlaps the boxes of about half
        // the fan, every one of which a box query walked into.
        let t = fan[n / 4];
        let lo = t[0].min(t[1]).min(t[2]) + DVec3::new(1.0, 1.0, 0.0);
        let hi = t[0].max(t[1]).max(t[2]) + DVec3::new(0.0, 0.0, 0.1);
        occluders.overlapping(lo, hi, &mut stack, &mut found);
        assert!(found.len() > n / 3, "{}", found.len());
        // Over its plane nothing rises: the slab query enters no node but
        // the root.
        let visits = std::cell::Cell::new(0);
        occluders.walk(
            &mut stack,
            |aabb| {
                visits.set(visits.get() + 1);
                box_meets_slab(aabb, (lo, hi), (DVec3::Z, t[0]), (lift, 0.1 + lift))
            },
            |_| ControlFlow::Continue(()),
        );
        assert!(visits.get() <= 2, "{} boxes tested", visits.get());
        occluders.overlapping_in_slab(
            (lo, hi),
            (DVec3::Z, t[0]),
            (lift, 0.1 + lift),
            &mut stack,
            &mut found,
        );
        assert!(found.is_empty(), "{found:?}");
        // A panel standing into the slab is found, and only it.
        let mut with_panel = fan;
        let c = (t[0] + t[1] + t[2]) / 3.0;
        with_panel.push([
            c + DVec3::new(-1.0, 0.0, 0.05),
            c + DVec3::new(1.0, 0.0, 0.05),
            c + DVec3::new(0.0, 1.0, 0.05),
        ]);
        let occluders = Occluders::new(with_panel, 200.0);
        occluders.overlapping_in_slab(
            (lo, hi),
            (DVec3::Z, t[0]),
            (lift, 0.1 + lift),
            &mut stack,
            &mut found,
        );
        assert_eq!(found, [n as u32]);
    }

    #[test]
    fn a_slab_over_a_tilted_fan_skips_the_fan_by_its_planes() {
        // The flat fan turned into the plane z = 0.25 x + 0.5 y: every box
        // rises over the plane, so only the nodes' planes can skip them.
        let n = 4000;
        let normal = DVec3::new(-0.25, -0.5, 1.0).normalize();
        let tilt = |v: DVec3| DVec3::new(v.x, v.y, 0.25 * v.x + 0.5 * v.y);
        let fan: Vec<[DVec3; 3]> = flat_fan(n).into_iter().map(|t| t.map(tilt)).collect();
        let lift = 200.0 * 1e-7;
        let (mut stack, mut found) = (Vec::new(), Vec::new());
        let t = fan[n / 4];
        let c = (t[0] + t[1] + t[2]) / 3.0;
        let (lo, hi) = (
            t[0].min(t[1]).min(t[2]).min(c + normal * 0.1),
            t[0].max(t[1]).max(t[2]).max(c + normal * 0.1),
        );
        let slab = |occluders: &Occluders, stack: &mut Vec<usize>, found: &mut Vec<u32>| {
            occluders.overlapping_in_slab(
                (lo, hi),
                (normal, t[0]),
                (lift, 0.1 + lift),
                stack,
                found,
            )
        };
        let boxes_only = Occluders::new(fan.clone(), 200.0);
        let tested_by_boxes = slab(&boxes_only, &mut stack, &mut found);
        assert!(found.len() > n / 10, "the boxes rise: {}", found.len());
        assert!(tested_by_boxes > n / 5, "{tested_by_boxes}");
        let with_planes = Occluders::new(fan.clone(), 200.0).with_planes();
        let tested = slab(&with_planes, &mut stack, &mut found);
        assert!(found.is_empty(), "{found:?}");
        assert!(tested <= 2, "{tested} boxes tested");
        // A panel standing into the slab is found, and only it; the
        // triangles are the same either way.
        let mut with_panel = fan;
        with_panel.push([
            c + normal * 0.05 + DVec3::new(-1.0, 0.0, 0.0),
            c + normal * 0.05 + DVec3::new(1.0, 0.0, 0.0),
            c + normal * 0.05 + DVec3::new(0.0, 1.0, 0.0),
        ]);
        let planes = Occluders::new(with_panel.clone(), 200.0).with_planes();
        let tested = slab(&planes, &mut stack, &mut found);
        assert_eq!(found, [n as u32]);
        assert!(tested < 100, "{tested} boxes tested");
        let boxes = Occluders::new(with_panel, 200.0);
        let mut by_boxes = Vec::new();
        slab(&boxes, &mut stack, &mut by_boxes);
        by_boxes.retain(|&i| {
            let h = boxes.triangle(i).map(|v| normal.dot(v - t[0]));
            h.iter().any(|&x| x > lift) && h.iter().any(|&x| x <= 0.1 + lift)
        });
        assert_eq!(
            by_boxes,
            [n as u32],
            "the same triangle rises over the plane"
        );
    }

    #[test]
    fn segments_are_blocked_alike_with_and_without_the_planes() {
        // A tilted fan with a panel standing over it: segments from points
        // of the fan, along its normal and slanted, short and long, through
        // the panel or beside it, crossing the fan or not.
        let n = 500;
        let normal = DVec3::new(-0.25, -0.5, 1.0).normalize();
        let tilt = |v: DVec3| DVec3::new(v.x, v.y, 0.25 * v.x + 0.5 * v.y);
        let mut triangles: Vec<[DVec3; 3]> = flat_fan(n).into_iter().map(|t| t.map(tilt)).collect();
        let c = tilt(DVec3::new(20.0, 30.0, 0.0));
        triangles.push([
            c + normal * 0.5 + DVec3::new(-3.0, -3.0, 0.0),
            c + normal * 0.5 + DVec3::new(3.0, -3.0, 0.0),
            c + normal * 0.5 + DVec3::new(0.0, 3.0, 0.0),
        ]);
        let boxes = Occluders::new(triangles.clone(), 200.0);
        let planes = Occluders::new(triangles, 200.0).with_planes();
        let mut stack = Vec::new();
        let (mut blocked, mut free) = (0, 0);
        for k in 0..400 {
            let (x, y) = ((k % 20) as f64 * 2.5 - 5.0, (k / 20) as f64 * 2.5 + 15.0);
            let from = tilt(DVec3::new(x, y, 0.0)) + normal * 1e-6;
            let slant = DVec3::new((k % 7) as f64 - 3.0, (k % 5) as f64 - 2.0, 0.0);
            let length = [0.1, 1.0, 10.0][k % 3];
            for to in [
                from + normal * length,
                from + (normal + slant) * length,
                from - normal * length,
            ] {
                let a = boxes.blocked(from, to, u32::MAX, u32::MAX, &mut stack);
                let b = planes.blocked(from, to, u32::MAX, u32::MAX, &mut stack);
                assert_eq!(a, b, "segment {k} from {from} to {to}");
                if a {
                    blocked += 1;
                } else {
                    free += 1;
                }
            }
        }
        assert!(blocked > 20 && free > 20, "{blocked} blocked, {free} free");
    }

    #[test]
    fn node_planes_bound_every_corner_of_their_triangles() {
        // Random triangles, some in one plane: every node's plane (where it
        // has one) holds its triangles' corners within its thickness.
        let mut triangles = Vec::new();
        let mut seed = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for k in 0..600 {
            let mut v = || DVec3::new(next() * 10.0, next() * 10.0, 0.0);
            let (a, b, c) = (v(), v(), v());
            let lift = if k % 5 == 0 { next() } else { 0.0 };
            triangles.push([a, b, c + DVec3::Z * lift]);
        }
        let occluders = Occluders::new(triangles, 10.0).with_planes();
        let mut stack = Vec::new();
        let mut planar = 0;
        for (node, plane) in occluders.planes.iter().enumerate() {
            let Some(p) = plane else { continue };
            planar += 1;
            // The node's triangles: walk from it.
            stack.clear();
            stack.push(node);
            while let Some(i) = stack.pop() {
                match &occluders.bvh.nodes[i] {
                    BvhNode::Leaf { shape_index, .. } => {
                        let t = occluders.triangles[occluders.shapes[*shape_index].patch as usize];
                        for v in t {
                            let d = (p.normal.dot(v) - p.offset).abs();
                            assert!(
                                d <= p.thickness + 1e-12,
                                "node {node}: {d} > {}",
                                p.thickness
                            );
                        }
                    }
                    BvhNode::Node {
                        child_l_index,
                        child_r_index,
                        ..
                    } => {
                        stack.push(*child_l_index);
                        stack.push(*child_r_index);
                    }
                }
            }
        }
        assert!(planar > 400, "{planar} nodes in one plane");
        assert!(occluders.planes.iter().any(|p| p.is_none()));
    }

    #[test]
    fn a_square_between_blocks_and_the_ends_do_not() {
        let mut triangles = unit_square_at(0.0);
        triangles.extend(unit_square_at(1.0));
        triangles.extend(unit_square_at(0.5));
        let occluders = Occluders::new(triangles, 1.0);
        let mut stack = Vec::new();
        let from = DVec3::new(0.3, 0.6, 0.0);
        let to = DVec3::new(0.7, 0.2, 1.0);
        // `from` lies on patch 1 (bottom), `to` on patch 2 (top); 4 and 5
        // are between.
        assert!(occluders.blocked(from, to, 1, 2, &mut stack));
        let occluders_without_middle = Occluders::new(
            unit_square_at(0.0)
                .into_iter()
                .chain(unit_square_at(1.0))
                .collect(),
            1.0,
        );
        assert!(!occluders_without_middle.blocked(from, to, 1, 2, &mut stack));
        // A segment that passes beside the middle square is free.
        let beside_from = DVec3::new(1.5, 0.5, 0.0);
        let beside_to = DVec3::new(1.6, 0.5, 1.0);
        assert!(!occluders.blocked(beside_from, beside_to, 0, 0, &mut stack));
        // A segment stopping short of the middle square is free.
        assert!(!occluders.blocked(from, DVec3::new(0.5, 0.4, 0.4), 1, 2, &mut stack));
    }

    #[test]
    fn axis_parallel_segments_are_tested_correctly() {
        let occluders = Occluders::new(unit_square_at(0.5), 1.0);
        let mut stack = Vec::new();
        let up = |x: f64, y: f64| (DVec3::new(x, y, 0.0), DVec3::new(x, y, 1.0));
        let (a, b) = up(0.25, 0.5);
        assert!(occluders.blocked(a, b, u32::MAX, u32::MAX, &mut stack));
        let (a, b) = up(1.25, 0.5);
        assert!(!occluders.blocked(a, b, u32::MAX, u32::MAX, &mut stack));
        // Skipping the triangle that is hit frees the segment.
        let (a, b) = up(0.75, 0.25);
        assert!(occluders.blocked(a, b, u32::MAX, u32::MAX, &mut stack));
        assert!(!occluders.blocked(a, b, 0, u32::MAX, &mut stack));
    }
}

//! Which patches lie inside another closed body, wholly or in part.
//!
//! Scenes of the 2007 program let bodies touch and interpenetrate: a bulb
//! whose globe passes through its barrel shade, a block standing on the
//! floor, a ball sunk into a box. The part of a surface inside another
//! closed body can neither see nor be seen: it receives nothing and sends
//! nothing. Left in, it costs rows, comes out black in pictures (and darkens
//! its visible neighbours' vertex colours), and an emitting one adds power
//! to the energy balance that nothing can absorb. A hemicube standing on a
//! patch's centroid inside another body sees only that body's back faces,
//! even when most of the patch is in the open.
//!
//! [`exposure`] finds, for every patch, the fraction of its area outside
//! every other closed body and the point where it should be sampled as a
//! receiver: its centroid, or, for a patch partly hidden, the exposed
//! sample farthest from every hidden one (clear of the body that hides the
//! rest). Each sample is lifted a hair off the surface along the patch's
//! normal. A patch that no other body's surface crosses and in front of
//! which no surface comes within the contact gap is exposed or hidden as a
//! whole, as its centroid is. Any other is cut into sixteen pieces by two
//! midpoint splits; a piece that passes the same test answers as its
//! centroid does, and one that does not is sampled at its own sixteen
//! grand-children's centroids, so the fraction is resolved to 1/256 where
//! the boundary runs (a panel under a twelfth of a ceiling patch is found
//! although none of the patch's sixteen centroids lies under it). A body is
//! a connected set of source triangles (connected through shared edges,
//! corners welded by distance, within 1e-9 of the scene's extent, by
//! [`super::weld`] as in [`super::topology`]) whose every edge is matched by exactly one edge
//! running the other way; its solid is the inside when its faces point
//! outwards (positive volume, a box or a globe) and the outside when they
//! point inwards (a closed room). A body open along one planar convex loop
//! (a block without a bottom, standing on the floor) is closed by a cap
//! across the loop, when its faces then point outwards. A point is in a
//! body's solid by the parity of the crossings of three rays in fixed
//! generic directions (majority vote), counted in a BVH of the body's
//! triangles. Patches never test against the body they belong to.
//!
//! A point or a piece is tested only against the bodies that can answer:
//! the bodies' boxes stand in a bounding volume hierarchy, and a body
//! facing outwards is tried when its box holds the point (or meets the
//! piece's box), so that a scene of many bodies costs a handful of bodies
//! a query rather than all of them (32,000 cuboids took 30 s, nearly all
//! of it here). A body facing inwards holds everything outside its box:
//! those (a scene has few) are tried for every point.

use super::occluders::Occluders;
use super::weld::RELATIVE_WELD_TOLERANCE;
use super::{split_triangle, Mesh, Patch};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

/// A gap between a patch and the surface in front of it narrower than this
/// fraction of the patch's size (the square root of its area) counts as
/// contact: the part of the patch under it sees nothing and is seen by
/// nothing (the Cornell box's ceiling 0.1 mm over the back of its light, a
/// box face standing on the floor). A hemicube stands a thousandth of the
/// patch's size above it; light between closer surfaces is a matter of
/// a few pixels at their rims.
pub const CONTACT_GAP: f64 = 1e-2;

/// How much of a patch is exposed (outside every other closed body), and
/// where a receiver's hemicube stands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchExposure {
    /// Fraction of the patch's area outside every other closed body (the
    /// share of its exposed samples, [`ExposureTest::samples`]): 1 for a
    /// patch in the open, 0 for a hidden one.
    pub fraction: f64,
    /// A point of the patch (on its plane) that is exposed: the centroid of
    /// a patch wholly exposed (or hidden); for one partly hidden, the
    /// exposed sample farthest from every hidden one.
    pub point: DVec3,
}

impl PatchExposure {
    /// True when nothing of the patch is exposed.
    pub fn is_hidden(&self) -> bool {
        self.fraction <= 0.0
    }

    /// True when the patch is partly inside another body.
    pub fn is_partial(&self) -> bool {
        self.fraction > 0.0 && self.fraction < 1.0
    }
}

/// Samples per patch (the centroids of the sixteen pieces of two midpoint
/// splits).
pub const SAMPLES_PER_PATCH: usize = 16;

/// Generic ray directions for the parity test: no axis, diagonal or simple
/// ratio, so that rays from points on grids do not graze edges.
const RAY_DIRECTIONS: [DVec3; 3] = [
    DVec3::new(0.570_632_718, 0.618_273_501, 0.540_498_133),
    DVec3::new(-0.702_381_211, 0.291_766_353, 0.649_279_008),
    DVec3::new(0.188_211_497, -0.731_062_779, 0.655_821_913),
];

/// A closed body: its triangles in a BVH, its box, and which side is
/// solid.
struct Body {
    triangles: Occluders,
    lo: DVec3,
    hi: DVec3,
    /// True when the faces point inwards (a room): the solid is outside.
    inward: bool,
}

impl Body {
    /// Whether `p` lies in the body's solid. `stack` is scratch space.
    fn contains(&self, p: DVec3, stack: &mut Vec<usize>) -> bool {
        let inside_box = p.cmpge(self.lo).all() && p.cmple(self.hi).all();
        // Beyond this along any direction the ray has left the box.
        let reach = (self.hi - self.lo).length() * 2.0 + 1.0;
        let inside = inside_box && {
            let votes = RAY_DIRECTIONS
                .iter()
                .filter(|&&d| {
                    let crossings = self
                        .triangles
                        .count_along(p, p + d * reach, stack, |t| ray_crosses_triangle(p, d, t));
                    crossings % 2 == 1
                })
                .count();
            votes >= 2
        };
        inside != self.inward
    }

    /// Whether a triangle of the body comes within the box `lo..hi`.
    fn surface_meets_box(&self, lo: DVec3, hi: DVec3, stack: &mut Vec<usize>) -> bool {
        lo.cmple(self.hi).all()
            && hi.cmpge(self.lo).all()
            && self.triangles.any_overlapping(lo, hi, stack)
    }
}

/// Axis-aligned boxes (the closed bodies' boxes) in a bounding volume
/// hierarchy, split at the median of the boxes' centres along the widest
/// axis of those centres, down to leaves of a few boxes. A query walks
/// only into the nodes whose box it accepts; with the bodies of a scene
/// spread out (32,000 cuboids on a grid), a point or a patch's box meets
/// a handful of boxes rather than all.
struct BoxTree {
    nodes: Vec<BoxNode>,
    /// The boxes' indices, each leaf's a run.
    order: Vec<usize>,
    boxes: Vec<(DVec3, DVec3)>,
}

/// A node of [`BoxTree`]: the union of its boxes, and either its two
/// children or its run of `order`.
struct BoxNode {
    lo: DVec3,
    hi: DVec3,
    kind: BoxNodeKind,
}

enum BoxNodeKind {
    Inner(usize, usize),
    Leaf(usize, usize),
}

/// Boxes in a leaf of [`BoxTree`].
const BOXES_PER_LEAF: usize = 4;

impl BoxTree {
    fn new(boxes: Vec<(DVec3, DVec3)>) -> BoxTree {
        let mut tree = BoxTree {
            nodes: Vec::new(),
            order: (0..boxes.len()).collect(),
            boxes,
        };
        if !tree.boxes.is_empty() {
            tree.build(0, tree.order.len());
        }
        tree
    }

    /// Builds the node over `order[start..end]`; returns its index.
    fn build(&mut self, start: usize, end: usize) -> usize {
        let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        let (mut clo, mut chi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        for &b in &self.order[start..end] {
            let (blo, bhi) = self.boxes[b];
            lo = lo.min(blo);
            hi = hi.max(bhi);
            let centre = (blo + bhi) * 0.5;
            clo = clo.min(centre);
            chi = chi.max(centre);
        }
        let index = self.nodes.len();
        self.nodes.push(BoxNode {
            lo,
            hi,
            kind: BoxNodeKind::Leaf(start, end),
        });
        if end - start > BOXES_PER_LEAF {
            let spread = chi - clo;
            let axis = if spread.x >= spread.y && spread.x >= spread.z {
                0
            } else if spread.y >= spread.z {
                1
            } else {
                2
            };
            let mid = start + (end - start) / 2;
            let boxes = &self.boxes;
            let centre = |b: usize| boxes[b].0[axis] + boxes[b].1[axis];
            self.order[start..end]
                .select_nth_unstable_by(mid - start, |&a, &b| centre(a).total_cmp(&centre(b)));
            let left = self.build(start, mid);
            let right = self.build(mid, end);
            self.nodes[index].kind = BoxNodeKind::Inner(left, right);
        }
        index
    }

    /// True when `found` accepts some box that `meets` accepts (`meets`
    /// must accept every box inside one it accepts: a node's box holds its
    /// children's). Boxes whose node's box `meets` refuses are skipped.
    fn any(
        &self,
        meets: impl Fn(DVec3, DVec3) -> bool,
        mut found: impl FnMut(usize) -> bool,
    ) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        self.any_under(0, &meets, &mut found)
    }

    fn any_under(
        &self,
        node: usize,
        meets: &impl Fn(DVec3, DVec3) -> bool,
        found: &mut impl FnMut(usize) -> bool,
    ) -> bool {
        let n = &self.nodes[node];
        if !meets(n.lo, n.hi) {
            return false;
        }
        match n.kind {
            BoxNodeKind::Inner(left, right) => {
                self.any_under(left, meets, found) || self.any_under(right, meets, found)
            }
            BoxNodeKind::Leaf(start, end) => self.order[start..end].iter().any(|&b| {
                let (lo, hi) = self.boxes[b];
                meets(lo, hi) && found(b)
            }),
        }
    }
}

/// Whether the ray `p + t d` (t > 0) crosses the triangle `v`
/// (Möller–Trumbore).
fn ray_crosses_triangle(p: DVec3, d: DVec3, v: &[DVec3; 3]) -> bool {
    let e1 = v[1] - v[0];
    let e2 = v[2] - v[0];
    let h = d.cross(e2);
    let det = e1.dot(h);
    if det.abs() < 1e-300 {
        return false;
    }
    let inv = 1.0 / det;
    let s = p - v[0];
    let u = inv * s.dot(h);
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let q = s.cross(e1);
    let w = inv * d.dot(q);
    if w < 0.0 || u + w > 1.0 {
        return false;
    }
    inv * e2.dot(q) > 0.0
}

/// The closed bodies among the source triangles of `mesh`, and for every
/// source triangle the body it belongs to (`usize::MAX` for none).
fn closed_bodies(mesh: &Mesh) -> (Vec<Body>, Vec<usize>) {
    let sources = &mesh.sources;
    let mut body_of = vec![usize::MAX; sources.len()];
    if sources.is_empty() {
        return (Vec::new(), body_of);
    }
    let (lo, hi) = sources
        .iter()
        .flat_map(|s| s.vertices)
        .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    let extent = (hi - lo).max_element();
    if !extent.is_finite() || extent <= 0.0 {
        return (Vec::new(), body_of);
    }
    // The project's one welding rule (by distance, `mesh::weld`), so that
    // corners a hair apart on either side of a grid line are one point.
    let corners_in_order: Vec<DVec3> = sources.iter().flat_map(|s| s.vertices).collect();
    let welded = crate::mesh::weld::WeldedTriangles::from_corners(&corners_in_order);
    let (position, corners) = (welded.vertices, welded.triangles);
    let weld = (hi - lo).length() * RELATIVE_WELD_TOLERANCE;
    // Every triangle's directed edges, an edge that ends in T-junctions
    // (a coarse triangle beside finer ones, as in a computed file where
    // every patch is a triangle) split at the corners that lie on it.
    let mut tri_edges: Vec<Vec<(u32, u32)>> = corners
        .iter()
        .map(|c| {
            (0..3)
                .map(|k| (c[k], c[(k + 1) % 3]))
                .filter(|(a, b)| a != b)
                .collect()
        })
        .collect();
    split_at_t_junctions(&mut tri_edges, &position, weld);
    // Union-find over triangles sharing an edge (either direction).
    let mut parent: Vec<usize> = (0..sources.len()).collect();
    fn root(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    fn join(parent: &mut [usize], a: usize, b: usize) {
        let (ra, rb) = (root(parent, a), root(parent, b));
        if ra != rb {
            parent[ra] = rb;
        }
    }
    // Directed edges: the first triangle that owns each and how many do,
    // every later owner joined to the first (a map of vectors of owners
    // cost an allocation an edge, a fifth of the bodies' time on 32,000
    // cuboids).
    let edge_count: usize = tri_edges.iter().map(Vec::len).sum();
    let mut edges: HashMap<(u32, u32), (usize, usize)> = HashMap::with_capacity(edge_count);
    for (t, list) in tri_edges.iter().enumerate() {
        for &e in list {
            let owners = edges.entry(e).or_insert((t, 0));
            owners.1 += 1;
            if owners.0 != t {
                join(&mut parent, owners.0, t);
            }
        }
    }
    for (&(a, b), &(first, _)) in &edges {
        if let Some(&(other, _)) = edges.get(&(b, a)) {
            join(&mut parent, first, other);
        }
    }
    let mut members: HashMap<usize, Vec<usize>> = HashMap::new();
    for t in 0..sources.len() {
        let r = root(&mut parent, t);
        members.entry(r).or_default().push(t);
    }
    let mut bodies = Vec::new();
    let mut groups: Vec<Vec<usize>> = members.into_values().collect();
    groups.sort_unstable_by_key(|g| g[0]);
    for group in groups {
        let count = |a: u32, b: u32| edges.get(&(a, b)).map_or(0, |o| o.1);
        let manifold = group.len() >= 2
            && group.iter().all(|&t| {
                tri_edges[t]
                    .iter()
                    .all(|&(a, b)| count(a, b) == 1 && count(b, a) <= 1)
            });
        if !manifold {
            continue;
        }
        // Edges without a partner running the other way: none for a closed
        // body; one planar convex loop for a body standing open on the
        // surface it rests on (the Cornell box's blocks have no bottoms),
        // which a cap across the loop closes.
        let boundary: HashMap<u32, u32> = group
            .iter()
            .flat_map(|&t| tri_edges[t].iter().copied())
            .filter(|&(a, b)| count(b, a) == 0)
            .collect();
        let mut triangles: Vec<[DVec3; 3]> = group.iter().map(|&t| sources[t].vertices).collect();
        if !boundary.is_empty() {
            match planar_cap(&boundary, &position) {
                Some(cap) => triangles.extend(cap),
                None => continue,
            }
        }
        if triangles.len() < 4 {
            continue;
        }
        let origin = triangles[0][0];
        let volume: f64 = triangles
            .iter()
            .map(|v| (v[0] - origin).dot((v[1] - origin).cross(v[2] - origin)))
            .sum();
        let size = (blo_of(&triangles) - bhi_of(&triangles)).length();
        // Flat groups (a wall, a double-sided panel) enclose nothing; a
        // capped group must face outwards (an open room facing in is no
        // body: its opening lets light out).
        if !volume.is_finite() || volume.abs() <= 1e-9 * size * size * size {
            continue;
        }
        if !boundary.is_empty() && volume < 0.0 {
            continue;
        }
        let (blo, bhi) = (blo_of(&triangles), bhi_of(&triangles));
        let index = bodies.len();
        for &t in &group {
            body_of[t] = index;
        }
        bodies.push(Body {
            triangles: Occluders::new(triangles, size.max(f64::MIN_POSITIVE)),
            lo: blo,
            hi: bhi,
            inward: volume < 0.0,
        });
    }
    (bodies, body_of)
}

/// Replaces every directed edge that no edge runs against by the pieces
/// between the corners of other such edges that lie on it (within `weld`,
/// the welding distance): a coarse patch's edge beside the edges of finer
/// patches then meets their reversed pieces one for one.
fn split_at_t_junctions(tri_edges: &mut [Vec<(u32, u32)>], position: &[DVec3], weld: f64) {
    let mut all: HashMap<(u32, u32), u32> = HashMap::new();
    for list in tri_edges.iter() {
        for &e in list {
            *all.entry(e).or_default() += 1;
        }
    }
    let unmatched: Vec<(u32, u32)> = all
        .keys()
        .copied()
        .filter(|&(a, b)| !all.contains_key(&(b, a)))
        .collect();
    if unmatched.is_empty() {
        return;
    }
    // The corners of unmatched edges, on a grid as fine as their mean length.
    let mean = unmatched
        .iter()
        .map(|&(a, b)| position[a as usize].distance(position[b as usize]))
        .sum::<f64>()
        / unmatched.len() as f64;
    let cell = mean.max(weld * 16.0);
    let key = |p: DVec3| (p / cell).floor().as_i64vec3().to_array();
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    let mut seen: HashMap<u32, ()> = HashMap::new();
    for &(a, b) in &unmatched {
        for v in [a, b] {
            if seen.insert(v, ()).is_none() {
                grid.entry(key(position[v as usize])).or_default().push(v);
            }
        }
    }
    let mut pieces: HashMap<(u32, u32), Vec<(u32, u32)>> = HashMap::new();
    for &(a, b) in &unmatched {
        let (pa, pb) = (position[a as usize], position[b as usize]);
        let d = pb - pa;
        let length2 = d.length_squared();
        if length2 <= 0.0 {
            continue;
        }
        let (lo, hi) = (key(pa.min(pb) - weld), key(pa.max(pb) + weld));
        // An edge across many cells (a long edge among tiny patches) is
        // left alone rather than scanned.
        let cells = (0..3).map(|k| (hi[k] - lo[k] + 1) as u64).product::<u64>();
        if cells > 4096 {
            continue;
        }
        let mut on_edge: Vec<(f64, u32)> = Vec::new();
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    for &v in grid.get(&[x, y, z]).into_iter().flatten() {
                        if v == a || v == b {
                            continue;
                        }
                        let p = position[v as usize];
                        let t = (p - pa).dot(d) / length2;
                        if t > 0.0 && t < 1.0 && (pa + d * t).distance(p) <= weld {
                            on_edge.push((t, v));
                        }
                    }
                }
            }
        }
        if on_edge.is_empty() {
            continue;
        }
        on_edge.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut chain = vec![a];
        chain.extend(on_edge.iter().map(|&(_, v)| v));
        chain.push(b);
        pieces.insert((a, b), chain.windows(2).map(|w| (w[0], w[1])).collect());
    }
    if pieces.is_empty() {
        return;
    }
    for list in tri_edges.iter_mut() {
        if list.iter().any(|e| pieces.contains_key(e)) {
            *list = list
                .iter()
                .flat_map(|e| pieces.get(e).cloned().unwrap_or_else(|| vec![*e]))
                .collect();
        }
    }
}

fn blo_of(triangles: &[[DVec3; 3]]) -> DVec3 {
    triangles
        .iter()
        .flatten()
        .fold(DVec3::INFINITY, |l, &v| l.min(v))
}

fn bhi_of(triangles: &[[DVec3; 3]]) -> DVec3 {
    triangles
        .iter()
        .flatten()
        .fold(DVec3::NEG_INFINITY, |h, &v| h.max(v))
}

/// Triangles that close the boundary `next` (each boundary corner to the
/// next, as the group's triangles run) when it is one loop, planar within
/// a millionth of its size and convex: a fan over the loop, wound against
/// it so that every boundary edge meets its opposite. `None` otherwise.
fn planar_cap(next: &HashMap<u32, u32>, position: &[DVec3]) -> Option<Vec<[DVec3; 3]>> {
    let (&start, _) = next.iter().min_by_key(|(a, _)| **a)?;
    let mut loop_ = vec![start];
    let mut at = start;
    loop {
        at = *next.get(&at)?;
        if at == start {
            break;
        }
        if loop_.len() > next.len() {
            return None;
        }
        loop_.push(at);
    }
    if loop_.len() != next.len() || loop_.len() < 3 {
        return None;
    }
    let points: Vec<DVec3> = loop_.iter().map(|&i| position[i as usize]).collect();
    // Newell's normal of the loop.
    let normal: DVec3 = (0..points.len())
        .map(|k| points[k].cross(points[(k + 1) % points.len()]))
        .sum();
    let size = points
        .iter()
        .map(|p| (*p - points[0]).length())
        .fold(0.0, f64::max);
    let n = normal.normalize_or_zero();
    if n == DVec3::ZERO
        || points
            .iter()
            .any(|p| n.dot(*p - points[0]).abs() > 1e-6 * size)
    {
        return None;
    }
    let fan: Vec<[DVec3; 3]> = (1..points.len() - 1)
        .map(|k| [points[0], points[k + 1], points[k]])
        .collect();
    // Convex: every fan triangle turns against the loop's normal.
    if fan
        .iter()
        .any(|t| (t[1] - t[0]).cross(t[2] - t[0]).dot(n) >= 0.0)
    {
        return None;
    }
    Some(fan)
}

/// The sixteen pieces of two midpoint splits of `v`, of equal area; the
/// first is the middle piece of the middle piece, whose centroid is the
/// centroid of `v`.
pub fn pieces(v: [DVec3; 3]) -> [[DVec3; 3]; SAMPLES_PER_PATCH] {
    let mut out = [[DVec3::ZERO; 3]; SAMPLES_PER_PATCH];
    let children = split_triangle(v);
    for (k, child) in [3, 0, 1, 2].into_iter().enumerate() {
        let grandchildren = split_triangle(children[child]);
        for (g, grandchild) in [3, 0, 1, 2].into_iter().enumerate() {
            out[4 * k + g] = grandchildren[grandchild];
        }
    }
    out
}

/// The centroids of [`pieces`].
fn samples(v: [DVec3; 3]) -> [DVec3; SAMPLES_PER_PATCH] {
    pieces(v).map(|g| (g[0] + g[1] + g[2]) / 3.0)
}

/// One sample of a patch near another surface: a point of the patch, the
/// share of the patch's area it stands for, and whether it is exposed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExposureSample {
    /// The centroid of the piece it stands for, on the patch's plane.
    pub point: DVec3,
    /// The piece's share of the patch's area: 1/64 or 1/256; a patch's
    /// samples' weights sum to 1.
    pub weight: f64,
    /// Whether the point is exposed ([`ExposureTest::is_exposed`]).
    pub exposed: bool,
}

/// The test of single points of a patch: is a point outside every other
/// closed body and not pressed against a surface? Built once per mesh;
/// [`exposure`] asks it for every patch, and the CPU reference engine for
/// the samples of the patches that are partly hidden.
pub struct ExposureTest {
    bodies: Vec<Body>,
    /// Every body's box, for the queries that only a body whose box holds
    /// the point or meets the box can answer.
    boxes: BoxTree,
    /// The bodies whose faces point inwards: their solid is outside their
    /// box, so every point is tested against each.
    inward: Vec<usize>,
    body_of: Vec<usize>,
    /// Test every point and box against every body, as before the tree
    /// of boxes: the reference the tree's answers must equal.
    #[cfg(test)]
    every_body: bool,
    surfaces: Occluders,
    lift: f64,
}

/// Scratch space of [`ExposureTest`]'s queries.
#[derive(Default)]
pub struct ExposureScratch {
    stack: Vec<usize>,
    found: Vec<u32>,
}

impl ExposureTest {
    /// The bodies and surfaces of `mesh`.
    pub fn new(mesh: &Mesh) -> ExposureTest {
        let (bodies, body_of) = closed_bodies(mesh);
        let (lo, hi) = if mesh.patches.is_empty() {
            (DVec3::ZERO, DVec3::ONE)
        } else {
            mesh.bounding_box()
        };
        let extent = (hi - lo).max_element().max(f64::MIN_POSITIVE);
        let boxes = BoxTree::new(bodies.iter().map(|b| (b.lo, b.hi)).collect());
        let inward = (0..bodies.len()).filter(|&b| bodies[b].inward).collect();
        ExposureTest {
            bodies,
            boxes,
            inward,
            body_of,
            #[cfg(test)]
            every_body: false,
            surfaces: Occluders::new(mesh.sources.iter().map(|s| s.vertices).collect(), extent)
                .with_planes(),
            lift: 1e-7 * extent,
        }
    }

    /// Whether `p` lies in the solid of a closed body other than `own`:
    /// one facing outwards whose box holds `p` (found in the tree of
    /// boxes; outside its box a body facing outwards holds nothing), or
    /// one facing inwards (whose solid reaches everywhere outside its box).
    fn in_other_body(&self, own: usize, p: DVec3, stack: &mut Vec<usize>) -> bool {
        #[cfg(test)]
        if self.every_body {
            return (0..self.bodies.len()).any(|b| b != own && self.bodies[b].contains(p, stack));
        }
        self.boxes.any(
            |lo, hi| p.cmpge(lo).all() && p.cmple(hi).all(),
            |b| b != own && !self.bodies[b].inward && self.bodies[b].contains(p, stack),
        ) || self
            .inward
            .iter()
            .any(|&b| b != own && self.bodies[b].contains(p, stack))
    }

    /// Whether the point `p` of `patch` (on its plane) is exposed: a hair
    /// in front of it lies in no other closed body's solid, and no surface
    /// comes within [`CONTACT_GAP`] of the patch's size in front of it.
    /// `stack` is scratch space.
    pub fn is_exposed(&self, patch: &Patch, p: DVec3, stack: &mut Vec<usize>) -> bool {
        let own = self.body_of[patch.source.0 as usize];
        let n = patch.normal;
        let lifted = p + n * self.lift;
        let contact = CONTACT_GAP * patch.area.sqrt();
        !self.in_other_body(own, lifted, stack)
            && !self.surfaces.blocked(
                lifted,
                lifted + n * contact,
                patch.source.0,
                patch.source.0,
                stack,
            )
    }

    /// Whether part of `piece` (a triangle of `patch`'s plane) may be
    /// hidden: another body's surface meets its box, or some surface other
    /// than the patch's own source triangle reaches into the slab of
    /// [`CONTACT_GAP`] in front of it (the piece shrunk a tenth towards its
    /// centroid, so that a wall standing on its edge does not count).
    /// Conservative for the points that stand for the piece (its
    /// children's and grand-children's centroids, all inside the shrunk
    /// piece): after a false answer each of them answers
    /// [`ExposureTest::is_exposed`] as the centroid does, since no body's
    /// boundary and no contact surface lies between them.
    fn may_be_hidden(
        &self,
        patch: &Patch,
        piece: &[DVec3; 3],
        scratch: &mut ExposureScratch,
    ) -> bool {
        let own = self.body_of[patch.source.0 as usize];
        let margin = DVec3::splat(2.0 * self.lift);
        let lo = piece[0].min(piece[1]).min(piece[2]) - margin;
        let hi = piece[0].max(piece[1]).max(piece[2]) + margin;
        let stack = &mut scratch.stack;
        #[cfg(test)]
        if self.every_body {
            return (0..self.bodies.len())
                .any(|b| b != own && self.bodies[b].surface_meets_box(lo, hi, stack))
                || self.in_contact(patch, piece, scratch);
        }
        let crossing = self.boxes.any(
            |blo, bhi| lo.cmple(bhi).all() && hi.cmpge(blo).all(),
            |b| b != own && self.bodies[b].surface_meets_box(lo, hi, stack),
        );
        crossing || self.in_contact(patch, piece, scratch)
    }

    /// Whether some surface other than `patch`'s own source triangle
    /// reaches into the slab of [`CONTACT_GAP`] in front of `piece` (see
    /// [`ExposureTest::may_be_hidden`]).
    fn in_contact(&self, patch: &Patch, piece: &[DVec3; 3], scratch: &mut ExposureScratch) -> bool {
        let n = patch.normal;
        let contact = CONTACT_GAP * patch.area.sqrt();
        let centre = (piece[0] + piece[1] + piece[2]) / 3.0;
        let shrunk = piece.map(|v| v + (centre - v) * 0.1);
        let (mut slab_lo, mut slab_hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        for v in shrunk {
            for p in [v, v + n * (contact + self.lift)] {
                slab_lo = slab_lo.min(p);
                slab_hi = slab_hi.max(p);
            }
        }
        let ExposureScratch { stack, found } = scratch;
        let plane = piece[0];
        // Only a surface above the lift and down to the slab's top can
        // count (below): nodes of the hierarchy with none are skipped.
        self.surfaces.overlapping_in_slab(
            (slab_lo, slab_hi),
            (n, plane),
            (self.lift, contact + self.lift),
            stack,
            found,
        );
        found.iter().any(|&t| {
            if t == patch.source.0 {
                return false;
            }
            let heights = self.surfaces.triangle(t).map(|v| n.dot(v - plane));
            let (low, high) = heights
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
                    (l.min(x), h.max(x))
                });
            high > self.lift && low <= contact + self.lift
        })
    }

    /// Whether some part of `patch` may be hidden
    /// ([`ExposureTest::may_be_hidden`] of the whole patch, whose slab
    /// also holds the segments along the normal from its centroid and its
    /// corners pulled a tenth inwards, which were tested apart before).
    /// False: the patch is hidden or exposed as a whole, as its centroid
    /// is.
    pub fn patch_may_be_partly_hidden(&self, patch: &Patch, scratch: &mut ExposureScratch) -> bool {
        self.may_be_hidden(patch, &patch.vertices, scratch)
    }

    /// How each of the sixteen pieces of two midpoint splits ([`pieces`])
    /// of a patch that may be partly hidden is exposed: as a whole, as its
    /// centroid is, or, where part of the piece may be hidden, sample by
    /// sample at its sixteen grand-children's centroids, so that a panel
    /// covering a twelfth of a ceiling patch between two of its sixteen
    /// centroids is found.
    pub fn pieces(&self, patch: &Patch, scratch: &mut ExposureScratch) -> Vec<PieceExposure> {
        pieces(patch.vertices)
            .into_iter()
            .map(|piece| {
                if self.may_be_hidden(patch, &piece, scratch) {
                    let points = samples(piece);
                    let exposed =
                        points.map(|point| self.is_exposed(patch, point, &mut scratch.stack));
                    PieceExposure::Sampled {
                        piece,
                        points: Box::new(points),
                        exposed,
                    }
                } else {
                    let centre = (piece[0] + piece[1] + piece[2]) / 3.0;
                    PieceExposure::Whole {
                        piece,
                        exposed: self.is_exposed(patch, centre, &mut scratch.stack),
                    }
                }
            })
            .collect()
    }

    /// The samples of a patch that may be partly hidden, from
    /// [`ExposureTest::pieces`]: a piece exposed or hidden as a whole by
    /// the centroids of its four children (weight 1/64 each), any other by
    /// its sixteen samples (1/256 each). The weights sum to 1.
    pub fn samples(&self, patch: &Patch, scratch: &mut ExposureScratch) -> Vec<ExposureSample> {
        let mut out = Vec::with_capacity(4 * SAMPLES_PER_PATCH);
        for piece in self.pieces(patch, scratch) {
            match piece {
                PieceExposure::Whole { piece, exposed } => {
                    for g in split_triangle(piece) {
                        out.push(ExposureSample {
                            point: (g[0] + g[1] + g[2]) / 3.0,
                            weight: 1.0 / 64.0,
                            exposed,
                        });
                    }
                }
                PieceExposure::Sampled {
                    points, exposed, ..
                } => {
                    for (&point, exposed) in points.iter().zip(exposed) {
                        out.push(ExposureSample {
                            point,
                            weight: 1.0 / 256.0,
                            exposed,
                        });
                    }
                }
            }
        }
        out
    }
}

/// How one of the sixteen pieces of a patch is exposed
/// ([`ExposureTest::pieces`]).
#[derive(Clone, Debug, PartialEq)]
pub enum PieceExposure {
    /// No other body's surface crosses the piece and none comes within the
    /// contact gap in front of it: it is exposed or hidden as a whole.
    Whole {
        /// The piece.
        piece: [DVec3; 3],
        /// Whether it is exposed.
        exposed: bool,
    },
    /// The boundary of the hidden part may run through the piece: its
    /// sixteen grand-children's centroids ([`pieces`] order: every fourth,
    /// from the first, is the centroid of one of its four children), each
    /// exposed or not.
    Sampled {
        /// The piece.
        piece: [DVec3; 3],
        /// The sample points.
        points: Box<[DVec3; SAMPLES_PER_PATCH]>,
        /// Whether each is exposed.
        exposed: [bool; SAMPLES_PER_PATCH],
    },
}

/// The exposure of every patch of `mesh` (see the module documentation);
/// fails only when the vector of them cannot be allocated.
pub fn exposure(mesh: &Mesh) -> Result<Vec<PatchExposure>, crate::memory::OutOfMemory> {
    let mut out = crate::memory::try_vec(mesh.patches.len(), "the patch exposures")?;
    exposure_by(mesh, &ExposureTest::new(mesh), &mut out);
    Ok(out)
}

/// The exposure of every patch of `mesh`, by `test`, into `out` (which has
/// room for them).
fn exposure_by(mesh: &Mesh, test: &ExposureTest, out: &mut Vec<PatchExposure>) {
    mesh.patches
        .par_iter()
        .map_init(ExposureScratch::default, |scratch, patch| {
            let centroid = patch.centroid;
            if patch.area <= 0.0 {
                return PatchExposure {
                    fraction: 1.0,
                    point: centroid,
                };
            }
            if !test.patch_may_be_partly_hidden(patch, scratch) {
                let open = test.is_exposed(patch, centroid, &mut scratch.stack);
                return PatchExposure {
                    fraction: if open { 1.0 } else { 0.0 },
                    point: centroid,
                };
            }
            let samples = test.samples(patch, scratch);
            let fraction: f64 = samples.iter().filter(|s| s.exposed).map(|s| s.weight).sum();
            let all_open = samples.iter().all(|s| s.exposed);
            let none_open = samples.iter().all(|s| !s.exposed);
            if all_open || none_open {
                return PatchExposure {
                    fraction: if all_open { 1.0 } else { 0.0 },
                    point: centroid,
                };
            }
            // The hemicube of a partly hidden patch stands on the exposed
            // sample nearest the exposed part's centroid among those at
            // least half as far from every hidden sample as the farthest
            // one: a point at the foot of the body that hides the rest
            // would see the body's wall nearer than its near plane, and
            // through it, and the farthest point alone sees the room from
            // the patch's far corner (the Cornell box's floor factors came
            // out 2.8% high against the area-integrated factors once small
            // hidden corners were found).
            let hidden: Vec<DVec3> = samples
                .iter()
                .filter(|s| !s.exposed)
                .map(|s| s.point)
                .collect();
            let clearance = |p: DVec3| {
                hidden
                    .iter()
                    .map(|h| (*h - p).length_squared())
                    .fold(f64::INFINITY, f64::min)
            };
            let open: Vec<(DVec3, f64, f64)> = samples
                .iter()
                .filter(|s| s.exposed)
                .map(|s| (s.point, s.weight, clearance(s.point)))
                .collect();
            let open_weight: f64 = open.iter().map(|o| o.1).sum();
            let open_centroid = open.iter().map(|o| o.0 * o.1).sum::<DVec3>() / open_weight;
            let widest = open.iter().map(|o| o.2).fold(0.0, f64::max);
            let point = open
                .iter()
                // Squared distances: half as far is a quarter.
                .filter(|o| o.2 >= 0.25 * widest)
                .map(|o| o.0)
                .min_by(|a, b| {
                    (*a - open_centroid)
                        .length_squared()
                        .total_cmp(&(*b - open_centroid).length_squared())
                })
                .expect("at least one exposed sample");
            PatchExposure { fraction, point }
        })
        .collect_into_vec(out);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::divide;
    use crate::scene::shapes::axis_box;
    use crate::scene::{Material, Scene};

    fn scene(boxes: &[(DVec3, DVec3, bool)]) -> Scene {
        Scene {
            entities: boxes
                .iter()
                .enumerate()
                .map(|(k, &(lo, hi, inward))| {
                    axis_box(&format!("box{k}"), lo, hi, inward, Material::default())
                })
                .collect(),
            ..Scene::default()
        }
    }

    #[test]
    fn a_box_on_the_floor_hides_its_bottom_and_the_floor_under_it() {
        // A room [0,4]^3 facing in, a unit box on its floor, off the grid
        // of the floor's patches.
        let s = scene(&[
            (DVec3::ZERO, DVec3::splat(4.0), true),
            (
                DVec3::new(1.1, 0.0, 0.95),
                DVec3::new(2.1, 0.5, 1.95),
                false,
            ),
        ]);
        // Its top and bottom are cut once more than its sides: T-junctions.
        let mesh = divide(&s, 0.07).unwrap();
        let exposure = exposure(&mesh).unwrap();
        let mut hidden_area = [0.0; 2];
        let mut partial = 0;
        for (p, e) in mesh.patches.iter().zip(&exposure) {
            hidden_area[p.entity.0 as usize] += p.area * (1.0 - e.fraction);
            if e.is_partial() {
                partial += 1;
                assert!(e.point != p.centroid || e.fraction >= 0.5);
            }
            if e.is_hidden() {
                // Only the floor under the box and the box's bottom.
                assert!(p.centroid.y.abs() < 1e-12, "{:?} hidden", p.centroid);
            }
        }
        // The floor loses the box's footprint, the box its bottom face.
        assert!(
            (hidden_area[0] - 1.0).abs() < 0.05,
            "floor {}",
            hidden_area[0]
        );
        assert!(
            (hidden_area[1] - 1.0).abs() < 1e-9,
            "box {}",
            hidden_area[1]
        );
        assert!(partial > 0, "floor patches straddle the box's edge");

        // The computed file's mesh (every patch its own triangle, T-junctions
        // where source triangles were cut to different depths) finds the
        // same bodies and the same hidden patches.
        let computed = divide(&mesh.to_scene(None), f64::INFINITY).unwrap();
        assert_eq!(computed.patch_count(), mesh.patch_count());
        let again = super::exposure(&computed).unwrap();
        let differing = again
            .iter()
            .zip(&exposure)
            .filter(|(a, b)| a.is_hidden() != b.is_hidden())
            .count();
        assert_eq!(differing, 0, "hidden patches differ in the computed mesh");
    }

    #[test]
    fn a_body_whose_corners_straddle_a_grid_line_is_closed() {
        // A closed box with a small one inside it: the small one's patches
        // lie in the big one's solid. The big box's corners at x = 4 are
        // moved to either side of a line of the grid that rounding to
        // 1e-9 of the extent used (0.2 of a cell apart, well within the
        // welding distance): rounded, each corner became two points and
        // the box was open; welded by distance it is closed.
        // A third box, apart, sets the extent (8) whatever the moved
        // corners do.
        let mut s = scene(&[
            (DVec3::ZERO, DVec3::splat(4.0), false),
            (DVec3::splat(1.0), DVec3::splat(2.0), false),
            (DVec3::new(6.0, 0.0, 0.0), DVec3::new(8.0, 1.0, 1.0), false),
        ]);
        let cell: f64 = 8.0 * 1e-9;
        let line = ((4.0 / cell).round() - 0.5) * cell;
        let mut moved = 0;
        for (k, t) in s.entities[0].triangles.iter_mut().enumerate() {
            for v in &mut t.vertices {
                if v.x == 4.0 {
                    v.x = line + if k % 2 == 0 { 0.1 } else { -0.1 } * cell;
                    moved += 1;
                }
            }
        }
        assert!(moved >= 6);
        let xs: Vec<f64> = s.entities[0]
            .triangles
            .iter()
            .flat_map(|t| t.vertices)
            .map(|v| v.x)
            .filter(|&x| x > 3.0)
            .collect();
        let keys: std::collections::BTreeSet<i64> =
            xs.iter().map(|x| (x / cell).round() as i64).collect();
        assert_eq!(keys.len(), 2, "the corners straddle a line of the old grid");
        let mesh = divide(&s, 0.5).unwrap();
        let exposure = exposure(&mesh).unwrap();
        let inner: Vec<_> = mesh
            .patches
            .iter()
            .zip(&exposure)
            .filter(|(p, _)| p.entity.0 == 1)
            .collect();
        assert!(!inner.is_empty());
        assert!(
            inner.iter().all(|(_, e)| e.is_hidden()),
            "the small box lies in the big one's solid"
        );
    }

    #[test]
    fn a_ball_sunk_into_a_box_loses_the_part_inside() {
        let mut s = scene(&[(DVec3::splat(-1.0), DVec3::splat(1.0), false)]);
        // The 2007 globe (radius 0.5) centred on the box's top face.
        let centre = DVec3::new(0.0, 1.0, 0.0);
        s.entities.push(crate::scene::Entity {
            name: "ball".into(),
            triangles: crate::scene::primitives::globe()
                .into_iter()
                .map(|v| crate::scene::Triangle {
                    vertices: v.map(|p| centre + p),
                    material: Material::default(),
                })
                .collect(),
        });
        let mesh = divide(&s, 0.01).unwrap();
        let exposure = exposure(&mesh).unwrap();
        let (mut ball_area, mut ball_exposed) = (0.0, 0.0);
        for (p, e) in mesh.patches.iter().zip(&exposure) {
            if p.entity.0 == 1 {
                ball_area += p.area;
                ball_exposed += p.area * e.fraction;
                if e.is_hidden() {
                    assert!(p.centroid.y < 1.0);
                }
            }
            if e.fraction == 1.0 && p.entity.0 == 1 {
                assert!(p.centroid.y > 1.0 - 0.1);
            }
        }
        let share = ball_exposed / ball_area;
        assert!(
            (share - 0.5).abs() < 0.03,
            "exposed share of the ball {share}"
        );
    }

    #[test]
    fn a_block_without_a_bottom_hides_the_floor_under_it() {
        // The Cornell box's blocks are five faces standing open on the floor.
        let floor = crate::scene::shapes::quad(
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.0, 0.0, 4.0),
            DVec3::new(4.0, 0.0, 4.0),
            DVec3::new(4.0, 0.0, 0.0),
            Material::default(),
        );
        let mut s = scene(&[(
            DVec3::new(1.1, 0.0, 0.95),
            DVec3::new(2.1, 1.0, 1.95),
            false,
        )]);
        // Drop the box's bottom (the two triangles facing -y).
        s.entities[0].triangles.retain(|t| {
            let n = (t.vertices[1] - t.vertices[0]).cross(t.vertices[2] - t.vertices[0]);
            n.y >= 0.0 || n.x != 0.0 || n.z != 0.0
        });
        assert_eq!(s.entities[0].triangles.len(), 10);
        s.entities.push(crate::scene::Entity {
            name: "floor".into(),
            triangles: floor.to_vec(),
        });
        let mesh = divide(&s, 0.05).unwrap();
        let exposure = exposure(&mesh).unwrap();
        let hidden_floor: f64 = mesh
            .patches
            .iter()
            .zip(&exposure)
            .filter(|(p, _)| p.entity.0 == 1)
            .map(|(p, e)| p.area * (1.0 - e.fraction))
            .sum();
        assert!(
            (hidden_floor - 1.0).abs() < 0.05,
            "floor under the block {hidden_floor}"
        );
        // The block's own faces stay exposed.
        assert!(mesh
            .patches
            .iter()
            .zip(&exposure)
            .all(|(p, e)| p.entity.0 == 1 || e.fraction == 1.0));
    }

    #[test]
    fn a_ceiling_over_the_back_of_a_light_is_pressed_against_it() {
        // The Cornell box's light: a one-sided quad facing down, 0.1 mm
        // under the ceiling (millimetres), off the ceiling's patch grid.
        let down = |y: f64, lo: f64, hi: f64, lz: f64, hz: f64| {
            crate::scene::shapes::quad(
                DVec3::new(lo, y, lz),
                DVec3::new(hi, y, lz),
                DVec3::new(hi, y, hz),
                DVec3::new(lo, y, hz),
                Material::default(),
            )
        };
        let ceiling = down(548.8, 0.0, 556.0, 0.0, 559.2);
        let light = down(548.7, 213.0, 343.0, 227.0, 332.0);
        let n = (ceiling[0].vertices[1] - ceiling[0].vertices[0])
            .cross(ceiling[0].vertices[2] - ceiling[0].vertices[0]);
        assert!(n.y < 0.0, "the quads face down");
        let s = Scene {
            entities: vec![
                crate::scene::Entity {
                    name: "ceiling".into(),
                    triangles: ceiling.to_vec(),
                },
                crate::scene::Entity {
                    name: "light".into(),
                    triangles: light.to_vec(),
                },
            ],
            ..Scene::default()
        };
        let mesh = divide(&s, 2000.0).unwrap();
        let exposure = exposure(&mesh).unwrap();
        let hidden: f64 = mesh
            .patches
            .iter()
            .zip(&exposure)
            .map(|(p, e)| p.area * (1.0 - e.fraction))
            .sum();
        let light_area = 130.0 * 105.0;
        assert!(
            (hidden / light_area - 1.0).abs() < 0.05,
            "hidden {hidden} of {light_area}"
        );
        // The light itself faces the open room.
        assert!(mesh.entity_patch_ranges[1]
            .clone()
            .all(|p| exposure[p as usize].fraction == 1.0));
    }

    /// The exposure by the tree of boxes and by every body, which must
    /// be equal; and how many patches are hidden and partly hidden.
    fn tree_against_every_body(s: &Scene, size: f64) -> (usize, usize) {
        let mesh = divide(s, size).unwrap();
        let mut test = ExposureTest::new(&mesh);
        let mut by_tree = Vec::new();
        exposure_by(&mesh, &test, &mut by_tree);
        test.every_body = true;
        let mut by_every_body = Vec::new();
        exposure_by(&mesh, &test, &mut by_every_body);
        for (k, (a, b)) in by_tree.iter().zip(&by_every_body).enumerate() {
            assert_eq!(a, b, "patch {k} at {:?}", mesh.patches[k].centroid);
        }
        (
            by_tree.iter().filter(|e| e.is_hidden()).count(),
            by_tree.iter().filter(|e| e.is_partial()).count(),
        )
    }

    /// A room [0,12]^3 facing in; on its floor a grid of boxes of varied
    /// sizes, some overlapping their neighbours, some stacked; boxes
    /// floating in the room, one inside another, one through a wall.
    fn many_bodies() -> Vec<(DVec3, DVec3, bool)> {
        let mut boxes = vec![(DVec3::ZERO, DVec3::splat(12.0), true)];
        let mut seed = 12_345_u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for i in 0..6 {
            for j in 0..6 {
                let (x, z) = (0.7 + 1.8 * i as f64, 0.6 + 1.8 * j as f64);
                let (w, h, d) = (0.5 + next(), 0.3 + next(), 0.5 + next());
                boxes.push((DVec3::new(x, 0.0, z), DVec3::new(x + w, h, z + d), false));
                if (i + j) % 3 == 0 {
                    // Stacked on it, overhanging.
                    boxes.push((
                        DVec3::new(x + 0.2, h, z - 0.1),
                        DVec3::new(x + w + 0.2, h + 0.4, z + d * 0.5),
                        false,
                    ));
                }
            }
        }
        // Floating, a box inside a box, a box through the back wall.
        boxes.push((DVec3::splat(5.0), DVec3::splat(7.0), false));
        boxes.push((DVec3::splat(5.5), DVec3::splat(6.2), false));
        boxes.push((
            DVec3::new(3.3, 8.0, 11.2),
            DVec3::new(4.4, 9.1, 12.7),
            false,
        ));
        boxes
    }

    #[test]
    fn the_tree_of_boxes_answers_as_every_body_does() {
        let boxes = many_bodies();
        let (hidden, partial) = tree_against_every_body(&scene(&boxes), 0.35);
        assert!(
            hidden > 100 && partial > 100,
            "{hidden} hidden, {partial} partly"
        );
        // An inside-out box in the room (its solid is everything outside
        // it), and a second room beside the first, facing in (whose solid
        // holds the first room): nearly everything is hidden.
        let mut inside_out = boxes.clone();
        inside_out.push((DVec3::new(8.0, 2.0, 2.0), DVec3::new(9.0, 3.5, 3.0), true));
        // A bar through its wall: exposed inside it, hidden outside.
        inside_out.push((DVec3::new(8.5, 2.5, 2.3), DVec3::new(9.6, 2.9, 2.7), false));
        let (hidden, partial) = tree_against_every_body(&scene(&inside_out), 0.35);
        assert!(
            hidden > 1000 && partial > 0,
            "{hidden} hidden, {partial} partly"
        );
        let mut two_rooms = boxes;
        two_rooms.push((DVec3::new(13.0, 0.0, 0.0), DVec3::splat(15.0), true));
        two_rooms.push((DVec3::new(13.5, 0.0, 1.0), DVec3::splat(14.0), false));
        let (hidden, _) = tree_against_every_body(&scene(&two_rooms), 0.35);
        assert!(hidden > 1000, "{hidden} hidden");
    }

    #[test]
    fn separate_bodies_and_open_surfaces_hide_nothing() {
        let s = scene(&[
            (DVec3::ZERO, DVec3::splat(4.0), true),
            (DVec3::splat(1.0), DVec3::splat(2.0), false),
        ]);
        let mesh = divide(&s, 0.1).unwrap();
        assert!(exposure(&mesh).unwrap().iter().all(|e| e.fraction == 1.0));
        // An open surface (one face of a box) is no body.
        let mut open = scene(&[(DVec3::ZERO, DVec3::splat(1.0), false)]);
        open.entities[0].triangles.truncate(10);
        let mesh = divide(&open, 0.1).unwrap();
        assert!(exposure(&mesh).unwrap().iter().all(|e| e.fraction == 1.0));
    }
}

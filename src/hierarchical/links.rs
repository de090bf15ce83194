//! Links between nodes of the hierarchy: how one is estimated, and the
//! oracle that decides whether it is fine enough.
//!
//! A link joins two nodes p and q and carries one symmetric coupling
//! G = A_p F_pq = A_q F_qp, so that the light each side gathers through it
//! (G / A_p * B_q and G / A_q * B_p) is exactly reciprocal and the power
//! balance holds by construction. Between two elements G is the mean of
//! Lambert's point-to-polygon factor (`formfactor::analytic`, the CPU
//! engine's kernel) at four points of each side, times the share of four
//! rays between them that pass the source triangles (`mesh::occluders`).
//! Its error bound is the disagreement of the two sides' estimates plus the
//! spread of the point values over each side, plus the whole unoccluded
//! coupling where the rays disagree (an eighth of it where they agree but a
//! triangle may come between). The points are a node's samples with their
//! weights (the shares of its exposed area, [`super::tree`]), so a partly
//! hidden side is sampled on its exposed part; a hidden one (area 0) is
//! never linked. A factor is taken *to* the other side's whole triangle, so
//! the estimate from the side facing a partly hidden partner counts the
//! hidden part as seen (the rays, between exposed points, miss the body
//! that hides it), too large but never too small: where a side is partly
//! hidden the coupling is the smaller of the two sides' estimates (its own,
//! A_exposed times the mean over its exposed part, unless its points
//! overshoot, which then goes into the bound). A link with a cluster uses the far-field
//! kernel between the bounding spheres' centres, P_p(u) P_q(-u) / (pi r^2)
//! with each side's projected area towards the other (an element's exact
//! A max(0, n·u), a cluster's estimate from its axis projections,
//! `Hierarchy::projected`) and r^2 softened by each side's flat extent;
//! its bound is the distance from the coupling to the farther of the
//! kernel's bounds (the projected areas' bounds widened over the cone of
//! directions that join the spheres, at the spheres' gap and farthest
//! distance; down to 0 where something may come between), infinite when
//! the spheres meet.
//!
//! The oracle splits a link when its bound times the light it carries into
//! reflecting surfaces, err * (rho_p B_q + rho_q B_p), exceeds a fraction of
//! the emitted power, and always when the bound is infinite (the link has
//! no estimate); it splits the larger side that has children, and stops at
//! the mesh's patches or when the link budget is spent. A link between two
//! leaves that the oracle would split cannot be: it is estimated once more
//! at sixteen points a side with sixteen rays, and kept as final. A link the budget
//! keeps coarse while its bound is infinite carries the sum of its
//! children's couplings (split further where they meet too), so a budget
//! coarsens the answer without dropping light. A node marked by the factor
//! check (the parent module's `mark_loose_leaves`) also has each link split that
//! misallocates more than the mark's cut to one of its children: the
//! child's factor through it (point factors at the children's centroids;
//! a cluster's children's own far-field couplings) less the node's, which
//! the push, giving every child the node's irradiance, gets wrong.

use super::tree::{Hierarchy, Node, Shape};
use crate::formfactor::analytic::{
    clip_into, point_to_polygon_in_front, point_to_triangle_in_front,
};
use crate::mesh::occluders::{Occluders, PairSpace};
use crate::scene::Rgb;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// One link: nodes `p` and `q`, their coupling G = A_p F_pq = A_q F_qp,
/// and the bound on its error. `p == q` is a self-link (only ever
/// transient: it is expanded into its children's links). A negative error
/// marks a link between two leaves estimated at sixteen points a side
/// (its magnitude: how far that moved the coupling): it is final.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Link {
    pub(crate) p: u32,
    pub(crate) q: u32,
    pub(crate) coupling: f32,
    pub(crate) error: f32,
}

/// Bytes one link costs while refining and solving: the link, its two
/// directed entries, and the link list being rebuilt beside it.
pub(crate) const BYTES_PER_LINK: usize = 2 * std::mem::size_of::<Link>() + 2 * 8;

/// Refinement stops splitting when the link count would pass `limit`.
pub(crate) struct Budget {
    pub(crate) count: AtomicUsize,
    pub(crate) limit: usize,
    pub(crate) hit: AtomicBool,
}

impl Budget {
    /// Reserves `more` links; false (and the budget marked hit) when that
    /// would pass the limit.
    fn reserve(&self, more: usize) -> bool {
        let before = self.count.fetch_add(more, Ordering::Relaxed);
        if before + more > self.limit {
            self.count.fetch_sub(more, Ordering::Relaxed);
            self.hit.store(true, Ordering::Relaxed);
            false
        } else {
            true
        }
    }

    fn release(&self, fewer: usize) {
        self.count.fetch_sub(fewer, Ordering::Relaxed);
    }
}

/// What the oracle reads: the largest radiosity below each node and the
/// power threshold.
pub(crate) struct Oracle<'a> {
    pub(crate) b_max: &'a [Rgb],
    /// Split when err * (rho_p B_q + rho_q B_p) exceeds this (a power).
    pub(crate) threshold: f64,
    /// Per node: split each of its links that misallocates more than this
    /// to one of its children (as a factor), whatever light it carries
    /// (infinite: none; see the parent module's `mark_loose_leaves`).
    pub(crate) cut: &'a [f32],
}

/// Per-thread buffers.
#[derive(Default)]
struct Scratch {
    clipped: Vec<DVec3>,
    stack: Vec<usize>,
}

/// Estimates links and refines them.
pub(crate) struct Linker<'a> {
    pub(crate) hierarchy: &'a Hierarchy,
    /// The source triangles, for rays; `None` when the scene is a convex
    /// enclosure (nothing can come between two surfaces).
    pub(crate) occluders: Option<Occluders>,
    /// Plane tolerance as a distance.
    pub(crate) tolerance: f64,
    pub(crate) refinements: AtomicUsize,
    pub(crate) evaluations: AtomicUsize,
}

/// Levels of refinement near the top handed to other threads.
const PARALLEL_LEVELS: u32 = 12;

impl Linker<'_> {
    /// The link between `p` and `q`, estimated.
    fn link(&self, p: u32, q: u32, scratch: &mut Scratch) -> Link {
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        let (a, b) = (
            &self.hierarchy.nodes[p as usize],
            &self.hierarchy.nodes[q as usize],
        );
        let (coupling, error) = if a.is_element() && b.is_element() {
            self.element_pair(p, q, scratch)
        } else {
            self.cluster_pair(p, q, scratch)
        };
        Link {
            p,
            q,
            coupling: coupling as f32,
            error: error.min(f32::MAX as f64) as f32,
        }
    }

    /// Every pair of `roots` (no clustering), estimated.
    pub(crate) fn all_pairs(&self, roots: &[u32]) -> Vec<Link> {
        (0..roots.len())
            .into_par_iter()
            .flat_map_iter(|i| {
                let mut scratch = Scratch::default();
                roots[i + 1..]
                    .iter()
                    .map(|&q| self.link(roots[i], q, &mut scratch))
                    .filter(|l| l.coupling > 0.0 || l.error > 0.0)
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// Refines every link of `links` as the oracle says.
    pub(crate) fn refine_all(&self, links: &[Link], oracle: &Oracle, budget: &Budget) -> Vec<Link> {
        let parts: Vec<Vec<Link>> = links
            .par_chunks(256)
            .map(|chunk| {
                let mut scratch = Scratch::default();
                let mut out = Vec::with_capacity(chunk.len());
                for &link in chunk {
                    self.refine(link, 0, oracle, budget, &mut out, &mut scratch);
                }
                out
            })
            .collect();
        let total = parts.iter().map(Vec::len).sum();
        let mut out = Vec::with_capacity(total);
        for part in parts {
            out.extend(part);
        }
        out
    }

    /// Refines one link into `out`.
    fn refine(
        &self,
        link: Link,
        level: u32,
        oracle: &Oracle,
        budget: &Budget,
        out: &mut Vec<Link>,
        scratch: &mut Scratch,
    ) {
        let h = self.hierarchy;
        if link.p == link.q {
            // A node with itself: a flat element sends nothing to itself; a
            // cluster's children are linked with each other and themselves.
            let children = h.children(link.p);
            budget.release(1);
            if children.is_empty() || h.nodes[link.p as usize].is_element() {
                return;
            }
            let mut pairs = Vec::with_capacity(children.len() * (children.len() + 1) / 2);
            for (i, &a) in children.iter().enumerate() {
                for &b in &children[i..] {
                    pairs.push((a, b));
                }
            }
            budget.count.fetch_add(pairs.len(), Ordering::Relaxed);
            self.refinements.fetch_add(1, Ordering::Relaxed);
            self.refine_pairs(&pairs, level, oracle, budget, out, scratch);
            return;
        }
        if link.coupling == 0.0 && link.error == 0.0 {
            budget.release(1);
            return;
        }
        let (a, b) = (&h.nodes[link.p as usize], &h.nodes[link.q as usize]);
        let forced = |r: u32, o: u32, node: &Node, scratch: &mut Scratch| {
            let cut = oracle.cut[r as usize];
            node.child_count > 0
                && cut.is_finite()
                && self.misallocation(&link, r, o, &mut scratch.clipped) > cut as f64
        };
        let forced_p = forced(link.p, link.q, a, scratch);
        let forced_q = forced(link.q, link.p, b, scratch);
        let split_p = if self.wants_split(&link, a, b, oracle) {
            match split_first(a, b) {
                None => {
                    // Two leaves: the mesh ends here, so the link takes
                    // sixteen points and rays a side instead of a split,
                    // once (its bound then the change, marked final).
                    let (coupling, change) = self.element_pair_fine(&link, scratch);
                    out.push(Link {
                        coupling: coupling as f32,
                        error: -(change as f32),
                        ..link
                    });
                    return;
                }
                Some(split_p) => split_p,
            }
        } else if forced_p || forced_q {
            forced_p && (!forced_q || a.area >= b.area)
        } else {
            out.push(link);
            return;
        };
        let (split, other) = if split_p {
            (link.p, link.q)
        } else {
            (link.q, link.p)
        };
        let children = h.children(split);
        if !budget.reserve(children.len() - 1) {
            // Kept coarse: a link whose bound is infinite (its sides'
            // spheres meet) has no estimate of its own, so it carries the
            // sum of its children's, split further where they meet too.
            let mut link = link;
            if link.error == f32::MAX {
                let sum: f64 = children
                    .iter()
                    .map(|&c| self.coupling_below(c, other, scratch))
                    .sum();
                link.coupling = sum as f32;
            }
            out.push(link);
            return;
        }
        self.refinements.fetch_add(1, Ordering::Relaxed);
        let pairs: Vec<(u32, u32)> = children.iter().map(|&c| (c, other)).collect();
        self.refine_pairs(&pairs, level, oracle, budget, out, scratch);
    }

    /// Estimates and refines the links of `pairs` (a self-link where both
    /// are one node), in parallel near the top of the refinement.
    fn refine_pairs(
        &self,
        pairs: &[(u32, u32)],
        level: u32,
        oracle: &Oracle,
        budget: &Budget,
        out: &mut Vec<Link>,
        scratch: &mut Scratch,
    ) {
        let make = |(a, b): (u32, u32), scratch: &mut Scratch| {
            if a == b {
                Link {
                    p: a,
                    q: a,
                    coupling: 0.0,
                    error: f32::MAX,
                }
            } else {
                self.link(a, b, scratch)
            }
        };
        if level < PARALLEL_LEVELS {
            let parts: Vec<Vec<Link>> = pairs
                .par_iter()
                .map(|&pair| {
                    let mut scratch = Scratch::default();
                    let mut part = Vec::new();
                    let link = make(pair, &mut scratch);
                    self.refine(link, level + 1, oracle, budget, &mut part, &mut scratch);
                    part
                })
                .collect();
            for part in parts {
                out.extend(part);
            }
        } else {
            for &pair in pairs {
                let link = make(pair, scratch);
                self.refine(link, level + 1, oracle, budget, out, scratch);
            }
        }
    }

    /// The coupling between `p` and `q` without making links: the link's
    /// estimate where its bound is finite, else the sum over the larger
    /// side's children (two elements always have an estimate, so this
    /// ends). `p` and `q` are never one node nor one above the other.
    fn coupling_below(&self, p: u32, q: u32, scratch: &mut Scratch) -> f64 {
        let link = self.link(p, q, scratch);
        if link.error != f32::MAX {
            return link.coupling as f64;
        }
        let h = self.hierarchy;
        let (a, b) = (&h.nodes[p as usize], &h.nodes[q as usize]);
        let Some(split_p) = split_first(a, b) else {
            return link.coupling as f64;
        };
        let (split, other) = if split_p { (p, q) } else { (q, p) };
        h.children(split)
            .iter()
            .map(|&c| self.coupling_below(c, other, scratch))
            .sum()
    }

    /// The oracle: the link's error bound times the light it carries into
    /// reflecting surfaces, against the threshold. A link whose bound is
    /// infinite (its sides' spheres meet: it has no estimate) is always
    /// split, whatever it carries.
    fn wants_split(&self, link: &Link, a: &Node, b: &Node, oracle: &Oracle) -> bool {
        if link.error == f32::MAX {
            return true;
        }
        if link.error < 0.0 {
            // Two leaves already estimated at sixteen points a side.
            return false;
        }
        let (bp, bq) = (oracle.b_max[link.p as usize], oracle.b_max[link.q as usize]);
        let carried = (0..3)
            .map(|c| a.reflectivity[c] * bq[c] + b.reflectivity[c] * bp[c])
            .fold(0.0, f64::max);
        link.error as f64 * carried > oracle.threshold
    }

    /// Two elements: point-to-polygon factors at four points of each side,
    /// rays for visibility.
    fn element_pair(&self, p: u32, q: u32, scratch: &mut Scratch) -> (f64, f64) {
        let (a, b) = (
            &self.hierarchy.nodes[p as usize],
            &self.hierarchy.nodes[q as usize],
        );
        let (Some((av, an)), Some((bv, bn))) = (a.triangle(), b.triangle()) else {
            unreachable!("element_pair takes two elements")
        };
        let tol = self.tolerance;
        // A hidden side takes no part.
        if a.area <= 0.0 || b.area <= 0.0 {
            return (0.0, 0.0);
        }
        // Each must reach in front of the other's plane.
        if bv.iter().all(|&v| an.dot(v - av[0]) <= tol)
            || av.iter().all(|&v| bn.dot(v - bv[0]) <= tol)
        {
            return (0.0, 0.0);
        }
        let fa = point_factors(&a.samples, an, &bv, bn, &mut scratch.clipped);
        let fb = point_factors(&b.samples, bn, &av, an, &mut scratch.clipped);
        let (mut ga, mut gb) = (
            a.area * weighted_mean(&fa, &a.weights),
            b.area * weighted_mean(&fb, &b.weights),
        );
        let (sa, sb) = (spread(&fa, &a.weights), spread(&fb, &b.weights));
        // Near pairs (a shared edge's logarithmic kink): the four points
        // disagree strongly, so the means take sixteen points a side (the
        // bound keeps the four points' spread).
        if sa > 0.25 * ga / a.area || sb > 0.25 * gb / b.area {
            ga = a.area * self.fine_mean(p, an, &bv, bn, scratch);
            gb = b.area * self.fine_mean(q, bn, &av, an, scratch);
        }
        let (unoccluded, disagreement) = one_coupling(a.partial, b.partial, ga, gb);
        let mut error = disagreement + 0.5 * (a.area * sa + b.area * sb);
        let mut coupling = unoccluded;
        if unoccluded > 0.0 {
            if let Some(occluders) = &self.occluders {
                let space = pair_space(a, b, (&av, an), (&bv, bn), tol);
                if occluders.may_block(&space, &mut scratch.stack) {
                    let (mut passed, mut blocked) = (0u32, 0u32);
                    let (pa, pb) = (ray_ends(a), ray_ends(b));
                    for k in 0..4 {
                        let ((x, xs), (y, ys)) = (pa[k], pb[k]);
                        if an.dot(y - x) <= 0.0 || bn.dot(x - y) <= 0.0 {
                            continue;
                        }
                        if occluders.blocked(x, y, xs, ys, &mut scratch.stack) {
                            blocked += 1;
                        } else {
                            passed += 1;
                        }
                    }
                    let tested = passed + blocked;
                    if tested > 0 {
                        coupling = unoccluded * passed as f64 / tested as f64;
                        error += if passed > 0 && blocked > 0 {
                            unoccluded
                        } else {
                            unoccluded / 8.0
                        };
                    }
                }
            }
        }
        (coupling, error)
    }

    /// The mean factor from sixteen points of element `from` (with their
    /// weights: [`Hierarchy::fine_points`]) to the triangle `to`.
    fn fine_mean(
        &self,
        from: u32,
        n: DVec3,
        to: &[DVec3; 3],
        to_normal: DVec3,
        scratch: &mut Scratch,
    ) -> f64 {
        let (points, weights) = self.hierarchy.fine_points(from);
        let f = point_factors(&points, n, to, to_normal, &mut scratch.clipped);
        weighted_mean(&f, &weights)
    }

    /// Two leaves whose link the oracle would split: sixteen points a side
    /// ([`super::tree::Hierarchy::fine_points`]) for the factors, sixteen
    /// rays between them; returns the coupling and how far it moved from
    /// the link's.
    fn element_pair_fine(&self, link: &Link, scratch: &mut Scratch) -> (f64, f64) {
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        let (p, q) = (link.p, link.q);
        let h = self.hierarchy;
        let (a, b) = (&h.nodes[p as usize], &h.nodes[q as usize]);
        let (Some((av, an)), Some((bv, bn))) = (a.triangle(), b.triangle()) else {
            return (0.0, 0.0);
        };
        let (pa, wa) = h.fine_points(p);
        let (pb, wb) = h.fine_points(q);
        let fa = point_factors(&pa, an, &bv, bn, &mut scratch.clipped);
        let fb = point_factors(&pb, bn, &av, an, &mut scratch.clipped);
        let ga = a.area * weighted_mean(&fa, &wa);
        let gb = b.area * weighted_mean(&fb, &wb);
        let (unoccluded, _) = one_coupling(a.partial, b.partial, ga, gb);
        let mut coupling = unoccluded;
        if unoccluded > 0.0 {
            if let Some(occluders) = &self.occluders {
                let space = pair_space(a, b, (&av, an), (&bv, bn), self.tolerance);
                if occluders.may_block(&space, &mut scratch.stack) {
                    let ua: Vec<usize> = (0..16).filter(|&k| wa[k] > 0.0).collect();
                    let ub: Vec<usize> = (0..16).filter(|&k| wb[k] > 0.0).collect();
                    let (mut passed, mut tested) = (0u32, 0u32);
                    if !ua.is_empty() && !ub.is_empty() {
                        for k in 0..16 {
                            let (x, y) = (pa[ua[k % ua.len()]], pb[ub[(5 * k) % ub.len()]]);
                            if an.dot(y - x) <= 0.0 || bn.dot(x - y) <= 0.0 {
                                continue;
                            }
                            tested += 1;
                            if !occluders.blocked(
                                x,
                                y,
                                a.sample_sources[0],
                                b.sample_sources[0],
                                &mut scratch.stack,
                            ) {
                                passed += 1;
                            }
                        }
                    }
                    if tested > 0 {
                        coupling = unoccluded * passed as f64 / tested as f64;
                    }
                }
            }
        }
        (coupling, (coupling - link.coupling as f64).abs())
    }

    /// The unoccluded far-field kernel between nodes `p` and `q`:
    /// G = P_p(u) P_q(-u) / (pi r^2) between the spheres' centres (u the
    /// direction from p's to q's, P a node's projected area,
    /// [`Hierarchy::projected`]), and bounds on the exact
    /// integral of cos cos / (pi d^2) over the two: the projected areas'
    /// bounds widened by A sin(alpha) for the directions alpha off u that
    /// join the spheres, over the spheres' nearest and farthest distances.
    /// `None` where the spheres meet (no estimate). One expression for
    /// (p, q) and (q, p): symmetric.
    pub(crate) fn far_field(&self, p: u32, q: u32) -> Option<FarField> {
        let h = self.hierarchy;
        let (a, b) = (&h.nodes[p as usize], &h.nodes[q as usize]);
        let d = b.centre - a.centre;
        let r = d.length();
        let gap = r - a.radius - b.radius;
        if gap <= 0.0 || r <= 0.0 {
            return None;
        }
        let u = d / r;
        let reach = ((a.radius + b.radius) / r).min(1.0);
        // (estimate, lower, upper) of the projected area over the cone.
        let side = |n: u32, node: &Node, towards: DVec3| match node.shape {
            Shape::Element { normal, .. } => {
                let c = normal.dot(towards);
                (
                    node.area * c.max(0.0),
                    node.area * (c - reach).max(0.0),
                    node.area * (c + reach).clamp(0.0, 1.0),
                )
            }
            Shape::Cluster => {
                let pr = h.projected(n, towards);
                (
                    pr.estimate,
                    (pr.lower - node.area * reach).max(0.0),
                    (pr.upper + node.area * reach).min(node.area),
                )
            }
        };
        let (ea, la, ua) = side(p, a, u);
        let (eb, lb, ub) = side(q, b, -u);
        let far = r + a.radius + b.radius;
        // The estimate's distance, softened by each side's flat extent:
        // between coaxial discs of radii R1, R2 cos cos / (pi d^2)
        // averages close to 1 / (pi (r^2 + R1^2 + R2^2)) (a point facing a
        // disc: exactly), while an isotropic cluster (a sphere) seen from
        // a point is exactly its centre's far field.
        let soft = r * r + h.flat_extent_squared(p) + h.flat_extent_squared(q);
        Some(FarField {
            estimate: ea * eb / (PI * soft),
            lower: la * lb / (PI * far * far),
            upper: ua * ub / (PI * gap * gap),
        })
    }

    /// A link with a cluster on one side at least: the far-field kernel
    /// ([`Self::far_field`]) times the rays' share; its bound the distance
    /// from the coupling to the kernel's farther bound (down to 0 where
    /// something may come between).
    fn cluster_pair(&self, p: u32, q: u32, scratch: &mut Scratch) -> (f64, f64) {
        let h = self.hierarchy;
        let (a, b) = (&h.nodes[p as usize], &h.nodes[q as usize]);
        // A hidden side takes no part.
        if a.area <= 0.0 || b.area <= 0.0 {
            return (0.0, 0.0);
        }
        let Some(far) = self.far_field(p, q) else {
            return (0.0, f64::MAX);
        };
        if far.upper == 0.0 {
            return (0.0, 0.0);
        }
        let estimate = far.estimate;
        let mut coupling = estimate;
        if estimate > 0.0 {
            if let Some(occluders) = &self.occluders {
                let (mut passed, mut tested) = (0u32, 0u32);
                let (pa, pb) = (ray_ends(a), ray_ends(b));
                for k in 0..4 {
                    let ((x, xs), (y, ys)) = (pa[k], pb[k]);
                    let faces = |node: &Node, from: DVec3, to: DVec3| match node.shape {
                        Shape::Element { normal, .. } => normal.dot(to - from) > 0.0,
                        Shape::Cluster => true,
                    };
                    if !faces(a, x, y) || !faces(b, y, x) {
                        continue;
                    }
                    tested += 1;
                    if !occluders.blocked(x, y, xs, ys, &mut scratch.stack) {
                        passed += 1;
                    }
                }
                if tested > 0 {
                    coupling = estimate * passed as f64 / tested as f64;
                }
            }
        }
        let lower = if self.occluders.is_some() {
            0.0
        } else {
            far.lower
        };
        (coupling, (far.upper - coupling).max(coupling - lower))
    }
}

/// The far-field kernel's estimate and bounds (`Linker::far_field`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct FarField {
    pub(crate) estimate: f64,
    pub(crate) lower: f64,
    pub(crate) upper: f64,
}

impl Linker<'_> {
    /// Per node with children: how much each child's factor through the
    /// node's own links differs from the node's (what the push, which gives
    /// every child the node's irradiance, misallocates), signed
    /// (`Self::deviation`), and per node the part without such an
    /// estimate: the bounds over the area of its links whose children's
    /// spheres meet the other side's.
    pub(crate) fn child_deviations(&self, links: &[Link]) -> Deviations {
        let h = self.hierarchy;
        let n = h.nodes.len();
        let zero = || Deviations {
            signed: vec![[0.0f64; 4]; n],
            unsigned: vec![0.0; n],
        };
        // Per thread dense sums (a list of entries would take two per link).
        links
            .par_chunks(1024)
            .fold(
                || (zero(), Vec::new()),
                |(mut out, mut clipped), chunk| {
                    for l in chunk {
                        for (r, o) in [(l.p, l.q), (l.q, l.p)] {
                            let node = &h.nodes[r as usize];
                            match self.deviation(l, r, o, &mut clipped) {
                                Some(d) => {
                                    for (sum, v) in out.signed[r as usize].iter_mut().zip(d) {
                                        *sum += v;
                                    }
                                }
                                None if !node.is_element() => {
                                    out.unsigned[r as usize] += l.error as f64 / node.area;
                                }
                                None => {}
                            }
                        }
                    }
                    (out, clipped)
                },
            )
            .map(|(out, _)| out)
            .reduce(zero, |mut a, b| {
                for (x, y) in a.signed.iter_mut().zip(&b.signed) {
                    for k in 0..4 {
                        x[k] += y[k];
                    }
                }
                for (x, y) in a.unsigned.iter_mut().zip(&b.unsigned) {
                    *x += y;
                }
                a
            })
    }

    /// What link `l` misallocates to each child of its side `r` (`o` the
    /// other side): the child's factor to `o` less `r`'s. At an element,
    /// from the point factors at the children's centroids scaled to the
    /// coupling (towards a cluster: cos / d^2 times the cluster's
    /// projected area towards the point); at a cluster, each child's own
    /// far-field factor (times the link's share of rays that pass) less the
    /// link's factor, `None` where a child's sphere meets `o`'s.
    fn deviation(&self, l: &Link, r: u32, o: u32, clipped: &mut Vec<DVec3>) -> Option<[f64; 4]> {
        let h = self.hierarchy;
        let (rn, on) = (&h.nodes[r as usize], &h.nodes[o as usize]);
        if rn.child_count == 0 || l.coupling <= 0.0 || l.error == f32::MAX {
            return None;
        }
        let Shape::Element { normal, .. } = rn.shape else {
            let parent = self.far_field(r, o)?;
            if parent.estimate <= 0.0 {
                return None;
            }
            let share = l.coupling as f64 / parent.estimate;
            let own = l.coupling as f64 / rn.area;
            let mut d = [0.0; 4];
            for (k, &c) in h.children(r).iter().take(4).enumerate() {
                let child = self.far_field(c, o)?;
                d[k] = share * child.estimate / h.nodes[c as usize].area - own;
            }
            return Some(d);
        };
        if rn.child_count != 4 {
            return None;
        }
        let f = match on.shape {
            Shape::Element {
                vertices,
                normal: on_normal,
            } => point_factors(&rn.samples, normal, &vertices, on_normal, clipped),
            Shape::Cluster => rn.samples.map(|x| {
                let d = on.centre - x;
                let r2 = d.length_squared();
                if r2 > 0.0 {
                    let u = d / r2.sqrt();
                    normal.dot(u).max(0.0) * h.projected(o, -u).estimate / r2
                } else {
                    0.0
                }
            }),
        };
        let m = weighted_mean(&f, &rn.weights);
        (m > 0.0).then(|| {
            let factor = l.coupling as f64 / rn.area;
            // A hidden child is given nothing: it misallocates nothing.
            std::array::from_fn(|k| {
                if rn.weights[k] > 0.0 {
                    factor * (f[k] / m - 1.0)
                } else {
                    0.0
                }
            })
        })
    }

    /// The largest misallocation of link `l` to a child of its side `r`,
    /// as a factor: from `Self::deviation`, else (a cluster whose
    /// children's spheres meet the other side) the link's bound over the
    /// area.
    fn misallocation(&self, l: &Link, r: u32, o: u32, clipped: &mut Vec<DVec3>) -> f64 {
        let rn = &self.hierarchy.nodes[r as usize];
        match self.deviation(l, r, o, clipped) {
            Some(d) => d.iter().fold(0.0, |m, v| m.max(v.abs())),
            None if rn.is_element() => 0.0,
            None => l.error as f64 / rn.area,
        }
    }
}

/// What the factor check reads (`Linker::child_deviations`): per node,
/// each child's signed misallocation, and the unsigned part (bounds as
/// factors) of the cluster links whose children have no estimate.
pub(crate) struct Deviations {
    pub(crate) signed: Vec<[f64; 4]>,
    pub(crate) unsigned: Vec<f64>,
}

/// The factor from each point of `points` (on a surface with normal `n`)
/// to the triangle `to` (normal `to_normal`): 0 from behind `to`'s plane;
/// `to` clipped to the point's front half space where it reaches behind.
fn point_factors<const N: usize>(
    points: &[DVec3; N],
    n: DVec3,
    to: &[DVec3; 3],
    to_normal: DVec3,
    clipped: &mut Vec<DVec3>,
) -> [f64; N] {
    points.map(|x| {
        if to_normal.dot(x - to[0]) <= 0.0 {
            0.0
        } else if to.iter().all(|&v| n.dot(v - x) >= 0.0) {
            point_to_triangle_in_front(x, n, to)
        } else {
            clip_into(x, n, to, clipped);
            point_to_polygon_in_front(x, n, clipped)
        }
    })
}

/// The mean of `values` with `weights` (which sum to 1, or are all 0: a
/// hidden side, mean 0).
fn weighted_mean<const N: usize>(values: &[f64; N], weights: &[f64; N]) -> f64 {
    values.iter().zip(weights).map(|(v, w)| v * w).sum()
}

/// max - min of the values that stand for some area.
fn spread<const N: usize>(values: &[f64; N], weights: &[f64; N]) -> f64 {
    let (lo, hi) = values
        .iter()
        .zip(weights)
        .filter(|(_, &w)| w > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (&v, _)| {
            (lo.min(v), hi.max(v))
        });
    if hi >= lo {
        hi - lo
    } else {
        0.0
    }
}

/// The coupling of two elements from the two sides' estimates G_a =
/// A_a mean F_a->b and G_b, with what their disagreement adds to the
/// bound. A factor is taken *to* the other side's whole triangle, so the
/// estimate from a side whose partner is partly hidden counts the hidden
/// part as seen (the rays, between exposed points, do not see the body
/// that hides it): the other side's estimate is then too large, never too
/// small, so where one side is partly hidden the coupling is the smaller
/// of the two (its own, unless its four points overshoot, as beside a
/// contact where they stand under a small partner: then the other's, and
/// the overshoot is in the bound), where both are, the smaller too; where
/// neither is, the mean, and the disagreement bounds the error.
fn one_coupling(a_partial: bool, b_partial: bool, ga: f64, gb: f64) -> (f64, f64) {
    match (a_partial, b_partial) {
        (false, false) => (0.5 * (ga + gb), (ga - gb).abs()),
        (true, false) => (ga.min(gb), (ga - gb).max(0.0)),
        (false, true) => (ga.min(gb), (gb - ga).max(0.0)),
        (true, true) => (ga.min(gb), 0.0),
    }
}

/// The space between two elements that an occluder must reach to block a
/// ray between them: their joint box, in front of both planes.
fn pair_space(
    a: &Node,
    b: &Node,
    (av, an): (&[DVec3; 3], DVec3),
    (bv, bn): (&[DVec3; 3], DVec3),
    tol: f64,
) -> PairSpace {
    let (lo, hi) = av
        .iter()
        .chain(bv)
        .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    PairSpace {
        lo,
        hi,
        planes: [(an, av[0]), (bn, bv[0])],
        pair: [a.sample_sources[0], b.sample_sources[0]],
        tol,
    }
}

/// Four ends of rays on `node`: its samples that stand for some area
/// (repeated in turn where fewer than four do), with their source
/// triangles.
fn ray_ends(node: &Node) -> [(DVec3, u32); 4] {
    let mut ends = [(node.samples[0], node.sample_sources[0]); 4];
    let usable: Vec<usize> = (0..4).filter(|&k| node.weights[k] > 0.0).collect();
    if usable.len() == 4 || usable.is_empty() {
        for (k, end) in ends.iter_mut().enumerate() {
            *end = (node.samples[k], node.sample_sources[k]);
        }
    } else {
        for (k, end) in ends.iter_mut().enumerate() {
            let j = usable[k % usable.len()];
            *end = (node.samples[j], node.sample_sources[j]);
        }
    }
    ends
}

/// Which side of a link between `a` and `b` splits: the larger that has
/// children (`Some(true)`: `a`), or `None` when neither has.
fn split_first(a: &Node, b: &Node) -> Option<bool> {
    match (a.child_count > 0, b.child_count > 0) {
        (false, false) => None,
        (true, false) => Some(true),
        (false, true) => Some(false),
        (true, true) => Some(a.area >= b.area),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formfactor::analytic::{parallel_rectangles, perpendicular_rectangles};
    use crate::mesh::divide;
    use crate::scene::{shapes, Material};

    /// The total coupling between the two entities of `scene` after
    /// refining every link against B = 1, rho = 1 everywhere, over the
    /// first entity's area: F from the first to the second.
    fn refined_factor(
        scene: &crate::scene::Scene,
        divide_area: f64,
        threshold: f64,
    ) -> (f64, usize) {
        let mut white = scene.clone();
        for t in white.entities.iter_mut().flat_map(|e| &mut e.triangles) {
            t.material.reflectivity = Rgb::splat(1.0);
        }
        let mesh = divide(&white, divide_area).unwrap();
        let h = Hierarchy::new(&mesh, false);
        let linker = Linker {
            hierarchy: &h,
            occluders: None,
            tolerance: 1e-12,
            refinements: AtomicUsize::new(0),
            evaluations: AtomicUsize::new(0),
        };
        let b_max = vec![Rgb::splat(1.0); h.nodes.len()];
        let cut = vec![f32::INFINITY; h.nodes.len()];
        let oracle = Oracle {
            b_max: &b_max,
            threshold,
            cut: &cut,
        };
        let initial = linker.all_pairs(&h.roots);
        let budget = Budget {
            count: AtomicUsize::new(initial.len()),
            limit: usize::MAX,
            hit: AtomicBool::new(false),
        };
        let links = linker.refine_all(&initial, &oracle, &budget);
        let first = mesh.entity_patch_ranges()[0].clone();
        let first_sources: Vec<u32> = (0..mesh.sources().len() as u32)
            .filter(|&s| mesh.sources()[s as usize].entity.0 == 0)
            .collect();
        let on_first = |n: u32| first_sources.contains(&h.nodes[n as usize].sample_sources[0]);
        let area: f64 = first.map(|i| mesh.patches()[i as usize].area).sum();
        let coupling: f64 = links
            .iter()
            .filter(|l| on_first(l.p) != on_first(l.q))
            .map(|l| l.coupling as f64)
            .sum();
        (coupling / area, links.len())
    }

    #[test]
    fn refined_links_sum_to_the_catalogue_factors() {
        let white = Material::default();
        let cases = [
            (
                "parallel squares",
                shapes::parallel_squares(1.0, 1.0, white),
                parallel_rectangles(1.0, 1.0, 1.0),
            ),
            (
                "perpendicular rectangles",
                shapes::perpendicular_rectangles(1.0, 1.0, 1.0, white),
                perpendicular_rectangles(1.0, 1.0, 1.0),
            ),
        ];
        for (name, scene, exact) in cases {
            let (coarse, coarse_links) = refined_factor(&scene, 1.0 / 1024.0, 1e-2);
            let (fine, fine_links) = refined_factor(&scene, 1.0 / 1024.0, 1e-5);
            let (ec, ef) = ((coarse - exact).abs() / exact, (fine - exact).abs() / exact);
            eprintln!(
                "{name}: exact {exact:.5}; {coarse_links} links {coarse:.5} ({ec:.2e}), \
                 {fine_links} links {fine:.5} ({ef:.2e})"
            );
            assert!(fine_links > coarse_links);
            assert!(ef < 5e-3, "{name}: {fine} against {exact}");
            assert!(ef <= ec + 1e-4, "{name}: refining should not move away");
        }
    }
}

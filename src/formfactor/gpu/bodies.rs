//! The closed convex bodies among the entities (globes, cuboids, capped
//! barrels), whose back faces seen from outside are hidden by their front
//! faces and need not be drawn.

use super::*;

/// The entities that are closed convex bodies with their faces turned
/// outwards (globes, cuboids, capped barrels): seen from a point outside
/// one, every back face lies behind a front face of the same body, so it
/// can be left undrawn. An entity qualifies when every edge of its source
/// triangles is shared, in opposite directions, by exactly two of them, and
/// no vertex lies in front of any triangle's plane by more than a
/// billionth of the body's size.
#[derive(Debug, Default)]
pub(super) struct ConvexBodies {
    /// For every source triangle: the body it bounds, or `u32::MAX`.
    pub(super) body_of: Vec<u32>,
    /// Outward unit normal n and offset n . p of every source triangle of
    /// a body (unused for the others).
    pub(super) planes: Vec<(DVec3, f64)>,
    /// Per body: its triangles and the distance within which a point
    /// counts as on a plane.
    pub(super) bodies: Vec<(Vec<u32>, f64)>,
}

/// The most source triangles an entity may have to be tested as a convex
/// body (the test compares every vertex with every plane): globes, barrels
/// and cuboids have hundreds at most; a larger body is drawn whole.
pub(super) const MAX_BODY_TRIANGLES: usize = 2048;

impl ConvexBodies {
    /// No bodies: every back face is drawn.
    pub(super) fn none(triangle_count: usize) -> ConvexBodies {
        ConvexBodies {
            body_of: vec![u32::MAX; triangle_count],
            planes: Vec::new(),
            bodies: Vec::new(),
        }
    }

    pub(super) fn find(mesh: &Mesh, vertices: &[DVec3], triangles: &[[u32; 3]]) -> ConvexBodies {
        let mut by_entity: Vec<Vec<u32>> = vec![Vec::new(); mesh.entity_names().len()];
        for (t, source) in mesh.sources().iter().enumerate() {
            if let Some(list) = by_entity.get_mut(source.entity.0 as usize) {
                list.push(t as u32);
            }
        }
        let plane = |t: u32| {
            let [a, b, c] = triangles[t as usize].map(|i| vertices[i as usize]);
            let n = (b - a).cross(c - a).normalize_or_zero();
            (n, n.dot(a))
        };
        let mut found = ConvexBodies {
            body_of: vec![u32::MAX; triangles.len()],
            planes: triangles.iter().map(|_| (DVec3::ZERO, 0.0)).collect(),
            bodies: Vec::new(),
        };
        for list in by_entity {
            if list.len() < 4
                || list.len() > MAX_BODY_TRIANGLES
                || !Self::is_closed(&list, triangles)
            {
                continue;
            }
            let mut corners: Vec<u32> = list.iter().flat_map(|&t| triangles[t as usize]).collect();
            corners.sort_unstable();
            corners.dedup();
            let (lo, hi) = corners.iter().fold(
                (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                |(lo, hi), &i| (lo.min(vertices[i as usize]), hi.max(vertices[i as usize])),
            );
            let tolerance = 1e-9 * (hi - lo).length();
            let convex = list.iter().all(|&t| {
                let (n, d) = plane(t);
                n != DVec3::ZERO
                    && corners
                        .iter()
                        .all(|&i| n.dot(vertices[i as usize]) - d <= tolerance)
            });
            if !convex {
                continue;
            }
            let body = found.bodies.len() as u32;
            for &t in &list {
                found.body_of[t as usize] = body;
                found.planes[t as usize] = plane(t);
            }
            found.bodies.push((list, tolerance));
        }
        found
    }

    /// Whether every edge of the triangles `list` is traversed exactly
    /// once in each direction ([`crate::mesh::weld::edge_counts`]).
    pub(super) fn is_closed(list: &[u32], triangles: &[[u32; 3]]) -> bool {
        crate::mesh::weld::edge_counts(triangles, Some(list)).is_closed()
    }

    /// For every body: whether `eye` lies outside it (strictly in front of
    /// one of its planes).
    pub(super) fn bodies_seen_from_outside(&self, eye: DVec3) -> Vec<bool> {
        self.bodies
            .iter()
            .map(|(list, tolerance)| {
                list.iter().any(|&t| {
                    let (n, d) = self.planes[t as usize];
                    n.dot(eye) - d > *tolerance
                })
            })
            .collect()
    }

    /// Whether source triangle `t` is a back face of a body that `eye` sees
    /// from outside (`outside` from [`ConvexBodies::bodies_seen_from_outside`]).
    #[inline]
    pub(super) fn is_hidden_back_face(&self, t: usize, eye: DVec3, outside: &[bool]) -> bool {
        let body = self.body_of[t];
        if body == u32::MAX || !outside[body as usize] {
            return false;
        }
        let (n, d) = self.planes[t];
        n.dot(eye) - d < 0.0
    }
}

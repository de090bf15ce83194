//! One welding rule for every question rrv asks of a surface's shape:
//! whether a scene is a closed enclosure ([`super::topology`]), which
//! entities are closed convex bodies whose back faces a hemicube need not
//! draw (`formfactor::gpu`), whether a mesh is a convex enclosure that
//! needs no visibility rays (`formfactor::cpu`), and which patch corners
//! meet for vertex colours ([`super::vertex_colors`]). Corners computed
//! through different transforms, or cut from different triangles, differ
//! in their last bits; they are the same point when they lie within
//! [`RELATIVE_WELD_TOLERANCE`] of the extent of what is welded. The weld
//! is by distance (a hash grid finds the candidates), not by rounding to a
//! grid, so two corners a hair apart are welded even when a grid line
//! runs between them. The first corner welded to a point is its position.
//!
//! The candidates come from a grid of cells a few tolerances wide, so that
//! a query looks at the points within a few tolerances only, whatever the
//! shape of the mesh: a grid as coarse as the mean edge held every rim
//! point of a fan (20,000 slivers from one hub, 100 long, 0.03 apart at
//! the rim) in a handful of cells, and welding was quadratic. A second
//! grid, as coarse as the mean edge, serves neighbour queries along edges
//! ([`Welder::grid`]).

use glam::DVec3;
use std::collections::HashMap;

/// Corners nearer than this fraction of the welded extent (the diagonal
/// of their bounding box) are one point.
pub const RELATIVE_WELD_TOLERANCE: f64 = 1e-9;

/// A hash grid of points for neighbour queries.
#[derive(Clone, Debug)]
pub(crate) struct PointGrid {
    cell: f64,
    cells: HashMap<[i64; 3], Vec<u32>>,
}

impl PointGrid {
    /// An empty grid of cubic cells of side `cell`.
    pub(crate) fn new(cell: f64) -> PointGrid {
        PointGrid {
            cell,
            cells: HashMap::new(),
        }
    }

    /// The side of a cell.
    pub(crate) fn cell(&self) -> f64 {
        self.cell
    }

    fn key(&self, p: DVec3) -> [i64; 3] {
        (p / self.cell).floor().as_i64vec3().to_array()
    }

    /// Stores `id` at `p`.
    pub(crate) fn insert(&mut self, p: DVec3, id: u32) {
        let key = self.key(p);
        self.cells.entry(key).or_default().push(id);
    }

    /// Every id stored in a cell that overlaps the box `p ± radius`.
    pub(crate) fn for_each_near(&self, p: DVec3, radius: f64, mut f: impl FnMut(u32)) {
        let lo = self.key(p - DVec3::splat(radius));
        let hi = self.key(p + DVec3::splat(radius));
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    if let Some(ids) = self.cells.get(&[x, y, z]) {
                        ids.iter().for_each(|&id| f(id));
                    }
                }
            }
        }
    }
}

/// The side of a cell of the welding grid, in tolerances: a query of
/// `p ± tolerance` meets at most eight cells.
const WELD_CELLS: f64 = 4.0;

/// Points welded within a distance: [`Welder::point`] gives the id of the
/// point a position welds to, adding one when none is near. Ids count
/// from [`Welder::with_first_id`] (0 by default), so that welders of
/// several parts can number their points in one sequence.
#[derive(Clone, Debug)]
pub(crate) struct Welder {
    grid: PointGrid,
    /// The grid the welding queries use, of cells [`WELD_CELLS`]
    /// tolerances wide.
    fine: PointGrid,
    tolerance: f64,
    first: u32,
    /// The points, each the first position welded to it; point `id` is
    /// `points[id - first]`.
    pub(crate) points: Vec<DVec3>,
}

impl Welder {
    /// A welder for positions within a box of diagonal `diagonal`, whose
    /// grid cells are `cell` wide (the mean edge of what is welded serves;
    /// a cell of 0 or one not much above the tolerance takes the diagonal).
    pub(crate) fn new(diagonal: f64, cell: f64) -> Welder {
        let tolerance = (RELATIVE_WELD_TOLERANCE * diagonal).max(f64::MIN_POSITIVE);
        let cell = if cell.is_finite() && cell > tolerance * 16.0 {
            cell
        } else {
            diagonal.max(1.0)
        };
        Welder {
            grid: PointGrid::new(cell),
            fine: PointGrid::new(tolerance * WELD_CELLS),
            tolerance,
            first: 0,
            points: Vec::new(),
        }
    }

    /// The same welder, numbering its points from `first`.
    pub(crate) fn with_first_id(mut self, first: u32) -> Welder {
        self.first = first;
        self
    }

    /// The distance within which positions weld.
    pub(crate) fn tolerance(&self) -> f64 {
        self.tolerance
    }

    /// The grid of the points, for neighbour queries.
    pub(crate) fn grid(&self) -> &PointGrid {
        &self.grid
    }

    /// The point within the tolerance of `position`, if any (the first
    /// made, when there are several).
    pub(crate) fn find(&self, position: DVec3) -> Option<u32> {
        let mut found: Option<u32> = None;
        self.fine.for_each_near(position, self.tolerance, |id| {
            let point = self.points[(id - self.first) as usize];
            if found.is_none_or(|f| id < f) && point.distance(position) <= self.tolerance {
                found = Some(id);
            }
        });
        found
    }

    /// The point `position` welds to, added when there is none; the
    /// second value says whether it was added.
    pub(crate) fn point(&mut self, position: DVec3) -> (u32, bool) {
        if let Some(id) = self.find(position) {
            return (id, false);
        }
        let id = self.first + self.points.len() as u32;
        self.points.push(position);
        self.grid.insert(position, id);
        self.fine.insert(position, id);
        (id, true)
    }
}

/// Triangles with their corners welded ([`RELATIVE_WELD_TOLERANCE`] of
/// the extent of all of them) into shared vertices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WeldedTriangles {
    /// The distinct points, each the first corner welded to it.
    pub vertices: Vec<DVec3>,
    /// Each triangle's corners as indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
}

/// What [`WeldedTriangles::edges`] counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EdgeCounts {
    /// Distinct undirected edges between two distinct points.
    pub edges: usize,
    /// Edges not traversed exactly once in each direction.
    pub open: usize,
}

impl EdgeCounts {
    /// True when there are edges and each is shared by exactly two
    /// triangles traversing it in opposite directions.
    pub fn is_closed(&self) -> bool {
        self.edges > 0 && self.open == 0
    }
}

impl WeldedTriangles {
    /// Welds the corners of `triangles`.
    pub fn new(triangles: &[[DVec3; 3]]) -> WeldedTriangles {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        let mut edge_sum = 0.0;
        for t in triangles {
            for (k, &v) in t.iter().enumerate() {
                lo = lo.min(v);
                hi = hi.max(v);
                edge_sum += (t[(k + 1) % 3] - v).length();
            }
        }
        if triangles.is_empty() {
            return WeldedTriangles::default();
        }
        let diagonal = (hi - lo).length();
        let mean_edge = edge_sum / (3 * triangles.len()) as f64;
        let mut welder = Welder::new(diagonal, mean_edge);
        let welded = triangles
            .iter()
            .map(|t| t.map(|v| welder.point(v).0))
            .collect();
        WeldedTriangles {
            vertices: welder.points,
            triangles: welded,
        }
    }

    /// Welds `corners`, three per triangle.
    pub fn from_corners(corners: &[DVec3]) -> WeldedTriangles {
        let triangles: Vec<[DVec3; 3]> = corners
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        WeldedTriangles::new(&triangles)
    }

    /// The edges of the triangles `subset` (indices into `triangles`;
    /// `None`: all), and how many are not closed.
    pub fn edges(&self, subset: Option<&[u32]>) -> EdgeCounts {
        edge_counts(&self.triangles, subset)
    }
}

/// The edges of the triangles `subset` of `triangles` (corner indices of
/// welded points; `None`: all), and how many are not traversed exactly
/// once in each direction. An edge whose two ends are one point is no
/// edge.
pub fn edge_counts(triangles: &[[u32; 3]], subset: Option<&[u32]>) -> EdgeCounts {
    // For each undirected edge (a < b): traversals a->b and b->a.
    let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
    let mut count = |t: &[u32; 3]| {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            if a == b {
                continue;
            }
            let entry = edges.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                entry.0 += 1;
            } else {
                entry.1 += 1;
            }
        }
    };
    match subset {
        Some(list) => list.iter().for_each(|&t| count(&triangles[t as usize])),
        None => triangles.iter().for_each(count),
    }
    EdgeCounts {
        edges: edges.len(),
        open: edges
            .values()
            .filter(|&&(f, b)| !(f == 1 && b == 1))
            .count(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 12 triangles of the unit cube, wound outwards.
    fn cube() -> Vec<[DVec3; 3]> {
        let scene = crate::scene::shapes::unit_cube_inward(crate::scene::Material::default());
        scene
            .triangles()
            .map(|t| [t.vertices[0], t.vertices[2], t.vertices[1]])
            .collect()
    }

    #[test]
    fn a_cube_welds_to_eight_points_and_is_closed() {
        let welded = WeldedTriangles::new(&cube());
        assert_eq!(welded.vertices.len(), 8);
        assert_eq!(welded.edges(None), EdgeCounts { edges: 18, open: 0 });
        assert!(welded.edges(None).is_closed());
        // Five faces are open along the missing one's four edges.
        let five: Vec<u32> = (2..12).collect();
        assert_eq!(welded.edges(Some(&five)).open, 4);
    }

    #[test]
    fn corners_a_hair_apart_weld_across_a_grid_line_and_those_farther_do_not() {
        let mut triangles = cube();
        // Corners moved by 1e-12 (under 1e-9 of the diagonal) weld, also
        // where the move crosses a multiple of the cell size; a corner
        // moved by 1e-6 does not, and leaves its edges open.
        for t in triangles.iter_mut().step_by(2) {
            for v in t.iter_mut() {
                *v += DVec3::splat(1e-12) * if v.x > 0.5 { 1.0 } else { -1.0 };
            }
        }
        let welded = WeldedTriangles::new(&triangles);
        assert_eq!(welded.vertices.len(), 8);
        assert!(welded.edges(None).is_closed());
        triangles[0][0] += DVec3::new(1e-6, 0.0, 0.0);
        let apart = WeldedTriangles::new(&triangles);
        assert_eq!(apart.vertices.len(), 9);
        assert!(!apart.edges(None).is_closed());
    }

    #[test]
    fn a_fan_welds_looking_at_a_few_points_a_corner() {
        // 20,000 slivers 100 long from one hub, their rim corners 0.016
        // apart: the mean edge is 67, and a grid of that cell held the
        // whole rim in a few cells.
        let n = 20_000;
        let rim = |k: usize| {
            let a = std::f64::consts::PI * k as f64 / n as f64;
            DVec3::new(100.0 * a.cos(), 100.0 * a.sin(), 0.0)
        };
        let fan: Vec<[DVec3; 3]> = (0..n).map(|k| [DVec3::ZERO, rim(k), rim(k + 1)]).collect();
        let welded = WeldedTriangles::new(&fan);
        assert_eq!(welded.vertices.len(), n + 2);
        assert_eq!(
            welded.edges(None),
            EdgeCounts {
                edges: 2 * n + 1,
                open: n + 2
            }
        );
        let mut welder = Welder::new(200.0, 67.0);
        let mut most = 0;
        for t in &fan {
            for &v in t {
                let mut candidates = 0;
                welder
                    .fine
                    .for_each_near(v, welder.tolerance(), |_| candidates += 1);
                most = most.max(candidates);
                welder.point(v);
            }
        }
        assert_eq!(welder.points.len(), n + 2);
        assert!(most <= 2, "{most} candidates for one corner");
    }

    #[test]
    fn nothing_welds_to_nothing() {
        let welded = WeldedTriangles::new(&[]);
        assert!(welded.vertices.is_empty());
        assert!(!welded.edges(None).is_closed());
    }
}

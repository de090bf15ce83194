//! Smooth colours for display: per-patch radiosity turned into colours at
//! the patch corners, so that a renderer or an exporter can interpolate
//! across each triangle instead of drawing every patch flat.
//!
//! A corner's value is the area-weighted mean of the radiosity of the
//! patches that meet at that point, within one entity, counting only the
//! patches whose normal is within the crease angle of the corner's own
//! patch (so a box keeps its faces distinct while a tessellated sphere
//! shades smoothly). Entities never blend. Patches hidden inside another
//! body ([`Mesh::is_hidden`]) are left out of every colouring and weigh
//! nothing in their neighbours' means; a patch partly inside one weighs its
//! exposed area.
//!
//! Subdivision by area cuts neighbouring source triangles to different
//! depths and leaves T-junctions: a corner of the finer side lies inside an
//! edge of a coarser patch. The coarse patch is drawn with a linear ramp
//! along that edge, so the fine corner takes the value of that ramp at its
//! position; then both sides agree everywhere along the edge and no seam
//! shows. Chains of T-junctions (three or more depths meeting) are resolved
//! by repeating the step until nothing changes.
//!
//! The same module holds the two other colourings a viewer offers (flat,
//! one colour per patch; two-level, a patch's own value at its centre and
//! the interpolated values at its corners). Tone mapping and sRGB encoding,
//! which turn these values into display colours, are the rendering side's
//! (`render::tone`).

use super::weld::Welder;
use super::{Mesh, PatchId};
use crate::scene::Rgb;
use glam::DVec3;
use std::collections::HashMap;
use std::ops::Range;

/// The crease angle used when none is given: patches whose normals differ
/// by more than this many degrees keep separate corner values.
pub const DEFAULT_CREASE_ANGLE_DEGREES: f64 = 30.0;

/// How many rounds of T-junction resolution are tried at most; each round
/// settles one more level of a chain of T-junctions.
const MAX_T_JUNCTION_ROUNDS: usize = 32;

/// What can be wrong with a request for vertex colours or tone mapping.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum VertexColorError {
    /// The radiosity array does not have one entry per patch.
    #[error("radiosity has {got} entries but the mesh has {patches} patches")]
    RadiosityLength {
        /// Entries given.
        got: usize,
        /// Patches in the mesh.
        patches: usize,
    },
    /// The crease angle is outside [0, 180] degrees or not a number.
    #[error("crease angle must be between 0 and 180 degrees, got {0}")]
    CreaseAngle(f64),
    /// The exposure is not a positive finite number.
    #[error("exposure must be a positive finite number, got {0}")]
    Exposure(f64),
    /// A radiosity value is negative, infinite or not a number.
    #[error("patch {patch} has radiosity {value:?}, which is not a finite non-negative colour")]
    BadRadiosity {
        /// The patch.
        patch: usize,
        /// Its value.
        value: [f64; 3],
    },
}

/// How colours are laid on the triangles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ColorMode {
    /// One colour per patch: every patch gets three vertices of its own.
    Flat,
    /// Interpolated corner values (crease- and T-junction-aware), vertices
    /// shared where the values agree.
    #[default]
    Interpolated,
    /// The viewer's two-level interpolation: each patch is drawn as three
    /// triangles fanned around its centroid; the centroid carries the
    /// patch's own radiosity and the corners the interpolated values. Edges
    /// depend only on corner values, so the picture stays continuous, while
    /// each patch's own value still shows at its centre (the rendered mean
    /// over a patch is B/3 plus two thirds of the mean of its corners).
    TwoLevel,
}

/// Parameters of the interpolation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct VertexColorOptions {
    /// Patches whose normals differ by more than this (degrees) do not
    /// blend at a shared corner.
    pub crease_angle_degrees: f64,
}

impl Default for VertexColorOptions {
    fn default() -> Self {
        VertexColorOptions {
            crease_angle_degrees: DEFAULT_CREASE_ANGLE_DEGREES,
        }
    }
}

with_setters!(VertexColorOptions {
    with_crease_angle_degrees => crease_angle_degrees: f64,
});

/// An indexed triangle mesh with a colour per vertex, ready to draw or
/// write. Vertices are split wherever the colours of corners at one
/// position differ (creases, entity borders, flat mode), so a vertex's
/// colour is the colour of every corner that uses it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColoredMesh {
    /// Vertex positions (world space, as in the mesh).
    pub positions: Vec<DVec3>,
    /// Linear radiosity per vertex (not tone mapped).
    pub colors: Vec<Rgb>,
    /// Triangles as vertex indices, wound as the patches are.
    pub triangles: Vec<[u32; 3]>,
    /// The patch each triangle belongs to (one triangle per patch, except
    /// in two-level mode, where each patch has three).
    pub triangle_patches: Vec<PatchId>,
    /// For each entity of the mesh, the range of its triangles.
    pub entity_triangle_ranges: Vec<Range<u32>>,
    /// For each entity of the mesh, the range of its vertices; an entity's
    /// triangles use only its own vertices.
    pub entity_vertex_ranges: Vec<Range<u32>>,
}

impl ColoredMesh {
    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }
}

/// The colour mesh for `mode`: flat, interpolated or two-level.
pub fn colored_mesh(
    mesh: &Mesh,
    radiosity: &[Rgb],
    mode: ColorMode,
    options: &VertexColorOptions,
) -> Result<ColoredMesh, VertexColorError> {
    match mode {
        ColorMode::Flat => flat_mesh(mesh, radiosity),
        ColorMode::Interpolated => interpolated_mesh(mesh, radiosity, options),
        ColorMode::TwoLevel => two_level_mesh(mesh, radiosity, options),
    }
}

fn check_inputs(
    mesh: &Mesh,
    radiosity: &[Rgb],
    options: Option<&VertexColorOptions>,
) -> Result<(), VertexColorError> {
    if radiosity.len() != mesh.patch_count() {
        return Err(VertexColorError::RadiosityLength {
            got: radiosity.len(),
            patches: mesh.patch_count(),
        });
    }
    if let Some(o) = options {
        let a = o.crease_angle_degrees;
        if !(0.0..=180.0).contains(&a) {
            return Err(VertexColorError::CreaseAngle(a));
        }
    }
    for (patch, b) in radiosity.iter().enumerate() {
        if b.0.iter().any(|c| !c.is_finite() || *c < 0.0) {
            return Err(VertexColorError::BadRadiosity { patch, value: b.0 });
        }
    }
    Ok(())
}

/// One colour per patch; no vertex is shared.
pub fn flat_mesh(mesh: &Mesh, radiosity: &[Rgb]) -> Result<ColoredMesh, VertexColorError> {
    check_inputs(mesh, radiosity, None)?;
    let mut out = ColoredMesh::default();
    for range in &mesh.entity_patch_ranges {
        let first_vertex = out.positions.len() as u32;
        let first_triangle = out.triangles.len() as u32;
        for p in range.clone().filter(|&p| !mesh.is_hidden(PatchId(p))) {
            let patch = &mesh.patches[p as usize];
            let base = out.positions.len() as u32;
            out.positions.extend_from_slice(&patch.vertices);
            out.colors.extend_from_slice(&[radiosity[p as usize]; 3]);
            out.triangles.push([base, base + 1, base + 2]);
            out.triangle_patches.push(PatchId(p));
        }
        out.entity_vertex_ranges
            .push(first_vertex..out.positions.len() as u32);
        out.entity_triangle_ranges
            .push(first_triangle..out.triangles.len() as u32);
    }
    Ok(out)
}

/// Interpolated corner colours as an indexed mesh, one triangle per patch.
pub fn interpolated_mesh(
    mesh: &Mesh,
    radiosity: &[Rgb],
    options: &VertexColorOptions,
) -> Result<ColoredMesh, VertexColorError> {
    let corners = CornerColors::compute(mesh, radiosity, options)?;
    let mut out = ColoredMesh::default();
    for range in &mesh.entity_patch_ranges {
        let first_vertex = out.positions.len() as u32;
        let first_triangle = out.triangles.len() as u32;
        let mut shared: HashMap<(u32, [u64; 3]), u32> = HashMap::new();
        for p in range.clone().filter(|&p| !mesh.is_hidden(PatchId(p))) {
            let mut tri = [0u32; 3];
            for (c, slot) in tri.iter_mut().enumerate() {
                let point = corners.corner_points[p as usize][c];
                let color = corners.values[p as usize][c];
                let key = (point, color.0.map(f64::to_bits));
                *slot = *shared.entry(key).or_insert_with(|| {
                    out.positions.push(corners.points[point as usize]);
                    out.colors.push(color);
                    out.positions.len() as u32 - 1
                });
            }
            out.triangles.push(tri);
            out.triangle_patches.push(PatchId(p));
        }
        out.entity_vertex_ranges
            .push(first_vertex..out.positions.len() as u32);
        out.entity_triangle_ranges
            .push(first_triangle..out.triangles.len() as u32);
    }
    Ok(out)
}

/// The two-level colouring (see [`ColorMode::TwoLevel`]): three triangles
/// per patch around a centroid vertex that carries the patch's radiosity.
fn two_level_mesh(
    mesh: &Mesh,
    radiosity: &[Rgb],
    options: &VertexColorOptions,
) -> Result<ColoredMesh, VertexColorError> {
    let smooth = interpolated_mesh(mesh, radiosity, options)?;
    let mut out = ColoredMesh {
        positions: Vec::with_capacity(smooth.positions.len() + mesh.patch_count()),
        colors: Vec::with_capacity(smooth.positions.len() + mesh.patch_count()),
        ..ColoredMesh::default()
    };
    for (vr, tr) in smooth
        .entity_vertex_ranges
        .iter()
        .zip(&smooth.entity_triangle_ranges)
    {
        let first_vertex = out.positions.len() as u32;
        let first_triangle = out.triangles.len() as u32;
        let offset = first_vertex - vr.start;
        out.positions
            .extend_from_slice(&smooth.positions[vr.start as usize..vr.end as usize]);
        out.colors
            .extend_from_slice(&smooth.colors[vr.start as usize..vr.end as usize]);
        for t in tr.clone() {
            let [a, b, c] = smooth.triangles[t as usize].map(|v| v + offset);
            let patch = smooth.triangle_patches[t as usize];
            let centre = out.positions.len() as u32;
            out.positions.push(mesh.patch(patch).centroid);
            out.colors.push(radiosity[patch.index()]);
            for tri in [[a, b, centre], [b, c, centre], [c, a, centre]] {
                out.triangles.push(tri);
                out.triangle_patches.push(patch);
            }
        }
        out.entity_vertex_ranges
            .push(first_vertex..out.positions.len() as u32);
        out.entity_triangle_ranges
            .push(first_triangle..out.triangles.len() as u32);
    }
    Ok(out)
}

/// Interpolated values at every patch corner, with the welded points they
/// sit on. A renderer that draws patch by patch can use `values` directly.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CornerColors {
    /// Welded corner positions (points of different entities are never
    /// welded together).
    pub points: Vec<DVec3>,
    /// For each patch, the welded point of each of its corners.
    pub corner_points: Vec<[u32; 3]>,
    /// For each patch, the linear radiosity at each of its corners.
    pub values: Vec<[Rgb; 3]>,
    /// How many corners took their value from a coarser neighbour's edge
    /// (T-junctions resolved).
    pub t_junction_corners: usize,
}

impl CornerColors {
    /// Computes the corner values of every patch of `mesh`.
    pub fn compute(
        mesh: &Mesh,
        radiosity: &[Rgb],
        options: &VertexColorOptions,
    ) -> Result<CornerColors, VertexColorError> {
        check_inputs(mesh, radiosity, Some(options))?;
        let cos_crease = options.crease_angle_degrees.to_radians().cos();
        let mut result = CornerColors {
            corner_points: vec![[0; 3]; mesh.patch_count()],
            values: vec![[Rgb::BLACK; 3]; mesh.patch_count()],
            ..CornerColors::default()
        };
        for range in &mesh.entity_patch_ranges {
            EntityCorners::new(mesh, range.clone(), &mut result).resolve(
                mesh,
                radiosity,
                cos_crease,
                &mut result,
            );
        }
        Ok(result)
    }
}

/// Whether two patches blend at a shared point: same patch, or normals
/// within the crease angle.
fn compatible(mesh: &Mesh, p: u32, q: u32, cos_crease: f64) -> bool {
    p == q
        || mesh.patches[p as usize]
            .normal
            .dot(mesh.patches[q as usize].normal)
            >= cos_crease - 1e-12
}

/// A corner whose value comes from the edge of a coarser patch.
struct TJunction {
    /// The welded point.
    point: u32,
    /// The coarse patch whose edge the point lies on.
    coarse_patch: u32,
    /// The corners of the coarse patch at the edge's two ends.
    ends: [usize; 2],
    /// Position along the edge from `ends[0]` (0) to `ends[1]` (1).
    fraction: f64,
}

/// Per-entity working state: welded points and the corners at each.
struct EntityCorners {
    /// The entity's points (the one rule of [`super::weld`]), numbered
    /// globally from `first_point`.
    welder: Welder,
    /// Global id of this entity's first point.
    first_point: u32,
    /// For each point of the entity (local index), the (patch, corner)
    /// pairs that sit on it.
    incident: Vec<Vec<(u32, u8)>>,
    patches: Range<u32>,
}

impl EntityCorners {
    fn new(mesh: &Mesh, patches: Range<u32>, out: &mut CornerColors) -> EntityCorners {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        let mut edge_sum = 0.0;
        for p in patches.clone() {
            let v = mesh.patches[p as usize].vertices;
            for (k, corner) in v.iter().enumerate() {
                lo = lo.min(*corner);
                hi = hi.max(*corner);
                edge_sum += (v[(k + 1) % 3] - *corner).length();
            }
        }
        let count = patches.len().max(1) as f64;
        let diagonal = if patches.is_empty() {
            1.0
        } else {
            (hi - lo).length()
        };
        let mean_edge = edge_sum / (3.0 * count);
        let first_point = out.points.len() as u32;
        let mut entity = EntityCorners {
            welder: Welder::new(diagonal, mean_edge).with_first_id(first_point),
            first_point,
            incident: Vec::new(),
            patches: patches.clone(),
        };
        for p in patches {
            for c in 0..3 {
                let position = mesh.patches()[p as usize].vertices[c];
                let (point, added) = entity.welder.point(position);
                if added {
                    out.points.push(position);
                    entity.incident.push(Vec::new());
                }
                out.corner_points[p as usize][c] = point;
                entity.incident[(point - entity.first_point) as usize].push((p, c as u8));
            }
        }
        entity
    }

    fn incident_at(&self, point: u32) -> &[(u32, u8)] {
        &self.incident[(point - self.first_point) as usize]
    }

    /// Area-weighted means at every corner, then T-junction resolution.
    fn resolve(&self, mesh: &Mesh, radiosity: &[Rgb], cos_crease: f64, out: &mut CornerColors) {
        for p in self.patches.clone() {
            for c in 0..3 {
                let point = out.corner_points[p as usize][c];
                let mut sum = Rgb::BLACK;
                let mut weight = 0.0;
                for &(q, _) in self.incident_at(point) {
                    if compatible(mesh, p, q, cos_crease) {
                        // A hidden patch (inside another body) weighs
                        // nothing: it must not darken its neighbours.
                        let area = mesh.exposed_area(PatchId(q));
                        sum = sum + radiosity[q as usize] * area;
                        weight += area;
                    }
                }
                out.values[p as usize][c] = if weight > 0.0 {
                    sum * (1.0 / weight)
                } else {
                    radiosity[p as usize]
                };
            }
        }

        let junctions = self.find_t_junctions(mesh, out);
        if junctions.is_empty() {
            return;
        }
        // The fine corners each junction sets: those whose patch blends
        // with the coarse patch.
        let mut targets: Vec<Vec<(u32, u8)>> = Vec::with_capacity(junctions.len());
        let mut is_target: HashMap<(u32, u8), ()> = HashMap::new();
        for j in &junctions {
            let set: Vec<(u32, u8)> = self
                .incident_at(j.point)
                .iter()
                .copied()
                .filter(|&(p, _)| compatible(mesh, p, j.coarse_patch, cos_crease))
                .collect();
            for &corner in &set {
                is_target.insert(corner, ());
            }
            targets.push(set);
        }
        out.t_junction_corners += is_target.len();
        for _ in 0..MAX_T_JUNCTION_ROUNDS {
            let mut sums: HashMap<(u32, u8), (Rgb, u32)> = HashMap::new();
            for (j, set) in junctions.iter().zip(&targets) {
                let values = out.values[j.coarse_patch as usize];
                let a = values[j.ends[0]];
                let b = values[j.ends[1]];
                let value = a * (1.0 - j.fraction) + b * j.fraction;
                for &corner in set {
                    let entry = sums.entry(corner).or_insert((Rgb::BLACK, 0));
                    entry.0 = entry.0 + value;
                    entry.1 += 1;
                }
            }
            let mut change: f64 = 0.0;
            for ((p, c), (sum, n)) in sums {
                let new = sum * (1.0 / n as f64);
                let old = &mut out.values[p as usize][c as usize];
                for k in 0..3 {
                    change = change.max((new[k] - old[k]).abs());
                }
                *old = new;
            }
            if change == 0.0 {
                break;
            }
        }
    }

    /// Every corner that lies strictly inside an edge of a patch of another
    /// source triangle (or of an uncut neighbour) of this entity, found by
    /// walking each source triangle's edges through the point grid.
    fn find_t_junctions(&self, mesh: &Mesh, out: &CornerColors) -> Vec<TJunction> {
        let mut junctions = Vec::new();
        let mut sources: Vec<u32> = self
            .patches
            .clone()
            .map(|p| mesh.patches[p as usize].source.0)
            .collect();
        sources.sort_unstable();
        sources.dedup();
        let mut seen_points: Vec<u32> = Vec::new();
        for s in sources {
            let source = &mesh.sources[s as usize];
            let segments = 1u64 << source.depth;
            for e in 0..3 {
                let a = source.vertices[e];
                let b = source.vertices[(e + 1) % 3];
                let length = (b - a).length();
                if length <= self.welder.tolerance() * 2.0 {
                    continue;
                }
                let direction = (b - a) / length;
                let segment_length = length / segments as f64;
                // Collect candidate points near the edge: sample it at half
                // a grid cell and look around each sample.
                seen_points.clear();
                let steps = ((length / (0.5 * self.welder.grid().cell())).ceil() as usize).max(1);
                for i in 0..=steps {
                    let sample = a + (b - a) * (i as f64 / steps as f64);
                    self.welder.grid().for_each_near(
                        sample,
                        0.5 * self.welder.grid().cell() + self.welder.tolerance(),
                        |id| seen_points.push(id),
                    );
                }
                seen_points.sort_unstable();
                seen_points.dedup();
                for &point in &seen_points {
                    let v = out.points[point as usize];
                    let along = (v - a).dot(direction);
                    if along <= self.welder.tolerance() || along >= length - self.welder.tolerance()
                    {
                        continue;
                    }
                    if (v - (a + direction * along)).length() > self.welder.tolerance() {
                        continue;
                    }
                    let incident = self.incident_at(point);
                    if incident
                        .iter()
                        .any(|&(p, _)| mesh.patches[p as usize].source.0 == s)
                    {
                        continue; // a vertex of this source's own lattice
                    }
                    let u = along / segment_length;
                    let j = (u.floor() as u64).min(segments - 1);
                    let fraction = u - j as f64;
                    if fraction * segment_length <= self.welder.tolerance()
                        || (1.0 - fraction) * segment_length <= self.welder.tolerance()
                    {
                        continue; // on a lattice point: welded, not a T
                    }
                    let start = a + (b - a) * (j as f64 / segments as f64);
                    let end = a + (b - a) * ((j + 1) as f64 / segments as f64);
                    let (Some(p0), Some(p1)) = (self.welder.find(start), self.welder.find(end))
                    else {
                        continue;
                    };
                    let coarse = self.incident_at(p0).iter().find_map(|&(q, c0)| {
                        if mesh.patches[q as usize].source.0 != s {
                            return None;
                        }
                        self.incident_at(p1)
                            .iter()
                            .find(|&&(r, _)| r == q)
                            .map(|&(_, c1)| (q, [c0 as usize, c1 as usize]))
                    });
                    if let Some((coarse_patch, ends)) = coarse {
                        junctions.push(TJunction {
                            point,
                            coarse_patch,
                            ends,
                            fraction,
                        });
                    }
                }
            }
        }
        junctions
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::divide;
    use crate::scene::{shapes, Entity, Material, Scene};

    fn one_entity(triangles: Vec<crate::scene::Triangle>) -> Scene {
        Scene {
            entities: vec![Entity {
                name: "e".into(),
                triangles,
            }],
            ..Scene::default()
        }
    }

    #[test]
    fn flat_mesh_has_three_own_vertices_per_patch() {
        let scene = shapes::parallel_squares(1.0, 1.0, Material::default());
        let mesh = divide(&scene, 0.1).unwrap();
        let b: Vec<Rgb> = (0..mesh.patch_count())
            .map(|i| Rgb::splat(i as f64))
            .collect();
        let flat = flat_mesh(&mesh, &b).unwrap();
        assert_eq!(flat.vertex_count(), 3 * mesh.patch_count());
        for (t, tri) in flat.triangles.iter().enumerate() {
            for &v in tri {
                assert_eq!(flat.colors[v as usize], b[t]);
            }
        }
    }

    #[test]
    fn uniform_radiosity_stays_uniform_and_shares_vertices() {
        let scene = shapes::parallel_squares(1.0, 1.0, Material::default());
        let mesh = divide(&scene, 0.05).unwrap();
        let b = vec![Rgb::new(0.25, 0.5, 0.75); mesh.patch_count()];
        let smooth = interpolated_mesh(&mesh, &b, &VertexColorOptions::default()).unwrap();
        assert!(smooth.colors.iter().all(|&c| c == b[0]));
        // Two squares of 2 triangles cut 2 levels: each square is a 5x5
        // lattice of points on each of its triangles, 25 points in all.
        assert_eq!(mesh.patch_count(), 2 * 2 * 16);
        assert_eq!(smooth.vertex_count(), 2 * 25);
    }

    #[test]
    fn two_level_centre_carries_the_patch_value() {
        let scene = shapes::parallel_squares(1.0, 1.0, Material::default());
        let mesh = divide(&scene, 0.2).unwrap();
        let b: Vec<Rgb> = (0..mesh.patch_count())
            .map(|i| Rgb::splat(1.0 + i as f64))
            .collect();
        let two = two_level_mesh(&mesh, &b, &VertexColorOptions::default()).unwrap();
        assert_eq!(two.triangle_count(), 3 * mesh.patch_count());
        for (t, tri) in two.triangles.iter().enumerate() {
            let patch = two.triangle_patches[t];
            let centre = tri[2] as usize;
            assert_eq!(two.colors[centre], b[patch.index()]);
            assert!(two.positions[centre].distance(mesh.patch(patch).centroid) < 1e-15);
            // Fan triangles keep the patch's winding.
            let p = two.positions.as_slice();
            let n = (p[tri[1] as usize] - p[tri[0] as usize])
                .cross(p[tri[2] as usize] - p[tri[0] as usize]);
            assert!(n.dot(mesh.patch(patch).normal) > 0.0);
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        let scene = one_entity(
            shapes::quad(
                DVec3::ZERO,
                DVec3::X,
                DVec3::new(1.0, 1.0, 0.0),
                DVec3::Y,
                Material::default(),
            )
            .to_vec(),
        );
        let mesh = divide(&scene, f64::INFINITY).unwrap();
        let options = VertexColorOptions::default();
        assert_eq!(
            interpolated_mesh(&mesh, &[Rgb::BLACK], &options),
            Err(VertexColorError::RadiosityLength { got: 1, patches: 2 })
        );
        let bad_angle = VertexColorOptions {
            crease_angle_degrees: 200.0,
        };
        assert!(matches!(
            interpolated_mesh(&mesh, &[Rgb::BLACK; 2], &bad_angle),
            Err(VertexColorError::CreaseAngle(_))
        ));
        assert!(matches!(
            interpolated_mesh(&mesh, &[Rgb::BLACK, Rgb::splat(f64::NAN)], &options),
            Err(VertexColorError::BadRadiosity { patch: 1, .. })
        ));
    }
}

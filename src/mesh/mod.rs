//! Patches: the scene's triangles cut into pieces no larger than a given
//! area, numbered the way every later stage (form factors, matrix, solver,
//! writer) numbers them.
//!
//! Subdivision follows the 2007 program exactly: per entity, a first-in
//! first-out queue of triangles; a triangle whose area is at most the limit
//! becomes a patch, a larger one is split at its edge midpoints into
//! (v0,m01,m20), (v1,m12,m01), (v2,m20,m12), (m12,m20,m01), which go to the
//! back of the queue. Patch ids are therefore breadth-first within an
//! entity, entities in scene order. The 2007 program's area test was
//! Heron's formula in single precision, which decides ties (a piece whose
//! exact area equals the limit): room3's table top pieces of exact area 2
//! and 0.5 come out a few ulps above and were split, its side pieces of
//! exact area 1 a few ulps below and were kept; the patch counts of the
//! 2007 samples depend on it ([`area_2007`]). Because the four children of
//! a triangle have equal areas, rrv applies that test to the first piece of
//! each level and cuts every source triangle uniformly to one depth `k`
//! into `4^k` patches; the
//! `local_index` of a patch (base-4 digits of the child choices, first split
//! most significant) and [`Mesh::patch_of_local`] let a rasterizer find the
//! patch under a point of a source triangle from its barycentric
//! coordinates.

pub mod estimate;
pub mod exposure;
pub(crate) mod occluders;
pub mod patch_size;
pub mod topology;
pub mod vertex_colors;
pub mod weld;

use crate::scene::{Material, Scene, Triangle};
use glam::DVec3;
use std::collections::VecDeque;
use std::ops::Range;

pub use estimate::{estimate_subdivision, facing_pairs, FacingPairs, SubdivisionEstimate};
pub use exposure::PatchExposure;
pub use patch_size::{divide_for_patches, ChosenDivide, DEFAULT_TARGET_PATCHES};
pub use topology::{enclosure_report, EnclosureReport};

/// Index of a patch in a [`Mesh`]; patches are numbered from 0 in the order
/// `rrv divide` writes them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct PatchId(pub u32);

impl PatchId {
    /// The id as an index into per-patch arrays.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// Index of an entity of the scene a mesh was cut from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct EntityId(pub u32);

/// Index of a source (input) triangle in [`Mesh::sources`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SourceId(pub u32);

/// One patch: a piece of a source triangle with that triangle's material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Patch {
    /// World-space corners, in the winding of the source triangle.
    pub vertices: [DVec3; 3],
    /// Material inherited from the source triangle.
    pub material: Material,
    /// The entity the patch belongs to.
    pub entity: EntityId,
    /// The source triangle it was cut from.
    pub source: SourceId,
    /// Base-4 digits of the child chosen at each split, first split most
    /// significant; 0 for an uncut triangle.
    pub local_index: u32,
    /// Area.
    pub area: f64,
    /// Centroid (mean of the corners).
    pub centroid: DVec3,
    /// Unit normal (v1 - v0) x (v2 - v0), normalized.
    pub normal: DVec3,
}

impl Patch {
    /// A patch from its corners; area, centroid and normal derived.
    pub fn from_vertices(
        vertices: [DVec3; 3],
        material: Material,
        entity: EntityId,
        source: SourceId,
        local_index: u32,
    ) -> Patch {
        let [a, b, c] = vertices;
        let cross = (b - a).cross(c - a);
        let length = cross.length();
        Patch {
            vertices,
            material,
            entity,
            source,
            local_index,
            area: 0.5 * length,
            centroid: (a + b + c) / 3.0,
            normal: if length > 0.0 {
                cross / length
            } else {
                DVec3::ZERO
            },
        }
    }
}

/// A source triangle of the scene and how it was cut.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourceTriangle {
    /// World-space corners.
    pub vertices: [DVec3; 3],
    /// Material.
    pub material: Material,
    /// Entity it belongs to.
    pub entity: EntityId,
    /// Number of midpoint splits: the triangle became `4^depth` patches.
    pub depth: u8,
    /// Offset of its `4^depth` entries in [`Mesh::patch_of_local`].
    pub local_table_offset: u32,
}

/// The patches of a scene, with the bookkeeping to map them back to
/// entities and source triangles.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    entity_names: Vec<String>,
    entity_patch_ranges: Vec<Range<u32>>,
    patches: Vec<Patch>,
    sources: Vec<SourceTriangle>,
    patch_of_local: Vec<PatchId>,
    max_area: f64,
    exposure: Vec<PatchExposure>,
}

/// Which invariant of a [`Mesh`] its parts break ([`Mesh::new`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum InvalidMesh {
    /// Entity names and patch ranges differ in number.
    #[error("a mesh has {names} entity names but {ranges} patch ranges")]
    EntityCount {
        /// Names given.
        names: usize,
        /// Ranges given.
        ranges: usize,
    },
    /// An entity's patches do not start where the previous entity's end,
    /// or the last does not end at the patch count.
    #[error("entity {entity}'s patches {start}..{end} do not follow on at patch {expected}")]
    EntityRange {
        /// The entity.
        entity: usize,
        /// Its range's start.
        start: u32,
        /// Its range's end.
        end: u32,
        /// Where it should start (or, past the last entity, the patch count).
        expected: u32,
    },
    /// A patch lies in one entity's range but names another entity, or
    /// another entity than its source triangle.
    #[error("patch {patch} is in entity {entity}'s range but belongs to entity {named}")]
    PatchEntity {
        /// The patch.
        patch: u32,
        /// The entity whose range holds it.
        entity: usize,
        /// The entity it (or its source) names.
        named: u32,
    },
    /// A source's table entries do not follow the previous source's.
    #[error("source {source_index}'s table offset is {offset}, expected {expected}")]
    TableOffset {
        /// The source triangle.
        source_index: usize,
        /// Its offset.
        offset: u32,
        /// The previous source's offset plus its 4^depth entries.
        expected: u64,
    },
    /// The local-index table has a length other than the patch count.
    #[error("the local-index table has {entries} entries for {patches} patches")]
    TableLength {
        /// Entries of the table (the sources' 4^depth together).
        entries: u64,
        /// Patches.
        patches: usize,
    },
    /// A table entry names a patch that is not the source's child with
    /// that local index.
    #[error("source {source_index}'s local index {local} maps to patch {patch}, which is not that piece")]
    LocalIndex {
        /// The source triangle.
        source_index: usize,
        /// The local index.
        local: u32,
        /// The patch the table names.
        patch: u32,
    },
    /// The exposure is neither empty nor one per patch.
    #[error("{exposures} exposures for {patches} patches (none, or one per patch)")]
    ExposureCount {
        /// Exposures given.
        exposures: usize,
        /// Patches.
        patches: usize,
    },
}

/// The ways subdivision can be asked for wrongly.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DivideError {
    /// The area limit is zero, negative or not a number.
    #[error("divide must be a positive area, got {0}")]
    NotPositive(f64),
    /// Subdivision would make more patches than ids can number.
    #[error("divide {max_area} would make more than {limit} patches")]
    TooManyPatches {
        /// The limit asked for.
        max_area: f64,
        /// The most patches a mesh may hold.
        limit: u64,
    },
    /// The allocator refused the patches (an environment failure: the
    /// estimate said they fit).
    #[error(transparent)]
    OutOfMemory(#[from] crate::memory::OutOfMemory),
}

/// The largest number of splits one triangle may get (4^15 patches).
const MAX_DEPTH: u8 = 15;

/// Splits a triangle at its edge midpoints in the 2007 program's order.
pub fn split_triangle(v: [DVec3; 3]) -> [[DVec3; 3]; 4] {
    let m01 = (v[0] + v[1]) * 0.5;
    let m12 = (v[1] + v[2]) * 0.5;
    let m20 = (v[2] + v[0]) * 0.5;
    [
        [v[0], m01, m20],
        [v[1], m12, m01],
        [v[2], m20, m12],
        [m12, m20, m01],
    ]
}

fn triangle_area(v: &[DVec3; 3]) -> f64 {
    0.5 * (v[1] - v[0]).cross(v[2] - v[0]).length()
}

/// The area as the 2007 program's split test computed it: Heron's formula
/// in single precision, from the edge lengths. Where that is far from the
/// exact area (slivers, where Heron's formula cancels, or overflow) the
/// exact area is returned instead, so that only ties are decided the 2007
/// way.
pub fn area_2007(v: &[DVec3; 3]) -> f64 {
    let exact = triangle_area(v);
    let p = v.map(|p| p.as_vec3());
    let a = (p[1] - p[0]).length();
    let b = (p[2] - p[1]).length();
    let c = (p[0] - p[2]).length();
    let s = (a + b + c) / 2.0;
    let heron = f64::from((s * (s - a) * (s - b) * (s - c)).sqrt());
    if heron.is_finite() && (heron - exact).abs() <= 1e-4 * exact {
        heron
    } else {
        exact
    }
}

/// How many splits a triangle gets under `max_area`: the 2007 test
/// ([`area_2007`] above the limit) applied to the first piece of each level
/// (v0 and the points 1/2^k of the way to v1 and v2).
pub fn depth_for_triangle(v: &[DVec3; 3], max_area: f64) -> u8 {
    let mut depth = 0u8;
    let mut piece = *v;
    while area_2007(&piece) > max_area && depth < MAX_DEPTH {
        piece = split_triangle(piece)[0];
        depth += 1;
    }
    depth
}

/// Cuts every triangle of `scene` into patches of area at most `max_area`.
/// `f64::INFINITY` keeps the triangles as they are.
pub fn divide(scene: &Scene, max_area: f64) -> Result<Mesh, DivideError> {
    // Count first, so that an absurd limit is refused before any allocation.
    let total = estimate_subdivision(scene, max_area)?.patches;

    let total = usize::try_from(total).map_err(|_| DivideError::TooManyPatches {
        max_area,
        limit: usize::MAX as u64,
    })?;
    let mut mesh = Mesh {
        max_area,
        patches: crate::memory::try_vec(total, "the patches")?,
        patch_of_local: crate::memory::try_filled(PatchId(0), total, "the patch table")?,
        ..Mesh::default()
    };
    let mut queue: VecDeque<QueuedPiece> = VecDeque::new();
    for (entity_index, entity) in scene.entities.iter().enumerate() {
        let entity_id = EntityId(entity_index as u32);
        let first = mesh.patches.len() as u32;
        mesh.entity_names.push(entity.name.clone());
        for t in &entity.triangles {
            let source = SourceId(mesh.sources.len() as u32);
            let depth = depth_for_triangle(&t.vertices, max_area);
            let offset = if let Some(prev) = mesh.sources.last() {
                prev.local_table_offset + (1u32 << (2 * prev.depth as u32))
            } else {
                0
            };
            mesh.sources.push(SourceTriangle {
                vertices: t.vertices,
                material: t.material,
                entity: entity_id,
                depth,
                local_table_offset: offset,
            });
            queue.push_back(QueuedPiece {
                vertices: t.vertices,
                source,
                local_index: 0,
                level: 0,
            });
        }
        while let Some(piece) = queue.pop_front() {
            let src = mesh.sources[piece.source.0 as usize];
            // Every piece of a source at one level has the source's area over
            // 4^level (exact in binary), so deciding by depth is the 2007
            // area test without rounding drift between sibling pieces.
            if piece.level >= src.depth {
                let id = PatchId(mesh.patches.len() as u32);
                mesh.patch_of_local[(src.local_table_offset + piece.local_index) as usize] = id;
                mesh.patches.push(Patch::from_vertices(
                    piece.vertices,
                    src.material,
                    entity_id,
                    piece.source,
                    piece.local_index,
                ));
            } else {
                for (child, cv) in split_triangle(piece.vertices).into_iter().enumerate() {
                    queue.push_back(QueuedPiece {
                        vertices: cv,
                        source: piece.source,
                        local_index: piece.local_index * 4 + child as u32,
                        level: piece.level + 1,
                    });
                }
            }
        }
        mesh.entity_patch_ranges
            .push(first..mesh.patches.len() as u32);
    }
    mesh.exposure = exposure::exposure(&mesh)?;
    debug_assert_eq!(mesh.check(), Ok(()));
    Ok(mesh)
}

/// A piece of a source triangle waiting in the subdivision queue.
struct QueuedPiece {
    vertices: [DVec3; 3],
    source: SourceId,
    local_index: u32,
    level: u8,
}

impl Mesh {
    /// A mesh from its parts, checked: the entity ranges run contiguously
    /// over the patches in order and each holds only its entity's patches;
    /// the sources' tables follow one another, `4^depth` entries each, and
    /// entry `local_table_offset + l` of `patch_of_local` is the source's
    /// patch with local index `l`, so every patch is named exactly once;
    /// `exposure` is empty (every patch exposed at its centroid) or one per
    /// patch. [`divide`] makes meshes that keep all of this.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        entity_names: Vec<String>,
        entity_patch_ranges: Vec<Range<u32>>,
        patches: Vec<Patch>,
        sources: Vec<SourceTriangle>,
        patch_of_local: Vec<PatchId>,
        max_area: f64,
        exposure: Vec<PatchExposure>,
    ) -> Result<Mesh, InvalidMesh> {
        let mesh = Mesh {
            entity_names,
            entity_patch_ranges,
            patches,
            sources,
            patch_of_local,
            max_area,
            exposure,
        };
        mesh.check()?;
        Ok(mesh)
    }

    /// The first invariant of [`Mesh::new`] this mesh breaks.
    fn check(&self) -> Result<(), InvalidMesh> {
        if self.entity_names.len() != self.entity_patch_ranges.len() {
            return Err(InvalidMesh::EntityCount {
                names: self.entity_names.len(),
                ranges: self.entity_patch_ranges.len(),
            });
        }
        let mut next = 0u32;
        for (entity, range) in self.entity_patch_ranges.iter().enumerate() {
            if range.start != next || range.end < range.start {
                return Err(InvalidMesh::EntityRange {
                    entity,
                    start: range.start,
                    end: range.end,
                    expected: next,
                });
            }
            next = range.end;
        }
        if next as usize != self.patches.len() {
            return Err(InvalidMesh::EntityRange {
                entity: self.entity_patch_ranges.len(),
                start: next,
                end: next,
                expected: self.patches.len() as u32,
            });
        }
        for (entity, range) in self.entity_patch_ranges.iter().enumerate() {
            for p in range.clone() {
                let patch = &self.patches[p as usize];
                let source_entity = self
                    .sources
                    .get(patch.source.0 as usize)
                    .map(|s| s.entity.0);
                for named in [Some(patch.entity.0), source_entity] {
                    let named = named.unwrap_or(u32::MAX);
                    if named as usize != entity {
                        return Err(InvalidMesh::PatchEntity {
                            patch: p,
                            entity,
                            named,
                        });
                    }
                }
            }
        }
        let mut offset = 0u64;
        for (source_index, source) in self.sources.iter().enumerate() {
            if u64::from(source.local_table_offset) != offset || source.depth > MAX_DEPTH {
                return Err(InvalidMesh::TableOffset {
                    source_index,
                    offset: source.local_table_offset,
                    expected: offset,
                });
            }
            offset += 1u64 << (2 * u32::from(source.depth));
        }
        if offset != self.patch_of_local.len() as u64 || offset != self.patches.len() as u64 {
            return Err(InvalidMesh::TableLength {
                entries: offset,
                patches: self.patches.len(),
            });
        }
        for (source_index, source) in self.sources.iter().enumerate() {
            for local in 0..1u32 << (2 * u32::from(source.depth)) {
                let id = self.patch_of_local[(source.local_table_offset + local) as usize];
                let fits = self
                    .patches
                    .get(id.index())
                    .is_some_and(|p| p.source.0 as usize == source_index && p.local_index == local);
                if !fits {
                    return Err(InvalidMesh::LocalIndex {
                        source_index,
                        local,
                        patch: id.0,
                    });
                }
            }
        }
        if !self.exposure.is_empty() && self.exposure.len() != self.patches.len() {
            return Err(InvalidMesh::ExposureCount {
                exposures: self.exposure.len(),
                patches: self.patches.len(),
            });
        }
        Ok(())
    }

    /// Entity names in scene order.
    pub fn entity_names(&self) -> &[String] {
        &self.entity_names
    }

    /// For each entity, the range of its patch ids (contiguous, in order).
    pub fn entity_patch_ranges(&self) -> &[Range<u32>] {
        &self.entity_patch_ranges
    }

    /// Every patch, indexed by [`PatchId`].
    pub fn patches(&self) -> &[Patch] {
        &self.patches
    }

    /// Every source triangle, in scene order.
    pub fn sources(&self) -> &[SourceTriangle] {
        &self.sources
    }

    /// For source `s`, entry `s.local_table_offset + local_index` is the
    /// patch with that local index.
    pub fn patch_of_local(&self) -> &[PatchId] {
        &self.patch_of_local
    }

    /// The area limit the mesh was cut with (`f64::INFINITY` for none).
    pub fn max_area(&self) -> f64 {
        self.max_area
    }

    /// For every patch, how much of it lies outside every other closed
    /// body and where it is sampled as a receiver ([`exposure`]); empty
    /// for a mesh not made by [`divide`], where every patch counts as
    /// exposed at its centroid (read one through [`Mesh::exposure`]).
    pub fn exposures(&self) -> &[PatchExposure] {
        &self.exposure
    }

    /// Number of patches.
    pub fn patch_count(&self) -> usize {
        self.patches.len()
    }

    /// The patch with the given id.
    pub fn patch(&self, id: PatchId) -> &Patch {
        &self.patches[id.index()]
    }

    /// How much of patch `id` is exposed, and where it is sampled as a
    /// receiver (see [`exposure`]).
    pub fn exposure(&self, id: PatchId) -> PatchExposure {
        self.exposure
            .get(id.index())
            .copied()
            .unwrap_or(PatchExposure {
                fraction: 1.0,
                point: self.patches[id.index()].centroid,
            })
    }

    /// True when patch `id` lies wholly inside another closed body: it
    /// needs no row, sends nothing and is not drawn.
    pub fn is_hidden(&self, id: PatchId) -> bool {
        self.exposure(id).is_hidden()
    }

    /// The area of patch `id` outside every other closed body.
    pub fn exposed_area(&self, id: PatchId) -> f64 {
        self.patches[id.index()].area * self.exposure(id).fraction
    }

    /// Patches wholly inside another closed body, and patches partly so.
    pub fn hidden_and_partial_counts(&self) -> (usize, usize) {
        self.exposure.iter().fold((0, 0), |(h, p), e| {
            (h + e.is_hidden() as usize, p + e.is_partial() as usize)
        })
    }

    /// Total surface area.
    pub fn total_area(&self) -> f64 {
        self.patches.iter().map(|p| p.area).sum()
    }

    /// The world-space bounding box (min, max) of all patches.
    pub fn bounding_box(&self) -> (DVec3, DVec3) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for p in &self.patches {
            for v in p.vertices {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        (lo, hi)
    }

    /// The patches as scene triangles (one per patch), for writers.
    pub fn patch_triangles(&self) -> impl Iterator<Item = Triangle> + '_ {
        self.patches.iter().map(|p| Triangle {
            vertices: p.vertices,
            material: p.material,
        })
    }
}

impl Mesh {
    /// The patches as a scene, one entity per source entity, each patch one
    /// triangle whose radiosity is `radiosity[patch]` (or the material's own
    /// radiosity when `None`). This is what the writers write.
    pub fn to_scene(&self, radiosity: Option<&[crate::scene::Rgb]>) -> Scene {
        self.try_to_scene(radiosity)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    /// [`Mesh::to_scene`], or [`crate::memory::OutOfMemory`] when the
    /// triangles cannot be allocated.
    pub fn try_to_scene(
        &self,
        radiosity: Option<&[crate::scene::Rgb]>,
    ) -> Result<Scene, crate::memory::OutOfMemory> {
        let mut entities = Vec::with_capacity(self.entity_names.len());
        for (name, range) in self.entity_names.iter().zip(&self.entity_patch_ranges) {
            let triangles = crate::memory::try_collect(
                range.clone().map(|i| {
                    let p = &self.patches[i as usize];
                    let mut material = p.material;
                    if let Some(b) = radiosity {
                        material.radiosity = b[i as usize];
                    }
                    Triangle {
                        vertices: p.vertices,
                        material,
                    }
                }),
                "the lit scene's triangles",
            )?;
            entities.push(crate::scene::Entity {
                name: name.clone(),
                triangles,
            });
        }
        Ok(Scene {
            entities,
            ..Scene::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{shapes, Entity};

    /// The parts of `mesh`, changed by `edit`, given to [`Mesh::new`].
    fn rebuilt(mesh: &Mesh, edit: impl FnOnce(&mut Mesh)) -> Result<Mesh, InvalidMesh> {
        let mut m = mesh.clone();
        edit(&mut m);
        Mesh::new(
            m.entity_names,
            m.entity_patch_ranges,
            m.patches,
            m.sources,
            m.patch_of_local,
            m.max_area,
            m.exposure,
        )
    }

    #[test]
    fn the_constructor_takes_a_divided_mesh_and_refuses_each_broken_invariant() {
        let scene = shapes::parallel_squares(1.0, 1.0, Material::default());
        let mesh = divide(&scene, 0.3).unwrap();
        assert!(mesh.sources().iter().all(|s| s.depth == 1));
        assert_eq!((mesh.entity_names().len(), mesh.patch_count()), (2, 16));
        assert_eq!(mesh.exposures().len(), 16);
        assert_eq!(rebuilt(&mesh, |_| {}).as_ref(), Ok(&mesh));
        assert_eq!(
            rebuilt(&mesh, |m| m.exposure.clear()).unwrap().exposures(),
            &[]
        );
        let n = mesh.patch_count() as u32;
        let refused = |edit: fn(&mut Mesh)| rebuilt(&mesh, edit).unwrap_err();
        assert!(matches!(
            refused(|m| {
                m.entity_names.pop();
            }),
            InvalidMesh::EntityCount { .. }
        ));
        assert!(matches!(
            refused(|m| m.entity_patch_ranges[1].start += 1),
            InvalidMesh::EntityRange { entity: 1, .. }
        ));
        assert_eq!(
            refused(|m| m.entity_patch_ranges.last_mut().unwrap().end -= 1),
            InvalidMesh::EntityRange {
                entity: 2,
                start: n - 1,
                end: n - 1,
                expected: n
            }
        );
        assert!(matches!(
            refused(|m| m.patches[0].entity = EntityId(1)),
            InvalidMesh::PatchEntity { patch: 0, .. }
        ));
        assert!(matches!(
            refused(|m| m.sources[1].local_table_offset += 1),
            InvalidMesh::TableOffset {
                source_index: 1,
                ..
            }
        ));
        assert!(matches!(
            refused(|m| m.patch_of_local.swap(0, 1)),
            InvalidMesh::LocalIndex {
                source_index: 0,
                local: 0,
                ..
            }
        ));
        assert!(matches!(
            refused(|m| {
                m.exposure.pop();
            }),
            InvalidMesh::ExposureCount { .. }
        ));
    }

    #[test]
    fn divide_is_breadth_first_and_uniform_per_source() {
        // Two triangles of one entity, areas 2 and 0.5 under a limit of 0.6:
        // the first is split once (4 patches), the second kept; the kept
        // second triangle comes before the first one's children.
        let m = Material::default();
        let big = Triangle {
            vertices: [
                DVec3::ZERO,
                DVec3::new(2.0, 0.0, 0.0),
                DVec3::new(0.0, 2.0, 0.0),
            ],
            material: m,
        };
        let small = Triangle {
            vertices: [
                DVec3::ZERO,
                DVec3::new(1.0, 0.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0),
            ],
            material: m,
        };
        let scene = Scene {
            entities: vec![Entity {
                name: "e".into(),
                triangles: vec![big, small],
            }],
            ..Scene::default()
        };
        let mesh = divide(&scene, 0.6).unwrap();
        assert_eq!(mesh.patch_count(), 5);
        assert_eq!(mesh.patches[0].source, SourceId(1));
        assert_eq!(
            mesh.patches[1].vertices,
            [
                DVec3::ZERO,
                DVec3::new(1.0, 0.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0)
            ]
        );
        assert_eq!(mesh.patches[1].source, SourceId(0));
        for (k, p) in mesh.patches[1..].iter().enumerate() {
            assert_eq!(p.local_index, k as u32);
            assert!((p.area - 0.5).abs() < 1e-15);
            let table = mesh.sources[0].local_table_offset + p.local_index;
            assert_eq!(mesh.patch_of_local[table as usize], PatchId(k as u32 + 1));
        }
        assert_eq!(
            mesh.patches[4].vertices,
            [
                DVec3::new(1.0, 1.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0),
                DVec3::new(1.0, 0.0, 0.0)
            ]
        );
        assert!((mesh.total_area() - 2.5).abs() < 1e-12);
    }

    #[test]
    fn divide_rejects_bad_limits() {
        let scene = shapes::unit_cube_inward(Material::default());
        assert!(matches!(
            divide(&scene, 0.0),
            Err(DivideError::NotPositive(_))
        ));
        assert!(matches!(
            divide(&scene, -1.0),
            Err(DivideError::NotPositive(_))
        ));
        assert!(matches!(
            divide(&scene, f64::NAN),
            Err(DivideError::NotPositive(_))
        ));
        assert!(matches!(
            divide(&scene, 1e-12),
            Err(DivideError::TooManyPatches { .. })
        ));
    }

    #[test]
    fn cube_faces_cut_to_512_patches() {
        let scene = shapes::unit_cube_inward(Material::default());
        let mesh = divide(&scene, 1.0 / 256.0).unwrap();
        // Each face is two triangles of area 1/2, each cut 4 times: 2 * 4^4.
        assert_eq!(mesh.patch_count(), 6 * 512);
        assert!((mesh.total_area() - 6.0).abs() < 1e-12);
        let closed = topology::enclosure_report(&scene);
        assert!(closed.is_closed());
        let plates = shapes::parallel_squares(1.0, 1.0, Material::default());
        assert_eq!(topology::enclosure_report(&plates).open_edge_count, 8);
    }
}

//! What a run will allocate, found before the scene is cut, so that a cut
//! too large for the machine is refused with numbers (exit 2) instead of
//! aborting in the allocator or being killed half-way. [`Workload::Mesh`]
//! is the subdivision alone ([`crate::mesh::estimate_subdivision`]: `rrv
//! divide`, `info`, `render`, `export`); [`Workload::Matrix`] adds what
//! `rrv compute`, `form-factors` and `compare` hold per patch beyond the
//! mesh, listed in [`matrix_per_patch`] (the system, the cache's per-row
//! bookkeeping, the engines' hierarchies, the averaging's vectors, the
//! solver's, the lit scene written at the end) and [`PER_THREAD_BYTES`]
//! (the dense row accumulators and scatter vectors every worker thread
//! holds), plus twice the rows the cache budget lets it keep (or twice
//! the whole matrix, when smaller: the rows and their growth when made
//! reciprocal), plus a fixed part for the program, its threads and the
//! GPU driver. The figures are checked against the peak resident memory
//! of `rrv compute` in docs/performance.md ("Memory of compute") and in
//! tests/cli/memory.rs.

use crate::mesh::SubdivisionEstimate;
use crate::scene::{Rgb, Triangle};
use crate::units::human_bytes;
use glam::DVec3;
use std::mem::size_of;

/// What a run does with its patches, for the memory it needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Workload {
    /// Cutting the scene only.
    Mesh,
    /// The matrix method: form factors into a cache of `cache_bytes`, the
    /// solve, the written result.
    Matrix {
        /// The patch cache's memory budget.
        cache_bytes: u64,
    },
    /// The hierarchical method: the mesh, the system and the written
    /// result (its hierarchy and links have their own budget).
    Hierarchical,
}

/// Areas, emission, reflectivity and start of the system.
const SYSTEM_BYTES: u64 = (size_of::<f64>() + 3 * size_of::<Rgb>()) as u64;

/// The solver's vectors: the radiosity, the previous sweep, the residual,
/// the balance's.
const SOLVER_BYTES: u64 = 4 * size_of::<Rgb>() as u64;

/// The lit scene written at the end (a triangle a patch) and the radiosity
/// it is made of.
const WRITTEN_BYTES: u64 = (size_of::<Triangle>() + size_of::<Rgb>()) as u64;

/// The GPU engine's near-field correction, the largest engine: two
/// hierarchies over the patches (the patches, their reach boxes), a sphere
/// a patch, and a CPU reference engine (its geometry and a third
/// hierarchy); with the GPU engine's cell-to-patch table (two entries a
/// patch). The CPU engine alone and `--near-field 0` hold less.
const ENGINE_BYTES: u64 = (2 * crate::mesh::occluders::OCCLUDER_BYTES_PER_TRIANGLE
    + size_of::<(DVec3, f64)>()
    + crate::formfactor::cpu::CPU_ENGINE_BYTES_PER_PATCH
    + 2 * size_of::<u32>()) as u64;

/// Making the rows reciprocal in memory: row sums, flags, missing counts
/// and two offset arrays, a row's entry list, the sixteen groups' row sums
/// (exact and stored), their total, the row scales before and after, and
/// the balancing's twelve Newton and CG vectors.
const AVERAGING_BYTES: u64 = 8 + 3 + 8 + 2 * 8 + 24 + 16 * 16 + 16 + 2 * 8 + 12 * 8;

/// The bytes per patch each worker thread holds: the GPU engine's dense
/// row accumulator (an f32 and a bit a patch) and the averaging's scatter
/// vectors (four row chunks a thread, an f64 a patch each).
pub const PER_THREAD_BYTES: u64 = 4 + 1 + 4 * 8;

/// The program itself, its threads' stacks, the GPU driver (about 150 MiB
/// for a small scene with the software rasterizer), and the averaging's
/// segment table (at most 64 MiB past what the rows take); counted once.
pub const BASE_BYTES: u64 = 320 << 20;

/// The bytes per patch the matrix method holds beyond the mesh, whatever
/// the thread count: what, and how many.
pub fn matrix_per_patch() -> [(&'static str, u64); 7] {
    [
        ("the system", SYSTEM_BYTES),
        // The pipeline's, the cache's and the averaging's copies.
        ("needed-row flags", 3),
        (
            "the patch cache's per-row bookkeeping",
            crate::matrix::CACHE_BYTES_PER_PATCH as u64,
        ),
        ("the engine's hierarchies and tables", ENGINE_BYTES),
        // Offsets and row scales, as computed and as balanced.
        ("the assembled matrix's rows", 4 * 8),
        ("making the rows reciprocal", AVERAGING_BYTES),
        (
            "the solver's vectors and the lit scene",
            SOLVER_BYTES + WRITTEN_BYTES,
        ),
    ]
}

/// The memory a run will need, and its parts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct MemoryEstimate {
    /// Patches the cut makes.
    pub patches: u64,
    /// Bytes of the subdivision ([`SubdivisionEstimate::bytes`]).
    pub mesh: u64,
    /// Bytes per patch beyond the mesh (threads included).
    pub per_patch: u64,
    /// Bytes the rows may take: twice the cache budget, or twice the whole
    /// matrix as f32 factors and u32 columns when smaller (zero without
    /// form factors).
    pub rows: u64,
    /// The fixed part ([`BASE_BYTES`]; zero for the mesh alone).
    pub base: u64,
    /// Address space reserved beyond what is resident (thread stacks and
    /// allocator arenas, the GPU driver's mappings), counted only against
    /// an address-space limit ([`MemoryEstimate::under_address_space_limit`]).
    pub reserved: u64,
    /// Everything together.
    pub total: u64,
}

impl MemoryEstimate {
    /// The estimate for `subdivision` under `workload`, with `threads`
    /// worker threads.
    pub fn new(subdivision: &SubdivisionEstimate, workload: Workload, threads: usize) -> Self {
        let n = subdivision.patches;
        let (per_patch, rows, base) = match workload {
            Workload::Mesh => (0, 0, 0),
            Workload::Hierarchical => (SYSTEM_BYTES + SOLVER_BYTES + WRITTEN_BYTES, 0, BASE_BYTES),
            Workload::Matrix { cache_bytes } => {
                let fixed: u64 = matrix_per_patch().iter().map(|(_, b)| b).sum();
                let whole = n.saturating_mul(n).saturating_mul(8);
                (
                    fixed + threads as u64 * PER_THREAD_BYTES,
                    cache_bytes.min(whole).saturating_mul(2),
                    BASE_BYTES,
                )
            }
        };
        let total = subdivision
            .bytes
            .saturating_add(n.saturating_mul(per_patch))
            .saturating_add(rows)
            .saturating_add(base);
        MemoryEstimate {
            patches: n,
            mesh: subdivision.bytes,
            per_patch,
            rows,
            base,
            reserved: 0,
            total,
        }
    }

    /// The estimate against an address-space limit (`ulimit -v`), which
    /// counts reservations that are never resident: each thread's
    /// allocator arena (64 MiB) and stack, for the worker threads and two
    /// more, and the GPU driver's mappings (128 MiB). Measured: the Cornell
    /// box at 2,888 patches aborted under 732 MiB and ran under 830 MiB.
    pub fn under_address_space_limit(mut self, threads: usize) -> Self {
        if self.base > 0 {
            self.reserved = (threads as u64 + 2) * (64 << 20) + (128 << 20);
            self.total = self.total.saturating_add(self.reserved);
        }
        self
    }

    /// "1.2 GiB for the patches, 3.4 GiB at 712 B a patch for the rest of
    /// the computation, 2.0 GiB for the form-factor rows (the cache
    /// budget), 320.0 MiB for the program".
    pub fn describe(&self) -> String {
        let mut parts = vec![format!("{} for the patches", human_bytes(self.mesh as f64))];
        if self.per_patch > 0 {
            parts.push(format!(
                "{} at {} B a patch for the rest of the computation",
                human_bytes(self.patches.saturating_mul(self.per_patch) as f64),
                self.per_patch
            ));
        }
        if self.rows > 0 {
            parts.push(format!(
                "{} for the form-factor rows (the cache budget)",
                human_bytes(self.rows as f64)
            ));
        }
        if self.base > 0 {
            parts.push(format!("{} for the program", human_bytes(self.base as f64)));
        }
        if self.reserved > 0 {
            parts.push(format!(
                "{} of address space its threads and the GPU driver reserve",
                human_bytes(self.reserved as f64)
            ));
        }
        parts.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{estimate_subdivision, Patch, PatchExposure, PatchId};
    use crate::scene::{shapes, Material};
    use crate::solve::RadiositySystem;

    /// The bytes of the vectors the mesh, the system and the lit scene
    /// actually hold for a cut, against the estimate's parts: the mesh
    /// part covers the mesh, the per-patch part the system and the lit
    /// scene with room to spare.
    #[test]
    fn the_estimate_covers_the_vectors_a_cut_allocates() {
        let scene = shapes::cube_inward(8.0, Material::default());
        let subdivision = estimate_subdivision(&scene, 0.05).unwrap();
        let mesh = crate::mesh::divide(&scene, 0.05).unwrap();
        let n = mesh.patch_count();
        assert_eq!(subdivision.patches, n as u64);
        let mesh_bytes = n
            * (size_of::<Patch>() + size_of::<PatchId>() + size_of::<PatchExposure>())
            + std::mem::size_of_val(mesh.sources());
        assert!(
            subdivision.bytes >= mesh_bytes as u64,
            "{subdivision:?} < {mesh_bytes}"
        );
        let system = RadiositySystem::from_mesh(&mesh);
        let lit = mesh.to_scene(Some(&system.initial));
        let held = system.area.capacity() * size_of::<f64>()
            + (system.emission.capacity()
                + system.reflectivity.capacity()
                + system.initial.capacity())
                * size_of::<Rgb>()
            + lit
                .entities
                .iter()
                .map(|e| e.triangles.capacity())
                .sum::<usize>()
                * size_of::<Triangle>();
        let estimate = MemoryEstimate::new(&subdivision, Workload::Matrix { cache_bytes: 0 }, 1);
        assert_eq!(estimate.rows, 0);
        assert!(
            estimate.per_patch * n as u64 >= 2 * held as u64,
            "{estimate:?} against {held}"
        );
        assert_eq!(
            estimate.total,
            subdivision.bytes + estimate.per_patch * n as u64 + BASE_BYTES
        );
    }

    /// The rows count twice the cache budget, or twice the whole matrix
    /// when smaller; the threads add their accumulators; the mesh alone
    /// is the subdivision's bytes.
    #[test]
    fn the_rows_and_threads_are_counted() {
        let subdivision = SubdivisionEstimate {
            patches: 80_000_000,
            bytes: 80_000_000 * 250,
        };
        let one = MemoryEstimate::new(
            &subdivision,
            Workload::Matrix {
                cache_bytes: 1 << 30,
            },
            1,
        );
        assert_eq!(one.rows, 2 << 30);
        let sixteen = MemoryEstimate::new(
            &subdivision,
            Workload::Matrix {
                cache_bytes: 1 << 30,
            },
            16,
        );
        assert_eq!(sixteen.per_patch - one.per_patch, 15 * PER_THREAD_BYTES);
        // Eighty million patches need far more than the mesh's 18.6 GiB.
        assert!(one.total > 100 << 30, "{one:?}");
        let small = SubdivisionEstimate {
            patches: 100,
            bytes: 100 * 250,
        };
        let whole = MemoryEstimate::new(
            &small,
            Workload::Matrix {
                cache_bytes: 1 << 30,
            },
            1,
        );
        assert_eq!(whole.rows, 2 * 100 * 100 * 8);
        let mesh = MemoryEstimate::new(&subdivision, Workload::Mesh, 16);
        assert_eq!(mesh.total, subdivision.bytes);
        assert_eq!(mesh.under_address_space_limit(16), mesh);
        let limited = one.under_address_space_limit(16);
        assert_eq!(limited.total - one.total, 18 * (64 << 20) + (128 << 20));
        assert!(limited.describe().contains("of address space"));
        assert!(one
            .describe()
            .contains("a patch for the rest of the computation"));
    }
}

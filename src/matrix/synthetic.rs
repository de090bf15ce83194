//! Synthetic form-factor matrices with known properties, for tests and
//! benches of the cache and the solvers without an engine: the inside of a
//! sphere (F_ij = A_j / A_total, rows summing to 1), random systems with
//! the structure of real scenes (random areas, exact reciprocity
//! A_i F_ij = A_j F_ji, row sums below 1, mostly local sparsity), and
//! [`MatrixEngine`], a [`FormFactorEngine`] that serves rows of a stored
//! matrix and counts what it was asked for.

use super::{CompactCsr, MatrixError};
use crate::formfactor::{FormFactorEngine, FormFactorError, FormFactorRow};
use crate::mesh::{EntityId, Mesh, Patch, PatchId, SourceId, SourceTriangle};
use crate::scene::Material;
use glam::DVec3;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A small deterministic random generator (SplitMix64), so synthetic
/// systems are the same on every machine.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform value in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A uniform value in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A uniform index in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// Random patch areas between `lo` and `hi` (log-uniform).
pub fn random_areas(n: usize, lo: f64, hi: f64, rng: &mut SplitMix64) -> Vec<f64> {
    (0..n)
        .map(|_| (rng.uniform(lo.ln(), hi.ln())).exp())
        .collect()
}

/// The dense form-factor matrix of the inside of a sphere cut into patches
/// of the given areas: F_ij = A_j / A_total for every i and j (a patch of a
/// concave sphere sees itself too), so every row sums to 1 in exact
/// arithmetic.
pub fn sphere_matrix(areas: &[f64]) -> CompactCsr {
    let n = areas.len();
    let total: f64 = areas.iter().sum();
    let row: Vec<f32> = areas.iter().map(|a| (a / total) as f32).collect();
    let mut columns = Vec::with_capacity(n * n);
    let mut values = Vec::with_capacity(n * n);
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0);
    for _ in 0..n {
        columns.extend(0..n as u32);
        values.extend_from_slice(&row);
        offsets.push(columns.len());
    }
    CompactCsr::try_from_parts(n, offsets, columns, values).expect("sphere matrix is valid")
}

/// Shape of a random reciprocal system.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RandomSystemShape {
    /// Number of patches.
    pub patches: usize,
    /// Mean non-zeros per row (before merging duplicates).
    pub nonzeros_per_row: usize,
    /// Row sums are drawn uniformly from this range (at most 1).
    pub row_sum_range: (f64, f64),
    /// Fraction of a row's partners drawn near its own index (the rest
    /// anywhere), like the spatially coherent numbering of real meshes.
    pub local_fraction: f64,
    /// Seed of the generator.
    pub seed: u64,
}

/// A random system with realistic structure: areas (log-uniform in
/// [0.2, 2]), a symmetric sparsity pattern, factors F_ij = G_ij / A_i for a
/// symmetric coupling G (so A_i F_ij = A_j F_ji exactly before the f32
/// rounding), and row sums scaled to the targets drawn from
/// `row_sum_range` (symmetric Sinkhorn scaling; a range of (1, 1) gives a
/// closed system, exact after [`CompactCsr::close_rows`]). Returns the
/// areas and the matrix.
pub fn random_reciprocal(shape: RandomSystemShape) -> (Vec<f64>, CompactCsr) {
    let n = shape.patches;
    let mut rng = SplitMix64(shape.seed);
    let areas = random_areas(n, 0.2, 2.0, &mut rng);
    let half = (shape.nonzeros_per_row / 2).max(1);
    let window = (shape.nonzeros_per_row * 8).max(16);
    let mut triplets: Vec<(u32, u32, f64)> = Vec::with_capacity(n * half * 2);
    if n >= 2 {
        for i in 0..n {
            for _ in 0..half {
                let j = if rng.next_f64() < shape.local_fraction {
                    let lo = i.saturating_sub(window / 2);
                    let hi = (lo + window).min(n);
                    lo + rng.below(hi - lo)
                } else {
                    rng.below(n)
                };
                if j == i {
                    continue;
                }
                let g = rng.uniform(0.1, 1.0) * areas[i] * areas[j];
                triplets.push((i as u32, j as u32, g));
                triplets.push((j as u32, i as u32, g));
            }
        }
    }
    triplets.sort_unstable_by_key(|t| (t.0, t.1));
    let mut offsets = vec![0usize; n + 1];
    let mut columns: Vec<u32> = Vec::with_capacity(triplets.len());
    let mut coupling: Vec<f64> = Vec::with_capacity(triplets.len());
    let mut last: Option<(u32, u32)> = None;
    for (i, j, g) in triplets {
        if last == Some((i, j)) {
            *coupling.last_mut().unwrap() += g;
        } else {
            columns.push(j);
            coupling.push(g);
            offsets[i as usize + 1] = columns.len();
            last = Some((i, j));
        }
    }
    for i in 0..n {
        offsets[i + 1] = offsets[i + 1].max(offsets[i]);
    }
    // Symmetric scaling d_i G_ij d_j so that row i sums to t_i A_i.
    let targets: Vec<f64> = (0..n)
        .map(|_| rng.uniform(shape.row_sum_range.0, shape.row_sum_range.1))
        .collect();
    let mut d = vec![1.0f64; n];
    for _ in 0..500 {
        let mut worst = 0.0f64;
        for i in 0..n {
            let mut s = 0.0;
            for k in offsets[i]..offsets[i + 1] {
                s += coupling[k] * d[columns[k] as usize];
            }
            s *= d[i];
            if s > 0.0 {
                let ratio = targets[i] * areas[i] / s;
                worst = worst.max((ratio - 1.0).abs());
                d[i] *= ratio.sqrt();
            }
        }
        if worst < 1e-13 {
            break;
        }
    }
    let mut values = vec![0.0f64; coupling.len()];
    let mut max_sum = 0.0f64;
    for i in 0..n {
        let mut s = 0.0;
        for k in offsets[i]..offsets[i + 1] {
            values[k] = d[i] * coupling[k] * d[columns[k] as usize] / areas[i];
            s += values[k];
        }
        max_sum = max_sum.max(s);
    }
    let cap = shape.row_sum_range.1.min(1.0);
    let shrink = if max_sum > cap { cap / max_sum } else { 1.0 };
    let values: Vec<f32> = values.iter().map(|&v| (v * shrink) as f32).collect();
    let matrix = CompactCsr::try_from_parts(n, offsets, columns, values)
        .expect("random reciprocal matrix is valid");
    (areas, matrix)
}

/// A mesh of `areas.len()` unconnected patches with exactly those areas
/// (right triangles in the z = 0 plane), for engines that need a mesh.
pub fn mesh_with_areas(areas: &[f64]) -> Mesh {
    let patches: Vec<Patch> = areas
        .iter()
        .enumerate()
        .map(|(i, &a)| {
            let s = (2.0 * a).sqrt();
            let o = DVec3::new(3.0 * i as f64, 0.0, 0.0);
            let mut p = Patch::from_vertices(
                [o, o + DVec3::new(s, 0.0, 0.0), o + DVec3::new(0.0, s, 0.0)],
                Material::default(),
                EntityId(0),
                SourceId(i as u32),
                0,
            );
            p.area = a;
            p
        })
        .collect();
    // Each patch is its own source triangle, left uncut.
    let sources = patches
        .iter()
        .enumerate()
        .map(|(i, p)| SourceTriangle {
            vertices: p.vertices,
            material: p.material,
            entity: EntityId(0),
            depth: 0,
            local_table_offset: i as u32,
        })
        .collect();
    Mesh::new(
        vec!["synthetic".into()],
        std::iter::once(0..areas.len() as u32).collect(),
        patches,
        sources,
        (0..areas.len() as u32).map(PatchId).collect(),
        f64::INFINITY,
        Vec::new(),
    )
    .expect("one uncut source per patch")
}

/// A [`FormFactorEngine`] serving the rows of a stored matrix, counting the
/// rows and calls it was asked for (shared counters, readable after the
/// engine moved into a cache).
pub struct MatrixEngine {
    mesh: Mesh,
    matrix: Arc<CompactCsr>,
    rows_served: Arc<AtomicU64>,
    calls: Arc<AtomicU64>,
}

/// Counters of a [`MatrixEngine`], shared with it.
#[derive(Clone, Debug)]
pub struct EngineCounters {
    /// Rows computed so far.
    pub rows: Arc<AtomicU64>,
    /// `compute_rows` calls so far.
    pub calls: Arc<AtomicU64>,
}

impl EngineCounters {
    /// Rows computed so far.
    pub fn rows(&self) -> u64 {
        self.rows.load(Ordering::Relaxed)
    }
    /// Calls so far.
    pub fn calls(&self) -> u64 {
        self.calls.load(Ordering::Relaxed)
    }
}

impl MatrixEngine {
    /// An engine over `matrix` for patches of the given areas.
    pub fn new(areas: &[f64], matrix: Arc<CompactCsr>) -> Result<MatrixEngine, MatrixError> {
        if areas.len() != matrix.patch_count() {
            return Err(super::InvalidMatrix::PerPatch {
                what: "areas",
                got: areas.len(),
                patches: matrix.patch_count(),
            }
            .into());
        }
        Ok(MatrixEngine {
            mesh: mesh_with_areas(areas),
            matrix,
            rows_served: Arc::default(),
            calls: Arc::default(),
        })
    }

    /// The shared counters.
    pub fn counters(&self) -> EngineCounters {
        EngineCounters {
            rows: self.rows_served.clone(),
            calls: self.calls.clone(),
        }
    }
}

impl FormFactorEngine for MatrixEngine {
    fn describe(&self) -> String {
        format!(
            "stored matrix ({} patches, {} non-zeros)",
            self.matrix.patch_count(),
            self.matrix.nnz()
        )
    }

    fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        receivers
            .iter()
            .map(|r| {
                if r.index() >= self.matrix.patch_count() {
                    return Err(FormFactorError::NoSuchPatch {
                        patch: r.0,
                        patches: self.matrix.patch_count(),
                    });
                }
                self.rows_served.fetch_add(1, Ordering::Relaxed);
                Ok(self.matrix.row_owned(r.index()))
            })
            .collect()
    }
}

/// A [`FormFactorEngine`] whose row i is made from i alone: between
/// `max_factors / 12` and `max_factors` factors, senders in runs of up to
/// 8 consecutive patches near i, as the rows of a real mesh come. It holds
/// no matrix, so the cache can be tested and benched at any size.
pub struct GeneratedEngine {
    mesh: Mesh,
    max_factors: usize,
    rows_served: Arc<AtomicU64>,
}

impl GeneratedEngine {
    /// An engine over `patches` unit-area patches.
    pub fn new(patches: usize, max_factors: usize) -> GeneratedEngine {
        GeneratedEngine {
            mesh: mesh_with_areas(&vec![1.0; patches]),
            max_factors: max_factors.max(12),
            rows_served: Arc::default(),
        }
    }

    /// Rows computed so far (shared: readable after the engine moved).
    pub fn rows_served(&self) -> Arc<AtomicU64> {
        self.rows_served.clone()
    }

    /// Row i, as the engine computes it.
    pub fn row(&self, i: usize) -> FormFactorRow {
        let n = self.mesh.patches().len();
        let mut rng = SplitMix64(i as u64 * 0x9E37 + 1);
        let k = self.max_factors / 12 + rng.below(self.max_factors - self.max_factors / 12 + 1);
        let mut senders = Vec::with_capacity(k);
        let mut s = i - rng.below(4 * k).min(i);
        while senders.len() < k && s < n {
            let run = 1 + rng.below(8);
            for _ in 0..run {
                if senders.len() < k && s < n && s != i {
                    senders.push(s as u32);
                }
                s += 1;
            }
            s += rng.below(40);
        }
        let factors = senders
            .iter()
            .map(|_| rng.uniform(0.1, 1.0) as f32 / k as f32)
            .collect();
        FormFactorRow::from_sorted(senders, factors)
    }
}

impl FormFactorEngine for GeneratedEngine {
    fn describe(&self) -> String {
        format!(
            "generated rows ({} patches, up to {} factors a row)",
            self.mesh.patches().len(),
            self.max_factors
        )
    }

    fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        let n = self.mesh.patches().len();
        receivers
            .iter()
            .map(|r| {
                if r.index() >= n {
                    return Err(FormFactorError::NoSuchPatch {
                        patch: r.0,
                        patches: n,
                    });
                }
                self.rows_served.fetch_add(1, Ordering::Relaxed);
                Ok(self.row(r.index()))
            })
            .collect()
    }
}

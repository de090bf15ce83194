//! What a subdivision and its form-factor matrix will cost, found before
//! they are made: the patch count and the bytes [`super::divide`] will
//! allocate (so that a scene too large for the machine is refused with a
//! number instead of aborting in the allocator), and a bound on the
//! non-zeros of the matrix from the pairs of patches that face each other,
//! counted on a sample of pairs so that it costs about what the
//! subdivision costs, whatever the patch count.

use super::{
    DivideError, Mesh, Patch, PatchExposure, PatchId, QueuedPiece, SourceTriangle, MAX_DEPTH,
};
use crate::scene::Scene;

/// The cost of cutting a scene at one area limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SubdivisionEstimate {
    /// Patches the mesh will have.
    pub patches: u64,
    /// Bytes the subdivision allocates at most: the patches, the table
    /// from local index to patch, the patches' exposures, the source
    /// triangles (twice: their list
    /// grows by doubling), and the queue of pieces (at most twice the
    /// largest entity's patches, as a deque grows by doubling).
    pub bytes: u64,
}

/// Counts the patches of `scene` cut at `max_area` and the bytes that
/// takes, without making them. Refuses a limit that makes more patches
/// than a [`PatchId`] can number.
pub fn estimate_subdivision(
    scene: &Scene,
    max_area: f64,
) -> Result<SubdivisionEstimate, DivideError> {
    if max_area.is_nan() || max_area <= 0.0 {
        return Err(DivideError::NotPositive(max_area));
    }
    let too_many = DivideError::TooManyPatches {
        max_area,
        limit: u32::MAX as u64,
    };
    let mut total: u64 = 0;
    let mut largest_entity: u64 = 0;
    let mut sources: u64 = 0;
    for entity in &scene.entities {
        let mut in_entity: u64 = 0;
        for t in &entity.triangles {
            let depth = super::depth_for_triangle(&t.vertices, max_area);
            if depth >= MAX_DEPTH
                && super::triangle_area(&t.vertices) / 4f64.powi(MAX_DEPTH as i32) > max_area
            {
                return Err(too_many);
            }
            in_entity += 1u64 << (2 * depth as u64);
            sources += 1;
        }
        total += in_entity;
        largest_entity = largest_entity.max(in_entity);
        if total > u32::MAX as u64 {
            return Err(too_many);
        }
    }
    let per_patch = (std::mem::size_of::<Patch>()
        + std::mem::size_of::<PatchId>()
        + std::mem::size_of::<PatchExposure>()) as u64;
    let bytes = total * per_patch
        + 2 * sources * std::mem::size_of::<SourceTriangle>() as u64
        + 2 * largest_entity * std::mem::size_of::<QueuedPiece>() as u64;
    Ok(SubdivisionEstimate {
        patches: total,
        bytes,
    })
}

/// The bound on the matrix's non-zeros from facing pairs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacingPairs {
    /// Ordered pairs (i, j), i != j, whose patches face each other (each
    /// centroid in front of the other's plane), exact or estimated.
    pub pairs: f64,
    /// Pairs tested.
    pub tested: u64,
    /// Receivers and senders sampled (each), when the count is estimated
    /// from a sample; `None` when every pair was tested.
    pub sample: Option<usize>,
}

/// Receivers and senders each sampled by [`facing_pairs`] beyond which
/// it estimates (the test then costs `FACING_SAMPLE^2` pairs).
pub const FACING_SAMPLE: usize = 2000;

/// Counts the ordered pairs of patches that face each other: an upper
/// bound on the non-zeros of the form-factor matrix, since occlusion only
/// removes pairs. Up to [`FACING_SAMPLE`] patches every pair is tested;
/// beyond, `FACING_SAMPLE` receivers and as many senders, evenly spread
/// over the patch order (senders offset by half a step, so that a receiver
/// is never its own sample's sender), and the fraction found facing is
/// scaled to the n (n - 1) ordered pairs.
pub fn facing_pairs(mesh: &Mesh) -> FacingPairs {
    use rayon::prelude::*;
    let n = mesh.patch_count();
    let faces = |pi: &Patch, pj: &Patch| {
        pi.normal.dot(pj.centroid - pi.centroid) > 0.0
            && pj.normal.dot(pi.centroid - pj.centroid) > 0.0
    };
    if n <= FACING_SAMPLE {
        let counted: usize = (0..n)
            .into_par_iter()
            .map(|i| {
                let pi = &mesh.patches[i];
                (0..n)
                    .filter(|&j| j != i && faces(pi, &mesh.patches[j]))
                    .count()
            })
            .sum();
        return FacingPairs {
            pairs: counted as f64,
            tested: (n * n.saturating_sub(1)) as u64,
            sample: None,
        };
    }
    let spread = |k: usize, offset: f64| -> usize {
        (((k as f64 + offset) * n as f64 / FACING_SAMPLE as f64) as usize).min(n - 1)
    };
    let receivers: Vec<usize> = (0..FACING_SAMPLE).map(|k| spread(k, 0.0)).collect();
    let senders: Vec<usize> = (0..FACING_SAMPLE).map(|k| spread(k, 0.5)).collect();
    let (counted, tested) = receivers
        .par_iter()
        .map(|&i| {
            let pi = &mesh.patches[i];
            let mut counted = 0usize;
            let mut tested = 0usize;
            for &j in &senders {
                if j != i {
                    tested += 1;
                    counted += usize::from(faces(pi, &mesh.patches[j]));
                }
            }
            (counted, tested)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let all_pairs = n as f64 * (n - 1) as f64;
    FacingPairs {
        pairs: counted as f64 / tested.max(1) as f64 * all_pairs,
        tested: tested as u64,
        sample: Some(FACING_SAMPLE),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{shapes, Material};

    fn room(size: f64) -> Scene {
        shapes::cube_inward(size, Material::default())
    }

    #[test]
    fn the_estimate_counts_the_patches_and_bounds_the_bytes_divide_allocates() {
        let scene = room(8.0);
        for max_area in [100.0, 4.0, 1.0, 0.3] {
            let estimate = estimate_subdivision(&scene, max_area).unwrap();
            let mesh = super::super::divide(&scene, max_area).unwrap();
            assert_eq!(estimate.patches, mesh.patch_count() as u64);
            let held = mesh.patches.capacity() * std::mem::size_of::<Patch>()
                + mesh.patch_of_local.capacity() * std::mem::size_of::<PatchId>()
                + mesh.sources.capacity() * std::mem::size_of::<SourceTriangle>();
            assert!(
                estimate.bytes >= held as u64,
                "{max_area}: {estimate:?} < {held}"
            );
            assert!(
                estimate.bytes <= 2 * held as u64,
                "{max_area}: {estimate:?} vs {held}"
            );
        }
    }

    /// The case of the hostile-input campaign: one triangle 40,000 units
    /// wide at divide 1 is 4^15 patches, under the 2^32 id limit, yet over
    /// 200 GiB; the estimate says so without allocating.
    #[test]
    fn a_huge_triangle_is_estimated_not_allocated() {
        let mut scene = room(1.0);
        scene.entities.truncate(1);
        scene.entities[0].triangles.truncate(1);
        scene.entities[0].triangles[0].vertices = [
            glam::DVec3::ZERO,
            glam::DVec3::new(40_000.0, 0.0, 0.0),
            glam::DVec3::new(0.0, 40_000.0, 0.0),
        ];
        let estimate = estimate_subdivision(&scene, 1.0).unwrap();
        assert_eq!(estimate.patches, 1 << 30);
        assert!(estimate.bytes > 200 << 30, "{estimate:?}");
    }

    #[test]
    fn facing_pairs_are_exact_when_small_and_sampled_within_a_few_percent_when_large() {
        // Inside a closed inward cube every patch faces the patches of the
        // five other faces and none of its own face.
        for (size, max_area) in [(1.0, 0.1), (16.0, 0.5)] {
            let mesh = super::super::divide(&room(size), max_area).unwrap();
            let n = mesh.patch_count();
            let truth = n as f64 * 5.0 * (n as f64 / 6.0);
            let found = facing_pairs(&mesh);
            if n <= FACING_SAMPLE {
                assert_eq!(found.sample, None);
                assert_eq!(found.pairs, truth);
            } else {
                assert!(n > 4 * FACING_SAMPLE, "{n}");
                assert_eq!(found.sample, Some(FACING_SAMPLE));
                assert!(found.tested <= (FACING_SAMPLE * FACING_SAMPLE) as u64);
                let off = (found.pairs - truth).abs() / truth;
                assert!(off < 0.03, "{} against {truth}: {off}", found.pairs);
            }
        }
    }
}

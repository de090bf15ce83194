//! The two form-factor engines agree on the Cornell box (issue #3): GPU
//! hemicube rows against the CPU reference engine's, row by row and face
//! to face, at a moderate divide (5000 mm^2, 824 patches).
//!
//! Per row the difference is the relative L1 distance
//! `sum_j |F_gpu_ij - F_cpu_ij| / sum_j F_cpu_ij`, and its median over the
//! rows is what must stay within 2%. It is measured against two CPU
//! references:
//! - `ReceiverSampling::Centroid`, the exact factor from the receiver's
//!   centroid with visibility from there: the very quantity a hemicube
//!   standing on the centroid estimates. What is left is the hemicube's
//!   own pixel error. Medians measured (llvmpipe): 6.6% at 64 pixels,
//!   2.5% at 128, 1.3% at 256, so the test runs at 256, the smallest of
//!   the three within 2%.
//! - `ReceiverSampling::Area` (the default), the mean over the receiver,
//!   which is F_ij itself. Against it the hemicube also carries the error
//!   of sampling the receiver at one point: 9.1% at 64 pixels, 4.8% at 128,
//!   3.9% at 256, where the centroid-to-area difference alone is 3.6%. That
//!   part is no fault of the rasterizer: it is largest for neighbouring
//!   patches (the point factor changes across a receiver that is not small
//!   against its distance to the sender) and where an occluder's footprint
//!   cuts a receiver, and it shrinks as the divide gets finer (median
//!   centroid-to-area difference 9.5% at 20000 mm^2, 8.3% at 10000, 3.6% at
//!   5000, 2.7% at 2500). It is printed and only loosely bounded.
//!
//! The test runs on whatever adapter wgpu finds; in CI that is Mesa's
//! software Vulkan adapter. It skips only when no adapter exists and the
//! environment variable `CI` is unset; in CI a missing adapter fails.

use crate::common;

use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine, ReceiverSampling};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::{entity_to_entity, FormFactorEngine, FormFactorRow};
use rrv::mesh::{divide, EntityId, Mesh, PatchId};
use std::sync::{Arc, OnceLock};

/// The divide (mm^2) the engines are compared at: 824 patches.
const DIVIDE: f64 = 5000.0;
/// Hemicube resolution: the smallest of 64, 128, 256 whose median row
/// difference to the centroid reference is within 2% (see the module doc).
const RESOLUTION: u32 = 256;
/// Allowed median per-row L1 difference to the centroid reference.
const MEDIAN_TO_CENTROID: f64 = 0.02;
/// Loose bound on the median per-row L1 difference to the area reference.
const MEDIAN_TO_AREA: f64 = 0.06;
/// Allowed relative difference of face-to-face factors.
const FACE_TO_FACE: f64 = 0.01;

/// The mesh and the rows of every patch from the three engines.
struct Rows {
    mesh: Arc<Mesh>,
    gpu: Vec<FormFactorRow>,
    centroid: Vec<FormFactorRow>,
    area: Vec<FormFactorRow>,
}

/// Computed once for both tests; `None` when the test is skipped.
fn rows() -> Option<&'static Rows> {
    static ROWS: OnceLock<Option<Rows>> = OnceLock::new();
    ROWS.get_or_init(|| {
        let context = common::gpu_context("engine agreement test")?;
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cornell-box.xml");
        let scene =
            rrv::scene::load_scene(std::path::Path::new(path)).expect("the Cornell box loads");
        let mesh = Arc::new(divide(&scene, DIVIDE).expect("the Cornell box divides"));
        let ids: Vec<PatchId> = (0..mesh.patch_count() as u32).map(PatchId).collect();
        let mut gpu = GpuHemicubeEngine::new(
            context,
            mesh.clone(),
            HemicubeParams::default().with_resolution(RESOLUTION),
        )
        .expect("the hemicube engine builds");
        let cpu = |receiver: ReceiverSampling| {
            let mut engine =
                CpuReferenceEngine::new(mesh.clone(), CpuParams::default().with_receiver(receiver));
            assert!(engine.casts_rays(), "the Cornell box needs visibility rays");
            engine.compute_rows(&ids).expect("cpu rows")
        };
        Some(Rows {
            gpu: gpu.compute_rows(&ids).expect("gpu rows"),
            centroid: cpu(ReceiverSampling::Centroid),
            area: cpu(ReceiverSampling::Area),
            mesh,
        })
    })
    .as_ref()
}

/// `sum_j |F_gpu_ij - F_cpu_ij| / sum_j F_cpu_ij` over the union of both
/// rows' senders; `None` for a row the reference leaves empty.
fn relative_l1(gpu: &FormFactorRow, cpu: &FormFactorRow) -> Option<f64> {
    let total = cpu.sum();
    if total <= 0.0 {
        return None;
    }
    let (mut i, mut j, mut difference) = (0, 0, 0.0);
    while i < gpu.senders().len() || j < cpu.senders().len() {
        let a = gpu.senders().get(i).copied().unwrap_or(u32::MAX);
        let b = cpu.senders().get(j).copied().unwrap_or(u32::MAX);
        if a == b {
            difference += (gpu.factors()[i] as f64 - cpu.factors()[j] as f64).abs();
            i += 1;
            j += 1;
        } else if a < b {
            difference += gpu.factors()[i] as f64;
            i += 1;
        } else {
            difference += cpu.factors()[j] as f64;
            j += 1;
        }
    }
    Some(difference / total)
}

/// Median over the rows of [`relative_l1`], and how many rows it covers.
fn median_relative_l1(gpu: &[FormFactorRow], cpu: &[FormFactorRow]) -> (f64, usize) {
    let mut differences: Vec<f64> = gpu
        .iter()
        .zip(cpu)
        .filter_map(|(g, c)| relative_l1(g, c))
        .collect();
    assert!(!differences.is_empty(), "no row to compare");
    differences.sort_by(f64::total_cmp);
    let n = differences.len();
    let median = if n % 2 == 1 {
        differences[n / 2]
    } else {
        0.5 * (differences[n / 2 - 1] + differences[n / 2])
    };
    (median, n)
}

#[test]
fn the_helper_measures_relative_l1_over_both_rows_senders() {
    let gpu = FormFactorRow::new(vec![1, 2, 5], vec![0.25, 0.5, 0.125]).unwrap();
    let cpu = FormFactorRow::new(vec![2, 3, 5], vec![0.25, 0.5, 0.25]).unwrap();
    // |0.25 - 0| + |0.5 - 0.25| + |0 - 0.5| + |0.125 - 0.25| over 1.
    assert_eq!(relative_l1(&gpu, &cpu), Some(1.125));
    assert_eq!(relative_l1(&cpu, &cpu), Some(0.0));
    assert_eq!(relative_l1(&gpu, &FormFactorRow::default()), None);
}

#[test]
fn gpu_rows_match_the_centroid_reference_on_the_cornell_box() {
    let Some(rows) = rows() else {
        return;
    };
    assert_eq!(rows.mesh.patch_count(), 824);
    let (to_centroid, n) = median_relative_l1(&rows.gpu, &rows.centroid);
    let (to_area, _) = median_relative_l1(&rows.gpu, &rows.area);
    let (centroid_to_area, _) = median_relative_l1(&rows.centroid, &rows.area);
    eprintln!(
        "Cornell box, divide {DIVIDE} mm^2, {} patches, hemicubes of {RESOLUTION} pixels, \
         median per-row L1 difference over {n} rows: {:.2}% to the centroid reference, \
         {:.2}% to the area reference (centroid to area reference alone: {:.2}%)",
        rows.mesh.patch_count(),
        100.0 * to_centroid,
        100.0 * to_area,
        100.0 * centroid_to_area
    );
    // Patches under the blocks and under the light see nothing from their
    // centroids (the occluder is a hair away): the hemicube must agree.
    let blind: Vec<usize> = (0..rows.centroid.len())
        .filter(|&i| rows.centroid[i].nnz() == 0)
        .collect();
    let leak = blind.iter().map(|&i| rows.gpu[i].sum()).fold(0.0, f64::max);
    eprintln!(
        "{} rows see nothing from their centroids; the largest GPU row sum among them is {leak:.2e}",
        blind.len()
    );
    assert!(
        !blind.is_empty() && leak < 1e-3,
        "GPU rows of blind patches sum to {leak}"
    );
    assert!(
        to_centroid <= MEDIAN_TO_CENTROID,
        "median row difference to the centroid reference {:.2}% exceeds {:.0}%",
        100.0 * to_centroid,
        100.0 * MEDIAN_TO_CENTROID
    );
    // Receiver point sampling (see the module doc): the hemicube is
    // compared with the mean over the receiver, which it does not measure.
    assert!(
        to_area <= MEDIAN_TO_AREA,
        "median row difference to the area reference {:.2}% exceeds {:.0}%",
        100.0 * to_area,
        100.0 * MEDIAN_TO_AREA
    );
}

#[test]
fn face_to_face_factors_of_the_room_agree() {
    let Some(rows) = rows() else {
        return;
    };
    let mesh = &rows.mesh;
    let entity = |name: &str| {
        EntityId(
            mesh.entity_names()
                .iter()
                .position(|n| n == name)
                .unwrap_or_else(|| panic!("no entity {name}")) as u32,
        )
    };
    let room = ["floor", "ceiling", "back-wall", "left-wall", "right-wall"];
    let mut failures = Vec::new();
    for from in room {
        for to in room.iter().filter(|&&to| to != from) {
            let (a, b) = (entity(from), entity(to));
            let gpu = entity_to_entity(mesh, &rows.gpu, a, b);
            let centroid = entity_to_entity(mesh, &rows.centroid, a, b);
            let area = entity_to_entity(mesh, &rows.area, a, b);
            let to_centroid = (gpu - centroid) / centroid;
            let to_area = (gpu - area) / area;
            eprintln!(
                "F {from} -> {to}: gpu {gpu:.5}, centroid reference {centroid:.5} \
                 ({:+.2}%), area reference {area:.5} ({:+.2}%)",
                100.0 * to_centroid,
                100.0 * to_area
            );
            if to_centroid.abs() > FACE_TO_FACE {
                failures.push(format!(
                    "{from} -> {to}: {:+.2}% to the centroid reference",
                    100.0 * to_centroid
                ));
            }
            // Against the exact F from every face. The floor and the
            // ceiling carry footprints (the blocks stand on the floor, the
            // light hangs 0.1 mm below the ceiling and hides it): the
            // patches under them are hidden now, and a patch that straddles
            // one weighs its exposed area and is sampled at one point of its
            // exposed part, clear of the footprint, which sees a little more
            // of the room than the part's average point (the floor's factors
            // come out 0.5% to 1.3% high; 1.2% to 2.8% when that point was
            // the one farthest from the footprint). When hemicubes stood on
            // the centroids, a centroid lay under a footprint or not, and
            // these factors missed by up to 3.6%.
            let walls = ["back-wall", "left-wall", "right-wall"];
            let bound = if walls.contains(&from) {
                FACE_TO_FACE
            } else {
                2.0 * FACE_TO_FACE
            };
            if to_area.abs() > bound {
                failures.push(format!(
                    "{from} -> {to}: {:+.2}% to the area reference (allowed {:.0}%)",
                    100.0 * to_area,
                    100.0 * bound
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "face-to-face factors differ:\n{}",
        failures.join("\n")
    );
}

//! Timings of the accuracy study's main configurations (see
//! `examples/accuracy_study.rs` and `docs/accuracy.md`), with small sample
//! sizes: GPU hemicube rows of the 192-patch unit cube at 64 and 256
//! pixels, the CPU hemicube with the 2007 weight table at 256 pixels, the
//! CPU reference engine on the same cube, and the compared Gauss-Seidel
//! solve on a 206-patch Cornell box. The GPU benches are skipped without an
//! adapter.

use criterion::{criterion_group, criterion_main, Criterion};
use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::FormFactorEngine;
use rrv::gpu::GpuContext;
use rrv::matrix::{needed_rows, CompactCsr, RowUse};
use rrv::mesh::{divide, Mesh, PatchId};
use rrv::scene::{shapes, Material, Rgb};
use rrv::solve::compare::{reciprocal_average, reference_solution, run_compared, ReferenceKind};
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams};
use rrv::study::{unit_cube_hemicube_rows, HemicubeTable};
use std::sync::Arc;
use std::time::Duration;

fn cube() -> Arc<Mesh> {
    let material = Material {
        emission: Rgb::splat(1.0),
        reflectivity: Rgb::splat(0.5),
        radiosity: Rgb::BLACK,
    };
    Arc::new(divide(&shapes::unit_cube_inward(material), 0.04).unwrap())
}

fn all(mesh: &Mesh) -> Vec<PatchId> {
    (0..mesh.patch_count() as u32).map(PatchId).collect()
}

fn bench(c: &mut Criterion) {
    let mesh = cube();
    let ids = all(&mesh);
    let mut group = c.benchmark_group("accuracy_study");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_secs(1));
    rrv::gpu::rasterize_software_passes_inline();
    match GpuContext::new() {
        Ok(ctx) => {
            let ctx = Arc::new(ctx);
            for resolution in [64u32, 256] {
                let params = HemicubeParams::default().with_resolution(resolution);
                let mut engine = GpuHemicubeEngine::new(ctx.clone(), mesh.clone(), params).unwrap();
                group.bench_function(format!("gpu_cube_192_rows_{resolution}px"), |b| {
                    b.iter(|| engine.compute_rows(&ids).unwrap())
                });
            }
        }
        Err(e) => eprintln!("no GPU adapter ({e}); GPU benches skipped"),
    }
    group.bench_function("cpu_hemicube_2007_weights_cube_192_256px", |b| {
        b.iter(|| {
            unit_cube_hemicube_rows(&mesh, 256, HemicubeTable::Weights2007)
                .unwrap()
                .iter()
                .map(|r| r[0])
                .sum::<f64>()
        })
    });
    let mut cpu = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
    group.bench_function("cpu_reference_cube_192_rows", |b| {
        b.iter(|| cpu.compute_rows(&ids).unwrap())
    });

    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cornell-box.xml");
    let cornell = rrv::scene::load_scene(std::path::Path::new(path)).unwrap();
    let cmesh = Arc::new(divide(&cornell, 20000.0).unwrap());
    let system = RadiositySystem::from_mesh(&cmesh);
    let needed = needed_rows(&system.emission, &system.reflectivity, RowUse::Shooting);
    let mut engine = CpuReferenceEngine::new(cmesh.clone(), CpuParams::default());
    let rows = engine.compute_rows(&all(&cmesh)).unwrap();
    let matrix = CompactCsr::from_rows(&rows).unwrap();
    let mut matrix = reciprocal_average(&matrix, &system.area, &needed).unwrap();
    let (reference, _) = reference_solution(&system, &mut matrix, ReferenceKind::Direct).unwrap();
    group.bench_function("compared_gauss_seidel_cornell_206_to_1e-6", |b| {
        b.iter(|| {
            run_compared(
                &GaussSeidel,
                &system,
                &mut matrix,
                &SolveParams::default(),
                &reference,
            )
            .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! CPU reference engine throughput in receiver-sender pairs per second:
//! the unit cube seen from inside (a convex enclosure: no rays) and the
//! same cube with a floating box (visibility by ray casting). Criterion
//! reports the time per batch of rows; the throughput line is pairs, the
//! number of (receiver, other patch) combinations the batch considers.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use glam::DVec3;
use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::FormFactorEngine;
use rrv::mesh::{divide, PatchId};
use rrv::scene::{shapes, Entity, Material, Scene, Triangle};
use std::sync::Arc;

fn cube_with_box() -> Scene {
    let mut scene = shapes::unit_cube_inward(Material::default());
    for (k, e) in shapes::unit_cube_inward(Material::default())
        .entities
        .into_iter()
        .enumerate()
    {
        let triangles = e
            .triangles
            .into_iter()
            .map(|t| {
                let [a, b, c] = t.vertices.map(|v| DVec3::splat(0.3) + v * 0.3);
                Triangle {
                    vertices: [a, c, b],
                    material: t.material,
                }
            })
            .collect();
        scene.entities.push(Entity {
            name: format!("box{k}"),
            triangles,
        });
    }
    scene
}

fn bench_engine(c: &mut Criterion, name: &str, scene: &Scene, max_area: f64, batch: usize) {
    let mesh = Arc::new(divide(scene, max_area).expect("divide"));
    let mut engine = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
    let n = mesh.patch_count();
    let receivers: Vec<PatchId> = (0..batch.min(n) as u32)
        .map(|i| PatchId(i * (n / batch.min(n)) as u32))
        .collect();
    let mut group = c.benchmark_group("cpu_form_factors");
    group.sample_size(10);
    group.throughput(Throughput::Elements((receivers.len() * (n - 1)) as u64));
    group.bench_function(
        format!("{name}_{n}_patches_{}_rows", receivers.len()),
        |b| b.iter(|| engine.compute_rows(&receivers).expect("rows")),
    );
    group.finish();
}

fn cpu_form_factors(c: &mut Criterion) {
    bench_engine(
        c,
        "convex_cube",
        &shapes::unit_cube_inward(Material::default()),
        1.0 / 512.0,
        256,
    );
    bench_engine(c, "cube_with_box", &cube_with_box(), 1.0 / 128.0, 64);
}

criterion_group!(benches, cpu_form_factors);
criterion_main!(benches);

//! Hemicubes per second of the GPU engine on rooms of about 1k and 10k
//! patches and on the 2007 sample `room3.xml` cut at divide 1 (9448
//! patches from 4888 source triangles, most of them the teapot's and the
//! globes' small ones: the per-triangle cost of a real scene) at resolutions
//! 64, 128 and 256, on whatever adapter wgpu finds
//! (on the CI machine: Mesa's llvmpipe). Each iteration computes the rows
//! of 64 receivers spread over the mesh, so the throughput line reads in
//! hemicubes per second and the time line divided by 64 is the time per
//! hemicube. Without an adapter the benchmark says so and measures nothing.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::DVec3;
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::FormFactorEngine;
use rrv::gpu::GpuContext;
use rrv::mesh::{divide, Mesh, PatchId};
use rrv::scene::{Entity, Material, Scene};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// Receivers per iteration.
const RECEIVERS: usize = 64;

/// An axis-aligned box with its faces facing outwards (or inwards).
fn cuboid(name: &str, lo: DVec3, hi: DVec3, inward: bool) -> Entity {
    rrv::scene::shapes::axis_box(name, lo, hi, inward, Material::default())
}

/// A 10 x 4 x 8 room with four boxes standing in it.
fn room_with_boxes() -> Scene {
    let mut entities = vec![cuboid(
        "room",
        DVec3::ZERO,
        DVec3::new(10.0, 4.0, 8.0),
        true,
    )];
    for (i, (x, z, size)) in [
        (2.0, 2.0, 1.5),
        (6.5, 1.5, 1.0),
        (3.0, 5.5, 2.0),
        (7.5, 6.0, 1.2),
    ]
    .into_iter()
    .enumerate()
    {
        entities.push(cuboid(
            &format!("box{i}"),
            DVec3::new(x, 0.0, z),
            DVec3::new(x + size, size * 1.3, z + size),
            false,
        ));
    }
    Scene {
        entities,
        ..Scene::default()
    }
}

/// The room cut into about `target` patches.
fn room_mesh(target: usize) -> Mesh {
    let scene = room_with_boxes();
    let area: f64 = scene.triangles().map(|t| t.area()).sum();
    (-8..=8)
        .map(|j| divide(&scene, area / target as f64 * 2f64.powf(j as f64 / 4.0)).unwrap())
        .min_by_key(|m| (m.patch_count() as i64 - target as i64).abs())
        .unwrap()
}

fn hemicubes(c: &mut Criterion) {
    rrv::gpu::rasterize_software_passes_inline();
    let context = match GpuContext::new() {
        Ok(context) => Arc::new(context),
        Err(e) => {
            eprintln!("no GPU adapter, nothing to measure: {e}");
            return;
        }
    };
    eprintln!("adapter: {}", context.adapter_summary());
    let mut group = c.benchmark_group("gpu_hemicubes");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4))
        .throughput(Throughput::Elements(RECEIVERS as u64));
    let room3 = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/scenes/rrv/room3.xml"
    ));
    let mut meshes: Vec<(String, Mesh)> = [1_000, 10_000]
        .into_iter()
        .map(|target| ("room".to_owned(), room_mesh(target)))
        .collect();
    match rrv::scene::load_scene(room3) {
        Ok(scene) => meshes.push(("room3 divide 1".to_owned(), divide(&scene, 1.0).unwrap())),
        Err(e) => eprintln!("room3 not measured: {e}"),
    }
    for (name, mesh) in meshes {
        let mesh = Arc::new(mesh);
        let count = mesh.patch_count();
        let step = (count / RECEIVERS).max(1);
        let receivers: Vec<PatchId> = (0..RECEIVERS)
            .map(|i| PatchId(((i * step) % count) as u32))
            .collect();
        for resolution in [64, 128, 256] {
            let params = HemicubeParams::default().with_resolution(resolution);
            let mut engine = GpuHemicubeEngine::new(context.clone(), mesh.clone(), params)
                .expect("engine builds");
            let label = format!("{name}, {count} patches, {} sources", mesh.sources().len());
            group.bench_with_input(
                BenchmarkId::new(label, format!("{resolution} px")),
                &receivers,
                |b, receivers| b.iter(|| engine.compute_rows(receivers).expect("rows")),
            );
        }
    }
    group.finish();
}

criterion_group!(benches, hemicubes);
criterion_main!(benches);

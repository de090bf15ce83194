//! Loading a scene is linear in its size: one objectdef (a cuboid)
//! instanced 2,000, 8,000 and 32,000 times. Before source locations were
//! found only for errors, each instance scanned the file from its start
//! and these took 0.22, 1.52 and 14.9 s; linear, the time per instance
//! stays flat. (`scene::reader`'s tests count the locations a valid file
//! computes: none.)
//!
//! Finding the patches hidden inside other bodies (`rrv::mesh::exposure`)
//! on the 8,000 and 32,000 cuboid scenes' meshes (one patch a triangle)
//! is linear too: each point is tested only against the bodies whose box
//! holds it. Testing every body, these took about 3 and 30 s.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rrv::mesh::{divide, exposure::exposure};
use rrv::scene::parse_scene;
use std::path::Path;

/// A scene with `n` translated instances of one cuboid.
fn instances(n: usize) -> String {
    let mut text = String::from(
        "<scene><head><objectdef name=\"box\"><cuboid reflectivity=\".5,.5,.5\"/></objectdef>\
         </head><body>\n",
    );
    for i in 0..n {
        text.push_str(&format!(
            "<translate dx=\"{}\" dz=\"{}\"><object name=\"box\"/></translate>\n",
            (i % 100) * 2,
            (i / 100) * 2
        ));
    }
    text.push_str("</body></scene>\n");
    text
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("load_instances");
    group.sample_size(10);
    for n in [2_000usize, 8_000, 32_000] {
        let text = instances(n);
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &text, |b, text| {
            b.iter(|| parse_scene(text, Path::new("instances.xml")).unwrap())
        });
    }
    group.finish();
}

fn bench_exposure(c: &mut Criterion) {
    let mut group = c.benchmark_group("exposure");
    group.sample_size(10);
    for n in [8_000usize, 32_000] {
        let scene = parse_scene(&instances(n), Path::new("instances.xml")).unwrap();
        let mesh = divide(&scene, f64::INFINITY).unwrap();
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::from_parameter(n), &mesh, |b, mesh| {
            b.iter(|| exposure(mesh))
        });
    }
    group.finish();
}

criterion_group!(benches, bench, bench_exposure);
criterion_main!(benches);

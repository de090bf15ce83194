//! The Cornell box built in code and solved through the library API: the
//! published quadrilaterals as object definitions, instanced once each, cut
//! into patches, form factors by GPU hemicubes (or the CPU reference when no
//! adapter exists), Gauss-Seidel to 1e-6, and the lit scene written as RRV
//! XML.
//!
//! Run: `cargo run --release --example cornell_box -- [OUT.xml]`

use glam::DVec3;
use rrv::formfactor::cpu::{CpuParams, CpuReferenceEngine};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::FormFactorEngine;
use rrv::matrix::{needed_rows, CacheConfig, PatchCache, RowUse};
use rrv::mesh::divide;
use rrv::scene::{write_computed, Material, Rgb, SceneBuilder};
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::sync::Arc;

type Quad = [[f64; 3]; 4];

fn quad_triangles(q: &Quad) -> Vec<[DVec3; 3]> {
    let v = q.map(DVec3::from_array);
    vec![[v[0], v[1], v[2]], [v[0], v[2], v[3]]]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "cornell-box-lit.xml".into());
    let diffuse = |r, g, b| Material {
        reflectivity: Rgb::new(r, g, b),
        ..Material::default()
    };
    let white = diffuse(0.725, 0.71, 0.68);
    let red = diffuse(0.63, 0.065, 0.05);
    let green = diffuse(0.14, 0.45, 0.091);
    let light = Material {
        emission: Rgb::new(17.0, 12.0, 4.0),
        ..diffuse(0.78, 0.78, 0.78)
    };

    // The published geometry (millimetres), every face wound towards its front.
    let walls: [(&str, Material, Quad); 6] = [
        (
            "floor",
            white,
            [
                [552.8, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 559.2],
                [549.6, 0.0, 559.2],
            ],
        ),
        (
            "ceiling",
            white,
            [
                [556.0, 548.8, 0.0],
                [556.0, 548.8, 559.2],
                [0.0, 548.8, 559.2],
                [0.0, 548.8, 0.0],
            ],
        ),
        (
            "light",
            light,
            [
                [343.0, 548.7, 227.0],
                [343.0, 548.7, 332.0],
                [213.0, 548.7, 332.0],
                [213.0, 548.7, 227.0],
            ],
        ),
        (
            "back-wall",
            white,
            [
                [549.6, 0.0, 559.2],
                [0.0, 0.0, 559.2],
                [0.0, 548.8, 559.2],
                [556.0, 548.8, 559.2],
            ],
        ),
        (
            "right-wall",
            green,
            [
                [0.0, 0.0, 559.2],
                [0.0, 0.0, 0.0],
                [0.0, 548.8, 0.0],
                [0.0, 548.8, 559.2],
            ],
        ),
        (
            "left-wall",
            red,
            [
                [552.8, 0.0, 0.0],
                [549.6, 0.0, 559.2],
                [556.0, 548.8, 559.2],
                [556.0, 548.8, 0.0],
            ],
        ),
    ];
    let short_block: [Quad; 5] = [
        [
            [130.0, 165.0, 65.0],
            [82.0, 165.0, 225.0],
            [240.0, 165.0, 272.0],
            [290.0, 165.0, 114.0],
        ],
        [
            [290.0, 0.0, 114.0],
            [290.0, 165.0, 114.0],
            [240.0, 165.0, 272.0],
            [240.0, 0.0, 272.0],
        ],
        [
            [130.0, 0.0, 65.0],
            [130.0, 165.0, 65.0],
            [290.0, 165.0, 114.0],
            [290.0, 0.0, 114.0],
        ],
        [
            [82.0, 0.0, 225.0],
            [82.0, 165.0, 225.0],
            [130.0, 165.0, 65.0],
            [130.0, 0.0, 65.0],
        ],
        [
            [240.0, 0.0, 272.0],
            [240.0, 165.0, 272.0],
            [82.0, 165.0, 225.0],
            [82.0, 0.0, 225.0],
        ],
    ];
    let tall_block: [Quad; 5] = [
        [
            [423.0, 330.0, 247.0],
            [265.0, 330.0, 296.0],
            [314.0, 330.0, 456.0],
            [472.0, 330.0, 406.0],
        ],
        [
            [423.0, 0.0, 247.0],
            [423.0, 330.0, 247.0],
            [472.0, 330.0, 406.0],
            [472.0, 0.0, 406.0],
        ],
        [
            [472.0, 0.0, 406.0],
            [472.0, 330.0, 406.0],
            [314.0, 330.0, 456.0],
            [314.0, 0.0, 456.0],
        ],
        [
            [314.0, 0.0, 456.0],
            [314.0, 330.0, 456.0],
            [265.0, 330.0, 296.0],
            [265.0, 0.0, 296.0],
        ],
        [
            [265.0, 0.0, 296.0],
            [265.0, 330.0, 296.0],
            [423.0, 330.0, 247.0],
            [423.0, 0.0, 247.0],
        ],
    ];

    let mut builder = SceneBuilder::new();
    for (name, material, q) in &walls {
        builder.define_triangles(name, name, quad_triangles(q), *material)?;
        builder.instance(name)?;
    }
    for (name, faces) in [("short-block", &short_block), ("tall-block", &tall_block)] {
        let triangles = faces.iter().flat_map(quad_triangles).collect();
        builder.define_triangles(name, name, triangles, white)?;
        builder.instance(name)?;
    }
    let scene = builder.build()?;
    let mesh = Arc::new(divide(&scene, 5000.0)?);
    println!("{} patches", mesh.patch_count());

    let engine: Box<dyn FormFactorEngine> = match rrv::gpu::GpuContext::new() {
        Ok(context) => Box::new(GpuHemicubeEngine::new(
            Arc::new(context),
            mesh.clone(),
            HemicubeParams::default(),
        )?),
        Err(e) => {
            eprintln!("no GPU adapter ({e}); using the CPU reference engine");
            Box::new(CpuReferenceEngine::new(mesh.clone(), CpuParams::default()))
        }
    };
    println!("engine: {}", engine.describe());
    let system = RadiositySystem::from_mesh(&mesh);
    let needed = needed_rows(&system.emission, &system.reflectivity, RowUse::Gathering);
    let cache = PatchCache::new(engine, needed, CacheConfig::default())?;
    let (mut matrix, _) = cache.into_csr().map_err(|e| format!("{e:?}"))?;
    let solution = GaussSeidel.solve_silent(&system, &mut matrix, &SolveParams::default())?;
    println!(
        "gauss-seidel: {} iterations, residual {:.2e}",
        solution.info.iterations, solution.info.residual
    );
    for (name, range) in mesh.entity_names.iter().zip(&mesh.entity_patch_ranges) {
        let area: f64 = range.clone().map(|i| mesh.patches[i as usize].area).sum();
        let mut mean = Rgb::BLACK;
        for i in range.clone() {
            mean = mean + solution.radiosity[i as usize] * (mesh.patches[i as usize].area / area);
        }
        println!(
            "  {name:<12} mean radiosity {:.3} {:.3} {:.3}",
            mean[0], mean[1], mean[2]
        );
    }
    write_computed(
        std::path::Path::new(&out),
        &mesh.to_scene(Some(&solution.radiosity)),
    )?;
    println!("written {out}");
    Ok(())
}

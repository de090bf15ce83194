//! The Cornell box built in code and solved through the library API: the
//! published quadrilaterals as object definitions, instanced once each, and
//! then one call ([`rrv::pipeline::compute_scene`]) that cuts them into
//! patches, computes form factors by GPU hemicubes (or the CPU reference
//! when no adapter exists), makes them reciprocal and solves with
//! Gauss-Seidel to 1e-6, as `rrv compute` does; the lit scene is written as
//! RRV XML.
//!
//! Run: `cargo run --release --example cornell_box -- [OUT.xml]`

use glam::DVec3;
use rrv::pipeline::{compute_scene, Observer, Options, Prepared};
use rrv::scene::{Material, Rgb, SceneBuilder};
use std::path::Path;

/// Says which engine computes the rows, and how many patches there are.
struct Say;

impl Observer for Say {
    fn notice(&mut self, line: &str) {
        eprintln!("{line}");
    }
    fn prepared(&mut self, prepared: &Prepared) {
        println!("{} patches", prepared.mesh.patch_count());
    }
}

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
    let mut options = Options::default();
    options.divide = Some(5000.0);
    let report = compute_scene(Path::new("cornell box"), scene, &options, &mut Say)?;
    let (mesh, solution) = (&report.prepared.mesh, &report.solution);
    println!(
        "gauss-seidel: {} iterations, residual {:.2e}",
        solution.info.iterations, solution.info.residual
    );
    for (name, range) in mesh.entity_names().iter().zip(mesh.entity_patch_ranges()) {
        let area: f64 = range.clone().map(|i| mesh.patches()[i as usize].area).sum();
        let mut mean = Rgb::BLACK;
        for i in range.clone() {
            mean = mean + solution.radiosity[i as usize] * (mesh.patches()[i as usize].area / area);
        }
        println!(
            "  {name:<12} mean radiosity {:.3} {:.3} {:.3}",
            mean[0], mean[1], mean[2]
        );
    }
    report.write(Path::new(&out))?;
    println!("written {out}");
    Ok(())
}

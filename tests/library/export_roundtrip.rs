//! Every export format written for a small lit mesh and read back with a
//! reader that shares no code with rrv's writers (ply-rs-bw for PLY, tobj
//! for OBJ, the gltf crate's importer for glTF and GLB): vertex and face
//! counts, positions, colours and their range. Also: an output that cannot
//! be written gives an error naming it and leaves nothing behind.

use glam::DVec3;
use rrv::export::{
    display_mesh, export, DisplayMesh, ExportError, ExportFormat, ExportOptions, PlyColorType,
    PlyEncoding,
};
use rrv::mesh::vertex_colors::ColorMode;
use rrv::mesh::{divide, Mesh};
use rrv::render::tone::ToneScale;
use rrv::scene::{shapes, Entity, Material, Rgb, Scene};
use std::path::Path;

/// An open box corner (floor and two walls, one entity) and a small square
/// light above it (a second entity), cut into a few hundred patches.
fn lit_mesh() -> (Mesh, Vec<Rgb>) {
    let m = Material::default();
    let p = DVec3::new;
    let mut corner = Vec::new();
    corner.extend(shapes::quad(
        p(0., 0., 0.),
        p(0., 0., 1.),
        p(1., 0., 1.),
        p(1., 0., 0.),
        m,
    ));
    corner.extend(shapes::quad(
        p(0., 0., 0.),
        p(0., 1., 0.),
        p(0., 1., 1.),
        p(0., 0., 1.),
        m,
    ));
    corner.extend(shapes::quad(
        p(0., 0., 0.),
        p(1., 0., 0.),
        p(1., 0.5, 0.),
        p(0., 0.5, 0.),
        m,
    ));
    let light = shapes::quad(
        p(0.4, 0.9, 0.4),
        p(0.6, 0.9, 0.4),
        p(0.6, 0.9, 0.6),
        p(0.4, 0.9, 0.6),
        m,
    );
    let scene = Scene {
        entities: vec![
            Entity {
                name: "corner".into(),
                triangles: corner,
            },
            Entity {
                name: "light".into(),
                triangles: light.to_vec(),
            },
        ],
        ..Scene::default()
    };
    let mesh = divide(&scene, 1.0 / 64.0).unwrap();
    let radiosity = mesh
        .patches()
        .iter()
        .map(|patch| {
            if patch.entity.0 == 1 {
                Rgb::new(4.0, 3.5, 3.0)
            } else {
                let c = patch.centroid;
                Rgb::new(0.2 + 0.5 * c.x, 0.1 + 0.6 * c.y, 0.3 + 0.4 * c.z)
            }
        })
        .collect();
    (mesh, radiosity)
}

/// One vertex as read back: position and colour as linear floats.
#[derive(Clone, Copy, Debug)]
struct ReadVertex {
    position: [f32; 3],
    color: [f32; 3],
}

/// What a reader found.
struct ReadBack {
    vertices: Vec<ReadVertex>,
    triangles: usize,
    /// Largest vertex index used, to check faces stay in range.
    max_index: usize,
    /// Whether the reader renumbers vertices (so order is not compared).
    reordered: bool,
}

fn decode_srgb(e: f64) -> f64 {
    if e <= 0.04045 {
        e / 12.92
    } else {
        ((e + 0.055) / 1.055).powf(2.4)
    }
}

fn read_ply(path: &Path) -> ReadBack {
    use ply_rs_bw::ply::Property;
    let mut file = std::fs::File::open(path).unwrap();
    let parser = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new();
    let ply = parser.read_ply(&mut file).unwrap();
    let scalar = |p: &Property| match *p {
        Property::Float(v) => v as f64,
        Property::UChar(v) => decode_srgb(v as f64 / 255.0),
        ref other => panic!("unexpected property {other:?}"),
    };
    let vertices = ply.payload["vertex"]
        .iter()
        .map(|v| ReadVertex {
            position: ["x", "y", "z"].map(|k| scalar(&v[k]) as f32),
            color: ["red", "green", "blue"].map(|k| scalar(&v[k]) as f32),
        })
        .collect();
    let mut max_index = 0;
    let faces = &ply.payload["face"];
    for f in faces {
        match &f["vertex_indices"] {
            Property::ListUInt(ix) => {
                assert_eq!(ix.len(), 3);
                max_index = max_index.max(*ix.iter().max().unwrap() as usize);
            }
            other => panic!("unexpected face list {other:?}"),
        }
    }
    ReadBack {
        vertices,
        triangles: faces.len(),
        max_index,
        reordered: false,
    }
}

fn read_obj(path: &Path) -> ReadBack {
    let options = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ..tobj::LoadOptions::default()
    };
    let (models, _) = tobj::load_obj(path, &options).unwrap();
    let names: Vec<&str> = models.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["corner", "light"]);
    let mut back = ReadBack {
        vertices: Vec::new(),
        triangles: 0,
        max_index: 0,
        reordered: true,
    };
    let mut offset = 0;
    for model in &models {
        let m = &model.mesh;
        assert_eq!(
            m.vertex_color.len(),
            m.positions.len(),
            "colours per vertex"
        );
        for (p, c) in m.positions.chunks(3).zip(m.vertex_color.chunks(3)) {
            back.vertices.push(ReadVertex {
                position: [p[0], p[1], p[2]],
                color: [c[0], c[1], c[2]].map(|e| decode_srgb(e as f64) as f32),
            });
        }
        back.triangles += m.indices.len() / 3;
        if let Some(&i) = m.indices.iter().max() {
            back.max_index = back.max_index.max(offset + i as usize);
        }
        offset += m.positions.len() / 3;
    }
    back
}

fn read_gltf(path: &Path) -> ReadBack {
    let (document, buffers, _) = gltf::import(path).unwrap();
    let names: Vec<_> = document
        .nodes()
        .map(|n| n.name().unwrap().to_owned())
        .collect();
    assert_eq!(names, ["corner", "light"]);
    assert!(document
        .extensions_used()
        .any(|e| e == "KHR_materials_unlit"));
    let mut back = ReadBack {
        vertices: Vec::new(),
        triangles: 0,
        max_index: 0,
        reordered: false,
    };
    let mut offset = 0;
    for mesh in document.meshes() {
        for primitive in mesh.primitives() {
            assert_eq!(primitive.mode(), gltf::mesh::Mode::Triangles);
            let reader = primitive.reader(|b| Some(&buffers[b.index()]));
            let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
            let colors: Vec<[f32; 3]> = reader.read_colors(0).unwrap().into_rgb_f32().collect();
            assert_eq!(positions.len(), colors.len());
            let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
            back.triangles += indices.len() / 3;
            back.max_index = back
                .max_index
                .max(offset + *indices.iter().max().unwrap() as usize);
            offset += positions.len();
            back.vertices.extend(
                positions
                    .into_iter()
                    .zip(colors)
                    .map(|(position, color)| ReadVertex { position, color }),
            );
        }
    }
    back
}

/// Checks a read-back file against what was meant to be written, and the
/// colour range against the tone mapping. `color_tolerance` covers 8-bit
/// quantization (half a step in sRGB, taken back to linear) or printed
/// decimals.
fn check(back: &ReadBack, expected: &DisplayMesh, color_tolerance: f32, what: &str) {
    assert_eq!(
        back.vertices.len(),
        expected.positions.len(),
        "{what}: vertices"
    );
    assert_eq!(back.triangles, expected.triangles.len(), "{what}: faces");
    assert!(
        back.max_index < back.vertices.len(),
        "{what}: face index range"
    );
    // Same vertices: the PLY and glTF readers keep file order; tobj numbers
    // vertices by first use in a face, so both sides are sorted first.
    let mut want: Vec<ReadVertex> = expected
        .positions
        .iter()
        .zip(&expected.colors)
        .map(|(&position, &color)| ReadVertex { position, color })
        .collect();
    let mut got = back.vertices.clone();
    if back.reordered {
        let order = |a: &ReadVertex, b: &ReadVertex| {
            a.position
                .partial_cmp(&b.position)
                .unwrap()
                .then(a.color.partial_cmp(&b.color).unwrap())
        };
        want.sort_by(order);
        got.sort_by(order);
    }
    for (i, v) in got.iter().enumerate() {
        let p = want[i].position;
        let c = want[i].color;
        for k in 0..3 {
            assert!(
                (v.position[k] - p[k]).abs() <= 1e-6,
                "{what}: vertex {i} position"
            );
            assert!(
                (v.color[k] - c[k]).abs() <= color_tolerance,
                "{what}: vertex {i} colour {:?} vs {:?}",
                v.color,
                c
            );
        }
    }
    // Colour range: inside [0, 1]; the light (the brightest patch, scaled
    // to 1 in its red channel) reaches the top, the corner stays well below.
    let max_red = back.vertices.iter().map(|v| v.color[0]).fold(0.0, f32::max);
    let min_any = back
        .vertices
        .iter()
        .flat_map(|v| v.color)
        .fold(1.0, f32::min);
    assert!(
        (max_red - 1.0).abs() <= color_tolerance,
        "{what}: max red {max_red}"
    );
    assert!((0.0..0.2).contains(&min_any), "{what}: min {min_any}");
}

fn options(colors: ColorMode) -> ExportOptions {
    ExportOptions::default()
        .with_colors(colors)
        .with_tone_scale(ToneScale::Brightest)
        .with_scale(2.0)
}

/// Half an 8-bit step at the top of the sRGB curve, in linear units: the
/// largest error of an encoded channel read back.
fn eight_bit_tolerance() -> f32 {
    (decode_srgb(1.0) - decode_srgb(1.0 - 0.5 / 255.0)) as f32 + 1e-6
}

#[test]
fn every_format_reads_back_with_an_independent_reader() {
    let (mesh, radiosity) = lit_mesh();
    let dir = tempfile::tempdir().unwrap();
    for colors in [
        ColorMode::Interpolated,
        ColorMode::Flat,
        ColorMode::TwoLevel,
    ] {
        let base = options(colors);
        let expected = display_mesh(&mesh, &radiosity, &base).unwrap();
        let per_patch = match colors {
            ColorMode::TwoLevel => 3,
            _ => 1,
        };
        assert_eq!(expected.triangles.len(), per_patch * mesh.patch_count());
        if colors == ColorMode::Flat {
            assert_eq!(expected.positions.len(), 3 * mesh.patch_count());
        } else {
            assert!(expected.positions.len() < 3 * mesh.patch_count());
        }
        let cases: [(&str, ExportOptions, f32); 6] = [
            (
                "ascii.ply",
                base.with_ply_encoding(PlyEncoding::Ascii),
                eight_bit_tolerance(),
            ),
            ("binary.ply", base, eight_bit_tolerance()),
            (
                "float.ply",
                base.with_ply_color_type(PlyColorType::Float),
                1e-6,
            ),
            ("mesh.obj", base, 2e-6),
            ("mesh.gltf", base, 1e-6),
            ("mesh.glb", base, 1e-6),
        ];
        for (name, options, tolerance) in cases {
            let path = dir.path().join(format!("{colors:?}-{name}"));
            let summary = export(&mesh, &radiosity, &path, &options).unwrap();
            assert_eq!(summary.vertices, expected.positions.len());
            assert_eq!(summary.triangles, expected.triangles.len());
            assert_eq!(
                summary.bytes as u64,
                std::fs::metadata(&path).unwrap().len()
            );
            let back = match summary.format {
                ExportFormat::Ply => read_ply(&path),
                ExportFormat::Obj => read_obj(&path),
                ExportFormat::Gltf | ExportFormat::Glb => read_gltf(&path),
            };
            check(&back, &expected, tolerance, &format!("{colors:?} {name}"));
            // The scale reached the file: the corner spans 2 units.
            let max_x = back
                .vertices
                .iter()
                .map(|v| v.position[0])
                .fold(0.0, f32::max);
            assert_eq!(max_x, 2.0, "{name}: scaled extent");
        }
    }
    // Nothing but the outputs in the folder: no temporary files left.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 18);
}

#[test]
fn flat_colours_are_the_tone_mapped_patch_values() {
    let (mesh, radiosity) = lit_mesh();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flat.glb");
    let opts = ExportOptions::default()
        .with_colors(ColorMode::Flat)
        .with_exposure(0.5)
        .with_tone_scale(ToneScale::Clamp);
    export(&mesh, &radiosity, &path, &opts).unwrap();
    let back = read_gltf(&path);
    for (t, patch_b) in radiosity.iter().enumerate() {
        for corner in 0..3 {
            let got = back.vertices[3 * t + corner].color;
            for k in 0..3 {
                let want = (patch_b[k] * 0.5).min(1.0) as f32;
                assert!((got[k] - want).abs() < 1e-6, "patch {t}: {got:?}");
            }
        }
    }
}

#[test]
fn an_unwritable_output_is_an_error_naming_it_and_leaves_nothing() {
    let (mesh, radiosity) = lit_mesh();
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-folder").join("out.ply");
    let e = export(&mesh, &radiosity, &missing, &ExportOptions::default()).unwrap_err();
    assert!(matches!(e, ExportError::Io { .. }), "{e:?}");
    assert!(
        e.to_string().contains(&missing.display().to_string()),
        "{e}"
    );

    // A parent that is a file, not a folder.
    let file = dir.path().join("plain-file");
    std::fs::write(&file, b"keep me").unwrap();
    let under_file = file.join("out.glb");
    let e = export(&mesh, &radiosity, &under_file, &ExportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("out.glb"), "{e}");
    assert_eq!(std::fs::read(&file).unwrap(), b"keep me");

    // An unknown extension is refused before anything is written.
    let stl = dir.path().join("out.stl");
    let e = export(&mesh, &radiosity, &stl, &ExportOptions::default()).unwrap_err();
    assert!(matches!(e, ExportError::UnknownFormat { .. }), "{e:?}");
    assert!(!stl.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

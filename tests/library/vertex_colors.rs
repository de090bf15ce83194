//! Vertex colours on meshes with known answers: a plane of two triangles
//! cut to different depths and lit by a linear field (smoothness across the
//! T-junctions, accuracy against the field), a box corner (creases keep
//! faces apart), and two touching entities (entities never blend).

use glam::DVec3;
use rrv::mesh::vertex_colors::{
    colored_mesh, interpolated_mesh, ColorMode, ColoredMesh, CornerColors, VertexColorOptions,
};
use rrv::mesh::{divide, Mesh};
use rrv::scene::{shapes, Entity, Material, Rgb, Scene, Triangle};

/// A linear radiosity field, different in each channel, positive on the
/// plane below.
fn field(p: DVec3) -> Rgb {
    Rgb::new(
        1.0 + 0.5 * p.x + 0.3 * p.z,
        2.0 - 0.4 * p.x + 0.2 * p.z,
        0.5 + 0.1 * p.x,
    )
}

/// Largest gradient norm over the channels of [`field`].
fn field_gradient_norm() -> f64 {
    [(0.5f64, 0.3f64), (-0.4, 0.2), (0.1, 0.0)]
        .iter()
        .map(|(a, b)| a.hypot(*b))
        .fold(0.0, f64::max)
}

fn max_channel_difference(a: Rgb, b: Rgb) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
}

/// Two triangles in the plane y = 0, facing +y, sharing the edge from
/// (0,0,0) to (1,0,0): one of area 1 (cut to depth 3 under 1/64), one of
/// area 1/4 (cut to depth 2). The shared edge is cut into 8 segments on one
/// side and 4 on the other, so 4 T-junctions lie on it.
fn two_depth_plane() -> (Scene, Mesh) {
    let p = DVec3::new(0.0, 0.0, 0.0);
    let q = DVec3::new(1.0, 0.0, 0.0);
    let fine_apex = DVec3::new(0.5, 0.0, -2.0);
    let coarse_apex = DVec3::new(0.5, 0.0, 0.5);
    let m = Material::default();
    let scene = Scene {
        entities: vec![Entity {
            name: "plane".into(),
            triangles: vec![
                Triangle {
                    vertices: [p, q, fine_apex],
                    material: m,
                },
                Triangle {
                    vertices: [q, p, coarse_apex],
                    material: m,
                },
            ],
        }],
        ..Scene::default()
    };
    let mesh = divide(&scene, 1.0001 / 64.0).unwrap();
    assert_eq!(mesh.sources()[0].depth, 3);
    assert_eq!(mesh.sources()[1].depth, 2);
    (scene, mesh)
}

fn centroid_samples(mesh: &Mesh) -> Vec<Rgb> {
    mesh.patches().iter().map(|p| field(p.centroid)).collect()
}

fn on_shared_edge(v: DVec3) -> bool {
    v.z.abs() < 1e-12 && v.y.abs() < 1e-12 && v.x > -1e-12 && v.x < 1.0 + 1e-12
}

#[test]
fn t_junctions_on_the_shared_edge_follow_the_coarse_side() {
    let (_, mesh) = two_depth_plane();
    let b = centroid_samples(&mesh);
    let options = VertexColorOptions::default();
    let corners = CornerColors::compute(&mesh, &b, &options).unwrap();
    // x = 1/8, 3/8, 5/8, 7/8: one fine corner... each T point is shared by
    // three fine patches (half a hexagon).
    assert_eq!(corners.t_junction_corners, 4 * 3);

    let smooth = interpolated_mesh(&mesh, &b, &options).unwrap();
    // Every vertex of the mesh that lies inside an edge of a coarse-side
    // triangle has the colour the coarse triangle interpolates there.
    let coarse_source = rrv::mesh::SourceId(1);
    let mut checked = 0;
    for (t, tri) in smooth.triangles.iter().enumerate() {
        if mesh.patch(smooth.triangle_patches[t]).source != coarse_source {
            continue;
        }
        for e in 0..3 {
            let (ia, ib) = (tri[e] as usize, tri[(e + 1) % 3] as usize);
            let (a, b) = (smooth.positions[ia], smooth.positions[ib]);
            for (v, &pos) in smooth.positions.iter().enumerate() {
                let s = (pos - a).dot(b - a) / (b - a).length_squared();
                let off_line = (pos - (a + (b - a) * s)).length();
                if off_line < 1e-12 && s > 1e-9 && s < 1.0 - 1e-9 {
                    let expected = smooth.colors[ia] * (1.0 - s) + smooth.colors[ib] * s;
                    let got = smooth.colors[v];
                    assert!(
                        max_channel_difference(got, expected) < 1e-12,
                        "vertex {pos} on a coarse edge has {got:?}, the edge gives {expected:?}"
                    );
                    checked += 1;
                }
            }
        }
    }
    // The four T points, each seen by the three fine corners' shared vertex.
    assert_eq!(checked, 4);

    // Along the whole shared edge, every vertex at one position has one
    // colour (no seam at the regular points either).
    for (i, &pi) in smooth.positions.iter().enumerate() {
        if !on_shared_edge(pi) {
            continue;
        }
        for (j, &pj) in smooth.positions.iter().enumerate() {
            if pi.distance(pj) < 1e-12 {
                assert_eq!(smooth.colors[i], smooth.colors[j], "seam at {pi}");
            }
        }
    }
}

#[test]
fn interpolated_colours_reproduce_a_linear_field() {
    let (_, mesh) = two_depth_plane();
    let b = centroid_samples(&mesh);
    let options = VertexColorOptions::default();
    let corners = CornerColors::compute(&mesh, &b, &options).unwrap();
    let smooth = interpolated_mesh(&mesh, &b, &options).unwrap();

    // The area-weighted mean of centroid samples of a linear field is the
    // field at the weighted mean centroid, so at each corner the error is
    // at most |grad| times the farthest centroid of a patch at that point.
    // Inside each triangle the six patches round a vertex are symmetric
    // about it, so there the value is exact.
    let grad = field_gradient_norm();
    let mut exact_interior = 0;
    for (p, patch) in mesh.patches().iter().enumerate() {
        for c in 0..3 {
            let v = patch.vertices[c];
            let value = corners.values[p][c];
            let error = max_channel_difference(value, field(v));
            let reach = reach_at(&mesh, v);
            // A T corner interpolates the coarse edge's two ends, so it is
            // bounded by their reach.
            let reach = if on_shared_edge(v) && (v.x * 8.0).round() % 2.0 == 1.0 {
                let start = (v.x * 4.0).floor() / 4.0;
                reach_at(&mesh, DVec3::new(start, 0.0, 0.0))
                    .max(reach_at(&mesh, DVec3::new(start + 0.25, 0.0, 0.0)))
            } else {
                reach
            };
            let bound = grad * reach;
            assert!(error <= bound, "corner {v}: error {error} over {bound}");
            let source = &mesh.sources()[patch.source.0 as usize];
            if strictly_inside(v, &source.vertices) {
                assert!(error < 1e-12, "interior corner {v}: error {error}");
                exact_interior += 1;
            }
        }
    }
    assert!(exact_interior > 100);

    // Away from the outer boundary (where the means are one-sided),
    // interpolated shading is much closer to the field than flat shading.
    let flat = colored_mesh(&mesh, &b, ColorMode::Flat, &options).unwrap();
    let smooth_rms = shading_rms_error(&smooth);
    let flat_rms = shading_rms_error(&flat);
    eprintln!("interior shading rms error: interpolated {smooth_rms}, flat {flat_rms}");
    assert!(
        smooth_rms < 0.25 * flat_rms,
        "interpolated rms {smooth_rms} vs flat {flat_rms}"
    );
}

/// The farthest centroid of the patches with a corner at `v`.
fn reach_at(mesh: &Mesh, v: DVec3) -> f64 {
    mesh.patches()
        .iter()
        .filter(|q| q.vertices.iter().any(|w| w.distance(v) < 1e-12))
        .map(|q| q.centroid.distance(v))
        .fold(0.0, f64::max)
}

fn strictly_inside(v: DVec3, t: &[DVec3; 3]) -> bool {
    let n = (t[1] - t[0]).cross(t[2] - t[0]);
    (0..3).all(|k| {
        let a = t[k];
        let b = t[(k + 1) % 3];
        (b - a).cross(v - a).dot(n) > 1e-9 * n.length()
    })
}

/// Whether `v` lies on one of the four outer edges of [`two_depth_plane`].
fn on_outer_boundary(v: DVec3) -> bool {
    let [p, q, fine, coarse] = [
        DVec3::new(0.0, 0.0, 0.0),
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.5, 0.0, -2.0),
        DVec3::new(0.5, 0.0, 0.5),
    ];
    [(p, fine), (q, fine), (p, coarse), (q, coarse)]
        .iter()
        .any(|&(a, b)| {
            let s = (v - a).dot(b - a) / (b - a).length_squared();
            (-1e-12..=1.0 + 1e-12).contains(&s) && (v - (a + (b - a) * s)).length() < 1e-12
        })
}

/// RMS difference between the barycentric interpolation of vertex colours
/// and the field, over a 10-point rule in every triangle that does not
/// touch the outer boundary.
fn shading_rms_error(m: &ColoredMesh) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for tri in &m.triangles {
        if tri
            .iter()
            .any(|&v| on_outer_boundary(m.positions[v as usize]))
        {
            continue;
        }
        for i in 0..4 {
            for j in 0..(4 - i) {
                let u = (i as f64 + 0.25) / 4.0;
                let w = (j as f64 + 0.25) / 4.0;
                let s = 1.0 - u - w;
                let [a, b, c] = tri.map(|v| v as usize);
                let pos = m.positions[a] * s + m.positions[b] * u + m.positions[c] * w;
                let col = m.colors[a] * s + m.colors[b] * u + m.colors[c] * w;
                let d = max_channel_difference(col, field(pos));
                sum += d * d;
                n += 1;
            }
        }
    }
    (sum / n as f64).sqrt()
}

/// Three faces of the cube [0,1]^3 meeting at the origin, in one entity.
fn box_corner() -> Scene {
    let m = Material::default();
    let p = DVec3::new;
    let mut triangles = Vec::new();
    // Floor (y = 0), wall x = 0, wall z = 0, all facing into the box.
    triangles.extend(shapes::quad(
        p(0., 0., 0.),
        p(0., 0., 1.),
        p(1., 0., 1.),
        p(1., 0., 0.),
        m,
    ));
    triangles.extend(shapes::quad(
        p(0., 0., 0.),
        p(0., 1., 0.),
        p(0., 1., 1.),
        p(0., 0., 1.),
        m,
    ));
    triangles.extend(shapes::quad(
        p(0., 0., 0.),
        p(1., 0., 0.),
        p(1., 1., 0.),
        p(0., 1., 0.),
        m,
    ));
    Scene {
        entities: vec![Entity {
            name: "corner".into(),
            triangles,
        }],
        ..Scene::default()
    }
}

#[test]
fn a_box_corner_keeps_its_faces_apart() {
    let mesh = divide(&box_corner(), 1.0001 / 32.0).unwrap();
    let face_value = |p: &rrv::mesh::Patch| {
        let n = p.normal;
        if n.y > 0.5 {
            Rgb::new(1.0, 0.0, 0.0)
        } else if n.x > 0.5 {
            Rgb::new(0.0, 1.0, 0.0)
        } else {
            Rgb::new(0.0, 0.0, 1.0)
        }
    };
    for p in mesh.patches() {
        assert!(p.normal.y > 0.99 || p.normal.x > 0.99 || p.normal.z > 0.99);
    }
    let b: Vec<Rgb> = mesh.patches().iter().map(face_value).collect();
    let default = VertexColorOptions::default();
    let kept = CornerColors::compute(&mesh, &b, &default).unwrap();
    for (p, patch) in mesh.patches().iter().enumerate() {
        for c in 0..3 {
            assert_eq!(kept.values[p][c], face_value(patch));
        }
    }
    // Three faces meet at the origin: three vertices there.
    let smooth = interpolated_mesh(&mesh, &b, &default).unwrap();
    let at_origin = smooth
        .positions
        .iter()
        .filter(|v| v.length() < 1e-12)
        .count();
    assert_eq!(at_origin, 3);

    // Past 90 degrees the faces blend along their shared edges.
    let wide = VertexColorOptions::default().with_crease_angle_degrees(95.0);
    let blended = CornerColors::compute(&mesh, &b, &wide).unwrap();
    let mut mixed = 0;
    for (p, patch) in mesh.patches().iter().enumerate() {
        for c in 0..3 {
            let value = blended.values[p][c];
            let on_two_faces = patch.vertices[c]
                .to_array()
                .iter()
                .filter(|x| **x == 0.0)
                .count()
                >= 2;
            if on_two_faces {
                assert_ne!(value, face_value(patch));
                mixed += 1;
            }
        }
    }
    assert!(mixed > 0);
}

#[test]
fn entities_never_blend() {
    // Two coplanar unit squares sharing the edge x = 1, as two entities.
    let m = Material::default();
    let p = DVec3::new;
    let left = shapes::quad(
        p(0., 0., 0.),
        p(1., 0., 0.),
        p(1., 1., 0.),
        p(0., 1., 0.),
        m,
    );
    let right = shapes::quad(
        p(1., 0., 0.),
        p(2., 0., 0.),
        p(2., 1., 0.),
        p(1., 1., 0.),
        m,
    );
    let scene = Scene {
        entities: vec![
            Entity {
                name: "left".into(),
                triangles: left.to_vec(),
            },
            Entity {
                name: "right".into(),
                triangles: right.to_vec(),
            },
        ],
        ..Scene::default()
    };
    let mesh = divide(&scene, 1.0001 / 8.0).unwrap();
    let b: Vec<Rgb> = mesh
        .patches()
        .iter()
        .map(|p| Rgb::splat(if p.entity.0 == 0 { 1.0 } else { 3.0 }))
        .collect();
    let everything = VertexColorOptions::default().with_crease_angle_degrees(180.0);
    let smooth = interpolated_mesh(&mesh, &b, &everything).unwrap();
    for (e, range) in smooth.entity_vertex_ranges.iter().enumerate() {
        let expected = Rgb::splat(if e == 0 { 1.0 } else { 3.0 });
        for v in range.clone() {
            assert_eq!(smooth.colors[v as usize], expected);
        }
    }
    for (e, range) in smooth.entity_triangle_ranges.iter().enumerate() {
        let vertices = &smooth.entity_vertex_ranges[e];
        for t in range.clone() {
            assert!(smooth.triangles[t as usize]
                .iter()
                .all(|v| vertices.contains(v)));
        }
    }
    // The shared edge has its points twice, once per entity.
    let on_seam = smooth.positions.iter().filter(|v| v.x == 1.0).count();
    assert_eq!(on_seam, 2 * 3);
}

/// Uncut triangles (as in a computed file) with a chain of T-junctions:
/// corner `a` = (2,0) lies inside the long edge of `q2`, and `v` = (2,1)
/// lies inside an edge of `q1` whose end is `a`. The value at `v` must
/// follow the value at `a`, which itself follows `q2`'s edge.
#[test]
fn chained_t_junctions_resolve_in_order() {
    let m = Material::default();
    let p = |x: f64, y: f64| DVec3::new(x, y, 0.0);
    let tri = |a, b, c| Triangle {
        vertices: [a, b, c],
        material: m,
    };
    let triangles = vec![
        tri(p(0., 0.), p(2., -2.), p(4., 0.)), // q2
        tri(p(2., 0.), p(4., 0.), p(2., 2.)),  // q1
        tri(p(0., 0.), p(2., 0.), p(2., 1.)),  // f1
        tri(p(0., 0.), p(2., 1.), p(2., 2.)),  // f2
        tri(p(0., 0.), p(2., 2.), p(0., 2.)),  // f3
    ];
    let scene = Scene {
        entities: vec![Entity {
            name: "chain".into(),
            triangles,
        }],
        ..Scene::default()
    };
    let mesh = divide(&scene, f64::INFINITY).unwrap();
    let b: Vec<Rgb> = [1.0, 2.0, 4.0, 8.0, 16.0].map(Rgb::splat).to_vec();
    let area: Vec<f64> = mesh.patches().iter().map(|q| q.area).collect();
    let mean = |patches: &[usize]| {
        let w: f64 = patches.iter().map(|&i| area[i]).sum();
        patches.iter().map(|&i| b[i][0] * area[i]).sum::<f64>() / w
    };
    let at_origin = mean(&[0, 2, 3, 4]);
    let at_4_0 = mean(&[0, 1]);
    let at_2_2 = mean(&[1, 3, 4]);
    let at_a = 0.5 * (at_origin + at_4_0);
    let at_v = 0.5 * (at_a + at_2_2);

    let corners = CornerColors::compute(&mesh, &b, &VertexColorOptions::default()).unwrap();
    // a: corners of q1 and f1; v: corners of f1 and f2.
    assert_eq!(corners.t_junction_corners, 4);
    let value_at = |x: f64, y: f64| -> Vec<f64> {
        let mut found = Vec::new();
        for (i, patch) in mesh.patches().iter().enumerate() {
            for c in 0..3 {
                if patch.vertices[c].distance(p(x, y)) < 1e-12 {
                    found.push(corners.values[i][c][0]);
                }
            }
        }
        found
    };
    for got in value_at(2.0, 0.0) {
        assert!((got - at_a).abs() < 1e-12, "a: {got} vs {at_a}");
    }
    for got in value_at(2.0, 1.0) {
        assert!((got - at_v).abs() < 1e-12, "v: {got} vs {at_v}");
    }
    assert_eq!(value_at(2.0, 1.0).len(), 2);
}

/// The plane written out patch by patch (every patch its own uncut
/// triangle, as a computed file loads) gets the same colours as the cut
/// mesh it came from.
#[test]
fn a_computed_mesh_colours_like_the_cut_one() {
    let (_, mesh) = two_depth_plane();
    let b = centroid_samples(&mesh);
    let options = VertexColorOptions::default();
    let cut = CornerColors::compute(&mesh, &b, &options).unwrap();
    let computed = Scene {
        entities: vec![Entity {
            name: "plane".into(),
            triangles: mesh.patch_triangles().collect(),
        }],
        ..Scene::default()
    };
    let flat = divide(&computed, f64::INFINITY).unwrap();
    assert_eq!(flat.patch_count(), mesh.patch_count());
    let again = CornerColors::compute(&flat, &b, &options).unwrap();
    assert_eq!(again.t_junction_corners, cut.t_junction_corners);
    for (x, y) in cut.values.iter().zip(&again.values) {
        for c in 0..3 {
            assert!(max_channel_difference(x[c], y[c]) < 1e-12);
        }
    }
}

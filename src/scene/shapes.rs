//! Small scenes made in code with known form factors: the unit cube seen
//! from inside, two parallel squares, two perpendicular rectangles sharing
//! an edge. Tests, benchmarks and examples of both form-factor engines use
//! them, so the geometry of each accuracy case is written once.

use super::{Entity, Material, Scene, Triangle};
use glam::DVec3;

/// A quadrilateral `a b c d` (in order, counter-clockwise seen from its
/// front) as the two triangles (a,b,c), (a,c,d), the 2007 cuboid's split.
pub fn quad(a: DVec3, b: DVec3, c: DVec3, d: DVec3, material: Material) -> [Triangle; 2] {
    [
        Triangle {
            vertices: [a, b, c],
            material,
        },
        Triangle {
            vertices: [a, c, d],
            material,
        },
    ]
}

fn quad_entity(name: &str, corners: [DVec3; 4], material: Material) -> Entity {
    let [a, b, c, d] = corners;
    Entity {
        name: name.to_owned(),
        triangles: quad(a, b, c, d, material).to_vec(),
    }
}

/// The cube `[0,1]^3` seen from inside: six entities, one per face, named
/// `x0 x1 y0 y1 z0 z1` (the axis and the coordinate of the face), every face
/// facing into the cube.
pub fn unit_cube_inward(material: Material) -> Scene {
    let p = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
    let faces = [
        (
            "x0",
            [p(0., 0., 0.), p(0., 1., 0.), p(0., 1., 1.), p(0., 0., 1.)],
        ),
        (
            "x1",
            [p(1., 0., 0.), p(1., 0., 1.), p(1., 1., 1.), p(1., 1., 0.)],
        ),
        (
            "y0",
            [p(0., 0., 0.), p(0., 0., 1.), p(1., 0., 1.), p(1., 0., 0.)],
        ),
        (
            "y1",
            [p(0., 1., 0.), p(1., 1., 0.), p(1., 1., 1.), p(0., 1., 1.)],
        ),
        (
            "z0",
            [p(0., 0., 0.), p(1., 0., 0.), p(1., 1., 0.), p(0., 1., 0.)],
        ),
        (
            "z1",
            [p(0., 0., 1.), p(0., 1., 1.), p(1., 1., 1.), p(1., 0., 1.)],
        ),
    ];
    Scene {
        entities: faces
            .iter()
            .map(|(n, c)| quad_entity(n, *c, material))
            .collect(),
        ..Scene::default()
    }
}

/// [`unit_cube_inward`] scaled to the cube [0, size]^3.
pub fn cube_inward(size: f64, material: Material) -> Scene {
    let mut scene = unit_cube_inward(material);
    for entity in &mut scene.entities {
        for t in &mut entity.triangles {
            t.vertices = t.vertices.map(|v| v * size);
        }
    }
    scene
}

/// Two parallel, directly opposed squares of side `side` at `distance`:
/// entity `bottom` in z = 0 facing +z, entity `top` in z = distance facing -z.
pub fn parallel_squares(side: f64, distance: f64, material: Material) -> Scene {
    let s = side;
    let h = distance;
    let p = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
    Scene {
        entities: vec![
            quad_entity(
                "bottom",
                [p(0., 0., 0.), p(s, 0., 0.), p(s, s, 0.), p(0., s, 0.)],
                material,
            ),
            quad_entity(
                "top",
                [p(0., 0., h), p(0., s, h), p(s, s, h), p(s, 0., h)],
                material,
            ),
        ],
        ..Scene::default()
    }
}

/// Two rectangles sharing an edge of length `l` along the x axis: entity
/// `w` in z = 0 spanning y in [0, w] and facing +z, entity `h` in y = 0
/// spanning z in [0, h] and facing +y.
pub fn perpendicular_rectangles(w: f64, h: f64, l: f64, material: Material) -> Scene {
    let p = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
    Scene {
        entities: vec![
            quad_entity(
                "w",
                [p(0., 0., 0.), p(l, 0., 0.), p(l, w, 0.), p(0., w, 0.)],
                material,
            ),
            quad_entity(
                "h",
                [p(0., 0., 0.), p(0., 0., h), p(l, 0., h), p(l, 0., 0.)],
                material,
            ),
        ],
        ..Scene::default()
    }
}

/// The axis-aligned box `[lo, hi]` as one entity of 12 triangles, each face
/// wound so that it faces outwards, or into the box when `inward` (a room).
pub fn axis_box(name: &str, lo: DVec3, hi: DVec3, inward: bool, material: Material) -> Entity {
    let corner = |(x, y, z): (u8, u8, u8)| {
        DVec3::new(
            if x == 1 { hi.x } else { lo.x },
            if y == 1 { hi.y } else { lo.y },
            if z == 1 { hi.z } else { lo.z },
        )
    };
    // Each face counter-clockwise seen from outside the box.
    let faces = [
        [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
        [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)],
        [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
        [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)],
        [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)],
        [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
    ];
    let mut triangles = Vec::with_capacity(12);
    for face in faces {
        let [a, b, c, d] = face.map(corner);
        if inward {
            triangles.extend(quad(a, d, c, b, material));
        } else {
            triangles.extend(quad(a, b, c, d, material));
        }
    }
    Entity {
        name: name.to_owned(),
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(t: &Triangle) -> DVec3 {
        let [a, b, c] = t.vertices;
        (b - a).cross(c - a).normalize()
    }

    #[test]
    fn axis_boxes_face_out_or_in() {
        let (lo, hi) = (DVec3::new(0.3, 0.2, 0.35), DVec3::new(0.6, 0.5, 0.7));
        let centre = (lo + hi) / 2.0;
        for inward in [false, true] {
            let b = axis_box("b", lo, hi, inward, Material::default());
            assert_eq!(b.triangles.len(), 12);
            for t in &b.triangles {
                let outward = normal(t).dot(t.vertices[0] - centre) > 0.0;
                assert_eq!(outward, !inward);
            }
        }
    }

    #[test]
    fn cube_faces_face_inwards() {
        let scene = unit_cube_inward(Material::default());
        let centre = DVec3::splat(0.5);
        for t in scene.triangles() {
            let to_centre = centre - t.vertices[0];
            assert!(normal(t).dot(to_centre) > 0.0);
        }
        assert_eq!(scene.triangle_count(), 12);
    }

    #[test]
    fn plates_and_rectangles_face_each_other() {
        let s = parallel_squares(1.0, 2.0, Material::default());
        assert_eq!(normal(&s.entities[0].triangles[0]), DVec3::Z);
        assert_eq!(normal(&s.entities[1].triangles[1]), -DVec3::Z);
        let r = perpendicular_rectangles(1.0, 2.0, 1.0, Material::default());
        assert_eq!(normal(&r.entities[0].triangles[0]), DVec3::Z);
        assert_eq!(normal(&r.entities[1].triangles[0]), DVec3::Y);
        assert!(
            (r.entities[1]
                .triangles
                .iter()
                .map(|t| t.area())
                .sum::<f64>()
                - 2.0)
                .abs()
                < 1e-12
        );
    }
}

//! The 2007 primitives `cuboid`, `barrel` and `globe`, tessellated exactly as
//! the 2007 program tessellated them: same vertices, same triangle order,
//! same vertex order within each triangle, so that its computed output can
//! be matched patch for patch.
//!
//! The orders were recovered from that program's own output for `room3.xml`
//! (`room3-2007-divide1-steps32.xml`) by inverting each instance's transform.
//! All three are centred at the origin and wound counter-clockwise seen from
//! outside: the normal (v1 - v0) x (v2 - v0) points outwards. Shared corners
//! are computed once, so neighbouring triangles share bit-identical vertices
//! and the closed shapes are closed enclosures edge for edge.

use glam::DVec3;

/// Number of sides of the barrel and of meridians of the globe.
pub const SEGMENTS: usize = 20;
/// Number of parallels (latitude bands) of the globe: 18 degrees each.
pub const GLOBE_BANDS: usize = 10;
/// Radius of the barrel and the globe.
const RADIUS: f64 = 0.5;

/// The faces of the unit cube as quads (v0, v1, v2, v3), in the 2007 order
/// -x, +x, -y, +y, -z, +z, each wound outwards.
const CUBOID_FACES: [[[f64; 3]; 4]; 6] = [
    // -x
    [
        [-0.5, -0.5, -0.5],
        [-0.5, -0.5, 0.5],
        [-0.5, 0.5, 0.5],
        [-0.5, 0.5, -0.5],
    ],
    // +x
    [
        [0.5, -0.5, -0.5],
        [0.5, 0.5, -0.5],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
    ],
    // -y
    [
        [-0.5, -0.5, -0.5],
        [0.5, -0.5, -0.5],
        [0.5, -0.5, 0.5],
        [-0.5, -0.5, 0.5],
    ],
    // +y
    [
        [-0.5, 0.5, -0.5],
        [-0.5, 0.5, 0.5],
        [0.5, 0.5, 0.5],
        [0.5, 0.5, -0.5],
    ],
    // -z
    [
        [-0.5, -0.5, -0.5],
        [-0.5, 0.5, -0.5],
        [0.5, 0.5, -0.5],
        [0.5, -0.5, -0.5],
    ],
    // +z
    [
        [-0.5, -0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.5, 0.5, 0.5],
        [-0.5, 0.5, 0.5],
    ],
];

/// The cube [-0.5, 0.5]^3 in 12 triangles, wound outwards: faces -x, +x,
/// -y, +y, -z, +z, each quad (v0, v1, v2, v3) split into (v0, v1, v2) and
/// (v0, v2, v3).
pub fn cuboid() -> Vec<[DVec3; 3]> {
    let mut triangles = Vec::with_capacity(12);
    for face in CUBOID_FACES {
        let [a, b, c, d] = face.map(DVec3::from_array);
        triangles.push([a, b, c]);
        triangles.push([a, c, d]);
    }
    triangles
}

/// The point at angle `i * 18` degrees on a circle of `radius` about the y
/// axis at height `y`; the angle runs from +x towards +z.
fn ring_point(i: usize, radius: f64, y: f64) -> DVec3 {
    let angle = std::f64::consts::TAU / SEGMENTS as f64 * (i % SEGMENTS) as f64;
    DVec3::new(radius * angle.cos(), y, radius * angle.sin())
}

/// The cylinder of radius 0.5 along y from -0.5 to 0.5 in 80 triangles,
/// wound outwards. For each side k = 0..20 between angles a = 18k and
/// b = 18(k+1) degrees (top ring T, bottom ring B): the side quad as
/// (T(a), T(b), B(b)) and (T(a), B(b), B(a)), then the top cap triangle
/// (T(b), T(a), top centre) and the bottom cap triangle
/// (B(a), B(b), bottom centre).
pub fn barrel() -> Vec<[DVec3; 3]> {
    let top_centre = DVec3::new(0.0, 0.5, 0.0);
    let bottom_centre = DVec3::new(0.0, -0.5, 0.0);
    let top: Vec<DVec3> = (0..SEGMENTS).map(|i| ring_point(i, RADIUS, 0.5)).collect();
    let bottom: Vec<DVec3> = (0..SEGMENTS).map(|i| ring_point(i, RADIUS, -0.5)).collect();
    let mut triangles = Vec::with_capacity(4 * SEGMENTS);
    for k in 0..SEGMENTS {
        let next = (k + 1) % SEGMENTS;
        triangles.push([top[k], top[next], bottom[next]]);
        triangles.push([top[k], bottom[next], bottom[k]]);
        triangles.push([top[next], top[k], top_centre]);
        triangles.push([bottom[k], bottom[next], bottom_centre]);
    }
    triangles
}

/// The sphere of radius 0.5 about the y axis in 20 meridians by 10
/// parallels of 18 degrees, 360 triangles, wound outwards. Bands run from
/// the north pole (+y) down; within a band, quads run eastwards (from +x
/// towards +z) starting at the meridian of 18 degrees, as the 2007 program's
/// loop did. The quad between meridians m and m+1 of band j, with lower
/// ring L and upper ring U, gives (L(m+1), L(m), U(m)) and
/// (L(m+1), U(m), U(m+1)); at the poles one of the two is degenerate and
/// is not made, leaving 20 + 8 x 40 + 20 triangles.
pub fn globe() -> Vec<[DVec3; 3]> {
    // ring[j][i]: latitude ring j (0 = north pole .. 10 = south pole).
    let ring = |j: usize, i: usize| -> DVec3 {
        if j == 0 {
            DVec3::new(0.0, RADIUS, 0.0)
        } else if j == GLOBE_BANDS {
            DVec3::new(0.0, -RADIUS, 0.0)
        } else {
            let polar = std::f64::consts::TAU / SEGMENTS as f64 * j as f64;
            ring_point(i, RADIUS * polar.sin(), RADIUS * polar.cos())
        }
    };
    let mut triangles = Vec::with_capacity(360);
    for band in 1..=GLOBE_BANDS {
        for m in 1..=SEGMENTS {
            let lower_next = ring(band, m + 1);
            let lower = ring(band, m);
            let upper = ring(band - 1, m);
            let upper_next = ring(band - 1, m + 1);
            if band != GLOBE_BANDS {
                triangles.push([lower_next, lower, upper]);
            }
            if band != 1 {
                triangles.push([lower_next, upper, upper_next]);
            }
        }
    }
    triangles
}

#[cfg(test)]
mod tests {
    use super::*;

    fn area(t: &[DVec3; 3]) -> f64 {
        0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length()
    }

    fn total_area(ts: &[[DVec3; 3]]) -> f64 {
        ts.iter().map(area).sum()
    }

    /// Every normal points away from the centre of its shape.
    fn assert_wound_outwards(ts: &[[DVec3; 3]]) {
        for (i, t) in ts.iter().enumerate() {
            let normal = (t[1] - t[0]).cross(t[2] - t[0]);
            let centroid = (t[0] + t[1] + t[2]) / 3.0;
            assert!(normal.dot(centroid) > 0.0, "triangle {i} faces inwards");
        }
    }

    /// Every directed edge appears once and its reverse once: a closed,
    /// consistently oriented surface.
    fn assert_closed(ts: &[[DVec3; 3]]) {
        use std::collections::HashMap;
        let key = |v: DVec3| v.to_array().map(f64::to_bits);
        let mut edges: HashMap<([u64; 3], [u64; 3]), usize> = HashMap::new();
        for t in ts {
            for k in 0..3 {
                *edges.entry((key(t[k]), key(t[(k + 1) % 3]))).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1, "directed edge used {n} times");
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge without a twin");
        }
    }

    #[test]
    fn cuboid_is_the_closed_unit_cube() {
        let c = cuboid();
        assert_eq!(c.len(), 12);
        assert!((total_area(&c) - 6.0).abs() < 1e-15);
        assert_wound_outwards(&c);
        assert_closed(&c);
        for t in &c {
            for v in t {
                assert!(v.abs().cmpeq(DVec3::splat(0.5)).all());
            }
        }
    }

    #[test]
    fn barrel_has_80_triangles_and_the_2007_area() {
        let b = barrel();
        assert_eq!(b.len(), 80);
        // 20 side quads of height 1 and chord 2 r sin(9 deg), two 20-gons.
        let chord = 2.0 * 0.5 * (9f64).to_radians().sin();
        let polygon = 0.5 * 20.0 * 0.25 * (18f64).to_radians().sin();
        let expected = 20.0 * chord + 2.0 * polygon;
        assert!((total_area(&b) - expected).abs() < 1e-12);
        assert!((total_area(&b) - 4.674).abs() < 5e-4);
        assert_wound_outwards(&b);
        assert_closed(&b);
    }

    #[test]
    fn globe_has_360_triangles_and_the_2007_area() {
        let g = globe();
        assert_eq!(g.len(), 360);
        assert!(g.iter().all(|t| area(t) > 1e-6), "degenerate triangle");
        assert!((total_area(&g) - 3.077).abs() < 5e-4);
        assert!(total_area(&g) < std::f64::consts::PI); // inscribed
        assert_wound_outwards(&g);
        assert_closed(&g);
        for t in &g {
            for v in t {
                assert!((v.length() - 0.5).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn globe_starts_with_the_north_cap_at_18_degrees() {
        let g = globe();
        let first = g[0];
        assert_eq!(first[2], DVec3::new(0.0, 0.5, 0.0));
        let lon = |v: DVec3| v.z.atan2(v.x).to_degrees();
        assert!((lon(first[0]) - 36.0).abs() < 1e-9);
        assert!((lon(first[1]) - 18.0).abs() < 1e-9);
    }
}

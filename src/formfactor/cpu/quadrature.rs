//! Quadrature over a receiving triangle for the CPU reference engine.
//!
//! The sender is integrated exactly (Lambert's contour formula), so the
//! only approximation is the average of the point-to-polygon factor over
//! the receiver. That integrand is smooth when the sender is far against
//! the receiver's size and has a logarithmic singularity in its derivative
//! where the two touch (a shared edge or corner). The rule is therefore
//! chosen per piece of the receiver from the ratio of its distance to the
//! sender over its radius: one point (degree 1), three points (degree 2),
//! seven points (Radon's degree-5 rule), or a midpoint split into four
//! children integrated the same way, so refinement concentrates where the
//! receiver approaches the sender.

use glam::DVec3;

/// A symmetric triangle rule: barycentric points and weights summing to 1.
pub(crate) struct TriangleRule {
    pub(crate) points: &'static [[f64; 3]],
    pub(crate) weights: &'static [f64],
}

/// The centroid rule, exact for linear functions.
pub(crate) const CENTROID: TriangleRule = TriangleRule {
    points: &[[1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0]],
    weights: &[1.0],
};

/// Strang-Fix three-point rule, exact for quadratics.
pub(crate) const THREE_POINT: TriangleRule = TriangleRule {
    points: &[
        [2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0],
        [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0],
        [1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0],
    ],
    weights: &[1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
};

const A1: f64 = 0.059_715_871_789_770;
const B1: f64 = 0.470_142_064_105_115;
const A2: f64 = 0.797_426_985_353_087;
const B2: f64 = 0.101_286_507_323_456;
const W0: f64 = 0.225;
const W1: f64 = 0.132_394_152_788_506;
const W2: f64 = 0.125_939_180_544_827;

/// Radon's seven-point rule, exact for quintics.
pub(crate) const SEVEN_POINT: TriangleRule = TriangleRule {
    points: &[
        [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
        [A1, B1, B1],
        [B1, A1, B1],
        [B1, B1, A1],
        [A2, B2, B2],
        [B2, A2, B2],
        [B2, B2, A2],
    ],
    weights: &[W0, W1, W1, W1, W2, W2, W2],
};

/// Thresholds on distance / radius that choose the rule for one piece.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Thresholds {
    /// At or above: the centroid rule.
    pub(crate) centroid: f64,
    /// At or above: three points.
    pub(crate) three_point: f64,
    /// At or above: seven points; below: split (while depth allows).
    pub(crate) seven_point: f64,
}

/// The point `b . v` of a triangle.
#[inline]
pub(crate) fn at(v: &[DVec3; 3], b: &[f64; 3]) -> DVec3 {
    v[0] * b[0] + v[1] * b[1] + v[2] * b[2]
}

/// The centroid of a triangle and the largest distance from it to a corner.
#[inline]
pub(crate) fn centroid_and_radius(v: &[DVec3; 3]) -> (DVec3, f64) {
    let c = (v[0] + v[1] + v[2]) / 3.0;
    let r2 = (v[0] - c)
        .length_squared()
        .max((v[1] - c).length_squared())
        .max((v[2] - c).length_squared());
    (c, r2.sqrt())
}

/// The rule the thresholds choose for triangle `v` from
/// `distance(centroid) / radius`, or `None` when it must be split (too
/// close, and `max_depth` allows).
fn rule_for(
    v: &[DVec3; 3],
    thresholds: &Thresholds,
    max_depth: u8,
    distance: &mut impl FnMut(DVec3) -> f64,
) -> Option<&'static TriangleRule> {
    let (c, radius) = centroid_and_radius(v);
    let ratio = distance(c) / radius.max(1e-300);
    if ratio >= thresholds.centroid {
        Some(&CENTROID)
    } else if ratio >= thresholds.three_point {
        Some(&THREE_POINT)
    } else if ratio >= thresholds.seven_point || max_depth == 0 {
        Some(&SEVEN_POINT)
    } else {
        None
    }
}

/// The mean of `f` over the triangle `v`: integrates with the rule the
/// thresholds choose from `distance(centroid) / radius`, splitting pieces
/// that are too close, at most `max_depth` times.
pub(crate) fn adaptive_mean(
    v: &[DVec3; 3],
    thresholds: &Thresholds,
    max_depth: u8,
    distance: &mut impl FnMut(DVec3) -> f64,
    f: &mut impl FnMut(DVec3) -> f64,
) -> f64 {
    let Some(rule) = rule_for(v, thresholds, max_depth, distance) else {
        let children = crate::mesh::split_triangle(*v);
        return children
            .iter()
            .map(|child| adaptive_mean(child, thresholds, max_depth - 1, distance, f))
            .sum::<f64>()
            * 0.25;
    };
    apply(v, rule, f)
}

/// The mean of `f` over the triangle `v` for an integrand with kinks that
/// distance does not predict (a shadow edge crossing the receiver): the
/// rule is chosen as [`adaptive_mean`] chooses it, then each piece that
/// used a rule is compared with the sum of the seven-point rule over its
/// four children, and split again while the two differ by more than
/// `tolerance` (absolute, on the mean), at most `max_depth` times in all;
/// `check` says which pieces are checked.
/// Returns the mean and the sum of the last differences, weighted like
/// the mean: an estimate of its error.
pub(crate) fn refined_mean(
    v: &[DVec3; 3],
    thresholds: &Thresholds,
    max_depth: u8,
    tolerance: f64,
    check: Check,
    distance: &mut impl FnMut(DVec3) -> f64,
    f: &mut impl FnMut(DVec3) -> f64,
) -> (f64, f64) {
    let Some(rule) = rule_for(v, thresholds, max_depth, distance) else {
        let (mut total, mut error) = (0.0, 0.0);
        for child in crate::mesh::split_triangle(*v) {
            let (m, e) = refined_mean(
                &child,
                thresholds,
                max_depth - 1,
                tolerance,
                check,
                distance,
                f,
            );
            total += m;
            error += e;
        }
        return (total * 0.25, error * 0.25);
    };
    let whole = apply(v, rule, f);
    if check == Check::NearPieces && rule.points.len() < SEVEN_POINT.points.len() {
        return (whole, 0.0);
    }
    refine_against_children(v, whole, max_depth, tolerance, f)
}

/// Which pieces [`refined_mean`] checks against their children.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Check {
    /// Every piece: the integrand may have a kink anywhere (a shadow edge).
    EveryPiece,
    /// Only pieces near enough for the seven-point rule: the integrand is
    /// smooth far from the sender.
    NearPieces,
}

/// `whole`, an estimate of the mean of `f` over `v`, checked against the
/// seven-point rule over `v`'s children (see [`refined_mean`]).
fn refine_against_children(
    v: &[DVec3; 3],
    whole: f64,
    depth: u8,
    tolerance: f64,
    f: &mut impl FnMut(DVec3) -> f64,
) -> (f64, f64) {
    if depth == 0 {
        return (whole, 0.0);
    }
    let children = crate::mesh::split_triangle(*v);
    let parts = children.map(|child| apply(&child, &SEVEN_POINT, f));
    let mean = parts.iter().sum::<f64>() * 0.25;
    let difference = (mean - whole).abs();
    if difference <= tolerance {
        return (mean, difference);
    }
    let (mut total, mut error) = (0.0, 0.0);
    for (child, part) in children.iter().zip(parts) {
        let (m, e) = refine_against_children(child, part, depth - 1, tolerance, f);
        total += m;
        error += e;
    }
    (total * 0.25, error * 0.25)
}

/// The rule applied to `f` on triangle `v`.
#[inline]
pub(crate) fn apply(v: &[DVec3; 3], rule: &TriangleRule, f: &mut impl FnMut(DVec3) -> f64) -> f64 {
    rule.points
        .iter()
        .zip(rule.weights)
        .map(|(b, w)| w * f(at(v, b)))
        .sum()
}

/// The distance from `p` to the triangle `t` (Ericson, Real-Time Collision
/// Detection, 5.1.5).
pub(crate) fn point_triangle_distance(p: DVec3, t: &[DVec3; 3]) -> f64 {
    let [a, b, c] = *t;
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.length();
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return bp.length();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let s = d1 / (d1 - d3);
        return (p - (a + ab * s)).length();
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return cp.length();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let s = d2 / (d2 - d6);
        return (p - (a + ac * s)).length();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let s = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * s)).length();
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (p - (a + ab * v + ac * w)).length()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tri() -> [DVec3; 3] {
        [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ]
    }

    #[test]
    fn rules_integrate_polynomials_of_their_degree_exactly() {
        let v = tri();
        // Mean of x^a y^b over the triangle (0,0),(2,0),(0,1):
        // 2 * 2^a * a! b! / (a + b + 2)!.
        let factorial = |n: u32| (1..=n).map(f64::from).product::<f64>();
        let mean = |a: u32, b: u32| {
            2.0 * 2f64.powi(a as i32) * factorial(a) * factorial(b) / factorial(a + b + 2)
        };
        for (rule, degree) in [(&CENTROID, 1), (&THREE_POINT, 2), (&SEVEN_POINT, 5)] {
            for a in 0..=degree {
                for b in 0..=(degree - a) {
                    let got = apply(&v, rule, &mut |p| p.x.powi(a as i32) * p.y.powi(b as i32));
                    assert!(
                        (got - mean(a, b)).abs() < 1e-12,
                        "degree {degree} rule, x^{a} y^{b}: {got} vs {}",
                        mean(a, b)
                    );
                }
            }
            let weight_sum: f64 = rule.weights.iter().sum();
            assert!((weight_sum - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn adaptive_mean_splits_near_the_singular_edge() {
        // f = ln(y) has a singularity on the edge y = 0 of the triangle;
        // its mean over (0,0),(2,0),(0,1) is -3/2 (integral of
        // 2 (1 - y) ln y over [0, 1] times the area normalisation).
        let v = tri();
        let thresholds = Thresholds {
            centroid: 1e9,
            three_point: 1e9,
            seven_point: 2.0,
        };
        let mut count = 0;
        let mean = adaptive_mean(&v, &thresholds, 6, &mut |p| p.y, &mut |p| {
            count += 1;
            p.y.ln()
        });
        assert!((mean + 1.5).abs() < 2e-3, "mean {mean}");
        let uniform = apply(&v, &SEVEN_POINT, &mut |p| p.y.ln());
        assert!((uniform + 1.5).abs() > (mean + 1.5).abs());
        assert!(count > 7 && count < 20_000, "{count} evaluations");
    }

    #[test]
    fn distances_to_each_region_of_a_triangle() {
        let t = tri();
        let close = |p: DVec3, d: f64| {
            let got = point_triangle_distance(p, &t);
            assert!((got - d).abs() < 1e-12, "{p}: {got} vs {d}");
        };
        close(DVec3::new(0.5, 0.25, 3.0), 3.0); // above the face
        close(DVec3::new(-1.0, -1.0, 0.0), 2f64.sqrt()); // corner a
        close(DVec3::new(3.0, 0.0, 0.0), 1.0); // corner b
        close(DVec3::new(0.0, 2.0, 0.0), 1.0); // corner c
        close(DVec3::new(1.0, -0.5, 0.0), 0.5); // edge ab
        close(DVec3::new(-0.5, 0.5, 0.0), 0.5); // edge ac
                                                // Edge bc: x/2 + y = 1, unit normal (1, 2)/sqrt 5.
        close(DVec3::new(2.0, 1.0, 0.0), 2.0 / 5f64.sqrt());
    }
}

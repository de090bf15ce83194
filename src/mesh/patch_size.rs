//! The patch size chosen for a scene when none is given: the smallest
//! `divide` (largest patch area limit, in the 2007 sense) whose cut makes
//! at most a target number of patches, so that `rrv compute` without
//! `--divide` solves a scene of any size or unit at a cost known in
//! advance.
//!
//! The patch count is a step function of the limit: a triangle is cut to
//! the first depth `k` at which its first piece's area (the 2007 program's
//! single-precision test, [`super::area_2007`]) is at most the limit, into
//! `4^k` patches. So the count changes only at those piece areas; sorting
//! them from the largest down and adding each step's `3 * 4^k` new patches
//! until the target would be passed finds the finest cut within the target
//! in one pass, without trying limits. Every limit between that piece area
//! and the next larger one gives the same patches. The limit reported is
//! the number of fewest significant digits at or above the piece area
//! whose cut keeps at least 90% of those patches ([`KEPT_FRACTION`]):
//! pieces of equal area in exact arithmetic differ by a few ulps in single
//! precision, so the finest cut's own range can be a few ulps wide, and a
//! limit like `0.031250004` helps no one. The count is always that of
//! [`estimate_subdivision`] at the limit reported, never above the target.

use super::{area_2007, estimate_subdivision, split_triangle, DivideError, MAX_DEPTH};
use crate::scene::Scene;

/// The target patch count `rrv compute` uses without `--divide` or
/// `--patches`: about a second or two of GPU hemicubes and a solve on a
/// 2-core machine with a software rasterizer.
pub const DEFAULT_TARGET_PATCHES: u64 = 3000;

/// The cut chosen for a target patch count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChosenDivide {
    /// The area limit; `None` when the scene's triangles alone reach the
    /// target (one patch per triangle).
    pub divide: Option<f64>,
    /// The patches the cut makes.
    pub patches: u64,
    /// The target asked for.
    pub target: u64,
}

/// The finest cut of `scene` with at most `target` patches: the limit, and
/// the patches it makes. When the triangles alone are `target` or more,
/// no limit (one patch per triangle).
pub fn divide_for_patches(scene: &Scene, target: u64) -> Result<ChosenDivide, DivideError> {
    let triangles = scene.triangle_count() as u64;
    let uncut = ChosenDivide {
        divide: None,
        patches: triangles,
        target,
    };
    if triangles >= target {
        return Ok(uncut);
    }
    let total: f64 = scene.triangles().map(|t| area_2007(&t.vertices)).sum();
    // Below this limit there would be more than `target` patches even if
    // every patch had the limit's area: no step beyond it matters.
    let floor = total / (4.0 * target as f64);
    let mut steps: Vec<(f64, u64)> = Vec::new();
    for t in scene.triangles() {
        let mut piece = t.vertices;
        for depth in 0..MAX_DEPTH {
            let area = area_2007(&piece);
            if area.is_nan() || area < floor {
                break;
            }
            // Below `area`, this triangle goes from 4^depth to 4^(depth+1) patches.
            steps.push((area, 3 << (2 * depth as u64)));
            piece = split_triangle(piece)[0];
        }
    }
    steps.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut count = triangles;
    let mut above = f64::INFINITY;
    let mut chosen = None;
    let mut i = 0;
    while i < steps.len() {
        let area = steps[i].0;
        let mut added = 0u64;
        let mut j = i;
        while j < steps.len() && steps[j].0 == area {
            added = added.saturating_add(steps[j].1);
            j += 1;
        }
        if count.saturating_add(added) > target {
            // At a limit of exactly `area` these steps are not taken.
            chosen = Some((area, above));
            break;
        }
        count += added;
        above = area;
        i = j;
    }
    let (low, high) = match chosen {
        Some(range) => range,
        // Every step fits (triangles at the depth cap): the smallest limit.
        None => (floor.min(above), above),
    };
    if !low.is_finite() || low <= 0.0 {
        return Ok(uncut);
    }
    let finest = estimate_subdivision(scene, low)?.patches;
    let divide = roundest_keeping(
        low,
        high,
        |a| estimate_subdivision(scene, a).map_or(0, |e| e.patches),
        finest,
    );
    Ok(ChosenDivide {
        divide: Some(divide),
        patches: estimate_subdivision(scene, divide)?.patches,
        target,
    })
}

/// The number of fewest significant digits at or above `low` whose cut
/// (`count`) keeps at least [`KEPT_FRACTION`] of the `finest` cut's
/// patches; `low` itself when none does. Below `high` every limit gives
/// the finest cut, so the search stops there.
fn roundest_keeping(low: f64, high: f64, count: impl Fn(f64) -> u64, finest: u64) -> f64 {
    for digits in 1..=17usize {
        let rounded: f64 = format!("{:.*e}", digits - 1, low).parse().unwrap_or(low);
        let candidate = if rounded >= low {
            rounded
        } else {
            let exponent = rounded.abs().log10().floor() as i32;
            let unit = 10f64.powi(exponent - digits as i32 + 1);
            format!("{:.*e}", digits - 1, rounded + unit)
                .parse()
                .unwrap_or(low)
        };
        if candidate < low {
            continue;
        }
        if candidate < high {
            return candidate;
        }
        if (count(candidate) as f64) >= KEPT_FRACTION * finest as f64 {
            return candidate;
        }
    }
    low
}

/// The share of the finest cut's patches a rounder limit must keep.
pub const KEPT_FRACTION: f64 = 0.9;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{shapes, Material};

    fn room(size: f64) -> Scene {
        shapes::cube_inward(size, Material::default())
    }

    /// Against a scan of limits: the chosen cut is within the target and
    /// keeps at least 90% of the finest cut found by scanning. (These
    /// cubes' pieces of one exact area differ by ulps in single precision,
    /// so a round limit would lose a whole level: their limits are not
    /// round, `roundest_prefers_few_digits` tests the rounding.)
    #[test]
    fn the_choice_is_within_the_target_and_near_the_finest_cut() {
        for (size, target) in [
            (1.0, 500),
            (550.0, 3000),
            (0.01, 40),
            (3.0, 13),
            (7.0, 12_000),
        ] {
            let scene = room(size);
            let chosen = divide_for_patches(&scene, target).unwrap();
            let divide = chosen.divide.unwrap();
            let patches = estimate_subdivision(&scene, divide).unwrap().patches;
            assert_eq!(patches, chosen.patches);
            assert!(patches <= target, "{size} {target}: {patches}");
            let mut finest = 0;
            let mut limit = divide * 4.0;
            loop {
                let n = estimate_subdivision(&scene, limit).unwrap().patches;
                if n > target {
                    break;
                }
                finest = finest.max(n);
                limit *= 0.9999;
            }
            assert!(
                patches as f64 >= 0.9 * finest as f64,
                "{size} {target}: {patches} of {finest}"
            );
            // The limit reads back to the same cut (it is what the
            // computed file records for --divide).
            let written: f64 = format!("{divide}").parse().unwrap();
            assert_eq!(
                estimate_subdivision(&scene, written).unwrap().patches,
                patches
            );
        }
    }

    #[test]
    fn a_scene_with_enough_triangles_is_not_cut() {
        let scene = room(1.0);
        let chosen = divide_for_patches(&scene, 12).unwrap();
        assert_eq!(chosen.divide, None);
        assert_eq!(chosen.patches, 12);
        let chosen = divide_for_patches(&scene, 47).unwrap();
        assert!(chosen.patches <= 47, "{chosen:?}");
    }

    #[test]
    fn roundest_prefers_few_digits() {
        // Within the range of the finest cut, the roundest number.
        assert_eq!(roundest_keeping(1234.5, 2001.0, |_| 0, 100), 2000.0);
        assert_eq!(roundest_keeping(1234.5, 1300.5, |_| 0, 100), 1300.0);
        assert_eq!(roundest_keeping(0.01234, 0.1, |_| 0, 100), 0.02);
        // Beyond it, a rounder number only while it keeps 90% of the patches.
        assert_eq!(
            roundest_keeping(1234.5, 1234.6, |a| if a < 1240.0 { 100 } else { 50 }, 100),
            1235.0
        );
        assert_eq!(
            roundest_keeping(1234.5, 1234.6, |a| if a < 1300.0 { 95 } else { 10 }, 100),
            1240.0
        );
    }
}

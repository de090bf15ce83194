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
//! until the budget would be passed finds the finest cut within it in one
//! pass, without trying limits. Every limit between that piece area and
//! the next larger one gives the same patches.
//!
//! Pieces of equal area in exact arithmetic (the twelve faces of a cube,
//! two parallel plates) differ by a few ulps in single precision, so a
//! limit between them would cut some of a set of equal triangles one
//! level deeper than the others: T-junctions on a symmetric scene. Piece
//! areas within [`EQUAL_AREA`] of each other are therefore one step, taken
//! or left whole, and no limit reported falls among them.
//!
//! A scene with more triangles than the target cannot meet it; its
//! largest triangles are still cut, with the target's patches on top of
//! one per triangle spent on the largest first (a lounge of 4804
//! triangles whose walls would otherwise stay two patches each). The
//! budget is therefore the target, or the triangles plus the target where
//! they reach it ([`patch_budget`]).
//!
//! The limit reported is the number of fewest significant digits at or
//! above the piece area whose cut keeps at least 90% of those patches
//! ([`KEPT_FRACTION`]), and a limit like `0.031250004` helps no one. The
//! count is always that of [`estimate_subdivision`] at the limit
//! reported, never above the budget.

use super::{area_2007, estimate_subdivision, split_triangle, DivideError, MAX_DEPTH};
use crate::scene::Scene;

/// The target patch count `rrv compute` uses without `--divide` or
/// `--patches`: about a second or two of GPU hemicubes and a solve on a
/// 2-core machine with a software rasterizer.
pub const DEFAULT_TARGET_PATCHES: u64 = 3000;

/// The cut chosen for a target patch count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChosenDivide {
    /// The area limit; `None` when the scene's triangles alone fill the
    /// budget (one patch per triangle).
    pub divide: Option<f64>,
    /// The patches the cut makes.
    pub patches: u64,
    /// The target asked for.
    pub target: u64,
    /// The scene's triangles (one patch each before any cut).
    pub triangles: u64,
}

impl ChosenDivide {
    /// The most patches the cut may make: [`patch_budget`].
    pub fn budget(&self) -> u64 {
        patch_budget(self.triangles, self.target)
    }
}

/// The most patches a chosen cut may make for `target` on a scene of
/// `triangles`: the target, or where the triangles alone reach it, the
/// triangles plus the target (the largest still cut, largest first).
pub fn patch_budget(triangles: u64, target: u64) -> u64 {
    if triangles < target {
        target
    } else {
        triangles.saturating_add(target)
    }
}

/// Piece areas within this relative difference of each other count as
/// equal: a step of the cut takes them all or none. Single-precision
/// areas of pieces equal in exact arithmetic differ by about 1e-7;
/// [`super::area_2007`] keeps Heron's single-precision area where it is
/// within 1e-4 of the exact one.
pub const EQUAL_AREA: f64 = 1e-4;

/// The finest cut of `scene` within [`patch_budget`] for `target`: the
/// limit, and the patches it makes. No limit (one patch per triangle)
/// when nothing can be cut within the budget.
pub fn divide_for_patches(scene: &Scene, target: u64) -> Result<ChosenDivide, DivideError> {
    let triangles = scene.triangle_count() as u64;
    let budget = patch_budget(triangles, target);
    let uncut = ChosenDivide {
        divide: None,
        patches: triangles,
        target,
        triangles,
    };
    if triangles >= budget {
        return Ok(uncut);
    }
    let total: f64 = scene.triangles().map(|t| area_2007(&t.vertices)).sum();
    // Below this limit there would be more than `budget` patches even if
    // every patch had the limit's area: no step beyond it matters.
    let floor = total / (4.0 * budget as f64);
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
    let groups = equal_area_groups(&steps);
    let mut count = triangles;
    // The smallest area of the steps taken so far: the limit stays below it.
    let mut above = f64::INFINITY;
    let mut chosen = None;
    for group in &groups {
        if count.saturating_add(group.added) > budget {
            // At a limit of exactly the group's largest area, none of its
            // steps is taken.
            chosen = Some((group.largest, above));
            break;
        }
        count += group.added;
        above = group.smallest;
    }
    let (low, high) = match chosen {
        Some(range) => range,
        // Every step fits (triangles at the depth cap): the smallest limit.
        None => (floor.min(above), above),
    };
    if !low.is_finite() || low <= 0.0 {
        return Ok(uncut);
    }
    // A limit among a group's areas would cut only some of its pieces.
    let splits_a_group = |limit: f64| {
        groups
            .iter()
            .any(|g| limit >= g.smallest && limit < g.largest)
    };
    let finest = estimate_subdivision(scene, low)?.patches;
    let divide = roundest_keeping(
        low,
        high,
        |a| {
            if splits_a_group(a) {
                0
            } else {
                estimate_subdivision(scene, a).map_or(0, |e| e.patches)
            }
        },
        finest,
    );
    let patches = estimate_subdivision(scene, divide)?.patches;
    if patches == triangles && triangles >= target {
        // Past the target, a limit that cuts nothing is no cut.
        return Ok(uncut);
    }
    Ok(ChosenDivide {
        divide: Some(divide),
        patches,
        target,
        triangles,
    })
}

/// Steps of the cut whose piece areas are equal within [`EQUAL_AREA`]
/// (chained from the largest down), with the patches they add together.
struct AreaGroup {
    largest: f64,
    smallest: f64,
    added: u64,
}

fn equal_area_groups(sorted: &[(f64, u64)]) -> Vec<AreaGroup> {
    let mut groups: Vec<AreaGroup> = Vec::new();
    for &(area, added) in sorted {
        match groups.last_mut() {
            Some(g) if area >= g.smallest * (1.0 - EQUAL_AREA) => {
                g.smallest = area;
                g.added = g.added.saturating_add(added);
            }
            _ => groups.push(AreaGroup {
                largest: area,
                smallest: area,
                added,
            }),
        }
    }
    groups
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

    /// Patches of each triangle of `scene` under the limit `divide`.
    fn per_triangle(scene: &Scene, divide: f64) -> Vec<u64> {
        scene
            .triangles()
            .map(|t| 1u64 << (2 * crate::mesh::depth_for_triangle(&t.vertices, divide) as u64))
            .collect()
    }

    /// Equal triangles in exact arithmetic are cut alike: a cube of twelve
    /// equal halves of squares (the furnace), a cube not at the origin
    /// whose single-precision areas differ in their last bits, and two
    /// parallel plates. Before, the furnace cube chose 0.007812501 for
    /// 3000 patches: six triangles in 64 pieces and six in 256.
    #[test]
    fn equal_triangles_are_cut_alike() {
        let shifted = {
            let mut scene = room(1.7);
            for e in &mut scene.entities {
                for t in &mut e.triangles {
                    t.vertices = t.vertices.map(|p| p + glam::DVec3::new(0.3, 11.1, -7.7));
                }
            }
            scene
        };
        let plates = shapes::parallel_squares(1.0, 1.0, Material::default());
        let furnace = shapes::unit_cube_inward(Material::default());
        for (name, scene) in [
            ("furnace", furnace),
            ("cube", room(1.0)),
            ("shifted cube", shifted),
            ("plates", plates),
        ] {
            for target in [13, 40, 100, 500, 1000, 3000, 5000, 20_000] {
                let chosen = divide_for_patches(&scene, target).unwrap();
                let counts = per_triangle(&scene, chosen.divide.unwrap());
                assert!(
                    counts.iter().all(|&c| c == counts[0]),
                    "{name}, target {target}: {counts:?} at {:?}",
                    chosen.divide
                );
                assert_eq!(counts.iter().sum::<u64>(), chosen.patches);
                assert!(chosen.patches <= target, "{name} {target}: {chosen:?}");
            }
        }
    }

    /// A scene with more triangles than the target still has its largest
    /// cut, within the target's patches more than its triangles, largest
    /// first: a room of 12 triangles around 400 small ones.
    #[test]
    fn large_triangles_are_cut_where_the_triangles_pass_the_target() {
        let mut scene = room(10.0);
        let small = (0..200)
            .flat_map(|k| {
                let x = -4.0 + 0.04 * k as f64;
                let (a, b) = (
                    glam::DVec3::new(x, -4.0, -4.0),
                    glam::DVec3::new(x + 0.02, -4.0, -4.0),
                );
                shapes::quad(
                    a,
                    b,
                    b + glam::DVec3::Z * 0.02,
                    a + glam::DVec3::Z * 0.02,
                    Material::default(),
                )
            })
            .collect();
        scene.entities.push(crate::scene::Entity {
            name: "pebbles".into(),
            triangles: small,
        });
        assert_eq!(scene.triangle_count(), 412);
        let chosen = divide_for_patches(&scene, 300).unwrap();
        assert_eq!(chosen.budget(), 712);
        let counts = per_triangle(&scene, chosen.divide.unwrap());
        let (walls, pebbles) = counts.split_at(12);
        assert!(walls.iter().all(|&c| c == walls[0] && c > 1), "{walls:?}");
        assert!(pebbles.iter().all(|&c| c == 1));
        assert!(chosen.patches <= 712 && chosen.patches == 400 + 12 * walls[0]);
        // The next level of the walls would pass the budget.
        assert!(400 + 12 * 4 * walls[0] > 712);
        // Below the target nothing changes: at most the target.
        assert_eq!(patch_budget(299, 300), 300);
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

//! The near-field correction of hemicube rows: a hemicube stands on one
//! point of its receiver and measures the point factor there, while the
//! radiosity equation wants the factor averaged over the receiver. The two
//! part where a sender is near against the receiver's size (patches
//! sharing an edge in a corner, a wall beside a lamp, a panel under the
//! ceiling), and only there: the point factor's relative error falls as
//! the square of size over distance.
//!
//! For each receiver i, the senders whose triangle comes nearer to i's
//! centroid than `reach` times i's radius (centroid to farthest corner),
//! and those whose own reach takes in i's triangle, are found in BVHs of
//! all patches and of their reaches. Of those, a pair is corrected when
//! its priority reaches [`NearFieldParams::min_priority`]: the larger over
//! its two rows of F(c_i -> j) (r_i / d_ij)^2, the unoccluded factor from
//! the receiver's centroid times the square of its radius over the
//! distance to the sender, which estimates the hemicube's absolute error
//! on the factor. It is computed from the pair alone, so a pair is exact
//! in both rows or in neither before the rows are made reciprocal (an
//! exact factor averaged with a hemicube one would keep half the
//! hemicube's error), and faint pairs are not worth a CPU pair.
//!
//! A sender within one radius of the receiver's centroid (or the receiver
//! within one of the sender's) is exact whatever it costs, outside the
//! threshold and the budget, with its shadows clipped
//! ([`CpuReferenceEngine::factors`]): there a point factor is no estimate
//! of the mean over the receiver at all. Patches sharing an edge are such
//! pairs; on a scene of big patches (a lounge whose walls are two
//! triangles each) most of the room is, and its rows cost what the CPU
//! engine's do (lounge: 56 s of rows, 1.49% estimated; without the rule
//! 3.4 s and 35%).
//!
//! The other near pairs of a row cost at most [`NearFieldParams::budget`]:
//! a pair the hemicube saw whole (its factor at least [`SEEN_WHOLE`] of
//! the unoccluded one from the hemicube's eye) costs 1, one it saw partly
//! or wholly hidden [`CLIPPED_PAIR_COST`]. Each has its shadows clipped
//! ([`CpuReferenceEngine::factors_within`]) where at most
//! [`MAX_CLIPPED_OCCLUDERS`] triangles may come between the two, and keeps
//! the hemicube's factor where more may (never worse than without the
//! correction; integrating a pair the eye saw whole as unoccluded made a
//! large receiver's row sum past 1). A row whose pairs would cost more
//! keeps those of highest priority that fit and counts the rest as dropped
//! ([`NearFieldInfo::dropped`]): only there is the selection one-sided.
//!
//! Every emitting patch is treated as near too, however far, outside the
//! budget, with its shadows clipped, and its own row is exact whole,
//! while the scene has at most [`DEFAULT_MAX_EXACT_EMITTERS`] of them:
//! direct light dominates most patches' radiosity, a small light aliases
//! across a hemicube's pixels, and a shadow edge crossing a receiver
//! decides what its one point sees. The rest of the row (the far
//! senders, the near pairs left as hemicube factors, and the part of the
//! hemisphere that sees nothing) is then rescaled so that it covers what
//! the corrected senders leave: `far' = far * (1 - N_cpu) / (1 -
//! N_hemicube)`, with N the corrected senders' sum. A row of a closed
//! scene, whose hemicube sum is 1, stays closed; in an open one the sky's
//! share is rescaled with the far senders.
//!
//! [`NearFieldEngine`] wraps any engine (the GPU hemicube engine in
//! practice) and corrects its rows on worker threads while the wrapped
//! engine streams the next ones; [`NearField::info`] says how many pairs
//! it corrected, clipped, scaled and dropped, and the seconds it took.
//! docs/accuracy-engines.md measures what it buys on room3 and the
//! Cornell box, against time; docs/performance.md ("Eleventh day") what
//! the budget costs.

use super::analytic::point_to_polygon;
use super::cpu::{centroid_and_radius, point_triangle_distance, CpuParams, CpuReferenceEngine};
use super::{FormFactorEngine, FormFactorError, FormFactorRow};
use crate::mesh::occluders::Occluders;
use crate::mesh::{Mesh, PatchId};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Instant;

/// Settings of the near-field correction.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct NearFieldParams {
    /// A sender is near when its triangle comes nearer to the receiver's
    /// centroid than `reach` times the receiver's radius. 0 turns the
    /// correction off; must be finite and not negative.
    pub reach: f64,
    /// Also take every emitting patch's factor from the CPU engine,
    /// however far: direct light dominates most patches' radiosity, and a
    /// small emitter is where a hemicube's pixels alias and where an
    /// occluder's shadow edge crossing a receiver decides what its one
    /// point sees.
    pub emitters: bool,
    /// Exact emitters only while the scene has at most this many emitting
    /// patches: each costs one CPU pair per row. The Cornell box's light
    /// is 8 patches (rows 1.15x the hemicube's time, error halved); room3's
    /// three globes are 1020 (20x the time for 5.79% -> 5.36%).
    pub max_exact_emitters: usize,
    /// A pair within the reach is corrected only when its priority (see
    /// [`NearField::priority`]: the larger over its two rows of the
    /// unoccluded centroid factor times (radius / distance)^2, an estimate
    /// of the hemicube's absolute error on the factor) is at least this:
    /// pairs whose factor is too small for their error to matter are not
    /// worth a CPU pair. 0 takes every pair within the reach; must be
    /// finite and not negative.
    pub min_priority: f64,
    /// The most a row's near pairs may cost, in pairs the hemicube saw
    /// whole (each [`CLIPPED_PAIR_COST`] where it did not, since those get
    /// shadow clipping). A row whose selected pairs cost more keeps those
    /// of highest priority that fit; the rest stay hemicube factors
    /// ([`NearFieldInfo::dropped`]). Emitters are outside the budget.
    /// Must be at least 1.
    pub budget: usize,
    /// The CPU engine that computes the near factors.
    pub cpu: CpuParams,
}

/// What a near pair the hemicube did not see whole costs in the budget
/// ([`NearFieldParams::budget`]), against 1 for one it saw whole: both
/// have their shadows clipped, and a pair with occluders between the two
/// costs that much more.
pub const CLIPPED_PAIR_COST: usize = 4;

/// A near pair the hemicube did not see whole has its shadows clipped
/// while at most this many triangles may come between the two (each
/// sample point on the receiver clips the sender against every one);
/// past it, the pair keeps the hemicube's factor. Emitters and pairs
/// within one radius are clipped whatever lies between.
pub const MAX_CLIPPED_OCCLUDERS: usize = 32;

/// The default [`NearFieldParams::min_priority`]. On room3 at divide 1,
/// estimated from 150 patches: 2e-3 corrects 85k pairs for 1.41% rms, 1e-3
/// 123k for 1.41%, 5e-4 179k for 1.38%, 1e-2 29k for 5.07%; the Cornell
/// box is at 0.26% from 1e-3 down (0.28% at 2e-3). docs/performance.md,
/// "Eleventh day".
pub const DEFAULT_MIN_PRIORITY: f64 = 1e-3;

/// The default [`NearFieldParams::budget`]: the Cornell box's rows fit it
/// (1 pair dropped in 2827 rows), room3's nearly (4604 of 128k dropped);
/// the lounge's wall rows, with the whole room within their reach, do not.
pub const DEFAULT_BUDGET: usize = 96;

/// The hemicube saw a near sender whole when its factor is at least this
/// fraction of the unoccluded point factor from the hemicube's eye (it
/// then costs 1 in the budget); below it, the hemicube saw the sender
/// partly or wholly hidden ([`CLIPPED_PAIR_COST`]).
pub const SEEN_WHOLE: f64 = 0.9;

/// The most emitting patches whose factors are all exact by default.
pub const DEFAULT_MAX_EXACT_EMITTERS: usize = 64;

/// The reach `rrv` uses unless told otherwise. With the near set
/// symmetric, room3 at divide 1 comes out as close to the CPU engine's
/// reference settings at 1.5 as at 3 (1.41% and 1.40% rms, estimated from
/// 150 patches) for 1.41x the hemicube rows' time instead of 1.92x, but
/// the coarse Cornell box at divide 5000 is 0.68% off at 1.5 and 0.49% at
/// 3, and on a closed cube of 32 patches a face
/// reach 1.5 leaves a worse worst patch-to-face factor (8.8e-3) than no
/// correction (4.2e-3), where 3 leaves 1.6e-3: a face cut into a
/// corrected and an uncorrected part close to the receiver. The default
/// stays 3; docs/accuracy-engines.md shows error and time for others.
pub const DEFAULT_REACH: f64 = 3.0;

impl Default for NearFieldParams {
    fn default() -> NearFieldParams {
        NearFieldParams {
            reach: DEFAULT_REACH,
            emitters: true,
            max_exact_emitters: DEFAULT_MAX_EXACT_EMITTERS,
            min_priority: DEFAULT_MIN_PRIORITY,
            budget: DEFAULT_BUDGET,
            cpu: CpuParams::default(),
        }
    }
}

with_setters!(NearFieldParams {
    with_reach => reach: f64,
    with_emitters => emitters: bool,
    with_max_exact_emitters => max_exact_emitters: usize,
    with_min_priority => min_priority: f64,
    with_budget => budget: usize,
    with_cpu => cpu: CpuParams,
});

impl NearFieldParams {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), FormFactorError> {
        if !(self.reach.is_finite() && self.reach >= 0.0) {
            return Err(FormFactorError::InvalidParameter {
                name: "near-field reach",
                value: self.reach,
                expected: "finite and not negative",
            });
        }
        if !(self.min_priority.is_finite() && self.min_priority >= 0.0) {
            return Err(FormFactorError::InvalidParameter {
                name: "near-field min_priority",
                value: self.min_priority,
                expected: "finite and not negative",
            });
        }
        if self.budget == 0 {
            return Err(FormFactorError::InvalidParameter {
                name: "near-field budget",
                value: 0.0,
                expected: "at least 1",
            });
        }
        self.cpu.validate()
    }
}

/// What the correction did, summed over the rows it corrected.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[non_exhaustive]
pub struct NearFieldInfo {
    /// Rows corrected.
    pub rows: u64,
    /// Pairs whose factor the CPU engine computed (near pairs and
    /// emitters).
    pub pairs: u64,
    /// Of those, the pairs budgeted as partly hidden (the hemicube did not
    /// see the sender whole) and the emitters; every pair's shadows are
    /// clipped, these cost [`CLIPPED_PAIR_COST`] in the budget.
    pub clipped: u64,
    /// Near pairs (not within one radius) with more than
    /// [`MAX_CLIPPED_OCCLUDERS`] triangles between the two: left as the
    /// hemicube computed them.
    pub crowded: u64,
    /// Rows whose correction came out impossible (summing past 1 by more
    /// than [`IMPOSSIBLE_EXCESS`] where the hemicube row did not, or not
    /// finite): kept as the hemicube computed them.
    pub refused: u64,
    /// Near pairs above the priority threshold that a row's budget left
    /// as hemicube factors.
    pub dropped: u64,
    /// Seconds the corrections took, summed over the threads that ran
    /// them (wall time of each correction: CPU time on an idle machine).
    pub seconds: f64,
    /// Sum over rows of |N_cpu - N_hemicube|: how much of the hemisphere
    /// the correction moved, in total.
    pub moved: f64,
}

/// The near-field correction for one mesh: the CPU engine and a BVH of
/// every patch.
pub struct NearField {
    mesh: Arc<Mesh>,
    cpu: CpuReferenceEngine,
    patches: Occluders,
    /// For every patch j, the box around its centroid of half-width
    /// `reach` times its radius: the patches whose reach can take in a
    /// receiver (see [`NearField::near_senders`]).
    reaches: Occluders,
    /// Every patch's centroid and radius (centroid to farthest corner).
    spheres: Vec<(DVec3, f64)>,
    reach: f64,
    min_priority: f64,
    budget: usize,
    /// The emitting patches whose factors are always exact, sorted.
    emitters: Vec<u32>,
    rows: AtomicU64,
    pairs: AtomicU64,
    clipped: AtomicU64,
    crowded: AtomicU64,
    refused: AtomicU64,
    dropped: AtomicU64,
    nanos: AtomicU64,
    /// `moved` in units of 1e-9, summed without a lock.
    moved_nanos: AtomicU64,
}

/// Which near senders of one row get the CPU engine's factor, and how
/// ([`NearField::plan`]).
#[derive(Clone, Debug, Default, PartialEq)]
struct Plan {
    /// Budgeted at 1: the hemicube saw them whole (sorted).
    open: Vec<u32>,
    /// Budgeted at [`CLIPPED_PAIR_COST`] (sorted): the near senders the
    /// hemicube did not see whole, each with the fraction of its
    /// unoccluded point factor the hemicube saw.
    clipped: Vec<(u32, f64)>,
    /// The exact emitters, clipped whatever lies between (sorted).
    emitters: Vec<u32>,
    /// Senders within one radius of the receiver (or the receiver within
    /// one of theirs): outside the threshold and the budget, clipped
    /// whatever lies between (sorted). There a point factor is no estimate
    /// of the mean over the receiver at all: lounge's walls, two patches
    /// each, came out 35% off with only the rest of the rules.
    adjacent: Vec<u32>,
    /// Near pairs over the priority threshold the budget left out.
    dropped: usize,
    /// What the near pairs kept cost (emitters not counted).
    cost: usize,
}

impl NearField {
    /// The correction for `mesh`; fails when a parameter is out of range.
    pub fn new(mesh: Arc<Mesh>, params: NearFieldParams) -> Result<NearField, FormFactorError> {
        params.validate()?;
        let (lo, hi) = mesh.bounding_box();
        let extent = (hi - lo).max_element().max(f64::MIN_POSITIVE);
        let patches = Occluders::new(mesh.patches().iter().map(|p| p.vertices).collect(), extent);
        let spheres: Vec<(DVec3, f64)> = mesh
            .patches()
            .iter()
            .map(|p| centroid_and_radius(&p.vertices))
            .collect();
        let reaches = Occluders::new(
            spheres
                .iter()
                .map(|&(centroid, radius)| {
                    let half = DVec3::splat(params.reach * radius);
                    // A degenerate "triangle" whose box is the reach box.
                    [centroid - half, centroid + half, centroid - half]
                })
                .collect(),
            extent,
        );
        let cpu = CpuReferenceEngine::new(mesh.clone(), params.cpu);
        let mut emitters: Vec<u32> = if params.emitters {
            (0..mesh.patch_count() as u32)
                .filter(|&i| {
                    let emission = mesh.patches()[i as usize].material.emission;
                    emission.0.iter().any(|&e| e > 0.0) && !mesh.is_hidden(PatchId(i))
                })
                .collect()
        } else {
            Vec::new()
        };
        if emitters.len() > params.max_exact_emitters {
            emitters.clear();
        }
        Ok(NearField {
            mesh,
            cpu,
            patches,
            reaches,
            spheres,
            reach: params.reach,
            min_priority: params.min_priority,
            budget: params.budget,
            emitters,
            rows: AtomicU64::new(0),
            pairs: AtomicU64::new(0),
            clipped: AtomicU64::new(0),
            crowded: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            nanos: AtomicU64::new(0),
            moved_nanos: AtomicU64::new(0),
        })
    }

    /// The reach it was built with.
    pub fn reach(&self) -> f64 {
        self.reach
    }

    /// The budget of a row's near pairs it was built with.
    pub fn budget(&self) -> usize {
        self.budget
    }

    /// The number of emitting patches whose factors are always exact.
    pub fn exact_emitter_count(&self) -> usize {
        self.emitters.len()
    }

    /// What it has done so far.
    pub fn info(&self) -> NearFieldInfo {
        NearFieldInfo {
            rows: self.rows.load(Ordering::Relaxed),
            pairs: self.pairs.load(Ordering::Relaxed),
            clipped: self.clipped.load(Ordering::Relaxed),
            crowded: self.crowded.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            seconds: self.nanos.load(Ordering::Relaxed) as f64 * 1e-9,
            moved: self.moved_nanos.load(Ordering::Relaxed) as f64 * 1e-9,
        }
    }

    /// The senders near `receiver` (sorted, the receiver left out): those
    /// whose triangle comes nearer to the receiver's centroid than `reach`
    /// times the receiver's radius, and those to whose centroid the
    /// receiver's triangle comes nearer than `reach` times the sender's
    /// radius. The relation is symmetric, so a pair is exact in both rows
    /// or in neither: the rows are later made reciprocal (A_i F_ij
    /// averaged with A_j F_ji), and an exact factor averaged with a
    /// hemicube one would keep half the hemicube's error.
    fn near_senders(&self, receiver: PatchId) -> Vec<u32> {
        let mut out = self.near_senders_by_own_reach(receiver);
        if self.reach <= 0.0 || receiver.index() >= self.mesh.patch_count() {
            return out;
        }
        let vertices = self.mesh.patches()[receiver.index()].vertices;
        let lo = vertices[0].min(vertices[1]).min(vertices[2]);
        let hi = vertices[0].max(vertices[1]).max(vertices[2]);
        let mut stack = Vec::new();
        let mut reverse = Vec::new();
        self.reaches.overlapping(lo, hi, &mut stack, &mut reverse);
        reverse.retain(|&j| {
            if j == receiver.0 {
                return false;
            }
            let (centroid, radius) = self.spheres[j as usize];
            point_triangle_distance(centroid, &vertices) < self.reach * radius
        });
        out.extend(reverse);
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The senders near `receiver` by the receiver's own reach alone.
    fn near_senders_by_own_reach(&self, receiver: PatchId) -> Vec<u32> {
        let mut out = Vec::new();
        if self.reach <= 0.0 || receiver.index() >= self.mesh.patch_count() {
            return out;
        }
        let (centroid, radius) = self.spheres[receiver.index()];
        let within = self.reach * radius;
        let mut stack = Vec::new();
        self.patches.overlapping(
            centroid - DVec3::splat(within),
            centroid + DVec3::splat(within),
            &mut stack,
            &mut out,
        );
        out.retain(|&j| {
            j != receiver.0
                && point_triangle_distance(centroid, &self.mesh.patches()[j as usize].vertices)
                    < within
        });
        out
    }

    /// The unoccluded point factor from `x` on patch `from`'s plane to
    /// patch `to` (0 where `x` sees `to`'s back).
    fn point_factor(&self, x: DVec3, from: usize, to: usize) -> f64 {
        let patches = self.mesh.patches();
        let (from, to) = (&patches[from], &patches[to]);
        if to.normal.dot(x - to.vertices[0]) <= 0.0 {
            return 0.0;
        }
        point_to_polygon(x, from.normal, &to.vertices)
    }

    /// How much correcting the pair (i, j) is worth, from the pair alone
    /// (so the same in both rows): the larger of the two directions'
    /// F(c_i -> j) (r_i / d_ij)^2, with F the unoccluded factor from the
    /// receiver's centroid to the sender, r the receiver's radius and d
    /// the distance from its centroid to the sender's triangle. A point
    /// factor's relative error against the mean over the receiver grows
    /// like (r / d)^2, so this estimates the hemicube's absolute error on
    /// the factor, up to a constant.
    ///
    /// `distances` are d_ij and d_ji ([`NearField::distances`]), found once
    /// per pair for this and [`NearField::within_one_radius_at`].
    fn priority_at(&self, i: usize, j: usize, distances: (f64, f64)) -> f64 {
        let one_way = |from: usize, to: usize, distance: f64| {
            let (centroid, radius) = self.spheres[from];
            let factor = self.point_factor(centroid, from, to);
            if factor <= 0.0 {
                return 0.0;
            }
            factor * (radius / distance.max(1e-12 * radius)).powi(2)
        };
        one_way(i, j, distances.0).max(one_way(j, i, distances.1))
    }

    /// The distances from i's centroid to j's triangle and from j's
    /// centroid to i's.
    fn distances(&self, i: usize, j: usize) -> (f64, f64) {
        let patches = self.mesh.patches();
        (
            point_triangle_distance(self.spheres[i].0, &patches[j].vertices),
            point_triangle_distance(self.spheres[j].0, &patches[i].vertices),
        )
    }

    /// Whether sender j comes within receiver i's radius of its centroid,
    /// or i within j's (symmetric, as the near set is), from the pair's
    /// [`NearField::distances`].
    fn within_one_radius_at(&self, i: usize, j: usize, distances: (f64, f64)) -> bool {
        distances.0 < self.spheres[i].1 || distances.1 < self.spheres[j].1
    }

    #[cfg(test)]
    fn priority(&self, i: usize, j: usize) -> f64 {
        self.priority_at(i, j, self.distances(i, j))
    }

    #[cfg(test)]
    fn within_one_radius(&self, i: usize, j: usize) -> bool {
        self.within_one_radius_at(i, j, self.distances(i, j))
    }

    /// Which senders of `receiver`'s hemicube row `row` get the CPU
    /// engine's factor: an exact emitter's own row whole; otherwise the
    /// emitters, and the near senders ([`NearField::near_senders`]) whose
    /// priority reaches the threshold, those of highest priority first
    /// while they fit the budget. A near sender the hemicube saw whole
    /// (its factor at least [`SEEN_WHOLE`] of the unoccluded one from the
    /// hemicube's eye) costs 1, another [`CLIPPED_PAIR_COST`]; every one
    /// has its shadows clipped ([`NearField::correct`]).
    fn plan(&self, receiver: PatchId, row: &FormFactorRow) -> Plan {
        let i = receiver.index();
        if i >= self.mesh.patch_count() || self.mesh.is_hidden(receiver) {
            return Plan::default();
        }
        if self.emitters.binary_search(&receiver.0).is_ok() {
            // An exact emitter's own row is exact too: the rows are later
            // made reciprocal (A_i F_ij averaged with A_j F_ji), and an
            // exact F_ij averaged with the emitter's hemicube factor for
            // patch i would bring back half the aliasing the exact
            // factor removed (measured on the Cornell box in
            // docs/accuracy-engines.md).
            return Plan {
                emitters: (0..self.mesh.patch_count() as u32)
                    .filter(|&j| j != receiver.0 && !self.mesh.is_hidden(PatchId(j)))
                    .collect(),
                ..Plan::default()
            };
        }
        let eye = self.mesh.exposure(receiver).point;
        // (priority, sender, the fraction the hemicube saw) of every near
        // sender over the threshold.
        let mut adjacent = Vec::new();
        let mut chosen: Vec<(f64, u32, f64)> = self
            .near_senders(receiver)
            .into_iter()
            .filter(|j| self.emitters.binary_search(j).is_err())
            .filter_map(|j| {
                let distances = self.distances(i, j as usize);
                if self.within_one_radius_at(i, j as usize, distances) {
                    adjacent.push(j);
                    return None;
                }
                let priority = self.priority_at(i, j as usize, distances);
                if priority < self.min_priority || priority <= 0.0 {
                    return None;
                }
                let seen = match row.senders.binary_search(&j) {
                    Ok(k) => row.factors[k] as f64,
                    Err(_) => 0.0,
                };
                let unoccluded = self.point_factor(eye, i, j as usize);
                let fraction = if unoccluded > 0.0 {
                    (seen / unoccluded).min(1.0)
                } else {
                    0.0
                };
                Some((priority, j, fraction))
            })
            .collect();
        let cost_of = |c: &(f64, u32, f64)| {
            if c.2 >= SEEN_WHOLE {
                1
            } else {
                CLIPPED_PAIR_COST
            }
        };
        let mut cost: usize = chosen.iter().map(cost_of).sum();
        let mut dropped = 0;
        if cost > self.budget {
            // Highest priority first (ties by sender, so a row does not
            // depend on the order its candidates came in).
            chosen.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            let mut kept = Vec::with_capacity(chosen.len());
            cost = 0;
            for c in chosen {
                if cost + cost_of(&c) <= self.budget {
                    cost += cost_of(&c);
                    kept.push(c);
                } else {
                    dropped += 1;
                }
            }
            chosen = kept;
        }
        let mut plan = Plan {
            dropped,
            cost,
            adjacent,
            ..Plan::default()
        };
        for (_, j, fraction) in chosen {
            if fraction >= SEEN_WHOLE {
                plan.open.push(j);
            } else {
                plan.clipped.push((j, fraction));
            }
        }
        plan.emitters = self
            .emitters
            .iter()
            .copied()
            .filter(|&e| e != receiver.0)
            .collect();
        plan.open.sort_unstable();
        plan.clipped.sort_unstable_by_key(|c| c.0);
        plan
    }

    /// `row`, the hemicube row of `receiver`, with its near senders'
    /// factors replaced by the CPU engine's and the rest rescaled (see the
    /// module's documentation).
    pub fn correct(&self, receiver: PatchId, row: FormFactorRow) -> FormFactorRow {
        let start = Instant::now();
        let plan = self.plan(receiver, &row);
        if plan.open.is_empty()
            && plan.clipped.is_empty()
            && plan.emitters.is_empty()
            && plan.adjacent.is_empty()
        {
            return row;
        }
        let adjacent = self.cpu.factors(receiver, &plan.adjacent);
        // Every near pair's visibility is found exactly where at most
        // MAX_CLIPPED_OCCLUDERS triangles lie between the two; the
        // hemicube's eye seeing a sender whole says nothing of the rest of
        // a large receiver (lounge's walls, integrated unoccluded, summed
        // to more than 1 and came out 260% bright). Where more lie between,
        // the pair keeps the hemicube's factor: never worse than without
        // the correction.
        let emitters = self.cpu.factors(receiver, &plan.emitters);
        let mut senders: Vec<u32> = plan
            .open
            .iter()
            .copied()
            .chain(plan.clipped.iter().map(|c| c.0))
            .collect();
        senders.sort_unstable();
        let within = self
            .cpu
            .factors_within(receiver, &senders, MAX_CLIPPED_OCCLUDERS);
        let crowded = within.iter().filter(|f| f.is_none()).count();
        let mut exact: Vec<(u32, f64)> = senders
            .iter()
            .zip(within)
            .filter_map(|(&j, f)| f.map(|f| (j, f)))
            .chain(plan.emitters.iter().copied().zip(emitters))
            .chain(plan.adjacent.iter().copied().zip(adjacent))
            .collect();
        exact.sort_unstable_by_key(|p| p.0);
        let Some(Combined {
            pairs,
            near_hemicube,
            near_exact,
        }) = combine(&row, &exact)
        else {
            self.refused.fetch_add(1, Ordering::Relaxed);
            self.dropped
                .fetch_add(plan.dropped as u64, Ordering::Relaxed);
            self.nanos
                .fetch_add(start.elapsed().as_nanos() as u64, Ordering::Relaxed);
            return row;
        };
        self.rows.fetch_add(1, Ordering::Relaxed);
        self.pairs.fetch_add(exact.len() as u64, Ordering::Relaxed);
        self.clipped.fetch_add(
            (plan.clipped.len() + plan.emitters.len()).saturating_sub(crowded) as u64,
            Ordering::Relaxed,
        );
        self.crowded.fetch_add(crowded as u64, Ordering::Relaxed);
        self.dropped
            .fetch_add(plan.dropped as u64, Ordering::Relaxed);
        self.moved_nanos.fetch_add(
            ((near_exact - near_hemicube).abs() * 1e9) as u64,
            Ordering::Relaxed,
        );
        self.nanos
            .fetch_add(start.elapsed().as_nanos() as u64, Ordering::Relaxed);
        FormFactorRow::from_pairs(pairs)
    }
}

/// How far past 1 a corrected row may sum (where its hemicube row did not)
/// before the correction is refused as impossible: the CPU engine's own
/// rows are refined past 1 + 1e-4, and a near part summing past 1 is a
/// visibility the pairs' samples missed, not light.
pub const IMPOSSIBLE_EXCESS: f64 = 1e-3;

/// A corrected row and what its near part summed to before and after.
struct Combined {
    pairs: Vec<(u32, f32)>,
    near_hemicube: f64,
    near_exact: f64,
}

/// `row` with the senders of `exact` (sorted) taking its factors and the
/// rest rescaled to cover what they leave (see the module's notes); `None`
/// when the result is impossible: a factor not finite, or a sum past 1 by
/// more than [`IMPOSSIBLE_EXCESS`] where `row`'s own sum was not.
fn combine(row: &FormFactorRow, exact: &[(u32, f64)]) -> Option<Combined> {
    if exact.iter().any(|(_, f)| !f.is_finite() || *f < 0.0) {
        return None;
    }
    let is_near = |s: &u32| exact.binary_search_by_key(s, |p| p.0).is_ok();
    let near_hemicube: f64 = row
        .senders
        .iter()
        .zip(&row.factors)
        .filter(|(s, _)| is_near(s))
        .map(|(_, &f)| f as f64)
        .sum();
    let near_exact: f64 = exact.iter().map(|p| p.1).sum();
    // The far part covers what the near senders leave of the hemisphere;
    // when the near senders fill it at the hemicube's point (a patch in a
    // narrow slot), the far part is kept as it is.
    let scale = if 1.0 - near_hemicube > 1e-6 {
        ((1.0 - near_exact) / (1.0 - near_hemicube)).max(0.0)
    } else {
        1.0
    };
    let mut pairs: Vec<(u32, f32)> = row
        .senders
        .iter()
        .zip(&row.factors)
        .filter(|(s, _)| !is_near(s))
        .map(|(&s, &f)| (s, (f as f64 * scale) as f32))
        .collect();
    pairs.extend(
        exact
            .iter()
            .filter(|(_, f)| *f > 0.0)
            .map(|&(s, f)| (s, f as f32)),
    );
    let sum: f64 = pairs.iter().map(|p| p.1 as f64).sum();
    if sum > row.sum().max(1.0) + IMPOSSIBLE_EXCESS {
        return None;
    }
    Some(Combined {
        pairs,
        near_hemicube,
        near_exact,
    })
}

/// An engine whose rows are another engine's with the near field
/// corrected ([`NearField::correct`]).
pub struct NearFieldEngine {
    inner: Box<dyn FormFactorEngine>,
    near: Arc<NearField>,
}

/// Rows the wrapped engine may hand over before it waits for the workers
/// that correct them.
const ROWS_QUEUED: usize = 256;

impl NearFieldEngine {
    /// Wraps `inner`, an engine for `mesh`.
    pub fn new(
        inner: Box<dyn FormFactorEngine>,
        mesh: Arc<Mesh>,
        params: NearFieldParams,
    ) -> Result<NearFieldEngine, FormFactorError> {
        if inner.mesh().patch_count() != mesh.patch_count() {
            return Err(FormFactorError::PatchCountMismatch {
                what: "patches of the engine the near-field correction wraps",
                len: inner.mesh().patch_count(),
                patches: mesh.patch_count(),
            });
        }
        let near = Arc::new(NearField::new(mesh, params)?);
        Ok(NearFieldEngine { inner, near })
    }

    /// The correction, with what it has done so far.
    pub fn near_field(&self) -> &NearField {
        &self.near
    }
}

impl FormFactorEngine for NearFieldEngine {
    fn describe(&self) -> String {
        format!(
            "{}, near field within {} receiver radii from the CPU engine",
            self.inner.describe(),
            self.near.reach
        )
    }

    fn mesh(&self) -> &Mesh {
        self.inner.mesh()
    }

    fn near_field_correction(&self) -> Option<Arc<NearField>> {
        Some(self.near.clone())
    }

    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        let rows = self.inner.compute_rows(receivers)?;
        if rows.len() != receivers.len() {
            return Err(FormFactorError::RowCount {
                asked: receivers.len(),
                got: rows.len(),
            });
        }
        let near = &*self.near;
        Ok(rows
            .into_par_iter()
            .zip(receivers.par_iter())
            .map(|(row, &id)| near.correct(id, row))
            .collect())
    }

    /// The wrapped engine streams on the calling thread; one worker per
    /// core corrects the rows it hands over, and corrected rows reach
    /// `sink` in order, from the calling thread.
    fn stream_rows(
        &mut self,
        receivers: &[PatchId],
        sink: &mut dyn FnMut(usize, FormFactorRow) -> ControlFlow<()>,
    ) -> Result<(), FormFactorError> {
        let workers = rayon::current_num_threads().max(1);
        let near = &*self.near;
        let inner = &mut self.inner;
        let stop = AtomicBool::new(false);
        let (work, queued) = mpsc::sync_channel::<(usize, FormFactorRow)>(ROWS_QUEUED);
        let queued = Mutex::new(queued);
        let (finished, corrected) = mpsc::channel::<(usize, FormFactorRow)>();
        std::thread::scope(|scope| {
            for _ in 0..workers {
                let finished = finished.clone();
                let (queued, stop) = (&queued, &stop);
                scope.spawn(move || loop {
                    let next = queued.lock().map(|q| q.recv());
                    let Ok(Ok((k, row))) = next else { return };
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    let Some(&id) = receivers.get(k) else { return };
                    if finished.send((k, near.correct(id, row))).is_err() {
                        return;
                    }
                });
            }
            drop(finished);
            let mut waiting: BTreeMap<usize, FormFactorRow> = BTreeMap::new();
            let mut turn = 0;
            // Hands every corrected row that is next in order to the sink.
            let mut emit = |waiting: &mut BTreeMap<usize, FormFactorRow>| -> ControlFlow<()> {
                while let Some(row) = waiting.remove(&turn) {
                    if sink(turn, row).is_break() {
                        stop.store(true, Ordering::Relaxed);
                        return ControlFlow::Break(());
                    }
                    turn += 1;
                }
                ControlFlow::Continue(())
            };
            let streamed = inner.stream_rows(receivers, &mut |k, row| {
                if work.send((k, row)).is_err() {
                    return ControlFlow::Break(());
                }
                while let Ok((k, row)) = corrected.try_recv() {
                    waiting.insert(k, row);
                }
                emit(&mut waiting)
            });
            drop(work);
            if streamed.is_err() || stop.load(Ordering::Relaxed) {
                stop.store(true, Ordering::Relaxed);
                return streamed;
            }
            for (k, row) in corrected {
                waiting.insert(k, row);
                if emit(&mut waiting).is_break() {
                    return Ok(());
                }
            }
            if turn < receivers.len() {
                return Err(FormFactorError::RowCount {
                    asked: receivers.len(),
                    got: turn,
                });
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formfactor::cpu::ReceiverSampling;
    use crate::mesh::divide;
    use crate::scene::shapes::unit_cube_inward;
    use crate::scene::Material;

    /// The CPU engine sampling receivers at their centroids: the quantity
    /// a hemicube estimates, without a GPU.
    fn centroid_engine(mesh: &Arc<Mesh>) -> Box<dyn FormFactorEngine> {
        let params = CpuParams {
            receiver: ReceiverSampling::Centroid,
            ..CpuParams::default()
        };
        Box::new(CpuReferenceEngine::new(mesh.clone(), params))
    }

    fn all_patches(mesh: &Mesh) -> Vec<PatchId> {
        (0..mesh.patch_count() as u32).map(PatchId).collect()
    }

    fn streamed(engine: &mut dyn FormFactorEngine, ids: &[PatchId]) -> Vec<FormFactorRow> {
        let mut rows = Vec::new();
        engine
            .stream_rows(ids, &mut |k, row| {
                assert_eq!(k, rows.len(), "rows arrive in order");
                rows.push(row);
                ControlFlow::Continue(())
            })
            .expect("rows");
        rows
    }

    /// The largest difference over patches i and faces e of
    /// F_{i,e} = sum over j in e of F_ij between two sets of rows.
    fn worst_patch_to_face(
        mesh: &Mesh,
        rows: &[FormFactorRow],
        reference: &[FormFactorRow],
    ) -> f64 {
        let to_faces = |row: &FormFactorRow| {
            let mut faces = vec![0.0f64; mesh.entity_patch_ranges().len()];
            for (&s, &f) in row.senders.iter().zip(&row.factors) {
                faces[mesh.patches()[s as usize].entity.0 as usize] += f as f64;
            }
            faces
        };
        rows.iter()
            .zip(reference)
            .flat_map(|(a, b)| {
                let (a, b) = (to_faces(a), to_faces(b));
                a.into_iter().zip(b).map(|(x, y)| (x - y).abs())
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_corrected_cube_moves_toward_the_area_integrated_rows_and_stays_closed() {
        // A unit cube seen from inside, 32 patches a face. A patch beside
        // an edge sees much of the next face near it: the point factor at
        // its centroid is off the mean over it, the correction takes the
        // area-integrated value (the CPU engine's own rows are checked
        // against the closed forms in tests/cpu_form_factors.rs). Measured:
        // worst patch-to-face difference 4.2e-3 raw, 1.3e-3 at reach 3
        // (2.3e-3 at the default priority threshold, 1.6e-3 at 5e-4:
        // the faint pairs left out are many, and a face's factor sums
        // their small errors),
        // 1.1e-4 at reach 6 (and 8.8e-3 at reach 1.5 before the threshold,
        // where a face is cut into a corrected and an uncorrected part
        // close to the receiver).
        let mesh = Arc::new(divide(&unit_cube_inward(Material::default()), 1.0 / 16.0).unwrap());
        let ids = all_patches(&mesh);
        let exact = CpuReferenceEngine::new(mesh.clone(), CpuParams::default())
            .compute_rows(&ids)
            .unwrap();
        let raw = centroid_engine(&mesh).compute_rows(&ids).unwrap();
        let raw_error = worst_patch_to_face(&mesh, &raw, &exact);
        assert!(raw_error > 3e-3, "centroid sampling is off: {raw_error}");
        // The default's priority threshold leaves out the pairs too
        // faint to matter one by one; with it off and no budget, every
        // pair within the reach is corrected.
        let every_pair = NearFieldParams::default()
            .with_min_priority(0.0)
            .with_budget(usize::MAX / 2);
        for (params, gain) in [
            (NearFieldParams::default(), 1.7),
            (every_pair, 3.0),
            (every_pair.with_reach(6.0), 20.0),
        ] {
            let reach = params.reach;
            let mut engine =
                NearFieldEngine::new(centroid_engine(&mesh), mesh.clone(), params).unwrap();
            let corrected = engine.compute_rows(&ids).unwrap();
            let error = worst_patch_to_face(&mesh, &corrected, &exact);
            assert!(
                error < raw_error / gain,
                "reach {reach}: corrected {error} against raw {raw_error}"
            );
            for (i, row) in corrected.iter().enumerate() {
                assert!(
                    (row.sum() - 1.0).abs() < 1e-5,
                    "row {i} sums to {}",
                    row.sum()
                );
            }
            let info = engine.near_field().info();
            assert_eq!(info.rows, mesh.patch_count() as u64);
            assert!(info.pairs > 0 && info.moved > 0.0, "{info:?}");
            assert!(engine.describe().contains("near field"));
        }
    }

    #[test]
    fn emitters_get_the_area_integrated_factor_however_far() {
        // A small light 0.01 under the ceiling of the unit cube: from the
        // floor it is far (no pair is near at reach 1), yet with exact
        // emitters every floor patch's factors to it are the CPU engine's.
        let mut scene = unit_cube_inward(Material::default());
        let light = Material {
            emission: crate::scene::Rgb([10.0; 3]),
            ..Material::default()
        };
        let p = |x: f64, z: f64| DVec3::new(x, 0.99, z);
        scene.entities.push(crate::scene::Entity {
            name: "light".into(),
            triangles: crate::scene::shapes::quad(
                p(0.4, 0.4),
                p(0.6, 0.4),
                p(0.6, 0.6),
                p(0.4, 0.6),
                light,
            )
            .to_vec(),
        });
        let mesh = Arc::new(divide(&scene, 1.0 / 16.0).unwrap());
        let light_patches: Vec<u32> = mesh.entity_patch_ranges()[6].clone().collect();
        let floor: Vec<PatchId> = mesh.entity_patch_ranges()[2].clone().map(PatchId).collect();
        assert_eq!(mesh.entity_names()[2], "y0");
        let exact = CpuReferenceEngine::new(mesh.clone(), CpuParams::default())
            .compute_rows(&floor)
            .unwrap();
        let raw = centroid_engine(&mesh).compute_rows(&floor).unwrap();
        let mut params = NearFieldParams::default().with_reach(1.0);
        let mut with = NearFieldEngine::new(centroid_engine(&mesh), mesh.clone(), params).unwrap();
        assert_eq!(with.near_field().exact_emitter_count(), light_patches.len());
        let capped = NearFieldParams {
            max_exact_emitters: 1,
            ..params
        };
        let capped = NearFieldEngine::new(centroid_engine(&mesh), mesh.clone(), capped).unwrap();
        assert_eq!(
            capped.near_field().exact_emitter_count(),
            0,
            "two emitters, at most one"
        );
        params.emitters = false;
        let mut without =
            NearFieldEngine::new(centroid_engine(&mesh), mesh.clone(), params).unwrap();
        let (with, without) = (
            with.compute_rows(&floor).unwrap(),
            without.compute_rows(&floor).unwrap(),
        );
        let to_light = |row: &FormFactorRow| -> Vec<(u32, f32)> {
            row.senders
                .iter()
                .zip(&row.factors)
                .filter(|(s, _)| light_patches.contains(s))
                .map(|(&s, &f)| (s, f))
                .collect()
        };
        let mut moved = 0.0f64;
        for k in 0..floor.len() {
            assert_eq!(to_light(&with[k]), to_light(&exact[k]), "floor patch {k}");
            // Without, the light is a far sender, rescaled with the rest.
            assert_ne!(
                to_light(&without[k]),
                to_light(&exact[k]),
                "floor patch {k}"
            );
            let total = |row: &FormFactorRow| to_light(row).iter().map(|p| p.1 as f64).sum::<f64>();
            moved = moved.max((total(&exact[k]) - total(&raw[k])).abs());
        }
        assert!(
            moved > 1e-5,
            "the centroid's light factor differs from the mean: {moved}"
        );
    }

    #[test]
    fn streamed_rows_are_the_computed_rows_and_reach_zero_changes_nothing() {
        let mesh = Arc::new(divide(&unit_cube_inward(Material::default()), 1.0 / 8.0).unwrap());
        let ids = all_patches(&mesh);
        let mut engine = NearFieldEngine::new(
            centroid_engine(&mesh),
            mesh.clone(),
            NearFieldParams::default(),
        )
        .unwrap();
        let computed = engine.compute_rows(&ids).unwrap();
        let mut reversed: Vec<PatchId> = ids.clone();
        reversed.reverse();
        assert_eq!(streamed(&mut engine, &ids), computed);
        let mut backwards = streamed(&mut engine, &reversed);
        backwards.reverse();
        assert_eq!(backwards, computed, "a row does not depend on the order");
        let raw = centroid_engine(&mesh).compute_rows(&ids).unwrap();
        let mut off = NearFieldEngine::new(
            centroid_engine(&mesh),
            mesh.clone(),
            NearFieldParams::default().with_reach(0.0),
        )
        .unwrap();
        assert_eq!(streamed(&mut off, &ids), raw);
        // A sink that stops early gets no more rows.
        let mut seen = 0;
        engine
            .stream_rows(&ids, &mut |_, _| {
                seen += 1;
                if seen == 5 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .unwrap();
        assert_eq!(seen, 5);
    }

    #[test]
    fn near_senders_are_those_within_either_reach_and_bad_reaches_are_refused() {
        // Patches of two sizes (a coarse cube around a finer box), so that
        // one's reach takes in the other where the other's does not.
        let mut scene = unit_cube_inward(Material::default());
        scene.entities.push(crate::scene::shapes::axis_box(
            "box",
            DVec3::splat(0.3),
            DVec3::splat(0.5),
            false,
            Material::default(),
        ));
        let mesh = Arc::new(divide(&scene, 1.0 / 50.0).unwrap());
        let near = NearField::new(mesh.clone(), NearFieldParams::default()).unwrap();
        let lists: Vec<Vec<u32>> = all_patches(&mesh)
            .into_iter()
            .map(|id| near.near_senders(id))
            .collect();
        let within = |i: u32, j: u32| {
            let (c, r) = centroid_and_radius(&mesh.patches()[i as usize].vertices);
            point_triangle_distance(c, &mesh.patches()[j as usize].vertices) < DEFAULT_REACH * r
        };
        let mut one_sided = 0;
        for id in all_patches(&mesh) {
            let found = &lists[id.index()];
            for j in 0..mesh.patch_count() as u32 {
                let inside = j != id.0 && (within(id.0, j) || within(j, id.0));
                one_sided += usize::from(j != id.0 && within(id.0, j) != within(j, id.0));
                assert_eq!(found.binary_search(&j).is_ok(), inside, "{id:?} and {j}");
            }
        }
        assert!(one_sided > 0, "the test needs pairs near by one reach only");
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let error = NearField::new(mesh.clone(), NearFieldParams::default().with_reach(bad))
                .err()
                .expect("refused");
            assert!(error.to_string().contains("reach"), "{error}");
        }
        let wrong_mesh = Arc::new(divide(&unit_cube_inward(Material::default()), 1.0).unwrap());
        assert!(NearFieldEngine::new(
            centroid_engine(&mesh),
            wrong_mesh,
            NearFieldParams::default()
        )
        .is_err());
    }

    /// A room of big patches (each face of the unit cube two triangles)
    /// with a box of small ones hanging in its middle (each of its 12
    /// triangles cut in 16): every wall patch's reach takes in the whole
    /// room, and the box hides part of each wall from the others.
    fn big_room_with_a_box() -> Arc<Mesh> {
        let mut scene = unit_cube_inward(Material::default());
        let mut occluder = crate::scene::shapes::axis_box(
            "box",
            DVec3::new(0.3, 0.35, 0.3),
            DVec3::new(0.7, 0.6, 0.7),
            false,
            Material::default(),
        );
        for _ in 0..2 {
            occluder.triangles = occluder
                .triangles
                .iter()
                .flat_map(|t| {
                    let [a, b, c] = t.vertices;
                    let (ab, bc, ca) = ((a + b) / 2.0, (b + c) / 2.0, (c + a) / 2.0);
                    [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]].map(|vertices| {
                        crate::scene::Triangle {
                            vertices,
                            material: t.material,
                        }
                    })
                })
                .collect();
        }
        scene.entities.push(occluder);
        let mesh = Arc::new(divide(&scene, 1.0).unwrap());
        assert_eq!(mesh.patch_count(), 12 + 12 * 16);
        mesh
    }

    /// Every row's plan, from the centroid engine's rows.
    fn plans(near: &NearField, mesh: &Arc<Mesh>) -> Vec<Plan> {
        let ids = all_patches(mesh);
        let rows = centroid_engine(mesh).compute_rows(&ids).unwrap();
        ids.iter()
            .zip(&rows)
            .map(|(&id, row)| near.plan(id, row))
            .collect()
    }

    #[test]
    fn no_row_costs_more_than_its_budget_and_the_budget_keeps_the_highest_priorities() {
        let mesh = big_room_with_a_box();
        let budget = 12;
        let params = NearFieldParams::default()
            .with_min_priority(0.0)
            .with_budget(budget);
        let near = NearField::new(mesh.clone(), params).unwrap();
        let mut dropped = 0;
        for (i, plan) in plans(&near, &mesh).iter().enumerate() {
            let cost = plan.open.len() + CLIPPED_PAIR_COST * plan.clipped.len();
            assert_eq!(cost, plan.cost, "row {i}");
            assert!(cost <= budget, "row {i} costs {cost}");
            dropped += plan.dropped;
            let candidates = near.near_senders(PatchId(i as u32)).len();
            // Pairs within one radius are outside the budget.
            let budgeted: Vec<u32> = near
                .near_senders(PatchId(i as u32))
                .into_iter()
                .filter(|&j| !near.within_one_radius(i, j as usize))
                .collect();
            let worth = budgeted
                .iter()
                .filter(|&&j| near.priority(i, j as usize) > 0.0)
                .count();
            assert!(worth <= candidates && plan.emitters.is_empty());
            assert_eq!(
                plan.adjacent.len(),
                candidates - budgeted.len(),
                "row {i}: every pair within one radius is exact"
            );
            assert_eq!(
                plan.open.len() + plan.clipped.len() + plan.dropped,
                worth,
                "row {i}: every near pair that can matter is kept or dropped"
            );
            if plan.dropped > 0 {
                // What was kept is what the budget allowed at the top of
                // the priorities: the highest-priority pair is kept.
                let best = budgeted
                    .into_iter()
                    .max_by(|&a, &b| {
                        near.priority(i, a as usize)
                            .total_cmp(&near.priority(i, b as usize))
                    })
                    .unwrap();
                assert!(
                    plan.open.contains(&best) || plan.clipped.iter().any(|c| c.0 == best),
                    "row {i} drops its best pair {best}"
                );
            }
        }
        // (Pairs within one radius, most of this room's, are outside it.)
        assert!(dropped > 10, "the budget must act on the walls: {dropped}");
        // The engine counts what the plans did.
        let mut engine =
            NearFieldEngine::new(centroid_engine(&mesh), mesh.clone(), params).unwrap();
        engine.compute_rows(&all_patches(&mesh)).unwrap();
        let info = engine.near_field().info();
        assert_eq!(info.dropped, dropped as u64);
        // The box's 192 triangles lie between many pairs: those keep the
        // hemicube's factor, not clipped.
        assert!(
            info.crowded > 0 && info.clipped + info.crowded < info.pairs,
            "{info:?}"
        );
        assert!(info.seconds > 0.0);
    }

    #[test]
    fn the_selection_is_symmetric_where_no_budget_caps_it() {
        let mesh = big_room_with_a_box();
        let params = NearFieldParams::default().with_budget(usize::MAX / 2);
        let near = NearField::new(mesh.clone(), params).unwrap();
        let plans = plans(&near, &mesh);
        let chosen = |i: usize, j: u32| {
            plans[i].open.binary_search(&j).is_ok()
                || plans[i].clipped.binary_search_by_key(&j, |c| c.0).is_ok()
        };
        let (mut pairs, mut below) = (0, 0);
        for (i, plan) in plans.iter().enumerate() {
            assert_eq!(plan.dropped, 0);
            let candidates = near.near_senders(PatchId(i as u32));
            below += candidates.len() - plan.open.len() - plan.clipped.len();
            for j in 0..mesh.patch_count() as u32 {
                pairs += usize::from(chosen(i, j));
                assert_eq!(chosen(i, j), chosen(j as usize, i as u32), "{i} and {j}");
            }
        }
        assert!(pairs > 0, "some pairs are corrected");
        assert!(
            below > 0,
            "the priority threshold leaves some near pairs out"
        );
    }

    #[test]
    fn capped_rows_of_closed_rooms_still_close() {
        // The convex cube: its centroid rows sum to 1, and so must the
        // corrected ones, the budget acting or not.
        let cube = Arc::new(divide(&unit_cube_inward(Material::default()), 1.0 / 16.0).unwrap());
        for budget in [4, DEFAULT_BUDGET] {
            let params = NearFieldParams::default().with_budget(budget);
            let mut engine =
                NearFieldEngine::new(centroid_engine(&cube), cube.clone(), params).unwrap();
            let rows = engine.compute_rows(&all_patches(&cube)).unwrap();
            for (i, row) in rows.iter().enumerate() {
                assert!(
                    (row.sum() - 1.0).abs() < 1e-5,
                    "budget {budget}, row {i}: {}",
                    row.sum()
                );
            }
            let info = engine.near_field().info();
            assert!(info.pairs > 0);
            assert_eq!(info.clipped, 0, "nothing in the cube is occluded");
            if budget == 4 {
                assert!(info.dropped > 0, "{info:?}");
            }
        }
        // The room with a box: the correction leaves a row no farther
        // from closed than its hemicube (here centroid) row, plus the CPU
        // engine's own closure error.
        let mesh = big_room_with_a_box();
        let ids = all_patches(&mesh);
        let raw = centroid_engine(&mesh).compute_rows(&ids).unwrap();
        let params = NearFieldParams::default().with_budget(12);
        let mut engine =
            NearFieldEngine::new(centroid_engine(&mesh), mesh.clone(), params).unwrap();
        let rows = engine.compute_rows(&ids).unwrap();
        for (i, (row, raw)) in rows.iter().zip(&raw).enumerate() {
            if mesh.is_hidden(PatchId(i as u32)) {
                continue;
            }
            // The rows as computed sum to up to 1.025 here; the far part
            // keeps its share of that excess, scaled to what the exact near
            // senders leave (pairs within one radius exact whatever lies
            // between: row 2 moves from 1.0247 to 1.0270).
            let (got, was) = ((row.sum() - 1.0).abs(), (raw.sum() - 1.0).abs());
            assert!(
                got <= was + 5e-3,
                "row {i}: {} against {}",
                row.sum(),
                raw.sum()
            );
        }
    }

    #[test]
    fn a_pair_seen_whole_is_integrated_unoccluded_and_a_shadowed_one_clipped() {
        let mesh = big_room_with_a_box();
        let cpu = CpuReferenceEngine::new(mesh.clone(), CpuParams::default());
        assert!(cpu.casts_rays());
        // A floor patch and a ceiling patch: the box hides part of each
        // from the other.
        let floor = mesh.entity_patch_ranges()[2].start;
        let ceiling = mesh.entity_patch_ranges()[3].clone();
        assert_eq!(mesh.entity_names()[2], "y0");
        let ceiling: Vec<u32> = ceiling.collect();
        let open = cpu.unoccluded_factors(PatchId(floor), &ceiling);
        let clipped = cpu.factors(PatchId(floor), &ceiling);
        for (o, c) in open.iter().zip(&clipped) {
            assert!(*o > *c + 1e-3, "unoccluded {o}, clipped {c}");
        }
        // In the convex cube the two are the same.
        let cube = Arc::new(divide(&unit_cube_inward(Material::default()), 1.0 / 4.0).unwrap());
        let cpu = CpuReferenceEngine::new(cube.clone(), CpuParams::default());
        let senders: Vec<u32> = (1..cube.patch_count() as u32).collect();
        assert_eq!(
            cpu.unoccluded_factors(PatchId(0), &senders),
            cpu.factors(PatchId(0), &senders)
        );
        // The floor's row: the ceiling, seen partly hidden by its hemicube,
        // is clipped; the walls, seen whole, are not.
        let near = NearField::new(mesh.clone(), NearFieldParams::default()).unwrap();
        let plan = &plans(&near, &mesh)[floor as usize];
        // (Or, within one radius of the floor patch, exact whatever lies
        // between: this room's walls are big against their distances.)
        for c in &ceiling {
            let seen = plan.clipped.iter().find(|p| p.0 == *c);
            assert!(
                seen.is_some_and(|p| p.1 < SEEN_WHOLE) || plan.adjacent.contains(c),
                "ceiling patch {c}: {plan:?}"
            );
        }
        assert!(
            !plan.open.is_empty() || !plan.adjacent.is_empty(),
            "{plan:?}"
        );
        for &j in &plan.adjacent {
            assert!(near.within_one_radius(floor as usize, j as usize));
        }
    }

    /// The combination of a hemicube row with exact near factors: the far
    /// part rescaled so that a closed row stays closed, and an impossible
    /// near part (summing past 1, or not finite) refused so that the row
    /// stays as computed.
    #[test]
    fn an_impossible_correction_is_refused_and_a_possible_one_stays_closed() {
        let row = FormFactorRow::from_pairs(vec![(0, 0.2), (1, 0.3), (2, 0.5)]);
        let closed = combine(&row, &[(1, 0.4)]).expect("a possible correction");
        let sum: f64 = closed.pairs.iter().map(|p| p.1 as f64).sum();
        assert!((sum - 1.0).abs() < 1e-6, "{sum}");
        assert!((closed.near_hemicube - 0.3).abs() < 1e-6);
        assert!((closed.near_exact - 0.4).abs() < 1e-12);
        // The far part shrinks to what the near sender leaves: 0.6 / 0.7.
        let far0 = closed.pairs.iter().find(|p| p.0 == 0).unwrap().1 as f64;
        assert!((far0 - 0.2 * 0.6 / 0.7).abs() < 1e-6, "{far0}");
        // A near part past 1 (visibility the samples missed) or a factor
        // that is not finite leaves the row as the hemicube computed it.
        assert!(combine(&row, &[(1, 0.7), (2, 0.5)]).is_none());
        assert!(combine(&row, &[(1, f64::NAN)]).is_none());
        assert!(combine(&row, &[(1, f64::INFINITY)]).is_none());
        // Within the excess allowed, it is kept.
        assert!(combine(&row, &[(1, 0.3), (2, 0.5 + IMPOSSIBLE_EXCESS / 2.0)]).is_some());
    }
}

//! The CPU reference engine: form-factor rows without rasterization, exact
//! where nothing occludes, the oracle the GPU hemicube engine is tested
//! against.
//!
//! For receiving patch i and sending patch j, F_ij is the mean over the
//! receiver of the differential-area-to-polygon factor of j (Lambert's
//! contour formula, exact in the sender), after clipping j to the half
//! space in front of i. The mean is taken with a rule chosen per piece of
//! the receiver from its distance to the sender (one, three or seven points,
//! or a midpoint split), so pairs that share an edge, where the integrand's
//! derivative is logarithmically singular, are refined and far pairs cost a
//! single evaluation. A sender seen from its back delivers nothing, per
//! sample point when the receiver straddles the sender's plane.
//!
//! Visibility: the patches that may come between a pair are those whose
//! box meets the pair's box and that reach in front of both patches'
//! planes, found in a BVH of all patches (`bvh` crate). None, and the pair
//! is visible without a ray. Up to `EXACT_WITHOUT_PROBES` (96) of them, and
//! every sample point of the receiver sees exactly the part of the sender
//! their shadows leave (`shadows.rs`: polygon clipping, no rays). More, and
//! the pair is first probed with the sixteen segments between four points
//! of the receiver and four of the sender (stopping once one passes and
//! one is blocked): all pass, visible; all blocked, skipped; otherwise
//! clipped exactly as above. A receiver partly inside another closed body
//! is averaged over its exposed points only. When the mesh is
//! a convex enclosure (every patch on or in front of every patch's plane:
//! nothing can come between two patches) visibility is skipped entirely;
//! the test runs once on the source triangles, whose planes and corners
//! bound those of their patches. Rows are computed on every core: each
//! thread takes the next receiver when it is free, and streamed rows come
//! out in order.
//!
//! [`ReceiverSampling::Centroid`] replaces the mean over the receiver by
//! the exact factor from the receiver's centroid alone: the quantity a
//! hemicube standing on the centroid estimates, so that the GPU engine can
//! be checked row by row against it (`tests/engines_agree.rs`), while
//! [`ReceiverSampling::Area`] (the default) is F_ij itself. The facing
//! tests, the clipping of the sender, back faces and the convex-enclosure
//! skip are as above; a centroid behind the sender's plane sees nothing of
//! it. Visibility uses the same box test, then the four segments from the
//! centroid to four points of the sender; a partly hidden sender is cut
//! into sixteen equal triangles, each adding its exact factor when the
//! segment from the centroid to its centre is free. The two modes differ
//! most where the sender is near against the receiver's size (patches
//! sharing an edge) and where an occluder's footprint cuts a receiver (a
//! centroid is either covered or not); the difference shrinks as the mesh
//! gets finer.

mod quadrature;
mod shadows;

use super::analytic::{clip_into, point_to_polygon_in_front, point_to_triangle_in_front};
use super::{FormFactorEngine, FormFactorError, FormFactorRow};
use crate::mesh::exposure::{ExposureScratch, ExposureTest, PieceExposure};
use crate::mesh::occluders::{Occluders, PairSpace};
use crate::mesh::{Mesh, PatchId};
use glam::DVec3;
use quadrature::{adaptive_mean, Thresholds};
pub(crate) use quadrature::{centroid_and_radius, point_triangle_distance};
use rayon::prelude::*;
use std::collections::{BTreeMap, HashSet};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};

/// The absolute tolerance of [`CpuParams::reference`] on each refined
/// pair's factor.
pub const REFERENCE_TOLERANCE: f64 = 1e-7;

/// A row with the CPU engine's estimate of its error.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct EstimatedRow {
    /// The row, as [`FormFactorEngine::compute_rows`] gives it.
    pub row: FormFactorRow,
    /// The sum over the row's pairs of the last difference between a
    /// piece's rule and the rule over its children: an estimate (usually
    /// an overestimate) of |row - exact row| summed over senders. Every
    /// pair is in it, far ones too, but for a receiver partly inside
    /// another body, whose pairs are averaged over its exposed samples (64
    /// to 256 of the patch's pieces) without refinement: its error is
    /// stated as 0. `None` unless the engine refines both partly hidden
    /// and visible pairs ([`CpuParams::estimates_errors`]).
    pub error: Option<f64>,
}

/// When the CPU engine casts visibility rays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Visibility {
    /// Cast rays unless the mesh is a convex enclosure.
    #[default]
    Auto,
    /// Always cast rays (a check of the ray code on convex scenes).
    Always,
    /// Never cast rays: every pair in front of each other is visible.
    Never,
}

/// Where on the receiving patch the CPU engine evaluates the factor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ReceiverSampling {
    /// The mean over the receiver's area of the point-to-sender factor:
    /// F_ij as the radiosity equation defines it.
    #[default]
    Area,
    /// The point-to-sender factor at the receiver's centroid only, with
    /// visibility from the centroid: the quantity a hemicube standing on
    /// the centroid estimates, so the GPU engine can be checked against it
    /// row by row. Differs from `Area` where the sender is near against
    /// the receiver's size.
    Centroid,
}

/// Settings of the CPU reference engine.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct CpuParams {
    /// Scales the distance-over-size thresholds that choose the quadrature
    /// rule: 1 is the default, 2 uses more points at twice the distance.
    /// Must be positive and finite.
    pub accuracy: f64,
    /// The most times a receiving patch is split in two-dimensional midpoint
    /// refinement near a sender (each split quarters the piece); at most 12.
    pub max_refinement: u8,
    /// The most splits where a pair is partly hidden (each of its sample
    /// points clips the sender by the occluders' shadows); at most
    /// `max_refinement`.
    pub max_refinement_occluded: u8,
    /// With `refine_shadows` or `refine_visible`, a piece of the receiver
    /// is split again while its rule and the seven-point rule over its four
    /// children differ by more than this fraction of the pair's unoccluded
    /// factor, or by more than `absolute_tolerance` when that is set (up
    /// to `max_refinement` splits in all, and
    /// `max_refinement_occluded` where the pair is partly hidden): a shadow
    /// edge crossing the receiver and a shared edge's logarithmic kink need
    /// more points than the distance alone says. Must be positive and
    /// finite.
    pub tolerance: f64,
    /// When positive, the refinement's tolerance is this absolute
    /// difference on the pair's factor instead of `tolerance` times the
    /// pair's unoccluded factor: what a row's closure needs, since a
    /// row's error is the sum of its pairs'. 0 (the default) leaves
    /// `tolerance` in charge; must be finite and not negative.
    pub absolute_tolerance: f64,
    /// Refine every piece of a partly hidden pair against `tolerance`.
    /// Off by default: it brings such pairs within 0.2% of a Monte Carlo
    /// integral (5.7% off before, `tests/cpu_form_factors.rs`) at several
    /// times the cost where many pairs are partly hidden.
    pub refine_shadows: bool,
    /// Refine every piece of visible pairs against `tolerance`, far ones
    /// too (a row mixes pairs integrated at different points, so the
    /// centroid rules' small errors add up over hundreds of senders): rows
    /// of closed scenes then sum to 1 within about 3e-6 rather than 5e-4
    /// (with `refine_shadows` and an absolute tolerance), at many times the
    /// cost. Off by default.
    pub refine_visible: bool,
    /// When to cast visibility rays.
    pub visibility: Visibility,
    /// How far behind a patch's plane a corner may lie, as a fraction of the
    /// scene's extent, and still count as in front for the convex-enclosure
    /// test and the facing tests. Must be finite and not negative.
    pub plane_tolerance: f64,
    /// Mean over the receiver's area (default) or the receiver's centroid
    /// only; `accuracy` and the refinement limits do not apply to the latter.
    pub receiver: ReceiverSampling,
}

impl Default for CpuParams {
    fn default() -> CpuParams {
        CpuParams {
            accuracy: 1.0,
            max_refinement: 5,
            max_refinement_occluded: 2,
            tolerance: 1e-3,
            absolute_tolerance: 0.0,
            refine_shadows: false,
            refine_visible: false,
            visibility: Visibility::Auto,
            plane_tolerance: 1e-9,
            receiver: ReceiverSampling::Area,
        }
    }
}

with_setters!(CpuParams {
    with_accuracy => accuracy: f64,
    with_max_refinement => max_refinement: u8,
    with_max_refinement_occluded => max_refinement_occluded: u8,
    with_tolerance => tolerance: f64,
    with_absolute_tolerance => absolute_tolerance: f64,
    with_refine_shadows => refine_shadows: bool,
    with_refine_visible => refine_visible: bool,
    with_visibility => visibility: Visibility,
    with_plane_tolerance => plane_tolerance: f64,
    with_receiver => receiver: ReceiverSampling,
});

impl CpuParams {
    /// The engine as the oracle of accuracy tests: every partly hidden
    /// pair and every visible pair near enough for the seven-point rule
    /// refined until its pieces agree with their children within 1e-7 on
    /// the factor (up to four splits where the pair is partly hidden).
    /// Rows of a closed cube with a box inside sum to 1 within 3e-6
    /// (5.6e-4 with the defaults), and each row comes with an estimate of
    /// its error ([`CpuReferenceEngine::estimated_rows`]), at about fifty
    /// times the default's cost where many pairs are partly hidden
    /// (docs/accuracy-engines.md).
    pub fn reference() -> CpuParams {
        CpuParams::default()
            .with_refine_shadows(true)
            .with_refine_visible(true)
            .with_max_refinement_occluded(4)
            .with_absolute_tolerance(REFERENCE_TOLERANCE)
    }

    /// Whether every pair whose quadrature is uncertain is refined, so
    /// that rows carry an error estimate: partly hidden pairs
    /// (`refine_shadows`) and visible pairs (`refine_visible`).
    pub fn estimates_errors(&self) -> bool {
        self.refine_shadows && self.refine_visible
    }

    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), FormFactorError> {
        if !(self.accuracy.is_finite() && self.accuracy > 0.0) {
            return Err(FormFactorError::InvalidParameter {
                name: "cpu accuracy",
                value: self.accuracy,
                expected: "positive and finite",
            });
        }
        if self.max_refinement > 12 {
            return Err(FormFactorError::InvalidParameter {
                name: "cpu max_refinement",
                value: f64::from(self.max_refinement),
                expected: "at most 12",
            });
        }
        if self.max_refinement_occluded > self.max_refinement {
            return Err(FormFactorError::RefinementLimits {
                occluded: self.max_refinement_occluded,
                max: self.max_refinement,
            });
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(FormFactorError::InvalidParameter {
                name: "cpu tolerance",
                value: self.tolerance,
                expected: "positive and finite",
            });
        }
        if !(self.absolute_tolerance.is_finite() && self.absolute_tolerance >= 0.0) {
            return Err(FormFactorError::InvalidParameter {
                name: "cpu absolute_tolerance",
                value: self.absolute_tolerance,
                expected: "finite and not negative",
            });
        }
        if !(self.plane_tolerance.is_finite() && self.plane_tolerance >= 0.0) {
            return Err(FormFactorError::InvalidParameter {
                name: "cpu plane_tolerance",
                value: self.plane_tolerance,
                expected: "finite and not negative",
            });
        }
        Ok(())
    }

    fn thresholds(&self) -> Thresholds {
        Thresholds {
            centroid: 24.0 * self.accuracy,
            three_point: 8.0 * self.accuracy,
            seven_point: 2.5 * self.accuracy,
        }
    }
}

/// The bytes the CPU reference engine holds per patch: its geometry and
/// the hierarchy of occluders over the patches (counted by the memory
/// guard, [`crate::pipeline::MemoryEstimate`]).
pub(crate) const CPU_ENGINE_BYTES_PER_PATCH: usize =
    std::mem::size_of::<PatchGeometry>() + crate::mesh::occluders::OCCLUDER_BYTES_PER_TRIANGLE;

/// What the engine needs of one patch, precomputed.
#[derive(Clone, Copy, Debug)]
struct PatchGeometry {
    vertices: [DVec3; 3],
    normal: DVec3,
    centroid: DVec3,
    /// Largest distance from the centroid to a corner.
    radius: f64,
    /// False for a zero-area patch, and for one hidden inside another
    /// closed body: neither sends nor receives.
    usable: bool,
    /// Fraction of the patch outside every other closed body, and the
    /// point where a centroid-sampled row stands ([`Mesh::exposure`]).
    exposed_fraction: f64,
    eye: DVec3,
}

/// True when every source triangle of `mesh` lies on or in front of every
/// source triangle's plane, within `tolerance` (a distance): then no patch
/// can come between two others and visibility needs no rays. The mesh need
/// not be closed (two facing squares qualify). O(S * V) for S source
/// planes and V distinct corners; false for an empty mesh.
pub fn is_convex_enclosure(mesh: &Mesh, tolerance: f64) -> bool {
    let sources: Vec<[DVec3; 3]> = mesh.sources().iter().map(|s| s.vertices).collect();
    // The corners welded by the one rule of `mesh::weld`.
    let corners = crate::mesh::weld::WeldedTriangles::new(&sources).vertices;
    let mut planes: Vec<(DVec3, f64)> = Vec::new();
    let mut plane_keys: HashSet<[u64; 4]> = HashSet::new();
    for &[a, b, c] in &sources {
        let cross = (b - a).cross(c - a);
        let length = cross.length();
        if length > 0.0 {
            let n = cross / length;
            let offset = n.dot(a);
            if plane_keys.insert([
                n.x.to_bits(),
                n.y.to_bits(),
                n.z.to_bits(),
                offset.to_bits(),
            ]) {
                planes.push((n, offset));
            }
        }
    }
    if planes.is_empty() {
        return false;
    }
    planes
        .iter()
        .all(|&(n, offset)| corners.iter().all(|&v| n.dot(v) - offset >= -tolerance))
}

/// The exact CPU form-factor engine (see the module documentation).
pub struct CpuReferenceEngine {
    mesh: Arc<Mesh>,
    params: CpuParams,
    geometry: Vec<PatchGeometry>,
    convex_enclosure: bool,
    occluders: Option<Occluders>,
    /// Plane tolerance as a distance.
    tolerance: f64,
    /// The point test of [`crate::mesh::exposure`], when some patch is
    /// partly hidden.
    exposure_test: Option<ExposureTest>,
}

impl CpuReferenceEngine {
    /// An engine for `mesh`: precomputes patch geometry, tests for a convex
    /// enclosure and builds the BVH when rays will be needed. Parameters
    /// are checked by [`FormFactorEngine::compute_rows`], which reports a
    /// bad one as [`FormFactorError::InvalidParameter`] (or
    /// [`FormFactorError::RefinementLimits`]).
    pub fn new(mesh: Arc<Mesh>, params: CpuParams) -> CpuReferenceEngine {
        let (lo, hi) = mesh.bounding_box();
        let extent = if mesh.patches().is_empty() {
            1.0
        } else {
            (hi - lo).max_element().max(f64::MIN_POSITIVE)
        };
        let tolerance = if params.plane_tolerance.is_finite() {
            params.plane_tolerance.max(0.0) * extent
        } else {
            0.0
        };
        let geometry = mesh
            .patches()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (centroid, radius) = centroid_and_radius(&p.vertices);
                let exposure = mesh.exposure(PatchId(i as u32));
                PatchGeometry {
                    vertices: p.vertices,
                    normal: p.normal,
                    centroid,
                    radius,
                    usable: p.area > 0.0 && p.normal != DVec3::ZERO && !exposure.is_hidden(),
                    exposed_fraction: exposure.fraction,
                    eye: exposure.point,
                }
            })
            .collect();
        let convex_enclosure = is_convex_enclosure(&mesh, tolerance);
        let needs_rays = match params.visibility {
            Visibility::Auto => !convex_enclosure,
            Visibility::Always => true,
            Visibility::Never => false,
        };
        let occluders = needs_rays
            .then(|| Occluders::new(mesh.patches().iter().map(|p| p.vertices).collect(), extent));
        let partly_hidden = mesh.hidden_and_partial_counts().1 > 0;
        let exposure_test = partly_hidden.then(|| ExposureTest::new(&mesh));
        CpuReferenceEngine {
            mesh,
            params,
            geometry,
            convex_enclosure,
            occluders,
            tolerance,
            exposure_test,
        }
    }

    /// True when the mesh was found to be a convex enclosure.
    pub fn is_convex_enclosure(&self) -> bool {
        self.convex_enclosure
    }

    /// True when the engine casts visibility rays.
    pub fn casts_rays(&self) -> bool {
        self.occluders.is_some()
    }

    /// The parameters the engine was built with.
    pub fn params(&self) -> &CpuParams {
        &self.params
    }

    /// F_ij for `receiver` and each of `senders`, in that order, as the
    /// rows compute them: the near-field correction of hemicube rows
    /// ([`super::near_field`]) asks for the few senders near a receiver.
    /// Senders that are out of range or the receiver itself give 0.
    pub fn factors(&self, receiver: PatchId, senders: &[u32]) -> Vec<f64> {
        self.factors_with(receiver, senders, false)
    }

    /// F_ij for `receiver` and each of `senders` as [`Self::factors`]
    /// computes them, but with every pair taken as wholly visible: the
    /// same quadrature over the receiver of the unoccluded point factor,
    /// no occluder collected and no shadow clipped: an upper bound on
    /// [`Self::factors`]. (The near-field correction once took it where
    /// the hemicube's eye saw a sender whole; on a large receiver that
    /// summed rows past 1, see [`super::near_field`].)
    pub fn unoccluded_factors(&self, receiver: PatchId, senders: &[u32]) -> Vec<f64> {
        self.factors_with(receiver, senders, true)
    }

    /// F_ij for `receiver` and each of `senders` as [`Self::factors`]
    /// computes them, except that a pair between which more than
    /// `max_occluders` triangles may come gives `None` instead of its
    /// shadows clipped against all of them: what a pair costs grows with
    /// them, and the near-field correction bounds it.
    pub fn factors_within(
        &self,
        receiver: PatchId,
        senders: &[u32],
        max_occluders: usize,
    ) -> Vec<Option<f64>> {
        let scratch = PairScratch {
            max_occluders,
            ..PairScratch::default()
        };
        self.pair_factors(receiver, senders, scratch)
    }

    fn factors_with(&self, receiver: PatchId, senders: &[u32], assume_visible: bool) -> Vec<f64> {
        let scratch = PairScratch {
            assume_visible,
            ..PairScratch::default()
        };
        self.pair_factors(receiver, senders, scratch)
            .into_iter()
            .map(|f| f.unwrap_or(0.0))
            .collect()
    }

    /// The factors of `senders` towards `receiver` with the switches of
    /// `scratch` (its receiver part is filled here); `None` for a pair
    /// with more occluder candidates than `scratch.max_occluders`.
    fn pair_factors(
        &self,
        receiver: PatchId,
        senders: &[u32],
        mut scratch: PairScratch,
    ) -> Vec<Option<f64>> {
        let index = receiver.index();
        if index >= self.geometry.len() || !self.geometry[index].usable {
            return vec![Some(0.0); senders.len()];
        }
        scratch.exposed_part = self.exposed_part(index);
        senders
            .iter()
            .map(|&j| {
                let j = j as usize;
                if j >= self.geometry.len() {
                    return Some(0.0);
                }
                scratch.too_many_occluders = false;
                let f = self.pair_factor(index, j, &mut scratch);
                (!scratch.too_many_occluders).then_some(f)
            })
            .collect()
    }

    /// Rows of `receivers` with an estimate of each one's error (see
    /// [`EstimatedRow`]), computed on every core.
    pub fn estimated_rows(
        &self,
        receivers: &[PatchId],
    ) -> Result<Vec<EstimatedRow>, FormFactorError> {
        self.check_receivers(receivers)?;
        let estimates = self.params.estimates_errors();
        Ok(receivers
            .par_iter()
            .map(|id| {
                let (row, error) = self.row_and_error(id.index());
                EstimatedRow {
                    row,
                    error: estimates.then_some(error),
                }
            })
            .collect())
    }

    /// The row of one receiving patch.
    fn row(&self, receiver: usize) -> FormFactorRow {
        self.row_and_error(receiver).0
    }

    /// The row of one receiving patch and the sum of its refined pairs'
    /// error estimates.
    fn row_and_error(&self, receiver: usize) -> (FormFactorRow, f64) {
        if !self.geometry[receiver].usable {
            return (FormFactorRow::default(), 0.0);
        }
        let mut scratch = PairScratch {
            exposed_part: self.exposed_part(receiver),
            ..PairScratch::default()
        };
        let mut row = self.row_with(receiver, &mut scratch);
        if row.sum() > 1.0 + IMPOSSIBLE_ROW_SUM && !self.params.refine_shadows {
            // More light than leaves a patch: the few receiver points of
            // the partly hidden pairs missed a shadow's shape (room3's
            // floor patch 2640 beside a cuboid summed to 1.0101, refined
            // 0.99986). Such a row is computed again with them refined.
            scratch.refine_shadows = true;
            scratch.error = 0.0;
            row = self.row_with(receiver, &mut scratch);
        }
        (row, scratch.error)
    }

    fn row_with(&self, receiver: usize, scratch: &mut PairScratch) -> FormFactorRow {
        let mut pairs: Vec<(u32, f32)> = Vec::new();
        for sender in 0..self.geometry.len() {
            let factor = self.pair_factor(receiver, sender, scratch) as f32;
            if factor > 0.0 && factor.is_finite() {
                pairs.push((sender as u32, factor));
            }
        }
        // Senders were visited in increasing order and each once.
        let (senders, factors) = pairs.into_iter().unzip();
        FormFactorRow { senders, factors }
    }

    /// F_ij for one receiver and one sender, as [`CpuReferenceEngine::row`]
    /// computes it (0 for the pair of a patch with itself or with an
    /// unusable patch). `scratch` holds the receiver's exposed part and
    /// buffers reused between calls for the same receiver.
    fn pair_factor(&self, receiver: usize, sender: usize, scratch: &mut PairScratch) -> f64 {
        let r = &self.geometry[receiver];
        let s = &self.geometry[sender];
        if sender == receiver || !s.usable || !r.usable {
            return 0.0;
        }
        let thresholds = self.params.thresholds();
        let refine_shadows = self.params.refine_shadows || scratch.refine_shadows;
        let PairScratch {
            exposed_part,
            refine_shadows: _,
            assume_visible,
            max_occluders,
            too_many_occluders,
            error,
            clipped,
            stack,
            candidates,
            shadows: shadow_scratch,
        } = scratch;
        let exposed_part = &*exposed_part;
        let tol = self.tolerance;
        // The receiver must be in front of the sender's plane (else it
        // sees the sender's back or its edge) and vice versa.
        let receiver_heights = r.vertices.map(|v| s.normal.dot(v - s.vertices[0]));
        if receiver_heights.iter().all(|&d| d <= tol) {
            return 0.0;
        }
        let sender_heights = s.vertices.map(|v| r.normal.dot(v - r.vertices[0]));
        if sender_heights.iter().all(|&d| d <= tol) {
            return 0.0;
        }
        let receiver_straddles = receiver_heights.iter().any(|&d| d <= tol);
        let whole_sender = sender_heights.iter().all(|&d| d >= -tol);
        if !whole_sender {
            clip_into(r.vertices[0], r.normal, &s.vertices, clipped);
            if clipped.len() < 3 {
                return 0.0;
            }
        }
        if self.params.receiver == ReceiverSampling::Centroid {
            let clipped = if whole_sender {
                None
            } else {
                Some(&clipped[..])
            };
            return self.centroid_factor(receiver, sender, clipped, stack);
        }
        let kernel = |x: DVec3| -> f64 {
            if receiver_straddles && s.normal.dot(x - s.vertices[0]) <= 0.0 {
                return 0.0;
            }
            if whole_sender {
                point_to_triangle_in_front(x, r.normal, &s.vertices)
            } else {
                point_to_polygon_in_front(x, r.normal, clipped)
            }
        };
        let far = thresholds.centroid * r.radius;
        let mut distance = |x: DVec3| -> f64 {
            let bound = (x - s.centroid).length() - s.radius;
            if bound >= far {
                bound
            } else {
                point_triangle_distance(x, &s.vertices)
            }
        };
        // Every triangle that may come between the two; none, and the
        // pair sees itself whole. A few, and each point's visible part
        // of the sender is found exactly (see `shadows`): probing with a
        // few rays first would call a pair whose rays all pass visible
        // although an occluder covers part of it. Many, and probes
        // decide first (see `EXACT_WITHOUT_PROBES`).
        let visibility = match &self.occluders {
            None => PairVisibility::Visible,
            Some(_) if *assume_visible => PairVisibility::Visible,
            Some(occluders) => {
                occluders.collect_between(
                    &self.pair_space(receiver, sender, &r.vertices),
                    stack,
                    candidates,
                );
                if candidates.is_empty() {
                    PairVisibility::Visible
                } else if candidates.len() > *max_occluders {
                    *too_many_occluders = true;
                    return 0.0;
                } else if candidates.len() <= EXACT_WITHOUT_PROBES
                    || exposed_part.is_some()
                    || refine_shadows
                {
                    // (A partly hidden receiver is never probed: its
                    // probe points may lie inside the body that hides
                    // it, and would call the pair hidden. Nor is a pair
                    // whose shadows are refined: sixteen segments that
                    // all pass can miss an occluder that covers part of
                    // the pair, and rows of the contacts scene summed to
                    // 1.076 that way.)
                    PairVisibility::Partial
                } else {
                    // Many triangles in the way (a teapot's): probe
                    // first, and clip shadows only where the probes
                    // disagree.
                    self.probe(
                        occluders,
                        receiver,
                        sender,
                        &r.vertices,
                        &four_points(&r.vertices),
                        stack,
                    )
                }
            }
        };
        let mean = match visibility {
            PairVisibility::Hidden => 0.0,
            PairVisibility::Visible => match exposed_part {
                Some(part) if self.params.refine_visible => {
                    let (mean, estimate) = refined_over_part(
                        part,
                        &thresholds,
                        self.params.max_refinement,
                        self.refinement_tolerance(|| kernel(r.centroid)),
                        &mut distance,
                        &mut |x| kernel(x),
                    );
                    *error += estimate;
                    mean
                }
                Some(part) => mean_over_points(part, &mut |x| kernel(x)),
                None if !self.params.refine_visible => adaptive_mean(
                    &r.vertices,
                    &thresholds,
                    self.params.max_refinement,
                    &mut distance,
                    &mut |x| kernel(x),
                ),
                None => {
                    // Every piece is checked against its children, far
                    // ones too: a far pair's integrand is smooth, but a
                    // row mixes pairs integrated at different points, and
                    // the centroid rules' errors of a small receiver's
                    // hundreds of far senders summed to 2.4e-5 over 1 on
                    // the contacts scene's bulb (each within 1e-7 at the
                    // point). Near pieces meet the shared edge's
                    // logarithmic kink, which needs more than the
                    // distance says.
                    let (mean, estimate) = quadrature::refined_mean(
                        &r.vertices,
                        &thresholds,
                        self.params.max_refinement,
                        self.refinement_tolerance(|| kernel(r.centroid)),
                        quadrature::Check::EveryPiece,
                        &mut distance,
                        &mut |x| kernel(x),
                    );
                    *error += estimate;
                    mean
                }
            },
            PairVisibility::Partial => {
                let occluders = self.occluders.as_ref().expect("partial needs rays");
                let sender_points = sixteen_points(&s.vertices);
                let blockers: Vec<[DVec3; 3]> =
                    candidates.iter().map(|&t| occluders.triangle(t)).collect();
                let polygon: &[DVec3] = if whole_sender { &s.vertices } else { clipped };
                let mut visible = |x: DVec3| {
                    if receiver_straddles && s.normal.dot(x - s.vertices[0]) <= 0.0 {
                        return 0.0;
                    }
                    let exact = shadows::visible_factor(
                        x,
                        r.normal,
                        polygon,
                        s.normal,
                        s.vertices[0],
                        &blockers,
                        shadow_scratch,
                    );
                    match exact {
                        Some(f) => f,
                        None => {
                            kernel(x)
                                * visible_fraction(
                                    occluders,
                                    x,
                                    r.normal,
                                    s.normal,
                                    &sender_points,
                                    receiver as u32,
                                    sender as u32,
                                    stack,
                                )
                        }
                    }
                };
                match exposed_part {
                    Some(part) if refine_shadows => {
                        let tolerance = self.refinement_tolerance(|| kernel(r.centroid));
                        let (mean, estimate) = refined_over_part(
                            part,
                            &thresholds,
                            self.params.max_refinement_occluded,
                            tolerance,
                            &mut distance,
                            &mut visible,
                        );
                        *error += estimate;
                        mean
                    }
                    Some(part) => mean_over_points(part, &mut visible),
                    None if !refine_shadows => adaptive_mean(
                        &r.vertices,
                        &thresholds,
                        self.params.max_refinement_occluded,
                        &mut distance,
                        &mut visible,
                    ),
                    None => {
                        // Absolute, or a fraction of the factor the pair
                        // would have unoccluded, from the centroid.
                        let tolerance = self.refinement_tolerance(|| kernel(r.centroid));
                        let (mean, estimate) = quadrature::refined_mean(
                            &r.vertices,
                            &thresholds,
                            self.params.max_refinement_occluded,
                            tolerance,
                            quadrature::Check::EveryPiece,
                            &mut distance,
                            &mut visible,
                        );
                        *error += estimate;
                        mean
                    }
                }
            }
        };
        mean
    }

    /// The tolerance of a refined pair's quadrature: `absolute_tolerance`
    /// when set, else `tolerance` times the pair's unoccluded factor from
    /// the receiver's centroid (`unoccluded`).
    fn refinement_tolerance(&self, unoccluded: impl FnOnce() -> f64) -> f64 {
        if self.params.absolute_tolerance > 0.0 {
            self.params.absolute_tolerance
        } else {
            self.params.tolerance * unoccluded().max(f64::MIN_POSITIVE)
        }
    }

    /// The factor from the receiver's centroid to the sender, with
    /// visibility from the centroid (`ReceiverSampling::Centroid`).
    /// `clipped` is the sender clipped to the receiver's plane, `None` when
    /// the sender lies wholly in front of it. A partly hidden sender is cut
    /// into sixteen equal triangles, each contributing its exact factor
    /// when the segment from the centroid to its centre (of its part in
    /// front of the receiver's plane) is free.
    fn centroid_factor(
        &self,
        receiver: usize,
        sender: usize,
        clipped: Option<&[DVec3]>,
        stack: &mut Vec<usize>,
    ) -> f64 {
        let r = &self.geometry[receiver];
        let s = &self.geometry[sender];
        let c = r.eye;
        // A centroid behind the sender's plane sees its back.
        if s.normal.dot(c - s.vertices[0]) <= 0.0 {
            return 0.0;
        }
        let point_factor = match clipped {
            None => point_to_triangle_in_front(c, r.normal, &s.vertices),
            Some(polygon) => point_to_polygon_in_front(c, r.normal, polygon),
        };
        let Some(occluders) = &self.occluders else {
            return point_factor;
        };
        if point_factor <= 0.0 {
            return 0.0;
        }
        match self.probe(occluders, receiver, sender, &[c], &[c], stack) {
            PairVisibility::Visible => point_factor,
            PairVisibility::Hidden => 0.0,
            PairVisibility::Partial => {
                let mut piece: Vec<DVec3> = Vec::with_capacity(5);
                let mut visible = 0.0;
                for child in crate::mesh::split_triangle(s.vertices) {
                    for grandchild in crate::mesh::split_triangle(child) {
                        let (factor, target) = if clipped.is_none() {
                            (
                                point_to_triangle_in_front(c, r.normal, &grandchild),
                                (grandchild[0] + grandchild[1] + grandchild[2]) / 3.0,
                            )
                        } else {
                            clip_into(r.vertices[0], r.normal, &grandchild, &mut piece);
                            if piece.len() < 3 {
                                continue;
                            }
                            (
                                point_to_polygon_in_front(c, r.normal, &piece),
                                piece.iter().sum::<DVec3>() / piece.len() as f64,
                            )
                        };
                        if factor <= 0.0 || r.normal.dot(target - c) <= 0.0 {
                            continue;
                        }
                        if !occluders.blocked(c, target, receiver as u32, sender as u32, stack) {
                            visible += factor;
                        }
                    }
                }
                visible
            }
        }
    }

    /// Visible without rays when no patch can enter the box of
    /// `receiver_extent` and the sender in front of both planes; otherwise
    /// probe segments between the points `from` on the receiver and four
    /// points of the sender (points behind the other patch's plane are not
    /// probed).
    fn probe(
        &self,
        occluders: &Occluders,
        receiver: usize,
        sender: usize,
        receiver_extent: &[DVec3],
        from: &[DVec3],
        stack: &mut Vec<usize>,
    ) -> PairVisibility {
        let r = &self.geometry[receiver];
        let s = &self.geometry[sender];
        if !occluders.may_block(&self.pair_space(receiver, sender, receiver_extent), stack) {
            return PairVisibility::Visible;
        }
        let to = four_points(&s.vertices);
        // Every receiver point with every sender point, stopping as soon
        // as one segment passes and another is blocked.
        let (mut passed, mut blocked) = (0, 0);
        for &x in from {
            for y in to {
                if r.normal.dot(y - x) <= 0.0 || s.normal.dot(x - y) <= 0.0 {
                    continue;
                }
                if occluders.blocked(x, y, receiver as u32, sender as u32, stack) {
                    blocked += 1;
                } else {
                    passed += 1;
                }
                if passed > 0 && blocked > 0 {
                    return PairVisibility::Partial;
                }
            }
        }
        match (passed, blocked) {
            (p, 0) if p > 0 => PairVisibility::Visible,
            (0, b) if b > 0 => PairVisibility::Hidden,
            _ => PairVisibility::Partial,
        }
    }
}

/// What [`CpuReferenceEngine::pair_factor`] keeps between the pairs of one
/// receiver: its exposed part and buffers.
struct PairScratch {
    exposed_part: Option<ExposedPart>,
    /// Refine partly hidden pairs whatever `CpuParams::refine_shadows`
    /// says (set for a row whose sum came out impossible).
    refine_shadows: bool,
    /// Take every pair as wholly visible (no occluders collected):
    /// [`CpuReferenceEngine::unoccluded_factors`].
    assume_visible: bool,
    /// A pair with more occluder candidates than this is not integrated:
    /// `too_many_occluders` is set and it gives 0
    /// ([`CpuReferenceEngine::factors_within`]).
    max_occluders: usize,
    too_many_occluders: bool,
    /// The sum of the refined pairs' error estimates so far.
    error: f64,
    clipped: Vec<DVec3>,
    stack: Vec<usize>,
    candidates: Vec<u32>,
    shadows: shadows::ShadowScratch,
}

impl Default for PairScratch {
    fn default() -> PairScratch {
        PairScratch {
            exposed_part: None,
            refine_shadows: false,
            assume_visible: false,
            max_occluders: usize::MAX,
            too_many_occluders: false,
            error: 0.0,
            clipped: Vec::new(),
            stack: Vec::new(),
            candidates: Vec::new(),
            shadows: shadows::ShadowScratch::default(),
        }
    }
}

/// How far above 1 a row may sum before it is taken as impossible and
/// computed again with its partly hidden pairs refined: well above the
/// unoccluded quadrature's error (5e-4 at most in closed rooms) and far
/// below the loaders' 1e-2.
pub const IMPOSSIBLE_ROW_SUM: f64 = 2e-3;

/// The exposed part of a receiving patch partly inside another closed
/// body (or pressed against a surface), from [`ExposureTest::pieces`]:
/// the exposed points of the default rule with the shares of the patch
/// they stand for (the centroids of the patch's 64 pieces, or of 256
/// where a piece's four are all hidden), and the pieces with all their
/// samples for the reference settings' refinement.
struct ExposedPart {
    points: Vec<DVec3>,
    weights: Vec<f64>,
    /// The pieces (a sixteenth of the patch each) exposed as a whole.
    whole: Vec<[DVec3; 3]>,
    /// The pieces the boundary may cross: sixteen samples each.
    sampled: Vec<([DVec3; 16], [bool; 16])>,
}

/// The mean of `f` over the exposed part with an estimate of its error:
/// each piece exposed as a whole by [`quadrature::refined_mean`] (every
/// piece checked against its children, two splits fewer than
/// `max_depth`: the pieces are two splits down), each piece the boundary
/// crosses by its sixteen samples, its error taken as the difference of
/// the mean over its exposed samples from the mean over those of the four
/// at its children's centroids. Every point's factors are those a sample of
/// [`mean_over_points`] would use, so rows close as they do there.
fn refined_over_part(
    part: &ExposedPart,
    thresholds: &Thresholds,
    max_depth: u8,
    tolerance: f64,
    distance: &mut impl FnMut(DVec3) -> f64,
    f: &mut impl FnMut(DVec3) -> f64,
) -> (f64, f64) {
    // The share of the patch these points stand for: not the default
    // rule's, which takes a boundary piece's four coarse samples.
    let open_samples: usize = part
        .sampled
        .iter()
        .map(|(_, exposed)| exposed.iter().filter(|&&o| o).count())
        .sum();
    let total_weight = part.whole.len() as f64 / 16.0 + open_samples as f64 / 256.0;
    if total_weight <= 0.0 {
        return (0.0, 0.0);
    }
    let (mut total, mut error) = (0.0, 0.0);
    for piece in &part.whole {
        let (mean, estimate) = quadrature::refined_mean(
            piece,
            thresholds,
            max_depth.saturating_sub(2),
            tolerance,
            quadrature::Check::EveryPiece,
            distance,
            f,
        );
        total += mean / 16.0;
        error += estimate / 16.0;
    }
    for (points, exposed) in &part.sampled {
        let values: Vec<f64> = points
            .iter()
            .zip(exposed)
            .map(|(&x, &open)| if open { f(x) } else { 0.0 })
            .collect();
        let open = exposed.iter().filter(|&&o| o).count();
        let fine = values.iter().sum::<f64>() / 256.0;
        total += fine;
        // The boundary's own uncertainty moves the exposed area, which
        // every pair of the row shares (closure does not see it); the
        // pair's error is how far the integrand's mean over the exposed
        // samples moves between the two resolutions.
        let coarse_open = exposed.iter().step_by(4).filter(|&&o| o).count();
        if coarse_open > 0 {
            let fine_mean = values.iter().sum::<f64>() / open as f64;
            let coarse_mean = values.iter().step_by(4).sum::<f64>() / coarse_open as f64;
            error += (fine_mean - coarse_mean).abs() * open as f64 / 256.0;
        } else {
            // No child's centroid is exposed: the whole contribution is
            // unresolved.
            error += fine;
        }
    }
    (total / total_weight, error / total_weight)
}

/// The mean of `f` over the exposed points of a partly hidden receiver:
/// a hidden part sees nothing and is seen by nothing, so a row is the
/// exposed part's, as the hemicube standing on the exposed part estimates
/// it. (Adaptive rules choose one to seven points by distance, and one
/// point inside or outside a body would count for the whole patch.)
fn mean_over_points(part: &ExposedPart, f: &mut impl FnMut(DVec3) -> f64) -> f64 {
    let total: f64 = part.weights.iter().sum();
    if total <= 0.0 {
        0.0
    } else {
        part.points
            .iter()
            .zip(&part.weights)
            .map(|(&x, &w)| w * f(x))
            .sum::<f64>()
            / total
    }
}

/// What the probes found for one pair.
enum PairVisibility {
    Visible,
    Hidden,
    Partial,
}

/// The centroids of the four midpoint children of a triangle: the
/// three-point rule's points and the centroid.
fn four_points(v: &[DVec3; 3]) -> [DVec3; 4] {
    let at = |a: f64, b: f64, c: f64| v[0] * a + v[1] * b + v[2] * c;
    [
        at(2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0),
        at(1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0),
        at(1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0),
        at(1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0),
    ]
}

/// The centroids of the sixteen grandchildren of a triangle (equal areas).
fn sixteen_points(v: &[DVec3; 3]) -> [DVec3; 16] {
    let mut points = [DVec3::ZERO; 16];
    for (c, child) in crate::mesh::split_triangle(*v).iter().enumerate() {
        for (g, grandchild) in crate::mesh::split_triangle(*child).iter().enumerate() {
            points[c * 4 + g] = (grandchild[0] + grandchild[1] + grandchild[2]) / 3.0;
        }
    }
    points
}

/// The fraction of the sender visible from `x`, over equal-area points of
/// the sender weighted by the point-to-point kernel cos cos / r^2.
#[allow(clippy::too_many_arguments)]
fn visible_fraction(
    occluders: &Occluders,
    x: DVec3,
    receiver_normal: DVec3,
    sender_normal: DVec3,
    sender_points: &[DVec3; 16],
    receiver: u32,
    sender: u32,
    stack: &mut Vec<usize>,
) -> f64 {
    let mut total = 0.0;
    let mut visible = 0.0;
    for &y in sender_points {
        let d = y - x;
        let r2 = d.length_squared();
        let weight = (receiver_normal.dot(d) * -sender_normal.dot(d)) / (r2 * r2);
        if weight <= 0.0 || !weight.is_finite() {
            continue;
        }
        total += weight;
        if !occluders.blocked(x, y, receiver, sender, stack) {
            visible += weight;
        }
    }
    if total > 0.0 {
        visible / total
    } else {
        0.0
    }
}

impl FormFactorEngine for CpuReferenceEngine {
    fn describe(&self) -> String {
        let visibility = if self.occluders.is_some() {
            "visibility by ray casting through a BVH"
        } else if self.convex_enclosure {
            "convex enclosure, visibility skipped"
        } else {
            "visibility not tested"
        };
        let sampling = match self.params.receiver {
            ReceiverSampling::Area if self.params.estimates_errors() => format!(
                "accuracy {}, uncertain pairs refined to {}{}",
                self.params.accuracy,
                if self.params.absolute_tolerance > 0.0 {
                    format!("{:e} on the factor", self.params.absolute_tolerance)
                } else {
                    format!("{:e} of the factor", self.params.tolerance)
                },
                if self.params == CpuParams::reference() {
                    " (reference settings)"
                } else {
                    ""
                }
            ),
            ReceiverSampling::Area => format!("accuracy {}", self.params.accuracy),
            ReceiverSampling::Centroid => "receivers sampled at their centroids".to_owned(),
        };
        format!(
            "cpu reference engine: {} patches, {}, {}, {} threads",
            self.mesh.patch_count(),
            visibility,
            sampling,
            rayon::current_num_threads()
        )
    }

    fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    fn compute_rows(
        &mut self,
        receivers: &[PatchId],
    ) -> Result<Vec<FormFactorRow>, FormFactorError> {
        self.check_receivers(receivers)?;
        Ok(receivers
            .par_iter()
            .map(|id| self.row(id.index()))
            .collect())
    }

    /// Every core takes the next receiver as soon as it is free, over the
    /// whole list, and the rows reach `sink` in order. (Chunks of a fixed
    /// size wait for their slowest row: on scenes where neighbouring
    /// patches are all slow, such as a ball sunk into a box, one core did
    /// the work while the other idled.) At most [`ROWS_AHEAD_PER_THREAD`]
    /// rows per thread wait for their turn.
    fn stream_rows(
        &mut self,
        receivers: &[PatchId],
        sink: &mut dyn FnMut(usize, FormFactorRow) -> ControlFlow<()>,
    ) -> Result<(), FormFactorError> {
        self.check_receivers(receivers)?;
        let threads = rayon::current_num_threads().clamp(1, receivers.len().max(1));
        let ahead = ROWS_AHEAD_PER_THREAD * threads;
        let next = AtomicUsize::new(0);
        let emitted = AtomicUsize::new(0);
        let stop = AtomicBool::new(false);
        let engine = &*self;
        std::thread::scope(|scope| {
            let (sender, finished) = mpsc::channel::<(usize, FormFactorRow)>();
            for _ in 0..threads {
                let sender = sender.clone();
                let (next, emitted, stop) = (&next, &emitted, &stop);
                scope.spawn(move || loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= receivers.len() {
                        break;
                    }
                    while k >= emitted.load(Ordering::Acquire) + ahead {
                        if stop.load(Ordering::Relaxed) {
                            return;
                        }
                        std::thread::sleep(std::time::Duration::from_micros(200));
                    }
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    let row = engine.row(receivers[k].index());
                    if sender.send((k, row)).is_err() {
                        return;
                    }
                });
            }
            drop(sender);
            let mut waiting: BTreeMap<usize, FormFactorRow> = BTreeMap::new();
            let mut turn = 0;
            for (k, row) in finished {
                waiting.insert(k, row);
                while let Some(row) = waiting.remove(&turn) {
                    if sink(turn, row).is_break() {
                        stop.store(true, Ordering::Relaxed);
                        return;
                    }
                    turn += 1;
                    emitted.store(turn, Ordering::Release);
                }
            }
        });
        Ok(())
    }
}

/// The most triangles that may come between a pair for its visibility to
/// be found exactly at every point without probing first. Past it the pair
/// is probed with sixteen segments, and only a pair whose probes disagree
/// is clipped exactly: probes that all pass can miss a small occluder, but
/// exact clipping for every pair made room3 (a teapot of 3520 triangles)
/// seven times slower.
const EXACT_WITHOUT_PROBES: usize = 96;

/// Rows per thread that [`CpuReferenceEngine`]'s stream may compute ahead of
/// the one the sink waits for.
const ROWS_AHEAD_PER_THREAD: usize = 64;

impl CpuReferenceEngine {
    /// The exposed part of a receiver partly inside another body, `None`
    /// for one wholly exposed.
    fn exposed_part(&self, receiver: usize) -> Option<ExposedPart> {
        let r = &self.geometry[receiver];
        if r.exposed_fraction >= 1.0 || self.params.receiver == ReceiverSampling::Centroid {
            return None;
        }
        let test = self.exposure_test.as_ref()?;
        let patch = &self.mesh.patches()[receiver];
        let mut part = ExposedPart {
            points: Vec::new(),
            weights: Vec::new(),
            whole: Vec::new(),
            sampled: Vec::new(),
        };
        for piece in test.pieces(patch, &mut ExposureScratch::default()) {
            match piece {
                PieceExposure::Whole { piece, exposed } => {
                    if exposed {
                        part.whole.push(piece);
                        for g in crate::mesh::split_triangle(piece) {
                            part.points.push((g[0] + g[1] + g[2]) / 3.0);
                            part.weights.push(1.0 / 64.0);
                        }
                    }
                }
                PieceExposure::Sampled {
                    points, exposed, ..
                } => {
                    // The default rule takes the four samples at the
                    // children's centroids (64 points a patch, as many
                    // as before the boundary was resolved finer: each
                    // point of a partly hidden pair clips shadows), all
                    // sixteen only where none of the four is exposed.
                    let (step, weight) = if [0, 4, 8, 12].iter().any(|&k| exposed[k]) {
                        (4, 1.0 / 64.0)
                    } else {
                        (1, 1.0 / 256.0)
                    };
                    for (&point, &open) in points.iter().zip(&exposed).step_by(step) {
                        if open {
                            part.points.push(point);
                            part.weights.push(weight);
                        }
                    }
                    if exposed.iter().any(|&open| open) {
                        part.sampled.push((*points, exposed));
                    }
                }
            }
        }
        Some(part)
    }

    /// The space between the receiver (its points `receiver_extent`) and
    /// the sender, where an occluder of the pair must lie.
    fn pair_space(&self, receiver: usize, sender: usize, receiver_extent: &[DVec3]) -> PairSpace {
        let (r, s) = (&self.geometry[receiver], &self.geometry[sender]);
        let (lo, hi) = receiver_extent
            .iter()
            .chain(&s.vertices)
            .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        PairSpace {
            lo,
            hi,
            planes: [(r.normal, r.vertices[0]), (s.normal, s.vertices[0])],
            pair: [receiver as u32, sender as u32],
            tol: self.tolerance,
        }
    }

    /// Checks the parameters and that every receiver exists.
    fn check_receivers(&self, receivers: &[PatchId]) -> Result<(), FormFactorError> {
        self.params.validate()?;
        let count = self.geometry.len();
        if let Some(bad) = receivers.iter().find(|id| id.index() >= count) {
            return Err(FormFactorError::NoSuchPatch {
                patch: bad.0,
                patches: count,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formfactor::analytic::point_to_polygon;
    use crate::mesh::divide;
    use crate::scene::shapes::{parallel_squares, quad};
    use crate::scene::{Entity, Material, Scene, Triangle};

    #[test]
    fn the_refined_exposed_part_weighs_the_samples_it_integrates() {
        // One piece exposed whole, one the boundary crosses: its four
        // coarse samples exposed (the default rule weighs them 1/64 each)
        // but only half of its sixteen (the refinement's 1/256 each). A
        // constant integrand must come out as itself either way.
        let piece = [DVec3::ZERO, DVec3::X, DVec3::Y];
        let points = crate::mesh::exposure::pieces(piece).map(|g| (g[0] + g[1] + g[2]) / 3.0);
        let exposed: [bool; 16] = std::array::from_fn(|k| k % 4 == 0 || k % 4 == 1);
        assert_eq!(exposed.iter().filter(|&&o| o).count(), 8);
        let part = ExposedPart {
            points: vec![DVec3::ZERO; 8],
            weights: vec![1.0 / 64.0; 8],
            whole: vec![piece],
            sampled: vec![(points, exposed)],
        };
        let thresholds = CpuParams::default().thresholds();
        let mut distance = |_: DVec3| 1e3;
        let (mean, error) =
            refined_over_part(&part, &thresholds, 4, 1e-7, &mut distance, &mut |_| 0.25);
        assert!((mean - 0.25).abs() < 1e-15, "mean {mean}");
        assert!(error.abs() < 1e-15, "error {error}");
        assert!((mean_over_points(&part, &mut |_| 0.25) - 0.25).abs() < 1e-15);
    }

    fn centroid_params(visibility: Visibility) -> CpuParams {
        CpuParams {
            receiver: ReceiverSampling::Centroid,
            visibility,
            ..CpuParams::default()
        }
    }

    fn rows(mesh: &Arc<Mesh>, params: CpuParams, receivers: &[PatchId]) -> Vec<FormFactorRow> {
        CpuReferenceEngine::new(mesh.clone(), params)
            .compute_rows(receivers)
            .expect("rows")
    }

    fn factor(row: &FormFactorRow, sender: u32) -> Option<f64> {
        row.senders
            .iter()
            .position(|&s| s == sender)
            .map(|k| row.factors[k] as f64)
    }

    fn relative(got: f64, expected: f64) -> f64 {
        (got - expected).abs() / expected.abs()
    }

    #[test]
    fn centroid_sampling_is_the_point_factor_at_the_centroid() {
        // Undivided unit squares one apart: two patches each, large against
        // their distance, so the mean over the receiver and the value at
        // its centroid differ clearly.
        let mesh = Arc::new(
            divide(
                &parallel_squares(1.0, 1.0, Material::default()),
                f64::INFINITY,
            )
            .unwrap(),
        );
        assert_eq!(mesh.patch_count(), 4);
        let receivers = [PatchId(0), PatchId(1)];
        let centroid = rows(&mesh, centroid_params(Visibility::Auto), &receivers);
        let traced = rows(&mesh, centroid_params(Visibility::Always), &receivers);
        let area = rows(&mesh, CpuParams::default(), &receivers);
        assert_eq!(centroid, traced, "unblocked rays change nothing");
        for (i, row) in centroid.iter().enumerate() {
            let r = &mesh.patches()[i];
            assert_eq!(row.senders, vec![2, 3]);
            for j in [2u32, 3] {
                let expected =
                    point_to_polygon(r.centroid, r.normal, &mesh.patches()[j as usize].vertices);
                let got = factor(row, j).unwrap();
                assert!(
                    relative(got, expected) < 1e-6,
                    "F{i}{j}: {got} vs {expected}"
                );
                let mean = factor(&area[i], j).unwrap();
                assert!(relative(mean, got) > 1e-2, "area {mean} vs centroid {got}");
            }
        }
        let engine = CpuReferenceEngine::new(mesh.clone(), centroid_params(Visibility::Auto));
        assert!(
            engine.describe().contains("centroid"),
            "{}",
            engine.describe()
        );
        assert_eq!(engine.params().receiver, ReceiverSampling::Centroid);
        assert_eq!(CpuParams::default().receiver, ReceiverSampling::Area);
    }

    fn square(name: &str, z: f64, lo: f64, hi: f64, facing_up: bool) -> Entity {
        let p = |x: f64, y: f64| DVec3::new(x, y, z);
        let (a, b, c, d) = (p(lo, lo), p(hi, lo), p(hi, hi), p(lo, hi));
        let triangles = if facing_up {
            quad(a, b, c, d, Material::default())
        } else {
            quad(a, d, c, b, Material::default())
        };
        Entity {
            name: name.to_owned(),
            triangles: triangles.to_vec(),
        }
    }

    #[test]
    fn centroid_sampling_hides_what_the_centroid_cannot_see() {
        // A unit square receiving from a parallel one at distance 1, with
        // a square of side 0.2 halfway between. From a point c of the
        // floor the occluder's shadow on the top square is the occluder
        // scaled by 2 about c: [0.8 - c, 1.2 - c] on each axis.
        let scene = Scene {
            entities: vec![
                square("bottom", 0.0, 0.0, 1.0, true),
                square("top", 1.0, 0.0, 1.0, false),
                square("occluder", 0.5, 0.4, 0.6, false),
            ],
            ..Scene::default()
        };
        let mesh = Arc::new(divide(&scene, 1.0001 / 128.0).unwrap());
        let top = mesh.entity_patch_ranges()[1].clone();
        let occluder = mesh.entity_patch_ranges()[2].clone();
        assert_eq!(top.len(), 128);
        let target = DVec3::new(0.45, 0.55, 0.0);
        let receiver = mesh.entity_patch_ranges()[0]
            .clone()
            .min_by(|&a, &b| {
                let d = |i: u32| (mesh.patches()[i as usize].centroid - target).length();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let r = &mesh.patches()[receiver as usize];
        let c = r.centroid;
        let engine = CpuReferenceEngine::new(mesh.clone(), centroid_params(Visibility::Auto));
        assert!(engine.casts_rays());
        let row = &rows(
            &mesh,
            centroid_params(Visibility::Auto),
            &[PatchId(receiver)],
        )[0];
        let (lo_x, hi_x) = (0.8 - c.x, 1.2 - c.x);
        let (lo_y, hi_y) = (0.8 - c.y, 1.2 - c.y);
        let shadow = [
            DVec3::new(lo_x, lo_y, 1.0),
            DVec3::new(hi_x, lo_y, 1.0),
            DVec3::new(hi_x, hi_y, 1.0),
            DVec3::new(lo_x, hi_y, 1.0),
        ];
        let (mut hidden, mut clear, mut total) = (0, 0, 0.0);
        for j in top.clone() {
            let v = mesh.patches()[j as usize].vertices;
            let got = factor(row, j);
            total += got.unwrap_or(0.0);
            let inside = |p: DVec3| p.x > lo_x && p.x < hi_x && p.y > lo_y && p.y < hi_y;
            let (min, max) = (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
            if v.iter().all(|&p| inside(p)) {
                hidden += 1;
                assert_eq!(got, None, "patch {j} lies in the shadow");
            } else if max.x <= lo_x || min.x >= hi_x || max.y <= lo_y || min.y >= hi_y {
                clear += 1;
                let expected = point_to_polygon(c, r.normal, &v);
                let got = got.expect("a clear patch is seen");
                assert!(
                    relative(got, expected) < 1e-5,
                    "patch {j}: {got} vs {expected}"
                );
            }
        }
        assert!(hidden >= 4 && clear >= 64, "{hidden} hidden, {clear} clear");
        // Patches the shadow's edge crosses are resolved to sixteenths.
        let square_factor = point_to_polygon(
            c,
            r.normal,
            &[
                DVec3::new(0.0, 0.0, 1.0),
                DVec3::new(1.0, 0.0, 1.0),
                DVec3::new(1.0, 1.0, 1.0),
                DVec3::new(0.0, 1.0, 1.0),
            ],
        );
        let shadow_factor = point_to_polygon(c, r.normal, &shadow);
        let expected = square_factor - shadow_factor;
        eprintln!(
            "{hidden} hidden, {clear} clear; top seen {total:.6}, exact {expected:.6}, \
             error {:.2}% of the shadow's {shadow_factor:.6}",
            100.0 * (total - expected).abs() / shadow_factor
        );
        assert!(
            (total - expected).abs() < 0.03 * shadow_factor,
            "top seen {total}, exact {expected} (shadow {shadow_factor})"
        );
        // The occluder itself is in full view of the centroid.
        for j in occluder {
            let expected = point_to_polygon(c, r.normal, &mesh.patches()[j as usize].vertices);
            let got = factor(row, j).expect("the occluder is seen");
            assert!(
                relative(got, expected) < 1e-5,
                "occluder patch {j}: {got} vs {expected}"
            );
        }
    }

    #[test]
    fn centroid_sampling_of_a_receiver_straddling_the_senders_plane() {
        // Two floor triangles (z = 0, facing up) that cross the plane y = 0
        // of a wall facing +y which reaches below the floor (z from -0.5
        // to 1, so it is clipped to the floor's half space). The first
        // triangle's centroid lies in front of the wall, the second's
        // behind it: it sees the wall's back, though part of its area is
        // in front.
        let material = Material::default();
        let p = DVec3::new;
        let front = Triangle {
            vertices: [p(0.0, -0.2, 0.0), p(1.0, -0.2, 0.0), p(0.5, 0.9, 0.0)],
            material,
        };
        let behind = Triangle {
            vertices: [p(0.0, 0.2, 0.0), p(0.5, -0.9, 0.0), p(1.0, 0.2, 0.0)],
            material,
        };
        let wall = [
            p(0.0, 0.0, -0.5),
            p(0.0, 0.0, 1.0),
            p(1.0, 0.0, 1.0),
            p(1.0, 0.0, -0.5),
        ];
        let scene = Scene {
            entities: vec![
                Entity {
                    name: "floor".to_owned(),
                    triangles: vec![front, behind],
                },
                Entity {
                    name: "wall".to_owned(),
                    triangles: quad(wall[0], wall[1], wall[2], wall[3], material).to_vec(),
                },
            ],
            ..Scene::default()
        };
        let mesh = Arc::new(divide(&scene, f64::INFINITY).unwrap());
        assert!(mesh.patches()[0].normal.z > 0.0 && mesh.patches()[1].normal.z > 0.0);
        assert!(mesh.patches()[2].normal.y > 0.0 && mesh.patches()[3].normal.y > 0.0);
        let receivers = [PatchId(0), PatchId(1)];
        let centroid = rows(&mesh, centroid_params(Visibility::Auto), &receivers);
        let area = rows(&mesh, CpuParams::default(), &receivers);
        let c = mesh.patches()[0].centroid;
        assert!(c.y > 0.0 && mesh.patches()[1].centroid.y < 0.0);
        for j in [2u32, 3] {
            let expected = point_to_polygon(c, DVec3::Z, &mesh.patches()[j as usize].vertices);
            let got = factor(&centroid[0], j).expect("the wall is seen");
            assert!(relative(got, expected) < 1e-5, "F0{j}: {got} vs {expected}");
        }
        let whole = point_to_polygon(c, DVec3::Z, &wall);
        assert!(relative(centroid[0].sum(), whole) < 1e-5);
        assert!(centroid[1].senders.is_empty(), "{:?}", centroid[1]);
        assert!(
            area[1].sum() > 1e-3,
            "the front part of the second triangle sees the wall"
        );
    }
}

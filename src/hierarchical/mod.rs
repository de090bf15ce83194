//! Hierarchical radiosity with clustering: the matrix method's partner for
//! scenes whose full form-factor matrix would not fit.
//!
//! The matrix method stores a factor for every visible pair of patches.
//! Here light moves along *links* between nodes of a hierarchy instead
//! (Hanrahan, Salzman and Aupperle 1991): below every source triangle the
//! quadtree of its midpoint splits down to the mesh's patches, above the
//! source triangles a bounding-volume hierarchy of clusters (Smits, Arvo
//! and Greenberg 1994; Sillion 1995), so that the initial linking is one
//! self-link on the root that refines in O(n log n) ([`tree`]). A link is
//! kept as coarse as its error bound times the light it carries allows
//! ([`links`]). The solve is Jacobi over the links with push-pull: every
//! node gathers B_q G / A_p through its links, the gathered irradiance is
//! pushed down to the leaves (the mesh's patches), B = E + rho H there, and
//! radiosity is pulled up as area means. Refinement with the current
//! radiosity and the solve alternate until no link is split.
//!
//! Exposure is honoured as in the matrix method: a leaf's area (for its
//! couplings, its gathering and the means pulled up) is its exposed area
//! (`RadiositySystem::area`), a node's the sum of its leaves', a partly
//! hidden leaf is sampled on its exposed part, and a hidden leaf takes no
//! part (no links, B = 0).
//!
//! Each link within its power bound is not enough for the leaves: a leaf
//! takes its ancestors' factors as they are, and hundreds of coarse links
//! above it, each within its bound, can misallocate the same way (10% of a
//! cube furnace leaf's total). So after each refinement the factor check
//! adds up, per leaf, what the links above it misallocate to it (signed,
//! from point factors at an element's children, the children's own
//! far-field couplings at a cluster's) and where that
//! passes [`HierarchicalParams::factor_tolerance`] marks the ancestor that
//! contributes most, whose worst links the next round splits.
//!
//! In a closed scene each leaf's total factor (the sum of its links' and
//! its ancestors' factors) should be 1; where it is within
//! [`HierarchicalParams::close_tolerance`] of 1 the gathered light is
//! divided by it, the hierarchical form of the matrix method's closed rows,
//! so that a furnace gives E / (1 - rho) exactly. Couplings are symmetric,
//! so the energy balance holds up to that closing.
//!
//! The output is one radiosity per mesh patch, so the pipeline writes it
//! with the matrix method's writer. A link budget (or a memory budget,
//! turned into links) stops refinement early: the answer is coarser and
//! [`HierarchicalInfo::budget_hit`] says so.

mod links;
mod tree;

pub use tree::NodeId;

use crate::formfactor::cpu::is_convex_enclosure;
use crate::mesh::occluders::Occluders;
use crate::mesh::Mesh;
use crate::scene::Rgb;
use crate::solve::RadiositySystem;
use links::{Budget, Deviations, Link, Linker, Oracle, BYTES_PER_LINK};
use rayon::prelude::*;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use tree::{Hierarchy, NO_PATCH};

/// Settings of the hierarchical solver.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct HierarchicalParams {
    /// A link is split while its error bound times the light it carries
    /// into reflecting surfaces exceeds this fraction of the emitted power
    /// (brightest channel). Smaller: more links, a finer answer.
    pub refine_epsilon: f64,
    /// Each solve stops when max |B_new - B_old| / max E over the leaves
    /// is at most this.
    pub tolerance: f64,
    /// The most Jacobi sweeps in all rounds together.
    pub max_iterations: usize,
    /// The most refine-solve rounds.
    pub max_rounds: usize,
    /// Clusters above the source triangles (else every pair of source
    /// triangles is linked first: O(n^2)).
    pub clustering: bool,
    /// The most links refinement may make.
    pub link_budget: Option<usize>,
    /// The most bytes the hierarchy and its links may take; refinement
    /// stops at the link count that fits.
    pub memory_budget_bytes: Option<usize>,
    /// Close the leaves' factors of a closed scene whose total is within
    /// this of 1 (`None`: never).
    pub close_tolerance: Option<f64>,
    /// The factor check: where what the coarse links above a leaf
    /// misallocate to its total factor (estimated one level down: point
    /// factors at an element's children, a cluster's children's own
    /// far-field couplings)
    /// adds up to more than this, the next round splits the worst links of
    /// the ancestor that contributes most, whatever light they carry
    /// (`None`: the power oracle alone, fewer links). An estimate, not a
    /// bound: the cube furnace's worst leaf total ends 3.8% off at 0.04.
    pub factor_tolerance: Option<f64>,
}

impl Default for HierarchicalParams {
    fn default() -> HierarchicalParams {
        HierarchicalParams {
            refine_epsilon: 1e-4,
            tolerance: 1e-6,
            max_iterations: 100_000,
            max_rounds: 8,
            clustering: true,
            link_budget: None,
            memory_budget_bytes: None,
            close_tolerance: Some(0.05),
            factor_tolerance: Some(0.04),
        }
    }
}

with_setters!(HierarchicalParams {
    with_refine_epsilon => refine_epsilon: f64,
    with_tolerance => tolerance: f64,
    with_max_iterations => max_iterations: usize,
    with_max_rounds => max_rounds: usize,
    with_clustering => clustering: bool,
    with_link_budget => link_budget: Option<usize>,
    with_memory_budget_bytes => memory_budget_bytes: Option<usize>,
    with_close_tolerance => close_tolerance: Option<f64>,
    with_factor_tolerance => factor_tolerance: Option<f64>,
});

impl HierarchicalParams {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), HierarchicalError> {
        let bad = |name, value, expected| {
            Err(HierarchicalError::InvalidParameter {
                name,
                value,
                expected,
            })
        };
        let positive = "positive and finite";
        if !(self.refine_epsilon.is_finite() && self.refine_epsilon > 0.0) {
            return bad("refine epsilon", self.refine_epsilon, positive);
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad("tolerance", self.tolerance, positive);
        }
        if self.max_rounds == 0 {
            return bad("max rounds", 0.0, "at least 1");
        }
        if let Some(t) = self.close_tolerance {
            if !(t.is_finite() && t >= 0.0) {
                return bad("close tolerance", t, "finite and >= 0");
            }
        }
        if let Some(t) = self.factor_tolerance {
            if !(t.is_finite() && t > 0.0) {
                return bad("factor tolerance", t, positive);
            }
        }
        Ok(())
    }
}

/// What went wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum HierarchicalError {
    /// A parameter is out of range.
    #[error("hierarchical radiosity: {name} must be {expected}, got {value}")]
    InvalidParameter {
        /// The parameter, in words.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The range it must lie in, in words.
        expected: &'static str,
    },
    /// The system's arrays do not match the mesh.
    #[error("hierarchical radiosity: the system has {system} patches, the mesh {mesh}")]
    Mismatch {
        /// Patches of the system.
        system: usize,
        /// Patches of the mesh.
        mesh: usize,
    },
    /// The solve produced a value that is not a finite number.
    #[error("hierarchical radiosity: patch {patch} came out non-finite ({value})")]
    NonFinite {
        /// The patch.
        patch: usize,
        /// Its value.
        value: f64,
    },
}

/// How the hierarchical solve went.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct HierarchicalInfo {
    /// Links at the end.
    pub links: usize,
    /// Element nodes of the hierarchy (every source triangle's quadtree to
    /// the mesh's depth).
    pub elements: usize,
    /// Cluster nodes.
    pub clusters: usize,
    /// Elements and clusters that carry at least one link.
    pub linked_nodes: usize,
    /// Links split, in all rounds.
    pub refinements: usize,
    /// Links estimated, in all rounds.
    pub evaluations: usize,
    /// Refine-solve rounds done.
    pub rounds: usize,
    /// Jacobi sweeps done, in all rounds.
    pub iterations: usize,
    /// The last sweep's max |B_new - B_old| / max E.
    pub residual: f64,
    /// True when the last solve met the tolerance.
    pub converged: bool,
    /// True when the last refinement split nothing: the links are as fine
    /// as the oracle asks (false after `max_rounds`, a budget or a stop).
    pub settled: bool,
    /// Why refinement stopped early, when a budget stopped it.
    pub budget_hit: Option<String>,
    /// Peak bytes of the hierarchy, the links and the solve's arrays.
    pub memory_bytes: usize,
    /// Largest |1 - total factor| over the leaves.
    pub closure_error: f64,
    /// Leaves whose factors were closed.
    pub closed_leaves: usize,
    /// Time spent refining (estimating links included).
    pub refine_time: Duration,
    /// Time spent in the Jacobi sweeps.
    pub solve_time: Duration,
    /// Wall time of the whole solve.
    pub time: Duration,
}

/// One sweep, as the progress hook sees it.
#[derive(Clone, Copy, Debug)]
#[non_exhaustive]
pub struct Sweep<'a> {
    /// Refine-solve round, from 0.
    pub round: usize,
    /// Sweeps done in all rounds.
    pub iteration: usize,
    /// max |B_new - B_old| / max E.
    pub residual: f64,
    /// Links in this round.
    pub links: usize,
    /// Time since the solve started.
    pub elapsed: Duration,
    /// B per mesh patch.
    pub radiosity: &'a [Rgb],
}

/// Radiosity per mesh patch, the power balance, and how it went.
#[derive(Clone, Debug)]
#[non_exhaustive]
pub struct HierarchicalSolution {
    /// B per mesh patch.
    pub radiosity: Vec<Rgb>,
    /// sum A E over the patches.
    pub emitted: Rgb,
    /// sum A (1 - rho) H over the patches (H: gathered, closed where closed).
    pub absorbed: Rgb,
    /// sum A B (1 - total factor), where the total is below 1.
    pub escaped: Rgb,
    /// The report.
    pub info: HierarchicalInfo,
}

/// Solves `system` (one entry per patch of `mesh`) hierarchically.
/// `closed`: the scene is a closed enclosure (its leaves may be closed).
/// `progress` sees every sweep and may stop the solve.
pub fn solve(
    mesh: &Mesh,
    system: &RadiositySystem,
    closed: bool,
    params: &HierarchicalParams,
    progress: &mut dyn FnMut(&Sweep) -> ControlFlow<()>,
) -> Result<HierarchicalSolution, HierarchicalError> {
    params.validate()?;
    if system.patch_count() != mesh.patch_count() {
        return Err(HierarchicalError::Mismatch {
            system: system.patch_count(),
            mesh: mesh.patch_count(),
        });
    }
    let start = Instant::now();
    let mut hierarchy = Hierarchy::new(mesh, params.clustering);
    // Leaves take the system's values (a hidden patch neither emits nor
    // reflects there).
    for node in &mut hierarchy.nodes {
        if node.patch != NO_PATCH {
            node.emission = system.emission[node.patch as usize];
            node.reflectivity = system.reflectivity[node.patch as usize];
        }
    }
    let (lo, hi) = mesh.bounding_box();
    let extent = if mesh.patches().is_empty() {
        1.0
    } else {
        (hi - lo).max_element().max(f64::MIN_POSITIVE)
    };
    let tolerance = 1e-9 * extent;
    let occluders = (!is_convex_enclosure(mesh, tolerance))
        .then(|| Occluders::new(mesh.sources().iter().map(|s| s.vertices).collect(), extent));
    let linker = Linker {
        hierarchy: &hierarchy,
        occluders,
        tolerance,
        refinements: AtomicUsize::new(0),
        evaluations: AtomicUsize::new(0),
    };
    let mut state = State::new(&hierarchy, system);
    let emitted = system.emitted_power();
    let threshold = params.refine_epsilon * emitted.max_channel().max(f64::MIN_POSITIVE);
    let solve_bytes = state.bytes();
    let mut link_limit = params.link_budget.unwrap_or(usize::MAX);
    let mut limit_reason = params
        .link_budget
        .map(|b| format!("the link budget of {b}"));
    if let Some(bytes) = params.memory_budget_bytes {
        let fixed = hierarchy.bytes() + solve_bytes;
        let fit = bytes.saturating_sub(fixed) / BYTES_PER_LINK;
        if fit < link_limit {
            link_limit = fit;
            limit_reason = Some(format!(
                "the memory budget of {} ({} links)",
                crate::units::human_bytes(bytes as f64),
                fit
            ));
        }
    }
    let budget = Budget {
        count: AtomicUsize::new(0),
        limit: link_limit,
        hit: AtomicBool::new(false),
    };
    let mut info = HierarchicalInfo {
        links: 0,
        elements: hierarchy.element_count,
        clusters: hierarchy.cluster_count,
        linked_nodes: 0,
        refinements: 0,
        evaluations: 0,
        rounds: 0,
        iterations: 0,
        residual: f64::INFINITY,
        converged: false,
        settled: false,
        budget_hit: None,
        memory_bytes: 0,
        closure_error: 0.0,
        closed_leaves: 0,
        refine_time: Duration::ZERO,
        solve_time: Duration::ZERO,
        time: Duration::ZERO,
    };
    let refine_start = Instant::now();
    let mut links: Vec<Link> = if params.clustering && hierarchy.roots.len() == 1 {
        let root = hierarchy.roots[0];
        vec![Link {
            p: root,
            q: root,
            coupling: 0.0,
            error: f32::MAX,
        }]
    } else {
        linker.all_pairs(&hierarchy.roots)
    };
    budget.count.store(links.len(), Ordering::Relaxed);
    info.refine_time += refine_start.elapsed();
    let mut stopped = false;
    let mut peak = 0usize;
    // The patches of degenerate source triangles have no node: they keep
    // their emission.
    let mut patch_radiosity = system.emission.clone();
    let mut cut = vec![f32::INFINITY; hierarchy.nodes.len()];
    let mut marked = 0;
    for round in 0..params.max_rounds {
        let refine_start = Instant::now();
        let before = linker.refinements.load(Ordering::Relaxed);
        let oracle = Oracle {
            b_max: &state.b_max,
            threshold,
            cut: &cut,
        };
        let refined = linker.refine_all(&links, &oracle, &budget);
        let split = linker.refinements.load(Ordering::Relaxed) - before;
        peak = peak.max((links.capacity() + refined.capacity()) * std::mem::size_of::<Link>());
        links = refined;
        budget.count.store(links.len(), Ordering::Relaxed);
        let adjacency = Adjacency::new(&hierarchy, &links);
        peak = peak.max(links.capacity() * std::mem::size_of::<Link>() + adjacency.bytes());
        state.close(
            &hierarchy,
            &adjacency,
            closed.then_some(params.close_tolerance).flatten(),
        );
        let used_marks = marked;
        marked = match params.factor_tolerance {
            Some(t) => {
                let deviations = linker.child_deviations(&links);
                mark_loose_leaves(&hierarchy, &links, &deviations, t, &mut cut)
            }
            None => 0,
        };
        info.refine_time += refine_start.elapsed();
        if round > 0 && split == 0 && marked > 0 && used_marks == 0 {
            // Only the new factor marks ask for more (the light did not
            // change): refine again at once, without a solve.
            continue;
        }
        info.rounds = round + 1;
        if round > 0 && split == 0 {
            info.settled = true;
            break;
        }
        let solve_start = Instant::now();
        let mut met = false;
        while info.iterations < params.max_iterations {
            let residual = state.sweep(&hierarchy, &adjacency);
            info.iterations += 1;
            info.residual = residual;
            state.leaf_radiosity(&hierarchy, &mut patch_radiosity);
            let sweep = Sweep {
                round,
                iteration: info.iterations,
                residual,
                links: links.len(),
                elapsed: start.elapsed(),
                radiosity: &patch_radiosity,
            };
            if progress(&sweep).is_break() {
                stopped = true;
                break;
            }
            if residual <= params.tolerance {
                met = true;
                break;
            }
        }
        info.solve_time += solve_start.elapsed();
        info.converged = met;
        if stopped || !met {
            break;
        }
        if budget.hit.load(Ordering::Relaxed) && split == 0 {
            break;
        }
    }
    if budget.hit.load(Ordering::Relaxed) {
        info.budget_hit = Some(format!(
            "refinement stopped at {} (the answer is coarser than asked)",
            limit_reason.unwrap_or_else(|| "the link budget".into())
        ));
    }
    info.links = links.len();
    info.refinements = linker.refinements.load(Ordering::Relaxed);
    info.evaluations = linker.evaluations.load(Ordering::Relaxed);
    info.memory_bytes = hierarchy.bytes() + solve_bytes + peak;
    info.closure_error = state.closure_error;
    info.closed_leaves = state.closed_leaves;
    let mut linked = vec![false; hierarchy.nodes.len()];
    for l in &links {
        linked[l.p as usize] = true;
        linked[l.q as usize] = true;
    }
    info.linked_nodes = linked.iter().filter(|&&x| x).count();
    state.leaf_radiosity(&hierarchy, &mut patch_radiosity);
    for (i, b) in patch_radiosity.iter().enumerate() {
        if let Some(&value) = b.0.iter().find(|v| !v.is_finite()) {
            return Err(HierarchicalError::NonFinite { patch: i, value });
        }
    }
    let (absorbed, escaped) = state.balance(&hierarchy);
    info.time = start.elapsed();
    Ok(HierarchicalSolution {
        radiosity: patch_radiosity,
        emitted,
        absorbed,
        escaped,
        info,
    })
}

/// Sets in `cut` (infinite first) the misallocation above which the next
/// round splits a node's links. Per leaf, the misallocation of the coarse
/// links above it: the signed deviation of its share from each ancestor's
/// (`Linker::child_deviations`: point factors below an element, the
/// children's own far-field couplings below a cluster), plus the bounds
/// (as factors, bound / area) of the cluster links whose children have no
/// estimate (their spheres meet the other side's). Where that passes `tolerance`, the ancestor contributing
/// most is marked, if its part is at least a tenth of `tolerance`: its
/// links that misallocate more than an even share of half the tolerance
/// are split. (The
/// leaf's own links cannot be split and misallocate nothing.) Returns the
/// number of nodes marked.
fn mark_loose_leaves(
    h: &Hierarchy,
    links: &[Link],
    deviations: &Deviations,
    tolerance: f64,
    cut: &mut [f32],
) -> usize {
    let n = h.nodes.len();
    let mut count = vec![0u32; n];
    for l in links {
        for r in [l.p, l.q] {
            count[r as usize] += 1;
        }
    }
    // Per node: the signed and unsigned misallocation from above, and the
    // ancestor with the largest part with its part.
    let mut signed = vec![0.0f64; n];
    let mut unsigned = vec![0.0f64; n];
    let mut worst = vec![(u32::MAX, 0.0f64); n];
    cut.iter_mut().for_each(|c| *c = f32::INFINITY);
    let mut marked = 0;
    for &m in &h.preorder {
        let m = m as usize;
        let parent = h.parent[m];
        if parent == u32::MAX {
            continue;
        }
        let p = parent as usize;
        let (mut s, mut u, mut best) = (signed[p], unsigned[p], worst[p]);
        let k = h.children(parent).iter().position(|&c| c as usize == m);
        let d = k.map_or(0.0, |k| deviations.signed[p][k]);
        s += d;
        u += deviations.unsigned[p];
        let part = d.abs() + deviations.unsigned[p];
        if part > best.1 {
            best = (parent, part);
        }
        (signed[m], unsigned[m], worst[m]) = (s, u, best);
        if h.nodes[m].child_count == 0
            && h.nodes[m].area > 0.0
            && s.abs() + u > tolerance
            && best.0 != u32::MAX
            && best.1 >= 0.1 * tolerance
            && cut[best.0 as usize].is_infinite()
        {
            // Splitting every link that misallocates more than an even
            // share of half the tolerance leaves at most half of it here.
            let links_here = count[best.0 as usize].max(1) as f64;
            cut[best.0 as usize] = (0.5 * tolerance / links_here) as f32;
            marked += 1;
        }
    }
    marked
}

/// The links as directed entries per receiving node: (sender, G / A_receiver).
struct Adjacency {
    start: Vec<u32>,
    entries: Vec<(u32, f32)>,
}

impl Adjacency {
    fn new(h: &Hierarchy, links: &[Link]) -> Adjacency {
        let n = h.nodes.len();
        let mut count = vec![0u32; n + 1];
        for l in links {
            count[l.p as usize + 1] += 1;
            count[l.q as usize + 1] += 1;
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let start = count.clone();
        let mut next = count;
        let mut entries = vec![(0u32, 0f32); 2 * links.len()];
        for l in links {
            let g = l.coupling as f64;
            for (r, s) in [(l.p, l.q), (l.q, l.p)] {
                let k = next[r as usize] as usize;
                next[r as usize] += 1;
                entries[k] = (s, (g / h.nodes[r as usize].area) as f32);
            }
        }
        Adjacency { start, entries }
    }

    fn row(&self, n: usize) -> &[(u32, f32)] {
        &self.entries[self.start[n] as usize..self.start[n + 1] as usize]
    }

    fn bytes(&self) -> usize {
        self.start.capacity() * 4 + self.entries.capacity() * 8
    }
}

/// Radiosity and gathered light per node, and each leaf's closing.
struct State {
    /// B per node (leaves: E + rho H; others: area means).
    b: Vec<Rgb>,
    /// The largest B below each node (the oracle's).
    b_max: Vec<Rgb>,
    /// Gathered through the node's own links this sweep.
    gathered: Vec<Rgb>,
    /// Pushed from the ancestors plus gathered (leaves: their H).
    pushed: Vec<Rgb>,
    /// Per leaf: what its gathered light is divided by (1 unless closed).
    divisor: Vec<f64>,
    /// Per leaf: its total factor.
    total_factor: Vec<f64>,
    max_emission: f64,
    closure_error: f64,
    closed_leaves: usize,
}

impl State {
    fn new(h: &Hierarchy, system: &RadiositySystem) -> State {
        let n = h.nodes.len();
        let mut state = State {
            b: vec![Rgb::BLACK; n],
            b_max: vec![Rgb::BLACK; n],
            gathered: vec![Rgb::BLACK; n],
            pushed: vec![Rgb::BLACK; n],
            divisor: vec![1.0; n],
            total_factor: vec![0.0; n],
            max_emission: system
                .emission
                .iter()
                .map(|e| e.max_channel())
                .fold(0.0, f64::max)
                .max(f64::MIN_POSITIVE),
            closure_error: 0.0,
            closed_leaves: 0,
        };
        for (i, node) in h.nodes.iter().enumerate() {
            if node.patch != NO_PATCH {
                state.b[i] = system.initial[node.patch as usize];
            }
        }
        state.pull(h);
        state
    }

    fn bytes(&self) -> usize {
        self.b.len() * (4 * std::mem::size_of::<Rgb>() + 16)
    }

    /// Each leaf's total factor, and its divisor: the total where the
    /// scene is closed and it is within `tolerance` of 1.
    fn close(&mut self, h: &Hierarchy, adjacency: &Adjacency, tolerance: Option<f64>) {
        let own: Vec<f64> = (0..h.nodes.len())
            .into_par_iter()
            .map(|n| adjacency.row(n).iter().map(|&(_, f)| f as f64).sum())
            .collect();
        self.closure_error = 0.0;
        self.closed_leaves = 0;
        for &n in &h.preorder {
            let n = n as usize;
            let parent = h.parent[n];
            let above = if parent == u32::MAX {
                0.0
            } else {
                self.total_factor[parent as usize]
            };
            self.total_factor[n] = above + own[n];
            if h.nodes[n].child_count == 0 && h.nodes[n].area > 0.0 {
                let total = self.total_factor[n];
                self.closure_error = self.closure_error.max((1.0 - total).abs());
                self.divisor[n] = match tolerance {
                    Some(t) if (1.0 - total).abs() <= t && total > 0.0 => {
                        self.closed_leaves += 1;
                        total
                    }
                    _ => 1.0,
                };
            }
        }
    }

    /// One Jacobi sweep with push-pull; returns max |B_new - B_old| / max E
    /// over the leaves.
    fn sweep(&mut self, h: &Hierarchy, adjacency: &Adjacency) -> f64 {
        let b = &self.b;
        self.gathered
            .par_iter_mut()
            .enumerate()
            .for_each(|(n, out)| {
                let mut sum = [0.0f64; 3];
                for &(s, f) in adjacency.row(n) {
                    let bs = b[s as usize];
                    let f = f as f64;
                    sum[0] += f * bs[0];
                    sum[1] += f * bs[1];
                    sum[2] += f * bs[2];
                }
                *out = Rgb(sum);
            });
        let mut change: f64 = 0.0;
        for &n in &h.preorder {
            let n = n as usize;
            let parent = h.parent[n];
            let above = if parent == u32::MAX {
                Rgb::BLACK
            } else {
                self.pushed[parent as usize]
            };
            self.pushed[n] = above + self.gathered[n];
            let node = &h.nodes[n];
            if node.child_count == 0 {
                let divisor = self.divisor[n];
                let mut new = Rgb::BLACK;
                for c in 0..3 {
                    new[c] = node.emission[c] + node.reflectivity[c] * self.pushed[n][c] / divisor;
                    change = change.max((new[c] - self.b[n][c]).abs());
                }
                self.b[n] = new;
            }
        }
        self.pull(h);
        change / self.max_emission
    }

    /// Area means of B (and maxima) from the leaves up.
    fn pull(&mut self, h: &Hierarchy) {
        for &n in h.preorder.iter().rev() {
            let n = n as usize;
            let node = &h.nodes[n];
            if node.child_count == 0 {
                self.b_max[n] = self.b[n];
                continue;
            }
            let (mut sum, mut max) = (Rgb::BLACK, Rgb::BLACK);
            for &c in h.children(n as u32) {
                let child = &h.nodes[c as usize];
                sum = sum + self.b[c as usize] * child.area;
                max = max.max(self.b_max[c as usize]);
            }
            // Wholly hidden below: no light, and no area to divide by.
            self.b[n] = if node.area > 0.0 {
                sum * (1.0 / node.area)
            } else {
                Rgb::BLACK
            };
            self.b_max[n] = max;
        }
    }

    /// B of every leaf into its patch's entry.
    fn leaf_radiosity(&self, h: &Hierarchy, out: &mut [Rgb]) {
        for (n, node) in h.nodes.iter().enumerate() {
            if node.patch != NO_PATCH {
                out[node.patch as usize] = self.b[n];
            }
        }
    }

    /// (absorbed, escaped) power of the current solution.
    fn balance(&self, h: &Hierarchy) -> (Rgb, Rgb) {
        let (mut absorbed, mut escaped) = (Rgb::BLACK, Rgb::BLACK);
        for (n, node) in h.nodes.iter().enumerate() {
            if node.child_count != 0 {
                continue;
            }
            let total = self.total_factor[n] / self.divisor[n];
            for c in 0..3 {
                let arriving = self.pushed[n][c] / self.divisor[n];
                absorbed[c] += node.area * (1.0 - node.reflectivity[c]) * arriving;
                escaped[c] += node.area * self.b[n][c] * (1.0 - total).max(0.0);
            }
        }
        (absorbed, escaped)
    }
}

//! The hierarchy hierarchical radiosity links: below every source triangle
//! the quadtree of its midpoint splits down to the mesh's patches (the same
//! 4^k subdivision `mesh::divide` makes, so the leaves are the mesh's
//! patches and the output needs no other writer), and above the source
//! triangles a binary bounding-volume hierarchy of clusters (median splits
//! on the longest axis), so that one self-link on the root refines into an
//! O(n log n) initial linking instead of n^2 pairs of source triangles.
//!
//! Every node keeps what the link oracle and the transport need: area,
//! a bounding sphere, four sample points (with the source triangle each lies
//! on, for the rays) and the share of the area each stands for, and the
//! largest reflectivity below it.
//!
//! The hierarchy honours the mesh's exposure ([`crate::mesh::exposure`]) as
//! the matrix method does: a hidden leaf has area 0 and takes no part, a
//! partly hidden leaf's area is its exposed area and its four samples (and
//! the sixteen of [`Hierarchy::fine_points`]) lie on its exposed part (the
//! exposed points of [`ExposureTest::samples`], computed once per leaf,
//! cut in four or sixteen runs of equal weight, each standing at its point
//! nearest the run's mean). Above them an element's or a cluster's area is
//! the sum of its children's, an element's sample weights are its
//! children's shares of it, and a partly hidden child's sample is one of
//! that child's own. Nothing changes where no patch is hidden.
//!
//! For the cluster kernel every node also keeps its six axis projected
//! areas P(±e_k) = sum A max(0, ±n_k) over its pieces (bottom-up, once).
//! They give a cluster's projected area towards any direction d
//! ([`Hierarchy::projected`]) as an estimate between two bounds: at least
//! max(0, S·d) with S = sum A n (the members facing away only take away
//! what they cover of S·d), at most min((S·d + A) / 2, sum |d_k| P(sign(d_k)
//! e_k)); the estimate sum d_k² P(sign(d_k) e_k) clamped into them, exact
//! for a planar cluster in every direction, for an isotropic one (A/4) and
//! for axis-aligned members.

use crate::mesh::exposure::{ExposureScratch, ExposureTest};
use crate::mesh::{Mesh, PatchId};
use crate::scene::Rgb;
use glam::DVec3;

/// Index of a node (element or cluster) of the hierarchy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(pub u32);

/// No patch: the node is not a leaf of the mesh.
pub(crate) const NO_PATCH: u32 = u32::MAX;

/// A piece of a source triangle (one quadtree node) or a cluster of them.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Shape {
    /// A triangle: a source triangle or one of its midpoint pieces.
    Element { vertices: [DVec3; 3], normal: DVec3 },
    /// A group of source triangles (a BVH node).
    Cluster,
}

/// One node of the hierarchy.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Node {
    pub(crate) shape: Shape,
    pub(crate) area: f64,
    /// Centre of the bounding sphere (an element's centroid, a cluster's
    /// box centre).
    pub(crate) centre: DVec3,
    /// Radius of the bounding sphere about `centre`.
    pub(crate) radius: f64,
    /// Children: `child_count` entries of [`Hierarchy::child_list`] from
    /// `first_child`.
    pub(crate) first_child: u32,
    pub(crate) child_count: u8,
    /// The mesh patch this node is (leaves only), else [`NO_PATCH`].
    pub(crate) patch: u32,
    /// Emission (elements; clusters: area mean, unused by transport).
    pub(crate) emission: Rgb,
    /// Reflectivity (elements); the largest per channel below (clusters).
    pub(crate) reflectivity: Rgb,
    /// Four points on the node's exposed surface and the source triangle
    /// of each.
    pub(crate) samples: [DVec3; 4],
    pub(crate) sample_sources: [u32; 4],
    /// The share of the node's (exposed) area each sample stands for (sum
    /// 1; a quarter each where nothing below is hidden, 0 for a hidden
    /// child's).
    pub(crate) weights: [f64; 4],
    /// Part of the element's triangle (or of a cluster's) is hidden: its
    /// area is less than its geometric area, so a factor *to* its triangle
    /// counts the hidden part as if it could be seen.
    pub(crate) partial: bool,
}

impl Node {
    pub(crate) fn is_element(&self) -> bool {
        matches!(self.shape, Shape::Element { .. })
    }

    /// An element's triangle and normal; `None` for a cluster.
    pub(crate) fn triangle(&self) -> Option<([DVec3; 3], DVec3)> {
        match self.shape {
            Shape::Element { vertices, normal } => Some((vertices, normal)),
            Shape::Cluster => None,
        }
    }
}

/// Elements and clusters, children listed per node, and the roots.
#[derive(Debug, Default)]
pub(crate) struct Hierarchy {
    pub(crate) nodes: Vec<Node>,
    pub(crate) child_list: Vec<u32>,
    /// The top nodes: one root cluster with clustering, else every source
    /// triangle's root element.
    pub(crate) roots: Vec<u32>,
    /// Number of element nodes and of cluster nodes.
    pub(crate) element_count: usize,
    pub(crate) cluster_count: usize,
    /// For every node, its parent (`u32::MAX` for a root).
    pub(crate) parent: Vec<u32>,
    /// Sixteen points (and weights) on the exposed part of each partly
    /// hidden leaf, in the order of `partial_leaves`.
    pub(crate) fine: Vec<[(DVec3, f64); 16]>,
    /// The partly hidden leaves' node ids, sorted (index into `fine`).
    pub(crate) partial_leaves: Vec<u32>,
    /// Every node, parents before children.
    pub(crate) preorder: Vec<u32>,
    /// Per node: its projected areas along +x, -x, +y, -y, +z, -z.
    pub(crate) projections: Vec<[f64; 6]>,
}

/// A node's projected area towards a direction: the estimate and bounds
/// on the exact sum A max(0, n·d) over its pieces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Projection {
    pub(crate) lower: f64,
    pub(crate) estimate: f64,
    pub(crate) upper: f64,
}

/// The projected area towards the unit direction `d` of pieces of total
/// area `area` whose axis projections are `p` (+x, -x, +y, -y, +z, -z):
/// bounds and an estimate (see the module docs).
pub(crate) fn project(p: &[f64; 6], area: f64, d: DVec3) -> Projection {
    if area <= 0.0 {
        return Projection {
            lower: 0.0,
            estimate: 0.0,
            upper: 0.0,
        };
    }
    let (mut sum, mut facing, mut l1) = (DVec3::ZERO, 0.0, 0.0);
    let (mut axis, mut outer) = (0.0, 0.0);
    for k in 0..3 {
        sum[k] = p[2 * k] - p[2 * k + 1];
        facing += sum[k] * d[k];
        l1 += p[2 * k] + p[2 * k + 1];
        let towards = if d[k] >= 0.0 { p[2 * k] } else { p[2 * k + 1] };
        axis += d[k] * d[k] * towards;
        outer += d[k].abs() * towards;
    }
    let lower = facing.max(0.0);
    // Members whose normals n_i stray from the mean direction s = S / |S|
    // by beta_i: |n_i·d| <= |cos beta_i| |s·d| + sin beta_i, and the area
    // means of 1 - cos beta and of sin beta are at most 1 - w and
    // sqrt(2 (1 - w)) with w = |S| / A (one normal: w = 1, exact).
    let straying = (1.0 - sum.length() / area).max(0.0);
    let planar = lower + 0.5 * area * (straying + (2.0 * straying).sqrt());
    let upper = (0.5 * (facing + area)).min(outer).min(planar).max(lower);
    // sum |n_k| over the members is A when they are axis-aligned (then
    // `outer` is exact) and 1.5 A on average over all directions (then
    // `axis` is: an isotropic cluster's A/4).
    let isotropy = ((l1 / area - 1.0) / 0.5).clamp(0.0, 1.0);
    let estimate = (1.0 - isotropy) * outer + isotropy * axis;
    Projection {
        lower,
        estimate: estimate.clamp(lower, upper),
        upper,
    }
}

/// The centroids of the four midpoint children of a triangle (equal areas,
/// so their mean is the triangle's mean).
pub(crate) fn child_centroids(v: &[DVec3; 3]) -> [DVec3; 4] {
    let at = |a: f64, b: f64, c: f64| v[0] * a + v[1] * b + v[2] * c;
    [
        at(2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0),
        at(1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0),
        at(1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0),
        at(1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0),
    ]
}

impl Hierarchy {
    /// The hierarchy of `mesh`: every source triangle's quadtree to its
    /// mesh depth, and clusters above them when `clustering`.
    pub(crate) fn new(mesh: &Mesh, clustering: bool) -> Hierarchy {
        let mut h = Hierarchy::default();
        let mut element_roots = Vec::with_capacity(mesh.sources().len());
        for (s, source) in mesh.sources().iter().enumerate() {
            let cross = (source.vertices[1] - source.vertices[0])
                .cross(source.vertices[2] - source.vertices[0]);
            if cross.length() <= 0.0 {
                continue;
            }
            element_roots.push(h.build_element_tree(mesh, s as u32));
        }
        h.element_count = h.nodes.len();
        if clustering && element_roots.len() > 1 {
            let root = h.build_clusters(&mut element_roots);
            h.roots = vec![root];
        } else {
            h.roots = element_roots;
        }
        h.cluster_count = h.nodes.len() - h.element_count;
        h.parent = vec![u32::MAX; h.nodes.len()];
        let mut stack: Vec<u32> = h.roots.iter().rev().copied().collect();
        h.preorder = Vec::with_capacity(h.nodes.len());
        while let Some(n) = stack.pop() {
            h.preorder.push(n);
            let node = h.nodes[n as usize];
            let start = node.first_child as usize;
            for &c in &h.child_list[start..start + node.child_count as usize] {
                h.parent[c as usize] = n;
                stack.push(c);
            }
        }
        h.apply_exposure(mesh);
        h.projections = vec![[0.0; 6]; h.nodes.len()];
        for &n in h.preorder.iter().rev() {
            let node = h.nodes[n as usize];
            let p = match node.shape {
                Shape::Element { normal, .. } => {
                    let mut p = [0.0; 6];
                    for k in 0..3 {
                        p[2 * k] = node.area * normal[k].max(0.0);
                        p[2 * k + 1] = node.area * (-normal[k]).max(0.0);
                    }
                    p
                }
                Shape::Cluster => h.children(n).iter().fold([0.0; 6], |mut p, &c| {
                    for (sum, v) in p.iter_mut().zip(h.projections[c as usize]) {
                        *sum += v;
                    }
                    p
                }),
            };
            h.projections[n as usize] = p;
        }
        h
    }

    /// Honours the mesh's exposure ([`Mesh::exposure`]): a hidden leaf's
    /// area becomes 0 (it takes no part: no links), a partly hidden leaf's
    /// its exposed area, with its four samples (and sixteen fine ones) on
    /// its exposed part, from [`ExposureTest::samples`] once per leaf;
    /// above them every node's area is the sum of its children's, its
    /// samples' weights their exposed shares, and a partly hidden child's
    /// sample one of that child's own. Nothing changes where no patch is
    /// hidden.
    fn apply_exposure(&mut self, mesh: &Mesh) {
        if mesh.hidden_and_partial_counts() == (0, 0) {
            return;
        }
        let test = (mesh.hidden_and_partial_counts().1 > 0).then(|| ExposureTest::new(mesh));
        let mut scratch = ExposureScratch::default();
        for n in 0..self.nodes.len() {
            let node = &mut self.nodes[n];
            if node.patch == NO_PATCH {
                continue;
            }
            let id = PatchId(node.patch);
            let exposure = mesh.exposure(id);
            if exposure.fraction >= 1.0 {
                continue;
            }
            node.partial = true;
            if exposure.is_hidden() {
                node.area = 0.0;
                node.weights = [0.0; 4];
                continue;
            }
            node.area = mesh.exposed_area(id);
            let patch = &mesh.patches()[node.patch as usize];
            let samples = match &test {
                Some(test) => test.samples(patch, &mut scratch),
                None => Vec::new(),
            };
            let open: Vec<(DVec3, f64)> = samples
                .iter()
                .filter(|s| s.exposed)
                .map(|s| (s.point, s.weight))
                .collect();
            if open.is_empty() {
                // The samples disagree with the fraction (never expected):
                // keep the centroid's rule on the exposure's point.
                node.samples = [exposure.point; 4];
                node.weights = [0.25; 4];
            } else {
                let (points, weights) = groups::<4>(&open);
                node.samples = points;
                node.weights = weights;
                let fine = groups::<16>(&open);
                self.fine
                    .push(std::array::from_fn(|k| (fine.0[k], fine.1[k])));
                self.partial_leaves.push(n as u32);
            }
        }
        // Children before parents.
        for i in (0..self.preorder.len()).rev() {
            let n = self.preorder[i];
            let node = self.nodes[n as usize];
            if node.child_count == 0 {
                continue;
            }
            let children: Vec<Node> = self
                .children(n)
                .iter()
                .map(|&c| self.nodes[c as usize])
                .collect();
            if !children.iter().any(|c| c.partial) {
                continue;
            }
            let area: f64 = children.iter().map(|c| c.area).sum();
            let node = &mut self.nodes[n as usize];
            node.partial = true;
            node.area = area;
            if node.is_element() {
                for (k, c) in children.iter().enumerate() {
                    node.weights[k] = if area > 0.0 { c.area / area } else { 0.0 };
                    if c.partial && c.area > 0.0 {
                        node.samples[k] = representative(c);
                    }
                }
            } else {
                // Two samples from each child that has an exposed part
                // (all four from one where the other has none).
                let usable: Vec<&Node> = children.iter().filter(|c| c.area > 0.0).collect();
                let picks: Vec<(DVec3, u32)> = match usable.as_slice() {
                    [] => Vec::new(),
                    [one] => exposed_samples(one).take(4).collect(),
                    [l, r, ..] => exposed_samples(l)
                        .take(2)
                        .chain(exposed_samples(r).take(2))
                        .collect(),
                };
                if !picks.is_empty() {
                    for k in 0..4 {
                        let (x, s) = picks[k % picks.len()];
                        node.samples[k] = x;
                        node.sample_sources[k] = s;
                    }
                }
                node.weights = if area > 0.0 { [0.25; 4] } else { [0.0; 4] };
            }
        }
        self.partial_leaves.shrink_to_fit();
    }

    /// Sixteen points on node `n` (an element) with the share of its area
    /// each stands for: its children's samples (weights times the
    /// children's), a leaf's grand-children's centroids, or a partly
    /// hidden leaf's points on its exposed part.
    pub(crate) fn fine_points(&self, n: u32) -> ([DVec3; 16], [f64; 16]) {
        let node = &self.nodes[n as usize];
        let mut points = [DVec3::ZERO; 16];
        let mut weights = [0.0; 16];
        if node.child_count == 4 {
            for (k, &c) in self.children(n).iter().enumerate() {
                let child = &self.nodes[c as usize];
                for j in 0..4 {
                    points[4 * k + j] = child.samples[j];
                    weights[4 * k + j] = node.weights[k] * child.weights[j];
                }
            }
        } else if let Ok(i) = self.partial_leaves.binary_search(&n) {
            for (k, &(x, w)) in self.fine[i].iter().enumerate() {
                points[k] = x;
                weights[k] = w;
            }
        } else if let Shape::Element { vertices, .. } = node.shape {
            for (k, child) in crate::mesh::split_triangle(vertices).iter().enumerate() {
                let centroids = child_centroids(child);
                for j in 0..4 {
                    points[4 * k + j] = centroids[j];
                    weights[4 * k + j] = node.weights[0] / 4.0;
                }
            }
            // A hidden leaf's weights are 0; an exposed one's a quarter
            // each, so each of the sixteen points is a sixteenth.
        }
        (points, weights)
    }

    /// The projected area of node `n` towards the unit direction `d`: an
    /// element's exact A max(0, n·d); a cluster's estimate from its axis
    /// projections between the bounds the module docs give.
    pub(crate) fn projected(&self, n: u32, d: DVec3) -> Projection {
        let node = &self.nodes[n as usize];
        if let Shape::Element { normal, .. } = node.shape {
            let exact = node.area * normal.dot(d).max(0.0);
            return Projection {
                lower: exact,
                estimate: exact,
                upper: exact,
            };
        }
        project(&self.projections[n as usize], node.area, d)
    }

    /// The squared radius of the disc of node `n`'s area, times the
    /// square of its flatness |S| / A (1: one normal; 0: facing every way
    /// alike), at most its sphere's radius squared.
    pub(crate) fn flat_extent_squared(&self, n: u32) -> f64 {
        let node = &self.nodes[n as usize];
        if node.area <= 0.0 {
            return 0.0;
        }
        let p = &self.projections[n as usize];
        let sum = DVec3::new(p[0] - p[1], p[2] - p[3], p[4] - p[5]);
        let flatness = (sum.length() / node.area).min(1.0);
        (flatness * flatness * node.area / std::f64::consts::PI).min(node.radius * node.radius)
    }

    /// The children of node `n`.
    pub(crate) fn children(&self, n: u32) -> &[u32] {
        let node = &self.nodes[n as usize];
        let start = node.first_child as usize;
        &self.child_list[start..start + node.child_count as usize]
    }

    /// The quadtree of source `s` to its mesh depth, breadth first; returns
    /// its root.
    fn build_element_tree(&mut self, mesh: &Mesh, s: u32) -> u32 {
        let source = &mesh.sources()[s as usize];
        let root = self.push_element(mesh, s, source.vertices, 0, 0);
        let mut queue = std::collections::VecDeque::from([(root, source.vertices, 0u8, 0u32)]);
        while let Some((node, vertices, level, local)) = queue.pop_front() {
            if level >= source.depth {
                continue;
            }
            let first = self.child_list.len() as u32;
            for (k, child) in crate::mesh::split_triangle(vertices)
                .into_iter()
                .enumerate()
            {
                let local = local * 4 + k as u32;
                let id = self.push_element(mesh, s, child, level + 1, local);
                self.child_list.push(id);
                queue.push_back((id, child, level + 1, local));
            }
            let n = &mut self.nodes[node as usize];
            n.first_child = first;
            n.child_count = 4;
        }
        root
    }

    fn push_element(
        &mut self,
        mesh: &Mesh,
        s: u32,
        vertices: [DVec3; 3],
        level: u8,
        local: u32,
    ) -> u32 {
        let source = &mesh.sources()[s as usize];
        let cross = (vertices[1] - vertices[0]).cross(vertices[2] - vertices[0]);
        let length = cross.length();
        let centre = (vertices[0] + vertices[1] + vertices[2]) / 3.0;
        let radius = vertices
            .iter()
            .map(|v| (*v - centre).length())
            .fold(0.0, f64::max);
        let patch = if level == source.depth {
            mesh.patch_of_local()[(source.local_table_offset + local) as usize].0
        } else {
            NO_PATCH
        };
        let id = self.nodes.len() as u32;
        self.nodes.push(Node {
            shape: Shape::Element {
                vertices,
                normal: cross / length,
            },
            area: 0.5 * length,
            centre,
            radius,
            first_child: 0,
            child_count: 0,
            patch,
            emission: source.material.emission,
            reflectivity: source.material.reflectivity,
            samples: child_centroids(&vertices),
            sample_sources: [s; 4],
            weights: [0.25; 4],
            partial: false,
        });
        id
    }

    /// A binary BVH over `items` (node ids), split at the median of the
    /// centres along the longest axis; returns its root.
    fn build_clusters(&mut self, items: &mut [u32]) -> u32 {
        if items.len() == 1 {
            return items[0];
        }
        let (lo, hi) = self.box_of(items);
        let size = hi - lo;
        let axis = if size.x >= size.y && size.x >= size.z {
            0
        } else if size.y >= size.z {
            1
        } else {
            2
        };
        let mid = items.len() / 2;
        {
            let nodes = &self.nodes;
            items.select_nth_unstable_by(mid, |a, b| {
                nodes[*a as usize].centre[axis].total_cmp(&nodes[*b as usize].centre[axis])
            });
        }
        let (left_items, right_items) = items.split_at_mut(mid);
        let left = self.build_clusters(left_items);
        let right = self.build_clusters(right_items);
        let (l, r) = (self.nodes[left as usize], self.nodes[right as usize]);
        let area = l.area + r.area;
        let centre = (lo + hi) * 0.5;
        let mut reflectivity = Rgb::BLACK;
        let mut emission = Rgb::BLACK;
        for c in 0..3 {
            reflectivity[c] = l.reflectivity[c].max(r.reflectivity[c]);
            emission[c] = (l.emission[c] * l.area + r.emission[c] * r.area) / area;
        }
        let first = self.child_list.len() as u32;
        self.child_list.push(left);
        self.child_list.push(right);
        let id = self.nodes.len() as u32;
        self.nodes.push(Node {
            shape: Shape::Cluster,
            area,
            centre,
            radius: 0.5 * (hi - lo).length(),
            first_child: first,
            child_count: 2,
            patch: NO_PATCH,
            emission,
            reflectivity,
            samples: [l.samples[0], l.samples[2], r.samples[0], r.samples[2]],
            sample_sources: [
                l.sample_sources[0],
                l.sample_sources[2],
                r.sample_sources[0],
                r.sample_sources[2],
            ],
            weights: [0.25; 4],
            partial: false,
        });
        id
    }

    /// The box of the bounding spheres of `items`.
    fn box_of(&self, items: &[u32]) -> (DVec3, DVec3) {
        items
            .iter()
            .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), &i| {
                let n = &self.nodes[i as usize];
                let r = DVec3::splat(n.radius);
                (lo.min(n.centre - r), hi.max(n.centre + r))
            })
    }

    /// Bytes the hierarchy holds.
    pub(crate) fn bytes(&self) -> usize {
        self.nodes.capacity() * std::mem::size_of::<Node>()
            + (self.child_list.capacity() + self.parent.capacity() + self.preorder.capacity()) * 4
            + self.projections.capacity() * std::mem::size_of::<[f64; 6]>()
    }
}

/// The samples of `node` that stand for some of its area, with their
/// source triangles.
fn exposed_samples(node: &Node) -> impl Iterator<Item = (DVec3, u32)> + '_ {
    (0..4)
        .filter(|&k| node.weights[k] > 0.0)
        .map(|k| (node.samples[k], node.sample_sources[k]))
}

/// One point of a partly hidden element's exposed part: its sample nearest
/// the weighted mean of its samples (a sample, so on the exposed part).
fn representative(node: &Node) -> DVec3 {
    let mean: DVec3 = (0..4).map(|k| node.samples[k] * node.weights[k]).sum();
    exposed_samples(node)
        .map(|(x, _)| x)
        .min_by(|x, y| {
            (*x - mean)
                .length_squared()
                .total_cmp(&(*y - mean).length_squared())
        })
        .unwrap_or(node.samples[0])
}

/// `open` (exposed points with weights, in the order of
/// [`ExposureTest::samples`], whose runs are compact pieces) cut into `N`
/// runs of equal weight: per run, the point nearest its weighted mean and
/// the run's share of the whole. A run that gets no point (one exposed
/// sample, taken by another run) has weight 0 and the first run's point.
fn groups<const N: usize>(open: &[(DVec3, f64)]) -> ([DVec3; N], [f64; N]) {
    let total: f64 = open.iter().map(|o| o.1).sum();
    let mut sums = [(DVec3::ZERO, 0.0f64); N];
    let mut members: Vec<usize> = Vec::with_capacity(open.len());
    let mut before = 0.0;
    for &(x, w) in open {
        let g = ((N as f64 * (before + 0.5 * w) / total) as usize).min(N - 1);
        sums[g].0 += x * w;
        sums[g].1 += w;
        members.push(g);
        before += w;
    }
    let mut points = [DVec3::ZERO; N];
    let mut weights = [0.0; N];
    let mut first = None;
    for g in 0..N {
        if sums[g].1 <= 0.0 {
            continue;
        }
        let mean = sums[g].0 / sums[g].1;
        let nearest = open
            .iter()
            .zip(&members)
            .filter(|(_, &m)| m == g)
            .map(|(o, _)| o.0)
            .min_by(|x, y| {
                (*x - mean)
                    .length_squared()
                    .total_cmp(&(*y - mean).length_squared())
            })
            .unwrap_or(mean);
        points[g] = nearest;
        weights[g] = sums[g].1 / total;
        first.get_or_insert(nearest);
    }
    for g in 0..N {
        if weights[g] == 0.0 {
            points[g] = first.unwrap_or(DVec3::ZERO);
        }
    }
    (points, weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Axis projections and the exact projected area towards `d` of
    /// members (area, normal).
    fn members(list: &[(f64, DVec3)]) -> ([f64; 6], f64, impl Fn(DVec3) -> f64 + '_) {
        let mut p = [0.0; 6];
        let mut area = 0.0;
        for &(a, n) in list {
            area += a;
            for k in 0..3 {
                p[2 * k] += a * n[k].max(0.0);
                p[2 * k + 1] += a * (-n[k]).max(0.0);
            }
        }
        let exact = move |d: DVec3| list.iter().map(|&(a, n)| a * n.dot(d).max(0.0)).sum();
        (p, area, exact)
    }

    fn directions() -> Vec<DVec3> {
        // A spiral of 200 directions over the sphere.
        (0..200)
            .map(|i| {
                let z = 1.0 - (i as f64 + 0.5) / 100.0;
                let phi = i as f64 * 2.399963;
                let s = (1.0 - z * z).sqrt();
                DVec3::new(s * phi.cos(), s * phi.sin(), z)
            })
            .collect()
    }

    /// The largest error of the estimate over `directions`, relative to
    /// `scale`; panics where the exact value leaves the bounds.
    fn worst(list: &[(f64, DVec3)], scale: f64) -> f64 {
        let (p, area, exact) = members(list);
        directions().into_iter().fold(0.0, |worst, d| {
            let got = project(&p, area, d);
            let e = exact(d);
            assert!(
                got.lower <= e + 1e-9 && e <= got.upper + 1e-9,
                "{e} outside [{}, {}] towards {d}",
                got.lower,
                got.upper
            );
            f64::max(worst, (got.estimate - e).abs() / scale)
        })
    }

    #[test]
    fn projected_areas_are_bounded_and_exact_where_promised() {
        let tilted = DVec3::new(0.3, -0.5, 0.8).normalize();
        let plane = worst(&[(2.0, tilted)], 2.0);
        assert!(plane < 1e-6, "a plane: {plane}");
        let sphere: Vec<(f64, DVec3)> = directions().into_iter().map(|n| (0.01, n)).collect();
        let s = worst(&sphere, 2.0);
        assert!(s < 0.02, "a sphere: {s}");
        let corner = [(1.0, DVec3::X), (2.0, DVec3::Z), (0.5, DVec3::NEG_Y)];
        let axis = worst(&corner, 3.5);
        assert!(axis < 1e-6, "axis-aligned members: {axis}");
        let signs = [1.0, -1.0];
        let cube: Vec<(f64, DVec3)> = [DVec3::X, DVec3::Y, DVec3::Z]
            .iter()
            .flat_map(|&a| signs.map(|s| (1.0, a * s)))
            .collect();
        let c = worst(&cube, 6.0);
        let wedge = [(1.0, tilted), (1.0, DVec3::new(-0.6, 0.2, 0.3).normalize())];
        let w = worst(&wedge, 2.0);
        eprintln!("plane {plane:.1e}, axis-aligned {axis:.1e}, sphere {s:.3}, cube {c:.3}, wedge {w:.3} (of the area)");
        assert!(c < 0.01 && w < 0.25);
    }
}

//! Whether a surface is a closed enclosure: every edge of the source
//! triangles shared by exactly two triangles that traverse it in opposite
//! directions. `rrv info` reports it, and the accuracy tests rely on it
//! (rows of a closed enclosure sum to one).
//!
//! The test runs on source triangles, not patches, because subdivision by
//! area leaves T-junctions between neighbours cut to different depths.
//! Vertices are welded on a grid of 1e-9 of the scene's extent, so corners
//! computed through different transforms still meet.

use crate::scene::Scene;
use glam::DVec3;
use std::collections::HashMap;

/// What the enclosure test found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct EnclosureReport {
    /// Distinct edges after welding.
    pub edge_count: usize,
    /// Edges not shared by exactly one opposite-direction pair.
    pub open_edge_count: usize,
}

impl EnclosureReport {
    /// True when every edge is shared by exactly two triangles of opposite
    /// orientation.
    pub fn is_closed(&self) -> bool {
        self.edge_count > 0 && self.open_edge_count == 0
    }
}

/// Tests the scene's triangles for closure.
pub fn enclosure_report(scene: &Scene) -> EnclosureReport {
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    for t in scene.triangles() {
        for v in t.vertices {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let extent = (hi - lo).max_element();
    if !extent.is_finite() || extent <= 0.0 {
        return EnclosureReport::default();
    }
    let cell = extent * 1e-9;
    let key = |v: DVec3| -> [i64; 3] {
        [
            ((v.x - lo.x) / cell).round() as i64,
            ((v.y - lo.y) / cell).round() as i64,
            ((v.z - lo.z) / cell).round() as i64,
        ]
    };
    // For each undirected edge: (count a->b with a<b, count b->a).
    let mut edges: HashMap<([i64; 3], [i64; 3]), (u32, u32)> = HashMap::new();
    for t in scene.triangles() {
        let k = t.vertices.map(key);
        for e in 0..3 {
            let (a, b) = (k[e], k[(e + 1) % 3]);
            if a == b {
                continue;
            }
            let entry = if a < b {
                &mut edges.entry((a, b)).or_default().0
            } else {
                &mut edges.entry((b, a)).or_default().1
            };
            *entry += 1;
        }
    }
    let open_edge_count = edges
        .values()
        .filter(|&&(f, b)| !(f == 1 && b == 1))
        .count();
    EnclosureReport {
        edge_count: edges.len(),
        open_edge_count,
    }
}

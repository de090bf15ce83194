//! Whether a surface is a closed enclosure: every edge of the source
//! triangles shared by exactly two triangles that traverse it in opposite
//! directions. `rrv info` reports it, and the accuracy tests rely on it
//! (rows of a closed enclosure sum to one).
//!
//! The test runs on source triangles, not patches, because subdivision by
//! area leaves T-junctions between neighbours cut to different depths.
//! Vertices are welded by the one rule of [`super::weld`] (within 1e-9 of
//! the scene's extent), so corners computed through different transforms
//! still meet.

use super::weld::WeldedTriangles;
use crate::scene::Scene;
use glam::DVec3;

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
    let triangles: Vec<[DVec3; 3]> = scene.triangles().map(|t| t.vertices).collect();
    let counts = WeldedTriangles::new(&triangles).edges(None);
    EnclosureReport {
        edge_count: counts.edges,
        open_edge_count: counts.open,
    }
}

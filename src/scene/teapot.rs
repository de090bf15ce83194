//! The Utah teapot (to be written).

use glam::DVec3;

/// The teapot's triangles, y up, base on y = 0, wound outwards.
pub fn teapot() -> Vec<[DVec3; 3]> {
    todo!("teapot")
}

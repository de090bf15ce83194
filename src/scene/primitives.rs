//! The 2007 primitives (to be written): cuboid, barrel, globe.

use glam::DVec3;

/// The cube [-0.5, 0.5]^3 in 12 triangles, wound outwards.
pub fn cuboid() -> Vec<[DVec3; 3]> {
    todo!("cuboid")
}

/// The 80-triangle barrel, wound outwards.
pub fn barrel() -> Vec<[DVec3; 3]> {
    todo!("barrel")
}

/// The 360-triangle globe, wound outwards.
pub fn globe() -> Vec<[DVec3; 3]> {
    todo!("globe")
}

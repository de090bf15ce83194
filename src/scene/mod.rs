//! The scene model: named entities made of world-space triangles, each with
//! its own material (emission, reflectivity, initial radiosity per colour
//! channel), and everything that turns RRV XML into that model and back,
//! and OBJ and glTF files into it ([`import`], whose [`load`] reads a
//! scene in any of these formats).
//!
//! The model knows nothing of patches or GPUs: a [`Scene`] is what the file
//! says once every `object` reference, transform and primitive has been
//! expanded, in the order the 2007 program expanded them. Every reader
//! opens files through [`files`], which admits only regular files of
//! bounded size under the scene's folder (or a folder the user admits).

pub mod builder;
pub mod error;
pub mod files;
pub mod import;
pub mod primitives;
pub mod reader;
pub mod shapes;
pub mod teapot;
pub mod transform;
pub mod writer;
mod xml_tree;

use glam::DVec3;
use std::ops::{Add, Index, IndexMut, Mul};

pub use builder::SceneBuilder;
pub use error::SceneError;
pub use files::FileAccess;
pub use import::{load, load_with, Imported, SceneFormat};
pub use reader::{load_scene, load_scene_with, parse_scene};
pub use writer::{write_computed, write_computed_to};

/// The most triangles a scene may have, whatever its format: an RRV XML
/// scene's instances (counted, through every `file=` target, before any
/// is made) and its object definitions each, and a glTF scene's node
/// instances. A 271-byte file instancing a file ten times over can ask
/// for billions; refused past this, with the file and this limit named.
pub const MAX_TRIANGLES: usize = 50_000_000;

/// A colour triple (red, green, blue) of emission, reflectivity or radiosity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rgb(pub [f64; 3]);

impl Rgb {
    /// Black: no emission, no reflection.
    pub const BLACK: Rgb = Rgb([0.0; 3]);

    /// A colour from its three channels.
    pub const fn new(r: f64, g: f64, b: f64) -> Rgb {
        Rgb([r, g, b])
    }

    /// The same value in every channel.
    pub const fn splat(v: f64) -> Rgb {
        Rgb([v, v, v])
    }

    /// True when every channel is exactly zero.
    pub fn is_black(self) -> bool {
        self.0.iter().all(|&c| c == 0.0)
    }

    /// The largest channel.
    pub fn max_channel(self) -> f64 {
        self.0[0].max(self.0[1]).max(self.0[2])
    }

    /// Channel-wise maximum of two colours.
    pub fn max(self, other: Rgb) -> Rgb {
        Rgb([
            self.0[0].max(other.0[0]),
            self.0[1].max(other.0[1]),
            self.0[2].max(other.0[2]),
        ])
    }

    /// Channel-wise product.
    pub fn scale_by(self, other: Rgb) -> Rgb {
        Rgb([
            self.0[0] * other.0[0],
            self.0[1] * other.0[1],
            self.0[2] * other.0[2],
        ])
    }
}

impl Index<usize> for Rgb {
    type Output = f64;
    fn index(&self, channel: usize) -> &f64 {
        &self.0[channel]
    }
}

impl IndexMut<usize> for Rgb {
    fn index_mut(&mut self, channel: usize) -> &mut f64 {
        &mut self.0[channel]
    }
}

impl Add for Rgb {
    type Output = Rgb;
    fn add(self, o: Rgb) -> Rgb {
        Rgb([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}

impl Mul<f64> for Rgb {
    type Output = Rgb;
    fn mul(self, s: f64) -> Rgb {
        Rgb([self.0[0] * s, self.0[1] * s, self.0[2] * s])
    }
}

/// The surface properties of one triangle (and of every patch cut from it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Material {
    /// Emitted radiosity E.
    pub emission: Rgb,
    /// Diffuse reflectivity rho, each channel in [0, 1].
    pub reflectivity: Rgb,
    /// Radiosity given in the file (a computed scene's result, or a start value).
    pub radiosity: Rgb,
}

/// One world-space triangle of a scene, wound counter-clockwise seen from
/// its front: its normal is (v1 - v0) x (v2 - v0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangle {
    /// The three corners in world space.
    pub vertices: [DVec3; 3],
    /// Its material.
    pub material: Material,
}

impl Triangle {
    /// The triangle's area.
    pub fn area(&self) -> f64 {
        let [a, b, c] = self.vertices;
        0.5 * (b - a).cross(c - a).length()
    }
}

/// A named group of triangles: one `object` instance of the file (a
/// triangleset or one primitive), the unit the 2007 program subdivided and
/// wrote as one `triangleset`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Entity {
    /// The name written back as the `triangleset` name.
    pub name: String,
    /// The entity's triangles in file order.
    pub triangles: Vec<Triangle>,
}

/// A camera a scene file may carry (the Cornell box has a published one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Eye position.
    pub eye: DVec3,
    /// Point looked at.
    pub target: DVec3,
    /// Up direction.
    pub up: DVec3,
    /// Vertical field of view in degrees.
    pub fov_y_degrees: f64,
}

/// A loaded scene: its entities in the order the file instantiates them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scene {
    /// Entities in instantiation order.
    pub entities: Vec<Entity>,
    /// A camera, when the file gives one.
    pub camera: Option<Camera>,
    /// How many zero-area triangles were dropped on loading.
    pub degenerate_dropped: usize,
    /// How many triangles were dropped on loading for repeating an earlier
    /// one: the same corners in the same turning order
    /// ([`builder`](SceneBuilder) says the rule).
    pub duplicate_dropped: usize,
}

impl Scene {
    /// Number of triangles over all entities.
    pub fn triangle_count(&self) -> usize {
        self.entities.iter().map(|e| e.triangles.len()).sum()
    }

    /// Every triangle of the scene in entity order.
    pub fn triangles(&self) -> impl Iterator<Item = &Triangle> {
        self.entities.iter().flat_map(|e| e.triangles.iter())
    }
}

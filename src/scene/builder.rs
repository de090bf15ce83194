//! Building scenes in code, and the one expansion path the XML reader uses
//! too: objects are defined once (lists of named parts, each a list of
//! object-space triangles with their materials), then instantiated any
//! number of times under a stack of transforms.
//!
//! Each instance of an object adds one [`Entity`] per part, in definition
//! order, with the current world matrix applied to every vertex (the
//! innermost transform applies first, as in OpenGL: pushing `A` then `B`
//! maps a vertex `v` to `A * B * v`). Triangles whose world-space area is
//! zero (relative to their size) are dropped and counted, parts left with
//! no triangles make no entity. A triangle with the same three corners as
//! an earlier one of the scene, in the same turning order (any of its
//! three rotations: the same surface facing the same way), is dropped when
//! the scene is built and counted ([`Scene::duplicate_dropped`]): the
//! first one is kept, with its entity and material. The same corners in the
//! other order are the back of the first (a two-sided panel) and are kept.
//! Instances may make at most
//! [`MAX_TRIANGLES`](super::MAX_TRIANGLES) triangles in all; the instance
//! that would pass it is refused before its triangles are made.
//!
//! ```
//! use rrv::scene::{Material, Rgb, SceneBuilder};
//! use rrv::scene::builder::Primitive;
//! use rrv::scene::transform::Transform;
//! use glam::DVec3;
//!
//! let mut builder = SceneBuilder::new();
//! let white = Material { reflectivity: Rgb::splat(0.8), ..Material::default() };
//! builder.define_primitive("box", Primitive::Cuboid, white).unwrap();
//! builder.push(Transform::Translate(DVec3::new(0.0, 1.0, 0.0)));
//! builder.push(Transform::Scale(DVec3::splat(2.0)));
//! builder.instance("box").unwrap();
//! builder.pop().unwrap();
//! builder.pop().unwrap();
//! let scene = builder.build().unwrap();
//! assert_eq!(scene.entities[0].name, "cuboid");
//! assert_eq!(scene.triangle_count(), 12);
//! ```

use super::error::{shown, Location, SceneError};
use super::transform::Transform;
use super::{primitives, teapot, Camera, Entity, Material, Scene, Triangle, MAX_TRIANGLES};
use glam::{DMat4, DVec3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The built-in shapes of the RRV format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Primitive {
    /// The unit cube, 12 triangles.
    Cuboid,
    /// The cylinder of radius 0.5 and height 1 along y, 80 triangles.
    Barrel,
    /// The sphere of radius 0.5, 360 triangles.
    Globe,
    /// The Utah teapot.
    Teapot,
}

impl Primitive {
    /// The element name in RRV XML, also the entity name the 2007 program
    /// gave its instances.
    pub fn element_name(self) -> &'static str {
        match self {
            Primitive::Cuboid => "cuboid",
            Primitive::Barrel => "barrel",
            Primitive::Globe => "globe",
            Primitive::Teapot => "teapot",
        }
    }

    /// The primitive of an element name.
    pub fn from_element_name(name: &str) -> Option<Primitive> {
        match name {
            "cuboid" => Some(Primitive::Cuboid),
            "barrel" => Some(Primitive::Barrel),
            "globe" => Some(Primitive::Globe),
            "teapot" => Some(Primitive::Teapot),
            _ => None,
        }
    }

    /// The object-space triangles.
    pub fn triangles(self) -> Vec<[DVec3; 3]> {
        match self {
            Primitive::Cuboid => primitives::cuboid(),
            Primitive::Barrel => primitives::barrel(),
            Primitive::Globe => primitives::globe(),
            Primitive::Teapot => teapot::teapot(),
        }
    }

    /// How many triangles [`Primitive::triangles`] makes (computed once;
    /// the reader counts a scene's triangles before making them).
    pub fn triangle_count(self) -> usize {
        static COUNTS: std::sync::OnceLock<[usize; 4]> = std::sync::OnceLock::new();
        let counts = COUNTS.get_or_init(|| {
            [
                Primitive::Cuboid,
                Primitive::Barrel,
                Primitive::Globe,
                Primitive::Teapot,
            ]
            .map(|p| p.triangles().len())
        });
        counts[self as usize]
    }

    /// This primitive as an object part with one material.
    pub fn part(self, material: Material) -> Part {
        Part::uniform(self.element_name(), self.triangles(), material)
    }
}

/// One named part of an object definition: becomes one entity per instance.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Part {
    /// The entity name of its instances.
    pub name: String,
    /// Object-space triangles with their materials.
    pub triangles: Vec<Triangle>,
}

impl Part {
    /// A part whose triangles all have the same material.
    pub fn uniform(name: &str, triangles: Vec<[DVec3; 3]>, material: Material) -> Part {
        Part {
            name: name.to_owned(),
            triangles: triangles
                .into_iter()
                .map(|vertices| Triangle { vertices, material })
                .collect(),
        }
    }
}

/// Builds a [`Scene`] by instantiating objects under transforms.
#[derive(Debug)]
pub struct SceneBuilder {
    /// The file named in errors (`<code>` for scenes made in code).
    origin: PathBuf,
    definitions: HashMap<String, Vec<Part>>,
    /// World matrices: the last is the current one; the first is identity.
    matrices: Vec<DMat4>,
    entities: Vec<Entity>,
    /// Triangles instanced so far (degenerate ones included), held to
    /// [`MAX_TRIANGLES`].
    instanced: u64,
    degenerate_dropped: usize,
    camera: Option<Camera>,
}

impl Default for SceneBuilder {
    fn default() -> Self {
        SceneBuilder::new()
    }
}

/// The location reported for errors of scenes made in code.
fn code_location(origin: &Path) -> Location {
    Location {
        path: origin.to_owned(),
        line: 0,
        column: 0,
    }
}

/// True when a triangle's area is zero against the square of its longest edge.
pub fn is_degenerate(vertices: &[DVec3; 3]) -> bool {
    let [a, b, c] = *vertices;
    let twice_area = (b - a).cross(c - a).length();
    let longest = (b - a)
        .length_squared()
        .max((c - b).length_squared())
        .max((a - c).length_squared());
    // Written so that NaN counts as degenerate.
    twice_area.is_nan() || twice_area <= 1e-12 * longest || !twice_area.is_finite()
}

impl SceneBuilder {
    /// An empty builder for a scene made in code.
    pub fn new() -> SceneBuilder {
        SceneBuilder::for_origin(Path::new("<code>"))
    }

    /// An empty builder whose errors name `origin` (the reader passes the
    /// scene file).
    pub fn for_origin(origin: &Path) -> SceneBuilder {
        SceneBuilder {
            origin: origin.to_owned(),
            definitions: HashMap::new(),
            matrices: vec![DMat4::IDENTITY],
            entities: Vec::new(),
            instanced: 0,
            degenerate_dropped: 0,
            camera: None,
        }
    }

    /// Defines object `name` as the given parts. A name may be defined once.
    pub fn define(&mut self, name: &str, parts: Vec<Part>) -> Result<(), SceneError> {
        let origin = self.origin.clone();
        self.define_at(name, parts, || code_location(&origin))
    }

    /// [`SceneBuilder::define`] reporting `at()` on error. The location is
    /// found only then: finding it costs a scan of the file so far, and
    /// doing that for every objectdef made loading quadratic.
    pub(crate) fn define_at(
        &mut self,
        name: &str,
        parts: Vec<Part>,
        at: impl FnOnce() -> Location,
    ) -> Result<(), SceneError> {
        if self.definitions.contains_key(name) {
            return Err(SceneError::DuplicateObject {
                at: at(),
                name: shown(name),
            });
        }
        self.definitions.insert(name.to_owned(), parts);
        Ok(())
    }

    /// Defines object `name` as one primitive with one material.
    pub fn define_primitive(
        &mut self,
        name: &str,
        primitive: Primitive,
        material: Material,
    ) -> Result<(), SceneError> {
        self.define(name, vec![primitive.part(material)])
    }

    /// Defines object `name` as one triangle list (entity name `part_name`)
    /// with one material.
    pub fn define_triangles(
        &mut self,
        name: &str,
        part_name: &str,
        triangles: Vec<[DVec3; 3]>,
        material: Material,
    ) -> Result<(), SceneError> {
        self.define(name, vec![Part::uniform(part_name, triangles, material)])
    }

    /// True when object `name` is defined.
    pub fn is_defined(&self, name: &str) -> bool {
        self.definitions.contains_key(name)
    }

    /// Applies `transform` to everything instantiated until the matching
    /// [`SceneBuilder::pop`], inside the transforms already pushed.
    pub fn push(&mut self, transform: Transform) {
        self.push_matrix(transform.matrix());
    }

    /// Like [`SceneBuilder::push`] with any affine matrix.
    pub fn push_matrix(&mut self, matrix: DMat4) {
        let current = *self.matrices.last().unwrap_or(&DMat4::IDENTITY);
        self.matrices.push(current * matrix);
    }

    /// Removes the innermost transform; an error when none is pushed.
    pub fn pop(&mut self) -> Result<(), SceneError> {
        if self.matrices.len() <= 1 {
            return Err(SceneError::TransformStack {
                at: code_location(&self.origin),
            });
        }
        self.matrices.pop();
        Ok(())
    }

    /// Runs `body` with `transform` pushed, popping it afterwards.
    pub fn with_transform<R>(
        &mut self,
        transform: Transform,
        body: impl FnOnce(&mut SceneBuilder) -> R,
    ) -> R {
        self.push(transform);
        let result = body(self);
        self.matrices.pop();
        result
    }

    /// The current world matrix (product of the pushed transforms).
    pub fn current_matrix(&self) -> DMat4 {
        *self.matrices.last().unwrap_or(&DMat4::IDENTITY)
    }

    /// Adds one entity per part of object `name` under the current transform.
    pub fn instance(&mut self, name: &str) -> Result<(), SceneError> {
        let origin = self.origin.clone();
        self.instance_at(name, || code_location(&origin))
    }

    /// [`SceneBuilder::instance`] reporting `at()` on error (found only
    /// then, as for [`SceneBuilder::define_at`]).
    pub(crate) fn instance_at(
        &mut self,
        name: &str,
        at: impl FnOnce() -> Location,
    ) -> Result<(), SceneError> {
        let Some(parts) = self.definitions.get(name) else {
            return Err(SceneError::UnknownObject {
                at: at(),
                name: shown(name),
            });
        };
        let count: u64 = parts.iter().map(|p| p.triangles.len() as u64).sum();
        let instanced = self.instanced.saturating_add(count);
        if instanced > MAX_TRIANGLES as u64 {
            return Err(SceneError::TooManyTriangles {
                at: at(),
                count: instanced,
                limit: MAX_TRIANGLES,
            });
        }
        self.instanced = instanced;
        let matrix = *self.matrices.last().unwrap_or(&DMat4::IDENTITY);
        let mut dropped = 0;
        let mut new_entities = Vec::with_capacity(parts.len());
        for part in parts {
            let mut triangles = Vec::with_capacity(part.triangles.len());
            for t in &part.triangles {
                let vertices = t.vertices.map(|v| matrix.transform_point3(v));
                if is_degenerate(&vertices) {
                    dropped += 1;
                } else {
                    triangles.push(Triangle {
                        vertices,
                        material: t.material,
                    });
                }
            }
            if !triangles.is_empty() {
                new_entities.push(Entity {
                    name: part.name.clone(),
                    triangles,
                });
            }
        }
        self.degenerate_dropped += dropped;
        self.entities.extend(new_entities);
        Ok(())
    }

    /// Adds one entity directly, in world space (degenerate triangles dropped).
    pub fn add_entity(&mut self, entity: Entity) {
        let before = entity.triangles.len();
        let triangles: Vec<Triangle> = entity
            .triangles
            .into_iter()
            .filter(|t| !is_degenerate(&t.vertices))
            .collect();
        self.degenerate_dropped += before - triangles.len();
        if !triangles.is_empty() {
            self.entities.push(Entity {
                name: entity.name,
                triangles,
            });
        }
    }

    /// Sets the scene's camera.
    pub fn set_camera(&mut self, camera: Camera) {
        self.camera = Some(camera);
    }

    /// The scene; an error when it has no triangle at all.
    pub fn build(self) -> Result<Scene, SceneError> {
        if self.entities.is_empty() {
            return Err(SceneError::EmptyScene {
                path: self.origin,
                degenerate_dropped: self.degenerate_dropped,
            });
        }
        let mut entities = self.entities;
        let duplicate_dropped = drop_duplicates(&mut entities);
        Ok(Scene {
            entities,
            camera: self.camera,
            degenerate_dropped: self.degenerate_dropped,
            duplicate_dropped,
        })
    }
}

/// The corners of a triangle as bits, rotated to start at the least (the
/// same key for the three rotations of one turning order, another for the
/// reverse order); -0 is 0.
fn duplicate_key(vertices: &[DVec3; 3]) -> [[u64; 3]; 3] {
    let bits = vertices.map(|v| (v + DVec3::ZERO).to_array().map(f64::to_bits));
    let first = (0..3).min_by_key(|&k| bits[k]).unwrap_or(0);
    [0, 1, 2].map(|k| bits[(first + k) % 3])
}

/// Drops every triangle of `entities` whose [`duplicate_key`] an earlier
/// one has (in entity order, then file order), and the entities left
/// empty; returns how many were dropped. The keys are hashed to 64 bits
/// and sorted with the triangles' places (16 bytes a triangle, not the
/// 72 of a key): n log n, and triangles of one hash are compared by their
/// keys, each with the distinct triangles of that hash before it.
fn drop_duplicates(entities: &mut Vec<Entity>) -> usize {
    use std::hash::{DefaultHasher, Hash, Hasher};
    let hash = |t: &Triangle| {
        let mut hasher = DefaultHasher::new();
        duplicate_key(&t.vertices).hash(&mut hasher);
        hasher.finish()
    };
    let mut order: Vec<(u64, u32, u32)> =
        Vec::with_capacity(entities.iter().map(|e| e.triangles.len()).sum());
    for (e, entity) in entities.iter().enumerate() {
        for (t, triangle) in entity.triangles.iter().enumerate() {
            order.push((hash(triangle), e as u32, t as u32));
        }
    }
    order.sort_unstable();
    let key = |&(_, e, t): &(u64, u32, u32)| {
        duplicate_key(&entities[e as usize].triangles[t as usize].vertices)
    };
    let mut dropped: Vec<(u32, u32)> = Vec::new();
    let mut distinct: Vec<[[u64; 3]; 3]> = Vec::new();
    for run in order.chunk_by(|a, b| a.0 == b.0) {
        if run.len() == 1 {
            continue;
        }
        distinct.clear();
        for place in run {
            let k = key(place);
            if distinct.contains(&k) {
                dropped.push((place.1, place.2));
            } else {
                distinct.push(k);
            }
        }
    }
    if dropped.is_empty() {
        return 0;
    }
    dropped.sort_unstable();
    let mut next = dropped.iter().peekable();
    for (e, entity) in entities.iter_mut().enumerate() {
        let mut t = 0u32;
        entity.triangles.retain(|_| {
            let here = (e as u32, t);
            t += 1;
            if next.peek() == Some(&&here) {
                next.next();
                false
            } else {
                true
            }
        });
    }
    entities.retain(|e| !e.triangles.is_empty());
    dropped.len()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Rgb;

    fn white() -> Material {
        Material {
            reflectivity: Rgb::splat(0.5),
            ..Material::default()
        }
    }

    #[test]
    fn the_innermost_transform_applies_first() {
        let mut b = SceneBuilder::new();
        b.define_triangles("t", "tri", vec![[DVec3::X, DVec3::Y, DVec3::Z]], white())
            .unwrap();
        b.push(Transform::Translate(DVec3::new(10.0, 0.0, 0.0)));
        b.push(Transform::Scale(DVec3::splat(2.0)));
        b.instance("t").unwrap();
        let scene = b.build().unwrap();
        // scale first (X -> 2X), then translate.
        assert_eq!(
            scene.entities[0].triangles[0].vertices[0],
            DVec3::new(12.0, 0.0, 0.0)
        );
    }

    #[test]
    fn each_instance_makes_one_entity_per_part() {
        let mut b = SceneBuilder::new();
        b.define(
            "pair",
            vec![
                Primitive::Cuboid.part(white()),
                Primitive::Globe.part(white()),
            ],
        )
        .unwrap();
        b.instance("pair").unwrap();
        b.with_transform(Transform::Translate(DVec3::X * 3.0), |b| b.instance("pair"))
            .unwrap();
        let scene = b.build().unwrap();
        let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["cuboid", "globe", "cuboid", "globe"]);
        assert_eq!(scene.triangle_count(), 2 * (12 + 360));
    }

    #[test]
    fn a_flattening_scale_drops_every_triangle_and_counts_them() {
        let mut b = SceneBuilder::new();
        b.define_primitive("c", Primitive::Cuboid, white()).unwrap();
        b.instance("c").unwrap();
        b.push(Transform::Scale(DVec3::new(1.0, 0.0, 1.0)));
        b.instance("c").unwrap();
        b.pop().unwrap();
        let scene = b.build().unwrap();
        // The flattened cube keeps its top and bottom (area 1 each) only.
        assert_eq!(scene.entities.len(), 2);
        assert_eq!(scene.entities[1].triangles.len(), 4);
        assert_eq!(scene.degenerate_dropped, 8);
    }

    #[test]
    fn repeated_triangles_are_dropped_after_the_first_and_their_backs_kept() {
        let (a, b, c, d) = (DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::new(1.0, 1.0, 0.0));
        let red = Material {
            reflectivity: Rgb::new(0.8, 0.1, 0.1),
            ..Material::default()
        };
        let tri = |vertices, material| Triangle { vertices, material };
        let mut b_ = SceneBuilder::new();
        b_.add_entity(Entity {
            name: "first".into(),
            triangles: vec![
                tri([a, b, c], white()),
                tri([b, d, c], white()),
                // A rotation of the first: the same triangle.
                tri([c, a, b], red),
                // Its back: another surface.
                tri([a, c, b], white()),
            ],
        });
        b_.add_entity(Entity {
            name: "copy".into(),
            triangles: vec![
                tri([b, c, a], red),
                tri([DVec3::new(-0.0, 0.0, 0.0), b, c], white()),
            ],
        });
        b_.add_entity(Entity {
            name: "third".into(),
            // The back of the second, then that back again.
            triangles: vec![tri([b, c, d], white()), tri([d, b, c], red)],
        });
        let scene = b_.build().unwrap();
        assert_eq!(scene.duplicate_dropped, 4);
        // The entity left empty is gone; the first of each kept, with its
        // material.
        let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["first", "third"]);
        let first: Vec<[DVec3; 3]> = scene.entities[0]
            .triangles
            .iter()
            .map(|t| t.vertices)
            .collect();
        assert_eq!(first, [[a, b, c], [b, d, c], [a, c, b]]);
        assert_eq!(scene.entities[0].triangles[0].material, white());
        assert_eq!(scene.entities[1].triangles.len(), 1);
        assert_eq!(scene.entities[1].triangles[0].vertices, [b, c, d]);
        // Nothing repeated, nothing dropped.
        let mut b_ = SceneBuilder::new();
        b_.define_primitive("g", Primitive::Globe, white()).unwrap();
        b_.instance("g").unwrap();
        let globe = b_.build().unwrap();
        assert_eq!(globe.duplicate_dropped, 0);
        assert_eq!(globe.triangle_count(), 360);
    }

    #[test]
    fn errors_name_the_problem() {
        let mut b = SceneBuilder::new();
        let unknown = b.instance("nothing").unwrap_err();
        assert!(unknown.to_string().contains("nothing"), "{unknown}");
        assert!(b.pop().is_err());
        b.define_primitive("c", Primitive::Cuboid, white()).unwrap();
        assert!(b.define_primitive("c", Primitive::Cuboid, white()).is_err());
        let empty = SceneBuilder::new().build().unwrap_err();
        assert!(empty.to_string().contains("no triangles"), "{empty}");
    }
}

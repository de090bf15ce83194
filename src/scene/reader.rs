//! The RRV XML reader: turns a scene file into a [`Scene`] exactly as the
//! 2007 RRV program expanded it, and says precisely what is wrong with a
//! file it cannot read (file, line, column, problem).
//!
//! The format (the user guide, `docs/USER_GUIDE.md`, says it for users):
//!
//! ```xml
//! <scene>
//!   <head>
//!     <objectdef name="wall">            one or more of: triangleset, cuboid,
//!       <triangleset name="first" reflectivity=".9,.9,.9">   barrel, globe, teapot
//!         <triangle> <vertex x= y= z=/> x3 </triangle>
//!         <trianglenext> <vertex .../> </trianglenext> ...
//!       </triangleset>
//!     </objectdef>
//!     <objectdef name="lamp" file="lamp.xml"/>   definition read from another file
//!     <camera eye="0,0,10" target="0,0,0" up="0,1,0" fov="40"/>   (rrv extension)
//!   </head>
//!   <body>  object references nested in rotate / translate / scale / shear
//! </scene>
//! ```
//!
//! - Every `<object name=>` instance adds one entity per triangleset or
//!   primitive of its objectdef, in definition order; the entity is named
//!   by the triangleset's `name` attribute, else by the element name
//!   (`triangleset`, `cuboid`, `barrel`, `globe`, `teapot`), which is how
//!   the 2007 program named the `triangleset`s of its output.
//! - Transforms nest as in OpenGL (innermost first) with the 2007 rotation
//!   rules of [`super::transform`]; missing `translate`/`rotate` components
//!   are 0, missing `scale` components 1; `shear` is accepted and ignored.
//! - Colours `emission`, `reflectivity`, `radiosity` are "r,g,b" (spaces
//!   allowed around the numbers) on a triangleset, a primitive, a `triangle`
//!   or a `trianglenext`; the innermost wins, per attribute; a missing
//!   colour is black. A `trianglenext` starts from the material of the
//!   triangle it continues. Reflectivity must lie in [0, 1] (above 1 the
//!   system would gain energy); no colour may be negative.
//! - `trianglenext` (one vertex) makes a new triangle from the previous one:
//!   on the 1st, 3rd, 5th... after a `triangle`, vertex 0 takes vertex 1 and
//!   vertex 1 takes the new vertex; on the 2nd, 4th..., vertex 0 takes
//!   vertex 2 and vertex 2 takes the new vertex.
//! - `objectdef file="other.xml"` reads the definition from a file relative
//!   to this file's folder: either a file whose root is `<objectdef>` (its
//!   children are the definition) or a whole `<scene>` (its entities, in its
//!   own world space, are the definition). A cycle of `file` references is
//!   an error, as is a missing target. Targets are read only from the
//!   scene file's folder (or one the caller admits, [`FileAccess`]) and
//!   only if they are regular files ([`super::files`]).
//! - Before anything is instanced, the triangles the whole instance tree
//!   would make (through every `file=` target) are counted from the
//!   elements alone; past [`MAX_TRIANGLES`] instanced, or as many made
//!   in object definitions, the scene is refused where the count passes
//!   the limit.
//! - A UTF-8 byte-order mark, the XML declaration, comments and a
//!   `<!DOCTYPE ... SYSTEM "http://...">` are accepted; the DTD is never
//!   fetched. Unknown attributes (such as `spec`, `refl`, `refr` in the
//!   2007 output) are ignored; unknown elements are an error.
//! - The computed output of the 2007 program and of rrv (one objectdef
//!   holding one triangleset per entity, instanced once in the body) is the
//!   same format and loads into the same patches.
//! - rrv extension: `<camera eye="x,y,z" target="x,y,z" up="x,y,z"
//!   fov="degrees"/>` in `head` (`up` defaults to 0,1,0) fills
//!   [`Scene::camera`].
//! - Zero-area triangles are dropped and counted in
//!   [`Scene::degenerate_dropped`]; a scene left with no triangle is an
//!   error. A triangle repeating an earlier one is dropped and counted in
//!   [`Scene::duplicate_dropped`] ([`super::builder`]).

use super::error::shown;
pub use super::error::{Location, SceneError};

use super::builder::{Part, Primitive, SceneBuilder};
use super::files::{self, FileAccess, FileError, Resolved, Scope};
use super::transform::Transform;
use super::xml_tree::{parse_tree, strip_bom, SourceText, XmlElement};
use super::{Camera, Material, Rgb, Scene, Triangle, MAX_TRIANGLES};
use glam::DVec3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// The bytes of file `path` as text, or where they stop being UTF-8.
fn decode(bytes: Vec<u8>, path: &Path) -> Result<String, SceneError> {
    String::from_utf8(bytes).map_err(|e| {
        let byte = e.utf8_error().valid_up_to();
        let bytes = e.as_bytes();
        let valid = std::str::from_utf8(&bytes[..byte]).unwrap_or_default();
        let source = SourceText { text: valid, path };
        SceneError::NotUtf8 {
            at: source.locate(byte),
            byte,
            value: bytes[byte],
        }
    })
}

/// Loads a scene file; its `file=` targets are read only from its folder
/// ([`super::files`]).
pub fn load_scene(path: &Path) -> Result<Scene, SceneError> {
    load_scene_with(path, &FileAccess::default())
}

/// [`load_scene`] with `file=` targets also admitted from the folders of
/// `access`.
pub fn load_scene_with(path: &Path, access: &FileAccess) -> Result<Scene, SceneError> {
    let bytes = read_scene_file(path)?;
    parse_scene_in(&decode(bytes, path)?, path, access.scope(path))
}

/// The bytes of the scene file at `path` (a regular file of bounded size,
/// [`files::read_scene_file`]), for every reader.
pub(crate) fn read_scene_file(path: &Path) -> Result<Vec<u8>, SceneError> {
    files::read_scene_file(path).map_err(|e| match e {
        FileError::Io { source, .. } => SceneError::Io {
            path: path.to_owned(),
            source,
        },
        other => SceneError::File(Box::new(other)),
    })
}

/// Parses scene text; `origin` names the file in errors and resolves
/// `file=` (read only from its folder).
pub fn parse_scene(text: &str, origin: &Path) -> Result<Scene, SceneError> {
    parse_scene_in(text, origin, FileAccess::default().scope(origin))
}

fn parse_scene_in(text: &str, origin: &Path, scope: Scope) -> Result<Scene, SceneError> {
    let mut load = Load {
        scope,
        loading: vec![canonical(origin)],
        texts: HashMap::new(),
        counts: HashMap::new(),
    };
    parse_scene_nested(text, origin, &mut load, true)
}

/// The absolute form of a path, for cycle detection.
fn canonical(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| {
        std::env::current_dir()
            .map(|d| d.join(path))
            .unwrap_or_else(|_| path.to_owned())
    })
}

/// One scene being loaded, through all its `file=` targets.
struct Load {
    /// The folders its files may come from.
    scope: Scope,
    /// The files being read, outermost first (resolved), for cycles.
    loading: Vec<PathBuf>,
    /// The text of every `file=` target read, by resolved path: the
    /// expansion reads what the count read.
    texts: HashMap<PathBuf, Rc<str>>,
    /// The triangles each target makes, by resolved path.
    counts: HashMap<PathBuf, Count>,
}

/// The triangles a file makes when it is read as a definition.
#[derive(Clone, Copy, Debug, Default)]
struct Count {
    /// Those it hands to the definition naming it (a scene's instances,
    /// an objectdef's parts).
    yields: u64,
    /// Those its own definitions make on the way, every target's
    /// included.
    defined: u64,
}

impl Load {
    /// Resolves and reads the `file=` target `name` named in the file at
    /// `from`; `at` is where the reference is.
    fn target(
        &mut self,
        from: &Path,
        name: &str,
        at: impl Fn() -> Location,
    ) -> Result<(Resolved, Rc<str>), SceneError> {
        let folder = files::parent_of(from);
        let refused = |e: FileError, target: PathBuf| match e {
            FileError::Io { source, .. } => SceneError::MissingFile {
                at: at(),
                target,
                source,
            },
            other => SceneError::Refused {
                at: at(),
                what: "file= target",
                reference: name.to_owned(),
                source: Box::new(other),
            },
        };
        let resolved = self
            .scope
            .resolve(folder, name)
            .map_err(|e| refused(e, folder.join(name)))?;
        if let Some(text) = self.texts.get(&resolved.real) {
            return Ok((resolved, text.clone()));
        }
        let bytes = self
            .scope
            .read(&resolved)
            .map_err(|e| refused(e, resolved.path.clone()))?;
        let text: Rc<str> = decode(bytes, &resolved.path)?.into();
        self.texts.insert(resolved.real.clone(), text.clone());
        Ok((resolved, text))
    }

    /// The error for a count past [`MAX_TRIANGLES`] at `offset` of `source`.
    fn check(source: &SourceText, count: u64, offset: usize) -> Result<(), SceneError> {
        if count > MAX_TRIANGLES as u64 {
            return Err(SceneError::TooManyTriangles {
                at: source.locate(offset),
                count,
                limit: MAX_TRIANGLES,
            });
        }
        Ok(())
    }

    /// Counts the triangles of a file's tree before any is made: a
    /// scene's instances and definitions may each make at most
    /// [`MAX_TRIANGLES`]. Problems other than the count (a target
    /// missing, a cycle, a bad element) count nothing here and are
    /// reported by the expansion, in document order.
    fn count_tree(&mut self, source: &SourceText, root: &XmlElement) -> Result<Count, SceneError> {
        match root.name.as_str() {
            "scene" => {
                let mut defs: HashMap<&str, u64> = HashMap::new();
                let mut count = Count::default();
                for child in &root.children {
                    match child.name.as_str() {
                        "head" => {
                            for def in child.children.iter().filter(|d| d.name == "objectdef") {
                                let (own, defined) = self.count_objectdef(source, def)?;
                                count.defined = count.defined.saturating_add(defined);
                                Load::check(source, count.defined, def.offset)?;
                                if let Some(name) = def.attribute("name") {
                                    defs.entry(name.value.as_str()).or_insert(own);
                                }
                            }
                        }
                        "body" => {
                            count.yields = count_body(source, child, &defs, count.yields)?;
                        }
                        _ => {}
                    }
                }
                Ok(count)
            }
            "objectdef" => {
                let (own, defined) = self.count_objectdef(source, root)?;
                Load::check(source, defined, root.offset)?;
                Ok(Count {
                    yields: own,
                    defined: defined - own,
                })
            }
            _ => Ok(Count::default()),
        }
    }

    /// The triangles of an objectdef's parts, and those made in all to
    /// define it (its target's definitions included).
    fn count_objectdef(
        &mut self,
        source: &SourceText,
        def: &XmlElement,
    ) -> Result<(u64, u64), SceneError> {
        let mut own: u64 = 0;
        let mut nested: u64 = 0;
        if let Some(file) = def.attribute("file") {
            let target = self.count_target(source.path, &file.value)?;
            own = target.yields;
            nested = target.defined;
        }
        for child in &def.children {
            let n = if child.name == "triangleset" {
                child
                    .children
                    .iter()
                    .filter(|c| c.name == "triangle" || c.name == "trianglenext")
                    .count()
            } else {
                Primitive::from_element_name(&child.name).map_or(0, Primitive::triangle_count)
            };
            own = own.saturating_add(n as u64);
        }
        Ok((own, own.saturating_add(nested)))
    }

    /// The count of the `file=` target `name` of the file at `from`.
    fn count_target(&mut self, from: &Path, name: &str) -> Result<Count, SceneError> {
        let no_place = || Location {
            path: from.to_owned(),
            line: 0,
            column: 0,
        };
        let Ok((resolved, text)) = self.target(from, name, no_place) else {
            return Ok(Count::default());
        };
        if self.loading.contains(&resolved.real) {
            return Ok(Count::default());
        }
        if let Some(count) = self.counts.get(&resolved.real) {
            return Ok(*count);
        }
        let source = SourceText {
            text: strip_bom(&text),
            path: &resolved.path,
        };
        let Ok(root) = parse_tree(&source) else {
            return Ok(Count::default());
        };
        self.loading.push(resolved.real.clone());
        let count = self.count_tree(&source, &root);
        self.loading.pop();
        let count = count?;
        self.counts.insert(resolved.real, count);
        Ok(count)
    }
}

/// `so_far` plus the triangles the `object`s under `element` make, each
/// checked against [`MAX_TRIANGLES`].
fn count_body(
    source: &SourceText,
    element: &XmlElement,
    defs: &HashMap<&str, u64>,
    mut so_far: u64,
) -> Result<u64, SceneError> {
    for child in &element.children {
        if child.name == "object" {
            let n = child
                .attribute("name")
                .and_then(|a| defs.get(a.value.as_str()))
                .copied()
                .unwrap_or(0);
            so_far = so_far.saturating_add(n);
            Load::check(source, so_far, child.offset)?;
        } else {
            so_far = count_body(source, child, defs, so_far)?;
        }
    }
    Ok(so_far)
}

fn parse_scene_nested(
    text: &str,
    origin: &Path,
    load: &mut Load,
    outermost: bool,
) -> Result<Scene, SceneError> {
    let source = SourceText {
        text: strip_bom(text),
        path: origin,
    };
    let root = parse_tree(&source)?;
    if outermost {
        load.count_tree(&source, &root)?;
    }
    let mut file = FileReader {
        source: &source,
        load,
    };
    if root.name != "scene" {
        return Err(file.unknown(&root, "the document (expected <scene>)"));
    }
    let mut builder = SceneBuilder::for_origin(origin);
    for child in &root.children {
        match child.name.as_str() {
            "head" => file.read_head(child, &mut builder)?,
            "body" => file.read_body_children(child, &mut builder)?,
            _ => return Err(file.unknown(child, "<scene>")),
        }
    }
    builder.build()
}

/// Reads the elements of one file.
struct FileReader<'s, 'l> {
    source: &'s SourceText<'s>,
    load: &'l mut Load,
}

/// Which colour attribute is being read.
#[derive(Clone, Copy, PartialEq)]
enum ColourKind {
    Emission,
    Reflectivity,
    Radiosity,
}

impl ColourKind {
    const ALL: [ColourKind; 3] = [
        ColourKind::Emission,
        ColourKind::Reflectivity,
        ColourKind::Radiosity,
    ];

    fn attribute(self) -> &'static str {
        match self {
            ColourKind::Emission => "emission",
            ColourKind::Reflectivity => "reflectivity",
            ColourKind::Radiosity => "radiosity",
        }
    }
}

impl FileReader<'_, '_> {
    fn at(&self, offset: usize) -> Location {
        self.source.locate(offset)
    }

    fn unknown(&self, element: &XmlElement, parent: &str) -> SceneError {
        SceneError::UnknownElement {
            at: self.at(element.offset),
            element: shown(&element.name),
            parent: shown(parent),
        }
    }

    fn required<'e>(&self, element: &'e XmlElement, name: &str) -> Result<&'e str, SceneError> {
        element
            .attribute(name)
            .map(|a| a.value.as_str())
            .ok_or_else(|| SceneError::MissingAttribute {
                at: self.at(element.offset),
                element: shown(&element.name),
                attribute: name.to_owned(),
            })
    }

    /// Parses one number of attribute `attribute` (text `text`) of `element`.
    fn number(&self, element: &XmlElement, attribute: &str, text: &str) -> Result<f64, SceneError> {
        let offset = element
            .attribute(attribute)
            .map_or(element.offset, |a| a.offset);
        let value: f64 = text.trim().parse().map_err(|_| SceneError::NotANumber {
            at: self.at(offset),
            element: element.name.clone(),
            attribute: attribute.to_owned(),
            value: shown(text),
        })?;
        if !value.is_finite() {
            return Err(SceneError::NotFinite {
                at: self.at(offset),
                element: element.name.clone(),
                attribute: attribute.to_owned(),
                value: shown(text),
            });
        }
        Ok(value)
    }

    /// An optional number attribute with a default.
    fn number_or(&self, element: &XmlElement, name: &str, default: f64) -> Result<f64, SceneError> {
        match element.attribute(name) {
            Some(a) => self.number(element, name, &a.value),
            None => Ok(default),
        }
    }

    /// Three comma-separated numbers of attribute `name`.
    fn triple(&self, element: &XmlElement, name: &str) -> Result<Option<[f64; 3]>, SceneError> {
        let Some(attribute) = element.attribute(name) else {
            return Ok(None);
        };
        let parts: Vec<&str> = attribute.value.split(',').collect();
        if parts.len() != 3 {
            return Err(SceneError::ComponentCount {
                at: self.at(attribute.offset),
                element: element.name.clone(),
                attribute: name.to_owned(),
                value: shown(&attribute.value),
                count: parts.len(),
            });
        }
        let mut out = [0.0; 3];
        for (slot, part) in out.iter_mut().zip(parts) {
            *slot = self.number(element, name, part)?;
        }
        Ok(Some(out))
    }

    fn colour(&self, element: &XmlElement, kind: ColourKind) -> Result<Option<Rgb>, SceneError> {
        let name = kind.attribute();
        let Some(rgb) = self.triple(element, name)? else {
            return Ok(None);
        };
        let attribute = element.attribute(name).expect("attribute was read");
        if rgb.iter().any(|&c| c < 0.0) {
            return Err(SceneError::NegativeColour {
                at: self.at(attribute.offset),
                element: element.name.clone(),
                attribute: name.to_owned(),
                value: shown(&attribute.value),
            });
        }
        if kind == ColourKind::Reflectivity && rgb.iter().any(|&c| c > 1.0) {
            return Err(SceneError::ReflectivityAboveOne {
                at: self.at(attribute.offset),
                element: element.name.clone(),
                value: shown(&attribute.value),
            });
        }
        Ok(Some(Rgb(rgb)))
    }

    /// `inherited` with the colours `element` sets replaced.
    fn material(&self, element: &XmlElement, inherited: Material) -> Result<Material, SceneError> {
        let mut material = inherited;
        for kind in ColourKind::ALL {
            if let Some(rgb) = self.colour(element, kind)? {
                match kind {
                    ColourKind::Emission => material.emission = rgb,
                    ColourKind::Reflectivity => material.reflectivity = rgb,
                    ColourKind::Radiosity => material.radiosity = rgb,
                }
            }
        }
        Ok(material)
    }

    fn vector(&self, element: &XmlElement, name: &str) -> Result<Option<DVec3>, SceneError> {
        Ok(self.triple(element, name)?.map(DVec3::from_array))
    }

    fn read_head(
        &mut self,
        head: &XmlElement,
        builder: &mut SceneBuilder,
    ) -> Result<(), SceneError> {
        for child in &head.children {
            match child.name.as_str() {
                "objectdef" => {
                    let name = self.required(child, "name")?.to_owned();
                    let parts = self.read_objectdef(child)?;
                    builder.define_at(&name, parts, || self.at(child.offset))?;
                }
                "camera" => builder.set_camera(self.read_camera(child)?),
                _ => return Err(self.unknown(child, "<head>")),
            }
        }
        Ok(())
    }

    fn read_camera(&self, element: &XmlElement) -> Result<Camera, SceneError> {
        let missing = |attribute: &str| SceneError::MissingAttribute {
            at: self.at(element.offset),
            element: element.name.clone(),
            attribute: attribute.to_owned(),
        };
        let eye = self.vector(element, "eye")?.ok_or_else(|| missing("eye"))?;
        let target = self
            .vector(element, "target")?
            .ok_or_else(|| missing("target"))?;
        let up = self.vector(element, "up")?.unwrap_or(DVec3::Y);
        let fov = self.required(element, "fov")?;
        let fov_y_degrees = self.number(element, "fov", fov)?;
        Ok(Camera {
            eye,
            target,
            up,
            fov_y_degrees,
        })
    }

    /// The parts of an objectdef: those of its `file=` target, then those of
    /// its own children.
    fn read_objectdef(&mut self, def: &XmlElement) -> Result<Vec<Part>, SceneError> {
        let mut parts = Vec::new();
        if let Some(file) = def.attribute("file") {
            parts.extend(self.read_definition_file(&file.value, file.offset)?);
        }
        for child in &def.children {
            if child.name == "triangleset" {
                parts.push(self.read_triangleset(child)?);
            } else if let Some(primitive) = Primitive::from_element_name(&child.name) {
                let material = self.material(child, Material::default())?;
                parts.push(primitive.part(material));
            } else {
                return Err(self.unknown(child, "<objectdef>"));
            }
        }
        Ok(parts)
    }

    /// Reads a definition from another file (relative to this file's
    /// folder), named by the `file=` attribute at `offset`.
    fn read_definition_file(&mut self, file: &str, offset: usize) -> Result<Vec<Part>, SceneError> {
        let source = self.source;
        let (target, text) = self
            .load
            .target(source.path, file, || source.locate(offset))?;
        let key = target.real;
        if let Some(first) = self.load.loading.iter().position(|p| *p == key) {
            let mut chain: Vec<String> = self.load.loading[first..]
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            chain.push(key.display().to_string());
            return Err(SceneError::FileCycle {
                at: self.at(offset),
                chain: chain.join(" -> "),
            });
        }
        self.load.loading.push(key);
        let result = read_definition_text(&text, &target.path, self.load);
        self.load.loading.pop();
        result
    }

    fn read_triangleset(&self, set: &XmlElement) -> Result<Part, SceneError> {
        let name = set
            .attribute("name")
            .map_or_else(|| "triangleset".to_owned(), |a| a.value.clone());
        let set_material = self.material(set, Material::default())?;
        let mut triangles: Vec<Triangle> = Vec::new();
        // The last triangle and how many trianglenext followed it.
        let mut strip: Option<(Triangle, usize)> = None;
        for child in &set.children {
            match child.name.as_str() {
                "triangle" => {
                    let vertices = self.read_vertices(child, 3)?;
                    let triangle = Triangle {
                        vertices: [vertices[0], vertices[1], vertices[2]],
                        material: self.material(child, set_material)?,
                    };
                    triangles.push(triangle);
                    strip = Some((triangle, 0));
                }
                "trianglenext" => {
                    let Some((previous, count)) = strip else {
                        return Err(SceneError::StripWithoutTriangle {
                            at: self.at(child.offset),
                        });
                    };
                    let new_vertex = self.read_vertices(child, 1)?[0];
                    let count = count + 1;
                    let mut v = previous.vertices;
                    if count % 2 == 1 {
                        v[0] = v[1];
                        v[1] = new_vertex;
                    } else {
                        v[0] = v[2];
                        v[2] = new_vertex;
                    }
                    let triangle = Triangle {
                        vertices: v,
                        material: self.material(child, previous.material)?,
                    };
                    triangles.push(triangle);
                    strip = Some((triangle, count));
                }
                _ => return Err(self.unknown(child, "<triangleset>")),
            }
        }
        Ok(Part { name, triangles })
    }

    fn read_vertices(
        &self,
        element: &XmlElement,
        expected: usize,
    ) -> Result<Vec<DVec3>, SceneError> {
        let mut vertices = Vec::with_capacity(expected);
        for child in &element.children {
            if child.name != "vertex" {
                return Err(self.unknown(child, &format!("<{}>", element.name)));
            }
            let mut xyz = [0.0; 3];
            for (slot, axis) in xyz.iter_mut().zip(["x", "y", "z"]) {
                let text = self.required(child, axis)?;
                *slot = self.number(child, axis, text)?;
            }
            vertices.push(DVec3::from_array(xyz));
        }
        if vertices.len() != expected {
            return Err(SceneError::VertexCount {
                at: self.at(element.offset),
                element: element.name.clone(),
                expected,
                found: vertices.len(),
            });
        }
        Ok(vertices)
    }

    /// A `rotate`: an angle is required (without one the 2007 program
    /// silently did not rotate), and a direction that is not zero.
    fn read_rotate(&self, element: &XmlElement) -> Result<Transform, SceneError> {
        let angle = self.required(element, "angle")?;
        let angle_degrees = self.number(element, "angle", angle)?;
        let direction = DVec3::new(
            self.number_or(element, "dx", 0.0)?,
            self.number_or(element, "dy", 0.0)?,
            self.number_or(element, "dz", 0.0)?,
        );
        if direction == DVec3::ZERO || !direction.length().is_finite() {
            return Err(SceneError::NoRotationAxis {
                at: self.at(element.offset),
                direction: format!("{},{},{}", direction.x, direction.y, direction.z),
            });
        }
        Ok(Transform::Rotate {
            angle_degrees,
            direction,
        })
    }

    fn read_body_children(
        &mut self,
        parent: &XmlElement,
        builder: &mut SceneBuilder,
    ) -> Result<(), SceneError> {
        for child in &parent.children {
            let transform = match child.name.as_str() {
                "object" => {
                    let name = self.required(child, "name")?;
                    builder.instance_at(name, || self.at(child.offset))?;
                    continue;
                }
                "translate" => Transform::Translate(DVec3::new(
                    self.number_or(child, "dx", 0.0)?,
                    self.number_or(child, "dy", 0.0)?,
                    self.number_or(child, "dz", 0.0)?,
                )),
                "scale" => Transform::Scale(DVec3::new(
                    self.number_or(child, "dx", 1.0)?,
                    self.number_or(child, "dy", 1.0)?,
                    self.number_or(child, "dz", 1.0)?,
                )),
                "rotate" => self.read_rotate(child)?,
                "shear" => Transform::Shear,
                _ => return Err(self.unknown(child, &format!("<{}>", parent.name))),
            };
            builder.push(transform);
            let result = self.read_body_children(child, builder);
            builder.pop()?;
            result?;
        }
        Ok(())
    }
}

/// The parts defined by the text of a `file=` target at `path`.
fn read_definition_text(text: &str, path: &Path, load: &mut Load) -> Result<Vec<Part>, SceneError> {
    let source = SourceText {
        text: strip_bom(text),
        path,
    };
    let root = parse_tree(&source)?;
    match root.name.as_str() {
        "objectdef" => {
            let mut file = FileReader {
                source: &source,
                load,
            };
            file.read_objectdef(&root)
        }
        "scene" => {
            let scene = parse_scene_nested(text, path, load, false)?;
            Ok(scene
                .entities
                .into_iter()
                .map(|e| Part {
                    name: e.name,
                    triangles: e.triangles,
                })
                .collect())
        }
        _ => {
            let file = FileReader {
                source: &source,
                load,
            };
            Err(file.unknown(&root, "the document (expected <objectdef> or <scene>)"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Scene, SceneError> {
        parse_scene(text, Path::new("unit.xml"))
    }

    const STRIP: &str = r#"<scene><head><objectdef name="s">
        <triangleset name="strip" emission="1, 0,0">
          <triangle reflectivity=".5,.5,.5">
            <vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/><vertex x="0" y="1" z="0"/>
          </triangle>
          <trianglenext><vertex x="1" y="1" z="0"/></trianglenext>
          <trianglenext radiosity="0,0,1"><vertex x="0" y="2" z="0"/></trianglenext>
          <trianglenext><vertex x="1" y="2" z="0"/></trianglenext>
        </triangleset></objectdef></head>
        <body><object name="s"/></body></scene>"#;

    #[test]
    fn trianglenext_follows_the_2007_strip_rule() {
        let scene = parse(STRIP).unwrap();
        let t: Vec<[DVec3; 3]> = scene.entities[0]
            .triangles
            .iter()
            .map(|t| t.vertices)
            .collect();
        let v = |x: f64, y: f64| DVec3::new(x, y, 0.0);
        assert_eq!(t[0], [v(0., 0.), v(1., 0.), v(0., 1.)]);
        // 1st: v0 <- v1, v1 <- new.
        assert_eq!(t[1], [v(1., 0.), v(1., 1.), v(0., 1.)]);
        // 2nd: v0 <- v2, v2 <- new.
        assert_eq!(t[2], [v(0., 1.), v(1., 1.), v(0., 2.)]);
        // 3rd: v0 <- v1, v1 <- new.
        assert_eq!(t[3], [v(1., 1.), v(1., 2.), v(0., 2.)]);
        assert_eq!(t.len(), 4);
    }

    #[test]
    fn the_innermost_colour_wins_per_attribute() {
        let scene = parse(STRIP).unwrap();
        let m: Vec<Material> = scene.entities[0]
            .triangles
            .iter()
            .map(|t| t.material)
            .collect();
        assert_eq!(m[0].emission, Rgb::new(1.0, 0.0, 0.0));
        assert_eq!(m[0].reflectivity, Rgb::splat(0.5));
        assert_eq!(m[0].radiosity, Rgb::BLACK);
        assert_eq!(m[1], m[0]);
        assert_eq!(m[2].radiosity, Rgb::new(0.0, 0.0, 1.0));
        assert_eq!(m[3].radiosity, Rgb::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn primitives_are_named_by_their_element() {
        let scene = parse(
            r#"<scene><head><objectdef name="o"><cuboid/><globe emission="1,1,1"/>
            <triangleset><triangle><vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/>
            <vertex x="0" y="1" z="0"/></triangle></triangleset></objectdef></head>
            <body><object name="o"/></body></scene>"#,
        )
        .unwrap();
        let names: Vec<&str> = scene.entities.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["cuboid", "globe", "triangleset"]);
        assert_eq!(
            scene.entities[1].triangles[0].material.emission,
            Rgb::splat(1.0)
        );
        assert_eq!(scene.entities[0].triangles[0].material, Material::default());
    }

    #[test]
    fn missing_transform_components_take_their_neutral_values() {
        let scene = parse(
            r#"<scene><head><objectdef name="o"><cuboid/></objectdef></head><body>
            <translate dy="2"><scale dx="3"><rotate angle="0" dz="1"><shear dx="5">
            <object name="o"/></shear></rotate></scale></translate></body></scene>"#,
        )
        .unwrap();
        let (lo, hi) = bounds(&scene);
        assert_eq!(lo, DVec3::new(-1.5, 1.5, -0.5));
        assert_eq!(hi, DVec3::new(1.5, 2.5, 0.5));
    }

    fn bounds(scene: &Scene) -> (DVec3, DVec3) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for t in scene.triangles() {
            for v in t.vertices {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        (lo, hi)
    }

    #[test]
    fn the_camera_extension_is_read() {
        let scene = parse(
            r#"<scene><head><camera eye="0, 1, 5" target="0,1,0" fov="40"/>
            <objectdef name="o"><cuboid/></objectdef></head><body><object name="o"/></body></scene>"#,
        )
        .unwrap();
        let camera = scene.camera.unwrap();
        assert_eq!(camera.eye, DVec3::new(0.0, 1.0, 5.0));
        assert_eq!(camera.up, DVec3::Y);
        assert_eq!(camera.fov_y_degrees, 40.0);
    }

    #[test]
    fn degenerate_triangles_are_dropped_and_counted() {
        let scene = parse(
            r#"<scene><head><objectdef name="o"><triangleset>
            <triangle><vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/><vertex x="0" y="1" z="0"/></triangle>
            <triangle><vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/><vertex x="2" y="0" z="0"/></triangle>
            </triangleset></objectdef></head><body><object name="o"/>
            <translate dx="5"><object name="o"/></translate></body></scene>"#,
        )
        .unwrap();
        assert_eq!(scene.triangle_count(), 2);
        assert_eq!(scene.degenerate_dropped, 2);
    }

    /// 20,000 objectdefs took 5.8 s to load (5,000: 0.48 s): the line and
    /// column of every objectdef and object were found, each by a scan of
    /// the file up to it, although only an error needs them.
    #[test]
    fn a_valid_scene_finds_no_line_and_column() {
        let count = 2000;
        let mut text = String::from("<scene><head>");
        for k in 0..count {
            text.push_str(&format!(
                "<objectdef name=\"o{k}\"><cuboid reflectivity=\".5,.5,.5\"/></objectdef>\n"
            ));
        }
        text.push_str("</head><body>");
        for k in 0..count {
            text.push_str(&format!(
                "<translate dx=\"{k}\"><rotate angle=\"10\" dy=\"1\"><object name=\"o{k}\"/></rotate></translate>\n"
            ));
        }
        text.push_str("</body></scene>");
        super::super::xml_tree::LOCATED.with(|n| n.set(0));
        let scene = parse(&text).unwrap();
        assert_eq!(scene.entities.len(), count);
        assert_eq!(super::super::xml_tree::LOCATED.with(|n| n.get()), 0);
        // An error still names its place.
        let broken = text.replace("<object name=\"o1999\"/>", "<object name=\"nothing\"/>");
        let message = parse(&broken).unwrap_err().to_string();
        assert!(message.contains(&format!(":{}:", 2 * count)), "{message}");
    }

    #[test]
    fn long_values_are_cut_in_messages() {
        let long = "7".repeat(10_000) + "x";
        let text = format!(
            "<scene><head><objectdef name=\"o\"><cuboid reflectivity=\"{long},0,0\"/></objectdef></head><body><object name=\"o\"/></body></scene>"
        );
        let message = parse(&text).unwrap_err().to_string();
        assert!(message.len() < 400, "{} bytes", message.len());
        assert!(message.contains("10001 bytes in all"), "{message}");
        assert_eq!(shown("short"), "short");
    }

    #[test]
    fn invalid_utf8_is_reported_with_line_column_and_byte() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("latin1.xml");
        std::fs::write(&path, b"<scene>\n  <head name=\"caf\xe9\"/></scene>").unwrap();
        let message = load_scene(&path).unwrap_err().to_string();
        assert!(message.contains("latin1.xml:2:18"), "{message}");
        assert!(message.contains("byte 25"), "{message}");
        assert!(message.contains("0xe9"), "{message}");
    }

    #[test]
    fn a_rotation_needs_an_angle_and_an_axis() {
        let with = |rotate: &str| {
            format!(
                "<scene><head><objectdef name=\"o\"><cuboid/></objectdef></head><body>\n{rotate}<object name=\"o\"/></rotate></body></scene>"
            )
        };
        let no_angle = parse(&with("<rotate dy=\"1\">")).unwrap_err().to_string();
        assert!(
            no_angle.contains(":2:1") && no_angle.contains("no attribute angle"),
            "{no_angle}"
        );
        for zero in [
            "<rotate angle=\"90\">",
            "<rotate angle=\"90\" dx=\"0\" dy=\"0\" dz=\"0\">",
        ] {
            let message = parse(&with(zero)).unwrap_err().to_string();
            assert!(
                message.contains(":2:1") && message.contains("no axis"),
                "{message}"
            );
        }
        assert!(parse(&with("<rotate angle=\"90\" dz=\"2\">")).is_ok());
    }
}

//! What the GPU draws, built on the CPU: triangles with tone-mapped linear
//! colours at their vertices, the edges of every patch and its corners as
//! instances for the line and point quads, all positioned relative to the
//! centre of the scene's bounding box (f32 keeps its precision there).
//!
//! The colours come from the mesh's materials (reflectivity, emission) or
//! from the radiosity through [`crate::mesh::vertex_colors`] (flat,
//! interpolated, two-level), so the picture and the exports colour the
//! same vertices the same way.

use super::tone::{ToneMap, ToneScale};
use super::{ColorSource, RenderError};
use crate::mesh::vertex_colors::{colored_mesh, ColorMode, ColoredMesh, VertexColorOptions};
use crate::mesh::Mesh;
use crate::scene::Rgb;
use glam::DVec3;

/// A vertex of a filled triangle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FillVertex {
    /// Position relative to [`DrawGeometry::origin`].
    pub position: [f32; 3],
    /// Linear display colour in [0, 1].
    pub color: [f32; 3],
}

/// One edge of a triangle, drawn as a quad of the line width.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct EdgeInstance {
    /// Start, relative to the origin.
    pub start: [f32; 3],
    /// End, relative to the origin.
    pub end: [f32; 3],
    /// Colour at the start.
    pub start_color: [f32; 3],
    /// Colour at the end.
    pub end_color: [f32; 3],
    /// The triangle's normal (for back-face culling).
    pub normal: [f32; 3],
}

/// One corner of a triangle, drawn as a square of the point size.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PointInstance {
    /// Position relative to the origin.
    pub position: [f32; 3],
    /// Colour.
    pub color: [f32; 3],
    /// The triangle's normal (for back-face culling).
    pub normal: [f32; 3],
}

/// Everything one colouring of a mesh needs on the GPU, in every mode.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DrawGeometry {
    /// What positions are relative to (the bounding box's centre).
    pub origin: DVec3,
    /// Smallest corner of the bounding box (world space).
    pub min: DVec3,
    /// Largest corner of the bounding box (world space).
    pub max: DVec3,
    /// Vertices of the filled triangles.
    pub fill_vertices: Vec<FillVertex>,
    /// Triangles as indices into `fill_vertices`.
    pub fill_indices: Vec<u32>,
    /// Edges of every patch (each patch draws its own three).
    pub edges: Vec<EdgeInstance>,
    /// Corners of every patch.
    pub points: Vec<PointInstance>,
    /// Patch outlines drawn over the filled triangles (the viewer's
    /// "interpolated with patch colours"); empty otherwise.
    pub overlay_edges: Vec<EdgeInstance>,
}

/// The per-patch values and the display colours of a colour source: which
/// array is tone mapped and how.
fn colored_for(
    mesh: &Mesh,
    mode: ColorMode,
    values: &[Rgb],
    tone: &ToneMap,
    crease: &VertexColorOptions,
) -> Result<(ColoredMesh, Vec<[f32; 3]>), RenderError> {
    let colored = colored_mesh(mesh, values, mode, crease).map_err(RenderError::Colors)?;
    let colors = colored
        .colors
        .iter()
        .map(|&c| tone.apply(c).map(|v| v as f32))
        .collect();
    Ok((colored, colors))
}

/// Tone and colour settings that [`DrawGeometry::build`] needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorSettings {
    /// What the colours show.
    pub source: ColorSource,
    /// Radiosity (and emission) is multiplied by this before clamping.
    pub exposure: f64,
    /// Clamp, or scale to the brightest patch first.
    pub tone: ToneScale,
    /// Crease angle of the interpolation, degrees.
    pub crease_angle_degrees: f64,
}

impl DrawGeometry {
    /// The geometry of `mesh` coloured by `settings`; `radiosity` has one
    /// value per patch (used by the radiosity sources).
    pub fn build(
        mesh: &Mesh,
        radiosity: &[Rgb],
        settings: &ColorSettings,
    ) -> Result<DrawGeometry, RenderError> {
        if mesh.patch_count() == 0 {
            return Err(RenderError::NothingToDraw);
        }
        if radiosity.len() != mesh.patch_count() {
            return Err(RenderError::Colors(
                crate::mesh::vertex_colors::VertexColorError::RadiosityLength {
                    got: radiosity.len(),
                    patches: mesh.patch_count(),
                },
            ));
        }
        let crease = VertexColorOptions {
            crease_angle_degrees: settings.crease_angle_degrees,
        };
        let tone = |values: &[Rgb]| {
            ToneMap::new(settings.exposure, settings.tone, values).map_err(RenderError::Colors)
        };
        let reflectivity: Vec<Rgb> = mesh
            .patches()
            .iter()
            .map(|p| p.material.reflectivity)
            .collect();
        let emission: Vec<Rgb> = mesh.patches().iter().map(|p| p.material.emission).collect();
        let identity = ToneMap { factor: 1.0 };
        // (fill mesh, its colours, outline mesh, its colours, overlay)
        let (fill, fill_colors, outline) = match settings.source {
            ColorSource::Reflectivity => {
                let (m, c) = colored_for(mesh, ColorMode::Flat, &reflectivity, &identity, &crease)?;
                (m, c, None)
            }
            ColorSource::Emission => {
                let (m, c) =
                    colored_for(mesh, ColorMode::Flat, &emission, &tone(&emission)?, &crease)?;
                (m, c, None)
            }
            ColorSource::Both => {
                let emission_tone = tone(&emission)?;
                let both: Vec<Rgb> = reflectivity
                    .iter()
                    .zip(&emission)
                    .map(|(r, e)| {
                        let e = emission_tone.apply(*e);
                        Rgb::new(r[0] + e[0], r[1] + e[1], r[2] + e[2])
                    })
                    .collect();
                let (m, c) = colored_for(mesh, ColorMode::Flat, &both, &identity, &crease)?;
                (m, c, None)
            }
            ColorSource::Flat
            | ColorSource::Interpolated
            | ColorSource::TwoLevel
            | ColorSource::InterpolatedWithPatches => {
                let t = tone(radiosity)?;
                let mode = match settings.source {
                    ColorSource::Flat => ColorMode::Flat,
                    ColorSource::TwoLevel => ColorMode::TwoLevel,
                    _ => ColorMode::Interpolated,
                };
                let (m, c) = colored_for(mesh, mode, radiosity, &t, &crease)?;
                // Edges and corners are the patches', not the two-level fans'.
                let outline = if mode == ColorMode::TwoLevel {
                    Some(colored_for(
                        mesh,
                        ColorMode::Interpolated,
                        radiosity,
                        &t,
                        &crease,
                    )?)
                } else {
                    None
                };
                (m, c, outline)
            }
        };
        let (min, max) = mesh.bounding_box();
        let origin = (min + max) * 0.5;
        let relative = |p: DVec3| (p - origin).as_vec3().to_array();
        let mut geometry = DrawGeometry {
            origin,
            min,
            max,
            fill_vertices: fill
                .positions
                .iter()
                .zip(&fill_colors)
                .map(|(&p, &color)| FillVertex {
                    position: relative(p),
                    color,
                })
                .collect(),
            fill_indices: fill.triangles.iter().flatten().copied().collect(),
            ..DrawGeometry::default()
        };
        let (outline_mesh, outline_colors) = match &outline {
            Some((m, c)) => (m, c.as_slice()),
            None => (&fill, fill_colors.as_slice()),
        };
        let (edges, points) = outline_instances(outline_mesh, outline_colors, origin);
        geometry.edges = edges;
        geometry.points = points;
        if settings.source == ColorSource::InterpolatedWithPatches {
            let t = tone(radiosity)?;
            let (flat, flat_colors) = colored_for(mesh, ColorMode::Flat, radiosity, &t, &crease)?;
            geometry.overlay_edges = outline_instances(&flat, &flat_colors, origin).0;
        }
        Ok(geometry)
    }
}

/// Edge and corner instances of every triangle of `mesh`.
fn outline_instances(
    mesh: &ColoredMesh,
    colors: &[[f32; 3]],
    origin: DVec3,
) -> (Vec<EdgeInstance>, Vec<PointInstance>) {
    let mut edges = Vec::with_capacity(3 * mesh.triangles.len());
    let mut points = Vec::with_capacity(3 * mesh.triangles.len());
    let relative = |p: DVec3| (p - origin).as_vec3().to_array();
    for tri in &mesh.triangles {
        let p = tri.map(|v| mesh.positions[v as usize]);
        let normal = (p[1] - p[0])
            .cross(p[2] - p[0])
            .normalize_or_zero()
            .as_vec3()
            .to_array();
        for k in 0..3 {
            let (a, b) = (tri[k] as usize, tri[(k + 1) % 3] as usize);
            edges.push(EdgeInstance {
                start: relative(mesh.positions[a]),
                end: relative(mesh.positions[b]),
                start_color: colors[a],
                end_color: colors[b],
                normal,
            });
            points.push(PointInstance {
                position: relative(mesh.positions[a]),
                color: colors[a],
                normal,
            });
        }
    }
    (edges, points)
}

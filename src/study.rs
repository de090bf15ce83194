//! Measuring rrv against known answers: line plots of error against cost
//! (SVG or PNG, written atomically), and the per-patch form-factor error
//! behind the accuracy study (`examples/accuracy_study.rs`, `rrv compare`).
//!
//! The per-patch measure is the one the 2007 program was judged by: for
//! every patch of a closed box and every face it sees, the hemicube's
//! factor from the patch to that face against the analytic point-to-face
//! factor at the patch's centroid (where the hemicube stands). A CPU
//! hemicube on the same pixel grid ([`box_hemicube_face_factors`]) shoots a
//! ray through every pixel centre of the box, so the weight tables can be
//! compared without the rasterizer: the exact Cohen–Greenberg table against
//! the 2007 program's, which misses one power of r^2
//! ([`HemicubeTable::Weights2007`]).

use crate::formfactor::analytic::point_to_polygon;
use crate::formfactor::hemicube::{HemicubeError, HemicubeWeights};
use crate::mesh::Mesh;
use crate::scene::Scene;
use glam::DVec3;
use plotters::prelude::*;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// What can go wrong while plotting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// The file name has no extension rrv can plot to.
    #[error("{}: unknown plot format (use .svg or .png)", .0.display())]
    UnknownFormat(PathBuf),
    /// No TrueType font to draw text with was found.
    #[error(
        "no TrueType font found to draw plot text (set RRV_FONT to a .ttf file; looked in {0})"
    )]
    NoFont(String),
    /// Drawing failed.
    #[error("drawing the plot failed: {0}")]
    Draw(String),
    /// Writing the file failed.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// The plot formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlotFormat {
    /// Scalable vector graphics.
    Svg,
    /// Portable network graphics.
    Png,
}

impl PlotFormat {
    /// The format a file name asks for, by its extension.
    pub fn from_path(path: &Path) -> Result<PlotFormat, PlotError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("svg") => Ok(PlotFormat::Svg),
            Some("png") => Ok(PlotFormat::Png),
            _ => Err(PlotError::UnknownFormat(path.to_path_buf())),
        }
    }
}

/// One line of a plot.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// The legend entry.
    pub label: String,
    /// (x, y) points; points a log axis cannot show (<= 0) are skipped.
    pub points: Vec<(f64, f64)>,
}

/// One panel: axes, labels and lines.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    /// The caption above the panel.
    pub title: String,
    /// The x axis label.
    pub x_label: String,
    /// The y axis label.
    pub y_label: String,
    /// Logarithmic x axis.
    pub log_x: bool,
    /// Logarithmic y axis.
    pub log_y: bool,
    /// The lines.
    pub series: Vec<Series>,
}

const FONT_CANDIDATES: [&str; 5] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// Registers a TrueType font as plotters' `sans-serif` once: `RRV_FONT`,
/// else the first of a few usual system paths.
fn ensure_font() -> Result<(), PlotError> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let mut paths: Vec<PathBuf> = Vec::new();
        if let Some(p) = std::env::var_os("RRV_FONT") {
            paths.push(PathBuf::from(p));
        }
        paths.extend(FONT_CANDIDATES.iter().map(PathBuf::from));
        for path in &paths {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(paths
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "))
    })
    .clone()
    .map_err(PlotError::NoFont)
}

/// Writes `panels` side by side to `path` (format by extension), through
/// [`crate::atomic_file`]. Each panel is 640 x 480 pixels.
pub fn write_panels(path: &Path, panels: &[Panel]) -> Result<(), PlotError> {
    let format = PlotFormat::from_path(path)?;
    ensure_font()?;
    let size = (640 * panels.len().max(1) as u32, 480u32);
    let io = |source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    };
    let bytes: Vec<u8> = match format {
        PlotFormat::Svg => {
            let mut text = String::new();
            {
                let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
                draw_panels(&root, panels)?;
                root.present().map_err(|e| PlotError::Draw(e.to_string()))?;
            }
            text.into_bytes()
        }
        PlotFormat::Png => {
            let mut pixels = vec![0u8; (size.0 * size.1 * 3) as usize];
            {
                let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
                draw_panels(&root, panels)?;
                root.present().map_err(|e| PlotError::Draw(e.to_string()))?;
            }
            let mut png = Vec::new();
            image::codecs::png::PngEncoder::new(&mut png)
                .write_image(&pixels, size.0, size.1, image::ExtendedColorType::Rgb8)
                .map_err(|e| PlotError::Draw(e.to_string()))?;
            png
        }
    };
    crate::atomic_file::write_atomically(path, |out| out.write_all(&bytes)).map_err(io)
}

use image::ImageEncoder as _;

fn draw_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    panels: &[Panel],
) -> Result<(), PlotError> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| PlotError::Draw(e.to_string());
    root.fill(&WHITE).map_err(err)?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel)?;
    }
    Ok(())
}

/// The axis range of `values`, padded, positive for a log axis.
fn axis_range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        if v.is_finite() && (!log || v > 0.0) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !lo.is_finite() {
        return if log { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        if hi <= lo {
            (lo / 2.0, hi * 2.0)
        } else {
            (lo / 1.5, hi * 1.5)
        }
    } else if hi <= lo {
        (lo - 1.0, hi + 1.0)
    } else {
        let pad = 0.05 * (hi - lo);
        (lo - pad, hi + pad)
    }
}

/// Series of at most this many points have them marked.
const MARKED_POINTS: usize = 20;

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), PlotError> {
    let keep = |&(x, y): &(f64, f64)| {
        x.is_finite() && y.is_finite() && (!panel.log_x || x > 0.0) && (!panel.log_y || y > 0.0)
    };
    let points: Vec<Vec<(f64, f64)>> = panel
        .series
        .iter()
        .map(|s| s.points.iter().copied().filter(keep).collect())
        .collect();
    let x = axis_range(points.iter().flatten().map(|p| p.0), panel.log_x);
    let y = axis_range(points.iter().flatten().map(|p| p.1), panel.log_y);
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64);
    // The four axis kinds are four chart types; one macro draws them all.
    macro_rules! draw {
        ($xr:expr, $yr:expr) => {{
            let mut chart = builder
                .build_cartesian_2d($xr, $yr)
                .map_err(|e| PlotError::Draw(e.to_string()))?;
            chart
                .configure_mesh()
                .x_desc(panel.x_label.as_str())
                .y_desc(panel.y_label.as_str())
                .x_label_formatter(&|v| format_tick(*v))
                .y_label_formatter(&|v| format_tick(*v))
                .draw()
                .map_err(|e| PlotError::Draw(e.to_string()))?;
            for (k, (series, pts)) in panel.series.iter().zip(&points).enumerate() {
                let colour = Palette99::pick(k).to_rgba();
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
                    .map_err(|e| PlotError::Draw(e.to_string()))?
                    .label(series.label.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
                // A series of a few points (one per run) is drawn with its
                // points marked, so that a single point shows too.
                if pts.len() <= MARKED_POINTS {
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))
                        .map_err(|e| PlotError::Draw(e.to_string()))?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(|e| PlotError::Draw(e.to_string()))?;
        }};
    }
    match (panel.log_x, panel.log_y) {
        (true, true) => draw!((x.0..x.1).log_scale(), (y.0..y.1).log_scale()),
        (true, false) => draw!((x.0..x.1).log_scale(), y.0..y.1),
        (false, true) => draw!(x.0..x.1, (y.0..y.1).log_scale()),
        (false, false) => draw!(x.0..x.1, y.0..y.1),
    }
    Ok(())
}

fn format_tick(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e4 || v.abs() < 1e-2 {
        format!("{v:.0e}")
    } else {
        format!("{v}")
    }
}

/// Which delta form factors a CPU hemicube uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HemicubeTable {
    /// The exact Cohen–Greenberg table, normalized (rrv's default).
    Exact,
    /// The 2007 program's table: top dA / (pi r^2), side z dA / (pi r^2)
    /// (one power of r^2 = x^2 + y^2 + 1 missing), normalized to sum 1.
    Weights2007,
}

/// The weights of one hemicube cell in the layout of
/// [`HemicubeWeights::cell_weights`] (`N x 3N`: top face, then the four side
/// faces of `N/2` rows, row 0 farthest from the receiving plane).
pub fn hemicube_table(resolution: u32, table: HemicubeTable) -> Result<Vec<f64>, HemicubeError> {
    match table {
        HemicubeTable::Exact => Ok(HemicubeWeights::new(resolution, true)?
            .cell_weights()
            .iter()
            .map(|&w| w as f64)
            .collect()),
        HemicubeTable::Weights2007 => {
            // Validates the resolution the same way.
            HemicubeWeights::new(resolution, false)?;
            let n = resolution as usize;
            let pixel = 2.0 / n as f64;
            let da = pixel * pixel;
            let centre = |i: usize| -1.0 + (i as f64 + 0.5) * pixel;
            let mut w = vec![0.0; 3 * n * n];
            for py in 0..n {
                for px in 0..n {
                    let r2 = centre(px).powi(2) + centre(py).powi(2) + 1.0;
                    w[py * n + px] = da / (PI * r2);
                }
            }
            for face in 0..4 {
                for py in 0..n / 2 {
                    let z = 1.0 - (py as f64 + 0.5) * pixel;
                    for px in 0..n {
                        let r2 = centre(px).powi(2) + z * z + 1.0;
                        w[n * n + face * (n / 2) * n + py * n + px] = z * da / (PI * r2);
                    }
                }
            }
            let sum: f64 = w.iter().sum();
            w.iter_mut().for_each(|x| *x /= sum);
            Ok(w)
        }
    }
}

/// The direction through the centre of every pixel of a hemicube cell at
/// `point`... in the receiver's frame (u, v, n), in the cell layout.
fn pixel_directions(resolution: u32) -> Vec<DVec3> {
    let n = resolution as usize;
    let pixel = 2.0 / n as f64;
    let centre = |i: usize| -1.0 + (i as f64 + 0.5) * pixel;
    let mut dirs = Vec::with_capacity(3 * n * n);
    for py in 0..n {
        for px in 0..n {
            dirs.push(DVec3::new(centre(px), centre(py), 1.0));
        }
    }
    // +u, -u, +v, -v: a across the face, z up the normal.
    for face in 0..4 {
        for py in 0..n / 2 {
            let z = 1.0 - (py as f64 + 0.5) * pixel;
            for px in 0..n {
                let a = centre(px);
                dirs.push(match face {
                    0 => DVec3::new(1.0, a, z),
                    1 => DVec3::new(-1.0, a, z),
                    2 => DVec3::new(a, 1.0, z),
                    _ => DVec3::new(a, -1.0, z),
                });
            }
        }
    }
    dirs
}

/// For every patch of `mesh` (inside the unit cube `[0, 1]^3`), its
/// factors to the cube's six faces by [`box_hemicube_face_factors`] with
/// `table` at `resolution`, the hemicube turned as the GPU engine turns it.
pub fn unit_cube_hemicube_rows(
    mesh: &Mesh,
    resolution: u32,
    table: HemicubeTable,
) -> Result<Vec<[f64; 6]>, HemicubeError> {
    let weights = hemicube_table(resolution, table)?;
    use rayon::prelude::*;
    Ok(mesh
        .patches()
        .par_iter()
        .map(|p| {
            box_hemicube_face_factors(
                p.centroid,
                p.normal,
                DVec3::ZERO,
                DVec3::ONE,
                resolution,
                &weights,
                crate::formfactor::gpu::FRAME_ROTATION,
            )
        })
        .collect())
}

/// The factors from a point inside the axis-aligned box `[lo, hi]` (on a
/// face, `normal` pointing in) to the box's six faces, ordered
/// x-low, x-high, y-low, y-high, z-low, z-high, found by a CPU hemicube:
/// a ray through each pixel centre, the weight of `table` (from
/// [`hemicube_table`]) added to the face it leaves the box through. The
/// hemicube is turned by `frame_angle` about the normal.
pub fn box_hemicube_face_factors(
    point: DVec3,
    normal: DVec3,
    lo: DVec3,
    hi: DVec3,
    resolution: u32,
    table: &[f64],
    frame_angle: f64,
) -> [f64; 6] {
    let n = normal.normalize();
    let helper = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let u0 = n.cross(helper).normalize();
    let v0 = n.cross(u0);
    let (s, c) = frame_angle.sin_cos();
    let u = u0 * c + v0 * s;
    let v = n.cross(u);
    let mut out = [0.0; 6];
    for (local, w) in pixel_directions(resolution).iter().zip(table) {
        let d = u * local.x + v * local.y + n * local.z;
        let mut best = (f64::INFINITY, 0usize);
        for axis in 0..3 {
            let (t, face) = if d[axis] > 0.0 {
                ((hi[axis] - point[axis]) / d[axis], 2 * axis + 1)
            } else if d[axis] < 0.0 {
                ((lo[axis] - point[axis]) / d[axis], 2 * axis)
            } else {
                continue;
            };
            if t < best.0 {
                best = (t, face);
            }
        }
        out[best.1] += w;
    }
    out
}

/// The analytic factor from each patch's centroid to each entity of the
/// scene (the sum of [`point_to_polygon`] over the entity's triangles),
/// `result[patch][entity]`; zero to the patch's own entity.
pub fn analytic_patch_to_entity(mesh: &Mesh, scene: &Scene) -> Vec<Vec<f64>> {
    mesh.patches()
        .iter()
        .map(|p| {
            scene
                .entities
                .iter()
                .enumerate()
                .map(|(k, e)| {
                    if k == p.entity.0 as usize {
                        return 0.0;
                    }
                    e.triangles
                        .iter()
                        .map(|t| point_to_polygon(p.centroid, p.normal, &t.vertices))
                        .sum()
                })
                .collect()
        })
        .collect()
}

/// Summary of relative errors of (patch, face) factors.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct RelativeErrorStats {
    /// Root mean square of the relative errors.
    pub rms: f64,
    /// 5th percentile.
    pub p5: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest magnitude.
    pub max_abs: f64,
    /// Number of pairs.
    pub count: usize,
}

/// Statistics of `(estimate - exact) / exact` over the pairs whose exact
/// value is at least `min_exact` (tiny factors make relative errors
/// meaningless).
pub fn relative_error_stats(
    estimate: &[Vec<f64>],
    exact: &[Vec<f64>],
    min_exact: f64,
) -> RelativeErrorStats {
    let mut errors: Vec<f64> = Vec::new();
    for (e_row, x_row) in estimate.iter().zip(exact) {
        for (&e, &x) in e_row.iter().zip(x_row) {
            if x >= min_exact {
                errors.push((e - x) / x);
            }
        }
    }
    if errors.is_empty() {
        return RelativeErrorStats {
            rms: 0.0,
            p5: 0.0,
            p95: 0.0,
            max_abs: 0.0,
            count: 0,
        };
    }
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let max_abs = errors.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    errors.sort_by(f64::total_cmp);
    let pct = |p: f64| errors[((p * (errors.len() - 1) as f64).round()) as usize];
    RelativeErrorStats {
        rms,
        p5: pct(0.05),
        p95: pct(0.95),
        max_abs,
        count: errors.len(),
    }
}

/// Per-patch factors to each entity from sparse rows:
/// `result[patch][entity] = sum of row[patch] over the entity's patches`.
pub fn rows_to_entity_factors(
    mesh: &Mesh,
    rows: &[crate::formfactor::FormFactorRow],
) -> Vec<Vec<f64>> {
    let mut entity_of = vec![0usize; mesh.patch_count()];
    for (k, range) in mesh.entity_patch_ranges().iter().enumerate() {
        for i in range.clone() {
            entity_of[i as usize] = k;
        }
    }
    rows.iter()
        .map(|row| {
            let mut out = vec![0.0; mesh.entity_patch_ranges().len()];
            for (&j, &f) in row.senders().iter().zip(row.factors()) {
                out[entity_of[j as usize]] += f as f64;
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::divide;
    use crate::scene::{shapes, Material};

    #[test]
    fn exact_table_on_the_cpu_hemicube_gives_the_point_to_face_factors() {
        let scene = shapes::unit_cube_inward(Material::default());
        let mesh = divide(&scene, 0.05).unwrap();
        let exact = analytic_patch_to_entity(&mesh, &scene);
        let estimate_with = |kind: HemicubeTable| -> Vec<Vec<f64>> {
            unit_cube_hemicube_rows(&mesh, 128, kind)
                .unwrap()
                .iter()
                .map(|r| r.to_vec())
                .collect()
        };
        let estimate = estimate_with(HemicubeTable::Exact);
        for (p, row) in mesh.patches().iter().zip(&exact) {
            // The analytic row of a point on a closed box sums to 1.
            assert!(
                (row.iter().sum::<f64>() - 1.0).abs() < 1e-9,
                "{:?}",
                p.centroid
            );
        }
        let exact_stats = relative_error_stats(&estimate, &exact, 1e-3);
        let old = estimate_with(HemicubeTable::Weights2007);
        let old_stats = relative_error_stats(&old, &exact, 1e-3);
        assert!(
            exact_stats.rms < 0.01,
            "exact table rms {}",
            exact_stats.rms
        );
        assert!(old_stats.rms > 0.05, "2007 table rms {}", old_stats.rms);
        assert!(old_stats.rms > 10.0 * exact_stats.rms);
    }

    #[test]
    fn plot_formats_by_extension() {
        assert_eq!(
            PlotFormat::from_path(Path::new("a.SVG")).unwrap(),
            PlotFormat::Svg
        );
        assert_eq!(
            PlotFormat::from_path(Path::new("a.png")).unwrap(),
            PlotFormat::Png
        );
        let e = PlotFormat::from_path(Path::new("a.jpg")).unwrap_err();
        assert!(e.to_string().contains("a.jpg"));
    }
}

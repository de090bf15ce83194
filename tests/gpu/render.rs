//! Offscreen pictures: the computed Cornell box against a reference image
//! and against what its walls must look like, smoothness of interpolated
//! colours across a two-depth plane, every mode and colour on every scene,
//! and bad input through the `rrv` binary (exit 2, a message naming the
//! problem, no file left behind).
//!
//! The pictures need a GPU adapter (Mesa's software Vulkan in CI). Without
//! one the GPU tests are skipped when the environment variable `CI` is
//! unset and fail when it is set.
//!
//! `RRV_WRITE_REFERENCE=1 cargo test --test render` rewrites
//! `tests/data/cornell-reference.png` from the current code (then look at it).

use crate::common;

use glam::{DVec3, Vec4Swizzles};
use rrv::formfactor::gpu::{GpuHemicubeEngine, HemicubeParams};
use rrv::formfactor::FormFactorEngine;
use rrv::gpu::GpuContext;
use rrv::matrix::CompactCsr;
use rrv::mesh::{divide, Mesh, PatchId};
use rrv::render::camera::view_projection;
use rrv::render::tone::ToneScale;
use rrv::render::{choose_camera, ColorSource, DrawMode, Picture, RenderOptions, Renderer};
use rrv::scene::{load_scene, Camera, Entity, Material, Rgb, Scene, Triangle};
use rrv::solve::{GaussSeidel, RadiositySystem, SolveParams, Solver};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, OnceLock};

const REFERENCE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/cornell-reference.png"
);
const CORNELL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/cornell-box.xml");
/// Patch area of the computed Cornell box (mm^2).
const CORNELL_DIVIDE: f64 = 20_000.0;
/// Exposure of the Cornell pictures: the walls' radiosity is around 0.2 to
/// 0.8, the light's 17, 12, 4 clamps to white.
const CORNELL_EXPOSURE: f64 = 1.0;
const REFERENCE_SIZE: u32 = 128;

fn context() -> Option<Arc<GpuContext>> {
    common::gpu_context("render tests")
}

/// The Cornell box cut at [`CORNELL_DIVIDE`], its GPU hemicube rows, and
/// the Gauss-Seidel solution; computed once per test binary.
struct Computed {
    mesh: Mesh,
    radiosity: Vec<Rgb>,
    camera: Camera,
}

fn computed_cornell() -> Option<&'static Computed> {
    static COMPUTED: OnceLock<Option<Computed>> = OnceLock::new();
    COMPUTED
        .get_or_init(|| {
            let context = context()?;
            Some(compute_cornell(context, CORNELL_DIVIDE))
        })
        .as_ref()
}

fn compute_cornell(context: Arc<GpuContext>, max_area: f64) -> Computed {
    let scene = load_scene(Path::new(CORNELL)).unwrap();
    let camera = scene
        .camera
        .expect("the Cornell box file carries its camera");
    let mesh = Arc::new(divide(&scene, max_area).unwrap());
    let mut engine =
        GpuHemicubeEngine::new(context, mesh.clone(), HemicubeParams::default()).unwrap();
    let ids: Vec<PatchId> = (0..mesh.patch_count() as u32).map(PatchId).collect();
    let rows = engine.compute_rows(&ids).unwrap();
    let mut matrix = CompactCsr::from_rows(&rows).unwrap();
    let system = RadiositySystem::from_mesh(&mesh);
    let solution = GaussSeidel
        .solve_silent(&system, &mut matrix, &SolveParams::default())
        .unwrap();
    assert!(solution.info.converged, "{:?}", solution.info.note);
    drop(engine);
    Computed {
        mesh: Arc::try_unwrap(mesh).unwrap_or_else(|m| (*m).clone()),
        radiosity: solution.radiosity,
        camera,
    }
}

fn cornell_options(size: u32) -> RenderOptions {
    RenderOptions::default()
        .with_width(size)
        .with_height(size)
        .with_colors(ColorSource::Interpolated)
        .with_exposure(CORNELL_EXPOSURE)
        .with_tone(ToneScale::Clamp)
}

/// Mean over a (2r+1)^2 window around pixel (x, y), as f64 RGB in 0..255.
fn window_mean(p: &Picture, x: u32, y: u32, r: u32) -> [f64; 3] {
    let mut sum = [0.0; 3];
    let mut n = 0.0;
    for yy in y.saturating_sub(r)..=(y + r).min(p.height - 1) {
        for xx in x.saturating_sub(r)..=(x + r).min(p.width - 1) {
            let c = p.rgb(xx, yy);
            for k in 0..3 {
                sum[k] += c[k] as f64;
            }
            n += 1.0;
        }
    }
    sum.map(|s| s / n)
}

/// The pixel a world point falls on.
fn project(camera: &Camera, mesh: &Mesh, width: u32, height: u32, p: DVec3) -> (u32, u32) {
    let (min, max) = mesh.bounding_box();
    let vp = view_projection(camera, width as f64 / height as f64, min, max, DVec3::ZERO).unwrap();
    let clip = vp.matrix * p.extend(1.0);
    let ndc = clip.xy() / clip.w;
    let x = ((ndc.x + 1.0) * 0.5 * width as f64).floor();
    let y = ((1.0 - ndc.y) * 0.5 * height as f64).floor();
    assert!(
        (0.0..width as f64).contains(&x) && (0.0..height as f64).contains(&y),
        "{p} projects outside the picture"
    );
    (x as u32, y as u32)
}

fn decode_png(path: &Path) -> Picture {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
        .to_rgba8();
    Picture {
        width: img.width(),
        height: img.height(),
        rgba: img.into_raw(),
    }
}

#[test]
fn computed_cornell_box_matches_the_reference_and_its_walls() {
    let (Some(context), Some(c)) = (context(), computed_cornell()) else {
        return;
    };
    let renderer = Renderer::new(&context);
    let picture = renderer
        .render(
            &c.mesh,
            &c.radiosity,
            &c.camera,
            &cornell_options(REFERENCE_SIZE),
        )
        .unwrap();
    if std::env::var_os("RRV_WRITE_REFERENCE").is_some() {
        picture.save_png(Path::new(REFERENCE)).unwrap();
        eprintln!("wrote {REFERENCE}");
    }
    let reference = decode_png(Path::new(REFERENCE));
    assert_eq!(
        (reference.width, reference.height),
        (REFERENCE_SIZE, REFERENCE_SIZE)
    );
    let total: f64 = picture
        .rgba
        .chunks_exact(4)
        .zip(reference.rgba.chunks_exact(4))
        .map(|(a, b)| {
            (0..3)
                .map(|k| (a[k] as f64 - b[k] as f64).abs())
                .sum::<f64>()
        })
        .sum();
    let mean_abs = total / (3.0 * (REFERENCE_SIZE * REFERENCE_SIZE) as f64) / 255.0;
    eprintln!(
        "mean absolute difference to the reference: {:.4}%",
        100.0 * mean_abs
    );
    assert!(mean_abs <= 0.02, "mean absolute difference {mean_abs}");

    let size = REFERENCE_SIZE;
    let at = |p: DVec3| {
        let (x, y) = project(&c.camera, &c.mesh, size, size, p);
        window_mean(&picture, x, y, 2)
    };
    let red_wall = at(DVec3::new(553.0, 300.0, 300.0));
    let green_wall = at(DVec3::new(0.0, 300.0, 300.0));
    let light = at(DVec3::new(278.0, 548.7, 280.0));
    let ceiling_near_light = at(DVec3::new(278.0, 548.8, 180.0));
    let floor_far_corner = at(DVec3::new(530.0, 0.0, 540.0));
    eprintln!(
        "red wall {red_wall:?} green wall {green_wall:?} light {light:?} \
         ceiling near the light {ceiling_near_light:?} floor's far corner {floor_far_corner:?}"
    );
    assert!(red_wall[0] > 1.5 * red_wall[1] && red_wall[0] > 1.5 * red_wall[2]);
    assert!(green_wall[1] > 1.3 * green_wall[0] && green_wall[1] > 1.3 * green_wall[2]);
    let luminance = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    for other in [red_wall, green_wall, ceiling_near_light, floor_far_corner] {
        assert!(
            luminance(light) > luminance(other),
            "{light:?} vs {other:?}"
        );
    }
    // The brightest 5x5 window anywhere in the picture lies on the light.
    let (lx, ly) = project(
        &c.camera,
        &c.mesh,
        size,
        size,
        DVec3::new(278.0, 548.7, 280.0),
    );
    let brightest = (0..size)
        .flat_map(|y| (0..size).map(move |x| (x, y)))
        .map(|(x, y)| (luminance(window_mean(&picture, x, y, 2)), x, y))
        .fold((0.0, 0, 0), |a, b| if b.0 > a.0 { b } else { a });
    assert!(
        brightest.1.abs_diff(lx) <= 12 && brightest.2.abs_diff(ly) <= 6,
        "brightest window at {:?}, light at {:?}",
        (brightest.1, brightest.2),
        (lx, ly)
    );
    assert!(
        luminance(ceiling_near_light) > luminance(floor_far_corner),
        "{ceiling_near_light:?} vs {floor_far_corner:?}"
    );
}

/// Two triangles in the plane z = 0, facing +z, sharing the edge from
/// (1,0,0) to (0,1,0): areas 1/2 and 5/2, so `divide(.., 0.05)` cuts one to
/// depth 2 and the other to depth 3 and leaves T-junctions on that edge.
fn two_depth_plane() -> Mesh {
    let m = Material::default();
    let a = DVec3::new(1.0, 0.0, 0.0);
    let b = DVec3::new(0.0, 1.0, 0.0);
    let scene = Scene {
        entities: vec![Entity {
            name: "plane".into(),
            triangles: vec![
                Triangle {
                    vertices: [DVec3::ZERO, a, b],
                    material: m,
                },
                Triangle {
                    vertices: [a, DVec3::new(3.0, 3.0, 0.0), b],
                    material: m,
                },
            ],
        }],
        ..Scene::default()
    };
    let mesh = divide(&scene, 0.05).unwrap();
    let depths: Vec<u8> = mesh.sources().iter().map(|s| s.depth).collect();
    assert_eq!(depths, vec![2, 3]);
    mesh
}

/// Largest neighbouring-pixel difference (any channel) over pairs that
/// cross the screen line through `p0`-`p1`, and over all other pairs;
/// only pixels fully inside the plane (alpha 255) count, so the plane's
/// anti-aliased outline does not.
fn jumps(picture: &Picture, p0: (f64, f64), p1: (f64, f64)) -> (u8, u8) {
    let side = |x: f64, y: f64| (p1.0 - p0.0) * (y - p0.1) - (p1.1 - p0.1) * (x - p0.0);
    let (mut across, mut elsewhere) = (0u8, 0u8);
    let alpha = |x: u32, y: u32| picture.rgba[4 * (y * picture.width + x) as usize + 3];
    for y in 0..picture.height {
        for x in 0..picture.width {
            for (nx, ny) in [(x + 1, y), (x, y + 1)] {
                if nx >= picture.width || ny >= picture.height {
                    continue;
                }
                if alpha(x, y) != 255 || alpha(nx, ny) != 255 {
                    continue;
                }
                let (a, b) = (picture.rgb(x, y), picture.rgb(nx, ny));
                let d = (0..3).map(|k| a[k].abs_diff(b[k])).max().unwrap();
                let s0 = side(x as f64 + 0.5, y as f64 + 0.5);
                let s1 = side(nx as f64 + 0.5, ny as f64 + 0.5);
                if s0 * s1 <= 0.0 {
                    across = across.max(d);
                } else {
                    elsewhere = elsewhere.max(d);
                }
            }
        }
    }
    (across, elsewhere)
}

#[test]
fn interpolated_colours_show_no_step_across_a_two_depth_edge() {
    let Some(context) = context() else {
        return;
    };
    let mesh = two_depth_plane();
    // Lit unevenly: radiosity grows along x and falls along y, per patch
    // (the patches' own flat values are steps everywhere).
    let radiosity: Vec<Rgb> = mesh
        .patches()
        .iter()
        .map(|p| {
            let c = p.centroid;
            Rgb::new(0.1 + 0.25 * c.x, 0.8 - 0.2 * c.y, 0.2 + 0.1 * (c.x + c.y))
        })
        .collect();
    let camera = Camera {
        eye: DVec3::new(1.5, 1.5, 6.0),
        target: DVec3::new(1.5, 1.5, 0.0),
        up: DVec3::Y,
        fov_y_degrees: 40.0,
    };
    let size = 160;
    let renderer = Renderer::new(&context);
    let render = |colors| {
        let options = RenderOptions::default()
            .with_width(size)
            .with_height(size)
            .with_colors(colors);
        renderer
            .render(&mesh, &radiosity, &camera, &options)
            .unwrap()
    };
    let to_screen = |p: DVec3| {
        let (min, max) = mesh.bounding_box();
        let vp = view_projection(&camera, 1.0, min, max, DVec3::ZERO).unwrap();
        let clip = vp.matrix * p.extend(1.0);
        let ndc = clip.xy() / clip.w;
        (
            (ndc.x + 1.0) * 0.5 * size as f64,
            (1.0 - ndc.y) * 0.5 * size as f64,
        )
    };
    let (e0, e1) = (to_screen(DVec3::X), to_screen(DVec3::Y));
    let smooth = render(ColorSource::Interpolated);
    let (across, elsewhere) = jumps(&smooth, e0, e1);
    eprintln!("interpolated: largest jump across the shared edge {across}, elsewhere {elsewhere}");
    assert!(elsewhere > 0, "the plane shows its gradient");
    assert!(
        across <= elsewhere,
        "step across the shared edge: {across} > {elsewhere}"
    );
    // The measure sees steps where they are: flat patches jump by far more.
    let flat = render(ColorSource::Flat);
    let (flat_across, flat_elsewhere) = jumps(&flat, e0, e1);
    eprintln!("flat: across {flat_across}, elsewhere {flat_elsewhere}");
    assert!(flat_across.max(flat_elsewhere) > 2 * elsewhere.max(1));
}

fn scenes() -> Vec<PathBuf> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "xml"))
        .collect();
    paths.sort();
    assert!(paths.len() >= 5, "{paths:?}");
    paths
}

#[test]
fn every_mode_and_colour_renders_on_every_scene() {
    let Some(context) = context() else {
        return;
    };
    let renderer = Renderer::new(&context);
    let modes = [DrawMode::Points, DrawMode::Edges, DrawMode::Filled];
    let colours = [
        ColorSource::Reflectivity,
        ColorSource::Emission,
        ColorSource::Both,
        ColorSource::Flat,
        ColorSource::Interpolated,
        ColorSource::InterpolatedWithPatches,
        ColorSource::TwoLevel,
    ];
    for path in scenes() {
        let scene = load_scene(&path).unwrap();
        let mesh = divide(&scene, f64::INFINITY).unwrap();
        let radiosity = rrv::export::patch_radiosity(&mesh);
        let camera = choose_camera(None, scene.camera, &mesh, 64, 48).unwrap();
        for mode in modes {
            let mut covered = Vec::new();
            for colors in colours {
                let options = RenderOptions::default()
                    .with_width(64)
                    .with_height(48)
                    .with_mode(mode)
                    .with_colors(colors);
                let picture = renderer
                    .render(&mesh, &radiosity, &camera, &options)
                    .unwrap_or_else(|e| panic!("{} {mode:?} {colors:?}: {e}", path.display()));
                assert_eq!(picture.rgba.len(), 64 * 48 * 4);
                covered.push(picture.covered_pixels());
            }
            // The colour changes what is drawn with, never where.
            assert!(
                covered
                    .iter()
                    .all(|&c| c == covered[0] || mode == DrawMode::Filled),
                "{} {mode:?}: {covered:?}",
                path.display()
            );
            assert!(covered[0] > 0, "{} {mode:?}", path.display());
        }
        // Reflectivity shows the materials: some pixel is not black.
        let picture = renderer
            .render(
                &mesh,
                &radiosity,
                &camera,
                &RenderOptions::default()
                    .with_width(64)
                    .with_height(48)
                    .with_colors(ColorSource::Reflectivity),
            )
            .unwrap();
        assert!(
            picture
                .rgba
                .chunks_exact(4)
                .any(|p| p[..3].iter().any(|&v| v > 20)),
            "{}",
            path.display()
        );
    }
}

#[test]
fn back_faces_are_culled_unless_asked() {
    let Some(context) = context() else {
        return;
    };
    // One triangle facing +z, seen from -z: culled, then drawn with culling off.
    let scene = Scene {
        entities: vec![Entity {
            name: "t".into(),
            triangles: vec![Triangle {
                vertices: [
                    DVec3::new(-1.0, -1.0, 0.0),
                    DVec3::new(1.0, -1.0, 0.0),
                    DVec3::new(0.0, 1.0, 0.0),
                ],
                material: Material {
                    reflectivity: Rgb::splat(0.5),
                    ..Material::default()
                },
            }],
        }],
        ..Scene::default()
    };
    let mesh = divide(&scene, f64::INFINITY).unwrap();
    let radiosity = vec![Rgb::splat(0.5)];
    let behind = Camera {
        eye: DVec3::new(0.0, 0.0, -4.0),
        target: DVec3::ZERO,
        up: DVec3::Y,
        fov_y_degrees: 50.0,
    };
    let renderer = Renderer::new(&context);
    let mut options = RenderOptions::default().with_width(32).with_height(32);
    let e = renderer
        .render(&mesh, &radiosity, &behind, &options)
        .unwrap_err();
    assert!(e.to_string().contains("sees no geometry"), "{e}");
    options.cull_back_faces = false;
    let picture = renderer
        .render(&mesh, &radiosity, &behind, &options)
        .unwrap();
    assert!(picture.covered_pixels() > 100);
    // sRGB encoding: linear 0.5 is stored as 188.
    let c = picture.rgb(16, 18);
    assert!(c.iter().all(|&v| v.abs_diff(188) <= 1), "{c:?}");
}

// ---- the binary --------------------------------------------------------

fn rrv() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rrv"))
}

/// Runs `rrv render` with `args`; returns (exit code, stderr).
fn run_render(args: &[&str]) -> (i32, String) {
    let out = rrv().arg("render").args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Files in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn bad_input_exits_2_naming_the_problem_and_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.png");
    let out_s = out.to_str().unwrap();
    let not_a_folder = dir.path().join("file.txt");
    std::fs::write(&not_a_folder, "x").unwrap();
    let under_file = not_a_folder.join("x.png");
    let missing = dir.path().join("missing.xml");
    let jpg = dir.path().join("out.jpg");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec![missing.to_str().unwrap(), "-o", out_s],
            vec!["missing.xml"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--mode", "wire"],
            vec!["wire", "--mode"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--color", "purple"],
            vec!["purple"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--width", "0"],
            vec!["--width", "0"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--height", "0"],
            vec!["--height", "0"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--eye", "1,2,3", "--target", "1,2,3"],
            vec!["same point"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--eye", "1,2"],
            vec!["three numbers"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--fov", "0"],
            vec!["field of view"],
        ),
        (
            // Looking away from the box: everything is behind the eye.
            vec![CORNELL, "-o", out_s, "--target", "278,273,-1600"],
            vec!["sees no geometry", "behind"],
        ),
        (
            vec![CORNELL, "-o", out_s, "--exposure", "-1"],
            vec!["exposure"],
        ),
        (
            vec![CORNELL, "-o", under_file.to_str().unwrap()],
            vec!["file.txt"],
        ),
        (
            vec![CORNELL, "-o", jpg.to_str().unwrap()],
            vec!["out.jpg", ".png"],
        ),
    ];
    let before = listing(dir.path());
    for (args, words) in cases {
        let (code, stderr) = run_render(&args);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        for w in words {
            assert!(stderr.contains(w), "{args:?}: '{w}' not in {stderr}");
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert_eq!(listing(dir.path()), before, "{args:?} left a file");
    }
}

#[test]
fn a_camera_that_sees_nothing_in_front_exits_2_without_a_file() {
    if context().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.png");
    // The box is partly in front of the eye but outside the field of view.
    let (code, stderr) = run_render(&[
        CORNELL,
        "-o",
        out.to_str().unwrap(),
        "--target",
        "5000,273,-800",
        "--width",
        "32",
        "--height",
        "32",
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("sees no geometry"), "{stderr}");
    assert!(listing(dir.path()).is_empty());
}

#[test]
fn the_binary_writes_a_png_of_the_requested_size() {
    if context().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("box.png");
    let (code, stderr) = run_render(&[
        CORNELL,
        "-o",
        out.to_str().unwrap(),
        "--width",
        "96",
        "--height",
        "64",
        "--mode",
        "edges",
        "--color",
        "reflectivity",
        "--line-width",
        "2",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let picture = decode_png(&out);
    assert_eq!((picture.width, picture.height), (96, 64));
    assert_eq!(listing(dir.path()), vec!["box.png".to_owned()]);
    // Edges of the red wall are drawn red somewhere on the left half.
    let red = (0..64)
        .flat_map(|y| (0..48).map(move |x| (x, y)))
        .any(|(x, y)| {
            let c = picture.rgb(x, y);
            c[0] > 100 && c[1] < 60 && c[2] < 60
        });
    assert!(red);
}

/// Writes the computed Cornell box (RRV XML with radiosity) for the
/// picture in docs/: `RRV_COMPUTED_OUT=/tmp/cornell-computed.xml
/// RRV_COMPUTED_DIVIDE=2000 cargo test --test render -- --ignored`.
#[test]
#[ignore = "writes a computed file for docs/cornell-box.png; run by hand"]
fn write_computed_cornell_box() {
    let Some(context) = context() else {
        return;
    };
    let out = std::env::var("RRV_COMPUTED_OUT").unwrap_or("/tmp/cornell-computed.xml".into());
    let divide: f64 = std::env::var("RRV_COMPUTED_DIVIDE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000.0);
    let c = compute_cornell(context, divide);
    let scene = c.mesh.to_scene(Some(&c.radiosity));
    rrv::scene::write_computed(Path::new(&out), &scene).unwrap();
    eprintln!("wrote {} patches to {out}", c.mesh.patch_count());
}

#[test]
fn quiet_render_writes_the_picture_and_says_nothing() {
    if context().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/furnace-cube.xml");
    let png = dir.path().join("cube.png");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_rrv"))
        .args([
            "render",
            scene.to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
        ])
        .args(["--width", "32", "--height", "32", "-q"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(!stderr.contains("rrv: wrote"), "{stderr}");
    assert_eq!(decode_png(&png).width, 32);
}

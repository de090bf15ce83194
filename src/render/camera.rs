//! Cameras for pictures: checking a given camera, framing a scene's
//! bounding box when none is given, the view-projection matrix with near
//! and far planes fitted to the scene, and the orbit / zoom / pan moves of
//! the viewer.
//!
//! Matrices are built in f64 relative to an origin near the geometry (the
//! centre of its bounding box) and only then rounded to f32, so scenes far
//! from the world origin keep their precision.

use super::RenderError;
use crate::mesh::Mesh;
use crate::scene::Camera;
use glam::{DMat4, DVec3};

/// The vertical field of view of a framed camera, in degrees.
pub const DEFAULT_FOV_Y_DEGREES: f64 = 45.0;

/// From where a framed camera looks: in front of the scene (+z), a little
/// above and to the right, so boxes show three faces.
const FRAMING_DIRECTION: DVec3 = DVec3::new(0.45, 0.55, 1.0);

/// Checks that `camera` describes a view: finite values, eye and target
/// apart, an up direction not along the line of sight, a field of view in
/// (0, 180) degrees.
pub fn validate_camera(camera: &Camera) -> Result<(), RenderError> {
    let bad = |reason: String| Err(RenderError::Camera(reason));
    let finite = |v: DVec3| v.is_finite();
    if !finite(camera.eye) || !finite(camera.target) || !finite(camera.up) {
        return bad(format!(
            "eye {}, target {} and up {} must be finite",
            fmt_point(camera.eye),
            fmt_point(camera.target),
            fmt_point(camera.up)
        ));
    }
    let forward = camera.target - camera.eye;
    let scale = camera
        .eye
        .abs()
        .max(camera.target.abs())
        .max_element()
        .max(1.0);
    if forward.length() <= 1e-12 * scale {
        return bad(format!(
            "eye and target are the same point ({}): the camera looks nowhere",
            fmt_point(camera.eye)
        ));
    }
    if camera.up.length() == 0.0 {
        return bad("the up direction is zero".to_owned());
    }
    if forward.normalize().cross(camera.up.normalize()).length() < 1e-9 {
        return bad(format!(
            "the up direction {} is parallel to the line of sight",
            fmt_point(camera.up)
        ));
    }
    let fov = camera.fov_y_degrees;
    if !(fov > 0.0 && fov < 180.0) {
        return bad(format!(
            "field of view must be between 0 and 180 degrees, got {fov}"
        ));
    }
    Ok(())
}

fn fmt_point(p: DVec3) -> String {
    format!("{},{},{}", p.x, p.y, p.z)
}

/// A camera that shows the whole box `min..max` in a picture of `aspect`
/// (width / height): it looks at the centre from the front, a little above
/// and to the right, far enough away that the bounding sphere fits both
/// fields of view.
pub fn frame_bounding_box(min: DVec3, max: DVec3, aspect: f64) -> Result<Camera, RenderError> {
    frame_from(min, max, aspect, FRAMING_DIRECTION)
}

/// A camera that shows the whole mesh, looking from whichever of eight
/// directions (front or back, left or right, a little above) shows the
/// most front-facing and the least back-facing area: an open box is seen
/// through its open side. Closed rooms and closed objects show as much
/// from every side and get the front-right view of [`frame_bounding_box`].
pub fn frame_mesh(mesh: &Mesh, aspect: f64) -> Result<Camera, RenderError> {
    if mesh.patch_count() == 0 {
        return Err(RenderError::NothingToDraw);
    }
    let (min, max) = mesh.bounding_box();
    let f = FRAMING_DIRECTION;
    let candidates = [
        f,
        DVec3::new(-f.x, f.y, f.z),
        DVec3::new(f.x, f.y, -f.z),
        DVec3::new(-f.x, f.y, -f.z),
        DVec3::new(f.z, f.y, f.x),
        DVec3::new(-f.z, f.y, f.x),
        DVec3::new(f.z, f.y, -f.x),
        DVec3::new(-f.z, f.y, -f.x),
    ];
    // Front-facing minus back-facing area seen from d: (sum of A n) . d.
    // An open box's open side wins; closed rooms and closed objects sum
    // to zero and keep the default.
    let area_normal: DVec3 = mesh.patches().iter().map(|p| p.normal * p.area).sum();
    let facing = |d: DVec3| area_normal.dot(d.normalize());
    let margin = 1e-6 * mesh.total_area();
    let mut best = (candidates[0], facing(candidates[0]));
    for &d in &candidates[1..] {
        let score = facing(d);
        if score > best.1 + margin {
            best = (d, score);
        }
    }
    frame_from(min, max, aspect, best.0)
}

fn frame_from(
    min: DVec3,
    max: DVec3,
    aspect: f64,
    direction: DVec3,
) -> Result<Camera, RenderError> {
    if !(min.is_finite() && max.is_finite()) || min.cmpgt(max).any() {
        return Err(RenderError::NothingToDraw);
    }
    let centre = (min + max) * 0.5;
    let radius = ((max - min).length() * 0.5).max(1e-9);
    let fov_y = DEFAULT_FOV_Y_DEGREES.to_radians();
    let fov_x = 2.0 * ((fov_y * 0.5).tan() * aspect.max(1e-6)).atan();
    let half = 0.5 * fov_y.min(fov_x);
    let distance = radius / half.sin() * 1.02;
    Ok(Camera {
        eye: centre + direction.normalize() * distance,
        target: centre,
        up: DVec3::Y,
        fov_y_degrees: DEFAULT_FOV_Y_DEGREES,
    })
}

/// The view-projection of one picture: the matrix (relative to `origin`),
/// the eye relative to the same origin, and the clip planes chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewProjection {
    /// World-minus-origin to clip space (wgpu's depth range 0..1).
    pub matrix: DMat4,
    /// The eye, relative to `origin`.
    pub eye: DVec3,
    /// Distance of the near plane.
    pub near: f64,
    /// Distance of the far plane.
    pub far: f64,
}

/// The view-projection for `camera` over geometry in the box `min..max`,
/// positions taken relative to `origin`. The far plane just encloses the
/// box; the near plane sits at the box's nearest point, or at 1/10 000 of
/// the far plane when the eye is inside it. A box entirely behind the eye
/// is [`RenderError::NothingVisible`].
pub fn view_projection(
    camera: &Camera,
    aspect: f64,
    min: DVec3,
    max: DVec3,
    origin: DVec3,
) -> Result<ViewProjection, RenderError> {
    validate_camera(camera)?;
    let eye = camera.eye - origin;
    let target = camera.target - origin;
    let view = DMat4::look_at_rh(eye, target, camera.up.normalize());
    let (mut nearest, mut farthest) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..8 {
        let corner = DVec3::new(
            if i & 1 == 0 { min.x } else { max.x },
            if i & 2 == 0 { min.y } else { max.y },
            if i & 4 == 0 { min.z } else { max.z },
        ) - origin;
        let depth = -view.transform_point3(corner).z;
        nearest = nearest.min(depth);
        farthest = farthest.max(depth);
    }
    if farthest.is_nan() || farthest <= 0.0 {
        return Err(RenderError::NothingVisible(format!(
            "the whole scene is behind the camera (eye {}, target {})",
            fmt_point(camera.eye),
            fmt_point(camera.target)
        )));
    }
    let far = farthest * 1.01;
    let near = if nearest > far * 1e-4 {
        nearest * 0.99
    } else {
        far * 1e-4
    };
    let projection = DMat4::perspective_rh(
        camera.fov_y_degrees.to_radians(),
        aspect.max(1e-6),
        near,
        far,
    );
    Ok(ViewProjection {
        matrix: projection * view,
        eye,
        near,
        far,
    })
}

/// The viewer's camera moves, applied to a [`Camera`] in place.
pub trait CameraMoves {
    /// Turns the eye about the target: `yaw` about the up direction,
    /// `pitch` towards the up direction (radians; the eye stops a degree
    /// short of either pole).
    fn orbit(&mut self, yaw: f64, pitch: f64);
    /// Moves the eye towards the target (`factor` < 1) or away (> 1).
    fn zoom(&mut self, factor: f64);
    /// Moves eye and target together, by fractions of their distance,
    /// to the right and up as the picture shows them.
    fn pan(&mut self, right: f64, up: f64);
}

impl CameraMoves for Camera {
    fn orbit(&mut self, yaw: f64, pitch: f64) {
        let up = self.up.normalize();
        let offset = self.eye - self.target;
        let turned = glam::DQuat::from_axis_angle(up, yaw) * offset;
        let right = turned.cross(up).normalize_or_zero();
        let angle_to_up = turned.normalize().dot(up).clamp(-1.0, 1.0).acos();
        // Keep at least 1 degree from either pole.
        let limit = 1f64.to_radians();
        let pitch = pitch.clamp(
            angle_to_up - (std::f64::consts::PI - limit),
            angle_to_up - limit,
        );
        // Turning about `right` by +pitch brings the eye towards `up`.
        let tilted = if right == DVec3::ZERO {
            turned
        } else {
            glam::DQuat::from_axis_angle(right, pitch) * turned
        };
        self.eye = self.target + tilted;
    }

    fn zoom(&mut self, factor: f64) {
        let factor = factor.clamp(1e-3, 1e3);
        let offset = self.eye - self.target;
        let new_offset = offset * factor;
        if new_offset.length() > 1e-9 * self.target.abs().max_element().max(1.0) {
            self.eye = self.target + new_offset;
        }
    }

    fn pan(&mut self, right: f64, up: f64) {
        let forward = self.target - self.eye;
        let distance = forward.length();
        let right_dir = forward.cross(self.up).normalize_or_zero();
        let up_dir = right_dir.cross(forward).normalize_or_zero();
        let shift = (right_dir * right + up_dir * up) * distance;
        self.eye += shift;
        self.target += shift;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn camera() -> Camera {
        Camera {
            eye: DVec3::new(0.0, 0.0, 10.0),
            target: DVec3::ZERO,
            up: DVec3::Y,
            fov_y_degrees: 40.0,
        }
    }

    #[test]
    fn degenerate_cameras_are_refused_with_the_reason() {
        let mut c = camera();
        c.target = c.eye;
        let e = validate_camera(&c).unwrap_err().to_string();
        assert!(e.contains("same point"), "{e}");
        let mut c = camera();
        c.up = DVec3::Z;
        let e = validate_camera(&c).unwrap_err().to_string();
        assert!(e.contains("parallel"), "{e}");
        let mut c = camera();
        c.fov_y_degrees = 180.0;
        assert!(validate_camera(&c)
            .unwrap_err()
            .to_string()
            .contains("field of view"));
        let mut c = camera();
        c.eye.x = f64::NAN;
        assert!(validate_camera(&c)
            .unwrap_err()
            .to_string()
            .contains("finite"));
        assert!(validate_camera(&camera()).is_ok());
    }

    #[test]
    fn framing_puts_every_corner_of_the_box_in_view() {
        let (min, max) = (DVec3::new(-1.0, 0.0, 2.0), DVec3::new(3.0, 5.0, 4.0));
        for aspect in [0.5, 1.0, 2.0] {
            let c = frame_bounding_box(min, max, aspect).unwrap();
            let vp = view_projection(&c, aspect, min, max, DVec3::ZERO).unwrap();
            for i in 0..8 {
                let p = DVec3::new(
                    if i & 1 == 0 { min.x } else { max.x },
                    if i & 2 == 0 { min.y } else { max.y },
                    if i & 4 == 0 { min.z } else { max.z },
                );
                let clip = vp.matrix * p.extend(1.0);
                let ndc = clip.truncate() / clip.w;
                assert!(ndc.x.abs() <= 1.0 && ndc.y.abs() <= 1.0, "{aspect} {ndc}");
                assert!((0.0..=1.0).contains(&ndc.z), "{aspect} {ndc}");
            }
        }
    }

    #[test]
    fn framing_looks_into_an_open_box_through_its_open_side() {
        use crate::scene::{Entity, Material, Scene, Triangle};
        // Floor (facing +y) and a back wall at z = 1 facing -z: open at -z.
        let t = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| Triangle {
            vertices: [a, b, c].map(DVec3::from_array),
            material: Material::default(),
        };
        let scene = Scene {
            entities: vec![Entity {
                name: "open box".into(),
                triangles: vec![
                    t([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 1.0]),
                    t([0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
                    t([0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]),
                    t([0.0, 0.0, 1.0], [1.0, 1.0, 1.0], [1.0, 0.0, 1.0]),
                ],
            }],
            ..Scene::default()
        };
        let mesh = crate::mesh::divide(&scene, f64::INFINITY).unwrap();
        assert!(mesh.patches()[2].normal.z < -0.99, "the wall faces -z");
        let c = frame_mesh(&mesh, 1.0).unwrap();
        assert!(c.eye.z < 0.0 && c.eye.y > 0.5, "{:?}", c.eye);
    }

    #[test]
    fn a_box_behind_the_eye_is_nothing_visible() {
        let c = camera();
        let e = view_projection(
            &c,
            1.0,
            DVec3::new(-1.0, -1.0, 20.0),
            DVec3::splat(30.0),
            DVec3::ZERO,
        )
        .unwrap_err();
        assert!(matches!(e, RenderError::NothingVisible(_)), "{e}");
    }

    #[test]
    fn orbit_keeps_the_distance_and_pan_keeps_the_direction() {
        let mut c = camera();
        c.orbit(0.7, 0.3);
        assert_relative_eq!((c.eye - c.target).length(), 10.0, epsilon = 1e-9);
        assert!(c.eye.y > 0.0 && c.eye.x != 0.0);
        // Pitch stops short of the pole instead of flipping over.
        c.orbit(0.0, 10.0);
        let towards_up = (c.eye - c.target).normalize().dot(DVec3::Y);
        assert!(
            towards_up > 0.999 && towards_up < 1.0 - 1e-5,
            "{towards_up}"
        );
        c.orbit(0.0, -10.0);
        let towards_up = (c.eye - c.target).normalize().dot(DVec3::Y);
        assert!(
            towards_up < -0.999 && towards_up > -1.0 + 1e-5,
            "{towards_up}"
        );
        let before = (c.target - c.eye).normalize();
        c.pan(0.1, -0.2);
        assert_relative_eq!(
            (c.target - c.eye).normalize().dot(before),
            1.0,
            epsilon = 1e-9
        );
        let d = (c.eye - c.target).length();
        c.zoom(0.5);
        assert_relative_eq!((c.eye - c.target).length(), d * 0.5, epsilon = 1e-9);
    }
}

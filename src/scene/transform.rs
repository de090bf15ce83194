//! The 2007 program's transforms as affine matrices.
//!
//! Transforms nest as in OpenGL: the innermost element applies first, so a
//! child's world matrix is `parent * local`. `rotate` is the 2007 program's
//! own: rotations about x and z follow `glRotate`, a rotation about y has
//! the opposite sign (`rotate angle="90" dy="1"` maps (1,0,0) to (0,0,1)),
//! and a direction that is not an axis is applied as Euler rotations by
//! `angle * d / |d|` per axis, about z first, then y, then x. `shear` is
//! accepted and ignored, as that program ignored it.

use glam::{DMat4, DVec3};

/// One transform element of the scene file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Transform {
    /// `translate dx dy dz` (missing components 0).
    Translate(DVec3),
    /// `scale dx dy dz` (missing components 1).
    Scale(DVec3),
    /// `rotate angle dx dy dz`: angle in degrees, direction (missing components 0).
    Rotate {
        /// Angle in degrees.
        angle_degrees: f64,
        /// Direction; scaled to unit length before use.
        direction: DVec3,
    },
    /// `shear`: accepted and ignored, as in the 2007 program.
    Shear,
}

impl Transform {
    /// The matrix of this element alone.
    pub fn matrix(&self) -> DMat4 {
        match *self {
            Transform::Translate(d) => DMat4::from_translation(d),
            Transform::Scale(s) => DMat4::from_scale(s),
            Transform::Rotate {
                angle_degrees,
                direction,
            } => rotation_2007(angle_degrees, direction),
            Transform::Shear => DMat4::IDENTITY,
        }
    }
}

/// The 2007 rotation: Euler angles `angle * d / |d|` about z, then y (with
/// the opposite sign to `glRotate`), then x. A zero direction is no rotation.
pub fn rotation_2007(angle_degrees: f64, direction: DVec3) -> DMat4 {
    let length = direction.length();
    if length == 0.0 || !length.is_finite() {
        return DMat4::IDENTITY;
    }
    let per_axis = direction / length * angle_degrees.to_radians();
    // Applied to a vertex: z first, then y, then x.
    DMat4::from_rotation_x(per_axis.x)
        * DMat4::from_rotation_y(-per_axis.y)
        * DMat4::from_rotation_z(per_axis.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: DVec3, b: DVec3) -> bool {
        (a - b).length() < 1e-12
    }

    #[test]
    fn rotation_about_y_has_the_2007_sign() {
        let m = rotation_2007(90.0, DVec3::Y);
        assert!(close(m.transform_point3(DVec3::X), DVec3::Z));
    }

    #[test]
    fn rotations_about_x_and_z_follow_gl_rotate() {
        let mx = rotation_2007(90.0, DVec3::X);
        assert!(close(mx.transform_point3(DVec3::Y), DVec3::Z));
        let mz = rotation_2007(90.0, DVec3::Z);
        assert!(close(mz.transform_point3(DVec3::X), DVec3::Y));
    }

    #[test]
    fn a_diagonal_direction_is_euler_z_then_y_then_x() {
        let d = DVec3::new(1.0, 1.0, 0.0);
        let a = 90.0 / 2f64.sqrt();
        let expected = rotation_2007(a, DVec3::X) * rotation_2007(a, DVec3::Y);
        let m = rotation_2007(90.0, d);
        let p = DVec3::new(0.3, -0.7, 1.1);
        assert!(close(m.transform_point3(p), expected.transform_point3(p)));
    }

    #[test]
    fn nesting_applies_the_innermost_first() {
        // <translate dx=10><rotate angle=90 dy=1> maps (1,0,0) to (10,0,1).
        let m = Transform::Translate(DVec3::new(10.0, 0.0, 0.0)).matrix()
            * Transform::Rotate {
                angle_degrees: 90.0,
                direction: DVec3::Y,
            }
            .matrix();
        assert!(close(
            m.transform_point3(DVec3::X),
            DVec3::new(10.0, 0.0, 1.0)
        ));
    }
}

//! Display colours from radiosity: the one tone mapping every consumer
//! (pictures, the viewer, exports) shares — an exposure, then clamping or
//! scaling to the brightest patch, then (for 8-bit outputs) sRGB encoding —
//! and the two things a picture of a scene needs before any of that: an
//! automatic exposure ([`automatic_exposure`]) and, for a scene that was
//! never computed, a simple shading of its reflectivity
//! ([`simple_shading`]) so that it does not show black except its lights.

pub use crate::srgb::{srgb8, srgb_decode, srgb_encode};

use crate::mesh::vertex_colors::VertexColorError;
use crate::mesh::Mesh;
use crate::scene::Rgb;
use glam::DVec3;

/// How radiosity is brought into [0, 1] for display.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ToneScale {
    /// Multiply by the exposure and clamp each channel to [0, 1].
    #[default]
    Clamp,
    /// Divide by the brightest channel of any patch, multiply by the
    /// exposure, clamp: the brightest patch shows at the exposure's level.
    Brightest,
}

/// A resolved tone mapping: `display = clamp(factor * radiosity, 0, 1)`,
/// linear. Built once per picture so that every vertex and pixel of it
/// uses the same factor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToneMap {
    /// What linear radiosity is multiplied by before clamping.
    pub factor: f64,
}

impl ToneMap {
    /// The tone mapping for `exposure` and `scale` over the given per-patch
    /// radiosity (only [`ToneScale::Brightest`] looks at it). An all-black
    /// solution under `Brightest` keeps the exposure alone as the factor.
    pub fn new(
        exposure: f64,
        scale: ToneScale,
        radiosity: &[Rgb],
    ) -> Result<ToneMap, VertexColorError> {
        if !exposure.is_finite() || exposure <= 0.0 {
            return Err(VertexColorError::Exposure(exposure));
        }
        let factor = match scale {
            ToneScale::Clamp => exposure,
            ToneScale::Brightest => {
                let brightest = radiosity
                    .iter()
                    .map(|b| b.max_channel())
                    .filter(|v| v.is_finite())
                    .fold(0.0, f64::max);
                if brightest > 0.0 {
                    exposure / brightest
                } else {
                    exposure
                }
            }
        };
        Ok(ToneMap { factor })
    }

    /// Linear display colour in [0, 1] per channel (NaN maps to 0).
    pub fn apply(&self, radiosity: Rgb) -> [f64; 3] {
        radiosity.0.map(|c| {
            let v = c * self.factor;
            if v.is_nan() {
                0.0
            } else {
                v.clamp(0.0, 1.0)
            }
        })
    }
}

/// The share of non-emitting patches (by area) that an automatic exposure
/// leaves below full brightness.
pub const AUTOMATIC_EXPOSURE_PERCENTILE: f64 = 0.95;

/// The exposure that maps the [`AUTOMATIC_EXPOSURE_PERCENTILE`] (by area)
/// of the brightest channel of the visible non-emitting patches to 1, so
/// that a dim room is shown bright and only the brightest few percent of
/// its surfaces (and its lights) clamp. `None` when no such patch has any
/// light (nothing to expose for).
pub fn automatic_exposure(mesh: &Mesh, radiosity: &[Rgb]) -> Option<f64> {
    let mut values: Vec<(f64, f64)> = mesh
        .patches()
        .iter()
        .zip(radiosity)
        .enumerate()
        .filter(|(i, (p, _))| {
            p.material.emission.is_black() && !mesh.is_hidden(crate::mesh::PatchId(*i as u32))
        })
        .map(|(_, (p, b))| (b.max_channel(), p.area))
        .filter(|(v, a)| v.is_finite() && *v > 0.0 && *a > 0.0)
        .collect();
    if values.is_empty() {
        return None;
    }
    values.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = values.iter().map(|(_, a)| a).sum();
    let mut below = 0.0;
    for (v, a) in &values {
        below += a;
        if below >= AUTOMATIC_EXPOSURE_PERCENTILE * total {
            return Some(1.0 / v);
        }
    }
    values.last().map(|(v, _)| 1.0 / v)
}

/// The direction the light of [`simple_shading`] comes from (from above,
/// a little from the front and the side; the scenes are y up).
pub const SIMPLE_SHADING_LIGHT: DVec3 = DVec3::new(0.3, 1.0, 0.5);

/// What a scene never computed looks like: each patch's emission plus its
/// reflectivity lit by an ambient half and a directional half
/// (`rho * (0.5 + 0.5 * max(0, n . L))`, [`SIMPLE_SHADING_LIGHT`]), so
/// that surfaces show their colour and orientation. Not radiosity: a
/// picture that shows it must say so.
pub fn simple_shading(mesh: &Mesh) -> Vec<Rgb> {
    let light = SIMPLE_SHADING_LIGHT.normalize();
    mesh.patches()
        .iter()
        .map(|p| {
            let lit = 0.5 + 0.5 * p.normal.dot(light).max(0.0);
            p.material.emission + p.material.reflectivity * lit
        })
        .collect()
}

/// Whether no patch of `mesh` carries a computed radiosity (every
/// `radiosity` attribute is black): a plain scene, not a computed file.
pub fn is_uncomputed(mesh: &Mesh) -> bool {
    mesh.patches()
        .iter()
        .all(|p| p.material.radiosity.is_black())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey() -> crate::scene::Material {
        crate::scene::Material {
            reflectivity: Rgb::splat(0.5),
            ..crate::scene::Material::default()
        }
    }

    #[test]
    fn bad_exposures_are_refused() {
        assert!(matches!(
            ToneMap::new(0.0, ToneScale::Clamp, &[]),
            Err(VertexColorError::Exposure(_))
        ));
    }

    #[test]
    fn tone_map_clamps_or_scales_to_the_brightest_patch() {
        let b = [Rgb::new(0.5, 2.0, 0.0), Rgb::new(4.0, 1.0, 0.25)];
        let clamp = ToneMap::new(1.0, ToneScale::Clamp, &b).unwrap();
        assert_eq!(clamp.apply(b[0]), [0.5, 1.0, 0.0]);
        let brightest = ToneMap::new(1.0, ToneScale::Brightest, &b).unwrap();
        assert_eq!(brightest.factor, 0.25);
        assert_eq!(brightest.apply(b[1]), [1.0, 0.25, 0.0625]);
        let doubled = ToneMap::new(2.0, ToneScale::Brightest, &b).unwrap();
        assert_eq!(doubled.apply(b[0]), [0.25, 1.0, 0.0]);
    }

    #[test]
    fn automatic_exposure_brings_the_95th_percentile_to_one() {
        let scene = crate::scene::shapes::parallel_squares(1.0, 1.0, grey());
        let mesh = crate::mesh::divide(&scene, 0.01).unwrap();
        // Non-emitting patches from 0.01 to 1.0 in equal areas; emitters bright.
        let n = mesh.patch_count();
        let b: Vec<Rgb> = (0..n)
            .map(|i| {
                if mesh.patches()[i].material.emission.is_black() {
                    Rgb::splat((i + 1) as f64 / n as f64)
                } else {
                    Rgb::splat(100.0)
                }
            })
            .collect();
        let exposure = automatic_exposure(&mesh, &b).unwrap();
        let mut dark: Vec<f64> = (0..n)
            .filter(|&i| mesh.patches()[i].material.emission.is_black())
            .map(|i| b[i][0])
            .collect();
        dark.sort_by(f64::total_cmp);
        let at = dark[(0.95 * dark.len() as f64).ceil() as usize - 1];
        assert!(
            (exposure - 1.0 / at).abs() < 1e-12,
            "{exposure} against {}",
            1.0 / at
        );
        // Nothing lit: no exposure to choose.
        assert_eq!(automatic_exposure(&mesh, &vec![Rgb::BLACK; n]), None);
    }

    #[test]
    fn simple_shading_shows_reflectivity_by_orientation() {
        let scene = crate::scene::shapes::parallel_squares(1.0, 1.0, grey());
        let mesh = crate::mesh::divide(&scene, f64::INFINITY).unwrap();
        assert!(is_uncomputed(&mesh));
        let shaded = simple_shading(&mesh);
        for (p, s) in mesh.patches().iter().zip(&shaded) {
            let lit = 0.5 + 0.5 * p.normal.dot(SIMPLE_SHADING_LIGHT.normalize()).max(0.0);
            let expected = p.material.emission + p.material.reflectivity * lit;
            assert_eq!(*s, expected);
            assert!(s.max_channel() > 0.0, "a reflecting patch is not black");
        }
    }
}

//! The sRGB transfer functions (IEC 61966-2-1), between linear light and
//! encoded values: a leaf that the scene readers (texture colours are
//! decoded to linear light), the pictures and the exports share, so that
//! reading a scene does not depend on drawing one.

/// The sRGB transfer function: a linear value in [0, 1] to its encoded
/// value in [0, 1] (IEC 61966-2-1).
pub fn srgb_encode(linear: f64) -> f64 {
    let l = if linear.is_nan() {
        0.0
    } else {
        linear.clamp(0.0, 1.0)
    };
    if l <= 0.003_130_8 {
        12.92 * l
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    }
}

/// The inverse of [`srgb_encode`]: an sRGB-encoded value in [0, 1] to
/// linear light (how texture colours are read).
pub fn srgb_decode(encoded: f64) -> f64 {
    let e = if encoded.is_nan() {
        0.0
    } else {
        encoded.clamp(0.0, 1.0)
    };
    if e <= 0.040_45 {
        e / 12.92
    } else {
        ((e + 0.055) / 1.055).powf(2.4)
    }
}

/// A linear value in [0, 1] as an sRGB-encoded 8-bit channel.
pub fn srgb8(linear: f64) -> u8 {
    (srgb_encode(linear) * 255.0).round() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_encoding_matches_the_standard() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-12);
        // Linear segment and the published mid-grey value.
        assert!((srgb_encode(0.002) - 0.02584).abs() < 1e-12);
        assert!((srgb_encode(0.5) - 0.735_356_983).abs() < 1e-8);
        assert_eq!(srgb8(0.5), 188);
        // Every 8-bit code decodes (by the standard's inverse) to a linear
        // value that encodes back to the same code.
        for code in 0..=255u8 {
            let e = code as f64 / 255.0;
            let linear = if e <= 0.04045 {
                e / 12.92
            } else {
                ((e + 0.055) / 1.055).powf(2.4)
            };
            assert_eq!(srgb8(linear), code);
        }
        assert_eq!(srgb8(2.0), 255);
    }
}

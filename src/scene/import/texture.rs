//! The one colour rrv takes from a texture: its mean in linear light. A
//! patch has a single reflectivity and emission, so an imported material's
//! factor (OBJ `Kd`, glTF `baseColorFactor`, `emissiveFactor`) is
//! multiplied by the mean colour of its texture image, each texel decoded
//! from sRGB (as OBJ and glTF store colour textures) and weighted alike.
//! This is the mean over the image, not over the surface: the UV mapping
//! is not followed, so a texture of which a model shows only a part comes
//! out as the whole image's mean. PNG and JPEG are read; anything else, or
//! an image that does not decode, is a [`TextureError`], which the readers
//! turn into a notice (the factor alone counts), since the geometry and
//! the rest of the material are fine without it.

use crate::scene::Rgb;

/// The most bytes an image may take decoded (16k x 16k texels of 8-bit
/// RGBA is 1 GiB); a larger declared size is refused before allocation.
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;

/// Why a texture gives no colour.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TextureError {
    /// A declared image type rrv does not decode.
    #[error("an image of type {0} (rrv reads image/png and image/jpeg)")]
    UnsupportedType(String),
    /// Bytes that are no image format rrv knows.
    #[error("not a PNG or JPEG image")]
    UnknownFormat,
    /// An image that does not decode (truncated, corrupt, too large).
    #[error("cannot be decoded: {0}")]
    Decode(#[from] image::ImageError),
    /// An image of width or height 0.
    #[error("has no texels")]
    Empty,
}

/// The mean colour in linear light of the PNG or JPEG image `bytes`, whose
/// declared MIME type is `mime_type` (`None`: guessed from the bytes).
pub fn mean_colour(bytes: &[u8], mime_type: Option<&str>) -> Result<Rgb, TextureError> {
    let format = match mime_type {
        Some("image/png") => image::ImageFormat::Png,
        Some("image/jpeg") => image::ImageFormat::Jpeg,
        Some(other) => return Err(TextureError::UnsupportedType(other.to_owned())),
        None => match image::guess_format(bytes) {
            Ok(format @ (image::ImageFormat::Png | image::ImageFormat::Jpeg)) => format,
            _ => return Err(TextureError::UnknownFormat),
        },
    };
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_IMAGE_BYTES);
    reader.limits(limits);
    let texels = reader.decode()?.into_rgb16();
    let count = u64::from(texels.width()) * u64::from(texels.height());
    if count == 0 {
        return Err(TextureError::Empty);
    }
    // Every 16-bit code in linear light, once per process: the loop is
    // then a lookup and an add per channel.
    static LINEAR: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    let linear = LINEAR.get_or_init(|| {
        (0..=u16::MAX)
            .map(|code| crate::srgb::srgb_decode(f64::from(code) / f64::from(u16::MAX)))
            .collect()
    });
    let mut sum = [0.0f64; 3];
    for texel in texels.pixels() {
        for (total, &code) in sum.iter_mut().zip(&texel.0) {
            *total += linear[usize::from(code)];
        }
    }
    let n = count as f64;
    Ok(Rgb::new(sum[0] / n, sum[1] / n, sum[2] / n))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An encoded image of `width` x `height` 8-bit sRGB texels.
    pub(crate) fn encoded(
        width: u32,
        height: u32,
        texels: Vec<u8>,
        format: image::ImageFormat,
    ) -> Vec<u8> {
        let image = image::RgbImage::from_raw(width, height, texels).unwrap();
        let mut out = std::io::Cursor::new(Vec::new());
        image.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    #[test]
    fn the_mean_is_taken_in_linear_light() {
        let png = encoded(
            2,
            2,
            vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 128, 128, 128],
            image::ImageFormat::Png,
        );
        // sRGB 128 is 0.2158605 in linear light.
        let grey = ((128.0 / 255.0 + 0.055) / 1.055f64).powf(2.4);
        let mean = mean_colour(&png, None).unwrap();
        for channel in 0..3 {
            approx::assert_relative_eq!(mean[channel], (1.0 + grey) / 4.0, max_relative = 1e-5);
        }
    }

    #[test]
    fn a_uniform_jpeg_averages_to_its_colour() {
        let jpeg = encoded(8, 8, [200u8, 100, 50].repeat(64), image::ImageFormat::Jpeg);
        let mean = mean_colour(&jpeg, Some("image/jpeg")).unwrap();
        for (channel, code) in [200.0, 100.0, 50.0].into_iter().enumerate() {
            let expected = crate::srgb::srgb_decode(code / 255.0);
            // JPEG's quantization moves a flat colour by a code or two.
            approx::assert_relative_eq!(mean[channel], expected, max_relative = 0.03);
        }
    }

    #[test]
    fn what_is_not_an_image_says_why() {
        assert!(matches!(
            mean_colour(b"not an image", None),
            Err(TextureError::UnknownFormat)
        ));
        assert!(matches!(
            mean_colour(b"\x89PNG\r\n\x1a\n truncated", Some("image/png")),
            Err(TextureError::Decode(_))
        ));
        assert_eq!(
            mean_colour(b"RIFF", Some("image/webp"))
                .unwrap_err()
                .to_string(),
            "an image of type image/webp (rrv reads image/png and image/jpeg)"
        );
    }
}

//! Frames as a webcam's MJPEG stream carries them: baseline JPEG by the `image` crate's encoder
//! (YCbCr for colour, no chroma subsampling: 4:4:4), with the standard Huffman tables of Annex K.3.

use image::{GenericImageView, PixelWithColorType};

/// The encoder refused the image.
#[derive(Debug, thiserror::Error)]
#[error("JPEG encoding failed: {0}")]
pub struct EncodeError(#[source] pub image::ImageError);

/// A frame as a webcam's MJPEG stream carries it: baseline JPEG at `quality` (1–100, clamped).
///
/// # Errors
///
/// [`EncodeError`] when the encoder refuses the image (a side beyond 65535 px).
pub fn encode_mjpeg<I>(image: &I, quality: u8) -> Result<Vec<u8>, EncodeError>
where
    I: GenericImageView,
    I::Pixel: PixelWithColorType,
{
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality.clamp(1, 100))
        .encode_image(image)
        .map_err(EncodeError)?;
    Ok(bytes)
}

//! libjpeg-turbo through TurboJPEG 3 (the `turbojpeg` feature): its scaled inverse DCTs, its
//! progressive-scan limit, its warnings as errors.

use crate::vision::jpeg::{
    DecodeScale, DecoderKind, JpegError, MAX_FRAME_PIXELS, MAX_PROGRESSIVE_SCANS,
};

/// Where a decode writes: interleaved pixels of `format`, `width_px × height_px` of them.
pub(super) struct Output<'a> {
    pub(super) pixels: &'a mut [u8],
    pub(super) width_px: u32,
    pub(super) height_px: u32,
    pub(super) format: turbojpeg::PixelFormat,
}

fn decoder_error(error: turbojpeg::Error) -> JpegError {
    JpegError::Decoder {
        decoder: DecoderKind::TurboJpeg,
        message: error.to_string(),
    }
}

/// A decompressor with the scan limit set; fails only when TurboJPEG cannot allocate its state.
pub(super) fn decompressor() -> Result<turbojpeg::Decompressor, JpegError> {
    let mut decompressor = turbojpeg::Decompressor::new().map_err(decoder_error)?;
    decompressor
        .set_scan_limit(MAX_PROGRESSIVE_SCANS)
        .map_err(decoder_error)?;
    Ok(decompressor)
}

/// TurboJPEG's scaling factor for `scale`.
fn factor(scale: DecodeScale) -> turbojpeg::ScalingFactor {
    match scale {
        DecodeScale::Full => turbojpeg::ScalingFactor::ONE,
        DecodeScale::Half => turbojpeg::ScalingFactor::ONE_HALF,
        DecodeScale::Quarter => turbojpeg::ScalingFactor::ONE_QUARTER,
        DecodeScale::Eighth => turbojpeg::ScalingFactor::ONE_EIGHTH,
    }
}

/// Decodes `data` (a frame with its Huffman tables) at `scale` into `out`, of the frame's size at
/// that scale.
pub(super) fn decode(
    decompressor: &mut turbojpeg::Decompressor,
    data: &[u8],
    scale: DecodeScale,
    out: Output<'_>,
) -> Result<(), JpegError> {
    let Output {
        pixels,
        width_px,
        height_px,
        format,
    } = out;
    let too_large = || JpegError::TooLarge {
        width_px,
        height_px,
        max_pixels: MAX_FRAME_PIXELS,
    };
    let width = usize::try_from(width_px).map_err(|_| too_large())?;
    let height = usize::try_from(height_px).map_err(|_| too_large())?;
    decompressor
        .set_scaling_factor(factor(scale))
        .map_err(decoder_error)?;
    let image = turbojpeg::Image {
        pixels,
        width,
        pitch: width * format.size(),
        height,
        format,
    };
    decompressor.decompress(data, image).map_err(decoder_error)
}

//! The pure-Rust decoder: zune-jpeg in strict mode, straight to luma (or RGB for still images),
//! and the box average that stands in for the scaled inverse DCTs it lacks.

use image::GrayImage;
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

use crate::vision::jpeg::{DecodeScale, DecoderKind, JpegError, JpegHeader, MAX_PROGRESSIVE_SCANS};

/// The largest side a frame header can give (16 bits); the pixel bound is checked before.
const MAX_SIDE_PX: usize = u16::MAX as usize;

/// The output's colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Colour {
    /// One byte per pixel: the luma (Y) as coded.
    Gray,
    /// Three bytes per pixel, interleaved R, G, B.
    Rgb,
}

impl Colour {
    fn colour_space(self) -> ColorSpace {
        match self {
            Self::Gray => ColorSpace::Luma,
            Self::Rgb => ColorSpace::RGB,
        }
    }
}

fn decoder_error(message: impl std::fmt::Display) -> JpegError {
    // zune-jpeg's static messages print with Debug quotes.
    JpegError::Decoder {
        decoder: DecoderKind::Zune,
        message: message.to_string().trim_matches('"').to_owned(),
    }
}

/// Decodes `data` (a frame with its Huffman tables, whose header walk gave `header`) at full size
/// into `out`, `header`'s size in `colour`.
pub(super) fn decode(
    data: &[u8],
    header: &JpegHeader,
    colour: Colour,
    out: &mut [u8],
) -> Result<(), JpegError> {
    if header.arithmetic {
        return Err(JpegError::Arithmetic {
            decoder: DecoderKind::Zune,
        });
    }
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(colour.colour_space())
        .set_strict_mode(true)
        .set_max_width(MAX_SIDE_PX)
        .set_max_height(MAX_SIDE_PX)
        .jpeg_set_max_scans(MAX_PROGRESSIVE_SCANS as usize);
    let mut decoder = JpegDecoder::new_with_options(ZCursor::new(data), options);
    decoder.decode_headers().map_err(decoder_error)?;
    let expected = (
        usize::try_from(header.width_px).unwrap_or(usize::MAX),
        usize::try_from(header.height_px).unwrap_or(usize::MAX),
    );
    if decoder.dimensions() != Some(expected)
        || decoder.output_colorspace() != Some(colour.colour_space())
        || decoder.output_buffer_size() != Some(out.len())
    {
        return Err(decoder_error(format_args!(
            "zune-jpeg reads the frame as {:?} px in {:?}, the header says {}×{} px in {colour:?}",
            decoder.dimensions(),
            decoder.output_colorspace(),
            header.width_px,
            header.height_px
        )));
    }
    decoder.decode_into(out).map_err(decoder_error)
}

/// `full` (`width_px × height_px` grey pixels, row by row) averaged over `scale`'s
/// `divisor × divisor` blocks into `out`, of the rounded-up size [`DecodeScale::scaled_px`]; a
/// block cut by the right or bottom edge averages the pixels it has. Each output pixel is the mean
/// rounded to the nearest grey level, so a uniform area stays as it is.
///
/// Sizes that do not agree do not panic: with `full` shorter than `width_px × height_px` or `out`
/// larger than the scaled size, the pixels beyond are left as they are.
pub fn box_downsample(
    full: &[u8],
    width_px: u32,
    height_px: u32,
    scale: DecodeScale,
    out: &mut GrayImage,
) {
    let divisor = scale.divisor() as usize;
    let width = width_px as usize;
    let height = height_px as usize;
    let out_width = out.width() as usize;
    if width == 0 || out_width == 0 {
        return;
    }
    let mut sums = vec![0u32; out_width];
    let out_pixels: &mut [u8] = out;
    for (out_row, band) in out_pixels
        .chunks_exact_mut(out_width)
        .zip(full.chunks(width * divisor).take(height.div_ceil(divisor)))
    {
        sums.fill(0);
        let rows = band.len() / width;
        for row in band.chunks_exact(width) {
            for (sum, block) in sums.iter_mut().zip(row.chunks(divisor)) {
                *sum += block.iter().map(|&p| u32::from(p)).sum::<u32>();
            }
        }
        for (x, (pixel, &sum)) in out_row.iter_mut().zip(&sums).enumerate() {
            let columns = divisor.min(width.saturating_sub(x * divisor));
            let count = ((rows * columns) as u32).max(1);
            *pixel = ((sum + count / 2) / count) as u8;
        }
    }
}

//! Still images from their bytes (pure): the one decoder of every image a command reads — the
//! chessboard views of `calibrate`, the frame pairs of `stitch`, the PNGs of a frames folder.
//! [`crate::io::image_files`] reads the file within its bound and hands the bytes here.
//!
//! The format is recognised by the file's first bytes, never by its name: PNG, JPEG, PNM
//! (PBM/PGM/PPM/PAM), BMP and TIFF ([`ImageFileFormat::of_bytes`]). Anything else is refused.
//!
//! # Bounds
//!
//! The size is read from the header and checked before anything is allocated for the pixels: at
//! most [`MAX_IMAGE_SIDE_PX`] a side, [`MAX_IMAGE_PIXELS`] in all (the MJPEG frames' own bound,
//! [`jpeg::MAX_FRAME_PIXELS`], so an 8K frame fits) and [`MAX_IMAGE_DECODE_BYTES`] decoded; the
//! image crate's decoders run under the same [`image::Limits`]. A small file whose header claims
//! 20000×20000 px (a decompression bomb) is refused at once, in the memory of its header.
//!
//! # Damage
//!
//! A truncated or corrupt image is an error, never an image with a grey or black hole. JPEGs are
//! decoded through [`jpeg`], the camera frames' decoder (zune-jpeg in strict mode), for which a cut
//! or a code stream out of step is an error: the same decision that counts a replayed frame as
//! corrupt. A JPEG carries no checksum, so this refuses the damage that breaks the entropy-coded
//! stream (a cut, a flipped bit that throws the Huffman decoding out of step, which a lenient
//! decoder would end in grey); a flipped bit that only changes one coefficient's value decodes to a
//! valid, slightly different image, which no decoder can tell from the original. The PNG decoder refuses a chunk whose CRC does not match and data that ends
//! early; the PNM, BMP and TIFF decoders refuse data that ends before the pixels the header
//! promises.

use std::io::Cursor;

use image::{DynamicImage, GrayImage, ImageDecoder as _, ImageReader, Limits};

use crate::vision::jpeg::{self, DecodeScale, JpegError};

/// Longest side of an image read, in pixels: four times a 4K frame's width.
pub const MAX_IMAGE_SIDE_PX: u32 = 16_384;

/// Most pixels an image read may have: the MJPEG frames' bound, 2²⁵ ≈ 33.5 Mpx (an 8K UHD frame
/// is 33.2 Mpx).
pub const MAX_IMAGE_PIXELS: u64 = jpeg::MAX_FRAME_PIXELS;

/// Most bytes a decoded image may take (the image crate's `max_alloc`): 512 MiB, twenty times a
/// 4K RGB frame (24.9 MB) and room for the largest image [`MAX_IMAGE_PIXELS`] allows at 16-bit
/// RGBA (256 MiB).
pub const MAX_IMAGE_DECODE_BYTES: u64 = 512 << 20;

/// How many of a refused file's first bytes its error shows.
const SHOWN_FIRST_BYTES: usize = 8;

/// The formats read, by their signatures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFileFormat {
    Png,
    Jpeg,
    /// Netpbm: PBM, PGM, PPM (ASCII or binary) and PAM.
    Pnm,
    Bmp,
    Tiff,
}

impl ImageFileFormat {
    /// The format whose signature `bytes` start with: PNG `89 50 4E 47 0D 0A 1A 0A`, JPEG
    /// `FF D8 FF`, PNM `P1`–`P7`, BMP `BM`, TIFF `II*\0` or `MM\0*` (BigTIFF `II+\0`, `MM\0+`).
    #[must_use]
    pub fn of_bytes(bytes: &[u8]) -> Option<Self> {
        const PNG: &[u8] = b"\x89PNG\r\n\x1a\n";
        const TIFF: [&[u8]; 4] = [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"];
        if bytes.starts_with(PNG) {
            Some(Self::Png)
        } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
            Some(Self::Jpeg)
        } else if let [b'P', b'1'..=b'7', ..] = bytes {
            Some(Self::Pnm)
        } else if bytes.starts_with(b"BM") {
            Some(Self::Bmp)
        } else if TIFF.iter().any(|signature| bytes.starts_with(signature)) {
            Some(Self::Tiff)
        } else {
            None
        }
    }

    /// The format's name in messages.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Png => "PNG",
            Self::Jpeg => "JPEG",
            Self::Pnm => "PNM",
            Self::Bmp => "BMP",
            Self::Tiff => "TIFF",
        }
    }

    fn image_format(self) -> image::ImageFormat {
        match self {
            Self::Png => image::ImageFormat::Png,
            Self::Jpeg => image::ImageFormat::Jpeg,
            Self::Pnm => image::ImageFormat::Pnm,
            Self::Bmp => image::ImageFormat::Bmp,
            Self::Tiff => image::ImageFormat::Tiff,
        }
    }
}

/// Why bytes are not an image read here.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ImageFileError {
    #[error(
        "not an image read here (PNG, JPEG, PGM/PPM, BMP or TIFF, recognised by their first bytes): it starts {first_bytes:02X?}"
    )]
    UnknownFormat { first_bytes: Vec<u8> },
    #[error(
        "the {format} header claims {width_px}×{height_px} px; an image read has at most {max_side_px} px a side and {max_pixels} px in all"
    )]
    TooLarge {
        format: &'static str,
        width_px: u32,
        height_px: u32,
        max_side_px: u32,
        max_pixels: u64,
    },
    #[error(
        "the {format} image of {width_px}×{height_px} px needs {bytes} bytes decoded, more than the {max_bytes} an image may take"
    )]
    TooManyBytes {
        format: &'static str,
        width_px: u32,
        height_px: u32,
        bytes: u64,
        max_bytes: u64,
    },
    #[error("damaged or unsupported JPEG: {0}")]
    Jpeg(#[from] JpegError),
    #[error("damaged or unsupported {format}: {message}")]
    Decode {
        format: &'static str,
        message: String,
    },
}

/// The bounds the image crate's decoders run under.
fn limits() -> Limits {
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE_PX);
    limits.max_image_height = Some(MAX_IMAGE_SIDE_PX);
    limits.max_alloc = Some(MAX_IMAGE_DECODE_BYTES);
    limits
}

/// Refuses a size beyond [`MAX_IMAGE_SIDE_PX`] or [`MAX_IMAGE_PIXELS`].
fn check_size(
    format: ImageFileFormat,
    width_px: u32,
    height_px: u32,
) -> Result<(), ImageFileError> {
    let pixels = u64::from(width_px) * u64::from(height_px);
    if width_px > MAX_IMAGE_SIDE_PX || height_px > MAX_IMAGE_SIDE_PX || pixels > MAX_IMAGE_PIXELS {
        return Err(ImageFileError::TooLarge {
            format: format.name(),
            width_px,
            height_px,
            max_side_px: MAX_IMAGE_SIDE_PX,
            max_pixels: MAX_IMAGE_PIXELS,
        });
    }
    Ok(())
}

/// The format of `bytes`, or the error naming their first bytes.
fn format_of(bytes: &[u8]) -> Result<ImageFileFormat, ImageFileError> {
    ImageFileFormat::of_bytes(bytes).ok_or_else(|| ImageFileError::UnknownFormat {
        first_bytes: bytes.iter().take(SHOWN_FIRST_BYTES).copied().collect(),
    })
}

/// A JPEG's header checked against the bounds; whether it has a single (grey) component.
fn checked_jpeg_is_gray(bytes: &[u8]) -> Result<bool, ImageFileError> {
    let header = jpeg::segments::read_header(bytes)?;
    check_size(ImageFileFormat::Jpeg, header.width_px, header.height_px)?;
    Ok(header.components.len() == 1)
}

/// Decodes a non-JPEG image with the image crate, its size checked from the header first.
fn decode_with_image_crate(
    format: ImageFileFormat,
    bytes: &[u8],
) -> Result<DynamicImage, ImageFileError> {
    let decode_error = |error: image::ImageError| ImageFileError::Decode {
        format: format.name(),
        message: error.to_string(),
    };
    // The side limits are checked here, with the numbers in the message, before the decoder's own.
    let mut header_limits = limits();
    header_limits.max_image_width = None;
    header_limits.max_image_height = None;
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format.image_format());
    reader.limits(header_limits);
    let mut decoder = reader.into_decoder().map_err(decode_error)?;
    let (width_px, height_px) = decoder.dimensions();
    check_size(format, width_px, height_px)?;
    let needed = decoder.total_bytes();
    if needed > MAX_IMAGE_DECODE_BYTES {
        return Err(ImageFileError::TooManyBytes {
            format: format.name(),
            width_px,
            height_px,
            bytes: needed,
            max_bytes: MAX_IMAGE_DECODE_BYTES,
        });
    }
    decoder.set_limits(limits()).map_err(decode_error)?;
    DynamicImage::from_decoder(decoder).map_err(decode_error)
}

/// The image in `bytes`, as decoded: grey or colour, 8 or 16 bits (JPEGs as 8-bit grey or RGB).
///
/// # Errors
///
/// [`ImageFileError`]: an unknown format, a size beyond the bounds, damaged data.
pub fn decode_image(bytes: &[u8]) -> Result<DynamicImage, ImageFileError> {
    match format_of(bytes)? {
        ImageFileFormat::Jpeg => {
            if checked_jpeg_is_gray(bytes)? {
                Ok(DynamicImage::ImageLuma8(jpeg::decode_gray(
                    bytes,
                    DecodeScale::Full,
                )?))
            } else {
                Ok(DynamicImage::ImageRgb8(jpeg::decode_rgb(bytes)?))
            }
        }
        format => decode_with_image_crate(format, bytes),
    }
}

/// The image in `bytes` as 8-bit grey: a JPEG's luminance as coded, any other image through the
/// image crate's conversion (ITU-R BT.709 weights for colour).
///
/// # Errors
///
/// As [`decode_image`].
pub fn decode_gray(bytes: &[u8]) -> Result<GrayImage, ImageFileError> {
    match format_of(bytes)? {
        ImageFileFormat::Jpeg => {
            checked_jpeg_is_gray(bytes)?;
            Ok(jpeg::decode_gray(bytes, DecodeScale::Full)?)
        }
        format => Ok(decode_with_image_crate(format, bytes)?.into_luma8()),
    }
}

/// Fuzz body of the still-image reader: any bytes; an image decoded is within the bounds, and its
/// grey decode has the same size. A broken invariant panics. Returns whether the bytes decoded.
pub fn fuzz_image_decode(data: &[u8]) -> bool {
    let Ok(image) = decode_image(data) else {
        return false;
    };
    let (width_px, height_px) = (image.width(), image.height());
    assert!(width_px <= MAX_IMAGE_SIDE_PX && height_px <= MAX_IMAGE_SIDE_PX);
    assert!(u64::from(width_px) * u64::from(height_px) <= MAX_IMAGE_PIXELS);
    let gray = decode_gray(data).unwrap_or_else(|e| panic!("decoded in colour, not in grey: {e}"));
    assert_eq!(gray.dimensions(), (width_px, height_px));
    true
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    use image::{ImageFormat, Rgb, RgbImage};

    use crate::fuzzing::{
        card, card_jpeg, encoded, flip_breaking_the_code_stream, png_header_claiming,
    };
    #[test]
    fn every_format_is_recognised_by_its_first_bytes_and_reads_the_same_pixels() {
        let card = DynamicImage::ImageLuma8(card(40, 24));
        for format in [
            ImageFormat::Png,
            ImageFormat::Pnm,
            ImageFormat::Bmp,
            ImageFormat::Tiff,
        ] {
            let bytes = encoded(&card, format);
            let expected = match format {
                ImageFormat::Png => ImageFileFormat::Png,
                ImageFormat::Pnm => ImageFileFormat::Pnm,
                ImageFormat::Bmp => ImageFileFormat::Bmp,
                _ => ImageFileFormat::Tiff,
            };
            assert_eq!(ImageFileFormat::of_bytes(&bytes), Some(expected));
            assert_eq!(
                decode_gray(&bytes).unwrap(),
                card.to_luma8(),
                "{format:?} reads back other pixels"
            );
        }
        let jpeg = card_jpeg(40, 24);
        assert_eq!(
            ImageFileFormat::of_bytes(&jpeg),
            Some(ImageFileFormat::Jpeg)
        );
        let gray = decode_gray(&jpeg).unwrap();
        assert_eq!(gray.dimensions(), (40, 24));
        let colour = decode_image(&jpeg).unwrap();
        assert!(colour.color().has_color());
        // A colour PPM stays colour.
        let rgb = DynamicImage::ImageRgb8(RgbImage::from_pixel(5, 3, Rgb([200, 10, 30])));
        let ppm = encoded(&rgb, ImageFormat::Pnm);
        assert_eq!(decode_image(&ppm).unwrap(), rgb);
    }

    #[test]
    fn unknown_bytes_are_refused_naming_their_start() {
        assert_eq!(
            decode_image(b"GIF89a....").unwrap_err().to_string(),
            "not an image read here (PNG, JPEG, PGM/PPM, BMP or TIFF, recognised by their first \
             bytes): it starts [47, 49, 46, 38, 39, 61, 2E, 2E]"
        );
        assert!(matches!(
            decode_image(b""),
            Err(ImageFileError::UnknownFormat { .. })
        ));
    }

    #[test]
    fn a_header_claiming_20000_by_20000_px_is_refused_before_allocation() {
        let bomb = png_header_claiming(20_000, 20_000);
        assert_eq!(
            decode_gray(&bomb).unwrap_err().to_string(),
            "the PNG header claims 20000×20000 px; an image read has at most 16384 px a side and \
             33554432 px in all"
        );
        // Within the side bound but beyond the pixel count.
        assert!(matches!(
            decode_image(&png_header_claiming(16_000, 16_000)),
            Err(ImageFileError::TooLarge { .. })
        ));
        // A JPEG frame header claiming 65535×65535.
        let mut jpeg = card_jpeg(16, 16);
        let sof = jpeg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
        jpeg[sof + 5..sof + 9].copy_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF]);
        assert!(
            matches!(decode_gray(&jpeg), Err(ImageFileError::TooLarge { .. })),
            "{:?}",
            decode_gray(&jpeg)
        );
    }

    #[test]
    fn a_jpeg_cut_in_half_or_with_a_flipped_bit_is_refused_not_filled_grey() {
        let jpeg = card_jpeg(320, 240);
        assert!(decode_gray(&jpeg).is_ok());
        let half = &jpeg[..jpeg.len() / 2];
        let error = decode_gray(half).unwrap_err().to_string();
        assert!(
            error.starts_with("damaged or unsupported JPEG: JPEG decoder: "),
            "{error}"
        );
        assert!(decode_image(half).is_err());
        let flipped = flip_breaking_the_code_stream(&jpeg);
        assert_eq!(flipped.len(), jpeg.len());
        let error = decode_gray(&flipped).unwrap_err().to_string();
        assert!(error.contains("JPEG decoder"), "{error}");
        assert!(decode_image(&flipped).is_err());
    }

    #[test]
    fn truncated_or_corrupt_pngs_bmps_pnms_and_tiffs_are_refused() {
        let card = DynamicImage::ImageLuma8(card(64, 48));
        for format in [
            ImageFormat::Png,
            ImageFormat::Pnm,
            ImageFormat::Bmp,
            ImageFormat::Tiff,
        ] {
            let bytes = encoded(&card, format);
            let cut = &bytes[..bytes.len() * 2 / 3];
            assert!(
                decode_gray(cut).is_err(),
                "{format:?} cut to two thirds decodes"
            );
        }
        // A flipped bit in a PNG's pixel data fails its chunk's CRC.
        let mut png = encoded(&card, ImageFormat::Png);
        let idat = png.windows(4).position(|w| w == b"IDAT").unwrap();
        png[idat + 10] ^= 0x01;
        let error = decode_gray(&png).unwrap_err().to_string();
        assert!(error.starts_with("damaged or unsupported PNG: "), "{error}");
    }
}

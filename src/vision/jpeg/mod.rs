//! The ceiling webcams' Motion-JPEG frames (pure): a bounds-checked walk over a frame's marker
//! segments that reads its header ([`segments`]), the Huffman tables webcams leave out
//! ([`huffman`]), the reusable greyscale decoder for the 30 frames per second of each camera (here),
//! and the encoder that makes such frames ([`encode`]).
//!
//! # The marker walk
//!
//! A JPEG interchange stream (ISO/IEC 10918-1 § B.1, B.2) is the marker SOI (`FF D8`) followed by
//! marker segments: `FF`, a marker code, a big-endian 16-bit length that counts itself but not the
//! marker, and the payload. Any number of fill bytes `FF` may precede a marker (§ B.1.1.2); the
//! markers TEM and RST0–RST7 stand alone without a length. The frame header SOFn (§ B.2.2) gives
//! the size and each component's sampling factors; the first SOS starts the entropy-coded data,
//! where the header ends and the walk stops. The walk is sans-IO over a byte slice: every read is
//! checked, and a truncated or corrupt header is a [`JpegError`] that names the byte offset.
//!
//! # Frames without Huffman tables
//!
//! Motion-JPEG webcams (the UVC MJPEG payload, like the AVI MJPEG format before it) commonly send
//! frames without a DHT segment: they are coded with the typical tables of Annex K.3 (Tables K.3 to
//! K.6, luminance and chrominance, DC and AC), which the decoder is expected to know.
//! [`huffman::with_default_huffman_tables`] inserts exactly those four tables as one DHT segment right
//! before the frame header, which makes the frame a standalone JPEG any decoder or viewer reads
//! (tables may be defined anywhere before the scan that uses them, § B.2.4.2). The decoder here does
//! the same before decoding, into a buffer it reuses.
//!
//! # Decoding
//!
//! Two decoders behind one [`GrayDecoder`], chosen per camera by [`DecoderKind`]:
//!
//! - **zune-jpeg** ([`DecoderKind::Zune`], the default and the only one in a default build): pure
//!   Rust, so the project builds with nothing but the Rust toolchain. It decodes straight to luma
//!   (a YCbCr frame's chroma blocks are entropy-decoded, as the Huffman stream must be followed to
//!   stay in step, but not inverse-transformed, upsampled or colour-converted), in strict mode, so
//!   a frame that a USB transfer cut short or whose code stream a flipped bit broke is an error,
//!   not an image filled grey. It has no reduced-size inverse DCTs: a [`DecodeScale`] below full
//!   is a full decode (into a buffer the decoder keeps) and a box average over each
//!   `divisor × divisor` block ([`box_downsample`]), the image the scaled DCTs approximate. It
//!   takes Huffman-coded frames only: an arithmetic-coded one is [`JpegError::Arithmetic`], which
//!   the camera pipeline counts as a corrupt frame.
//! - **TurboJPEG 3** (libjpeg-turbo through the `turbojpeg` crate; [`DecoderKind::TurboJpeg`],
//!   only in a build with the `turbojpeg` cargo feature, whose build needs cmake and nasm): SIMD
//!   Huffman and IDCT code, arithmetic decoding, and libjpeg's reduced-size inverse DCTs (each 8×8
//!   block's spectrum inverted at 4×4, 2×2 or 1×1), so a scaled image costs about 0.7 of a full
//!   decode (the entropy decoding, which scaling cannot skip, dominates). Its warnings ("Corrupt
//!   JPEG data: …", "Premature end of JPEG file") are errors, as zune-jpeg's strict mode is.
//!
//! The default was chosen by measurement and by what it costs to build. On the 3840×2160 4:4:4
//! frames of `bench camera --res 4k --json` (quality 85, one thread, the same frames for both, on
//! a 2-core machine shared with other builds) zune-jpeg decoded to grey in 29.5 ms at the median
//! against libjpeg-turbo's 18.1 ms (1.63×) in one run and 27.9 against 25.2 ms (1.11×) in the next
//! (`decode_ms_by_decoder`); earlier, on a 4:2:2 webcam-like frame at quality 80, 30.3 against
//! 20.7 ms (1.46×). The decode is most of a frame's pipeline (the detection adds about 5 ms), so
//! in real time both cameras keep up at 15 Hz and neither at 20 Hz with either decoder (zune-jpeg
//! dropped 5 of 300 frames at 15 Hz in that run, libjpeg-turbo none). A default build that needs
//! no cmake or nasm is worth that; a lab that needs the speed or the scaled decodes builds with the
//! feature. The
//! two decoders' full-size grey images of the same frame differ by at most 2 grey levels, 0.25 on
//! average, on the tests' frames of every subsampling (their integer inverse DCTs round
//! differently).

pub mod encode;
pub mod huffman;
pub mod segments;
#[cfg(feature = "turbojpeg")]
mod turbo;
mod zune;

#[cfg(test)]
mod tests;

use image::{GrayImage, RgbImage};

pub use zune::box_downsample;

use crate::vision::jpeg::huffman::insert_standard_tables;
use crate::vision::jpeg::segments::{HeaderScan, scan_header};

/// Largest frame, in pixels, that is decoded: 2²⁵ ≈ 33.5 Mpx, so an 8K UHD frame (7680×4320 =
/// 33.2 Mpx) fits, while a corrupt header claiming up to 65535×65535 px cannot make the decoder
/// allocate gigabytes.
pub const MAX_FRAME_PIXELS: u64 = 1 << 25;

/// Most scans a progressive frame may have, for either decoder: libjpeg-turbo's advice against the
/// progressive-scan denial of service (its `djpeg -maxscans` and TurboJPEG's `TJPARAM_SCANLIMIT`
/// documentation). Webcams send baseline frames with one scan; a progressive photograph has about
/// ten.
const MAX_PROGRESSIVE_SCANS: u32 = 500;

/// The byte that starts every marker, and the fill byte that may repeat before it (§ B.1.1.2).
const MARKER_PREFIX: u8 = 0xFF;

/// Marker codes (Table B.1) the walk treats specially.
mod marker {
    /// Start of image.
    pub const SOI: u8 = 0xD8;
    /// End of image.
    pub const EOI: u8 = 0xD9;
    /// Start of scan: the entropy-coded data follows its segment.
    pub const SOS: u8 = 0xDA;
    /// Define Huffman tables.
    pub const DHT: u8 = 0xC4;
    /// Reserved for JPEG extensions; in the SOFn range but not a frame header.
    pub const JPG: u8 = 0xC8;
    /// Define arithmetic coding conditioning; in the SOFn range but not a frame header.
    pub const DAC: u8 = 0xCC;
    /// First and last of the frame header markers SOF0–SOF15 (less DHT, JPG and DAC).
    pub const SOF_FIRST: u8 = 0xC0;
    /// See [`SOF_FIRST`].
    pub const SOF_LAST: u8 = 0xCF;
    /// For temporary private use in arithmetic coding; stands alone.
    pub const TEM: u8 = 0x01;
    /// First and last restart marker RST0–RST7; they stand alone.
    pub const RST_FIRST: u8 = 0xD0;
    /// See [`RST_FIRST`].
    pub const RST_LAST: u8 = 0xD7;
}

/// What a frame header may not be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameHeaderProblem {
    /// No components.
    #[error("it has no components")]
    NoComponents,
    /// A width of zero.
    #[error("its width is 0")]
    ZeroWidth,
    /// A sampling factor outside 1 to 4.
    #[error("component {component_id} has sampling factors {h}×{v}, each must be 1 to 4")]
    Sampling {
        /// The component's id in the frame header.
        component_id: u8,
        /// Horizontal sampling factor.
        h: u8,
        /// Vertical sampling factor.
        v: u8,
    },
}

/// JPEG features the decoder here does not take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum UnsupportedFeature {
    /// Samples of other than 8 bits.
    #[error("{bits}-bit samples (8-bit only)")]
    Precision {
        /// The frame's sample precision.
        bits: u8,
    },
    /// Lossless coding (SOF3, SOF11).
    #[error("lossless coding")]
    Lossless,
    /// Hierarchical (differential) coding (SOF5–7, SOF13–15).
    #[error("hierarchical coding")]
    Hierarchical,
    /// A height of 0 in the frame header, to be given by a DNL marker after the first scan.
    #[error("the height given by a DNL marker")]
    HeightFromDnl,
    /// More than four components.
    #[error("{components} components (at most 4)")]
    Components {
        /// The frame's component count.
        components: u8,
    },
}

/// Errors of reading and decoding a JPEG frame; offsets count bytes from the frame's start.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JpegError {
    /// The data does not start with the SOI marker.
    #[error(
        "not a JPEG: the data does not start with the SOI marker FF D8 (it starts {first_bytes:02X?})"
    )]
    NotJpeg {
        /// Up to the first two bytes.
        first_bytes: Vec<u8>,
    },
    /// The header ends in the middle of a marker or segment.
    #[error("JPEG truncated: the {what} at byte {offset} runs past the end of the {len} bytes")]
    Truncated {
        /// Where the cut item starts.
        offset: usize,
        /// Length of the data.
        len: usize,
        /// What was being read.
        what: &'static str,
    },
    /// A marker was expected and another byte found.
    #[error("expected a marker (FF and a code) at byte {offset}, found {found:#04X}")]
    ExpectedMarker {
        /// Where the marker was expected.
        offset: usize,
        /// The byte there.
        found: u8,
    },
    /// A segment's length field is shorter than the field itself, or a frame header's does not
    /// match its component count.
    #[error("segment FF{marker:02X} at byte {offset} has an impossible length of {length} bytes")]
    BadSegmentLength {
        /// Where the segment's marker starts.
        offset: usize,
        /// The segment's marker code.
        marker: u8,
        /// Its length field.
        length: u16,
    },
    /// The frame header (SOFn) holds a value no frame can have.
    #[error("bad frame header at byte {offset}: {problem}")]
    BadFrameHeader {
        /// Where the frame header's marker starts.
        offset: usize,
        /// What is wrong.
        problem: FrameHeaderProblem,
    },
    /// The first scan comes before any frame header.
    #[error("the first scan (SOS at byte {offset}) comes before any frame header (SOF)")]
    MissingFrameHeader {
        /// Where the SOS marker starts.
        offset: usize,
    },
    /// The image ends before its first scan.
    #[error("end of image (EOI at byte {offset}) before any scan (SOS)")]
    NoScan {
        /// Where the EOI marker starts.
        offset: usize,
    },
    /// A JPEG feature the decoder does not take.
    #[error("unsupported JPEG (frame header at byte {offset}): {feature}")]
    Unsupported {
        /// Where the frame header's marker starts.
        offset: usize,
        /// What is not supported.
        feature: UnsupportedFeature,
    },
    /// The frame has more pixels than [`MAX_FRAME_PIXELS`].
    #[error("frame of {width_px}×{height_px} px exceeds the {max_pixels} px a frame may have")]
    TooLarge {
        /// The frame's width.
        width_px: u32,
        /// The frame's height.
        height_px: u32,
        /// [`MAX_FRAME_PIXELS`].
        max_pixels: u64,
    },
    /// The output image's size differs from the frame's at the requested scale.
    #[error(
        "frame decodes to {frame_width_px}×{frame_height_px} px at {scale:?} scale, the output image is {out_width_px}×{out_height_px} px"
    )]
    WrongDimensions {
        /// The frame's width at the scale.
        frame_width_px: u32,
        /// The frame's height at the scale.
        frame_height_px: u32,
        /// The scale.
        scale: DecodeScale,
        /// The output image's width.
        out_width_px: u32,
        /// The output image's height.
        out_height_px: u32,
    },
    /// The decoder failed (zune-jpeg in strict mode) or warned (TurboJPEG), e.g. on corrupt or cut
    /// entropy-coded data.
    #[error("JPEG decoder: {message} ({decoder})")]
    Decoder {
        /// The decoder that failed.
        decoder: DecoderKind,
        /// Its message.
        message: String,
    },
    /// An arithmetic-coded frame (SOF9, SOF10) given to a decoder that reads Huffman-coded ones
    /// only (zune-jpeg).
    #[error(
        "arithmetic-coded JPEG: the {decoder} decoder reads Huffman-coded frames only (the turbojpeg decoder of a build with the `turbojpeg` feature reads both)"
    )]
    Arithmetic {
        /// The decoder that refused it.
        decoder: DecoderKind,
    },
    /// A decoder this build does not have.
    #[error(
        "the {decoder} decoder is not in this build: build with `--features {decoder}` (which needs cmake and nasm)"
    )]
    NotBuilt {
        /// The decoder asked for.
        decoder: DecoderKind,
    },
}

/// Which library decodes the frames (see the module documentation for how they differ).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum DecoderKind {
    /// zune-jpeg: pure Rust, in every build; reduced scales are a full decode and a box average;
    /// Huffman-coded frames only.
    #[default]
    Zune,
    /// libjpeg-turbo through TurboJPEG: only in a build with the `turbojpeg` feature; faster, with
    /// reduced-size inverse DCTs and arithmetic decoding.
    TurboJpeg,
}

impl DecoderKind {
    /// Every decoder, whether built or not, the default first.
    pub const ALL: [DecoderKind; 2] = [Self::Zune, Self::TurboJpeg];

    /// The decoder's name on the command line: `zune`, `turbojpeg` (also the cargo feature's).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Zune => "zune",
            Self::TurboJpeg => "turbojpeg",
        }
    }

    /// Whether this build has the decoder: zune always, turbojpeg with the `turbojpeg` feature.
    pub const fn is_built(self) -> bool {
        match self {
            Self::Zune => true,
            Self::TurboJpeg => cfg!(feature = "turbojpeg"),
        }
    }

    /// The decoders this build has, the default first.
    pub fn built() -> Vec<DecoderKind> {
        Self::ALL.into_iter().filter(|k| k.is_built()).collect()
    }
}

impl std::fmt::Display for DecoderKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One component of a frame: its id and sampling factors (§ B.2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Component {
    /// Component identifier (1, 2, 3 for Y, Cb, Cr in JFIF frames).
    pub id: u8,
    /// Horizontal sampling factor, 1 to 4.
    pub h_sampling: u8,
    /// Vertical sampling factor, 1 to 4.
    pub v_sampling: u8,
}

/// What a frame header says: size, components and coding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JpegHeader {
    /// Width of the frame.
    pub width_px: u32,
    /// Height of the frame.
    pub height_px: u32,
    /// The components in frame header order (a 4:2:2 YCbCr frame: Y 2×1, Cb 1×1, Cr 1×1).
    pub components: Vec<Component>,
    /// Progressive coding (SOF2, SOF10); otherwise sequential (baseline or extended).
    pub progressive: bool,
    /// Arithmetic coding (SOF9, SOF10); otherwise Huffman coding.
    pub arithmetic: bool,
}

impl JpegHeader {
    /// The size of the frame decoded at `scale`: `(width_px, height_px)`.
    pub fn scaled_size_px(&self, scale: DecodeScale) -> (u32, u32) {
        (
            scale.scaled_px(self.width_px),
            scale.scaled_px(self.height_px),
        )
    }
}

/// The sizes a frame can be decoded at: TurboJPEG's reduced-size inverse DCTs, or (zune-jpeg) a
/// full decode box-averaged to the same size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DecodeScale {
    /// Every pixel.
    Full,
    /// Half width and height.
    Half,
    /// A quarter of the width and height.
    Quarter,
    /// An eighth of the width and height (one pixel per 8×8 block).
    Eighth,
}

impl DecodeScale {
    /// Every scale, largest first.
    pub const ALL: [DecodeScale; 4] = [Self::Full, Self::Half, Self::Quarter, Self::Eighth];

    /// How many full-size pixels one scaled pixel spans along each axis.
    pub const fn divisor(self) -> u32 {
        match self {
            Self::Full => 1,
            Self::Half => 2,
            Self::Quarter => 4,
            Self::Eighth => 8,
        }
    }

    /// A full-size length at this scale, rounded up as libjpeg does (`TJSCALED`).
    pub const fn scaled_px(self, full_px: u32) -> u32 {
        full_px.div_ceil(self.divisor())
    }
}

/// Decodes a frame to greyscale at `scale` with the default decoder ([`DecoderKind::Zune`]),
/// inserting the standard Huffman tables when it has none. For a stream of frames, [`GrayDecoder`]
/// saves the set-up and the buffers.
pub fn decode_gray(jpeg: &[u8], scale: DecodeScale) -> Result<GrayImage, JpegError> {
    GrayDecoder::new(DecoderKind::default())?.decode(jpeg, scale)
}

/// A greyscale decoder for a stream of frames, one per camera: the decoder's state (TurboJPEG's
/// decompressor; zune-jpeg's options), the buffer for frames that need their Huffman tables
/// inserted and (zune-jpeg) the full-size frame a reduced scale is averaged from, all reused from
/// frame to frame. It is `Send`, so a camera's thread may own it.
pub struct GrayDecoder {
    backend: Backend,
    /// The last frame that lacked Huffman tables, with them inserted.
    with_tables: Vec<u8>,
    /// zune-jpeg's full-size decode of the last frame decoded at a reduced scale.
    full_size: Vec<u8>,
}

/// The library behind a [`GrayDecoder`].
enum Backend {
    Zune,
    #[cfg(feature = "turbojpeg")]
    Turbo(turbojpeg::Decompressor),
}

impl std::fmt::Debug for GrayDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrayDecoder")
            .field("kind", &self.kind())
            .field("with_tables_capacity", &self.with_tables.capacity())
            .field("full_size_capacity", &self.full_size.capacity())
            .finish_non_exhaustive()
    }
}

impl GrayDecoder {
    /// A decoder of `kind`.
    ///
    /// # Errors
    ///
    /// [`JpegError::NotBuilt`] for a decoder this build lacks; [`JpegError::Decoder`] when
    /// TurboJPEG cannot allocate its state.
    pub fn new(kind: DecoderKind) -> Result<Self, JpegError> {
        let backend = match kind {
            DecoderKind::Zune => Backend::Zune,
            #[cfg(feature = "turbojpeg")]
            DecoderKind::TurboJpeg => Backend::Turbo(turbo::decompressor()?),
            #[cfg(not(feature = "turbojpeg"))]
            DecoderKind::TurboJpeg => return Err(JpegError::NotBuilt { decoder: kind }),
        };
        Ok(Self {
            backend,
            with_tables: Vec::new(),
            full_size: Vec::new(),
        })
    }

    /// Which library decodes.
    pub fn kind(&self) -> DecoderKind {
        match self.backend {
            Backend::Zune => DecoderKind::Zune,
            #[cfg(feature = "turbojpeg")]
            Backend::Turbo(_) => DecoderKind::TurboJpeg,
        }
    }

    /// Decodes a frame to a new greyscale image at `scale`.
    ///
    /// # Errors
    ///
    /// [`JpegError`]: a damaged or unsupported header, a frame beyond [`MAX_FRAME_PIXELS`], the
    /// decoder's error on the entropy-coded data.
    pub fn decode(&mut self, jpeg: &[u8], scale: DecodeScale) -> Result<GrayImage, JpegError> {
        let scan = scan_header(jpeg)?;
        check_frame_size(&scan.header)?;
        let (width_px, height_px) = scan.header.scaled_size_px(scale);
        let mut out = GrayImage::new(width_px, height_px);
        self.decompress_gray(jpeg, &scan, scale, &mut out)?;
        Ok(out)
    }

    /// Decodes a frame into `out`, which must have the frame's size at `scale`
    /// ([`JpegHeader::scaled_size_px`]); it is overwritten whole. The decoder's own buffers are
    /// reused, so TurboJPEG allocates nothing once they have grown to the frame size; zune-jpeg
    /// allocates its per-frame working rows inside the library.
    ///
    /// # Errors
    ///
    /// As [`Self::decode`], and [`JpegError::WrongDimensions`] for an `out` of another size.
    pub fn decode_into(
        &mut self,
        jpeg: &[u8],
        scale: DecodeScale,
        out: &mut GrayImage,
    ) -> Result<(), JpegError> {
        let scan = scan_header(jpeg)?;
        check_frame_size(&scan.header)?;
        let (frame_width_px, frame_height_px) = scan.header.scaled_size_px(scale);
        let (out_width_px, out_height_px) = out.dimensions();
        if (frame_width_px, frame_height_px) != (out_width_px, out_height_px) {
            return Err(JpegError::WrongDimensions {
                frame_width_px,
                frame_height_px,
                scale,
                out_width_px,
                out_height_px,
            });
        }
        self.decompress_gray(jpeg, &scan, scale, out)
    }

    /// Decodes into `out`, already of the frame's size at `scale`.
    fn decompress_gray(
        &mut self,
        jpeg: &[u8],
        scan: &HeaderScan,
        scale: DecodeScale,
        out: &mut GrayImage,
    ) -> Result<(), JpegError> {
        let data = if scan.needs_standard_tables() {
            insert_standard_tables(jpeg, scan.frame_start, &mut self.with_tables);
            &self.with_tables[..]
        } else {
            jpeg
        };
        match &mut self.backend {
            Backend::Zune => {
                if scale == DecodeScale::Full {
                    return zune::decode(data, &scan.header, zune::Colour::Gray, out);
                }
                let (width_px, height_px) = (scan.header.width_px, scan.header.height_px);
                let full_len = usize::try_from(u64::from(width_px) * u64::from(height_px))
                    .map_err(|_| JpegError::TooLarge {
                        width_px,
                        height_px,
                        max_pixels: MAX_FRAME_PIXELS,
                    })?;
                self.full_size.resize(full_len, 0);
                zune::decode(data, &scan.header, zune::Colour::Gray, &mut self.full_size)?;
                box_downsample(&self.full_size, width_px, height_px, scale, out);
                Ok(())
            }
            #[cfg(feature = "turbojpeg")]
            Backend::Turbo(decompressor) => {
                let (width_px, height_px) = out.dimensions();
                let pixels: &mut [u8] = out;
                turbo::decode(
                    decompressor,
                    data,
                    scale,
                    turbo::Output {
                        pixels,
                        width_px,
                        height_px,
                        format: turbojpeg::PixelFormat::GRAY,
                    },
                )
            }
        }
    }
}

/// Decodes a JPEG to 8-bit RGB at full size with the default decoder (a colour still image, such
/// as a frame given to `stitch panorama`), with the checks of [`decode_gray`]: the size bound
/// before any allocation, and corrupt or cut entropy-coded data as an error.
///
/// # Errors
///
/// As [`GrayDecoder::decode`].
pub fn decode_rgb(jpeg: &[u8]) -> Result<RgbImage, JpegError> {
    let scan = scan_header(jpeg)?;
    check_frame_size(&scan.header)?;
    let completed;
    let data = if scan.needs_standard_tables() {
        let mut with_tables = Vec::new();
        insert_standard_tables(jpeg, scan.frame_start, &mut with_tables);
        completed = with_tables;
        &completed[..]
    } else {
        jpeg
    };
    let mut out = RgbImage::new(scan.header.width_px, scan.header.height_px);
    zune::decode(data, &scan.header, zune::Colour::Rgb, &mut out)?;
    Ok(out)
}

/// Rejects frames above [`MAX_FRAME_PIXELS`] before anything is allocated for them.
fn check_frame_size(header: &JpegHeader) -> Result<(), JpegError> {
    let pixels = u64::from(header.width_px) * u64::from(header.height_px);
    if pixels > MAX_FRAME_PIXELS {
        return Err(JpegError::TooLarge {
            width_px: header.width_px,
            height_px: header.height_px,
            max_pixels: MAX_FRAME_PIXELS,
        });
    }
    Ok(())
}

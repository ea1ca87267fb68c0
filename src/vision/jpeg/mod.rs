//! The ceiling webcams' Motion-JPEG frames as greyscale images (pure): a bounds-checked walk over a
//! frame's marker segments that reads its header and supplies the Huffman tables webcams leave out,
//! and a reusable greyscale decoder for the 30 frames per second of each camera.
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
//! [`with_default_huffman_tables`] inserts exactly those four tables as one DHT segment right
//! before the frame header, which makes the frame a standalone JPEG any decoder or viewer reads
//! (tables may be defined anywhere before the scan that uses them, § B.2.4.2). The decoder here does
//! the same before decoding, into a buffer it reuses.
//!
//! # Decoding
//!
//! TurboJPEG 3 (libjpeg-turbo, through the `turbojpeg` crate), chosen by measurement for issue #4:
//! on a 3840×2160 4:2:2 webcam-like frame at quality 80, greyscale decoding on one thread took
//! 20.7 ms against zune-jpeg's 30.3 ms (1.43×; 1.5× at quality 85 and at 4:2:0). Greyscale
//! output from a YCbCr frame still entropy-decodes the chroma blocks (the Huffman stream must be
//! followed to stay in step) but skips their inverse DCT, upsampling and colour conversion. The
//! scaled decodes of [`DecodeScale`] use libjpeg's reduced-size inverse DCTs (each 8×8 block's
//! spectrum inverted at 4×4, 2×2 or 1×1), so a scaled image is close to a box average of the full
//! one and costs about 0.7 of a full decode: the entropy decoding, which scaling cannot skip,
//! dominates.
//!
//! Decoder warnings (libjpeg's "Corrupt JPEG data: …", "Premature end of JPEG file") are errors
//! here: a frame that a USB transfer cut short is dropped, not handed on half grey.

use std::borrow::Cow;

use image::GrayImage;

/// Largest frame, in pixels, that is decoded: 2²⁵ ≈ 33.5 Mpx, so an 8K UHD frame (7680×4320 =
/// 33.2 Mpx) fits, while a corrupt header claiming up to 65535×65535 px cannot make the decoder
/// allocate gigabytes.
pub const MAX_FRAME_PIXELS: u64 = 1 << 25;

/// Most scans a progressive frame may have: libjpeg-turbo's advice against the progressive-scan
/// denial of service (its `djpeg -maxscans` and TurboJPEG's `TJPARAM_SCANLIMIT` documentation).
/// Webcams send baseline frames with one scan; a progressive photograph has about ten.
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

/// Bytes of a segment's length field, which its value counts.
const LENGTH_FIELD_BYTES: usize = 2;

/// Bytes of a frame header payload before its per-component entries: precision (1), height (2),
/// width (2), component count (1) (§ B.2.2).
const FRAME_HEADER_FIXED_BYTES: usize = 6;

/// Bytes of each component entry of a frame header: id, sampling factors `H << 4 | V`, quantisation
/// table.
const FRAME_COMPONENT_BYTES: usize = 3;

/// Most components a frame may have here (greyscale 1, YCbCr 3, CMYK or YCCK 4).
const MAX_COMPONENTS: u8 = 4;

/// Largest horizontal or vertical sampling factor of a component (§ B.2.2: 1 to 4).
const MAX_SAMPLING_FACTOR: u8 = 4;

/// Sample precision of the frames decoded here, in bits.
const SAMPLE_PRECISION_BITS: u8 = 8;

/// One Huffman table of a DHT segment (§ B.2.4.2): class and destination, the number of codes of
/// each length 1 to 16 (BITS), and the symbols in order of increasing code length (HUFFVAL).
struct HuffmanTable {
    /// `Tc << 4 | Th`: class 0 DC or 1 AC, destination 0 (luminance) or 1 (chrominance).
    class_and_destination: u8,
    /// Codes of each length 1 to 16 bits.
    code_counts: [u8; 16],
    /// The symbols, as many as the counts add up to.
    symbols: &'static [u8],
}

/// Table K.3: luminance DC differences.
const LUMINANCE_DC: HuffmanTable = HuffmanTable {
    class_and_destination: 0x00,
    code_counts: [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
    symbols: &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
};

/// Table K.4: chrominance DC differences.
const CHROMINANCE_DC: HuffmanTable = HuffmanTable {
    class_and_destination: 0x01,
    code_counts: [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
    symbols: &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
};

/// Table K.5: luminance AC coefficients (run/size symbols).
const LUMINANCE_AC: HuffmanTable = HuffmanTable {
    class_and_destination: 0x10,
    code_counts: [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7D],
    symbols: &[
        0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61,
        0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xA1, 0x08, 0x23, 0x42, 0xB1, 0xC1, 0x15, 0x52,
        0xD1, 0xF0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0A, 0x16, 0x17, 0x18, 0x19, 0x1A, 0x25,
        0x26, 0x27, 0x28, 0x29, 0x2A, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45,
        0x46, 0x47, 0x48, 0x49, 0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64,
        0x65, 0x66, 0x67, 0x68, 0x69, 0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x83,
        0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99,
        0x9A, 0xA2, 0xA3, 0xA4, 0xA5, 0xA6, 0xA7, 0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6,
        0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3, 0xC4, 0xC5, 0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3,
        0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA, 0xE1, 0xE2, 0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8,
        0xE9, 0xEA, 0xF1, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8, 0xF9, 0xFA,
    ],
};

/// Table K.6: chrominance AC coefficients (run/size symbols).
const CHROMINANCE_AC: HuffmanTable = HuffmanTable {
    class_and_destination: 0x11,
    code_counts: [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77],
    symbols: &[
        0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61,
        0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xA1, 0xB1, 0xC1, 0x09, 0x23, 0x33,
        0x52, 0xF0, 0x15, 0x62, 0x72, 0xD1, 0x0A, 0x16, 0x24, 0x34, 0xE1, 0x25, 0xF1, 0x17, 0x18,
        0x19, 0x1A, 0x26, 0x27, 0x28, 0x29, 0x2A, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44,
        0x45, 0x46, 0x47, 0x48, 0x49, 0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63,
        0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A,
        0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97,
        0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5, 0xA6, 0xA7, 0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4,
        0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3, 0xC4, 0xC5, 0xC6, 0xC7, 0xC8, 0xC9, 0xCA,
        0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA, 0xE2, 0xE3, 0xE4, 0xE5, 0xE6, 0xE7,
        0xE8, 0xE9, 0xEA, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8, 0xF9, 0xFA,
    ],
};

/// The four tables in the order libjpeg writes them for a YCbCr frame: each component's DC table,
/// then its AC table.
const STANDARD_TABLES: [&HuffmanTable; 4] = [
    &LUMINANCE_DC,
    &LUMINANCE_AC,
    &CHROMINANCE_DC,
    &CHROMINANCE_AC,
];

/// Bytes of the standard DHT segment: marker (2), length (2), and per table its class and
/// destination (1), code counts (16) and symbols (12 + 162 + 12 + 162).
pub const STANDARD_DHT_SEGMENT_LEN: usize = 420;

/// The DHT segment, marker included, that defines the tables of Annex K.3 (K.3 to K.6).
pub const STANDARD_DHT_SEGMENT: [u8; STANDARD_DHT_SEGMENT_LEN] = standard_dht_segment();

/// Builds [`STANDARD_DHT_SEGMENT`] at compile time; a miscount of [`STANDARD_DHT_SEGMENT_LEN`] is a
/// compile error.
const fn standard_dht_segment() -> [u8; STANDARD_DHT_SEGMENT_LEN] {
    let mut segment = [0; STANDARD_DHT_SEGMENT_LEN];
    segment[0] = MARKER_PREFIX;
    segment[1] = marker::DHT;
    let length = (STANDARD_DHT_SEGMENT_LEN - 2) as u16;
    segment[2] = (length >> 8) as u8;
    segment[3] = (length & 0xFF) as u8;
    let mut at = 4;
    let mut t = 0;
    while t < STANDARD_TABLES.len() {
        let table = STANDARD_TABLES[t];
        segment[at] = table.class_and_destination;
        at += 1;
        let mut i = 0;
        while i < table.code_counts.len() {
            segment[at] = table.code_counts[i];
            at += 1;
            i += 1;
        }
        let mut i = 0;
        while i < table.symbols.len() {
            segment[at] = table.symbols[i];
            at += 1;
            i += 1;
        }
        t += 1;
    }
    assert!(
        at == STANDARD_DHT_SEGMENT_LEN,
        "STANDARD_DHT_SEGMENT_LEN miscounts the tables"
    );
    segment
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
    /// The decoder (TurboJPEG) failed or warned, e.g. on corrupt or cut entropy-coded data.
    #[error("JPEG decoder: {message}")]
    Decoder {
        /// TurboJPEG's message.
        message: String,
    },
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

/// The sizes a frame can be decoded at: TurboJPEG's reduced-size inverse DCTs.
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

    /// TurboJPEG's scaling factor.
    fn factor(self) -> turbojpeg::ScalingFactor {
        match self {
            Self::Full => turbojpeg::ScalingFactor::ONE,
            Self::Half => turbojpeg::ScalingFactor::ONE_HALF,
            Self::Quarter => turbojpeg::ScalingFactor::ONE_QUARTER,
            Self::Eighth => turbojpeg::ScalingFactor::ONE_EIGHTH,
        }
    }
}

/// One marker segment of the header, as the walk found it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Segment<'a> {
    /// Marker code.
    marker: u8,
    /// Offset of the segment's first byte: its first fill byte if any, else its `FF`.
    start: usize,
    /// Offset of the `FF` right before the marker code.
    marker_offset: usize,
    /// The length field; 0 for a standalone marker.
    length: u16,
    /// The bytes after the length field; empty for a standalone marker.
    payload: &'a [u8],
}

/// Sans-IO walk over the marker segments after SOI, one segment per call.
struct SegmentWalk<'a> {
    jpeg: &'a [u8],
    /// Offset of the next segment.
    pos: usize,
}

impl<'a> SegmentWalk<'a> {
    /// Checks the SOI marker and starts the walk after it.
    fn new(jpeg: &'a [u8]) -> Result<Self, JpegError> {
        match jpeg {
            [MARKER_PREFIX, marker::SOI, ..] => Ok(Self { jpeg, pos: 2 }),
            _ => Err(JpegError::NotJpeg {
                first_bytes: jpeg.iter().take(2).copied().collect(),
            }),
        }
    }

    fn truncated(&self, offset: usize, what: &'static str) -> JpegError {
        JpegError::Truncated {
            offset,
            len: self.jpeg.len(),
            what,
        }
    }

    /// The next segment; the caller stops at SOS or EOI.
    fn next_segment(&mut self) -> Result<Segment<'a>, JpegError> {
        let start = self.pos;
        match self.jpeg.get(start) {
            None => return Err(self.truncated(start, "marker")),
            Some(&MARKER_PREFIX) => {}
            Some(&found) => {
                return Err(JpegError::ExpectedMarker {
                    offset: start,
                    found,
                });
            }
        }
        // Fill bytes: the last FF before the code is the marker's own.
        let mut code_offset = start + 1;
        let code = loop {
            match self.jpeg.get(code_offset) {
                None => return Err(self.truncated(start, "marker")),
                Some(&MARKER_PREFIX) => code_offset += 1,
                Some(&code) => break code,
            }
        };
        let marker_offset = code_offset - 1;
        if code == 0x00 {
            // FF 00 is a stuffed data byte, only found inside entropy-coded data.
            return Err(JpegError::ExpectedMarker {
                offset: marker_offset,
                found: code,
            });
        }
        let length_offset = code_offset + 1;
        if stands_alone(code) {
            self.pos = length_offset;
            return Ok(Segment {
                marker: code,
                start,
                marker_offset,
                length: 0,
                payload: &[],
            });
        }
        let Some(&[high, low]) = self
            .jpeg
            .get(length_offset..length_offset + LENGTH_FIELD_BYTES)
        else {
            return Err(self.truncated(marker_offset, "segment length"));
        };
        let length = u16::from_be_bytes([high, low]);
        let Some(payload_len) = usize::from(length).checked_sub(LENGTH_FIELD_BYTES) else {
            return Err(JpegError::BadSegmentLength {
                offset: marker_offset,
                marker: code,
                length,
            });
        };
        let payload_offset = length_offset + LENGTH_FIELD_BYTES;
        let end = payload_offset + payload_len;
        let Some(payload) = self.jpeg.get(payload_offset..end) else {
            return Err(self.truncated(marker_offset, "marker segment"));
        };
        self.pos = end;
        Ok(Segment {
            marker: code,
            start,
            marker_offset,
            length,
            payload,
        })
    }
}

/// Markers without a length field (§ B.1.1.3): TEM, RST0–RST7, SOI and EOI.
fn stands_alone(code: u8) -> bool {
    matches!(
        code,
        marker::TEM | marker::RST_FIRST..=marker::RST_LAST | marker::SOI | marker::EOI
    )
}

/// Whether a marker code is a frame header SOF0–SOF15.
fn is_frame_header(code: u8) -> bool {
    (marker::SOF_FIRST..=marker::SOF_LAST).contains(&code)
        && !matches!(code, marker::DHT | marker::JPG | marker::DAC)
}

/// What the header walk found up to the first scan.
#[derive(Debug, Clone, PartialEq, Eq)]
struct HeaderScan {
    header: JpegHeader,
    /// Offset of the frame header segment's first byte: where missing tables go.
    frame_start: usize,
    /// Whether a DHT segment comes before the first scan.
    has_huffman_tables: bool,
}

impl HeaderScan {
    /// Whether the frame needs the standard tables inserted: Huffman coded and without a DHT.
    fn needs_standard_tables(&self) -> bool {
        !self.has_huffman_tables && !self.header.arithmetic
    }
}

/// Walks the header up to the first SOS.
fn scan_header(jpeg: &[u8]) -> Result<HeaderScan, JpegError> {
    let mut walk = SegmentWalk::new(jpeg)?;
    let mut frame = None;
    let mut has_huffman_tables = false;
    loop {
        let segment = walk.next_segment()?;
        match segment.marker {
            marker::DHT => has_huffman_tables = true,
            // A second frame header is the decoder's to reject; the first one describes the frame.
            code if is_frame_header(code) && frame.is_none() => {
                frame = Some((segment.start, parse_frame_header(&segment)?));
            }
            marker::SOS => {
                let Some((frame_start, header)) = frame else {
                    return Err(JpegError::MissingFrameHeader {
                        offset: segment.marker_offset,
                    });
                };
                return Ok(HeaderScan {
                    header,
                    frame_start,
                    has_huffman_tables,
                });
            }
            marker::EOI => {
                return Err(JpegError::NoScan {
                    offset: segment.marker_offset,
                });
            }
            _ => {}
        }
    }
}

/// Parses a frame header segment SOFn (§ B.2.2).
fn parse_frame_header(segment: &Segment<'_>) -> Result<JpegHeader, JpegError> {
    let offset = segment.marker_offset;
    let unsupported = |feature| JpegError::Unsupported { offset, feature };
    let bad = |problem| JpegError::BadFrameHeader { offset, problem };
    let bad_length = || JpegError::BadSegmentLength {
        offset,
        marker: segment.marker,
        length: segment.length,
    };

    // Table B.1: SOF3 and SOF11 lossless; SOF5–7 and SOF13–15 differential (hierarchical).
    let code_in_group = segment.marker & 0x03;
    let differential = segment.marker & 0x04 != 0;
    let arithmetic = segment.marker & 0x08 != 0;
    if differential {
        return Err(unsupported(UnsupportedFeature::Hierarchical));
    }
    if code_in_group == 3 {
        return Err(unsupported(UnsupportedFeature::Lossless));
    }
    let progressive = code_in_group == 2;

    let Some((fixed, entries)) = segment.payload.split_at_checked(FRAME_HEADER_FIXED_BYTES) else {
        return Err(bad_length());
    };
    let &[
        precision_bits,
        height_hi,
        height_lo,
        width_hi,
        width_lo,
        component_count,
    ] = fixed
    else {
        return Err(bad_length());
    };
    if precision_bits != SAMPLE_PRECISION_BITS {
        return Err(unsupported(UnsupportedFeature::Precision {
            bits: precision_bits,
        }));
    }
    if component_count == 0 {
        return Err(bad(FrameHeaderProblem::NoComponents));
    }
    if component_count > MAX_COMPONENTS {
        return Err(unsupported(UnsupportedFeature::Components {
            components: component_count,
        }));
    }
    if entries.len() != usize::from(component_count) * FRAME_COMPONENT_BYTES {
        return Err(bad_length());
    }
    let width_px = u32::from(u16::from_be_bytes([width_hi, width_lo]));
    let height_px = u32::from(u16::from_be_bytes([height_hi, height_lo]));
    if width_px == 0 {
        return Err(bad(FrameHeaderProblem::ZeroWidth));
    }
    if height_px == 0 {
        return Err(unsupported(UnsupportedFeature::HeightFromDnl));
    }
    let sampling_ok = |factor: u8| (1..=MAX_SAMPLING_FACTOR).contains(&factor);
    let components = entries
        .chunks_exact(FRAME_COMPONENT_BYTES)
        .map(|entry| {
            let &[id, factors, _quantisation_table] = entry else {
                return Err(bad_length());
            };
            let component = Component {
                id,
                h_sampling: factors >> 4,
                v_sampling: factors & 0x0F,
            };
            if sampling_ok(component.h_sampling) && sampling_ok(component.v_sampling) {
                Ok(component)
            } else {
                Err(bad(FrameHeaderProblem::Sampling {
                    component_id: id,
                    h: component.h_sampling,
                    v: component.v_sampling,
                }))
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(JpegHeader {
        width_px,
        height_px,
        components,
        progressive,
        arithmetic,
    })
}

/// Reads a frame's header: size, components and their sampling, coding.
pub fn read_header(jpeg: &[u8]) -> Result<JpegHeader, JpegError> {
    scan_header(jpeg).map(|scan| scan.header)
}

/// Whether the frame defines Huffman tables (a DHT segment) before its first scan. Webcam MJPEG
/// frames often do not; an arithmetic-coded frame has none and needs none.
pub fn has_huffman_tables(jpeg: &[u8]) -> Result<bool, JpegError> {
    scan_header(jpeg).map(|scan| scan.has_huffman_tables)
}

/// The frame as a standalone JPEG: borrowed unchanged when it defines its Huffman tables (or is
/// arithmetic coded), otherwise a copy with [`STANDARD_DHT_SEGMENT`] inserted right before the
/// frame header.
pub fn with_default_huffman_tables(jpeg: &[u8]) -> Result<Cow<'_, [u8]>, JpegError> {
    let scan = scan_header(jpeg)?;
    if !scan.needs_standard_tables() {
        return Ok(Cow::Borrowed(jpeg));
    }
    let mut out = Vec::new();
    insert_standard_tables(jpeg, scan.frame_start, &mut out);
    Ok(Cow::Owned(out))
}

/// Writes `jpeg` into `out` (cleared first) with the standard DHT segment inserted at `at`.
fn insert_standard_tables(jpeg: &[u8], at: usize, out: &mut Vec<u8>) {
    let (before, after) = jpeg.split_at(at.min(jpeg.len()));
    out.clear();
    out.reserve(jpeg.len() + STANDARD_DHT_SEGMENT_LEN);
    out.extend_from_slice(before);
    out.extend_from_slice(&STANDARD_DHT_SEGMENT);
    out.extend_from_slice(after);
}

/// Decodes a frame to greyscale at `scale`, inserting the standard Huffman tables when it has none.
/// For a stream of frames, [`GrayDecoder`] saves the decoder's set-up and the output allocation.
pub fn decode_gray(jpeg: &[u8], scale: DecodeScale) -> Result<GrayImage, JpegError> {
    GrayDecoder::new()?.decode(jpeg, scale)
}

/// A greyscale decoder for a stream of frames: one TurboJPEG decompressor and one buffer for frames
/// that need their Huffman tables inserted, both reused from frame to frame. It is `Send`, so a
/// camera's thread may own it.
pub struct GrayDecoder {
    decompressor: turbojpeg::Decompressor,
    /// The last frame that lacked Huffman tables, with them inserted.
    with_tables: Vec<u8>,
}

impl std::fmt::Debug for GrayDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrayDecoder")
            .field("with_tables_capacity", &self.with_tables.capacity())
            .finish_non_exhaustive()
    }
}

impl GrayDecoder {
    /// A decoder; fails only when TurboJPEG cannot allocate its state.
    pub fn new() -> Result<Self, JpegError> {
        let mut decompressor = turbojpeg::Decompressor::new().map_err(decoder_error)?;
        decompressor
            .set_scan_limit(MAX_PROGRESSIVE_SCANS)
            .map_err(decoder_error)?;
        Ok(Self {
            decompressor,
            with_tables: Vec::new(),
        })
    }

    /// Decodes a frame to a new greyscale image at `scale`.
    pub fn decode(&mut self, jpeg: &[u8], scale: DecodeScale) -> Result<GrayImage, JpegError> {
        let scan = scan_header(jpeg)?;
        check_frame_size(&scan.header)?;
        let (width_px, height_px) = scan.header.scaled_size_px(scale);
        let mut out = GrayImage::new(width_px, height_px);
        self.decompress(jpeg, &scan, scale, &mut out)?;
        Ok(out)
    }

    /// Decodes a frame into `out`, which must have the frame's size at `scale`
    /// ([`JpegHeader::scaled_size_px`]); it is overwritten whole. No allocation once the
    /// table buffer has grown to the frame size.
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
        self.decompress(jpeg, &scan, scale, out)
    }

    /// Decodes into `out`, already of the frame's size at `scale`.
    fn decompress(
        &mut self,
        jpeg: &[u8],
        scan: &HeaderScan,
        scale: DecodeScale,
        out: &mut GrayImage,
    ) -> Result<(), JpegError> {
        let data = if scan.needs_standard_tables() {
            insert_standard_tables(jpeg, scan.frame_start, &mut self.with_tables);
            &self.with_tables
        } else {
            jpeg
        };
        let (width_px, height_px) = out.dimensions();
        let too_large = || JpegError::TooLarge {
            width_px,
            height_px,
            max_pixels: MAX_FRAME_PIXELS,
        };
        let width = usize::try_from(width_px).map_err(|_| too_large())?;
        let height = usize::try_from(height_px).map_err(|_| too_large())?;
        self.decompressor
            .set_scaling_factor(scale.factor())
            .map_err(decoder_error)?;
        let image = turbojpeg::Image {
            pixels: &mut **out,
            width,
            pitch: width,
            height,
            format: turbojpeg::PixelFormat::GRAY,
        };
        self.decompressor
            .decompress(data, image)
            .map_err(decoder_error)
    }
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

fn decoder_error(error: turbojpeg::Error) -> JpegError {
    JpegError::Decoder {
        message: error.to_string(),
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    /// Odd sizes, so partial MCUs and the rounded-up scaled sizes are exercised.
    const WIDTH_PX: u32 = 70;
    const HEIGHT_PX: u32 = 45;

    /// A deterministic colour scene: gradients, a checkerboard in blue and a bright diagonal line.
    fn scene_rgb(width_px: u32, height_px: u32, phase: u32) -> Vec<u8> {
        let mut rgb = Vec::new();
        for y in 0..height_px {
            for x in 0..width_px {
                let on_line = (x + phase).abs_diff(y * 3 / 2) < 2;
                let checker = ((x + phase) / 8 + y / 8).is_multiple_of(2);
                let r = if on_line {
                    250
                } else {
                    (x * 255 / width_px) as u8
                };
                let g = if on_line {
                    250
                } else {
                    (y * 255 / height_px) as u8
                };
                let b = if checker { 200 } else { 40 };
                rgb.extend_from_slice(&[r, g, b]);
            }
        }
        rgb
    }

    /// How a test frame is coded.
    #[derive(Clone, Copy)]
    struct Coding {
        subsamp: turbojpeg::Subsamp,
        progressive: bool,
        arithmetic: bool,
    }

    const BASELINE_422: Coding = Coding {
        subsamp: turbojpeg::Subsamp::Sub2x1,
        progressive: false,
        arithmetic: false,
    };

    fn encode_with(coding: Coding, width_px: u32, height_px: u32, phase: u32) -> Vec<u8> {
        let rgb = scene_rgb(width_px, height_px, phase);
        let mut compressor = turbojpeg::Compressor::new().unwrap();
        compressor.set_quality(85).unwrap();
        compressor.set_subsamp(coding.subsamp).unwrap();
        compressor.set_optimize(false).unwrap();
        compressor.set_progressive(coding.progressive).unwrap();
        compressor.set_arithmetic(coding.arithmetic).unwrap();
        let image = turbojpeg::Image {
            pixels: &rgb[..],
            width: width_px as usize,
            pitch: 3 * width_px as usize,
            height: height_px as usize,
            format: turbojpeg::PixelFormat::RGB,
        };
        compressor.compress_to_vec(image).unwrap()
    }

    fn encode(coding: Coding) -> Vec<u8> {
        encode_with(coding, WIDTH_PX, HEIGHT_PX, 0)
    }

    /// The frame without its DHT segments, as a webcam sends it; also their payloads in order.
    fn strip_tables(jpeg: &[u8]) -> (Vec<u8>, Vec<u8>) {
        let mut walk = SegmentWalk::new(jpeg).unwrap();
        let mut stripped = jpeg[..2].to_vec();
        let mut tables = Vec::new();
        loop {
            let segment = walk.next_segment().unwrap();
            if segment.marker == marker::SOS {
                stripped.extend_from_slice(&jpeg[segment.start..]);
                return (stripped, tables);
            }
            if segment.marker == marker::DHT {
                tables.extend_from_slice(segment.payload);
            } else {
                stripped.extend_from_slice(&jpeg[segment.start..walk.pos]);
            }
        }
    }

    fn frame_start(jpeg: &[u8]) -> usize {
        scan_header(jpeg).unwrap().frame_start
    }

    /// Offset of the first byte of the frame header's payload (its precision byte).
    fn frame_payload(jpeg: &[u8]) -> usize {
        frame_start(jpeg) + 4
    }

    #[test]
    fn the_standard_dht_segment_holds_the_tables_of_annex_k3() {
        let segment = &STANDARD_DHT_SEGMENT;
        assert_eq!(segment[..4], [0xFF, 0xC4, 0x01, 0xA2]);
        /// What Tables K.3 to K.6 say of one table: Tc/Th, the BITS counts, first and last symbols.
        struct Expected {
            class_and_destination: u8,
            counts: [u8; 16],
            first: &'static [u8],
            last: &'static [u8],
        }
        let expected = [
            Expected {
                class_and_destination: 0x00,
                counts: [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
                first: &[0, 1, 2],
                last: &[10, 11],
            },
            Expected {
                class_and_destination: 0x10,
                counts: [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 125],
                first: &[0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12],
                last: &[0xF9, 0xFA],
            },
            Expected {
                class_and_destination: 0x01,
                counts: [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
                first: &[0, 1, 2],
                last: &[10, 11],
            },
            Expected {
                class_and_destination: 0x11,
                counts: [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 119],
                first: &[0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21],
                last: &[0xF9, 0xFA],
            },
        ];
        let mut at = 4;
        for Expected {
            class_and_destination,
            counts,
            first,
            last,
        } in expected
        {
            assert_eq!(segment[at], class_and_destination);
            assert_eq!(segment[at + 1..at + 17], counts);
            let symbols = counts.iter().map(|&c| usize::from(c)).sum::<usize>();
            let values = &segment[at + 17..at + 17 + symbols];
            assert!(values.starts_with(first) && values.ends_with(last));
            // Every symbol once, and the code lengths leave the all-ones code free (Kraft < 1).
            let mut sorted = values.to_vec();
            sorted.sort_unstable();
            sorted.dedup();
            assert_eq!(sorted.len(), symbols);
            let kraft: u32 = (1..=16)
                .map(|len| u32::from(counts[len - 1]) << (16 - len))
                .sum();
            assert!(kraft < 1 << 16);
            at += 17 + symbols;
        }
        assert_eq!(at, STANDARD_DHT_SEGMENT_LEN);
        assert_eq!(at - 4 - 4 * 17, 12 + 162 + 12 + 162);
    }

    #[test]
    fn the_standard_tables_are_the_ones_libjpeg_turbo_encodes_with() {
        let (_, tables) = strip_tables(&encode(BASELINE_422));
        assert_eq!(tables, STANDARD_DHT_SEGMENT[4..]);
    }

    #[test]
    fn a_frame_stripped_of_its_tables_decodes_identically_once_they_are_restored() {
        for subsamp in [
            turbojpeg::Subsamp::Sub2x1,
            turbojpeg::Subsamp::Sub2x2,
            turbojpeg::Subsamp::None,
            turbojpeg::Subsamp::Gray,
        ] {
            let original = encode(Coding {
                subsamp,
                ..BASELINE_422
            });
            let (stripped, _) = strip_tables(&original);
            assert!(has_huffman_tables(&original).unwrap());
            assert!(!has_huffman_tables(&stripped).unwrap(), "{subsamp:?}");
            assert!(matches!(
                with_default_huffman_tables(&original).unwrap(),
                Cow::Borrowed(_)
            ));

            let restored = with_default_huffman_tables(&stripped).unwrap();
            assert!(matches!(restored, Cow::Owned(_)));
            let at = frame_start(&stripped);
            assert_eq!(restored[..at], stripped[..at]);
            assert_eq!(
                restored[at..at + STANDARD_DHT_SEGMENT_LEN],
                STANDARD_DHT_SEGMENT
            );
            assert_eq!(restored[at + STANDARD_DHT_SEGMENT_LEN..], stripped[at..]);
            assert!(has_huffman_tables(&restored).unwrap());

            let expected = decode_gray(&original, DecodeScale::Full).unwrap();
            assert_eq!(decode_gray(&restored, DecodeScale::Full).unwrap(), expected);
            assert_eq!(decode_gray(&stripped, DecodeScale::Full).unwrap(), expected);
        }
    }

    #[test]
    fn a_restored_frame_is_a_standalone_jpeg_for_other_decoders() {
        let original = encode(BASELINE_422);
        let (stripped, _) = strip_tables(&original);
        let restored = with_default_huffman_tables(&stripped).unwrap();
        let decode = |jpeg: &[u8]| {
            image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg)
                .unwrap()
                .to_rgb8()
        };
        assert_eq!(decode(&restored), decode(&original));
    }

    #[test]
    fn the_image_crate_encoder_also_uses_the_standard_tables() {
        let rgb = scene_rgb(WIDTH_PX, HEIGHT_PX, 0);
        let mut original = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut original, 85)
            .encode(&rgb, WIDTH_PX, HEIGHT_PX, image::ExtendedColorType::Rgb8)
            .unwrap();
        let (stripped, tables) = strip_tables(&original);
        assert!(!tables.is_empty());
        assert_eq!(
            decode_gray(&stripped, DecodeScale::Full).unwrap(),
            decode_gray(&original, DecodeScale::Full).unwrap()
        );
    }

    #[test]
    fn read_header_gives_size_sampling_and_coding() {
        let component = |id, h_sampling, v_sampling| Component {
            id,
            h_sampling,
            v_sampling,
        };
        let header = read_header(&encode(BASELINE_422)).unwrap();
        assert_eq!(
            header,
            JpegHeader {
                width_px: WIDTH_PX,
                height_px: HEIGHT_PX,
                components: vec![component(1, 2, 1), component(2, 1, 1), component(3, 1, 1)],
                progressive: false,
                arithmetic: false,
            }
        );
        let header_420 = read_header(&encode(Coding {
            subsamp: turbojpeg::Subsamp::Sub2x2,
            ..BASELINE_422
        }))
        .unwrap();
        assert_eq!(header_420.components[0], component(1, 2, 2));
        let gray = read_header(&encode(Coding {
            subsamp: turbojpeg::Subsamp::Gray,
            ..BASELINE_422
        }))
        .unwrap();
        assert_eq!(gray.components, vec![component(1, 1, 1)]);
        let progressive = read_header(&encode(Coding {
            progressive: true,
            ..BASELINE_422
        }))
        .unwrap();
        assert!(progressive.progressive && !progressive.arithmetic);
    }

    #[test]
    fn an_arithmetic_coded_frame_needs_no_huffman_tables() {
        let jpeg = encode(Coding {
            arithmetic: true,
            ..BASELINE_422
        });
        assert!(read_header(&jpeg).unwrap().arithmetic);
        assert!(!has_huffman_tables(&jpeg).unwrap());
        assert!(matches!(
            with_default_huffman_tables(&jpeg).unwrap(),
            Cow::Borrowed(_)
        ));
        let baseline = decode_gray(&encode(BASELINE_422), DecodeScale::Full).unwrap();
        // The same quantised coefficients, coded otherwise: the same pixels.
        assert_eq!(decode_gray(&jpeg, DecodeScale::Full).unwrap(), baseline);
    }

    #[test]
    fn each_scale_decodes_to_the_rounded_up_size() {
        let jpeg = encode(BASELINE_422);
        let expected = [(70, 45), (35, 23), (18, 12), (9, 6)];
        for (scale, size) in DecodeScale::ALL.into_iter().zip(expected) {
            assert_eq!(read_header(&jpeg).unwrap().scaled_size_px(scale), size);
            assert_eq!(
                decode_gray(&jpeg, scale).unwrap().dimensions(),
                size,
                "{scale:?}"
            );
        }
    }

    #[test]
    fn a_half_scale_decode_is_close_to_the_box_average_of_the_full_one() {
        let jpeg = encode_with(BASELINE_422, 64, 48, 0);
        let full = decode_gray(&jpeg, DecodeScale::Full).unwrap();
        let half = decode_gray(&jpeg, DecodeScale::Half).unwrap();
        let mut abs_diff_sum = 0.0;
        for (x, y, pixel) in half.enumerate_pixels() {
            let sum: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .iter()
                .map(|&(dx, dy)| u32::from(full.get_pixel(2 * x + dx, 2 * y + dy)[0]))
                .sum();
            abs_diff_sum += (f64::from(sum) / 4.0 - f64::from(pixel[0])).abs();
        }
        let mean_abs_diff_gray = abs_diff_sum / f64::from(half.width() * half.height());
        assert!(mean_abs_diff_gray < 1.0, "{mean_abs_diff_gray}");
    }

    #[test]
    fn a_gray_decoder_decodes_frame_after_frame_into_one_image() {
        let mut decoder = GrayDecoder::new().unwrap();
        let mut out = GrayImage::new(WIDTH_PX, HEIGHT_PX);
        for phase in [0, 5, 11] {
            let with_tables = encode_with(BASELINE_422, WIDTH_PX, HEIGHT_PX, phase);
            let (without_tables, _) = strip_tables(&with_tables);
            let expected = decode_gray(&with_tables, DecodeScale::Full).unwrap();
            for frame in [&with_tables, &without_tables] {
                out.fill(0);
                decoder
                    .decode_into(frame, DecodeScale::Full, &mut out)
                    .unwrap();
                assert_eq!(out, expected, "phase {phase}");
            }
        }
        let mut quarter = GrayImage::new(18, 12);
        decoder
            .decode_into(&encode(BASELINE_422), DecodeScale::Quarter, &mut quarter)
            .unwrap();
        assert_eq!(
            quarter,
            decode_gray(&encode(BASELINE_422), DecodeScale::Quarter).unwrap()
        );
    }

    #[test]
    fn decode_into_an_image_of_another_size_is_refused() {
        let mut out = GrayImage::new(WIDTH_PX, HEIGHT_PX);
        let result = GrayDecoder::new().unwrap().decode_into(
            &encode(BASELINE_422),
            DecodeScale::Half,
            &mut out,
        );
        assert_eq!(
            result,
            Err(JpegError::WrongDimensions {
                frame_width_px: 35,
                frame_height_px: 23,
                scale: DecodeScale::Half,
                out_width_px: WIDTH_PX,
                out_height_px: HEIGHT_PX,
            })
        );
    }

    #[test]
    fn data_without_soi_is_not_a_jpeg() {
        assert_eq!(
            read_header(b""),
            Err(JpegError::NotJpeg {
                first_bytes: vec![]
            })
        );
        assert_eq!(
            has_huffman_tables(b"\x89PNG\r\n"),
            Err(JpegError::NotJpeg {
                first_bytes: vec![0x89, 0x50]
            })
        );
    }

    #[test]
    fn every_cut_of_the_header_is_a_truncation_within_the_data() {
        let jpeg = encode(BASELINE_422);
        let (stripped, _) = strip_tables(&jpeg);
        for frame in [&jpeg, &stripped] {
            let mut walk = SegmentWalk::new(frame).unwrap();
            while walk.next_segment().unwrap().marker != marker::SOS {}
            let header_end = walk.pos;
            for cut in 2..header_end {
                let data = &frame[..cut];
                match read_header(data) {
                    Err(JpegError::Truncated { offset, len, .. }) => {
                        assert!(offset <= cut && len == cut, "cut {cut}: offset {offset}");
                    }
                    other => panic!("cut at {cut}: {other:?}"),
                }
                assert!(with_default_huffman_tables(data).is_err());
                assert!(decode_gray(data, DecodeScale::Full).is_err());
            }
            assert!(read_header(&frame[..header_end]).is_ok());
        }
        // The first segment after SOI is APP0 (FF E0 00 10 …).
        let cut_at = |len, what| {
            Err(JpegError::Truncated {
                offset: 2,
                len,
                what,
            })
        };
        assert_eq!(read_header(&jpeg[..3]), cut_at(3, "marker"));
        assert_eq!(read_header(&jpeg[..5]), cut_at(5, "segment length"));
        assert_eq!(read_header(&jpeg[..6]), cut_at(6, "marker segment"));
    }

    #[test]
    fn a_cut_in_the_entropy_coded_data_is_a_decoder_error() {
        let jpeg = encode(BASELINE_422);
        let cut = &jpeg[..jpeg.len() * 2 / 3];
        assert!(read_header(cut).is_ok());
        assert!(matches!(
            decode_gray(cut, DecodeScale::Full),
            Err(JpegError::Decoder { .. })
        ));
    }

    #[test]
    fn corrupt_marker_structure_is_reported_where_it_is() {
        assert_eq!(
            read_header(b"\xFF\xD8\xFF\xE0\x00\x01"),
            Err(JpegError::BadSegmentLength {
                offset: 2,
                marker: 0xE0,
                length: 1
            })
        );
        assert_eq!(
            read_header(b"\xFF\xD8\x12\x34"),
            Err(JpegError::ExpectedMarker {
                offset: 2,
                found: 0x12
            })
        );
        assert_eq!(
            read_header(b"\xFF\xD8\xFF\x00"),
            Err(JpegError::ExpectedMarker {
                offset: 2,
                found: 0x00
            })
        );
        assert_eq!(
            read_header(b"\xFF\xD8\xFF\xDA\x00\x02"),
            Err(JpegError::MissingFrameHeader { offset: 2 })
        );
        assert_eq!(
            read_header(b"\xFF\xD8\xFF\xFF\xD9"),
            Err(JpegError::NoScan { offset: 3 })
        );
        // Restart markers and TEM stand alone; the segment after them is still found.
        assert_eq!(
            read_header(b"\xFF\xD8\xFF\xD0\xFF\x01\xFF\xD9"),
            Err(JpegError::NoScan { offset: 6 })
        );
    }

    #[test]
    fn fill_bytes_before_the_frame_header_are_kept_before_the_inserted_tables() {
        let (stripped, _) = strip_tables(&encode(BASELINE_422));
        let at = frame_start(&stripped);
        let mut filled = stripped[..at].to_vec();
        filled.extend_from_slice(&[0xFF, 0xFF]);
        filled.extend_from_slice(&stripped[at..]);
        assert_eq!(read_header(&filled), read_header(&stripped));
        assert_eq!(frame_start(&filled), at);
        let restored = with_default_huffman_tables(&filled).unwrap();
        assert_eq!(
            restored[at..at + STANDARD_DHT_SEGMENT_LEN],
            STANDARD_DHT_SEGMENT
        );
        assert_eq!(
            decode_gray(&restored, DecodeScale::Full),
            decode_gray(&stripped, DecodeScale::Full)
        );
    }

    /// A frame whose header bytes at `payload + index` are replaced.
    fn with_frame_bytes(jpeg: &[u8], index: usize, bytes: &[u8]) -> Vec<u8> {
        let mut edited = jpeg.to_vec();
        let at = frame_payload(jpeg) + index;
        edited[at..at + bytes.len()].copy_from_slice(bytes);
        edited
    }

    #[test]
    fn frame_headers_out_of_range_are_refused_with_their_offset() {
        let jpeg = encode(BASELINE_422);
        let offset = frame_start(&jpeg);
        let marker_at = offset + 1;
        let unsupported = |feature| Err(JpegError::Unsupported { offset, feature });
        let bad = |problem| Err(JpegError::BadFrameHeader { offset, problem });
        let twelve_bit = with_frame_bytes(&jpeg, 0, &[12]);
        assert_eq!(
            read_header(&twelve_bit),
            unsupported(UnsupportedFeature::Precision { bits: 12 })
        );
        let mut lossless = jpeg.clone();
        lossless[marker_at] = 0xC3;
        assert_eq!(
            read_header(&lossless),
            unsupported(UnsupportedFeature::Lossless)
        );
        let mut hierarchical = jpeg.clone();
        hierarchical[marker_at] = 0xC5;
        assert_eq!(
            read_header(&hierarchical),
            unsupported(UnsupportedFeature::Hierarchical)
        );
        assert_eq!(
            read_header(&with_frame_bytes(&jpeg, 1, &[0, 0])),
            unsupported(UnsupportedFeature::HeightFromDnl)
        );
        assert_eq!(
            read_header(&with_frame_bytes(&jpeg, 3, &[0, 0])),
            bad(FrameHeaderProblem::ZeroWidth)
        );
        assert_eq!(
            read_header(&with_frame_bytes(&jpeg, 5, &[0])),
            bad(FrameHeaderProblem::NoComponents)
        );
        assert_eq!(
            read_header(&with_frame_bytes(&jpeg, 5, &[2])),
            Err(JpegError::BadSegmentLength {
                offset,
                marker: 0xC0,
                length: 17
            })
        );
        // Component 1 (Y) at 5×1.
        assert_eq!(
            read_header(&with_frame_bytes(&jpeg, 7, &[0x51])),
            bad(FrameHeaderProblem::Sampling {
                component_id: 1,
                h: 5,
                v: 1
            })
        );
    }

    #[test]
    fn a_frame_too_large_to_decode_is_refused_before_allocating() {
        let huge = with_frame_bytes(&encode(BASELINE_422), 1, &[0xFF, 0xFF, 0xFF, 0xFF]);
        let header = read_header(&huge).unwrap();
        assert_eq!((header.width_px, header.height_px), (65535, 65535));
        assert_eq!(
            decode_gray(&huge, DecodeScale::Eighth),
            Err(JpegError::TooLarge {
                width_px: 65535,
                height_px: 65535,
                max_pixels: MAX_FRAME_PIXELS
            })
        );
    }
}

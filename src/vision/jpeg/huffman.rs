//! The typical Huffman tables of ISO/IEC 10918-1 Annex K.3, which Motion-JPEG webcams leave out of
//! their frames, as one DHT segment; whether a frame has tables, and the frame with them inserted.

use std::borrow::Cow;

use super::segments::scan_header;
use crate::vision::jpeg::{JpegError, MARKER_PREFIX, marker};

/// One Huffman table of a DHT segment (§ B.2.4.2): class and destination, the number of codes of
/// each length 1 to 16 (BITS), and the symbols in order of increasing code length (HUFFVAL).
pub(super) struct HuffmanTable {
    /// `Tc << 4 | Th`: class 0 DC or 1 AC, destination 0 (luminance) or 1 (chrominance).
    pub(super) class_and_destination: u8,
    /// Codes of each length 1 to 16 bits.
    pub(super) code_counts: [u8; 16],
    /// The symbols, as many as the counts add up to.
    pub(super) symbols: &'static [u8],
}

/// Table K.3: luminance DC differences.
pub(super) const LUMINANCE_DC: HuffmanTable = HuffmanTable {
    class_and_destination: 0x00,
    code_counts: [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
    symbols: &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
};

/// Table K.4: chrominance DC differences.
pub(super) const CHROMINANCE_DC: HuffmanTable = HuffmanTable {
    class_and_destination: 0x01,
    code_counts: [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
    symbols: &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
};

/// Table K.5: luminance AC coefficients (run/size symbols).
pub(super) const LUMINANCE_AC: HuffmanTable = HuffmanTable {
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
pub(super) const CHROMINANCE_AC: HuffmanTable = HuffmanTable {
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
pub(super) const STANDARD_TABLES: [&HuffmanTable; 4] = [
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
pub(super) const fn standard_dht_segment() -> [u8; STANDARD_DHT_SEGMENT_LEN] {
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
pub(super) fn insert_standard_tables(jpeg: &[u8], at: usize, out: &mut Vec<u8>) {
    let (before, after) = jpeg.split_at(at.min(jpeg.len()));
    out.clear();
    out.reserve(jpeg.len() + STANDARD_DHT_SEGMENT_LEN);
    out.extend_from_slice(before);
    out.extend_from_slice(&STANDARD_DHT_SEGMENT);
    out.extend_from_slice(after);
}

//! The marker walk over a JPEG frame (ISO/IEC 10918-1 § B.1, B.2): sans-IO over a byte slice,
//! every read bounds-checked, up to the first SOS; the frame header it reads ([`read_header`]).

use crate::vision::jpeg::{
    Component, FrameHeaderProblem, JpegError, JpegHeader, MARKER_PREFIX, UnsupportedFeature, marker,
};

/// Bytes of a segment's length field, which its value counts.
pub(super) const LENGTH_FIELD_BYTES: usize = 2;

/// Bytes of a frame header payload before its per-component entries: precision (1), height (2),
/// width (2), component count (1) (§ B.2.2).
pub(super) const FRAME_HEADER_FIXED_BYTES: usize = 6;

/// Bytes of each component entry of a frame header: id, sampling factors `H << 4 | V`, quantisation
/// table.
pub(super) const FRAME_COMPONENT_BYTES: usize = 3;

/// Most components a frame may have here (greyscale 1, YCbCr 3, CMYK or YCCK 4).
pub(super) const MAX_COMPONENTS: u8 = 4;

/// Largest horizontal or vertical sampling factor of a component (§ B.2.2: 1 to 4).
pub(super) const MAX_SAMPLING_FACTOR: u8 = 4;

/// Sample precision of the frames decoded here, in bits.
pub(super) const SAMPLE_PRECISION_BITS: u8 = 8;

/// One marker segment of the header, as the walk found it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Segment<'a> {
    /// Marker code.
    pub(super) marker: u8,
    /// Offset of the segment's first byte: its first fill byte if any, else its `FF`.
    pub(super) start: usize,
    /// Offset of the `FF` right before the marker code.
    pub(super) marker_offset: usize,
    /// The length field; 0 for a standalone marker.
    pub(super) length: u16,
    /// The bytes after the length field; empty for a standalone marker.
    pub(super) payload: &'a [u8],
}

/// Sans-IO walk over the marker segments after SOI, one segment per call.
pub(super) struct SegmentWalk<'a> {
    pub(super) jpeg: &'a [u8],
    /// Offset of the next segment.
    pub(super) pos: usize,
}

impl<'a> SegmentWalk<'a> {
    /// Checks the SOI marker and starts the walk after it.
    pub(super) fn new(jpeg: &'a [u8]) -> Result<Self, JpegError> {
        match jpeg {
            [MARKER_PREFIX, marker::SOI, ..] => Ok(Self { jpeg, pos: 2 }),
            _ => Err(JpegError::NotJpeg {
                first_bytes: jpeg.iter().take(2).copied().collect(),
            }),
        }
    }

    pub(super) fn truncated(&self, offset: usize, what: &'static str) -> JpegError {
        JpegError::Truncated {
            offset,
            len: self.jpeg.len(),
            what,
        }
    }

    /// The next segment; the caller stops at SOS or EOI.
    pub(super) fn next_segment(&mut self) -> Result<Segment<'a>, JpegError> {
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
pub(super) fn stands_alone(code: u8) -> bool {
    matches!(
        code,
        marker::TEM | marker::RST_FIRST..=marker::RST_LAST | marker::SOI | marker::EOI
    )
}

/// Whether a marker code is a frame header SOF0–SOF15.
pub(super) fn is_frame_header(code: u8) -> bool {
    (marker::SOF_FIRST..=marker::SOF_LAST).contains(&code)
        && !matches!(code, marker::DHT | marker::JPG | marker::DAC)
}

/// What the header walk found up to the first scan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct HeaderScan {
    pub(super) header: JpegHeader,
    /// Offset of the frame header segment's first byte: where missing tables go.
    pub(super) frame_start: usize,
    /// Whether a DHT segment comes before the first scan.
    pub(super) has_huffman_tables: bool,
}

impl HeaderScan {
    /// Whether the frame needs the standard tables inserted: Huffman coded and without a DHT.
    pub(super) fn needs_standard_tables(&self) -> bool {
        !self.has_huffman_tables && !self.header.arithmetic
    }
}

/// Walks the header up to the first SOS.
pub(super) fn scan_header(jpeg: &[u8]) -> Result<HeaderScan, JpegError> {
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
pub(super) fn parse_frame_header(segment: &Segment<'_>) -> Result<JpegHeader, JpegError> {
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

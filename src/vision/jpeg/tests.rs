#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::borrow::Cow;

use super::huffman::*;
use super::segments::*;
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
    let result =
        GrayDecoder::new()
            .unwrap()
            .decode_into(&encode(BASELINE_422), DecodeScale::Half, &mut out);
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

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

/// How a test frame is coded: by the pure-Rust `jpeg-encoder` (baseline or progressive, the
/// standard Huffman tables, any chroma subsampling; no arithmetic coding).
#[derive(Clone, Copy)]
struct Coding {
    /// Chroma subsampling; `None` for a greyscale (one-component) frame.
    sampling: Option<jpeg_encoder::SamplingFactor>,
    progressive: bool,
}

const BASELINE_422: Coding = Coding {
    sampling: Some(jpeg_encoder::SamplingFactor::R_4_2_2),
    progressive: false,
};

/// The subsamplings the tests code frames with: 4:2:2 (the webcams'), 4:2:0, 4:4:4 and grey.
const SAMPLINGS: [Option<jpeg_encoder::SamplingFactor>; 4] = [
    Some(jpeg_encoder::SamplingFactor::R_4_2_2),
    Some(jpeg_encoder::SamplingFactor::R_4_2_0),
    Some(jpeg_encoder::SamplingFactor::R_4_4_4),
    None,
];

/// JPEG quality of the test frames.
const QUALITY: u8 = 85;

fn encode_with(coding: Coding, width_px: u32, height_px: u32, phase: u32) -> Vec<u8> {
    let rgb = scene_rgb(width_px, height_px, phase);
    let mut jpeg = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut jpeg, QUALITY);
    encoder.set_progressive(coding.progressive);
    let (data, color_type) = match coding.sampling {
        Some(sampling) => {
            encoder.set_sampling_factor(sampling);
            (rgb, jpeg_encoder::ColorType::Rgb)
        }
        None => (
            rgb.chunks_exact(3).map(|p| p[1]).collect(),
            jpeg_encoder::ColorType::Luma,
        ),
    };
    encoder
        .encode(
            &data,
            u16::try_from(width_px).unwrap(),
            u16::try_from(height_px).unwrap(),
            color_type,
        )
        .unwrap();
    jpeg
}

fn encode(coding: Coding) -> Vec<u8> {
    encode_with(coding, WIDTH_PX, HEIGHT_PX, 0)
}

/// `jpeg` decoded by a new decoder of `kind`.
fn decode_by(kind: DecoderKind, jpeg: &[u8], scale: DecodeScale) -> Result<GrayImage, JpegError> {
    GrayDecoder::new(kind).unwrap().decode(jpeg, scale)
}

/// The frame with its frame header's marker replaced by `code` (SOF9: arithmetic coding).
fn with_frame_marker(jpeg: &[u8], code: u8) -> Vec<u8> {
    let scan = scan_header(jpeg).unwrap();
    let mut walk = SegmentWalk::new(jpeg).unwrap();
    walk.pos = scan.frame_start;
    let segment = walk.next_segment().unwrap();
    let mut edited = jpeg.to_vec();
    edited[segment.marker_offset + 1] = code;
    edited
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
fn the_standard_tables_are_the_ones_the_test_encoder_codes_with() {
    let (_, tables) = strip_tables(&encode(BASELINE_422));
    assert_eq!(tables, STANDARD_DHT_SEGMENT[4..]);
}

#[test]
fn a_frame_stripped_of_its_tables_decodes_identically_once_they_are_restored() {
    for sampling in SAMPLINGS {
        let original = encode(Coding {
            sampling,
            ..BASELINE_422
        });
        let (stripped, _) = strip_tables(&original);
        assert!(has_huffman_tables(&original).unwrap());
        assert!(!has_huffman_tables(&stripped).unwrap(), "{sampling:?}");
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

        for kind in DecoderKind::built() {
            let expected = decode_by(kind, &original, DecodeScale::Full).unwrap();
            assert_eq!(
                decode_by(kind, &restored, DecodeScale::Full).unwrap(),
                expected
            );
            assert_eq!(
                decode_by(kind, &stripped, DecodeScale::Full).unwrap(),
                expected,
                "{kind} {sampling:?}"
            );
        }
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
            components: vec![component(0, 2, 1), component(1, 1, 1), component(2, 1, 1)],
            progressive: false,
            arithmetic: false,
        }
    );
    let header_420 = read_header(&encode(Coding {
        sampling: Some(jpeg_encoder::SamplingFactor::R_4_2_0),
        ..BASELINE_422
    }))
    .unwrap();
    assert_eq!(header_420.components[0], component(0, 2, 2));
    let gray = read_header(&encode(Coding {
        sampling: None,
        ..BASELINE_422
    }))
    .unwrap();
    assert_eq!(gray.components, vec![component(0, 1, 1)]);
    let progressive = read_header(&encode(Coding {
        progressive: true,
        ..BASELINE_422
    }))
    .unwrap();
    assert!(progressive.progressive && !progressive.arithmetic);
    let arithmetic = read_header(&with_frame_marker(&encode(BASELINE_422), 0xC9)).unwrap();
    assert!(arithmetic.arithmetic && !arithmetic.progressive);
}

#[test]
fn a_progressive_frame_decodes_to_the_baseline_frames_pixels() {
    // The same quantised coefficients, sent in several scans: the same pixels.
    for sampling in SAMPLINGS {
        let baseline = encode(Coding {
            sampling,
            progressive: false,
        });
        let progressive = encode(Coding {
            sampling,
            progressive: true,
        });
        for kind in DecoderKind::built() {
            assert_eq!(
                decode_by(kind, &progressive, DecodeScale::Full).unwrap(),
                decode_by(kind, &baseline, DecodeScale::Full).unwrap(),
                "{kind} {sampling:?}"
            );
        }
    }
}

#[test]
fn zune_refuses_an_arithmetic_coded_frame_with_its_own_error() {
    let arithmetic = with_frame_marker(&encode(BASELINE_422), 0xC9);
    let refused = JpegError::Arithmetic {
        decoder: DecoderKind::Zune,
    };
    assert_eq!(
        decode_gray(&arithmetic, DecodeScale::Full),
        Err(refused.clone())
    );
    assert_eq!(
        decode_gray(&arithmetic, DecodeScale::Half),
        Err(refused.clone())
    );
    assert_eq!(decode_rgb(&arithmetic).map(|_| ()), Err(refused.clone()));
    assert_eq!(
        refused.to_string(),
        "arithmetic-coded JPEG: the zune decoder reads Huffman-coded frames only (the turbojpeg \
         decoder of a build with the `turbojpeg` feature reads both)"
    );
}

#[test]
fn each_scale_decodes_to_the_rounded_up_size() {
    let jpeg = encode(BASELINE_422);
    let expected = [(70, 45), (35, 23), (18, 12), (9, 6)];
    for kind in DecoderKind::built() {
        for (scale, size) in DecodeScale::ALL.into_iter().zip(expected) {
            assert_eq!(read_header(&jpeg).unwrap().scaled_size_px(scale), size);
            assert_eq!(
                decode_by(kind, &jpeg, scale).unwrap().dimensions(),
                size,
                "{kind} {scale:?}"
            );
        }
    }
}

#[test]
fn zune_decodes_a_reduced_scale_as_the_box_average_of_the_full_frame() {
    let jpeg = encode(BASELINE_422);
    let full = decode_gray(&jpeg, DecodeScale::Full).unwrap();
    for scale in [DecodeScale::Half, DecodeScale::Quarter, DecodeScale::Eighth] {
        let (width_px, height_px) = read_header(&jpeg).unwrap().scaled_size_px(scale);
        let mut expected = GrayImage::new(width_px, height_px);
        box_downsample(&full, WIDTH_PX, HEIGHT_PX, scale, &mut expected);
        assert_eq!(decode_gray(&jpeg, scale).unwrap(), expected, "{scale:?}");
    }
}

#[test]
fn box_downsample_averages_each_block_and_the_cut_ones_at_the_edges() {
    // 5×3 px at half scale: 3×2 px; the last column and the last row average what they have.
    #[rustfmt::skip]
    let full = [
        10, 20,  30, 40,  50,
        30, 40,  50, 60,  70,
         0, 255, 1,  2,   9,
    ];
    let mut out = GrayImage::new(3, 2);
    box_downsample(&full, 5, 3, DecodeScale::Half, &mut out);
    // (10+20+30+40)/4 = 25; (30+40+50+60)/4 = 45; (50+70)/2 = 60; (0+255)/2 = 127.5 → 128;
    // (1+2)/2 = 1.5 → 2; 9.
    assert_eq!(out.into_raw(), [25, 45, 60, 128, 2, 9]);
    // A uniform frame stays uniform at every scale.
    let uniform = [77; 11 * 7];
    for scale in DecodeScale::ALL {
        let mut out = GrayImage::new(scale.scaled_px(11), scale.scaled_px(7));
        box_downsample(&uniform, 11, 7, scale, &mut out);
        assert!(out.iter().all(|&p| p == 77), "{scale:?}");
    }
}

#[test]
fn a_gray_decoder_decodes_frame_after_frame_into_one_image() {
    for kind in DecoderKind::built() {
        let mut decoder = GrayDecoder::new(kind).unwrap();
        assert_eq!(decoder.kind(), kind);
        let mut out = GrayImage::new(WIDTH_PX, HEIGHT_PX);
        for phase in [0, 5, 11] {
            let with_tables = encode_with(BASELINE_422, WIDTH_PX, HEIGHT_PX, phase);
            let (without_tables, _) = strip_tables(&with_tables);
            let expected = decode_by(kind, &with_tables, DecodeScale::Full).unwrap();
            for frame in [&with_tables, &without_tables] {
                out.fill(0);
                decoder
                    .decode_into(frame, DecodeScale::Full, &mut out)
                    .unwrap();
                assert_eq!(out, expected, "{kind} phase {phase}");
            }
        }
        let mut quarter = GrayImage::new(18, 12);
        decoder
            .decode_into(&encode(BASELINE_422), DecodeScale::Quarter, &mut quarter)
            .unwrap();
        assert_eq!(
            quarter,
            decode_by(kind, &encode(BASELINE_422), DecodeScale::Quarter).unwrap()
        );
    }
}

#[test]
fn decode_into_an_image_of_another_size_is_refused() {
    let mut out = GrayImage::new(WIDTH_PX, HEIGHT_PX);
    let result = GrayDecoder::new(DecoderKind::default())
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
fn a_colour_frame_decodes_to_rgb_close_to_the_scene() {
    let jpeg = encode(Coding {
        sampling: Some(jpeg_encoder::SamplingFactor::R_4_4_4),
        ..BASELINE_422
    });
    let rgb = decode_rgb(&jpeg).unwrap();
    assert_eq!(rgb.dimensions(), (WIDTH_PX, HEIGHT_PX));
    let scene = scene_rgb(WIDTH_PX, HEIGHT_PX, 0);
    let mean_abs_diff = rgb
        .iter()
        .zip(&scene)
        .map(|(a, b)| f64::from(a.abs_diff(*b)))
        .sum::<f64>()
        / scene.len() as f64;
    assert!(mean_abs_diff < 8.0, "{mean_abs_diff}");
}

#[cfg(not(feature = "turbojpeg"))]
#[test]
fn the_turbojpeg_decoder_is_refused_by_a_build_without_the_feature() {
    assert_eq!(DecoderKind::built(), [DecoderKind::Zune]);
    let refused = GrayDecoder::new(DecoderKind::TurboJpeg).unwrap_err();
    assert_eq!(
        refused,
        JpegError::NotBuilt {
            decoder: DecoderKind::TurboJpeg
        }
    );
    assert_eq!(
        refused.to_string(),
        "the turbojpeg decoder is not in this build: build with `--features turbojpeg` (which \
         needs cmake and nasm)"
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
    for coding in [
        BASELINE_422,
        Coding {
            progressive: true,
            ..BASELINE_422
        },
    ] {
        let jpeg = encode(coding);
        let mut walk = SegmentWalk::new(&jpeg).unwrap();
        while walk.next_segment().unwrap().marker != marker::SOS {}
        let data_start = walk.pos;
        for kind in DecoderKind::built() {
            // From a tenth of the way into the entropy-coded data to nine tenths.
            for tenth in 1..10 {
                let cut = &jpeg[..data_start + (jpeg.len() - data_start) * tenth / 10];
                assert!(read_header(cut).is_ok());
                assert!(
                    matches!(
                        decode_by(kind, cut, DecodeScale::Full),
                        Err(JpegError::Decoder { decoder, .. }) if decoder == kind
                    ),
                    "{kind} progressive {}: cut at {tenth}/10 decodes",
                    coding.progressive
                );
            }
        }
    }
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
    // Component 0 (Y) at 5×1.
    assert_eq!(
        read_header(&with_frame_bytes(&jpeg, 7, &[0x51])),
        bad(FrameHeaderProblem::Sampling {
            component_id: 0,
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
    for kind in DecoderKind::built() {
        assert_eq!(
            decode_by(kind, &huge, DecodeScale::Eighth),
            Err(JpegError::TooLarge {
                width_px: 65535,
                height_px: 65535,
                max_pixels: MAX_FRAME_PIXELS
            })
        );
    }
}

/// The cases that need libjpeg-turbo: its encoder (arithmetic coding) and its decoder beside
/// zune-jpeg's.
#[cfg(feature = "turbojpeg")]
mod turbojpeg_cases {
    use super::*;

    /// The largest and the mean absolute difference of two images of one size, grey levels.
    fn abs_diff(a: &GrayImage, b: &GrayImage) -> (u8, f64) {
        assert_eq!(a.dimensions(), b.dimensions());
        let diffs: Vec<u8> = a
            .iter()
            .zip(b.iter())
            .map(|(p, q)| p.abs_diff(*q))
            .collect();
        let max = diffs.iter().copied().max().unwrap_or(0);
        let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len().max(1) as f64;
        (max, mean)
    }

    /// A frame coded by libjpeg-turbo's encoder.
    fn turbo_encode(
        subsamp: turbojpeg::Subsamp,
        arithmetic: bool,
        width_px: u32,
        height_px: u32,
    ) -> Vec<u8> {
        let rgb = scene_rgb(width_px, height_px, 0);
        let mut compressor = turbojpeg::Compressor::new().unwrap();
        compressor.set_quality(i32::from(QUALITY)).unwrap();
        compressor.set_subsamp(subsamp).unwrap();
        compressor.set_optimize(false).unwrap();
        compressor.set_arithmetic(arithmetic).unwrap();
        let image = turbojpeg::Image {
            pixels: &rgb[..],
            width: width_px as usize,
            pitch: 3 * width_px as usize,
            height: height_px as usize,
            format: turbojpeg::PixelFormat::RGB,
        };
        compressor.compress_to_vec(image).unwrap()
    }

    #[test]
    fn the_standard_tables_are_the_ones_libjpeg_turbo_encodes_with() {
        let jpeg = turbo_encode(turbojpeg::Subsamp::Sub2x1, false, WIDTH_PX, HEIGHT_PX);
        let (_, tables) = strip_tables(&jpeg);
        assert_eq!(tables, STANDARD_DHT_SEGMENT[4..]);
    }

    #[test]
    fn an_arithmetic_coded_frame_needs_no_huffman_tables_and_only_turbojpeg_decodes_it() {
        let jpeg = turbo_encode(turbojpeg::Subsamp::Sub2x1, true, WIDTH_PX, HEIGHT_PX);
        assert!(read_header(&jpeg).unwrap().arithmetic);
        assert!(!has_huffman_tables(&jpeg).unwrap());
        assert!(matches!(
            with_default_huffman_tables(&jpeg).unwrap(),
            Cow::Borrowed(_)
        ));
        let baseline = turbo_encode(turbojpeg::Subsamp::Sub2x1, false, WIDTH_PX, HEIGHT_PX);
        // The same quantised coefficients, coded otherwise: the same pixels.
        assert_eq!(
            decode_by(DecoderKind::TurboJpeg, &jpeg, DecodeScale::Full).unwrap(),
            decode_by(DecoderKind::TurboJpeg, &baseline, DecodeScale::Full).unwrap()
        );
        assert_eq!(
            decode_by(DecoderKind::Zune, &jpeg, DecodeScale::Full),
            Err(JpegError::Arithmetic {
                decoder: DecoderKind::Zune
            })
        );
    }

    #[test]
    fn zune_and_turbojpeg_decode_the_same_frame_to_within_a_few_grey_levels() {
        let mut frames = Vec::new();
        for subsamp in [
            turbojpeg::Subsamp::Sub2x1,
            turbojpeg::Subsamp::Sub2x2,
            turbojpeg::Subsamp::None,
            turbojpeg::Subsamp::Gray,
        ] {
            frames.push((
                format!("libjpeg-turbo {subsamp:?}"),
                turbo_encode(subsamp, false, 320, 181),
            ));
        }
        for sampling in SAMPLINGS {
            for progressive in [false, true] {
                frames.push((
                    format!("jpeg-encoder {sampling:?} progressive {progressive}"),
                    encode_with(
                        Coding {
                            sampling,
                            progressive,
                        },
                        320,
                        181,
                        3,
                    ),
                ));
            }
        }
        for (name, jpeg) in &frames {
            let zune = decode_by(DecoderKind::Zune, jpeg, DecodeScale::Full).unwrap();
            let turbo = decode_by(DecoderKind::TurboJpeg, jpeg, DecodeScale::Full).unwrap();
            let (max, mean) = abs_diff(&zune, &turbo);
            assert!(max <= MAX_DECODER_DIFF_GRAY, "{name}: max {max}");
            assert!(mean <= MEAN_DECODER_DIFF_GRAY, "{name}: mean {mean}");
        }
    }

    /// Bounds of the difference between the two decoders' full-size grey images: their integer
    /// inverse DCTs round differently.
    const MAX_DECODER_DIFF_GRAY: u8 = 2;
    const MEAN_DECODER_DIFF_GRAY: f64 = 0.25;

    #[test]
    fn a_turbojpeg_half_scale_decode_is_close_to_zunes_box_average() {
        let jpeg = encode_with(BASELINE_422, 64, 48, 0);
        for scale in [DecodeScale::Half, DecodeScale::Quarter] {
            let turbo = decode_by(DecoderKind::TurboJpeg, &jpeg, scale).unwrap();
            let zune = decode_by(DecoderKind::Zune, &jpeg, scale).unwrap();
            let (_, mean) = abs_diff(&turbo, &zune);
            assert!(mean < 1.0, "{scale:?}: {mean}");
        }
    }
}

//! The bodies of the fuzz targets (fuzz/), shared with the plain test that replays their corpora
//! (tests/integration/fuzz_corpus.rs), so CI exercises every committed input without a nightly toolchain.
//!
//! Each takes arbitrary bytes and must return without panicking; what it returns is whether the input
//! was accepted.

use std::path::Path;

use crate::config::LabConfig;
use crate::plan::parse_layout;
use crate::sim::{Scenario, World};

/// Track plan text: parse, validate, and exercise projection and routes on what parses.
pub fn plan_parse(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(graph) = parse_layout("fuzz.toml", text) else {
        return false;
    };
    for node in graph.nodes() {
        let _ = graph.project(node.pose.at);
    }
    let edges: Vec<_> = graph.edge_ids().take(8).collect();
    for &a in &edges {
        for &b in &edges {
            let from = crate::plan::TrackPos { edge: a, s_mm: 0.0 };
            let to = crate::plan::TrackPos {
                edge: b,
                s_mm: graph.edge(b).length_mm(),
            };
            let _ = graph.route(from, to);
        }
    }
    true
}

/// Scenario text: parse, and resolve against the built-in plan it names when there is one.
pub fn scenario_parse(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(scenario) = Scenario::parse("fuzz.toml", text) else {
        return false;
    };
    if let Some(Ok(graph)) = crate::plan::builtin_layout(&scenario.layout) {
        return scenario.resolve(&graph).is_ok();
    }
    true
}

/// `lab.toml` text.
pub fn lab_config_parse(data: &[u8]) -> bool {
    std::str::from_utf8(data)
        .is_ok_and(|text| LabConfig::parse("lab.toml", text, Path::new(".")).is_ok())
}

/// Simulated world text.
pub fn world_parse(data: &[u8]) -> bool {
    std::str::from_utf8(data).is_ok_and(|text| World::parse("world.toml", text).is_ok())
}

/// Marvelmind stream bytes: decoded whole, then pushed one byte at a time and in chunks whose
/// length the input's last byte picks — the same frames and counters each way; every byte in a
/// frame or counted; frames in order without overlap; every decoded packet re-encodes to a frame of
/// its length that decodes to the same packet. An invariant broken panics, which the fuzzer
/// reports.
pub fn marvelmind_decode(data: &[u8]) -> bool {
    use crate::ultrasonic::codec::{Decoder, MAX_FRAME_LEN, decode_all, encode};

    let (frames, counters) = decode_all(data);
    let frame_bytes: u64 = frames.iter().map(|d| d.frame_len as u64).sum();
    assert_eq!(
        frame_bytes + counters.user_data_bytes + counters.bytes_skipped,
        data.len() as u64,
        "every byte is in a frame or skipped: {counters:?}"
    );
    assert_eq!(counters.frames(), frames.len() as u64);
    let mut frames_end = 0;
    for frame in &frames {
        assert!(frame.stream_offset >= frames_end, "frames overlap");
        frames_end = frame.stream_offset + frame.frame_len as u64;
        let mut bytes = Vec::new();
        assert_eq!(encode(&frame.packet, &mut bytes), Ok(()));
        assert_eq!(bytes.len(), frame.frame_len);
        let (again, again_counters) = decode_all(&bytes);
        assert_eq!(again_counters.bytes_skipped, 0);
        assert_eq!(again.len(), 1);
        assert_eq!(again[0].packet, frame.packet);
    }
    let chunk_len = data.last().map_or(1, |&b| usize::from(b % 64) + 1);
    for chunk_len in [1, chunk_len] {
        let mut decoder = Decoder::new();
        let mut chunked = Vec::new();
        for chunk in data.chunks(chunk_len) {
            decoder.push(chunk);
            chunked.extend(std::iter::from_fn(|| decoder.next_frame()));
            assert!(decoder.buffered_len() < MAX_FRAME_LEN);
        }
        decoder.finish();
        chunked.extend(std::iter::from_fn(|| decoder.next_frame()));
        assert_eq!(decoder.buffered_len(), 0);
        assert_eq!(chunked, frames, "chunks of {chunk_len}");
        assert_eq!(decoder.counters(), &counters, "chunks of {chunk_len}");
    }
    !frames.is_empty()
}

/// OpenCV FileStorage YAML: parse; what parses must write and read back equal.
pub fn opencv_yaml_parse(data: &[u8]) -> bool {
    crate::vision::calib::file::fuzz_opencv_yaml(data)
}

/// The calibration TOML files (camera, stereo, stitch): parse; what parses must round-trip.
pub fn calibration_toml_parse(data: &[u8]) -> bool {
    crate::vision::calib::file::fuzz_calibration_toml(data)
}

/// Frames decoded in the fuzz body at the scale the input picks only up to this many pixels; larger
/// headers decode at an eighth, so a few bytes claiming 30 Mpx keep the fuzzer fast.
const FUZZ_FULL_DECODE_MAX_PIXELS: u64 = 1 << 20;

/// Webcam MJPEG frame bytes: the header walk, the Huffman table insertion and the greyscale
/// decode. The three header functions accept the same inputs; a frame with the standard tables
/// inserted has the same header and tables (and is returned borrowed when it had them); decoding
/// the frame and the completed frame gives the same result, an image of the header's scaled size.
/// An invariant broken panics, which the fuzzer reports.
pub fn mjpeg_headers(data: &[u8]) -> bool {
    use std::borrow::Cow;

    use crate::vision::jpeg::{self, DecodeScale};

    let header = jpeg::segments::read_header(data);
    let has_tables = jpeg::huffman::has_huffman_tables(data);
    let completed = jpeg::huffman::with_default_huffman_tables(data);
    let (header, has_tables, completed) = match (header, has_tables, completed) {
        (Ok(header), Ok(has_tables), Ok(completed)) => (header, has_tables, completed),
        (Err(header), Err(tables), Err(completed)) => {
            assert_eq!(header, tables);
            assert_eq!(header, completed);
            return false;
        }
        other => panic!("the header functions disagree: {other:?}"),
    };
    let borrowed = matches!(completed, Cow::Borrowed(_));
    assert_eq!(borrowed, has_tables || header.arithmetic);
    assert_eq!(
        jpeg::segments::read_header(&completed).as_ref(),
        Ok(&header)
    );
    assert_eq!(
        jpeg::huffman::has_huffman_tables(&completed),
        Ok(has_tables || !header.arithmetic)
    );

    let pixels = u64::from(header.width_px) * u64::from(header.height_px);
    let scale = if pixels <= FUZZ_FULL_DECODE_MAX_PIXELS {
        let pick = data
            .last()
            .map_or(0, |&b| usize::from(b) % DecodeScale::ALL.len());
        DecodeScale::ALL[pick]
    } else {
        DecodeScale::Eighth
    };
    let decoded = jpeg::decode_gray(data, scale);
    if let Ok(image) = &decoded {
        assert_eq!(image.dimensions(), header.scaled_size_px(scale));
    }
    assert_eq!(jpeg::decode_gray(&completed, scale), decoded);
    true
}

/// A Marvelmind registration file (`calibration/marvelmind.toml`) or a survey's pairs CSV: what
/// parses round-trips, and the pairs are fitted (robustly) when there are few enough for a quick
/// search.
pub fn registration_parse(data: &[u8]) -> bool {
    use crate::ultrasonic::registration::{Registration, RegistrationKind, read_pairs_csv};
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    if let Ok(registration) = Registration::from_toml_str(text) {
        let reread = Registration::from_toml_str(&registration.to_toml_string());
        assert_eq!(
            reread.as_ref(),
            Ok(&registration),
            "a registration round-trips"
        );
        return true;
    }
    let Ok(pairs) = read_pairs_csv(text) else {
        return false;
    };
    if pairs.len() <= 40 {
        for kind in [RegistrationKind::Rigid, RegistrationKind::Similarity] {
            if let Ok(r) = Registration::fit(&pairs, kind) {
                let _ = r.gate();
                let _ = r.validate();
            }
        }
    }
    true
}

/// Still-image bytes through the one still-image reader ([`crate::vision::image_file`]): any
/// format recognised by content, decoded within the bounds; a decoded image is within them and
/// decodes to grey at the same size. An invariant broken panics.
pub fn image_decode(data: &[u8]) -> bool {
    crate::vision::image_file::fuzz_image_decode(data)
}

/// A grey test card: a gradient with a checker, so a decode that loses rows shows.
pub fn card(width_px: u32, height_px: u32) -> image::GrayImage {
    image::GrayImage::from_fn(width_px, height_px, |u, v| {
        let checker = if (u / 8 + v / 8) % 2 == 0 { 60 } else { 0 };
        image::Luma([((u * 3 + v * 2) % 190) as u8 + checker])
    })
}

/// `image` encoded in memory as `format`; empty if the encoder refuses it.
pub fn encoded(image: &image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    match image.write_to(&mut bytes, format) {
        Ok(()) => bytes.into_inner(),
        Err(_) => Vec::new(),
    }
}

/// A colour JPEG of the card made by the camera frames' encoder, quality 90.
pub fn card_jpeg(width_px: u32, height_px: u32) -> Vec<u8> {
    let rgb = image::DynamicImage::ImageLuma8(card(width_px, height_px)).into_rgb8();
    crate::vision::jpeg::encode::encode_mjpeg(&rgb, 90).unwrap_or_default()
}

/// The offset of a JPEG's first entropy-coded byte (after its first SOS segment), or its length.
pub fn entropy_data_start(jpeg: &[u8]) -> usize {
    let Some(sos) = jpeg.windows(2).position(|w| w == [0xFF, 0xDA]) else {
        return jpeg.len();
    };
    let length = match jpeg.get(sos + 2..sos + 4) {
        Some(&[hi, lo]) => usize::from(u16::from_be_bytes([hi, lo])),
        _ => 0,
    };
    (sos + 2 + length).min(jpeg.len())
}

/// `jpeg` with one bit flipped in its entropy-coded data: the first flip of bit 4, from a third
/// of the way in, that throws the Huffman decoding out of step, so the still-image reader refuses
/// it (a flip that only changes a coefficient's value decodes to a valid image: JPEG carries no
/// checksum). `jpeg` unchanged when no such flip exists.
pub fn flip_breaking_the_code_stream(jpeg: &[u8]) -> Vec<u8> {
    let start = entropy_data_start(jpeg);
    let from = start + (jpeg.len().saturating_sub(start)) / 3;
    for at in from..jpeg.len().saturating_sub(2) {
        let mut flipped = jpeg.to_vec();
        flipped[at] ^= 0x10;
        if crate::vision::image_file::decode_gray(&flipped).is_err() {
            return flipped;
        }
    }
    jpeg.to_vec()
}

/// A PNG whose IHDR claims `width_px × height_px` (8-bit RGB) with valid CRCs and a tiny,
/// unfinished IDAT: a decompression bomb's header.
pub fn png_header_claiming(width_px: u32, height_px: u32) -> Vec<u8> {
    fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
        out.extend_from_slice(&u32::try_from(data.len()).unwrap_or(0).to_be_bytes());
        // PNG's CRC-32 (ISO-HDLC, as MCAP's) over the type and data.
        let mut crc = crc32fast::Hasher::new();
        crc.update(kind);
        crc.update(data);
        out.extend_from_slice(kind);
        out.extend_from_slice(data);
        out.extend_from_slice(&crc.finalize().to_be_bytes());
    }
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width_px.to_be_bytes());
    ihdr.extend_from_slice(&height_px.to_be_bytes());
    // 8-bit RGB, deflate, adaptive filtering, no interlace.
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    // The start of a zlib stream: it would inflate to the whole image.
    chunk(
        &mut out,
        b"IDAT",
        &[0x78, 0x9C, 0xED, 0xC1, 0x01, 0x0D, 0x00, 0x00],
    );
    chunk(&mut out, b"IEND", &[]);
    out
}

/// The committed corpus of `image_decode` (fuzz/corpus/image_decode/), by file name, with whether
/// each decodes: small images of every format and the damage the reader refuses.
/// tests/integration/fuzz_corpus.rs checks the files against it and rewrites them with
/// `YARDMASTER_WRITE_IMAGE_CORPUS=1`.
pub fn image_decode_corpus() -> Vec<(&'static str, Vec<u8>, bool)> {
    use image::{DynamicImage, ImageFormat, Rgb, RgbImage};
    let card = DynamicImage::ImageLuma8(card(24, 16));
    let colour = DynamicImage::ImageRgb8(RgbImage::from_fn(24, 16, |u, v| {
        Rgb([(u * 10) as u8, (v * 15) as u8, 128])
    }));
    let jpeg = card_jpeg(48, 32);
    let flipped = flip_breaking_the_code_stream(&jpeg);
    let png = encoded(&card, ImageFormat::Png);
    vec![
        ("gray.png", png.clone(), true),
        ("colour.png", encoded(&colour, ImageFormat::Png), true),
        ("gray.pgm", encoded(&card, ImageFormat::Pnm), true),
        ("colour.ppm", encoded(&colour, ImageFormat::Pnm), true),
        ("gray.bmp", encoded(&card, ImageFormat::Bmp), true),
        ("gray.tif", encoded(&card, ImageFormat::Tiff), true),
        ("colour.jpg", jpeg.clone(), true),
        (
            "colour-cut-in-half.jpg",
            jpeg[..jpeg.len() / 2].to_vec(),
            false,
        ),
        ("colour-bit-flipped.jpg", flipped, false),
        ("gray-cut.png", png[..png.len() * 2 / 3].to_vec(), false),
        (
            "bomb-20000x20000.png",
            png_header_claiming(20_000, 20_000),
            false,
        ),
        (
            "not-an-image.gif",
            b"GIF89a\x01\x00\x01\x00".to_vec(),
            false,
        ),
    ]
}

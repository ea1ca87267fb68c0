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

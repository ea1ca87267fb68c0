//! The bodies of the fuzz targets (fuzz/), shared with the plain test that replays their corpora
//! (tests/fuzz_corpus.rs), so CI exercises every committed input without a nightly toolchain.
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

/// Marvelmind bytes: decode everything; every decoded packet re-encodes to a frame that decodes to
/// the same packet; the counters account for every byte.
pub fn marvelmind_decode(data: &[u8]) -> bool {
    use crate::ultrasonic::codec::{decode_all, encode};
    let (frames, counters) = decode_all(data);
    let framed: u64 = frames.iter().map(|f| f.frame_len as u64).sum();
    assert!(
        framed + counters.bytes_skipped + counters.user_data_bytes <= data.len() as u64,
        "counted more bytes than were fed"
    );
    for frame in &frames {
        let mut bytes = Vec::new();
        if encode(&frame.packet, &mut bytes).is_ok() {
            let (again, _) = decode_all(&bytes);
            assert_eq!(again.len(), 1, "a re-encoded frame decodes to one frame");
            assert_eq!(
                again[0].packet, frame.packet,
                "re-encoding changed the packet"
            );
        }
    }
    !frames.is_empty()
}

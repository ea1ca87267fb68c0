//! The real Marvelmind capture (tests/data/marvelmind/hedge-stream-2016.bin, old firmware) through
//! the sans-IO decoder: every frame found, whatever the chunking, and re-encoded byte for byte.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::collections::BTreeMap;
use std::path::Path;

use yardmaster::ultrasonic::codec::{Counters, Decoded, Decoder, decode_all, encode};
use yardmaster::ultrasonic::packet::{Packet, PositionCm, code};

/// Bytes of the capture.
const CAPTURE_LEN: usize = 3274;
/// Its 0x0001 frames.
const POSITION_FRAMES: u64 = 142;
/// Offset of its one (empty) 0x0002 frame.
const BEACONS_OFFSET: u64 = 2185;
/// Ticks between updates at about 16 Hz with 1/64 s ticks.
const TICKS_PER_UPDATE: u32 = 4;

fn capture() -> Vec<u8> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/marvelmind/hedge-stream-2016.bin");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn positions(frames: &[Decoded]) -> Vec<&PositionCm> {
    frames
        .iter()
        .filter_map(|d| match &d.packet {
            Packet::PositionCm(p) => Some(p),
            _ => None,
        })
        .collect()
}

/// Pushes `bytes` in chunks of 1 to `max_chunk` bytes drawn by a seeded xorshift, draining after
/// every push.
fn decode_in_random_chunks(bytes: &[u8], seed: u64, max_chunk: u64) -> (Vec<Decoded>, Counters) {
    let mut state = seed;
    let mut decoder = Decoder::new();
    let mut frames = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        // xorshift64
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let len = usize::try_from(state % max_chunk + 1)
            .unwrap()
            .min(rest.len());
        let (chunk, tail) = rest.split_at(len);
        rest = tail;
        decoder.push(chunk);
        frames.extend(std::iter::from_fn(|| decoder.next_frame()));
    }
    decoder.finish();
    frames.extend(std::iter::from_fn(|| decoder.next_frame()));
    (frames, decoder.counters().clone())
}

#[test]
fn every_frame_of_the_capture_decodes() {
    let bytes = capture();
    assert_eq!(bytes.len(), CAPTURE_LEN);
    let (frames, counters) = decode_all(&bytes);
    assert_eq!(
        counters.frames_by_code,
        BTreeMap::from([(code::POSITION_CM, POSITION_FRAMES), (code::BEACONS_CM, 1)])
    );
    assert_eq!(counters.crc_failures, 0);
    assert_eq!(counters.bytes_skipped, 0);
    assert_eq!(counters.unknown_codes, 0);
    assert_eq!(counters.bad_lengths, 0);
    assert_eq!(counters.user_data_frames, 0);
    assert_eq!(frames.len(), 143);

    let beacons: Vec<_> = frames
        .iter()
        .filter(|d| d.packet.code() == code::BEACONS_CM)
        .collect();
    assert_eq!(beacons.len(), 1);
    assert_eq!(beacons[0].packet, Packet::BeaconsCm(Vec::new()));
    assert_eq!(beacons[0].stream_offset, BEACONS_OFFSET);
    assert_eq!(beacons[0].frame_len, 8);

    // The frames tile the capture.
    let mut offset = 0;
    for frame in &frames {
        assert_eq!(frame.stream_offset, offset);
        offset += frame.frame_len as u64;
    }
    assert_eq!(offset, CAPTURE_LEN as u64);
}

#[test]
fn the_first_frames_carry_the_values_of_the_capture() {
    let (frames, _) = decode_all(&capture());
    // FF 47 01 00 10 A6 15 00 00 07 00 F0 FF 9C 00 00 00 00 00 00 00 19 4A
    assert_eq!(frames[0].stream_offset, 0);
    assert_eq!(frames[0].frame_len, 23);
    assert_eq!(
        frames[0].packet,
        Packet::PositionCm(PositionCm {
            timestamp: 0x0000_15A6,
            x_cm: 7,
            y_cm: -16,
            z_cm: 156,
            flags: 0,
            address: 0,
            orientation: 0,
            since_emission_ms: 0,
        })
    );
    let first = frames[0].packet.hedge_position().unwrap();
    assert_eq!((first.x_mm, first.y_mm, first.z_mm), (70.0, -160.0, 1560.0));
    // 0x15A6 = 5542 ticks of 1/64 s (flags bit 1 clear).
    assert_eq!(first.sensor_time_ms, 5542.0 * 1000.0 / 64.0);
    assert!(first.fix_available);
    assert_eq!(first.address, 0);
    assert!(!first.is_pair_centre);

    // FF 47 01 00 10 AA 15 00 00 07 00 EF FF 9C 00 …: four ticks later, y one cm less.
    let second = positions(&frames)[1];
    assert_eq!(second.timestamp, 0x15AA);
    assert_eq!((second.x_cm, second.y_cm, second.z_cm), (7, -17, 156));
    let second = frames[1].packet.hedge_position().unwrap();
    assert_eq!(second.sensor_time_ms - first.sensor_time_ms, 62.5);
    assert_eq!(
        (second.x_mm, second.y_mm, second.z_mm),
        (70.0, -170.0, 1560.0)
    );

    let third = positions(&frames)[2];
    assert_eq!(third.timestamp, 0x15AE);
}

#[test]
fn timestamps_are_about_16_hz_apart() {
    let (frames, _) = decode_all(&capture());
    let ticks: Vec<u32> = positions(&frames).iter().map(|p| p.timestamp).collect();
    assert_eq!(ticks.len() as u64, POSITION_FRAMES);
    let steps: Vec<u32> = ticks.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(
        steps
            .iter()
            .all(|&step| (TICKS_PER_UPDATE - 1..=TICKS_PER_UPDATE + 1).contains(&step)),
        "{steps:?}"
    );
    let mean_step = f64::from(ticks[ticks.len() - 1] - ticks[0]) / steps.len() as f64;
    let rate_hz = 64.0 / mean_step;
    assert!((15.0..=17.5).contains(&rate_hz), "{rate_hz} Hz");
    for p in positions(&frames) {
        let position = Packet::PositionCm((*p).clone()).hedge_position().unwrap();
        assert_eq!(
            position.sensor_time_ms,
            f64::from(p.timestamp) * 1000.0 / 64.0
        );
    }
}

#[test]
fn chunking_does_not_change_the_capture_decode() {
    let bytes = capture();
    let (all_frames, all_counters) = decode_all(&bytes);
    let (one_frames, one_counters) = decode_in_random_chunks(&bytes, 1, 1);
    assert_eq!(one_frames, all_frames);
    assert_eq!(one_counters, all_counters);
    for seed in [0x9E37_79B9_7F4A_7C15, 42, 7] {
        for max_chunk in [7, 64, 600] {
            let (frames, counters) = decode_in_random_chunks(&bytes, seed, max_chunk);
            assert_eq!(frames, all_frames, "seed {seed}, chunks ≤ {max_chunk}");
            assert_eq!(counters, all_counters);
        }
    }
}

#[test]
fn re_encoding_the_decoded_packets_gives_the_capture_back() {
    let bytes = capture();
    let (frames, _) = decode_all(&bytes);
    let mut out = Vec::with_capacity(bytes.len());
    for frame in &frames {
        encode(&frame.packet, &mut out).unwrap();
    }
    assert_eq!(out, bytes);
}

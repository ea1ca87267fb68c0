//! The seed corpus of the `link_frames` fuzz target (fuzz/corpus/link_frames/): recorded sessions
//! of a seeded controller to the fuzz target's responder, damaged variants, plaintext envelopes and
//! garbage. The test checks the committed files are what the code records today (the recording is
//! deterministic: seeded entropy) and what the target makes of each.
//!
//! After an intended change of the protocol or the link, rewrite them and review the change:
//! `UPDATE_LINK_CORPUS=1 cargo test -p firmware-bridge --test link_corpus`.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use std::path::PathBuf;

use firmware_bridge::framing::encode_frame;
use firmware_bridge::link::{fuzz_one, record_controller_session};
use firmware_bridge::protocol::*;

/// Seed of the recorded controller; any fixed number.
const CONTROLLER_SEED: u64 = 7;

/// Header (2) + nonce (8) + 2 bytes into the first transport frame's ciphertext.
const FLIP_AT: usize = 12;

fn corpus_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/link_frames")
}

fn coupling_move() -> Move {
    Move {
        index: 0,
        kind: MoveKind::Couple,
        heading: Heading::FrontFirst,
        route: vec![
            RouteStep {
                edge: 4,
                reversed: false,
                length_mm: 1450.0,
            },
            RouteStep {
                edge: 9,
                reversed: true,
                length_mm: 620.0,
            },
        ],
        switches: vec![SwitchSetting {
            switch: 1,
            leg: Leg::Left,
            at_mm: 1380.0,
        }],
        speed_profile: vec![
            SpeedSection {
                from_mm: 0.0,
                limit_mm_per_s: 300.0,
            },
            SpeedSection {
                from_mm: 1300.0,
                limit_mm_per_s: 100.0,
            },
        ],
        stop_mm: 1900.0,
        obstacles: vec![Obstacle {
            name: "wagon-3".to_owned(),
            from_mm: 1960.0,
            length_mm: 280.0,
        }],
        approach_mm_per_s: Some(40.0),
    }
}

fn order() -> ToLoco {
    ToLoco::Order(Order {
        id: 1,
        loco: 1,
        moves: vec![coupling_move()],
    })
}

fn controller_messages() -> Vec<ToLoco> {
    vec![
        ToLoco::Hello {
            role: PeerRole::Controller,
            name: "yardmaster".to_owned(),
        },
        order(),
        ToLoco::Authority(MovementAuthority {
            order: 1,
            move_index: 0,
            eoa_mm: 1950.0,
        }),
        ToLoco::Position(PositionUpdate {
            order: 1,
            move_index: 0,
            t_ns: 50_000_000,
            along_mm: 3.5,
            speed_mm_per_s: 20.0,
            sigma_mm: 4.0,
        }),
        ToLoco::Heartbeat { t_ns: 100_000_000 },
        ToLoco::Resume,
    ]
}

fn tool_messages() -> Vec<ToLoco> {
    vec![
        ToLoco::Hello {
            role: PeerRole::Tool,
            name: "estop".to_owned(),
        },
        ToLoco::EmergencyStop {
            reason: "operator".to_owned(),
        },
    ]
}

fn framed(payloads: &[Vec<u8>]) -> Vec<u8> {
    let mut out = Vec::new();
    for p in payloads {
        encode_frame(p, &mut out).unwrap();
    }
    out
}

/// The corpus: (file name, bytes, whether the target accepts them).
fn seeds() -> Vec<(&'static str, Vec<u8>, bool)> {
    let session = record_controller_session(CONTROLLER_SEED, &controller_messages());
    let tool = record_controller_session(CONTROLLER_SEED + 1, &tool_messages());
    let handshake_only = record_controller_session(CONTROLLER_SEED, &[]);
    let transport = &session[handshake_only.len()..];
    let mut flipped = session.clone();
    flipped[handshake_only.len() + FLIP_AT] ^= 0x10;
    let mut replayed = session.clone();
    replayed.extend_from_slice(transport);
    let truncated = session[..session.len() - 5].to_vec();
    let plaintext = framed(&[
        postcard::to_stdvec(&Envelope::new(0, order())).unwrap(),
        postcard::to_stdvec(&Envelope::new(1, FromLoco::Ack { seq: 3 })).unwrap(),
        postcard::to_stdvec(&Envelope::new(
            2,
            FromLoco::Refused {
                seq: 4,
                reason: Refusal::Stopped(StopCause::EmergencyStop),
            },
        ))
        .unwrap(),
    ]);
    let mut oversize = vec![0xFF, 0xFF];
    oversize.extend(std::iter::repeat_n(0xA5, 300));
    let garbage = b"GET / HTTP/1.1\r\nHost: loco-1\r\n\r\n".to_vec();
    vec![
        ("session-controller.bin", session, true),
        ("session-tool-estop.bin", tool, true),
        ("session-handshake-only.bin", handshake_only, false),
        ("session-bit-flipped.bin", flipped, true),
        ("session-replayed.bin", replayed, true),
        ("session-truncated.bin", truncated, true),
        ("plaintext-envelopes.bin", plaintext, true),
        ("oversize-header.bin", oversize, false),
        ("garbage-http.bin", garbage, false),
    ]
}

#[test]
fn the_committed_corpus_is_the_recorded_one() {
    let dir = corpus_dir();
    let update = std::env::var_os("UPDATE_LINK_CORPUS").is_some();
    if update {
        std::fs::create_dir_all(&dir).unwrap();
    }
    for (name, bytes, accepted) in seeds() {
        let path = dir.join(name);
        if update {
            std::fs::write(&path, &bytes).unwrap();
        }
        let committed = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            committed == bytes,
            "{name} differs from the recording (see the module docs)"
        );
        assert_eq!(fuzz_one(&bytes), accepted, "{name}");
    }
}

#[test]
fn recording_twice_gives_identical_bytes() {
    let messages = controller_messages();
    let first = record_controller_session(CONTROLLER_SEED, &messages);
    assert_eq!(first, record_controller_session(CONTROLLER_SEED, &messages));
    // Handshake frame (2 + 48) and six transport frames.
    assert_eq!(first[..2], [0, 48]);
    assert!(first.len() > 50 + 6 * (2 + 24));
}

//! The codec's test inputs: a literal frame of every packet code (and the real capture's first
//! frame), the one-frame helpers, and proptest strategies for every packet.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use proptest::collection::vec;
use proptest::prelude::*;

use super::layout::{position_mm, position_mm_realtime};
use super::{Decoded, MAX_BEACONS_CM, MAX_BEACONS_MM, MAX_PAYLOAD_LEN, decode_all, encode};
use crate::ultrasonic::packet::*;

/// The first frame of the real capture (tests/data/marvelmind/hedge-stream-2016.bin): 0x0001,
/// ts 0x15A6 ticks, (7, -16, 156) cm, no flags, hedge 0, orientation 0, 0 ms.
pub(super) const CAPTURE_FIRST_FRAME: &[u8] = &[
    0xFF, 0x47, 0x01, 0x00, 0x10, // FF 47, code 0x0001, N = 16
    0xA6, 0x15, 0x00, 0x00, // 0: timestamp
    0x07, 0x00, 0xF0, 0xFF, 0x9C, 0x00, // 4: X/Y/Z cm
    0x00, // 10: flags
    0x00, // 11: address
    0x00, 0x00, // 12: orientation
    0x00, 0x00, // 14: ms since emission
    0x19, 0x4A, // CRC 0x4A19
];
/// 0x0001: ts 0x00012345 ms, (1234, -567, 89) cm, flags ms-timestamp, hedge 7, pair centre
/// at 90.0°, 42 ms.
pub(super) const POSITION_CM_FRAME: &[u8] = &[
    0xFF, 0x47, 0x01, 0x00, 0x10, // FF 47, code 0x0001, N = 16
    0x45, 0x23, 0x01, 0x00, // 0: timestamp
    0xD2, 0x04, 0xC9, 0xFD, 0x59, 0x00, // 4: X/Y/Z cm
    0x02, // 10: flags
    0x07, // 11: address
    0x84, 0x13, // 12: orientation
    0x2A, 0x00, // 14: ms since emission
    0x0A, 0xCE, // CRC 0xCE0A
];
/// 0x0011 at its base size: ts 100000 ms, (12345, -6789, 250) mm, flags ms + no fix, hedge 5,
/// orientation n/a, 17 ms.
pub(super) const POSITION_MM_FRAME: &[u8] = &[
    0xFF, 0x47, 0x11, 0x00, 0x16, // FF 47, code 0x0011, N = 22
    0xA0, 0x86, 0x01, 0x00, // 0: timestamp
    0x39, 0x30, 0x00, 0x00, 0x7B, 0xE5, 0xFF, 0xFF, 0xFA, 0x00, 0x00, 0x00, // 4: X/Y/Z mm
    0x03, // 16: flags
    0x05, // 17: address
    0x00, 0x20, // 18: orientation
    0x11, 0x00, // 20: ms since emission
    0x96, 0x6D, // CRC 0x6D96
];
/// 0x0011 with a trailing speed sub-record (sub-code 1, three i16 mm/s), kept raw in
/// `trailing`.
pub(super) const POSITION_MM_SPEED_FRAME: &[u8] = &[
    0xFF, 0x47, 0x11, 0x00, 0x1D, // FF 47, code 0x0011, N = 29
    0xE0, 0x86, 0x01, 0x00, // 0: timestamp
    0x70, 0x30, 0x00, 0x00, 0x70, 0xE5, 0xFF, 0xFF, 0xFB, 0x00, 0x00, 0x00, // 4: X/Y/Z mm
    0x02, // 16: flags
    0x05, // 17: address
    0x08, 0x07, // 18: orientation
    0x12, 0x00, // 20: ms since emission
    0x01, // 22: sub-record: speed
    0x26, 0x02, 0x92, 0xFF, 0x00, 0x00, // 23: speed X/Y/Z mm/s
    0x4E, 0x96, // CRC 0x964E
];
/// 0x0081: Unix ms 1700000000123, (-1000, 2000, 300) mm, flags ms + other hedge, hedge 12,
/// heading 359.9°, 9 ms.
pub(super) const POSITION_MM_REALTIME_FRAME: &[u8] = &[
    0xFF, 0x47, 0x81, 0x00, 0x1A, // FF 47, code 0x0081, N = 26
    0x7B, 0x68, 0xE5, 0xCF, 0x8B, 0x01, 0x00, 0x00, // 0: Unix ms
    0x18, 0xFC, 0xFF, 0xFF, 0xD0, 0x07, 0x00, 0x00, 0x2C, 0x01, 0x00, 0x00, // 8: X/Y/Z mm
    0x42, // 20: flags
    0x0C, // 21: address
    0x0F, 0x0E, // 22: orientation
    0x09, 0x00, // 24: ms since emission
    0x80, 0x44, // CRC 0x4480
];
/// 0x0002 with two beacons.
pub(super) const BEACONS_CM_FRAME: &[u8] = &[
    0xFF, 0x47, 0x02, 0x00, 0x11, // FF 47, code 0x0002, N = 17
    0x02, // 0: n
    0x02, 0x64, 0x00, 0x38, 0xFF, 0x96, 0x00,
    0x00, // 1: beacon 2: address, X/Y/Z cm, reserved
    0x03, 0xCE, 0xFF, 0x90, 0x01, 0x97, 0x00,
    0x00, // 9: beacon 3: address, X/Y/Z cm, reserved
    0xAA, 0x7E, // CRC 0x7EAA
];
/// 0x0012 with two beacons, the second without a location.
pub(super) const BEACONS_MM_FRAME: &[u8] = &[
    0xFF, 0x47, 0x12, 0x00, 0x1D, // FF 47, code 0x0012, N = 29
    0x02, // 0: n
    0x02, // 1: beacon 2: address
    0xE8, 0x03, 0x00, 0x00, 0x30, 0xF8, 0xFF, 0xFF, 0xDC, 0x05, 0x00, 0x00, // X/Y/Z mm
    0x00, // flags
    0x03, // 15: beacon 3: address
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // X/Y/Z mm
    0x01, // flags: location n/a
    0xB2, 0xD3, // CRC 0xD3B2
];
/// 0x0003: accel (1000, -20, 5) mg, gyro (100, -100, 0), compass (300, -300, 980), hedge 4,
/// ts 123456 ms, compass n/a.
pub(super) const RAW_IMU_FRAME: &[u8] = &[
    0xFF, 0x47, 0x03, 0x00, 0x20, // FF 47, code 0x0003, N = 32
    0xE8, 0x03, 0xEC, 0xFF, 0x05, 0x00, // 0: accel X/Y/Z
    0x64, 0x00, 0x9C, 0xFF, 0x00, 0x00, // 6: gyro X/Y/Z
    0x2C, 0x01, 0xD4, 0xFE, 0xD4, 0x03, // 12: compass X/Y/Z
    0x04, // 18: address
    0x00, 0x00, 0x00, 0x00, 0x00, // 19: reserved
    0x40, 0xE2, 0x01, 0x00, // 24: timestamp ms
    0x04, // 28: flags
    0x00, 0x00, 0x00, // 29: reserved
    0x46, 0xF8, // CRC 0xF846
];
/// 0x0083: as RAW_IMU_FRAME with Unix ms 1700000000500 and gyro n/a.
pub(super) const RAW_IMU_REALTIME_FRAME: &[u8] = &[
    0xFF, 0x47, 0x83, 0x00, 0x24, // FF 47, code 0x0083, N = 36
    0xE8, 0x03, 0xEC, 0xFF, 0x05, 0x00, // 0: accel X/Y/Z
    0x64, 0x00, 0x9C, 0xFF, 0x00, 0x00, // 6: gyro X/Y/Z
    0x2C, 0x01, 0xD4, 0xFE, 0xD4, 0x03, // 12: compass X/Y/Z
    0x04, // 18: address
    0x00, 0x00, 0x00, 0x00, 0x00, // 19: reserved
    0xF4, 0x69, 0xE5, 0xCF, 0x8B, 0x01, 0x00, 0x00, // 24: Unix ms
    0x02, // 32: flags
    0x00, 0x00, 0x00, // 33: reserved
    0x19, 0x84, // CRC 0x8419
];
/// 0x0004: hedge 6 to beacons 2 (1500 mm), 3 (2750 mm, n/a), 4 (4000 mm), one empty slot;
/// ts 654321, 33 ms.
pub(super) const RAW_DISTANCES_FRAME: &[u8] = &[
    0xFF, 0x47, 0x04, 0x00, 0x20, // FF 47, code 0x0004, N = 32
    0x06, // 0: hedge address
    0x02, 0xDC, 0x05, 0x00, 0x00, 0x00, // 1: item 1: beacon, distance mm, flags
    0x03, 0xBE, 0x0A, 0x00, 0x00, 0x01, // 7: item 2
    0x04, 0xA0, 0x0F, 0x00, 0x00, 0x00, // 13: item 3
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 19: item 4: empty
    0xF1, 0xFB, 0x09, 0x00, // 25: timestamp
    0x21, 0x00, // 29: ms since emission
    0x00, // 31: reserved
    0xFE, 0xE6, // CRC 0xE6FE
];
/// 0x0084: as RAW_DISTANCES_FRAME with Unix ms 1700000000999.
pub(super) const RAW_DISTANCES_REALTIME_FRAME: &[u8] = &[
    0xFF, 0x47, 0x84, 0x00, 0x24, // FF 47, code 0x0084, N = 36
    0x06, // 0: hedge address
    0x02, 0xDC, 0x05, 0x00, 0x00, 0x00, // 1: item 1: beacon, distance mm, flags
    0x03, 0xBE, 0x0A, 0x00, 0x00, 0x01, // 7: item 2
    0x04, 0xA0, 0x0F, 0x00, 0x00, 0x00, // 13: item 3
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 19: item 4: empty
    0xE7, 0x6B, 0xE5, 0xCF, 0x8B, 0x01, 0x00, 0x00, // 25: Unix ms
    0x21, 0x00, // 33: ms since emission
    0x00, // 35: reserved
    0xA8, 0x2B, // CRC 0x2BA8
];
/// 0x0005: (1500, -2500, 120) mm, quaternion (1, 0, 0, 0), velocity (200, -10, 0) mm/s,
/// acceleration (5, -6, 7) mm/s², hedge 8, ts 777777 ms, acceleration n/a.
pub(super) const FUSED_IMU_FRAME: &[u8] = &[
    0xFF, 0x47, 0x05, 0x00, 0x2A, // FF 47, code 0x0005, N = 42
    0xDC, 0x05, 0x00, 0x00, 0x3C, 0xF6, 0xFF, 0xFF, 0x78, 0x00, 0x00, 0x00, // 0: X/Y/Z mm
    0x10, 0x27, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 12: quaternion W/X/Y/Z
    0xC8, 0x00, 0xF6, 0xFF, 0x00, 0x00, // 20: velocity X/Y/Z
    0x05, 0x00, 0xFA, 0xFF, 0x07, 0x00, // 26: acceleration X/Y/Z
    0x08, // 32: address
    0x00, // 33: reserved
    0x31, 0xDE, 0x0B, 0x00, // 34: timestamp ms
    0x08, // 38: flags
    0x00, 0x00, 0x00, // 39: reserved
    0xF0, 0xB5, // CRC 0xB5F0
];
/// 0x0085: a quarter turn about Z (0.7071, 0, 0, 0.7071), Unix ms 1700000001000.
pub(super) const FUSED_IMU_REALTIME_FRAME: &[u8] = &[
    0xFF, 0x47, 0x85, 0x00, 0x2E, // FF 47, code 0x0085, N = 46
    0xDC, 0x05, 0x00, 0x00, 0x3C, 0xF6, 0xFF, 0xFF, 0x78, 0x00, 0x00, 0x00, // 0: X/Y/Z mm
    0x9F, 0x1B, 0x00, 0x00, 0x00, 0x00, 0x9F, 0x1B, // 12: quaternion W/X/Y/Z
    0xC8, 0x00, 0xF6, 0xFF, 0x00, 0x00, // 20: velocity X/Y/Z
    0x05, 0x00, 0xFA, 0xFF, 0x07, 0x00, // 26: acceleration X/Y/Z
    0x08, // 32: address
    0x00, // 33: reserved
    0xE8, 0x6B, 0xE5, 0xCF, 0x8B, 0x01, 0x00, 0x00, // 34: Unix ms
    0x00, // 42: flags
    0x00, 0x00, 0x00, // 43: reserved
    0x7C, 0x92, // CRC 0x927C
];
/// 0x0006: battery 3900 mV, RSSI -60 dBm, hedge 9.
pub(super) const TELEMETRY_FRAME: &[u8] = &[
    0xFF, 0x47, 0x06, 0x00, 0x10, // FF 47, code 0x0006, N = 16
    0x3C, 0x0F, // 0: battery mV
    0xC4, // 2: RSSI dBm
    0x09, // 3: address
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 4: reserved
    0xB8, 0xF6, // CRC 0xF6B8
];
/// 0x0007: hedge 9, quality 87 %, geofence zone 2.
pub(super) const QUALITY_FRAME: &[u8] = &[
    0xFF, 0x47, 0x07, 0x00, 0x10, // FF 47, code 0x0007, N = 16
    0x09, // 0: address
    0x57, // 1: quality %
    0x02, // 2: geofence alarm
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, // 3: reserved
    0xD1, 0x78, // CRC 0x78D1
];
/// A 0x4A frame (device writes data to the user), code 0x0280: skipped whole.
pub(super) const USER_DATA_FRAME: &[u8] = &[
    0xFF, 0x4A, 0x80, 0x02, 0x03, // FF 4A, code 0x0280, N = 3
    0x01, 0x02, 0x03, // 0: user data
    0x92, 0x2E, // CRC 0x2E92
];

/// Every fixture of a streaming packet, with its code.
pub(super) const STREAMING_FIXTURES: &[(u16, &[u8])] = &[
    (code::POSITION_CM, CAPTURE_FIRST_FRAME),
    (code::POSITION_CM, POSITION_CM_FRAME),
    (code::POSITION_MM, POSITION_MM_FRAME),
    (code::POSITION_MM, POSITION_MM_SPEED_FRAME),
    (code::POSITION_MM_REALTIME, POSITION_MM_REALTIME_FRAME),
    (code::BEACONS_CM, BEACONS_CM_FRAME),
    (code::BEACONS_MM, BEACONS_MM_FRAME),
    (code::RAW_IMU, RAW_IMU_FRAME),
    (code::RAW_IMU_REALTIME, RAW_IMU_REALTIME_FRAME),
    (code::RAW_DISTANCES, RAW_DISTANCES_FRAME),
    (code::RAW_DISTANCES_REALTIME, RAW_DISTANCES_REALTIME_FRAME),
    (code::FUSED_IMU, FUSED_IMU_FRAME),
    (code::FUSED_IMU_REALTIME, FUSED_IMU_REALTIME_FRAME),
    (code::TELEMETRY, TELEMETRY_FRAME),
    (code::QUALITY, QUALITY_FRAME),
];

/// The one packet of a one-frame stream, checking that nothing else happened.
pub(super) fn decode_one(frame: &[u8]) -> Packet {
    let (frames, counters) = decode_all(frame);
    assert_eq!(frames.len(), 1, "{counters:?}");
    assert_eq!(counters.bytes_skipped, 0);
    assert_eq!(frames[0].stream_offset, 0);
    assert_eq!(frames[0].frame_len, frame.len());
    frames.into_iter().next().unwrap().packet
}

pub(super) fn encoded(packet: &Packet) -> Vec<u8> {
    let mut out = Vec::new();
    encode(packet, &mut out).unwrap();
    out
}

pub(super) fn packets(frames: &[Decoded]) -> Vec<Packet> {
    frames.iter().map(|d| d.packet.clone()).collect()
}

// Strategies for every packet.

pub(super) fn timestamp() -> impl Strategy<Value = SensorTime> {
    prop_oneof![
        any::<u32>().prop_map(SensorTime::HedgeMs),
        any::<i64>().prop_map(SensorTime::UnixMs),
    ]
}

pub(super) fn position_cm() -> impl Strategy<Value = PositionCm> {
    (
        any::<u32>(),
        any::<[i16; 3]>(),
        any::<[u8; 2]>(),
        any::<[u16; 2]>(),
    )
        .prop_map(
            |(timestamp, [x_cm, y_cm, z_cm], [flags, address], [orientation, since])| PositionCm {
                timestamp,
                x_cm,
                y_cm,
                z_cm,
                flags,
                address,
                orientation,
                since_emission_ms: since,
            },
        )
}

pub(super) fn trailing(base_len: usize) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        Just(Vec::new()),
        vec(any::<u8>(), 0..=MAX_PAYLOAD_LEN - base_len),
    ]
}

pub(super) fn position_mm() -> impl Strategy<Value = PositionMm> {
    (
        any::<u32>(),
        any::<[i32; 3]>(),
        any::<[u8; 2]>(),
        any::<[u16; 2]>(),
        trailing(position_mm::LEN),
    )
        .prop_map(
            |(timestamp, [x_mm, y_mm, z_mm], [flags, address], [orientation, since], trailing)| {
                PositionMm {
                    timestamp,
                    x_mm,
                    y_mm,
                    z_mm,
                    flags,
                    address,
                    orientation,
                    since_emission_ms: since,
                    trailing,
                }
            },
        )
}

pub(super) fn position_mm_realtime() -> impl Strategy<Value = PositionMmRealtime> {
    (
        any::<i64>(),
        any::<[i32; 3]>(),
        any::<[u8; 2]>(),
        any::<[u16; 2]>(),
        trailing(position_mm_realtime::LEN),
    )
        .prop_map(
            |(unix_ms, [x_mm, y_mm, z_mm], [flags, address], [orientation, since], trailing)| {
                PositionMmRealtime {
                    unix_ms,
                    x_mm,
                    y_mm,
                    z_mm,
                    flags,
                    address,
                    orientation,
                    since_emission_ms: since,
                    trailing,
                }
            },
        )
}

pub(super) fn beacon_cm() -> impl Strategy<Value = BeaconCm> {
    (any::<u8>(), any::<[i16; 3]>(), any::<u8>()).prop_map(
        |(address, [x_cm, y_cm, z_cm], reserved)| BeaconCm {
            address,
            x_cm,
            y_cm,
            z_cm,
            reserved,
        },
    )
}

pub(super) fn beacon_mm() -> impl Strategy<Value = BeaconMm> {
    (any::<u8>(), any::<[i32; 3]>(), any::<u8>()).prop_map(
        |(address, [x_mm, y_mm, z_mm], flags)| BeaconMm {
            address,
            x_mm,
            y_mm,
            z_mm,
            flags,
        },
    )
}

pub(super) fn raw_imu() -> impl Strategy<Value = RawImu> {
    (any::<[[i16; 3]; 3]>(), any::<[u8; 2]>(), timestamp()).prop_map(
        |([accel, gyro, compass], [address, flags], timestamp)| RawImu {
            accel,
            gyro,
            compass,
            address,
            timestamp,
            flags,
        },
    )
}

pub(super) fn fused_imu() -> impl Strategy<Value = FusedImu> {
    (
        any::<[i32; 3]>(),
        any::<[i16; 4]>(),
        any::<[[i16; 3]; 2]>(),
        any::<[u8; 2]>(),
        timestamp(),
    )
        .prop_map(
            |([x_mm, y_mm, z_mm], quaternion, [velocity, accel], [address, flags], timestamp)| {
                FusedImu {
                    x_mm,
                    y_mm,
                    z_mm,
                    quaternion,
                    velocity_mm_per_s: velocity,
                    accel_mm_per_s2: accel,
                    address,
                    timestamp,
                    flags,
                }
            },
        )
}

pub(super) fn distance_item() -> impl Strategy<Value = DistanceItem> {
    (any::<u8>(), any::<u32>(), any::<u8>()).prop_map(|(beacon, distance_mm, flags)| DistanceItem {
        beacon,
        distance_mm,
        flags,
    })
}

pub(super) fn raw_distances() -> impl Strategy<Value = RawDistances> {
    (
        any::<u8>(),
        [
            distance_item(),
            distance_item(),
            distance_item(),
            distance_item(),
        ],
        timestamp(),
        any::<u16>(),
    )
        .prop_map(|(hedge, items, timestamp, since)| RawDistances {
            hedge,
            items,
            timestamp,
            since_emission_ms: since,
        })
}

pub(super) fn packet() -> impl Strategy<Value = Packet> {
    prop_oneof![
        position_cm().prop_map(Packet::PositionCm),
        position_mm().prop_map(Packet::PositionMm),
        position_mm_realtime().prop_map(Packet::PositionMmRealtime),
        vec(beacon_cm(), 0..=MAX_BEACONS_CM).prop_map(Packet::BeaconsCm),
        vec(beacon_mm(), 0..=MAX_BEACONS_MM).prop_map(Packet::BeaconsMm),
        raw_imu().prop_map(Packet::RawImu),
        fused_imu().prop_map(Packet::FusedImu),
        raw_distances().prop_map(Packet::RawDistances),
        (any::<u16>(), any::<i8>(), any::<u8>()).prop_map(|(battery_mv, rssi_dbm, address)| {
            Packet::Telemetry(Telemetry {
                battery_mv,
                rssi_dbm,
                address,
            })
        }),
        any::<[u8; 3]>().prop_map(|[address, quality_percent, geofence_alarm]| {
            Packet::Quality(Quality {
                address,
                quality_percent,
                geofence_alarm,
            })
        }),
    ]
}

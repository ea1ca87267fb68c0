//! The Marvelmind frame codec, sans-IO (docs: the team's marvelmind-protocol.md).
//!
//! A frame is `FF · type · code u16 · N u8 · N payload bytes · CRC u16`, little-endian, with a
//! CRC-16/MODBUS over everything before the CRC. [`encode`] writes one [`Packet`] as one frame;
//! the [`Decoder`] is a state machine fed arbitrary chunks of a byte stream that hands back the
//! frames it finds, whatever the chunking, and resynchronises after damage by moving one byte past
//! a rejected candidate (never by dropping the length a damaged header claims), so a corrupted or
//! truncated frame loses only itself.

use std::collections::BTreeMap;

use serde::Serialize;
use thiserror::Error;

use super::packet::{
    BeaconCm, BeaconMm, DistanceItem, FRAME_DESTINATION, FRAME_TYPE_STREAMING,
    FRAME_TYPE_USER_DATA, FusedImu, Packet, PositionCm, PositionMm, PositionMmRealtime, Quality,
    RawDistances, RawImu, Telemetry, Timestamp, code,
};

/// Bytes before the payload: destination, type, code (2), N.
pub const HEADER_LEN: usize = 5;
/// Bytes of the CRC after the payload.
pub const CRC_LEN: usize = 2;
/// Bytes of a frame besides its payload.
pub const FRAME_OVERHEAD: usize = HEADER_LEN + CRC_LEN;
/// The largest payload the one-byte N can announce.
pub const MAX_PAYLOAD_LEN: usize = u8::MAX as usize;
/// The longest frame.
pub const MAX_FRAME_LEN: usize = FRAME_OVERHEAD + MAX_PAYLOAD_LEN;
/// Codes of the "device writes data to the user" frames (type `4A`), skipped whole.
pub const USER_DATA_CODES: std::ops::RangeInclusive<u16> = 0x0200..=0x02FF;

/// Header offsets.
const TYPE_AT: usize = 1;
const CODE_AT: usize = 2;
const PAYLOAD_LEN_AT: usize = 4;

/// CRC-16/MODBUS: the reflected polynomial of x¹⁶ + x¹⁵ + x² + 1.
const CRC16_MODBUS_POLY_REFLECTED: u16 = 0xA001;
/// CRC-16/MODBUS initial register.
const CRC16_MODBUS_INIT: u16 = 0xFFFF;
/// Bytes the CRC takes per step of its sliced loop.
const CRC_SLICE_LEN: usize = 8;
/// `CRC16_MODBUS_TABLES[0][i]`: the register after byte `i` entered a zero register;
/// `[k][i]`: after byte `i` and then `k` zero bytes — so eight bytes are eight independent look-ups
/// (slicing-by-8) instead of a chain of eight.
const CRC16_MODBUS_TABLES: [[u16; 256]; CRC_SLICE_LEN] = crc16_modbus_tables();

const fn crc16_modbus_tables() -> [[u16; 256]; CRC_SLICE_LEN] {
    let mut tables = [[0u16; 256]; CRC_SLICE_LEN];
    let mut byte = 0;
    while byte < 256 {
        let mut crc = byte as u16;
        let mut bit = 0;
        while bit < u8::BITS {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ CRC16_MODBUS_POLY_REFLECTED
            } else {
                crc >> 1
            };
            bit += 1;
        }
        tables[0][byte] = crc;
        byte += 1;
    }
    let mut k = 1;
    while k < CRC_SLICE_LEN {
        let mut byte = 0;
        while byte < 256 {
            let previous = tables[k - 1][byte];
            tables[k][byte] = (previous >> u8::BITS) ^ tables[0][(previous & 0x00FF) as usize];
            byte += 1;
        }
        k += 1;
    }
    tables
}

/// CRC-16/MODBUS (reflected polynomial 0xA001, init 0xFFFF, no final xor) of `bytes`. A frame
/// carries it low byte first, so the CRC of a whole frame is 0.
pub fn crc16_modbus(bytes: &[u8]) -> u16 {
    let [t0, t1, t2, t3, t4, t5, t6, t7] = &CRC16_MODBUS_TABLES;
    let (slices, tail) = bytes.as_chunks::<CRC_SLICE_LEN>();
    let crc = slices.iter().fold(CRC16_MODBUS_INIT, |crc, s| {
        let [lo, hi] = crc.to_le_bytes();
        t7[usize::from(s[0] ^ lo)]
            ^ t6[usize::from(s[1] ^ hi)]
            ^ t5[usize::from(s[2])]
            ^ t4[usize::from(s[3])]
            ^ t3[usize::from(s[4])]
            ^ t2[usize::from(s[5])]
            ^ t1[usize::from(s[6])]
            ^ t0[usize::from(s[7])]
    });
    crc16_modbus_bytewise(crc, tail)
}

/// The CRC register after `bytes`, one look-up per byte: the tail of [`crc16_modbus`] and the
/// oracle of its sliced loop.
fn crc16_modbus_bytewise(crc: u16, bytes: &[u8]) -> u16 {
    let table = &CRC16_MODBUS_TABLES[0];
    bytes.iter().fold(crc, |crc, &byte| {
        let [lo, _] = crc.to_le_bytes();
        (crc >> u8::BITS) ^ table[usize::from(lo ^ byte)]
    })
}

/// Payload offsets and lengths, as in the protocol table.
mod layout {
    pub mod position_cm {
        pub const TIMESTAMP: usize = 0;
        pub const X: usize = 4;
        pub const Y: usize = 6;
        pub const Z: usize = 8;
        pub const FLAGS: usize = 10;
        pub const ADDRESS: usize = 11;
        pub const ORIENTATION: usize = 12;
        pub const SINCE_EMISSION: usize = 14;
        pub const LEN: usize = 16;
    }
    pub mod position_mm {
        pub const TIMESTAMP: usize = 0;
        pub const X: usize = 4;
        pub const Y: usize = 8;
        pub const Z: usize = 12;
        pub const FLAGS: usize = 16;
        pub const ADDRESS: usize = 17;
        pub const ORIENTATION: usize = 18;
        pub const SINCE_EMISSION: usize = 20;
        /// The base size; sub-records may follow.
        pub const LEN: usize = 22;
    }
    pub mod position_mm_realtime {
        pub const UNIX_MS: usize = 0;
        pub const X: usize = 8;
        pub const Y: usize = 12;
        pub const Z: usize = 16;
        pub const FLAGS: usize = 20;
        pub const ADDRESS: usize = 21;
        pub const ORIENTATION: usize = 22;
        pub const SINCE_EMISSION: usize = 24;
        /// The base size; sub-records may follow.
        pub const LEN: usize = 26;
    }
    /// Both beacon packets: a count, then that many records.
    pub mod beacons {
        pub const COUNT: usize = 0;
        pub const RECORDS: usize = 1;
    }
    pub mod beacon_cm {
        pub const ADDRESS: usize = 0;
        pub const X: usize = 1;
        pub const Y: usize = 3;
        pub const Z: usize = 5;
        pub const RESERVED: usize = 7;
        pub const LEN: usize = 8;
    }
    pub mod beacon_mm {
        pub const ADDRESS: usize = 0;
        pub const X: usize = 1;
        pub const Y: usize = 5;
        pub const Z: usize = 9;
        pub const FLAGS: usize = 13;
        pub const LEN: usize = 14;
    }
    /// 0x0003 (hedge u32 ms) and 0x0083 (Unix i64 ms): the same up to the timestamp.
    pub mod raw_imu {
        pub const ACCEL: usize = 0;
        pub const GYRO: usize = 6;
        pub const COMPASS: usize = 12;
        pub const ADDRESS: usize = 18;
        pub const TIMESTAMP: usize = 24;
        pub const FLAGS_AFTER_HEDGE_MS: usize = 28;
        pub const LEN_HEDGE_MS: usize = 32;
        pub const FLAGS_AFTER_UNIX_MS: usize = 32;
        pub const LEN_UNIX_MS: usize = 36;
    }
    /// 0x0005 (hedge u32 ms) and 0x0085 (Unix i64 ms): the same up to the timestamp.
    pub mod fused_imu {
        pub const X: usize = 0;
        pub const Y: usize = 4;
        pub const Z: usize = 8;
        pub const QUATERNION: usize = 12;
        pub const VELOCITY: usize = 20;
        pub const ACCEL: usize = 26;
        pub const ADDRESS: usize = 32;
        pub const TIMESTAMP: usize = 34;
        pub const FLAGS_AFTER_HEDGE_MS: usize = 38;
        pub const LEN_HEDGE_MS: usize = 42;
        pub const FLAGS_AFTER_UNIX_MS: usize = 42;
        pub const LEN_UNIX_MS: usize = 46;
    }
    /// 0x0004 (hedge u32) and 0x0084 (Unix i64 ms): the same up to the timestamp.
    pub mod raw_distances {
        pub const HEDGE: usize = 0;
        pub const ITEMS: usize = 1;
        pub const ITEM_LEN: usize = 6;
        pub const ITEM_BEACON: usize = 0;
        pub const ITEM_DISTANCE: usize = 1;
        pub const ITEM_FLAGS: usize = 5;
        pub const TIMESTAMP: usize = 25;
        pub const SINCE_EMISSION_AFTER_HEDGE_MS: usize = 29;
        pub const LEN_HEDGE_MS: usize = 32;
        pub const SINCE_EMISSION_AFTER_UNIX_MS: usize = 33;
        pub const LEN_UNIX_MS: usize = 36;
    }
    pub mod telemetry {
        pub const BATTERY: usize = 0;
        pub const RSSI: usize = 2;
        pub const ADDRESS: usize = 3;
        pub const LEN: usize = 16;
    }
    pub mod quality {
        pub const ADDRESS: usize = 0;
        pub const QUALITY: usize = 1;
        pub const GEOFENCE: usize = 2;
        pub const LEN: usize = 16;
    }
}

use layout::{
    beacon_cm, beacon_mm, beacons, fused_imu, position_cm, position_mm, position_mm_realtime,
    quality, raw_distances, raw_imu, telemetry,
};

/// The most beacons a 0x0002 frame holds (1 + 8n ≤ 255).
pub const MAX_BEACONS_CM: usize = (MAX_PAYLOAD_LEN - beacons::RECORDS) / beacon_cm::LEN;
/// The most beacons a 0x0012 frame holds (1 + 14n ≤ 255).
pub const MAX_BEACONS_MM: usize = (MAX_PAYLOAD_LEN - beacons::RECORDS) / beacon_mm::LEN;

/// A packet that does not fit a frame: its payload would pass the 255 bytes N can announce.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error(
        "{count} beacons do not fit a frame of code {code:#06x}: the payload would be {payload_len} bytes, at most {MAX_PAYLOAD_LEN} fit ({max_count} beacons)"
    )]
    TooManyBeacons {
        code: u16,
        count: usize,
        max_count: usize,
        payload_len: usize,
    },
    #[error(
        "{trailing_len} trailing bytes do not fit a frame of code {code:#06x}: the payload would be {payload_len} bytes, at most {MAX_PAYLOAD_LEN} fit ({max_trailing_len} trailing bytes)"
    )]
    TrailingTooLong {
        code: u16,
        trailing_len: usize,
        max_trailing_len: usize,
        payload_len: usize,
    },
}

/// Writes `packet` as one whole frame at the end of `out`: header, payload at the offsets of the
/// protocol table (reserved bytes 0), CRC. The code follows the variant and, for the IMU and
/// distance packets, the family of its [`Timestamp`]. On error `out` is left as it was.
pub fn encode(packet: &Packet, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let payload_len = checked_payload_len(packet)?;
    let frame_start = out.len();
    out.reserve(FRAME_OVERHEAD + usize::from(payload_len));
    out.push(FRAME_DESTINATION);
    out.push(FRAME_TYPE_STREAMING);
    out.extend_from_slice(&packet.code().to_le_bytes());
    out.push(payload_len);
    put_payload(packet, out);
    let crc = crc16_modbus(out.get(frame_start..).unwrap_or_default());
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(())
}

/// N of `packet`'s frame, or why it does not fit a byte.
fn checked_payload_len(packet: &Packet) -> Result<u8, EncodeError> {
    let code = packet.code();
    Ok(match packet {
        Packet::PositionCm(_) => const { fixed_payload_len(position_cm::LEN) },
        Packet::PositionMm(p) => with_trailing(code, position_mm::LEN, p.trailing.len())?,
        Packet::PositionMmRealtime(p) => {
            with_trailing(code, position_mm_realtime::LEN, p.trailing.len())?
        }
        Packet::BeaconsCm(list) => with_records(code, beacon_cm::LEN, list.len())?,
        Packet::BeaconsMm(list) => with_records(code, beacon_mm::LEN, list.len())?,
        Packet::RawImu(p) => by_family(
            p.timestamp,
            const { fixed_payload_len(raw_imu::LEN_HEDGE_MS) },
            const { fixed_payload_len(raw_imu::LEN_UNIX_MS) },
        ),
        Packet::FusedImu(p) => by_family(
            p.timestamp,
            const { fixed_payload_len(fused_imu::LEN_HEDGE_MS) },
            const { fixed_payload_len(fused_imu::LEN_UNIX_MS) },
        ),
        Packet::RawDistances(p) => by_family(
            p.timestamp,
            const { fixed_payload_len(raw_distances::LEN_HEDGE_MS) },
            const { fixed_payload_len(raw_distances::LEN_UNIX_MS) },
        ),
        Packet::Telemetry(_) => const { fixed_payload_len(telemetry::LEN) },
        Packet::Quality(_) => const { fixed_payload_len(quality::LEN) },
    })
}

/// N of a fixed-size payload, checked when compiling.
const fn fixed_payload_len(len: usize) -> u8 {
    assert!(len <= MAX_PAYLOAD_LEN, "a fixed payload does not fit N");
    len as u8
}

fn with_trailing(code: u16, base_len: usize, trailing_len: usize) -> Result<u8, EncodeError> {
    let payload_len = base_len + trailing_len;
    u8::try_from(payload_len).map_err(|_| EncodeError::TrailingTooLong {
        code,
        trailing_len,
        max_trailing_len: MAX_PAYLOAD_LEN - base_len,
        payload_len,
    })
}

fn with_records(code: u16, record_len: usize, count: usize) -> Result<u8, EncodeError> {
    let payload_len = beacons::RECORDS + record_len * count;
    u8::try_from(payload_len).map_err(|_| EncodeError::TooManyBeacons {
        code,
        count,
        max_count: (MAX_PAYLOAD_LEN - beacons::RECORDS) / record_len,
        payload_len,
    })
}

/// The beacon count byte; `checked_payload_len` bounded the count far below 256 before.
fn count_byte(count: usize) -> u8 {
    u8::try_from(count).unwrap_or(u8::MAX)
}

fn by_family<T>(timestamp: Timestamp, hedge_ms: T, unix_ms: T) -> T {
    match timestamp {
        Timestamp::HedgeMs(_) => hedge_ms,
        Timestamp::UnixMs(_) => unix_ms,
    }
}

/// A payload under construction: zeroed, then written at the offsets of the table.
struct Fields<'a>(&'a mut [u8]);

impl Fields<'_> {
    fn put<const K: usize>(&mut self, at: usize, bytes: [u8; K]) {
        self.0[at..at + K].copy_from_slice(&bytes);
    }
    fn put_i16s<const K: usize>(&mut self, at: usize, values: [i16; K]) {
        for (i, value) in values.into_iter().enumerate() {
            self.put(at + 2 * i, value.to_le_bytes());
        }
    }
    fn put_timestamp(&mut self, at: usize, timestamp: Timestamp) {
        match timestamp {
            Timestamp::HedgeMs(ms) => self.put(at, ms.to_le_bytes()),
            Timestamp::UnixMs(ms) => self.put(at, ms.to_le_bytes()),
        }
    }
}

/// Appends `len` zeroes to `out` and hands them out to be written.
fn zeroed(out: &mut Vec<u8>, len: usize) -> Fields<'_> {
    let start = out.len();
    out.resize(start + len, 0);
    Fields(&mut out[start..])
}

fn put_payload(packet: &Packet, out: &mut Vec<u8>) {
    match packet {
        Packet::PositionCm(p) => {
            use position_cm::*;
            let mut f = zeroed(out, LEN);
            f.put(TIMESTAMP, p.timestamp.to_le_bytes());
            f.put(X, p.x_cm.to_le_bytes());
            f.put(Y, p.y_cm.to_le_bytes());
            f.put(Z, p.z_cm.to_le_bytes());
            f.put(FLAGS, [p.flags]);
            f.put(ADDRESS, [p.address]);
            f.put(ORIENTATION, p.orientation.to_le_bytes());
            f.put(SINCE_EMISSION, p.since_emission_ms.to_le_bytes());
        }
        Packet::PositionMm(p) => {
            use position_mm::*;
            let mut f = zeroed(out, LEN);
            f.put(TIMESTAMP, p.timestamp.to_le_bytes());
            f.put(X, p.x_mm.to_le_bytes());
            f.put(Y, p.y_mm.to_le_bytes());
            f.put(Z, p.z_mm.to_le_bytes());
            f.put(FLAGS, [p.flags]);
            f.put(ADDRESS, [p.address]);
            f.put(ORIENTATION, p.orientation.to_le_bytes());
            f.put(SINCE_EMISSION, p.since_emission_ms.to_le_bytes());
            out.extend_from_slice(&p.trailing);
        }
        Packet::PositionMmRealtime(p) => {
            use position_mm_realtime::*;
            let mut f = zeroed(out, LEN);
            f.put(UNIX_MS, p.unix_ms.to_le_bytes());
            f.put(X, p.x_mm.to_le_bytes());
            f.put(Y, p.y_mm.to_le_bytes());
            f.put(Z, p.z_mm.to_le_bytes());
            f.put(FLAGS, [p.flags]);
            f.put(ADDRESS, [p.address]);
            f.put(ORIENTATION, p.orientation.to_le_bytes());
            f.put(SINCE_EMISSION, p.since_emission_ms.to_le_bytes());
            out.extend_from_slice(&p.trailing);
        }
        Packet::BeaconsCm(list) => {
            out.push(count_byte(list.len()));
            for b in list {
                use beacon_cm::*;
                let mut f = zeroed(out, LEN);
                f.put(ADDRESS, [b.address]);
                f.put(X, b.x_cm.to_le_bytes());
                f.put(Y, b.y_cm.to_le_bytes());
                f.put(Z, b.z_cm.to_le_bytes());
                f.put(RESERVED, [b.reserved]);
            }
        }
        Packet::BeaconsMm(list) => {
            out.push(count_byte(list.len()));
            for b in list {
                use beacon_mm::*;
                let mut f = zeroed(out, LEN);
                f.put(ADDRESS, [b.address]);
                f.put(X, b.x_mm.to_le_bytes());
                f.put(Y, b.y_mm.to_le_bytes());
                f.put(Z, b.z_mm.to_le_bytes());
                f.put(FLAGS, [b.flags]);
            }
        }
        Packet::RawImu(p) => {
            use raw_imu::*;
            let (len, flags_at) = by_family(
                p.timestamp,
                (LEN_HEDGE_MS, FLAGS_AFTER_HEDGE_MS),
                (LEN_UNIX_MS, FLAGS_AFTER_UNIX_MS),
            );
            let mut f = zeroed(out, len);
            f.put_i16s(ACCEL, p.accel);
            f.put_i16s(GYRO, p.gyro);
            f.put_i16s(COMPASS, p.compass);
            f.put(ADDRESS, [p.address]);
            f.put_timestamp(TIMESTAMP, p.timestamp);
            f.put(flags_at, [p.flags]);
        }
        Packet::FusedImu(p) => {
            use fused_imu::*;
            let (len, flags_at) = by_family(
                p.timestamp,
                (LEN_HEDGE_MS, FLAGS_AFTER_HEDGE_MS),
                (LEN_UNIX_MS, FLAGS_AFTER_UNIX_MS),
            );
            let mut f = zeroed(out, len);
            f.put(X, p.x_mm.to_le_bytes());
            f.put(Y, p.y_mm.to_le_bytes());
            f.put(Z, p.z_mm.to_le_bytes());
            f.put_i16s(QUATERNION, p.quaternion);
            f.put_i16s(VELOCITY, p.velocity_mm_per_s);
            f.put_i16s(ACCEL, p.accel_mm_per_s2);
            f.put(ADDRESS, [p.address]);
            f.put_timestamp(TIMESTAMP, p.timestamp);
            f.put(flags_at, [p.flags]);
        }
        Packet::RawDistances(p) => {
            use raw_distances::*;
            let (len, since_at) = by_family(
                p.timestamp,
                (LEN_HEDGE_MS, SINCE_EMISSION_AFTER_HEDGE_MS),
                (LEN_UNIX_MS, SINCE_EMISSION_AFTER_UNIX_MS),
            );
            let mut f = zeroed(out, len);
            f.put(HEDGE, [p.hedge]);
            for (i, item) in p.items.iter().enumerate() {
                let at = ITEMS + i * ITEM_LEN;
                f.put(at + ITEM_BEACON, [item.beacon]);
                f.put(at + ITEM_DISTANCE, item.distance_mm.to_le_bytes());
                f.put(at + ITEM_FLAGS, [item.flags]);
            }
            f.put_timestamp(TIMESTAMP, p.timestamp);
            f.put(since_at, p.since_emission_ms.to_le_bytes());
        }
        Packet::Telemetry(p) => {
            use telemetry::*;
            let mut f = zeroed(out, LEN);
            f.put(BATTERY, p.battery_mv.to_le_bytes());
            f.put(RSSI, p.rssi_dbm.to_le_bytes());
            f.put(ADDRESS, [p.address]);
        }
        Packet::Quality(p) => {
            use quality::*;
            let mut f = zeroed(out, LEN);
            f.put(ADDRESS, [p.address]);
            f.put(QUALITY, [p.quality_percent]);
            f.put(GEOFENCE, [p.geofence_alarm]);
        }
    }
}

/// What N may be for a code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PayloadLenRule {
    Exact(usize),
    /// The base size, then sub-records kept as trailing bytes.
    AtLeast(usize),
    /// A count byte, then that many records of this length.
    Records(usize),
    /// User data: any N.
    Any,
}

/// The rule for N of a streaming code, `None` for a code outside the table.
fn streaming_payload_len_rule(code: u16) -> Option<PayloadLenRule> {
    use PayloadLenRule::{AtLeast, Exact, Records};
    Some(match code {
        code::POSITION_CM => Exact(position_cm::LEN),
        code::POSITION_MM => AtLeast(position_mm::LEN),
        code::POSITION_MM_REALTIME => AtLeast(position_mm_realtime::LEN),
        code::BEACONS_CM => Records(beacon_cm::LEN),
        code::BEACONS_MM => Records(beacon_mm::LEN),
        code::RAW_IMU => Exact(raw_imu::LEN_HEDGE_MS),
        code::RAW_IMU_REALTIME => Exact(raw_imu::LEN_UNIX_MS),
        code::FUSED_IMU => Exact(fused_imu::LEN_HEDGE_MS),
        code::FUSED_IMU_REALTIME => Exact(fused_imu::LEN_UNIX_MS),
        code::RAW_DISTANCES => Exact(raw_distances::LEN_HEDGE_MS),
        code::RAW_DISTANCES_REALTIME => Exact(raw_distances::LEN_UNIX_MS),
        code::TELEMETRY => Exact(telemetry::LEN),
        code::QUALITY => Exact(quality::LEN),
        _ => return None,
    })
}

/// What the bytes at a candidate `FF` are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Verdict {
    /// Not decided before more bytes arrive.
    NeedMore,
    /// The type byte is neither `47` nor `4A`.
    NotAHeader,
    UnknownCode,
    BadLength,
    BadCrc,
    /// A whole user-data frame with a valid CRC.
    UserData {
        frame_len: usize,
    },
    /// A whole streaming frame of a known code, N as the table says, valid CRC.
    Streaming {
        code: u16,
        frame_len: usize,
    },
}

/// Judges the candidate frame at the start of `bytes` (whose first byte is `FF`) from as few bytes
/// as decide it: the verdict depends only on those bytes, never on how they were chunked.
fn examine(bytes: &[u8]) -> Verdict {
    let Some(&frame_type) = bytes.get(TYPE_AT) else {
        return Verdict::NeedMore;
    };
    if frame_type != FRAME_TYPE_STREAMING && frame_type != FRAME_TYPE_USER_DATA {
        return Verdict::NotAHeader;
    }
    let Some(header) = bytes.first_chunk::<HEADER_LEN>() else {
        return Verdict::NeedMore;
    };
    let code = u16::from_le_bytes([header[CODE_AT], header[CODE_AT + 1]]);
    let payload_len = usize::from(header[PAYLOAD_LEN_AT]);
    let rule = if frame_type == FRAME_TYPE_STREAMING {
        streaming_payload_len_rule(code)
    } else {
        USER_DATA_CODES
            .contains(&code)
            .then_some(PayloadLenRule::Any)
    };
    let length_fits = match rule {
        None => return Verdict::UnknownCode,
        Some(PayloadLenRule::Exact(len)) => payload_len == len,
        Some(PayloadLenRule::AtLeast(len)) => payload_len >= len,
        Some(PayloadLenRule::Any) => true,
        Some(PayloadLenRule::Records(record_len)) => {
            let records_len = payload_len.checked_sub(beacons::RECORDS);
            if records_len.is_none_or(|len| !len.is_multiple_of(record_len)) {
                return Verdict::BadLength;
            }
            let Some(&count) = bytes.get(HEADER_LEN + beacons::COUNT) else {
                return Verdict::NeedMore;
            };
            payload_len == beacons::RECORDS + usize::from(count) * record_len
        }
    };
    if !length_fits {
        return Verdict::BadLength;
    }
    let frame_len = FRAME_OVERHEAD + payload_len;
    let Some(frame) = bytes.get(..frame_len) else {
        return Verdict::NeedMore;
    };
    let Some((covered, stored)) = frame.split_last_chunk::<CRC_LEN>() else {
        return Verdict::NeedMore;
    };
    if crc16_modbus(covered) != u16::from_le_bytes(*stored) {
        return Verdict::BadCrc;
    }
    if frame_type == FRAME_TYPE_USER_DATA {
        Verdict::UserData { frame_len }
    } else {
        Verdict::Streaming { code, frame_len }
    }
}

/// A received payload of exactly `N` bytes, read at the offsets of the table.
struct Payload<'a, const N: usize>(&'a [u8; N]);

impl<const N: usize> Payload<'_, N> {
    fn bytes<const K: usize>(&self, at: usize) -> [u8; K] {
        std::array::from_fn(|i| self.0[at + i])
    }
    fn u8(&self, at: usize) -> u8 {
        self.0[at]
    }
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes(self.bytes(at))
    }
    fn i16(&self, at: usize) -> i16 {
        i16::from_le_bytes(self.bytes(at))
    }
    fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.bytes(at))
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.bytes(at))
    }
    fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.bytes(at))
    }
    fn i16s<const K: usize>(&self, at: usize) -> [i16; K] {
        std::array::from_fn(|i| self.i16(at + 2 * i))
    }
}

/// The first `N` bytes of `payload`, `None` when it is shorter.
fn payload<const N: usize>(payload: &[u8]) -> Option<Payload<'_, N>> {
    payload.first_chunk::<N>().map(Payload)
}

/// Reads the payload of a streaming frame whose N the table accepted.
fn parse_payload(code: u16, bytes: &[u8]) -> Option<Packet> {
    Some(match code {
        code::POSITION_CM => {
            use position_cm::*;
            let p = payload::<LEN>(bytes)?;
            Packet::PositionCm(PositionCm {
                timestamp: p.u32(TIMESTAMP),
                x_cm: p.i16(X),
                y_cm: p.i16(Y),
                z_cm: p.i16(Z),
                flags: p.u8(FLAGS),
                address: p.u8(ADDRESS),
                orientation: p.u16(ORIENTATION),
                since_emission_ms: p.u16(SINCE_EMISSION),
            })
        }
        code::POSITION_MM => {
            use position_mm::*;
            let p = payload::<LEN>(bytes)?;
            Packet::PositionMm(PositionMm {
                timestamp: p.u32(TIMESTAMP),
                x_mm: p.i32(X),
                y_mm: p.i32(Y),
                z_mm: p.i32(Z),
                flags: p.u8(FLAGS),
                address: p.u8(ADDRESS),
                orientation: p.u16(ORIENTATION),
                since_emission_ms: p.u16(SINCE_EMISSION),
                trailing: bytes.get(LEN..)?.to_vec(),
            })
        }
        code::POSITION_MM_REALTIME => {
            use position_mm_realtime::*;
            let p = payload::<LEN>(bytes)?;
            Packet::PositionMmRealtime(PositionMmRealtime {
                unix_ms: p.i64(UNIX_MS),
                x_mm: p.i32(X),
                y_mm: p.i32(Y),
                z_mm: p.i32(Z),
                flags: p.u8(FLAGS),
                address: p.u8(ADDRESS),
                orientation: p.u16(ORIENTATION),
                since_emission_ms: p.u16(SINCE_EMISSION),
                trailing: bytes.get(LEN..)?.to_vec(),
            })
        }
        code::BEACONS_CM => Packet::BeaconsCm(
            records::<{ beacon_cm::LEN }>(bytes)?
                .map(|b| {
                    use beacon_cm::*;
                    BeaconCm {
                        address: b.u8(ADDRESS),
                        x_cm: b.i16(X),
                        y_cm: b.i16(Y),
                        z_cm: b.i16(Z),
                        reserved: b.u8(RESERVED),
                    }
                })
                .collect(),
        ),
        code::BEACONS_MM => Packet::BeaconsMm(
            records::<{ beacon_mm::LEN }>(bytes)?
                .map(|b| {
                    use beacon_mm::*;
                    BeaconMm {
                        address: b.u8(ADDRESS),
                        x_mm: b.i32(X),
                        y_mm: b.i32(Y),
                        z_mm: b.i32(Z),
                        flags: b.u8(FLAGS),
                    }
                })
                .collect(),
        ),
        code::RAW_IMU => {
            use raw_imu::*;
            let p = payload::<LEN_HEDGE_MS>(bytes)?;
            Packet::RawImu(raw_imu_from(
                &p,
                Timestamp::HedgeMs(p.u32(TIMESTAMP)),
                p.u8(FLAGS_AFTER_HEDGE_MS),
            ))
        }
        code::RAW_IMU_REALTIME => {
            use raw_imu::*;
            let p = payload::<LEN_UNIX_MS>(bytes)?;
            Packet::RawImu(raw_imu_from(
                &p,
                Timestamp::UnixMs(p.i64(TIMESTAMP)),
                p.u8(FLAGS_AFTER_UNIX_MS),
            ))
        }
        code::FUSED_IMU => {
            use fused_imu::*;
            let p = payload::<LEN_HEDGE_MS>(bytes)?;
            Packet::FusedImu(fused_imu_from(
                &p,
                Timestamp::HedgeMs(p.u32(TIMESTAMP)),
                p.u8(FLAGS_AFTER_HEDGE_MS),
            ))
        }
        code::FUSED_IMU_REALTIME => {
            use fused_imu::*;
            let p = payload::<LEN_UNIX_MS>(bytes)?;
            Packet::FusedImu(fused_imu_from(
                &p,
                Timestamp::UnixMs(p.i64(TIMESTAMP)),
                p.u8(FLAGS_AFTER_UNIX_MS),
            ))
        }
        code::RAW_DISTANCES => {
            use raw_distances::*;
            let p = payload::<LEN_HEDGE_MS>(bytes)?;
            Packet::RawDistances(raw_distances_from(
                &p,
                Timestamp::HedgeMs(p.u32(TIMESTAMP)),
                p.u16(SINCE_EMISSION_AFTER_HEDGE_MS),
            ))
        }
        code::RAW_DISTANCES_REALTIME => {
            use raw_distances::*;
            let p = payload::<LEN_UNIX_MS>(bytes)?;
            Packet::RawDistances(raw_distances_from(
                &p,
                Timestamp::UnixMs(p.i64(TIMESTAMP)),
                p.u16(SINCE_EMISSION_AFTER_UNIX_MS),
            ))
        }
        code::TELEMETRY => {
            use telemetry::*;
            let p = payload::<LEN>(bytes)?;
            Packet::Telemetry(Telemetry {
                battery_mv: p.u16(BATTERY),
                rssi_dbm: i8::from_le_bytes(p.bytes(RSSI)),
                address: p.u8(ADDRESS),
            })
        }
        code::QUALITY => {
            use quality::*;
            let p = payload::<LEN>(bytes)?;
            Packet::Quality(Quality {
                address: p.u8(ADDRESS),
                quality_percent: p.u8(QUALITY),
                geofence_alarm: p.u8(GEOFENCE),
            })
        }
        _ => return None,
    })
}

/// The records after the count byte of a beacons payload, `None` unless the count matches N.
fn records<const N: usize>(bytes: &[u8]) -> Option<impl Iterator<Item = Payload<'_, N>>> {
    let count = usize::from(*bytes.get(beacons::COUNT)?);
    let (records, rest) = bytes.get(beacons::RECORDS..)?.as_chunks::<N>();
    (records.len() == count && rest.is_empty()).then(|| records.iter().map(Payload))
}

fn raw_imu_from<const N: usize>(p: &Payload<'_, N>, timestamp: Timestamp, flags: u8) -> RawImu {
    use raw_imu::*;
    RawImu {
        accel: p.i16s(ACCEL),
        gyro: p.i16s(GYRO),
        compass: p.i16s(COMPASS),
        address: p.u8(ADDRESS),
        timestamp,
        flags,
    }
}

fn fused_imu_from<const N: usize>(p: &Payload<'_, N>, timestamp: Timestamp, flags: u8) -> FusedImu {
    use fused_imu::*;
    FusedImu {
        x_mm: p.i32(X),
        y_mm: p.i32(Y),
        z_mm: p.i32(Z),
        quaternion: p.i16s(QUATERNION),
        velocity_mm_per_s: p.i16s(VELOCITY),
        accel_mm_per_s2: p.i16s(ACCEL),
        address: p.u8(ADDRESS),
        timestamp,
        flags,
    }
}

fn raw_distances_from<const N: usize>(
    p: &Payload<'_, N>,
    timestamp: Timestamp,
    since_emission_ms: u16,
) -> RawDistances {
    use raw_distances::*;
    RawDistances {
        hedge: p.u8(HEDGE),
        items: std::array::from_fn(|i| {
            let at = ITEMS + i * ITEM_LEN;
            DistanceItem {
                beacon: p.u8(at + ITEM_BEACON),
                distance_mm: p.u32(at + ITEM_DISTANCE),
                flags: p.u8(at + ITEM_FLAGS),
            }
        }),
        timestamp,
        since_emission_ms,
    }
}

/// One decoded frame and where it was in the stream.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Decoded {
    pub packet: Packet,
    /// Byte offset of the frame's `FF` from the start of the stream.
    pub stream_offset: u64,
    /// Bytes of the whole frame, header to CRC.
    pub frame_len: usize,
}

/// What the decoder has seen so far. Every byte pushed is, once drained, in exactly one of: a
/// decoded frame, a user-data frame (`user_data_bytes`), `bytes_skipped`, or still buffered.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Decoded frames by code, sorted by code.
    pub frames_by_code: BTreeMap<u16, u64>,
    /// Candidates whose header and N were right but whose CRC was not.
    pub crc_failures: u64,
    /// Bytes that belonged to no frame (garbage, damaged frames, a truncated tail).
    pub bytes_skipped: u64,
    /// Candidates with a frame type `47`/`4A` whose code is not in the table (once per candidate).
    pub unknown_codes: u64,
    /// Valid user-data (`4A`) frames, skipped whole.
    pub user_data_frames: u64,
    /// Bytes of those user-data frames.
    pub user_data_bytes: u64,
    /// Candidates of a known code whose N the table does not allow.
    pub bad_lengths: u64,
}

impl Counters {
    /// Decoded frames of every code.
    pub fn frames(&self) -> u64 {
        self.frames_by_code.values().sum()
    }
}

/// The sans-IO Marvelmind stream decoder: [`push`](Decoder::push) bytes as they arrive, then take
/// [`next_frame`](Decoder::next_frame) until it returns `None`. After that at most
/// `MAX_FRAME_LEN - 1` bytes stay buffered (an incomplete candidate frame).
#[derive(Clone, Debug, Default)]
pub struct Decoder {
    /// Bytes received and not yet consumed start at `buf[start]`.
    buf: Vec<u8>,
    start: usize,
    /// Stream offset of `buf[0]`.
    buf_stream_offset: u64,
    /// No more bytes will come: an incomplete candidate is rejected rather than waited for.
    is_stream_ended: bool,
    counters: Counters,
}

impl Decoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends the next bytes of the stream, of any chunk size.
    pub fn push(&mut self, bytes: &[u8]) {
        self.compact();
        self.buf.extend_from_slice(bytes);
        self.is_stream_ended = false;
    }

    /// The stream has ended: the next calls of [`next_frame`](Decoder::next_frame) resolve the
    /// buffered tail instead of waiting (a frame inside it is still found; an incomplete candidate
    /// is moved past and counted as skipped bytes), so draining leaves nothing buffered. A later
    /// [`push`](Decoder::push) starts waiting for incomplete frames again; what was resolved
    /// stays resolved.
    pub fn finish(&mut self) {
        self.is_stream_ended = true;
    }

    /// The next decoded frame, or `None` when the buffered bytes decide no more (push more, or
    /// [`finish`](Decoder::finish)).
    pub fn next_frame(&mut self) -> Option<Decoded> {
        loop {
            let pending = self.buf.get(self.start..).unwrap_or_default();
            let Some(garbage_len) = pending.iter().position(|&b| b == FRAME_DESTINATION) else {
                self.skip(pending.len());
                return None;
            };
            self.skip(garbage_len);
            let candidate = self.buf.get(self.start..).unwrap_or_default();
            match examine(candidate) {
                Verdict::NeedMore if !self.is_stream_ended => return None,
                Verdict::NeedMore | Verdict::NotAHeader => self.skip(1),
                Verdict::UnknownCode => {
                    self.counters.unknown_codes += 1;
                    self.skip(1);
                }
                Verdict::BadLength => {
                    self.counters.bad_lengths += 1;
                    self.skip(1);
                }
                Verdict::BadCrc => {
                    self.counters.crc_failures += 1;
                    self.skip(1);
                }
                Verdict::UserData { frame_len } => {
                    self.counters.user_data_frames += 1;
                    self.counters.user_data_bytes += frame_len as u64;
                    self.start += frame_len;
                }
                Verdict::Streaming { code, frame_len } => {
                    let payload = candidate.get(HEADER_LEN..frame_len - CRC_LEN);
                    let Some(packet) = payload.and_then(|p| parse_payload(code, p)) else {
                        // The table accepted N, so every payload parses; counted, never trusted.
                        self.counters.bad_lengths += 1;
                        self.skip(1);
                        continue;
                    };
                    let stream_offset = self.stream_offset();
                    *self.counters.frames_by_code.entry(code).or_default() += 1;
                    self.start += frame_len;
                    return Some(Decoded {
                        packet,
                        stream_offset,
                        frame_len,
                    });
                }
            }
        }
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Bytes pushed and not yet decided.
    pub fn buffered_len(&self) -> usize {
        self.buf.len() - self.start
    }

    /// Stream offset of the next undecided byte.
    pub fn stream_offset(&self) -> u64 {
        self.buf_stream_offset + self.start as u64
    }

    fn skip(&mut self, len: usize) {
        self.start += len;
        self.counters.bytes_skipped += len as u64;
    }

    /// Drops the consumed bytes, keeping the buffer as small as the undecided bytes.
    fn compact(&mut self) {
        if self.start > 0 {
            self.buf_stream_offset += self.start as u64;
            self.buf.drain(..self.start);
            self.start = 0;
        }
    }
}

/// Decodes a whole stream: every frame, and the counters after the end.
pub fn decode_all(bytes: &[u8]) -> (Vec<Decoded>, Counters) {
    let mut decoder = Decoder::new();
    decoder.push(bytes);
    decoder.finish();
    let frames = std::iter::from_fn(|| decoder.next_frame()).collect();
    (frames, decoder.counters)
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::ultrasonic::packet::{orientation, position_flag};
    use proptest::collection::vec;
    use proptest::prelude::*;

    /// The first frame of the real capture (tests/data/marvelmind/hedge-stream-2016.bin): 0x0001,
    /// ts 0x15A6 ticks, (7, -16, 156) cm, no flags, hedge 0, orientation 0, 0 ms.
    const CAPTURE_FIRST_FRAME: &[u8] = &[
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
    const POSITION_CM_FRAME: &[u8] = &[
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
    const POSITION_MM_FRAME: &[u8] = &[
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
    const POSITION_MM_SPEED_FRAME: &[u8] = &[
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
    const POSITION_MM_REALTIME_FRAME: &[u8] = &[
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
    const BEACONS_CM_FRAME: &[u8] = &[
        0xFF, 0x47, 0x02, 0x00, 0x11, // FF 47, code 0x0002, N = 17
        0x02, // 0: n
        0x02, 0x64, 0x00, 0x38, 0xFF, 0x96, 0x00,
        0x00, // 1: beacon 2: address, X/Y/Z cm, reserved
        0x03, 0xCE, 0xFF, 0x90, 0x01, 0x97, 0x00,
        0x00, // 9: beacon 3: address, X/Y/Z cm, reserved
        0xAA, 0x7E, // CRC 0x7EAA
    ];
    /// 0x0012 with two beacons, the second without a location.
    const BEACONS_MM_FRAME: &[u8] = &[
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
    const RAW_IMU_FRAME: &[u8] = &[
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
    const RAW_IMU_REALTIME_FRAME: &[u8] = &[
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
    const RAW_DISTANCES_FRAME: &[u8] = &[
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
    const RAW_DISTANCES_REALTIME_FRAME: &[u8] = &[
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
    const FUSED_IMU_FRAME: &[u8] = &[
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
    const FUSED_IMU_REALTIME_FRAME: &[u8] = &[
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
    const TELEMETRY_FRAME: &[u8] = &[
        0xFF, 0x47, 0x06, 0x00, 0x10, // FF 47, code 0x0006, N = 16
        0x3C, 0x0F, // 0: battery mV
        0xC4, // 2: RSSI dBm
        0x09, // 3: address
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 4: reserved
        0xB8, 0xF6, // CRC 0xF6B8
    ];
    /// 0x0007: hedge 9, quality 87 %, geofence zone 2.
    const QUALITY_FRAME: &[u8] = &[
        0xFF, 0x47, 0x07, 0x00, 0x10, // FF 47, code 0x0007, N = 16
        0x09, // 0: address
        0x57, // 1: quality %
        0x02, // 2: geofence alarm
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, // 3: reserved
        0xD1, 0x78, // CRC 0x78D1
    ];
    /// A 0x4A frame (device writes data to the user), code 0x0280: skipped whole.
    const USER_DATA_FRAME: &[u8] = &[
        0xFF, 0x4A, 0x80, 0x02, 0x03, // FF 4A, code 0x0280, N = 3
        0x01, 0x02, 0x03, // 0: user data
        0x92, 0x2E, // CRC 0x2E92
    ];

    /// Every fixture of a streaming packet, with its code.
    const STREAMING_FIXTURES: &[(u16, &[u8])] = &[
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
    fn decode_one(frame: &[u8]) -> Packet {
        let (frames, counters) = decode_all(frame);
        assert_eq!(frames.len(), 1, "{counters:?}");
        assert_eq!(counters.bytes_skipped, 0);
        assert_eq!(frames[0].stream_offset, 0);
        assert_eq!(frames[0].frame_len, frame.len());
        frames.into_iter().next().unwrap().packet
    }

    fn encoded(packet: &Packet) -> Vec<u8> {
        let mut out = Vec::new();
        encode(packet, &mut out).unwrap();
        out
    }

    fn packets(frames: &[Decoded]) -> Vec<Packet> {
        frames.iter().map(|d| d.packet.clone()).collect()
    }

    /// Bitwise CRC-16/MODBUS, the oracle of the table-driven one.
    fn crc16_modbus_bitwise(bytes: &[u8]) -> u16 {
        let mut crc = CRC16_MODBUS_INIT;
        for &byte in bytes {
            crc ^= u16::from(byte);
            for _ in 0..u8::BITS {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ CRC16_MODBUS_POLY_REFLECTED
                } else {
                    crc >> 1
                };
            }
        }
        crc
    }

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16_modbus(b"123456789"), 0x4B37);
        assert_eq!(crc16_modbus_bitwise(b"123456789"), 0x4B37);
        assert_eq!(crc16_modbus(b""), CRC16_MODBUS_INIT);
    }

    #[test]
    fn crc_of_every_whole_fixture_frame_is_zero() {
        for (code, frame) in STREAMING_FIXTURES {
            assert_eq!(crc16_modbus(frame), 0, "{code:#06x}");
        }
        assert_eq!(crc16_modbus(USER_DATA_FRAME), 0);
    }

    #[test]
    fn every_fixture_decodes_to_its_code_and_encodes_back_to_its_bytes() {
        for &(code, frame) in STREAMING_FIXTURES {
            let packet = decode_one(frame);
            assert_eq!(packet.code(), code);
            // The fixtures' reserved bytes are 0, so the emitted frame is the fixture itself.
            assert_eq!(encoded(&packet), frame, "{code:#06x}");
        }
    }

    #[test]
    fn capture_first_frame_position_cm() {
        let packet = decode_one(CAPTURE_FIRST_FRAME);
        assert_eq!(
            packet,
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
    }

    #[test]
    fn position_cm_0x0001() {
        let Packet::PositionCm(p) = decode_one(POSITION_CM_FRAME) else {
            panic!("not a PositionCm");
        };
        assert_eq!(p.timestamp, 0x0001_2345);
        assert_eq!((p.x_cm, p.y_cm, p.z_cm), (1234, -567, 89));
        assert_eq!(p.flags, position_flag::TIMESTAMP_MS);
        assert_eq!(p.address, 7);
        assert_eq!(p.orientation, orientation::PAIR_CENTRE | 900);
        assert_eq!(p.since_emission_ms, 42);
    }

    #[test]
    fn position_mm_0x0011_at_base_size() {
        let Packet::PositionMm(p) = decode_one(POSITION_MM_FRAME) else {
            panic!("not a PositionMm");
        };
        assert_eq!(p.timestamp, 100_000);
        assert_eq!((p.x_mm, p.y_mm, p.z_mm), (12345, -6789, 250));
        assert_eq!(p.flags, position_flag::TIMESTAMP_MS | position_flag::NO_FIX);
        assert_eq!(p.address, 5);
        assert_eq!(p.orientation, orientation::NOT_APPLICABLE);
        assert_eq!(p.since_emission_ms, 17);
        assert!(p.trailing.is_empty());
    }

    #[test]
    fn position_mm_0x0011_with_a_speed_sub_record() {
        let Packet::PositionMm(p) = decode_one(POSITION_MM_SPEED_FRAME) else {
            panic!("not a PositionMm");
        };
        assert_eq!(p.timestamp, 100_064);
        assert_eq!((p.x_mm, p.y_mm, p.z_mm), (12400, -6800, 251));
        assert_eq!(p.orientation, 1800);
        assert_eq!(p.since_emission_ms, 18);
        // Sub-code 1 (speed), then (550, -110, 0) mm/s.
        assert_eq!(p.trailing, [0x01, 0x26, 0x02, 0x92, 0xFF, 0x00, 0x00]);
    }

    #[test]
    fn position_mm_realtime_0x0081() {
        let Packet::PositionMmRealtime(p) = decode_one(POSITION_MM_REALTIME_FRAME) else {
            panic!("not a PositionMmRealtime");
        };
        assert_eq!(p.unix_ms, 1_700_000_000_123);
        assert_eq!((p.x_mm, p.y_mm, p.z_mm), (-1000, 2000, 300));
        assert_eq!(
            p.flags,
            position_flag::TIMESTAMP_MS | position_flag::OTHER_HEDGE
        );
        assert_eq!(p.address, 12);
        assert_eq!(p.orientation, 3599);
        assert_eq!(p.since_emission_ms, 9);
        assert!(p.trailing.is_empty());
    }

    #[test]
    fn beacons_cm_0x0002() {
        let packet = decode_one(BEACONS_CM_FRAME);
        assert_eq!(
            packet,
            Packet::BeaconsCm(vec![
                BeaconCm {
                    address: 2,
                    x_cm: 100,
                    y_cm: -200,
                    z_cm: 150,
                    reserved: 0,
                },
                BeaconCm {
                    address: 3,
                    x_cm: -50,
                    y_cm: 400,
                    z_cm: 151,
                    reserved: 0,
                },
            ])
        );
    }

    #[test]
    fn beacons_cm_0x0002_empty() {
        // As in the real capture at offset 2185: n = 0, N = 1.
        const EMPTY: &[u8] = &[0xFF, 0x47, 0x02, 0x00, 0x01, 0x00, 0xA0, 0x33];
        assert_eq!(crc16_modbus(EMPTY), 0);
        assert_eq!(decode_one(EMPTY), Packet::BeaconsCm(Vec::new()));
    }

    #[test]
    fn beacons_mm_0x0012() {
        let packet = decode_one(BEACONS_MM_FRAME);
        assert_eq!(
            packet,
            Packet::BeaconsMm(vec![
                BeaconMm {
                    address: 2,
                    x_mm: 1000,
                    y_mm: -2000,
                    z_mm: 1500,
                    flags: 0,
                },
                BeaconMm {
                    address: 3,
                    x_mm: 0,
                    y_mm: 0,
                    z_mm: 0,
                    flags: 1,
                },
            ])
        );
    }

    #[test]
    fn raw_imu_0x0003_and_realtime_0x0083() {
        let expected = |timestamp, flags| {
            Packet::RawImu(RawImu {
                accel: [1000, -20, 5],
                gyro: [100, -100, 0],
                compass: [300, -300, 980],
                address: 4,
                timestamp,
                flags,
            })
        };
        assert_eq!(
            decode_one(RAW_IMU_FRAME),
            expected(Timestamp::HedgeMs(123_456), 0b100)
        );
        assert_eq!(
            decode_one(RAW_IMU_REALTIME_FRAME),
            expected(Timestamp::UnixMs(1_700_000_000_500), 0b010)
        );
    }

    #[test]
    fn raw_distances_0x0004_and_realtime_0x0084() {
        let expected = |timestamp| {
            Packet::RawDistances(RawDistances {
                hedge: 6,
                items: [
                    DistanceItem {
                        beacon: 2,
                        distance_mm: 1500,
                        flags: 0,
                    },
                    DistanceItem {
                        beacon: 3,
                        distance_mm: 2750,
                        flags: 1,
                    },
                    DistanceItem {
                        beacon: 4,
                        distance_mm: 4000,
                        flags: 0,
                    },
                    DistanceItem {
                        beacon: 0,
                        distance_mm: 0,
                        flags: 0,
                    },
                ],
                timestamp,
                since_emission_ms: 33,
            })
        };
        assert_eq!(
            decode_one(RAW_DISTANCES_FRAME),
            expected(Timestamp::HedgeMs(654_321))
        );
        assert_eq!(
            decode_one(RAW_DISTANCES_REALTIME_FRAME),
            expected(Timestamp::UnixMs(1_700_000_000_999))
        );
    }

    #[test]
    fn fused_imu_0x0005_and_realtime_0x0085() {
        let expected = |quaternion, timestamp, flags| {
            Packet::FusedImu(FusedImu {
                x_mm: 1500,
                y_mm: -2500,
                z_mm: 120,
                quaternion,
                velocity_mm_per_s: [200, -10, 0],
                accel_mm_per_s2: [5, -6, 7],
                address: 8,
                timestamp,
                flags,
            })
        };
        assert_eq!(
            decode_one(FUSED_IMU_FRAME),
            expected([10000, 0, 0, 0], Timestamp::HedgeMs(777_777), 0b1000)
        );
        assert_eq!(
            decode_one(FUSED_IMU_REALTIME_FRAME),
            expected([7071, 0, 0, 7071], Timestamp::UnixMs(1_700_000_001_000), 0)
        );
    }

    #[test]
    fn telemetry_0x0006() {
        assert_eq!(
            decode_one(TELEMETRY_FRAME),
            Packet::Telemetry(Telemetry {
                battery_mv: 3900,
                rssi_dbm: -60,
                address: 9,
            })
        );
    }

    #[test]
    fn quality_0x0007() {
        assert_eq!(
            decode_one(QUALITY_FRAME),
            Packet::Quality(Quality {
                address: 9,
                quality_percent: 87,
                geofence_alarm: 2,
            })
        );
    }

    #[test]
    fn reserved_bytes_are_ignored_when_decoding() {
        let mut frame = TELEMETRY_FRAME.to_vec();
        frame[HEADER_LEN + 4..HEADER_LEN + telemetry::LEN].fill(0xA5);
        let crc_at = frame.len() - CRC_LEN;
        let crc = crc16_modbus(&frame[..crc_at]);
        frame[crc_at..].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(decode_one(&frame), decode_one(TELEMETRY_FRAME));
    }

    #[test]
    fn user_data_frame_0x4a_is_skipped_whole() {
        let stream = [USER_DATA_FRAME, QUALITY_FRAME].concat();
        let (frames, counters) = decode_all(&stream);
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].packet.code(), code::QUALITY);
        assert_eq!(frames[0].stream_offset, USER_DATA_FRAME.len() as u64);
        assert_eq!(counters.user_data_frames, 1);
        assert_eq!(counters.user_data_bytes, USER_DATA_FRAME.len() as u64);
        assert_eq!(counters.bytes_skipped, 0);
        assert_eq!(
            counters.frames_by_code,
            BTreeMap::from([(code::QUALITY, 1)])
        );
    }

    #[test]
    fn user_data_type_with_a_code_outside_0x02xx_is_an_unknown_code() {
        // FF 4A, code 0x0001, N = 0, CRC.
        let mut frame = vec![0xFF, 0x4A, 0x01, 0x00, 0x00];
        frame.extend_from_slice(&crc16_modbus(&frame).to_le_bytes());
        let (frames, counters) = decode_all(&[&frame[..], QUALITY_FRAME].concat());
        assert_eq!(packets(&frames), [decode_one(QUALITY_FRAME)]);
        assert_eq!(counters.unknown_codes, 1);
        assert_eq!(counters.user_data_frames, 0);
        assert_eq!(counters.bytes_skipped, frame.len() as u64);
    }

    #[test]
    fn garbage_before_between_and_after_frames_is_skipped() {
        // Garbage with header look-alikes: a lone FF, FF 47 with an unknown code, a partial header.
        let before: &[u8] = &[0x00, 0xFF, 0x12, 0xFF, 0xFF, 0x47, 0x99];
        let between: &[u8] = &[0xFF, 0x47, 0x01, 0x00, 0x10, 0xAA, 0xFF];
        let after: &[u8] = &[0x47, 0xFF, 0x47, 0x01];
        let stream = [before, POSITION_CM_FRAME, between, TELEMETRY_FRAME, after].concat();
        let (frames, counters) = decode_all(&stream);
        assert_eq!(
            packets(&frames),
            [decode_one(POSITION_CM_FRAME), decode_one(TELEMETRY_FRAME)]
        );
        assert_eq!(frames[0].stream_offset, before.len() as u64);
        assert_eq!(
            frames[1].stream_offset,
            (before.len() + POSITION_CM_FRAME.len() + between.len()) as u64
        );
        assert_eq!(
            counters.bytes_skipped,
            (before.len() + between.len() + after.len()) as u64
        );
        assert_eq!(counters.frames(), 2);
    }

    #[test]
    fn garbage_inside_a_frame_loses_that_frame_only() {
        let damaged = [
            &POSITION_MM_FRAME[..9],
            &[0x00, 0xFF, 0x47],
            &POSITION_MM_FRAME[9..],
        ]
        .concat();
        let stream = [POSITION_CM_FRAME, &damaged, QUALITY_FRAME].concat();
        let (frames, counters) = decode_all(&stream);
        assert_eq!(
            packets(&frames),
            [decode_one(POSITION_CM_FRAME), decode_one(QUALITY_FRAME)]
        );
        assert_eq!(counters.bytes_skipped, damaged.len() as u64);
        assert_eq!(counters.crc_failures, 1);
    }

    /// `first`, a damaged `middle`, `last`: the outer two decode at their offsets, `middle` is lost.
    fn assert_only_middle_lost(middle: &[u8], first: &[u8], last: &[u8]) -> Counters {
        let stream = [first, middle, last].concat();
        let (frames, counters) = decode_all(&stream);
        assert_eq!(
            packets(&frames),
            [decode_one(first), decode_one(last)],
            "{middle:02X?}"
        );
        assert_eq!(frames[0].stream_offset, 0);
        assert_eq!(frames[1].stream_offset, (first.len() + middle.len()) as u64);
        assert_eq!(counters.bytes_skipped, middle.len() as u64);
        counters
    }

    #[test]
    fn any_single_corrupted_byte_loses_that_frame_only() {
        for middle in [POSITION_CM_FRAME, BEACONS_CM_FRAME, RAW_IMU_FRAME] {
            for at in 0..middle.len() {
                for flip in 1..=u8::MAX {
                    let mut damaged = middle.to_vec();
                    damaged[at] ^= flip;
                    assert_only_middle_lost(&damaged, TELEMETRY_FRAME, QUALITY_FRAME);
                }
            }
        }
    }

    #[test]
    fn a_flipped_payload_byte_is_a_crc_failure() {
        let mut damaged = POSITION_CM_FRAME.to_vec();
        damaged[HEADER_LEN + position_cm::X] ^= 0x01;
        let counters = assert_only_middle_lost(&damaged, TELEMETRY_FRAME, QUALITY_FRAME);
        assert_eq!(counters.crc_failures, 1);
    }

    #[test]
    fn a_truncated_frame_followed_by_a_valid_frame_loses_only_itself() {
        for middle in [POSITION_CM_FRAME, POSITION_MM_SPEED_FRAME, BEACONS_MM_FRAME] {
            for len in 1..middle.len() {
                assert_only_middle_lost(&middle[..len], TELEMETRY_FRAME, QUALITY_FRAME);
            }
        }
    }

    #[test]
    fn a_wrong_n_is_a_bad_length_and_the_next_frame_decodes() {
        // 0x0001 must have N = 16: announce 17 with a valid CRC over 17 bytes.
        let mut wrong = POSITION_CM_FRAME[..HEADER_LEN + position_cm::LEN].to_vec();
        wrong[PAYLOAD_LEN_AT] = 17;
        wrong.push(0x00);
        wrong.extend_from_slice(&crc16_modbus(&wrong).to_le_bytes());
        let counters = assert_only_middle_lost(&wrong, TELEMETRY_FRAME, QUALITY_FRAME);
        assert_eq!(counters.bad_lengths, 1);
        assert_eq!(counters.crc_failures, 0);
    }

    #[test]
    fn a_base_size_packet_shorter_than_its_base_is_a_bad_length() {
        let mut short = POSITION_MM_FRAME[..HEADER_LEN + position_mm::LEN - 1].to_vec();
        short[PAYLOAD_LEN_AT] = 21;
        short.extend_from_slice(&crc16_modbus(&short).to_le_bytes());
        let counters = assert_only_middle_lost(&short, TELEMETRY_FRAME, QUALITY_FRAME);
        assert_eq!(counters.bad_lengths, 1);
    }

    #[test]
    fn a_beacon_count_that_disagrees_with_n_is_a_bad_length() {
        // N = 17 (two records) but the count byte says 1.
        let mut wrong = BEACONS_CM_FRAME[..BEACONS_CM_FRAME.len() - CRC_LEN].to_vec();
        wrong[HEADER_LEN + beacons::COUNT] = 1;
        wrong.extend_from_slice(&crc16_modbus(&wrong).to_le_bytes());
        let counters = assert_only_middle_lost(&wrong, TELEMETRY_FRAME, QUALITY_FRAME);
        assert_eq!(counters.bad_lengths, 1);
        // N = 16 is no 1 + 8n at all: rejected from the header alone.
        let mut no_records = BEACONS_CM_FRAME.to_vec();
        no_records[PAYLOAD_LEN_AT] = 16;
        let counters = assert_only_middle_lost(&no_records, TELEMETRY_FRAME, QUALITY_FRAME);
        assert_eq!(counters.bad_lengths, 1);
    }

    #[test]
    fn an_unknown_code_is_counted_once_and_the_next_frame_decodes() {
        let mut unknown = POSITION_CM_FRAME[..POSITION_CM_FRAME.len() - CRC_LEN].to_vec();
        unknown[CODE_AT] = 0x99;
        unknown.extend_from_slice(&crc16_modbus(&unknown).to_le_bytes());
        let counters = assert_only_middle_lost(&unknown, TELEMETRY_FRAME, QUALITY_FRAME);
        assert_eq!(counters.unknown_codes, 1);
        assert_eq!(counters.crc_failures, 0);
    }

    #[test]
    fn an_unknown_code_waiting_for_bytes_is_counted_once() {
        let mut decoder = Decoder::new();
        for &byte in &[0xFF, 0x47, 0x99, 0x00, 0x10] {
            decoder.push(&[byte]);
            assert_eq!(decoder.next_frame(), None);
        }
        decoder.push(&[0x00; 30]);
        assert_eq!(decoder.next_frame(), None);
        assert_eq!(decoder.counters().unknown_codes, 1);
    }

    #[test]
    fn an_incomplete_frame_waits_then_decodes_and_finish_drops_a_truncated_tail() {
        let mut decoder = Decoder::new();
        decoder.push(&POSITION_CM_FRAME[..10]);
        assert_eq!(decoder.next_frame(), None);
        assert_eq!(decoder.buffered_len(), 10);
        assert_eq!(decoder.counters().bytes_skipped, 0);
        decoder.push(&POSITION_CM_FRAME[10..]);
        decoder.push(&QUALITY_FRAME[..3]);
        let frame = decoder.next_frame().unwrap();
        assert_eq!(frame.packet, decode_one(POSITION_CM_FRAME));
        assert_eq!(decoder.next_frame(), None);
        assert_eq!(decoder.buffered_len(), 3);
        decoder.finish();
        assert_eq!(decoder.next_frame(), None);
        assert_eq!(decoder.buffered_len(), 0);
        assert_eq!(decoder.counters().bytes_skipped, 3);
        assert_eq!(
            decoder.stream_offset(),
            (POSITION_CM_FRAME.len() + 3) as u64
        );
    }

    #[test]
    fn finish_still_finds_a_frame_inside_a_candidate_that_claims_more_than_the_stream_holds() {
        // A damaged header claims N = 255 (0x0011 accepts any N ≥ 22): the frame behind it waits
        // for 262 bytes, and the end of the stream releases it.
        let claim: &[u8] = &[0xFF, 0x47, 0x11, 0x00, 0xFF];
        let stream = [claim, QUALITY_FRAME].concat();
        let mut decoder = Decoder::new();
        decoder.push(&stream);
        assert_eq!(decoder.next_frame(), None);
        decoder.finish();
        let frame = decoder.next_frame().unwrap();
        assert_eq!(frame.packet, decode_one(QUALITY_FRAME));
        assert_eq!(frame.stream_offset, claim.len() as u64);
        assert_eq!(decoder.next_frame(), None);
        assert_eq!(decoder.counters().bytes_skipped, claim.len() as u64);
    }

    #[test]
    fn encode_rejects_payloads_over_255_bytes_with_their_numbers() {
        let beacon = BeaconCm {
            address: 1,
            x_cm: 0,
            y_cm: 0,
            z_cm: 0,
            reserved: 0,
        };
        let mut out = vec![0xAB];
        let fits = Packet::BeaconsCm(vec![beacon.clone(); MAX_BEACONS_CM]);
        encode(&fits, &mut out).unwrap();
        assert_eq!(out.len(), 1 + FRAME_OVERHEAD + 1 + 8 * 31);
        out.truncate(1);
        let too_many = Packet::BeaconsCm(vec![beacon; MAX_BEACONS_CM + 1]);
        assert_eq!(
            encode(&too_many, &mut out),
            Err(EncodeError::TooManyBeacons {
                code: code::BEACONS_CM,
                count: 32,
                max_count: 31,
                payload_len: 257,
            })
        );
        assert_eq!(out, [0xAB], "a failed encode writes nothing");

        let beacon_mm = BeaconMm {
            address: 1,
            x_mm: 0,
            y_mm: 0,
            z_mm: 0,
            flags: 0,
        };
        let error = encode(&Packet::BeaconsMm(vec![beacon_mm; 19]), &mut out).unwrap_err();
        assert_eq!(
            error,
            EncodeError::TooManyBeacons {
                code: code::BEACONS_MM,
                count: 19,
                max_count: MAX_BEACONS_MM,
                payload_len: 267,
            }
        );
        assert_eq!(
            error.to_string(),
            "19 beacons do not fit a frame of code 0x0012: the payload would be 267 bytes, at most 255 fit (18 beacons)"
        );

        let Packet::PositionMmRealtime(mut position) = decode_one(POSITION_MM_REALTIME_FRAME)
        else {
            panic!("not a PositionMmRealtime");
        };
        position.trailing = vec![0; 229];
        encode(&Packet::PositionMmRealtime(position.clone()), &mut out).unwrap();
        assert_eq!(out.len(), 1 + MAX_FRAME_LEN);
        position.trailing.push(0);
        assert_eq!(
            encode(&Packet::PositionMmRealtime(position), &mut out),
            Err(EncodeError::TrailingTooLong {
                code: code::POSITION_MM_REALTIME,
                trailing_len: 230,
                max_trailing_len: 229,
                payload_len: 256,
            })
        );
    }

    #[test]
    fn buffered_bytes_stay_below_one_frame_after_draining() {
        let mut decoder = Decoder::new();
        // Endless header claims of the longest frame, never completed by a valid CRC.
        let claim = [0xFF, 0x47, 0x11, 0x00, 0xFF, 0x00, 0x00];
        for _ in 0..1000 {
            decoder.push(&claim);
            while decoder.next_frame().is_some() {}
            assert!(decoder.buffered_len() < MAX_FRAME_LEN);
        }
        assert_eq!(decoder.counters().frames(), 0);
    }

    // Strategies for every packet.

    fn timestamp() -> impl Strategy<Value = Timestamp> {
        prop_oneof![
            any::<u32>().prop_map(Timestamp::HedgeMs),
            any::<i64>().prop_map(Timestamp::UnixMs),
        ]
    }

    fn position_cm() -> impl Strategy<Value = PositionCm> {
        (
            any::<u32>(),
            any::<[i16; 3]>(),
            any::<[u8; 2]>(),
            any::<[u16; 2]>(),
        )
            .prop_map(
                |(timestamp, [x_cm, y_cm, z_cm], [flags, address], [orientation, since])| {
                    PositionCm {
                        timestamp,
                        x_cm,
                        y_cm,
                        z_cm,
                        flags,
                        address,
                        orientation,
                        since_emission_ms: since,
                    }
                },
            )
    }

    fn trailing(base_len: usize) -> impl Strategy<Value = Vec<u8>> {
        prop_oneof![
            Just(Vec::new()),
            vec(any::<u8>(), 0..=MAX_PAYLOAD_LEN - base_len),
        ]
    }

    fn position_mm() -> impl Strategy<Value = PositionMm> {
        (
            any::<u32>(),
            any::<[i32; 3]>(),
            any::<[u8; 2]>(),
            any::<[u16; 2]>(),
            trailing(position_mm::LEN),
        )
            .prop_map(
                |(
                    timestamp,
                    [x_mm, y_mm, z_mm],
                    [flags, address],
                    [orientation, since],
                    trailing,
                )| {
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

    fn position_mm_realtime() -> impl Strategy<Value = PositionMmRealtime> {
        (
            any::<i64>(),
            any::<[i32; 3]>(),
            any::<[u8; 2]>(),
            any::<[u16; 2]>(),
            trailing(position_mm_realtime::LEN),
        )
            .prop_map(
                |(
                    unix_ms,
                    [x_mm, y_mm, z_mm],
                    [flags, address],
                    [orientation, since],
                    trailing,
                )| {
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

    fn beacon_cm() -> impl Strategy<Value = BeaconCm> {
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

    fn beacon_mm() -> impl Strategy<Value = BeaconMm> {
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

    fn raw_imu() -> impl Strategy<Value = RawImu> {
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

    fn fused_imu() -> impl Strategy<Value = FusedImu> {
        (
            any::<[i32; 3]>(),
            any::<[i16; 4]>(),
            any::<[[i16; 3]; 2]>(),
            any::<[u8; 2]>(),
            timestamp(),
        )
            .prop_map(
                |(
                    [x_mm, y_mm, z_mm],
                    quaternion,
                    [velocity, accel],
                    [address, flags],
                    timestamp,
                )| {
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

    fn distance_item() -> impl Strategy<Value = DistanceItem> {
        (any::<u8>(), any::<u32>(), any::<u8>()).prop_map(|(beacon, distance_mm, flags)| {
            DistanceItem {
                beacon,
                distance_mm,
                flags,
            }
        })
    }

    fn raw_distances() -> impl Strategy<Value = RawDistances> {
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

    /// A piece of a stream: a whole frame, damage, or noise.
    #[derive(Clone, Debug)]
    enum Piece {
        Frame(Packet),
        /// The frame cut after `keep` bytes (taken modulo its length).
        Truncated(Packet, usize),
        /// The frame with the byte at `at` (modulo its length) xored with a nonzero `flip`.
        Flipped(Packet, usize, u8),
        Noise(Vec<u8>),
    }

    fn piece() -> impl Strategy<Value = Piece> {
        prop_oneof![
            4 => packet().prop_map(Piece::Frame),
            1 => (packet(), any::<usize>()).prop_map(|(p, keep)| Piece::Truncated(p, keep)),
            1 => (packet(), any::<usize>(), 1..=u8::MAX)
                .prop_map(|(p, at, flip)| Piece::Flipped(p, at, flip)),
            1 => vec(
                prop_oneof![any::<u8>(), Just(0xFF), Just(0x47), Just(0x4A)],
                0..40,
            )
            .prop_map(Piece::Noise),
        ]
    }

    fn stream_of(pieces: &[Piece]) -> Vec<u8> {
        let mut stream = Vec::new();
        for piece in pieces {
            match piece {
                Piece::Frame(p) => stream.extend(encoded(p)),
                Piece::Truncated(p, keep) => {
                    let frame = encoded(p);
                    stream.extend_from_slice(&frame[..keep % frame.len()]);
                }
                Piece::Flipped(p, at, flip) => {
                    let mut frame = encoded(p);
                    let at = at % frame.len();
                    frame[at] ^= flip;
                    stream.extend(frame);
                }
                Piece::Noise(bytes) => stream.extend_from_slice(bytes),
            }
        }
        stream
    }

    /// Decodes `stream` pushed in chunks of the given sizes (cycled), draining after each push.
    fn decode_chunked(stream: &[u8], chunk_lens: &[usize]) -> (Vec<Decoded>, Counters) {
        let mut decoder = Decoder::new();
        let mut frames = Vec::new();
        let mut rest = stream;
        for &len in chunk_lens.iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let (chunk, tail) = rest.split_at(len.clamp(1, rest.len()));
            rest = tail;
            decoder.push(chunk);
            frames.extend(std::iter::from_fn(|| decoder.next_frame()));
            assert!(decoder.buffered_len() < MAX_FRAME_LEN);
        }
        decoder.finish();
        frames.extend(std::iter::from_fn(|| decoder.next_frame()));
        assert_eq!(decoder.buffered_len(), 0);
        (frames, decoder.counters().clone())
    }

    fn assert_counters_add_up(stream_len: usize, frames: &[Decoded], counters: &Counters) {
        let frame_bytes: usize = frames.iter().map(|d| d.frame_len).sum();
        assert_eq!(
            frame_bytes as u64 + counters.user_data_bytes + counters.bytes_skipped,
            stream_len as u64
        );
        assert_eq!(counters.frames(), frames.len() as u64);
    }

    proptest! {
        #[test]
        fn crc_tables_match_the_bitwise_oracle(bytes in vec(any::<u8>(), 0..300)) {
            prop_assert_eq!(crc16_modbus(&bytes), crc16_modbus_bitwise(&bytes));
            prop_assert_eq!(
                crc16_modbus_bytewise(CRC16_MODBUS_INIT, &bytes),
                crc16_modbus_bitwise(&bytes)
            );
        }

        #[test]
        fn decode_of_encode_is_the_packet(packet in packet()) {
            let frame = encoded(&packet);
            prop_assert_eq!(frame.len(), FRAME_OVERHEAD + usize::from(frame[PAYLOAD_LEN_AT]));
            prop_assert_eq!(crc16_modbus(&frame), 0);
            prop_assert_eq!(decode_one(&frame), packet);
        }

        #[test]
        fn frames_separated_by_garbage_without_ff_all_decode(
            runs in vec(
                (packet(), vec(0u8..0xFF, 0..30)),
                0..12,
            ),
        ) {
            let mut stream = Vec::new();
            let mut offsets = Vec::new();
            let mut garbage_len = 0;
            for (packet, garbage) in &runs {
                stream.extend_from_slice(garbage);
                garbage_len += garbage.len();
                offsets.push(stream.len() as u64);
                stream.extend(encoded(packet));
            }
            let (frames, counters) = decode_all(&stream);
            let expected: Vec<Packet> = runs.iter().map(|(p, _)| p.clone()).collect();
            prop_assert_eq!(packets(&frames), expected);
            let found: Vec<u64> = frames.iter().map(|d| d.stream_offset).collect();
            prop_assert_eq!(found, offsets);
            prop_assert_eq!(counters.bytes_skipped, garbage_len as u64);
        }

        #[test]
        fn chunking_does_not_change_the_result(
            pieces in vec(piece(), 0..10),
            chunk_lens in vec(1usize..300, 1..20),
        ) {
            let stream = stream_of(&pieces);
            let (all_frames, all_counters) = decode_all(&stream);
            assert_counters_add_up(stream.len(), &all_frames, &all_counters);
            let (byte_frames, byte_counters) = decode_chunked(&stream, &[1]);
            prop_assert_eq!(&byte_frames, &all_frames);
            prop_assert_eq!(&byte_counters, &all_counters);
            let (chunk_frames, chunk_counters) = decode_chunked(&stream, &chunk_lens);
            prop_assert_eq!(&chunk_frames, &all_frames);
            prop_assert_eq!(&chunk_counters, &all_counters);
        }

        #[test]
        fn arbitrary_bytes_never_panic_and_add_up(bytes in vec(any::<u8>(), 0..600)) {
            let (frames, counters) = decode_all(&bytes);
            assert_counters_add_up(bytes.len(), &frames, &counters);
            for frame in &frames {
                prop_assert_eq!(decode_one(&encoded(&frame.packet)), frame.packet.clone());
            }
        }
    }
}

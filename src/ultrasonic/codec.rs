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
/// The register after one byte `i` entered a zero register, for every `i`.
const CRC16_MODBUS_TABLE: [u16; 256] = crc16_modbus_table();

const fn crc16_modbus_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut byte = 0;
    while byte < table.len() {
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
        table[byte] = crc;
        byte += 1;
    }
    table
}

/// CRC-16/MODBUS (reflected polynomial 0xA001, init 0xFFFF, no final xor) of `bytes`, one table
/// look-up per byte. A frame carries it low byte first, so the CRC of a whole frame is 0.
pub fn crc16_modbus(bytes: &[u8]) -> u16 {
    bytes.iter().fold(CRC16_MODBUS_INIT, |crc, &byte| {
        let index = usize::from((crc ^ u16::from(byte)) & 0x00FF);
        (crc >> u8::BITS) ^ CRC16_MODBUS_TABLE[index]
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
    UserData { frame_len: usize },
    /// A whole streaming frame of a known code, N as the table says, valid CRC.
    Streaming { code: u16, frame_len: usize },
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
        USER_DATA_CODES.contains(&code).then_some(PayloadLenRule::Any)
    };
    let length_fits = match rule {
        None => return Verdict::UnknownCode,
        Some(PayloadLenRule::Exact(len)) => payload_len == len,
        Some(PayloadLenRule::AtLeast(len)) => payload_len >= len,
        Some(PayloadLenRule::Any) => true,
        Some(PayloadLenRule::Records(record_len)) => {
            if payload_len < beacons::RECORDS
                || (payload_len - beacons::RECORDS) % record_len != 0
            {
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

    /// The stream has ended: the buffered tail is resolved by the next calls of
    /// [`next_frame`](Decoder::next_frame) (a frame inside it is still found; an incomplete
    /// candidate counts as skipped bytes), so that draining leaves nothing buffered. A later
    /// [`push`](Decoder::push) goes on decoding as if the stream had only paused.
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
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::ultrasonic::packet::{orientation, position_flag};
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
    /// 0x0001: ts 0x00012345 ms, (1234, -567, 89) cm, flags ms-timestamp, hedge 7, pair centre at 90.0°, 42 ms.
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
    /// 0x0011 at its base size: ts 100000 ms, (12345, -6789, 250) mm, flags ms + no fix, hedge 5, orientation n/a, 17 ms.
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
    /// 0x0011 with a trailing speed sub-record (sub-code 1, three i16 mm/s): kept raw in `trailing`.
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
    /// 0x0081: Unix ms 1700000000123, (-1000, 2000, 300) mm, flags ms + other hedge, hedge 12, heading 359.9°, 9 ms.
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
        0x02, 0x64, 0x00, 0x38, 0xFF, 0x96, 0x00, 0x00, // 1: beacon 2: address, X/Y/Z cm, reserved
        0x03, 0xCE, 0xFF, 0x90, 0x01, 0x97, 0x00, 0x00, // 9: beacon 3: address, X/Y/Z cm, reserved
        0xAA, 0x7E, // CRC 0x7EAA
    ];
    /// 0x0012 with two beacons, the second without a location.
    const BEACONS_MM_FRAME: &[u8] = &[
        0xFF, 0x47, 0x12, 0x00, 0x1D, // FF 47, code 0x0012, N = 29
        0x02, // 0: n
        0x02, 0xE8, 0x03, 0x00, 0x00, 0x30, 0xF8, 0xFF, 0xFF, 0xDC, 0x05, 0x00, 0x00, 0x00, // 1: beacon 2: address, X/Y/Z mm, flags
        0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, // 15: beacon 3: address, X/Y/Z mm, flags
        0xB2, 0xD3, // CRC 0xD3B2
    ];
    /// 0x0003: accel (1000, -20, 5) mg, gyro (100, -100, 0), compass (300, -300, 980), hedge 4, ts 123456 ms, compass n/a.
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
    /// 0x0004: hedge 6 to beacons 2 (1500 mm), 3 (2750 mm, n/a), 4 (4000 mm), one empty slot; ts 654321, 33 ms.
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
    /// 0x0005: (1500, -2500, 120) mm, quaternion (1, 0, 0, 0), velocity (200, -10, 0) mm/s, accel (5, -6, 7) mm/s², hedge 8, ts 777777 ms, accel n/a.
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
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 3: reserved
        0xD1, 0x78, // CRC 0x78D1
    ];
    /// A 0x4A frame (device writes data to the user), code 0x0280: skipped whole.
    const USER_DATA_FRAME: &[u8] = &[
        0xFF, 0x4A, 0x80, 0x02, 0x03, // FF 4A, code 0x0280, N = 3
        0x01, 0x02, 0x03, // 0: user data
        0x92, 0x2E, // CRC 0x2E92
    ];

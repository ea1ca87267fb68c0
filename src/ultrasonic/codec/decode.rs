//! The sans-IO [`Decoder`]: a state machine fed arbitrary chunks of the byte stream that hands back
//! the frames it finds, whatever the chunking, resynchronising one byte past a rejected candidate;
//! its [`Counters`] account for every byte.

use std::collections::BTreeMap;

use serde::Serialize;

use super::crc::crc16_modbus;
use super::layout::{
    beacon_cm, beacon_mm, beacons, fused_imu, position_cm, position_mm, position_mm_realtime,
    quality, raw_distances, raw_imu, telemetry,
};
use super::{
    CODE_AT, CRC_LEN, FRAME_OVERHEAD, HEADER_LEN, PAYLOAD_LEN_AT, TYPE_AT, USER_DATA_CODES,
};
use crate::ultrasonic::packet::{
    BeaconCm, BeaconMm, DistanceItem, FRAME_DESTINATION, FRAME_TYPE_STREAMING,
    FRAME_TYPE_USER_DATA, FusedImu, Packet, PositionCm, PositionMm, PositionMmRealtime, Quality,
    RawDistances, RawImu, SensorTime, Telemetry, code,
};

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
                SensorTime::HedgeMs(p.u32(TIMESTAMP)),
                p.u8(FLAGS_AFTER_HEDGE_MS),
            ))
        }
        code::RAW_IMU_REALTIME => {
            use raw_imu::*;
            let p = payload::<LEN_UNIX_MS>(bytes)?;
            Packet::RawImu(raw_imu_from(
                &p,
                SensorTime::UnixMs(p.i64(TIMESTAMP)),
                p.u8(FLAGS_AFTER_UNIX_MS),
            ))
        }
        code::FUSED_IMU => {
            use fused_imu::*;
            let p = payload::<LEN_HEDGE_MS>(bytes)?;
            Packet::FusedImu(fused_imu_from(
                &p,
                SensorTime::HedgeMs(p.u32(TIMESTAMP)),
                p.u8(FLAGS_AFTER_HEDGE_MS),
            ))
        }
        code::FUSED_IMU_REALTIME => {
            use fused_imu::*;
            let p = payload::<LEN_UNIX_MS>(bytes)?;
            Packet::FusedImu(fused_imu_from(
                &p,
                SensorTime::UnixMs(p.i64(TIMESTAMP)),
                p.u8(FLAGS_AFTER_UNIX_MS),
            ))
        }
        code::RAW_DISTANCES => {
            use raw_distances::*;
            let p = payload::<LEN_HEDGE_MS>(bytes)?;
            Packet::RawDistances(raw_distances_from(
                &p,
                SensorTime::HedgeMs(p.u32(TIMESTAMP)),
                p.u16(SINCE_EMISSION_AFTER_HEDGE_MS),
            ))
        }
        code::RAW_DISTANCES_REALTIME => {
            use raw_distances::*;
            let p = payload::<LEN_UNIX_MS>(bytes)?;
            Packet::RawDistances(raw_distances_from(
                &p,
                SensorTime::UnixMs(p.i64(TIMESTAMP)),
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

fn raw_imu_from<const N: usize>(p: &Payload<'_, N>, timestamp: SensorTime, flags: u8) -> RawImu {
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

fn fused_imu_from<const N: usize>(
    p: &Payload<'_, N>,
    timestamp: SensorTime,
    flags: u8,
) -> FusedImu {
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
    timestamp: SensorTime,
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
    use crate::ultrasonic::codec::MAX_FRAME_LEN;
    use crate::ultrasonic::codec::fixtures::*;
    use crate::ultrasonic::packet::*;
    use crate::ultrasonic::packet::{orientation, position_flag};
    use proptest::collection::vec;
    use proptest::prelude::*;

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
            expected(SensorTime::HedgeMs(123_456), 0b100)
        );
        assert_eq!(
            decode_one(RAW_IMU_REALTIME_FRAME),
            expected(SensorTime::UnixMs(1_700_000_000_500), 0b010)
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
            expected(SensorTime::HedgeMs(654_321))
        );
        assert_eq!(
            decode_one(RAW_DISTANCES_REALTIME_FRAME),
            expected(SensorTime::UnixMs(1_700_000_000_999))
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
            expected([10000, 0, 0, 0], SensorTime::HedgeMs(777_777), 0b1000)
        );
        assert_eq!(
            decode_one(FUSED_IMU_REALTIME_FRAME),
            expected([7071, 0, 0, 7071], SensorTime::UnixMs(1_700_000_001_000), 0)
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

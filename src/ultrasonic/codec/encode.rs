//! [`encode`]: one [`Packet`] as one whole frame, the payload at the offsets of the protocol table.

use thiserror::Error;

use super::crc::crc16_modbus;
use super::layout::{
    beacon_cm, beacon_mm, beacons, fused_imu, position_cm, position_mm, position_mm_realtime,
    quality, raw_distances, raw_imu, telemetry,
};
use super::{FRAME_OVERHEAD, MAX_PAYLOAD_LEN};
use crate::ultrasonic::packet::{FRAME_DESTINATION, FRAME_TYPE_STREAMING, Packet, SensorTime};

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
/// distance packets, the family of its [`SensorTime`]. On error `out` is left as it was.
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

fn by_family<T>(timestamp: SensorTime, hedge_ms: T, unix_ms: T) -> T {
    match timestamp {
        SensorTime::HedgeMs(_) => hedge_ms,
        SensorTime::UnixMs(_) => unix_ms,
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
    fn put_timestamp(&mut self, at: usize, timestamp: SensorTime) {
        match timestamp {
            SensorTime::HedgeMs(ms) => self.put(at, ms.to_le_bytes()),
            SensorTime::UnixMs(ms) => self.put(at, ms.to_le_bytes()),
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

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::ultrasonic::codec::fixtures::*;
    use crate::ultrasonic::codec::*;
    use crate::ultrasonic::packet::*;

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
}

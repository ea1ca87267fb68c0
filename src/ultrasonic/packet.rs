//! Marvelmind streaming packets as they travel on the wire (docs: the team's
//! marvelmind-protocol.md). Fields hold the raw wire values, so `decode(encode(p)) == p` holds
//! exactly; the methods convert to mm, ms and rad at this edge.

use std::fmt;

use serde::{Serialize, Serializer};

/// Frame type of streaming data (`FF 47 …`).
pub const FRAME_TYPE_STREAMING: u8 = 0x47;
/// Frame type of "device writes data to the user" (`FF 4A …`): skipped by the reader.
pub const FRAME_TYPE_USER_DATA: u8 = 0x4A;
/// First byte of every frame (destination: broadcast).
pub const FRAME_DESTINATION: u8 = 0xFF;

/// Packet codes of the streaming protocol.
pub mod code {
    pub const POSITION_CM: u16 = 0x0001;
    pub const POSITION_MM: u16 = 0x0011;
    pub const POSITION_MM_REALTIME: u16 = 0x0081;
    pub const BEACONS_CM: u16 = 0x0002;
    pub const BEACONS_MM: u16 = 0x0012;
    pub const RAW_IMU: u16 = 0x0003;
    pub const RAW_IMU_REALTIME: u16 = 0x0083;
    pub const FUSED_IMU: u16 = 0x0005;
    pub const FUSED_IMU_REALTIME: u16 = 0x0085;
    pub const RAW_DISTANCES: u16 = 0x0004;
    pub const RAW_DISTANCES_REALTIME: u16 = 0x0084;
    pub const TELEMETRY: u16 = 0x0006;
    pub const QUALITY: u16 = 0x0007;
}

/// Flags of the fused-IMU packets (0x0005/0x0085).
pub mod fused_flag {
    /// Bit 0: position not available.
    pub const POSITION_UNAVAILABLE: u8 = 1 << 0;
}

/// Position flags (byte `flags` of the position packets).
pub mod position_flag {
    /// Bit 0: coordinates unavailable (no fix).
    pub const NO_FIX: u8 = 1 << 0;
    /// Bit 1: the timestamp counts ms (else 1/64 s ticks, firmware before 5.20).
    pub const TIMESTAMP_MS: u8 = 1 << 1;
    /// Bit 6: the data is about another hedge than the sender.
    pub const OTHER_HEDGE: u8 = 1 << 6;
    /// Bit 7: out of the geofence.
    pub const OUT_OF_GEOFENCE: u8 = 1 << 7;
}

/// Orientation word of the position packets.
pub mod orientation {
    /// Bits 0–11: heading of a paired hedge pair, tenths of a degree (0–3600).
    pub const HEADING_MASK: u16 = 0x0FFF;
    /// Bit 12: the coordinates are the centre of the pair.
    pub const PAIR_CENTRE: u16 = 1 << 12;
    /// Bit 13: orientation not applicable.
    pub const NOT_APPLICABLE: u16 = 1 << 13;
}

/// Ticks per second of old-firmware timestamps.
pub const TICKS_PER_S: f64 = 64.0;

/// A hedge position, old family in cm (0x0001).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct PositionCm {
    pub timestamp: u32,
    pub x_cm: i16,
    pub y_cm: i16,
    pub z_cm: i16,
    pub flags: u8,
    pub address: u8,
    pub orientation: u16,
    pub since_emission_ms: u16,
}

/// A hedge position in mm (0x0011), with any trailing sub-records kept as bytes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct PositionMm {
    pub timestamp: u32,
    pub x_mm: i32,
    pub y_mm: i32,
    pub z_mm: i32,
    pub flags: u8,
    pub address: u8,
    pub orientation: u16,
    pub since_emission_ms: u16,
    pub trailing: Vec<u8>,
}

/// A hedge position in mm with a real-time (Unix ms) timestamp (0x0081).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct PositionMmRealtime {
    pub unix_ms: i64,
    pub x_mm: i32,
    pub y_mm: i32,
    pub z_mm: i32,
    pub flags: u8,
    pub address: u8,
    pub orientation: u16,
    pub since_emission_ms: u16,
    pub trailing: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct BeaconCm {
    pub address: u8,
    pub x_cm: i16,
    pub y_cm: i16,
    pub z_cm: i16,
    pub reserved: u8,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct BeaconMm {
    pub address: u8,
    pub x_mm: i32,
    pub y_mm: i32,
    pub z_mm: i32,
    /// Bit 0: location not available.
    pub flags: u8,
}

/// Raw IMU readings (0x0003; 0x0083 with a Unix-ms timestamp).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RawImu {
    /// 1 mg per LSB.
    pub accel: [i16; 3],
    /// 0.0175 °/s per LSB.
    pub gyro: [i16; 3],
    /// X, Y: 1100 LSB/G; Z: 980 LSB/G.
    pub compass: [i16; 3],
    pub address: u8,
    pub timestamp: SensorTime,
    /// Bit 0 accel n/a, bit 1 gyro n/a, bit 2 compass n/a.
    pub flags: u8,
}

/// IMU-fused position and motion at 100 Hz (0x0005; 0x0085 with a Unix-ms timestamp).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct FusedImu {
    pub x_mm: i32,
    pub y_mm: i32,
    pub z_mm: i32,
    /// W, X, Y, Z × 10000.
    pub quaternion: [i16; 4],
    pub velocity_mm_per_s: [i16; 3],
    pub accel_mm_per_s2: [i16; 3],
    pub address: u8,
    pub timestamp: SensorTime,
    /// Bit 0 position, bit 1 quaternion, bit 2 velocity, bit 3 acceleration not available.
    pub flags: u8,
}

/// One beacon's distance in a raw-distances packet.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct DistanceItem {
    /// 0 = empty slot.
    pub beacon: u8,
    pub distance_mm: u32,
    /// Bit 0: not available.
    pub flags: u8,
}

/// Raw hedge-to-beacon distances (0x0004; 0x0084 with a Unix-ms timestamp).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RawDistances {
    pub hedge: u8,
    pub items: [DistanceItem; 4],
    pub timestamp: SensorTime,
    pub since_emission_ms: u16,
}

/// A packet's timestamp, of either family: hedge-local (old) or Unix ms (real-time).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum SensorTime {
    /// u32 ms since the hedge woke up (the old family).
    HedgeMs(u32),
    /// i64 Unix ms synchronised by the modem (the real-time family).
    UnixMs(i64),
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Telemetry {
    pub battery_mv: u16,
    pub rssi_dbm: i8,
    pub address: u8,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Quality {
    pub address: u8,
    pub quality_percent: u8,
    /// 0 none, else the zone.
    pub geofence_alarm: u8,
}

/// Every packet the reader understands.
///
/// Serialized internally tagged (`{"type": "position_cm", …fields}`); the beacon lists as
/// `{"type": "beacons_cm", "beacons": […]}`, since serde cannot put a tag into a sequence.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Packet {
    PositionCm(PositionCm),
    PositionMm(PositionMm),
    PositionMmRealtime(PositionMmRealtime),
    #[serde(serialize_with = "serialize_beacons")]
    BeaconsCm(Vec<BeaconCm>),
    #[serde(serialize_with = "serialize_beacons")]
    BeaconsMm(Vec<BeaconMm>),
    RawImu(RawImu),
    FusedImu(FusedImu),
    RawDistances(RawDistances),
    Telemetry(Telemetry),
    Quality(Quality),
}

impl fmt::Display for SensorTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SensorTime::HedgeMs(ms) => write!(f, "hedge time {ms} ms"),
            SensorTime::UnixMs(ms) => write!(f, "Unix {ms} ms"),
        }
    }
}

/// One line in words, as `marvelmind decode` prints a packet that is not a position.
impl fmt::Display for Packet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn triple<T: fmt::Display>(v: &[T; 3]) -> String {
            format!("({}, {}, {})", v[0], v[1], v[2])
        }
        fn beacons(
            f: &mut fmt::Formatter<'_>,
            unit: &str,
            list: impl ExactSizeIterator<Item = (u8, [i32; 3])>,
        ) -> fmt::Result {
            if list.len() == 0 {
                return f.write_str("beacons: none");
            }
            f.write_str("beacons:")?;
            for (i, (address, xyz)) in list.enumerate() {
                let sep = if i == 0 { " " } else { ", " };
                write!(f, "{sep}{address} at {} {unit}", triple(&xyz))?;
            }
            Ok(())
        }
        match self {
            Packet::PositionCm(p) => write!(
                f,
                "position of hedge {}: {} cm",
                p.address,
                triple(&[p.x_cm, p.y_cm, p.z_cm])
            ),
            Packet::PositionMm(p) => write!(
                f,
                "position of hedge {}: {} mm",
                p.address,
                triple(&[p.x_mm, p.y_mm, p.z_mm])
            ),
            Packet::PositionMmRealtime(p) => write!(
                f,
                "position of hedge {} at Unix {} ms: {} mm",
                p.address,
                p.unix_ms,
                triple(&[p.x_mm, p.y_mm, p.z_mm])
            ),
            Packet::BeaconsCm(list) => beacons(
                f,
                "cm",
                list.iter().map(|b| {
                    (
                        b.address,
                        [i32::from(b.x_cm), i32::from(b.y_cm), i32::from(b.z_cm)],
                    )
                }),
            ),
            Packet::BeaconsMm(list) => beacons(
                f,
                "mm",
                list.iter().map(|b| (b.address, [b.x_mm, b.y_mm, b.z_mm])),
            ),
            Packet::RawImu(imu) => write!(
                f,
                "raw IMU of hedge {} at {}: acceleration {}, gyroscope {}, compass {} (raw units)",
                imu.address,
                imu.timestamp,
                triple(&imu.accel),
                triple(&imu.gyro),
                triple(&imu.compass)
            ),
            Packet::FusedImu(imu) => write!(
                f,
                "fused IMU of hedge {} at {}: {} mm, velocity {} mm/s",
                imu.address,
                imu.timestamp,
                triple(&[imu.x_mm, imu.y_mm, imu.z_mm]),
                triple(&imu.velocity_mm_per_s)
            ),
            Packet::RawDistances(d) => {
                write!(f, "distances of hedge {} at {}:", d.hedge, d.timestamp)?;
                let mut any = false;
                for item in d.items.iter().filter(|i| i.beacon != 0) {
                    let sep = if any { ", " } else { " " };
                    any = true;
                    if item.flags & 1 == 0 {
                        write!(f, "{sep}beacon {} {} mm", item.beacon, item.distance_mm)?;
                    } else {
                        write!(f, "{sep}beacon {} not available", item.beacon)?;
                    }
                }
                if any { Ok(()) } else { f.write_str(" none") }
            }
            Packet::Telemetry(t) => write!(
                f,
                "telemetry of {}: battery {} mV, RSSI {} dBm",
                t.address, t.battery_mv, t.rssi_dbm
            ),
            Packet::Quality(q) => {
                write!(f, "quality of {}: {} %", q.address, q.quality_percent)?;
                match q.geofence_alarm {
                    0 => Ok(()),
                    zone => write!(f, ", geofence alarm in zone {zone}"),
                }
            }
        }
    }
}

/// A beacon list as a map `{"beacons": […]}`, which an internally tagged enum can tag.
fn serialize_beacons<S: Serializer, T: Serialize>(beacons: &[T], s: S) -> Result<S::Ok, S::Error> {
    #[derive(Serialize)]
    struct Beacons<'a, T> {
        beacons: &'a [T],
    }
    Beacons { beacons }.serialize(s)
}

/// A hedge position of any family, converted: mm, ms and rad.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HedgePosition {
    pub address: u8,
    /// In the Marvelmind frame.
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    /// The sensor's own time, ms (hedge-local or Unix), converted from ticks where needed.
    pub sensor_time_ms: f64,
    pub fix_available: bool,
    pub flags: u8,
    /// Heading of a paired hedge pair, rad, when the orientation word carries one.
    pub pair_heading_rad: Option<f64>,
    /// The coordinates are the centre of a paired hedge pair.
    pub is_pair_centre: bool,
    pub since_emission_ms: u16,
}

fn pair_heading_rad(orientation_word: u16) -> Option<f64> {
    if orientation_word & orientation::NOT_APPLICABLE != 0 {
        return None;
    }
    let tenths = orientation_word & orientation::HEADING_MASK;
    (tenths <= 3600).then(|| (f64::from(tenths) / 10.0).to_radians())
}

fn hedge_time_ms(timestamp: u32, flags: u8) -> f64 {
    if flags & position_flag::TIMESTAMP_MS != 0 {
        f64::from(timestamp)
    } else {
        f64::from(timestamp) * 1000.0 / TICKS_PER_S
    }
}

impl Packet {
    /// The packet's code on the wire.
    pub fn code(&self) -> u16 {
        match self {
            Packet::PositionCm(_) => code::POSITION_CM,
            Packet::PositionMm(_) => code::POSITION_MM,
            Packet::PositionMmRealtime(_) => code::POSITION_MM_REALTIME,
            Packet::BeaconsCm(_) => code::BEACONS_CM,
            Packet::BeaconsMm(_) => code::BEACONS_MM,
            Packet::RawImu(p) => match p.timestamp {
                SensorTime::HedgeMs(_) => code::RAW_IMU,
                SensorTime::UnixMs(_) => code::RAW_IMU_REALTIME,
            },
            Packet::FusedImu(p) => match p.timestamp {
                SensorTime::HedgeMs(_) => code::FUSED_IMU,
                SensorTime::UnixMs(_) => code::FUSED_IMU_REALTIME,
            },
            Packet::RawDistances(p) => match p.timestamp {
                SensorTime::HedgeMs(_) => code::RAW_DISTANCES,
                SensorTime::UnixMs(_) => code::RAW_DISTANCES_REALTIME,
            },
            Packet::Telemetry(_) => code::TELEMETRY,
            Packet::Quality(_) => code::QUALITY,
        }
    }

    /// The hedge position a position packet carries, converted; `None` for other packets.
    pub fn hedge_position(&self) -> Option<HedgePosition> {
        let (address, xyz_mm, time_ms, flags, orientation_word, since) = match self {
            Packet::PositionCm(p) => (
                p.address,
                [p.x_cm, p.y_cm, p.z_cm].map(|v| f64::from(v) * 10.0),
                hedge_time_ms(p.timestamp, p.flags),
                p.flags,
                p.orientation,
                p.since_emission_ms,
            ),
            Packet::PositionMm(p) => (
                p.address,
                [p.x_mm, p.y_mm, p.z_mm].map(f64::from),
                hedge_time_ms(p.timestamp, p.flags),
                p.flags,
                p.orientation,
                p.since_emission_ms,
            ),
            Packet::PositionMmRealtime(p) => (
                p.address,
                [p.x_mm, p.y_mm, p.z_mm].map(f64::from),
                p.unix_ms as f64,
                p.flags,
                p.orientation,
                p.since_emission_ms,
            ),
            _ => return None,
        };
        Some(HedgePosition {
            address,
            x_mm: xyz_mm[0],
            y_mm: xyz_mm[1],
            z_mm: xyz_mm[2],
            sensor_time_ms: time_ms,
            fix_available: flags & position_flag::NO_FIX == 0,
            flags,
            pair_heading_rad: pair_heading_rad(orientation_word),
            is_pair_centre: orientation_word & orientation::PAIR_CENTRE != 0,
            since_emission_ms: since,
        })
    }
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    fn position_cm(timestamp: u32, flags: u8, orientation_word: u16) -> Packet {
        Packet::PositionCm(PositionCm {
            timestamp,
            x_cm: 7,
            y_cm: -16,
            z_cm: 156,
            flags,
            address: 3,
            orientation: orientation_word,
            since_emission_ms: 12,
        })
    }

    #[test]
    fn hedge_position_converts_cm_and_ticks() {
        let p = position_cm(0x15A6, 0, orientation::NOT_APPLICABLE)
            .hedge_position()
            .unwrap();
        assert_eq!((p.x_mm, p.y_mm, p.z_mm), (70.0, -160.0, 1560.0));
        // 5542 ticks of 1/64 s.
        assert_eq!(p.sensor_time_ms, 86_593.75);
        assert!(p.fix_available);
        assert_eq!(p.pair_heading_rad, None);
        assert!(!p.is_pair_centre);
        assert_eq!((p.address, p.since_emission_ms), (3, 12));
    }

    #[test]
    fn hedge_position_keeps_ms_timestamps_and_reads_the_orientation_word() {
        let word = orientation::PAIR_CENTRE | 900;
        let flags = position_flag::TIMESTAMP_MS | position_flag::NO_FIX;
        let p = position_cm(5542, flags, word).hedge_position().unwrap();
        assert_eq!(p.sensor_time_ms, 5542.0);
        assert!(!p.fix_available);
        assert!(p.is_pair_centre);
        assert!((p.pair_heading_rad.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // Past 360.0° the heading is no heading.
        let past = position_cm(0, 0, 3601).hedge_position().unwrap();
        assert_eq!(past.pair_heading_rad, None);
    }

    #[test]
    fn only_position_packets_have_a_hedge_position() {
        let quality = Packet::Quality(Quality {
            address: 1,
            quality_percent: 2,
            geofence_alarm: 0,
        });
        assert_eq!(quality.hedge_position(), None);
        let realtime = Packet::PositionMmRealtime(PositionMmRealtime {
            unix_ms: 1_700_000_000_123,
            x_mm: 1,
            y_mm: 2,
            z_mm: 3,
            flags: 0,
            address: 4,
            orientation: 0,
            since_emission_ms: 0,
            trailing: Vec::new(),
        });
        let p = realtime.hedge_position().unwrap();
        assert_eq!(p.sensor_time_ms, 1_700_000_000_123.0);
        assert_eq!((p.x_mm, p.y_mm, p.z_mm), (1.0, 2.0, 3.0));
    }

    #[test]
    fn every_packet_serializes_with_its_type_tag() {
        // Regression: a tagged newtype variant holding a Vec failed to serialize at all.
        let beacons = Packet::BeaconsCm(vec![BeaconCm {
            address: 2,
            x_cm: 1,
            y_cm: -1,
            z_cm: 0,
            reserved: 0,
        }]);
        assert_eq!(
            serde_json::to_string(&beacons).unwrap(),
            r#"{"type":"beacons_cm","beacons":[{"address":2,"x_cm":1,"y_cm":-1,"z_cm":0,"reserved":0}]}"#
        );
        assert_eq!(
            serde_json::to_string(&Packet::BeaconsMm(Vec::new())).unwrap(),
            r#"{"type":"beacons_mm","beacons":[]}"#
        );
        assert_eq!(
            serde_json::to_string(&position_cm(1, 0, 0)).unwrap(),
            r#"{"type":"position_cm","timestamp":1,"x_cm":7,"y_cm":-16,"z_cm":156,"flags":0,"address":3,"orientation":0,"since_emission_ms":12}"#
        );
    }

    #[test]
    fn packets_are_said_in_words() {
        assert_eq!(Packet::BeaconsCm(Vec::new()).to_string(), "beacons: none");
        let beacons = Packet::BeaconsMm(vec![BeaconMm {
            address: 4,
            x_mm: 10,
            y_mm: -20,
            z_mm: 2500,
            flags: 0,
        }]);
        assert_eq!(beacons.to_string(), "beacons: 4 at (10, -20, 2500) mm");
        let quality = Packet::Quality(Quality {
            address: 9,
            quality_percent: 87,
            geofence_alarm: 2,
        });
        assert_eq!(
            quality.to_string(),
            "quality of 9: 87 %, geofence alarm in zone 2"
        );
        assert_eq!(
            position_cm(1, 0, 0).to_string(),
            "position of hedge 3: (7, -16, 156) cm"
        );
    }
}

//! The Marvelmind frame codec, sans-IO (docs: the team's marvelmind-protocol.md).
//!
//! A frame is `FF · type · code u16 · N u8 · N payload bytes · CRC u16`, little-endian, with a
//! CRC-16/MODBUS over everything before the CRC. [`encode`] writes one [`Packet`](super::packet::Packet) as one frame;
//! the [`Decoder`] is a state machine fed arbitrary chunks of a byte stream that hands back the
//! frames it finds, whatever the chunking, and resynchronises after damage by moving one byte past
//! a rejected candidate (never by dropping the length a damaged header claims), so a corrupted or
//! truncated frame loses only itself.
//!
//! The parts: `crc` (CRC-16/MODBUS), `encode` (packet → frame), the [`Decoder`]
//! (stream → frames, `decode`); this file holds the frame's header layout and the payload offsets
//! both directions share.

mod crc;
mod decode;
mod encode;
#[cfg(test)]
mod fixtures;

pub use crc::crc16_modbus;
pub use decode::{Counters, Decoded, Decoder, decode_all};
pub use encode::{EncodeError, encode};

use layout::{beacon_cm, beacon_mm, beacons};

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

/// The most beacons a 0x0002 frame holds (1 + 8n ≤ 255).
pub const MAX_BEACONS_CM: usize = (MAX_PAYLOAD_LEN - beacons::RECORDS) / beacon_cm::LEN;
/// The most beacons a 0x0012 frame holds (1 + 14n ≤ 255).
pub const MAX_BEACONS_MM: usize = (MAX_PAYLOAD_LEN - beacons::RECORDS) / beacon_mm::LEN;

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::ultrasonic::codec::fixtures::*;
    use proptest::prelude::*;

    #[test]
    fn every_fixture_decodes_to_its_code_and_encodes_back_to_its_bytes() {
        for &(code, frame) in STREAMING_FIXTURES {
            let packet = decode_one(frame);
            assert_eq!(packet.code(), code);
            // The fixtures' reserved bytes are 0, so the emitted frame is the fixture itself.
            assert_eq!(encoded(&packet), frame, "{code:#06x}");
        }
    }

    proptest! {
        #[test]
        fn decode_of_encode_is_the_packet(packet in packet()) {
            let frame = encoded(&packet);
            prop_assert_eq!(frame.len(), FRAME_OVERHEAD + usize::from(frame[PAYLOAD_LEN_AT]));
            prop_assert_eq!(crc16_modbus(&frame), 0);
            prop_assert_eq!(decode_one(&frame), packet);
        }
    }
}

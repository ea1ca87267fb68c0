//! CRC-16/MODBUS, the check of every Marvelmind frame: a slicing-by-8 table loop and its bytewise
//! tail.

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

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;
    use crate::ultrasonic::codec::fixtures::*;
    use proptest::collection::vec;
    use proptest::prelude::*;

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

    proptest! {
        #[test]
        fn crc_tables_match_the_bitwise_oracle(bytes in vec(any::<u8>(), 0..300)) {
            prop_assert_eq!(crc16_modbus(&bytes), crc16_modbus_bitwise(&bytes));
            prop_assert_eq!(
                crc16_modbus_bytewise(CRC16_MODBUS_INIT, &bytes),
                crc16_modbus_bitwise(&bytes)
            );
        }
    }
}

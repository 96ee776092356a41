//! CRC-8 SAE J1850 and the E2E CRC over data ID and payload.
//!
//! The CRC itself comes from the `crc` crate (table-driven, `const`, no heap);
//! this module only fixes which bytes it runs over.

use crc::{Crc, CRC_8_SAE_J1850};

/// CRC-8 SAE J1850: polynomial 0x1D, start 0xFF, final XOR 0xFF, no
/// reflection; check value over `"123456789"` is 0x4B.
pub static J1850: Crc<u8> = Crc::<u8>::new(&CRC_8_SAE_J1850);

/// CRC-8 SAE J1850 of `bytes`.
pub fn crc8_sae_j1850(bytes: &[u8]) -> u8 {
    J1850.checksum(bytes)
}

/// The E2E CRC of a frame: CRC-8 SAE J1850 over the 16-bit data ID (low
/// byte first, then high byte; profile 1 "both bytes" mode) followed by the
/// payload bytes after the CRC byte (byte 0 holds the CRC).
pub fn e2e_crc(data_id: u16, payload: &[u8]) -> u8 {
    let mut d = J1850.digest();
    d.update(&data_id.to_le_bytes());
    if payload.len() > 1 {
        d.update(&payload[1..]);
    }
    d.finalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bitwise reference, written independently of the `crc` crate's table.
    fn reference(data: &[u8]) -> u8 {
        let mut reg: u8 = 0xFF;
        for &b in data {
            reg ^= b;
            for _ in 0..8 {
                reg = if reg & 0x80 != 0 {
                    (reg << 1) ^ 0x1D
                } else {
                    reg << 1
                };
            }
        }
        reg ^ 0xFF
    }

    #[test]
    fn check_value_and_autosar_examples() {
        assert_eq!(crc8_sae_j1850(b"123456789"), 0x4B);
        // Examples from the AUTOSAR CRC specification, CRC8 SAE J1850 table.
        let cases: [(&[u8], u8); 7] = [
            (&[0, 0, 0, 0], 0x59),
            (&[0xF2, 0x01, 0x83], 0x37),
            (&[0x0F, 0xAA, 0x00, 0x55], 0x79),
            (&[0x00, 0xFF, 0x55, 0x11], 0xB8),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF],
                0xCB,
            ),
            (&[0x92, 0x6B, 0x55], 0x8C),
            (&[0xFF, 0xFF, 0xFF, 0xFF], 0x74),
        ];
        for (d, c) in cases {
            assert_eq!(crc8_sae_j1850(d), c, "{d:02X?}");
        }
    }

    #[test]
    fn table_matches_bitwise_reference() {
        let mut buf = [0u8; 10];
        let mut x: u32 = 0x1234_5678;
        for n in 0..2000 {
            let len = n % 11;
            for b in buf.iter_mut().take(len) {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                *b = (x >> 24) as u8;
            }
            assert_eq!(crc8_sae_j1850(&buf[..len]), reference(&buf[..len]));
        }
    }

    #[test]
    fn e2e_crc_covers_data_id_then_payload_after_byte0() {
        let payload = [0xAA, 1, 2, 3, 4, 5, 6, 7];
        let mut manual = vec![0x43, 0x4E];
        manual.extend_from_slice(&payload[1..]);
        assert_eq!(e2e_crc(0x4E43, &payload), reference(&manual));
        // Byte 0 (the CRC itself) is not covered; the data ID is.
        let mut p2 = payload;
        p2[0] = 0x55;
        assert_eq!(e2e_crc(0x4E43, &payload), e2e_crc(0x4E43, &p2));
        assert_ne!(e2e_crc(0x4E43, &payload), e2e_crc(0x4E44, &payload));
    }
}

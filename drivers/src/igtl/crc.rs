//! CRC-64 ECMA-182 over a message body, as OpenIGTLink defines it (`igtl_util.c`'s `crc64`): polynomial
//! `0x42F0E1EBA9EA3693`, not reflected, initial value 0, no final XOR. The `crc` crate implements that
//! exact algorithm (`CRC_64_ECMA_182`); slice-by-16 tables make it fast enough for 60 fps video.

use crc::{CRC_64_ECMA_182, Crc, Table};

/// The OpenIGTLink CRC engine (tables built at compile time).
const IGTL_CRC64: Crc<u64, Table<16>> = Crc::<u64, Table<16>>::new(&CRC_64_ECMA_182);

/// The CRC-64 of `bytes`, as written in the `CRC` field of the header.
pub fn crc64(bytes: &[u8]) -> u64 {
    IGTL_CRC64.checksum(bytes)
}

/// An incremental CRC over a body that is produced in parts (header v2: extended header, content,
/// metadata).
pub struct Crc64Digest {
    digest: crc::Digest<'static, u64, Table<16>>,
}

impl Crc64Digest {
    /// A fresh digest.
    pub fn new() -> Self {
        Self {
            digest: IGTL_CRC64.digest(),
        }
    }

    /// Adds `bytes`.
    pub fn update(&mut self, bytes: &[u8]) {
        self.digest.update(bytes);
    }

    /// The CRC of everything added.
    pub fn finish(self) -> u64 {
        self.digest.finalize()
    }
}

impl Default for Crc64Digest {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_ecma_182_check_value_and_the_reference_table() {
        // The catalogue check value of CRC-64/ECMA-182.
        assert_eq!(crc64(b"123456789"), 0x6C40_DF5F_0B49_7347);
        // igtl_util.c's table starts 0x0, 0x42F0E1EBA9EA3693, 0x85E1C3D753D46D26: one-byte messages 1 and 2.
        assert_eq!(crc64(&[1]), 0x42F0_E1EB_A9EA_3693);
        assert_eq!(crc64(&[2]), 0x85E1_C3D7_53D4_6D26);
        assert_eq!(crc64(&[]), 0);
        let mut d = Crc64Digest::new();
        d.update(b"1234");
        d.update(b"56789");
        assert_eq!(d.finish(), crc64(b"123456789"));
    }
}

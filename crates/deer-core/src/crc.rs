//! CRC-32C (Castagnoli, reflected polynomial 0x82F63B78, RFC 3720): TensorBoard's record checksums
//! and the checkpoint's section checksums. The SSE4.2 `crc32` instruction where the CPU has it
//! (checked at run time), else a bytewise table; both give the same value.

/// CRC-32C of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    crc32c_extend(0, data)
}

/// The CRC-32C of `a ++ data` from `crc`, the CRC-32C of `a` (0 for nothing): a running checksum
/// of a file written piece by piece.
pub fn crc32c_extend(crc: u32, data: &[u8]) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("sse4.2") {
        // SAFETY: the CPU supports SSE4.2 (checked above).
        return unsafe { crc32c_sse42(crc, data) };
    }
    crc32c_table_extend(crc, data)
}

/// The bytewise-table CRC-32C (any CPU; the reference for the hardware path).
#[cfg(test)]
pub fn crc32c_table(data: &[u8]) -> u32 {
    crc32c_table_extend(0, data)
}

fn crc32c_table_extend(crc: u32, data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0x82F6_3B78 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    !data
        .iter()
        .fold(!crc, |c, &b| t[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse4.2")]
unsafe fn crc32c_sse42(crc: u32, data: &[u8]) -> u32 {
    use std::arch::x86_64::{_mm_crc32_u8, _mm_crc32_u64};
    let mut c = !crc as u64;
    let chunks = data.chunks_exact(8);
    let rest = chunks.remainder();
    for w in chunks {
        c = _mm_crc32_u64(c, u64::from_le_bytes(w.try_into().expect("8 bytes")));
    }
    let mut c = c as u32;
    for &b in rest {
        c = _mm_crc32_u8(c, b);
    }
    !c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc_3720_check_values_on_both_paths() {
        for f in [crc32c, crc32c_table] {
            assert_eq!(f(b"123456789"), 0xE306_9283);
            assert_eq!(f(&[0u8; 32]), 0x8A91_36AA);
            assert_eq!(f(&[0xFFu8; 32]), 0x62A8_AB43);
        }
        let data: Vec<u8> = (0..1003u32).map(|i| (i * 7 + 3) as u8).collect();
        assert_eq!(crc32c(&data), crc32c_table(&data));
        // extending piece by piece gives the CRC of the whole, on both paths
        let (a, b) = data.split_at(517);
        assert_eq!(crc32c_extend(crc32c(a), b), crc32c(&data));
        assert_eq!(crc32c_table_extend(crc32c_table(a), b), crc32c(&data));
    }
}

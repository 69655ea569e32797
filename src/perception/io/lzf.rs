//! LZF (the codec of PCD `DATA binary_compressed`): decompression with every read and
//! back-reference bounds-checked, and a compressor (a hash of the next three bytes finds the
//! last position they were seen at, within LZF's 8 KiB window; matches of 3-264 bytes).

use crate::perception::error::CloudError;

/// Decompresses `input` into exactly `expected_len` bytes.
///
/// # Errors
/// [`CloudError::Lzf`] on a back-reference before the start of the output, a literal run past
/// the input, or an output length other than `expected_len`.
pub fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, CloudError> {
    decompress_prefix(input, expected_len, expected_len)
}

/// Decompresses the first `keep_len` bytes of a stream that declares `expected_len` in all, and
/// stops there: memory and time are bounded by `keep_len`, not by what the header declares
/// (the rest of the stream is not read, so it is not checked either).
///
/// # Errors
/// As [`decompress`]; a stream that ends before `keep_len` bytes.
pub fn decompress_prefix(
    input: &[u8],
    expected_len: usize,
    keep_len: usize,
) -> Result<Vec<u8>, CloudError> {
    let keep_len = keep_len.min(expected_len);
    // A back-reference writes at most 264 bytes past the kept prefix.
    let mut out: Vec<u8> = Vec::with_capacity(keep_len.saturating_add(264));
    let mut ip = 0usize;
    while ip < input.len() && (out.len() < keep_len || keep_len == expected_len) {
        let ctrl = input[ip] as usize;
        ip += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            if ip + run > input.len() {
                return Err(CloudError::Lzf(format!(
                    "literal run of {run} bytes at offset {} passes the end of the input",
                    ip - 1
                )));
            }
            if out.len() + run > expected_len {
                return Err(CloudError::Lzf(format!(
                    "output exceeds the declared {expected_len} bytes"
                )));
            }
            out.extend_from_slice(&input[ip..ip + run]);
            ip += run;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                let Some(&extra) = input.get(ip) else {
                    return Err(CloudError::Lzf("back-reference length cut off".into()));
                };
                len += extra as usize;
                ip += 1;
            }
            let Some(&low) = input.get(ip) else {
                return Err(CloudError::Lzf("back-reference offset cut off".into()));
            };
            ip += 1;
            let back = ((ctrl & 0x1f) << 8) + low as usize + 1;
            if back > out.len() {
                return Err(CloudError::Lzf(format!(
                    "back-reference {back} bytes before the start of the output at {}",
                    out.len()
                )));
            }
            let len = len + 2;
            if out.len() + len > expected_len {
                return Err(CloudError::Lzf(format!(
                    "output exceeds the declared {expected_len} bytes"
                )));
            }
            let start = out.len() - back;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() < keep_len || (keep_len == expected_len && out.len() != expected_len) {
        return Err(CloudError::Lzf(format!(
            "decompressed {} bytes, header declared {expected_len}",
            out.len()
        )));
    }
    out.truncate(keep_len);
    Ok(out)
}

/// Compresses `data` into an LZF stream that [`decompress`] (and any PCD reader) reads back.
pub fn compress(data: &[u8]) -> Vec<u8> {
    const HASH_BITS: u32 = 14;
    const MAX_DISTANCE: usize = 1 << 13;
    const MAX_MATCH: usize = 264;
    const MAX_LITERAL: usize = 32;
    let n = data.len();
    let mut out = Vec::with_capacity(n / 2 + 16);
    let mut table = vec![usize::MAX; 1 << HASH_BITS];
    let hash = |i: usize| -> usize {
        let v = u32::from(data[i]) << 16 | u32::from(data[i + 1]) << 8 | u32::from(data[i + 2]);
        (v.wrapping_mul(0x9E37_79B1) >> (32 - HASH_BITS)) as usize
    };
    let literals = |out: &mut Vec<u8>, from: usize, to: usize| {
        for chunk in data[from..to].chunks(MAX_LITERAL) {
            out.push((chunk.len() - 1) as u8);
            out.extend_from_slice(chunk);
        }
    };
    let (mut i, mut pending) = (0usize, 0usize);
    while i + 2 < n {
        let h = hash(i);
        let r = table[h];
        table[h] = i;
        if r != usize::MAX && i - r <= MAX_DISTANCE && data[r..r + 3] == data[i..i + 3] {
            let max = (n - i).min(MAX_MATCH);
            let mut len = 3;
            while len < max && data[r + len] == data[i + len] {
                len += 1;
            }
            literals(&mut out, pending, i);
            let (off, l) = (i - r - 1, len - 2);
            if l < 7 {
                out.push(((l << 5) | (off >> 8)) as u8);
            } else {
                out.push(((7 << 5) | (off >> 8)) as u8);
                out.push((l - 7) as u8);
            }
            out.push((off & 0xff) as u8);
            // The positions inside the match are hashed too (the next matches start there).
            for k in (i + 1..i + len).take_while(|k| k + 2 < n) {
                table[hash(k)] = k;
            }
            i += len;
            pending = i;
        } else {
            i += 1;
        }
    }
    literals(&mut out, pending, n);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `data` as an LZF stream of literal runs only (a stream whose layout the tests know).
    fn encode_literals(data: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(data.len() + data.len() / 32 + 1);
        for chunk in data.chunks(32) {
            out.push((chunk.len() - 1) as u8);
            out.extend_from_slice(chunk);
        }
        out
    }

    #[test]
    fn literal_roundtrip() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        assert_eq!(
            decompress(&encode_literals(&data), data.len()).unwrap(),
            data
        );
    }

    #[test]
    fn compress_round_trips_and_compresses() {
        let mut rng = 12345u64;
        let mut next = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 33) as u8
        };
        let random: Vec<u8> = (0..5000).map(|_| next()).collect();
        let runs: Vec<u8> = (0..20000u32).map(|i| (i / 700) as u8).collect();
        let floats: Vec<u8> = (0..4000u32)
            .flat_map(|i| (1.0f32 + (i / 8) as f32 * 0.001).to_le_bytes())
            .collect();
        for data in [
            Vec::new(),
            vec![7u8],
            vec![1, 2],
            random.clone(),
            runs.clone(),
            floats,
        ] {
            let c = compress(&data);
            assert_eq!(decompress(&c, data.len()).unwrap(), data);
        }
        // Long runs shrink a lot; random bytes grow by at most the literal headers.
        assert!(compress(&runs).len() * 20 < runs.len());
        assert!(compress(&random).len() <= random.len() + random.len() / 32 + 1);
    }

    #[test]
    fn back_references_copy_overlapping_runs() {
        // literal "ab", then a back-reference of length 6 (ctrl len field 4) at distance 2.
        let stream = [1u8, b'a', b'b', (4 << 5), 1];
        assert_eq!(decompress(&stream, 8).unwrap(), b"abababab");
    }

    #[test]
    fn a_prefix_stops_early_and_matches_the_whole() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        let mut stream = encode_literals(&data);
        // What follows the prefix is never read: garbage there is not looked at.
        let cut = stream.len() / 2;
        for b in &mut stream[cut..] {
            *b = 0xff;
        }
        assert_eq!(
            decompress_prefix(&stream, data.len(), 300).unwrap(),
            &data[..300]
        );
        assert!(decompress(&stream, data.len()).is_err());
        assert!(decompress_prefix(&stream[..10], data.len(), 300).is_err());
    }

    #[test]
    fn corrupt_streams_are_errors() {
        assert!(decompress(&[5, 1, 2], 6).is_err());
        assert!(decompress(&[(1 << 5), 0], 3).is_err());
        assert!(decompress(&[0, 1], 5).is_err());
        assert!(decompress(&[0, 1, 0, 2], 1).is_err());
    }
}

//! LZF decompression (the codec of PCD `DATA binary_compressed`), plus a literal-only encoder
//! used to write valid compressed PCDs. Every read and back-reference is bounds-checked.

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

/// Encodes `data` as a valid LZF stream made of literal runs only (no compression). Enough to
/// write `binary_compressed` files that any PCD reader accepts.
pub fn encode_literals(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 32 + 1);
    for chunk in data.chunks(32) {
        out.push((chunk.len() - 1) as u8);
        out.extend_from_slice(chunk);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literal_roundtrip() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        assert_eq!(
            decompress(&encode_literals(&data), data.len()).unwrap(),
            data
        );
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
